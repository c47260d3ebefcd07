"""The soft-prefix layout, the offline instruction-LM builder and the oracle-prefix check."""

import json
import math
import random

import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn
from transformers import AutoModelForCausalLM, AutoTokenizer

from lerobot_salt.lm.builder import BUILD_INFO_NAME, ContextMixture, LMPretrainConfig, build_instruction_lm
from lerobot_salt.lm.prefix_check import oracle_prefix_drop
from lerobot_salt.lm.soft_prefix import (
    IGNORE_INDEX,
    TargetTokenizer,
    build_prefixed_inputs,
    load_frozen_lm,
    prompt_token_ids,
    sinusoidal_positions,
    target_token_nll,
)

VERBS = ["push", "lift", "wipe", "rotate"]
OBJECTS = ["red block", "blue cup", "spoon"]


def toy_corpus(n: int = 200, seed: int = 0) -> tuple[list[str], list[int]]:
    """Instructions "<verb> the <object>"; the label is the verb (log2(4) = 2 bits over ~4 tokens)."""
    rng = random.Random(seed)
    texts, labels = [], []
    for _ in range(n):
        v = rng.randrange(len(VERBS))
        texts.append(f"{VERBS[v]} the {rng.choice(OBJECTS)}")
        labels.append(v)
    return texts, labels


# ------------------------------------------------------------------------------------------ soft_prefix
def test_build_prefixed_inputs_layout_labels_and_mask():
    torch.manual_seed(0)
    embed = nn.Embedding(10, 4)
    prefix = torch.randn(2, 3, 4, requires_grad=True)
    prefix_mask = torch.tensor([[1, 1, 0], [1, 0, 0]], dtype=torch.bool)
    prompt = torch.tensor([5, 6])
    target = torch.tensor([[7, 8, 9], [7, 0, 0]])
    target_mask = torch.tensor([[1, 1, 1], [1, 0, 0]], dtype=torch.bool)
    out = build_prefixed_inputs(embed, prefix, prefix_mask, prompt, target, target_mask)
    w = embed.weight
    assert out.inputs_embeds.shape == (2, 7, 4)  # max(2 + 2 + 3, 1 + 2 + 1)
    row0 = torch.stack([prefix[0, 0], prefix[0, 1], w[5], w[6], w[7], w[8], w[9]])
    row1 = torch.stack([prefix[1, 0], w[5], w[6], w[7], *[torch.zeros(4)] * 3])
    torch.testing.assert_close(out.inputs_embeds[0], row0)
    torch.testing.assert_close(out.inputs_embeds[1], row1)
    assert out.attention_mask.tolist() == [[1] * 7, [1, 1, 1, 1, 0, 0, 0]]
    i = IGNORE_INDEX
    assert out.labels.tolist() == [[i, i, i, i, 7, 8, 9], [i, i, i, 7, i, i, i]]
    out.inputs_embeds.sum().backward()
    # Only the real prefix slots are read: slot 2 of row 0 and slots 1-2 of row 1 get no gradient.
    assert prefix.grad[:, :, 0].tolist() == [[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]]


def test_build_prefixed_inputs_rejects_holes_in_masks():
    embed = nn.Embedding(10, 4)
    with pytest.raises(ValueError, match="left-aligned"):
        build_prefixed_inputs(
            embed, torch.zeros(1, 2, 4), torch.tensor([[0, 1]], dtype=torch.bool), torch.tensor([1]),
            torch.tensor([[3]]), torch.tensor([[True]]),
        )  # fmt: skip


def test_sinusoidal_positions_unit_rms_and_distinct():
    pe = sinusoidal_positions(16, 64)
    torch.testing.assert_close(pe.pow(2).mean(1).sqrt(), torch.ones(16))
    assert torch.cdist(pe, pe).add(torch.eye(16) * 10).min() > 0.1


def test_sinusoidal_positions_hand_values():
    """PE(i)[2k] = sqrt(2) sin(i / 10000^(2k/H)), PE(i)[2k+1] = sqrt(2) cos(i / 10000^(2k/H))."""
    pe = sinusoidal_positions(3, 4)
    r = math.sqrt(2.0)
    expected = torch.tensor(
        [
            [0.0, r, 0.0, r],
            [r * math.sin(1.0), r * math.cos(1.0), r * math.sin(0.01), r * math.cos(0.01)],
            [r * math.sin(2.0), r * math.cos(2.0), r * math.sin(0.02), r * math.cos(0.02)],
        ]
    )
    torch.testing.assert_close(pe, expected)


