"""miniVLA's prompt and target sequence as flags of salt_minivla: ``lowercase_instruction`` and ``end_tokens``.

The LM here is a tiny Qwen2 whose tokenizer is a hand-written word-level vocabulary holding Qwen's three
special tokens, so every expected id below is read off that vocabulary by hand, not produced by the code
under test. Also: ``n_action_steps=1`` (miniVLA's re-query-every-step protocol) through ``select_action``.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import PreTrainedConfig
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from lerobot_salt.policies.salt_minivla import (
    SaltMinivlaConfig,
    SaltMinivlaConfigError,
    SaltMinivlaPolicy,
    SaltMinivlaPromptProcessorStep,
)
from lerobot_salt.policies.salt_minivla.configuration_salt_minivla import (
    MINIVLA_END_TOKENS,
    MINIVLA_QWEN_PROMPT,
)
from tests.fixtures.tiny_models import INSTRUCTIONS
from tests.policies.conftest import fixed_batch, make_distinguishable, make_tiny_policy

SPECIALS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "[UNK]"]
INSTRUCTION = "Put The Carrot On The Plate"
# The words of MINIVLA_QWEN_PROMPT and INSTRUCTION (both cases), then every instruction word of the fixture data.
PROMPT_WORDS = "system You are Qwen , created by Alibaba Cloud . a helpful assistant user What action should the robot take to ?"
WORDS = sorted(
    {*PROMPT_WORDS.split(), *INSTRUCTION.split(), *INSTRUCTION.lower().split()}
    | {w for s in INSTRUCTIONS for w in s.split()}
)
VOCAB = {t: i for i, t in enumerate([*SPECIALS, *WORDS])}
# MINIVLA_QWEN_PROMPT around INSTRUCTION, token by token (the word-level tokenizer drops the newlines).
PROMPT_TOKENS_BEFORE = [
    "<|im_start|>",
    "system",
    "You",
    "are",
    "Qwen",
    ",",
    "created",
    "by",
    "Alibaba",
    "Cloud",
    ".",
    "You",
    "are",
    "a",
    "helpful",
    "assistant",
    ".",
    "<|im_end|>",
    "<|im_start|>",
    "user",
    "What",
    "action",
    "should",
    "the",
    "robot",
    "take",
    "to",
]
PROMPT_TOKENS_AFTER = ["?", "<|im_end|>", "<|im_start|>", "assistant"]


def _ids(tokens: list[str]) -> list[int]:
    return [VOCAB[t] for t in tokens]


def build_qwen_like_lm(out: Path) -> Path:
    """A tiny random Qwen2 with the word-level tokenizer of ``VOCAB`` (Qwen's special tokens as special tokens)."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, Qwen2ForCausalLM

    from lerobot_salt.lm.builder import tiny_qwen2_config

    tok = Tokenizer(models.WordLevel(vocab=VOCAB, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.add_special_tokens(SPECIALS)
    hf = PreTrainedTokenizerFast(
        tokenizer_object=tok, eos_token="<|endoftext|>", pad_token="<|endoftext|>", unk_token="[UNK]"
    )
    torch.manual_seed(0)
    Qwen2ForCausalLM(tiny_qwen2_config(len(VOCAB), eos_token_id=VOCAB["<|endoftext|>"])).save_pretrained(out)
    hf.save_pretrained(out)
    return out


@pytest.fixture(scope="module")
def qwen_like_lm(tmp_path_factory) -> Path:
    return build_qwen_like_lm(tmp_path_factory.mktemp("qwen_like_lm"))


@pytest.fixture(scope="module")
def recipe_policy(policy_dataset, tokenizer_dirs, vision_dirs, qwen_like_lm):
    """A VQ policy with miniVLA's prompt and end tokens, on the word-level LM (never trained: tests keep it)."""
    policy, pre, post, ds = make_tiny_policy(
        "vqvae",
        policy_dataset,
        tokenizer_dirs,
        vision_dirs,
        qwen_like_lm,
        prompt_template=MINIVLA_QWEN_PROMPT,
        lowercase_instruction=True,
        end_tokens=list(MINIVLA_END_TOKENS),
    )
    return make_distinguishable(policy), pre, post, ds


def _batch(pre, ds, task: str = INSTRUCTION):
    raw = fixed_batch(ds)
    raw["task"] = [task] * len(raw["task"])
    return pre(raw)


# ------------------------------------------------------------------------------------------------ prompt


@pytest.mark.parametrize("lowercase", [False, True])
def test_prompt_ids_of_a_known_instruction(lowercase, qwen_like_lm):
    """The exact prompt ids of INSTRUCTION in miniVLA's Qwen prompt, as given and lower-cased (miniVLA)."""
    step = SaltMinivlaPromptProcessorStep(
        lm_tokenizer=str(qwen_like_lm), prompt_template=MINIVLA_QWEN_PROMPT, lowercase_instruction=lowercase
    )
    words = INSTRUCTION.lower().split() if lowercase else INSTRUCTION.split()
    expected = _ids([*PROMPT_TOKENS_BEFORE, *words, *PROMPT_TOKENS_AFTER])
    ids, mask = step.encode([f"  {INSTRUCTION} "])
    assert ids[0][mask[0]].tolist() == expected
    assert VOCAB["Put"] != VOCAB["put"] and VOCAB["[UNK]"] not in expected  # the two settings differ
    assert "Qwen" in step.prompt(INSTRUCTION) and "Alibaba Cloud" in step.prompt(INSTRUCTION)  # template kept
    # A saved pipeline keeps the setting; one saved before the field existed loads as-given (False).
    assert SaltMinivlaPromptProcessorStep(**step.get_config()).lowercase_instruction is lowercase
    old = {k: v for k, v in step.get_config().items() if k != "lowercase_instruction"}
    assert SaltMinivlaPromptProcessorStep(**old).prompt("Put X") == MINIVLA_QWEN_PROMPT.replace(
        "{instruction}", "Put X"
    )


def test_pipeline_lowercases_and_policy_resolves_end_ids(recipe_policy):
    policy, pre, _, ds = recipe_policy
    batch = _batch(pre, ds)
    expected = _ids([*PROMPT_TOKENS_BEFORE, *INSTRUCTION.lower().split(), *PROMPT_TOKENS_AFTER])
    assert batch[OBS_LANGUAGE_TOKENS][1][batch[OBS_LANGUAGE_ATTENTION_MASK][1]].tolist() == expected
    assert policy.config.end_token_ids == [VOCAB["<|im_end|>"], VOCAB["<|endoftext|>"]] == [2, 0]


# ------------------------------------------------------------------------------------------------ targets


def test_target_sequence_is_the_action_ids_then_the_two_end_tokens(recipe_policy):
    """After the prompt the LM is trained on: LM id V + g * K + code_g for each of the 7 groups (one block of K
    rows per group), then <|im_end|>, <|endoftext|>."""
    policy, pre, _, ds = recipe_policy
    batch = _batch(pre, ds)
    targets, mask = policy.action_targets(batch)  # (B, 7)
    seq, real, is_end = policy.model.target_sequence(targets, mask)
    v, k = len(VOCAB), policy.action_tokenizer.vocab_size
    assert targets.shape == (4, 7) and mask.all() and k == 16
    for row in range(4):
        codes = targets[row].tolist()
        expected = [v + g * k + code for g, code in enumerate(codes)] + [
            VOCAB["<|im_end|>"],
            VOCAB["<|endoftext|>"],
        ]
        assert seq[row][real[row]].tolist() == expected
    assert is_end.tolist() == [[False] * 7 + [True] * 2] * 4


def test_end_tokens_follow_each_rows_last_real_token():
    """Variable-length rows (FAST): the end tokens sit right after each row's own last real id."""
    from lerobot_salt.policies.salt_minivla.modeling_salt_minivla import SaltMinivla

    class Vocab:
        def to_lm(self, ids):
            return 100 + ids

    net = SaltMinivla.__new__(SaltMinivla)
    torch.nn.Module.__init__(net)
    net.action_vocab = Vocab()
    net.register_buffer("end_ids", torch.tensor([7, 8]))
    targets = torch.tensor([[1, 2, 3, 0], [4, 0, 0, 0]])
    mask = torch.tensor([[True, True, True, False], [True, False, False, False]])
    seq, real, is_end = net.target_sequence(targets, mask)
    assert seq[0][real[0]].tolist() == [101, 102, 103, 7, 8]
    assert seq[1][real[1]].tolist() == [104, 7, 8]
    assert is_end[1].tolist() == [False, True, True, False, False, False]
    with pytest.raises(ValueError, match="real tokens first"):
        net.target_sequence(targets, torch.tensor([[True, False, True, False], [True] * 4]))


def test_loss_covers_the_end_tokens(recipe_policy):
    """forward's loss = (sum of the action CEs over each group's K ids + sum of the end CEs over the full
    vocabulary) / (action tokens + end tokens), checked against the LM's own full-vocabulary forward."""
    policy, pre, _, ds = recipe_policy
    batch = _batch(pre, ds)
    model = policy.model
    targets, mask = policy.action_targets(batch)
    seq, real, _ = model.target_sequence(targets, mask)
    with torch.no_grad():
        loss, metrics = policy.forward(batch)
        prefix, prefix_mask = model.embed_prefix(batch)
        attn = torch.cat([prefix_mask, real[:, :-1]], dim=1).long()
        logits = model.lm(
            inputs_embeds=torch.cat([prefix, model.lm.get_input_embeddings()(seq[:, :-1])], dim=1),
            attention_mask=attn,
            position_ids=(attn.cumsum(1) - 1).clamp(min=0),
        ).logits[:, prefix.shape[1] - 1 :]  # (B, 9, V + 7K): the prediction of each target token
    v, k = len(VOCAB), policy.action_tokenizer.vocab_size
    action_ce = [
        F.cross_entropy(logits[:, g, v + g * k : v + (g + 1) * k], targets[:, g], reduction="sum")
        for g in range(7)
    ]
    end_ce = [F.cross_entropy(logits[:, 7 + e], seq[:, 7 + e], reduction="sum") for e in range(2)]
    action_only = sum(action_ce) / 28
    expected = (sum(action_ce) + sum(end_ce)) / (28 + 8)
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-5)
    assert abs(float(expected - action_only)) > 0.1  # the end tokens move the loss: this is not the old one
    assert set(metrics) == {"loss", "token_accuracy", "end_token_accuracy"}


def test_training_teaches_the_end_tokens_and_decoding_still_emits_7_ids(
    policy_dataset, tokenizer_dirs, vision_dirs, qwen_like_lm
):
    """64 steps teach the LM to follow its own decoded chunk with <|im_end|> <|endoftext|>; greedy decoding
    still emits exactly the 7 code ids per chunk and decodes an 8-step chunk."""
    policy, pre, _, ds = make_tiny_policy(
        "vqvae",
        policy_dataset,
        tokenizer_dirs,
        vision_dirs,
        qwen_like_lm,
        end_tokens=list(MINIVLA_END_TOKENS),
    )
    batch = pre(fixed_batch(ds))
    policy.eval()
    with torch.no_grad():
        _, before = policy.forward(batch)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    loader = torch.utils.data.DataLoader(
        ds, batch_size=4, shuffle=True, generator=torch.Generator().manual_seed(0)
    )
    policy.train()
    for _, raw in zip(range(64), itertools.chain(loader, loader), strict=False):  # 2 epochs of 32 batches
        loss, _ = policy.forward(pre(raw))
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    ids, mask = policy.generate_action_ids(batch)
    assert ids.shape == (4, 7) and mask.all() and policy.last_decode_steps == 7
    assert policy.predict_action_chunk(batch).shape == (4, 8, 7)
    with torch.no_grad():
        end_logits = policy.model.teacher_forced(
            batch, ids, mask
        ).end_logits  # the LM's next tokens after its chunk
    assert before["end_token_accuracy"] < 1.0
    assert end_logits.argmax(-1).tolist() == [[VOCAB["<|im_end|>"], VOCAB["<|endoftext|>"]]] * 4


# ------------------------------------------------------------------------------------------------ config


def test_configs_saved_without_the_fields_keep_the_old_behaviour(tmp_path):
    cfg = SaltMinivlaConfig(action_tokenizer="x", device="cpu")
    assert cfg.lowercase_instruction is False and cfg.end_tokens == [] and cfg.end_token_ids is None
    cfg.save_pretrained(tmp_path)
    raw = json.loads((tmp_path / "config.json").read_text())
    for key in ("lowercase_instruction", "end_tokens", "end_token_ids"):
        del raw[key]
    (tmp_path / "config.json").write_text(json.dumps(raw))
    old = PreTrainedConfig.from_pretrained(tmp_path)
    assert old.lowercase_instruction is False and old.end_tokens == [] and old.end_token_ids is None
    with pytest.raises(SaltMinivlaConfigError, match="end_token_ids has 1 entries for 2 end_tokens"):
        SaltMinivlaConfig(action_tokenizer="x", device="cpu", end_tokens=["a", "b"], end_token_ids=[1])


def test_an_end_token_must_be_one_lm_token(policy_dataset, tokenizer_dirs, vision_dirs, qwen_like_lm):
    with pytest.raises(ValueError, match=r"end token 'robot arm' is 2 tokens"):
        make_tiny_policy(
            "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, qwen_like_lm, end_tokens=["robot arm"]
        )


def test_saved_policy_keeps_its_end_tokens(recipe_policy, tmp_path):
    policy, pre, _, ds = recipe_policy
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = SaltMinivlaPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.model.end_ids.tolist() == [2, 0] and loaded.config.lowercase_instruction is True
    batch = _batch(pre, ds)
    with torch.no_grad():
        torch.testing.assert_close(loaded.forward(batch)[0], policy.forward(batch)[0])


# ------------------------------------------------------------------------------------------------ re-querying


def test_n_action_steps_1_requeries_every_step(policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir):
    """miniVLA's protocol (--policy.n_action_steps=1): every select_action predicts a fresh chunk from the
    current observation and returns its first step; with 8 the second call serves the first chunk's step 1.
    A batch of 2 under the default ``batch_invariant``: select_action predicts through
    ``predict_action_chunk_per_sample``, so that is the chunk its actions must equal bit for bit."""
    served = {}
    for steps in (1, 8):
        policy, pre, _, ds = make_tiny_policy(
            "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, n_action_steps=steps
        )
        assert policy.config.batch_invariant
        make_distinguishable(policy)
        a, b = pre(fixed_batch(ds, (0, 17))), pre(fixed_batch(ds, (50, 90)))
        predict = policy.predict_action_chunk_per_sample
        chunk_a, chunk_b = predict(a), predict(b)
        assert not torch.equal(chunk_a[:, 0], chunk_b[:, 0])  # the two observations are told apart
        policy.reset()
        calls = []

        def counted(batch, _predict=predict, _calls=calls, **kw):
            _calls.append(1)
            return _predict(batch, **kw)

        policy.predict_action_chunk_per_sample = counted
        served[steps] = [policy.select_action(x) for x in (a, b, a)], len(calls), (chunk_a, chunk_b)
    (first, second, third), n_calls, (chunk_a, chunk_b) = served[1]
    assert n_calls == 3
    torch.testing.assert_close(first, chunk_a[:, 0], rtol=0, atol=0)
    torch.testing.assert_close(second, chunk_b[:, 0], rtol=0, atol=0)
    torch.testing.assert_close(third, chunk_a[:, 0], rtol=0, atol=0)
    (first, second, third), n_calls, (chunk_a, _) = served[8]
    assert n_calls == 1
    torch.testing.assert_close(second, chunk_a[:, 1], rtol=0, atol=0)
    torch.testing.assert_close(third, chunk_a[:, 2], rtol=0, atol=0)