def test_target_tokenizer_counts_empty_and_truncated(tiny_lm_dir):
    tok = AutoTokenizer.from_pretrained(tiny_lm_dir)
    targets = TargetTokenizer(tok, max_tokens=3)
    long_ids = targets.token_ids("put the carrot on the plate")
    out = targets(["put the carrot on the plate", "", None, "   ", "open"])
    assert out.has_text.tolist() == [True, False, False, False, True]
    assert out.n_empty == 3 and out.n_truncated == (1 if len(long_ids) > 3 else 0) == 1
    assert out.mask.sum(1).tolist() == [3, 0, 0, 0, len(targets.token_ids("open"))]
    assert out.ids[0, :3].tolist() == long_ids[:3]
    # Leading space: the first word is tokenized as in running text after the prompt.
    assert long_ids == tok(" put the carrot on the plate", add_special_tokens=False)["input_ids"]


def test_target_token_nll_equals_full_logits_cross_entropy(tiny_lm_dir):
    lm, tok = load_frozen_lm(str(tiny_lm_dir), "float32")
    targets = TargetTokenizer(tok, 16)(["push the pot to the left", "open the drawer"])
    prefix = torch.randn(2, 3, lm.config.hidden_size) * 0.02
    mask = torch.tensor([[1, 1, 1], [1, 0, 0]], dtype=torch.bool)
    inputs = build_prefixed_inputs(
        lm.get_input_embeddings(),
        prefix,
        mask,
        prompt_token_ids(tok, "\nInstruction:"),
        targets.ids,
        targets.mask,
    )
    nll = target_token_nll(lm, inputs)
    logits = lm(inputs_embeds=inputs.inputs_embeds, attention_mask=inputs.attention_mask).logits
    ref = F.cross_entropy(
        logits[:, :-1].flatten(0, 1), inputs.labels[:, 1:].flatten(), ignore_index=IGNORE_INDEX
    )
    torch.testing.assert_close(nll.nll.mean(), ref, rtol=1e-5, atol=1e-6)
    assert nll.row.bincount().tolist() == targets.mask.sum(1).tolist()


# ------------------------------------------------------------------------------------------ builder + check
@pytest.fixture(scope="module")
def built_lms(tmp_path_factory):
    """The same tiny LM pretrained with contexts and on instructions alone (small sizes, CPU seconds).

    Calibration (1000 steps; 200 are not enough for a 32-wide LM to learn to read what precedes the prompt):
    class_drop 0.16 nats/token with contexts, 0.0001 without. A vocabulary that makes every word one token
    matters: at 300 BPE ids words split into pieces and the drop stays ~0 at these sizes.
    """
    texts, _ = toy_corpus()
    size = {
        "hidden_size": 32, "num_hidden_layers": 2, "num_attention_heads": 2, "num_key_value_heads": 1,
        "intermediate_size": 64, "vocab_size": 512, "steps": 1000, "batch_size": 32, "lr": 5e-3, "warmup_steps": 20,
    }  # fmt: skip
    root = tmp_path_factory.mktemp("lms")
    with_ctx = build_instruction_lm(
        texts,
        root / "ctx",
        LMPretrainConfig(**size, context=ContextMixture(words=0.5, soft=0.3, max_slots=4)),
    )
    plain = build_instruction_lm(
        texts, root / "plain", LMPretrainConfig(**size, context=ContextMixture(words=0.0, soft=0.0))
    )
    return with_ctx, plain


@pytest.mark.slow
def test_builder_writes_a_loadable_hf_dir_whose_lm_reads_a_prefix(built_lms):
    with_ctx, plain = built_lms
    texts, labels = toy_corpus(seed=1)
    drops = {}
    for name, path in (("ctx", with_ctx), ("plain", plain)):
        lm = AutoModelForCausalLM.from_pretrained(path)
        tok = AutoTokenizer.from_pretrained(path)
        assert lm.config.hidden_size == 32 and lm.config.model_type == "qwen2"
        info = json.loads((path / BUILD_INFO_NAME).read_text())
        assert math.isfinite(info["final_loss"]) and info["final_loss"] < 2.5  # it learned the instructions
        before = {k: v.clone() for k, v in lm.state_dict().items()}
        result = oracle_prefix_drop(lm, tok, texts, labels, steps=100, batch_size=64)
        assert all(
            torch.equal(v, lm.state_dict()[k]) for k, v in before.items()
        )  # the check never trains the LM
        assert result.n_classes == 4 and result.n_eval == 40
        drops[name] = result
    # ln(4) nats of verb over ~4 instruction tokens (<= 0.35 nats/token): a reading LM saves a good part.
    assert drops["ctx"].class_drop > 0.08
    assert drops["ctx"].class_drop > drops["plain"].class_drop + 0.06
    assert drops["ctx"].drop == pytest.approx(drops["ctx"].ce_none - drops["ctx"].ce_class)


def test_context_mixture_validation():
    with pytest.raises(ValueError, match="sum to <= 1"):
        ContextMixture(words=0.7, soft=0.5)
