"""In-process tests of salt_minivla: id mapping, constrained + cached decoding, prompt, images, bad input."""

from __future__ import annotations

import logging

import pytest
import torch
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from lerobot_salt.policies.salt_minivla import (
    SaltMinivlaConfig,
    SaltMinivlaConfigError,
    SaltMinivlaPolicy,
    SaltMinivlaPromptProcessorStep,
    evaluate_policy_on_dataset,
    validate_salt_minivla_processors,
)
from tests.policies.conftest import IMAGE_KEY, PROMPT, TASKS, fixed_batch, make_tiny_policy


def _train(policy, pre, dataset, steps: int, lr: float = 3e-3) -> list[float]:
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=4, shuffle=True, generator=torch.Generator().manual_seed(0)
    )
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=lr)
    losses = []
    policy.train()
    for _, batch in zip(range(steps), loader, strict=False):
        loss, _ = policy.forward(pre(batch))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    policy.eval()
    return losses


# ------------------------------------------------------------------------------------------------ config


def test_config_requires_a_tokenizer():
    with pytest.raises(SaltMinivlaConfigError, match="--policy.action_tokenizer"):
        SaltMinivlaConfig(device="cpu")


def test_config_validation_quotes_values():
    with pytest.raises(SaltMinivlaConfigError, match="Got 9 for `n_action_steps` and 8 for `chunk_size`"):
        SaltMinivlaConfig(action_tokenizer="x", n_action_steps=9, device="cpu")
    with pytest.raises(SaltMinivlaConfigError, match="instruction"):
        SaltMinivlaConfig(action_tokenizer="x", prompt_template="no placeholder", device="cpu")


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        ([], "salt_minivla needs an action tokenizer: pass --policy.action_tokenizer="),
        (["--policy.action_tokenizer=x", "--policy.dtype=float16"], "dtype must be one of"),
    ],
)
def test_lerobot_train_parser_shows_our_config_errors(flags, message, monkeypatch, capsys, tmp_path):
    """The real `lerobot-train` entry point (LeRobot's parser.wrap + draccus): our message, not draccus's
    "Couldn't instantiate class SaltMinivlaConfig", reaches the user, with exit status 1 and no traceback."""
    import sys

    from lerobot.scripts import lerobot_train

    argv = ["lerobot-train", "--policy.type=salt_minivla", "--dataset.repo_id=local/x", *flags]
    monkeypatch.setattr(sys, "argv", [*argv, f"--output_dir={tmp_path / 'out'}"])
    with pytest.raises(SystemExit) as exit_info:
        lerobot_train.main()
    err = capsys.readouterr().err
    assert exit_info.value.code == 1
    assert message in err and "Couldn't instantiate" not in err, err
    assert not (tmp_path / "out").exists()


def test_bfloat16_falls_back_to_float32_on_cpu(caplog):
    with caplog.at_level(logging.WARNING):
        cfg = SaltMinivlaConfig(action_tokenizer="x", device="cpu")
    assert cfg.dtype == "float32" and "float32" in caplog.text
    assert cfg.push_to_hub is False and cfg.action_delta_indices == list(range(8))


# ------------------------------------------------------------------------------------------------ bad input


def test_missing_tokenizer_fails_at_startup(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    tokenizer_dirs = {**tokenizer_dirs, "gone": tmp_path / "no_such_tokenizer"}
    with pytest.raises(FileNotFoundError, match="no_such_tokenizer"):
        make_tiny_policy("gone", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir)


def test_incompatible_tokenizer_fails_at_startup(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    from lerobot_salt.tokenizers.bin import BinConfig, BinTokenizer

    six = tmp_path / "bin6"
    BinTokenizer(BinConfig(action_dim=6, gripper_dims=[5])).save_pretrained(six)
    short = tmp_path / "bin4"
    BinTokenizer(BinConfig(chunk_size=4)).save_pretrained(short)
    dirs = {**tokenizer_dirs, "six": six, "short": short}
    with pytest.raises(ValueError, match="encodes 6-D actions but the dataset's 'action' feature is 7-D"):
        make_tiny_policy("six", policy_dataset, dirs, vision_dirs, tiny_lm_dir)
    with pytest.raises(ValueError, match="chunks of 4 steps but the policy predicts chunk_size=8"):
        make_tiny_policy("short", policy_dataset, dirs, vision_dirs, tiny_lm_dir)


def test_prompt_budget_must_fit_the_lm_context(policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir):
    with pytest.raises(ValueError, match="context is 512 positions but a sample needs up to 672"):
        make_tiny_policy(
            "bin", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, max_prompt_tokens=600
        )


def test_parameters_are_float32_master_weights(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    """A bfloat16 checkpoint (as Qwen2.5 ships) is loaded in float32; bf16 is only the autocast compute dtype."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    bf16 = tmp_path / "lm_bf16"
    AutoModelForCausalLM.from_pretrained(tiny_lm_dir, dtype=torch.bfloat16).save_pretrained(bf16)
    AutoTokenizer.from_pretrained(tiny_lm_dir).save_pretrained(bf16)
    policy, *_ = make_tiny_policy("vqvae", policy_dataset, tokenizer_dirs, vision_dirs, bf16)
    assert {p.dtype for p in policy.parameters()} == {torch.float32}


def test_images_drive_the_output_uint8_is_scaled_others_rejected(distinct_policies):
    """uint8 images give exactly the ids of the same image as floats in [0, 1] (so they are divided by 255:
    without it ~64% of the ids change), while another image does change the ids."""
    policy, pre, _, ds = distinct_policies("vqvae")
    batch = pre(fixed_batch(ds))
    ids, _ = policy.generate_action_ids(batch)
    as_uint8 = {**batch, IMAGE_KEY: (batch[IMAGE_KEY] * 255).round().to(torch.uint8)}
    assert torch.equal(policy.generate_action_ids(as_uint8)[0], ids)
    torch.testing.assert_close(
        policy.predict_action_chunk(as_uint8), policy.predict_action_chunk(batch), rtol=0, atol=0
    )
    rolled = {**batch, IMAGE_KEY: batch[IMAGE_KEY].roll(1, dims=0)}  # each sample sees another's image
    assert not torch.equal(policy.generate_action_ids(rolled)[0], ids)
    big = {**batch, IMAGE_KEY: torch.nn.functional.interpolate(batch[IMAGE_KEY], size=(48, 40))}
    assert policy.predict_action_chunk(big).shape == (4, 8, 7)  # any size is resized per tower
    with pytest.raises(ValueError, match="channel-first"):
        policy.predict_action_chunk({**batch, IMAGE_KEY: batch[IMAGE_KEY].permute(0, 2, 3, 1)})
    with pytest.raises(ValueError, match=r"expected floats in \[0, 1\]"):
        policy.predict_action_chunk({**batch, IMAGE_KEY: batch[IMAGE_KEY] * 255})


def test_non_finite_image_is_an_error_naming_the_camera(tiny_policies):
    """A NaN image used to give NaN logits, ids [0, ...], a 'valid' chunk and an executed action."""
    policy, pre, _, ds = tiny_policies("vqvae")
    batch = pre(fixed_batch(ds))
    before = policy.invalid_chunks
    for value in (float("nan"), float("inf")):
        img = batch[IMAGE_KEY].clone()
        img[2, 1, 5, 7] = value
        policy.reset()
        with pytest.raises(
            ValueError, match=rf"image '{IMAGE_KEY}' has non-finite values .* sample\(s\) \[2\]"
        ):
            policy.select_action({**batch, IMAGE_KEY: img})
        assert len(policy._action_queue) == 0  # nothing was queued, nothing executed
    assert policy.invalid_chunks == before


def test_nan_logits_are_an_error_not_id_zero(tiny_policies):
    """Non-finite weights (or any NaN reaching the LM) never become a silent chunk of id 0."""
    policy, pre, _, ds = tiny_policies("bin")
    batch = pre(fixed_batch(ds))
    bias = policy.model.projector.mlp[-1].bias
    saved = bias.detach().clone()
    try:
        with torch.no_grad():
            bias[0] = float("nan")
        with pytest.raises(ValueError, match=r"NaN action logits for sample\(s\) \[0, 1, 2, 3\]"):
            policy.predict_action_chunk(batch)
    finally:
        with torch.no_grad():
            bias.copy_(saved)


def test_task_must_be_an_instruction_string(tiny_policies):
    """`task=[None]` used to become the prompt "None"."""
    _, pre, _, ds = tiny_policies("vqvae")
    raw = fixed_batch(ds)
    with pytest.raises(ValueError, match=r"'task' entry 1 of the batch is None \(NoneType\)"):
        pre({**raw, "task": [raw["task"][0], None, *raw["task"][2:]]})
    with pytest.raises(ValueError, match=r"'task' entry 0 of the batch is 3 \(int\)"):
        pre({**raw, "task": [3, *raw["task"][1:]]})


def test_fewer_tasks_than_images_names_both_sizes(tiny_policies):
    policy, pre, _, ds = tiny_policies("vqvae")
    raw = fixed_batch(ds, (0, 17))
    batch = pre({**raw, "task": raw["task"][:1]})
    with pytest.raises(ValueError, match=rf"batch sizes differ: {IMAGE_KEY}: 2 image\(s\) but 1 prompt\(s\)"):
        policy.predict_action_chunk(batch)


def test_batch_size_change_without_reset_is_an_error(tiny_policies):
    """A queued chunk of another batch size is never returned: the old code served it as the new batch's."""
    policy, pre, _, ds = tiny_policies("vqvae")
    four, two = pre(fixed_batch(ds)), pre(fixed_batch(ds, (0, 17)))
    policy.reset()
    assert policy.select_action(four).shape == (4, 7)
    with pytest.raises(ValueError, match="batch of 2 samples but its queued chunk was predicted for 4"):
        policy.select_action(two)
    policy.reset()
    first = policy.select_action(two)
    assert first.shape == (2, 7)
    torch.testing.assert_close(first, policy.predict_action_chunk_per_sample(two)[:, 0], rtol=0, atol=0)
    policy.reset()


def test_long_instruction_truncated_with_warning(tiny_lm_dir, caplog):
    step = SaltMinivlaPromptProcessorStep(
        lm_tokenizer=str(tiny_lm_dir), prompt_template=PROMPT, max_length=24
    )
    long = "put the carrot on the plate and then place the spoon on the towel and open the drawer"
    with caplog.at_level(logging.WARNING):
        ids, mask = step.encode([long, TASKS[1]])
    assert "longer than max_prompt_tokens=24" in caplog.text
    assert ids.shape[1] <= 24
    kept = step.tokenizer.decode(ids[0][mask[0]].tolist())
    assert kept.startswith("In put the carrot") and kept.endswith(" Out")  # the template survives
    # Left padding: the shorter prompt ends at the last column, preceded by padding.
    short = step.tokenizer.encode(step.prompt(TASKS[1])).ids
    assert ids[1, -len(short) :].tolist() == short and not mask[1, : ids.shape[1] - len(short)].any()
    with pytest.raises(ValueError, match="template alone"):
        SaltMinivlaPromptProcessorStep(
            lm_tokenizer=str(tiny_lm_dir), prompt_template=PROMPT, max_length=2
        ).encode(["x"])


def test_prompt_step_is_self_contained(tiny_lm_dir):
    step = SaltMinivlaPromptProcessorStep(
        lm_tokenizer=str(tiny_lm_dir), prompt_template=PROMPT, max_length=32
    )
    ids, mask = step.encode(TASKS)
    restored = SaltMinivlaPromptProcessorStep(**{**step.get_config(), "lm_tokenizer": "/nonexistent/lm"})
    restored.load_state_dict(step.state_dict())
    ids2, mask2 = restored.encode(TASKS)
    assert torch.equal(ids, ids2) and torch.equal(mask, mask2)


def test_missing_pipeline_steps_are_named(tiny_policies):
    policy, pre, _, ds = tiny_policies("vqvae")
    batch = pre(fixed_batch(ds))
    with pytest.raises(KeyError, match="batch has no 'action'.*normalizer_processor"):
        policy.forward({k: v for k, v in batch.items() if k != ACTION})
    with pytest.raises(KeyError, match="salt_minivla_prompt"):
        policy.predict_action_chunk({k: v for k, v in batch.items() if k != OBS_LANGUAGE_TOKENS})


def test_targets_are_the_tokenizers_encoding_and_tf32_is_left_as_set(tiny_policies):
    """The policy's own targets equal tokenizer.encode(tokenizer.normalize(raw)), and encoding them (with TF32
    matmuls off, as lerobot-train turns them on) leaves the global TF32 setting as it found it."""
    policy, pre, _, ds = tiny_policies("vqvae")
    raw = fixed_batch(ds)
    before = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = True
    try:
        targets, mask = policy.action_targets(pre(raw))
        assert torch.backends.cuda.matmul.allow_tf32 is True
    finally:
        torch.backends.cuda.matmul.allow_tf32 = before
    tok = policy.action_tokenizer
    expected = tok.encode(tok.normalize(raw[ACTION]))
    assert torch.equal(targets, expected.ids) and torch.equal(mask, expected.mask)


# ------------------------------------------------------------------------------------------------ id mapping


def test_action_ids_map_to_one_lm_block_per_residual_group(tiny_policies):
    policy, *_ = tiny_policies("vqvae")
    vocab, tok = policy.model.action_vocab, policy.action_tokenizer
    g, k = tok.config.num_quantizers, tok.config.codebook_size
    assert (vocab.num_blocks, vocab.k) == (g, k)
    assert vocab.start == policy.config.lm_backbone_config["vocab_size"]
    assert policy.model.lm.get_input_embeddings().num_embeddings == vocab.start + g * k
    ids = torch.tensor([[3, 0, 15, 1, 2, 9, 4]])
    assert vocab.to_lm(ids).tolist() == [[vocab.start + j * k + int(ids[0, j]) for j in range(g)]]
    # The restricted logits are exactly the LM head's logits at those rows.
    hidden = torch.randn(2, g, policy.model.lm.config.hidden_size)
    full = policy.model.lm.get_output_embeddings()(hidden)  # (2, G, V_lm + G*K)
    expected = torch.stack(
        [full[:, j, vocab.start + j * k : vocab.start + (j + 1) * k] for j in range(g)], dim=1
    )
    torch.testing.assert_close(vocab.logits(hidden, policy.model.lm.get_output_embeddings()), expected)


def test_shared_ids_and_bin_use_a_single_block(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tiny_policies
):
    shared, *_ = make_tiny_policy(
        "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, share_group_ids=True
    )
    ids = torch.tensor([[3, 0, 15, 1, 2, 9, 4]])
    assert shared.model.action_vocab.num_blocks == 1
    assert shared.model.action_vocab.to_lm(ids).tolist() == [
        (shared.model.action_vocab.start + ids[0]).tolist()
    ]
    binp, *_ = tiny_policies("bin")
    assert (
        binp.model.action_vocab.num_blocks,
        binp.model.action_vocab.k,
        binp.model.action_vocab.max_tokens,
    ) == (1, 256, 56)


def test_fast_stop_rule_formula(tiny_policies):
    policy, *_ = tiny_policies("fast")
    vocab, tok = policy.model.action_vocab, policy.action_tokenizer
    counts = tok.token_symbol_counts
    ids = torch.tensor([[1, 2, 3, 0]])
    mask = torch.tensor([[True, True, True, False]])
    remaining = vocab.teacher_forced_remaining(ids, mask)
    expected = [
        56,
        56 - int(counts[1]),
        56 - int(counts[1] + counts[2]),
        56 - int(counts[1] + counts[2] + counts[3]),
    ]
    assert remaining[0].tolist() == expected
    allowed = vocab.allowed(torch.tensor([2]))
    assert torch.equal(allowed[0], counts <= 2)


# ------------------------------------------------------------------------------------------------ decoding


def _top2_margin(logits: torch.Tensor, mask: torch.Tensor) -> float:
    """Smallest gap between the best and the second-best allowed id over real positions."""
    top2 = logits.topk(2, dim=-1).values
    return float((top2[..., 0] - top2[..., 1])[mask].min())


@pytest.mark.parametrize("kind", ["vqvae", "fast", "bin"])
def test_cached_greedy_decoding_matches_the_full_forward(kind, distinct_policies):
    """KV-cached decoding emits exactly the argmax of the uncached teacher-forced forward at every position,
    and feeds the LM the position ids the full forward uses (real prefix length + j for action token j).

    On ``distinct_policies`` every argmax wins by >= 1e-4 (checked), 100x the float difference between the two
    paths, so the ids must be identical; decode positions off by one change 29-75% of them.
    """
    policy, pre, _, ds = distinct_policies(kind)
    batch = pre(fixed_batch(ds))
    calls = []

    def capture(module, args, kwargs):
        calls.append(kwargs["position_ids"].detach().clone())

    handle = policy.model.lm.get_decoder().register_forward_pre_hook(capture, with_kwargs=True)
    try:
        ids, mask = policy.generate_action_ids(batch)
    finally:
        handle.remove()
    with torch.no_grad():
        logits = policy.model.teacher_forced_logits(batch, ids, mask)  # (B, L, K), no cache
    assert _top2_margin(logits, mask) > 1e-4  # the fixture separates ids: equality below is meaningful
    assert torch.equal(torch.where(mask, logits.argmax(-1), 0), ids)
    # Position ids: the prefix ([state,] patches, left-padded prompt) at 0..n-1 over its real tokens, then n, ...
    patches = len(policy.config.camera_keys) * policy.model.vision.num_patches + int(policy.config.use_state)
    n_real = patches + batch[OBS_LANGUAGE_ATTENTION_MASK].sum(1)
    assert len(calls) == ids.shape[1]  # one prefix pass + one pass per emitted token but the last
    assert torch.equal(calls[0].max(dim=1).values, n_real - 1)
    for j, pos in enumerate(calls[1:]):
        assert pos.tolist() == (n_real + j)[:, None].tolist(), f"decode step {j + 1}"


def test_fast_decoding_always_spells_one_chunk(tiny_policies):
    policy, pre, _, ds = tiny_policies("fast")
    ids, mask = policy.generate_action_ids(pre(fixed_batch(ds)))
    counts = policy.action_tokenizer.token_symbol_counts
    spelled = torch.where(mask, counts[ids], 0).sum(dim=1)
    assert spelled.tolist() == [56] * ids.shape[0]
    assert policy.action_tokenizer.decode(ids, mask).valid.all()
    assert policy.last_decode_steps == ids.shape[1] <= 56


@pytest.mark.parametrize("kind", ["vqvae", "fast"])
def test_each_sample_of_a_batch_gets_its_actions_alone_bit_for_bit(kind, distinct_policies):
    """``lerobot-eval --eval.batch_size=N`` plays the sequential run's episodes (issue 15, docs/simpler.md).

    A batched float computation rounds differently from a batch of one (measured on the trained SimplerEnv
    policy: decoded chunks ~1e-7 apart from the same ids, LM logits ~5e-6), and contact physics amplified that
    into different episodes. With ``batch_invariant`` (the default) each sample's served actions must equal
    the ones it gets alone exactly, also when its prompt was left-padded to a longer one in the batch (the 4
    frames have 4 instructions of different lengths). ``batch_invariant=False`` is the batched computation:
    close, not equal.
    """
    policy, pre, _, ds = distinct_policies(kind)
    frames, n = (0, 17, 33, 50), policy.config.n_action_steps
    batch = pre(fixed_batch(ds, frames))
    assert not batch[OBS_LANGUAGE_ATTENTION_MASK].all()  # some prompts are padded: the case is exercised
    alone = [pre(fixed_batch(ds, (f,))) for f in frames]

    def serve(b) -> torch.Tensor:
        policy.reset()
        return torch.stack([policy.select_action(b) for _ in range(n)], dim=1)  # (B, n, D)

    served, per_sample = serve(batch), policy.predict_action_chunk_per_sample(batch)
    for i, one in enumerate(alone):
        chunk = policy.predict_action_chunk(one)[0]
        assert torch.equal(per_sample[i], chunk), (i, (per_sample[i] - chunk).abs().max())
        assert torch.equal(served[i], serve(one)[0]), i
    policy.config.batch_invariant = False
    try:
        batched = serve(batch)
    finally:
        policy.config.batch_invariant = True
        policy.reset()
    torch.testing.assert_close(batched, served, rtol=0, atol=1e-4)
    torch.testing.assert_close(batched, policy.predict_action_chunk(batch)[:, :n], rtol=0, atol=0)


def test_select_action_serves_the_chunk_then_reset_clears_it(tiny_policies):
    policy, pre, post, ds = tiny_policies("vqvae")
    batch = pre(fixed_batch(ds))
    chunk = policy.predict_action_chunk(batch)  # (B, 8, 7)
    policy.reset()
    served = [policy.select_action(batch) for _ in range(policy.config.n_action_steps)]
    torch.testing.assert_close(torch.stack(served, dim=1), chunk)
    policy.select_action(batch)
    assert len(policy._action_queue) == policy.config.n_action_steps - 1
    policy.reset()
    assert len(policy._action_queue) == 0
    raw = post(chunk)
    torch.testing.assert_close(raw, policy.action_tokenizer.unnormalize(chunk))  # unnormalized exactly once


def test_training_lowers_the_loss_and_keeps_the_tokenizer_frozen(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir
):
    policy, pre, _, ds = make_tiny_policy("vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir)
    before = {k: v.clone() for k, v in policy.action_tokenizer.state_dict().items()}
    trainable = {id(p) for p in policy.get_optim_params()}
    assert not any(id(p) in trainable for p in policy.action_tokenizer.parameters())
    losses = _train(policy, pre, ds, steps=16)
    assert sum(losses[-4:]) / 4 < sum(losses[:4]) / 4 - 0.1
    policy.train()
    assert not policy.action_tokenizer.training
    after = policy.action_tokenizer.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_action_token_embeddings_export(tiny_policies):
    policy, *_ = tiny_policies("vqvae")
    emb = policy.action_token_input_embeddings()
    vocab = policy.model.action_vocab
    assert emb.shape == (vocab.num_blocks, vocab.k, policy.model.lm.config.hidden_size)
    row = policy.model.lm.get_input_embeddings().weight[vocab.to_lm(torch.tensor([[0, 0, 5]]))[0, 2]]
    torch.testing.assert_close(emb[2, 5], row.detach())


# ------------------------------------------------------------------------------------------------ saving


def test_save_load_is_strict_and_identical(tiny_policies, tmp_path):
    from safetensors.torch import load_file, save_file

    policy, pre, _, ds = tiny_policies("fast")
    batch = pre(fixed_batch(ds))
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = SaltMinivlaPolicy.from_pretrained(tmp_path / "ckpt")
    assert torch.equal(loaded.predict_action_chunk(batch), policy.predict_action_chunk(batch))
    assert loaded.action_tokenizer.config_dict() == policy.action_tokenizer.config_dict()
    with pytest.raises(ValueError, match="resolved backbones"):
        SaltMinivlaPolicy(loaded.config, action_tokenizer=loaded.action_tokenizer)
    state = load_file(tmp_path / "ckpt" / "model.safetensors")
    state.pop(next(k for k in state if k.startswith("model.projector.")))
    save_file(state, tmp_path / "ckpt" / "model.safetensors")
    with pytest.raises(RuntimeError, match="projector"):
        SaltMinivlaPolicy.from_pretrained(tmp_path / "ckpt")


def reload_and_compare_actions(ckpt, policy, pre, post, ds):
    """``(policy, pre, post)`` reloaded from ``ckpt``: their actions on a fixed batch are the originals, bit for bit."""
    from lerobot_salt.policies.salt_minivla import load_salt_minivla_processors

    loaded = SaltMinivlaPolicy.from_pretrained(ckpt)
    pre2, post2 = load_salt_minivla_processors(ckpt, device="cpu")
    raw = fixed_batch(ds)
    torch.testing.assert_close(
        post2(loaded.predict_action_chunk(pre2(raw))),
        post(policy.predict_action_chunk(pre(raw))),
        rtol=0,
        atol=0,
    )
    return loaded, pre2, post2


def test_checkpoint_from_before_the_policy_network_split_loads_identically(tiny_policies, tmp_path):
    """A checkpoint of the pre-split layout (network keys at the top level: ``lm.*``, ``vision.*``, ...; a
    preprocessor with a ``salt_action_tokenizer`` step) loads with identical actions and loss."""
    import json

    from safetensors.torch import load_file, save_file

    from lerobot_salt.tokenizers.processor import SaltActionTokenizerProcessorStep

    policy, pre, post, ds = tiny_policies("fast")
    ckpt = tmp_path / "old"
    policy.save_pretrained(ckpt)
    old_pre = type(pre)(
        steps=[
            *pre.steps[:3],
            SaltActionTokenizerProcessorStep(tokenizer=policy.action_tokenizer),
            *pre.steps[3:],
        ],
        name=pre.name,
    )
    old_pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)
    state = load_file(ckpt / "model.safetensors")
    assert any(k.startswith("model.lm.") for k in state)
    legacy = {k.removeprefix("model."): v for k, v in state.items()}
    assert {k.split(".")[0] for k in legacy} == {"action_tokenizer", "vision", "projector", "lm"}
    save_file(legacy, ckpt / "model.safetensors", metadata={"format": "pt"})
    steps = [s["registry_name"] for s in json.loads((ckpt / "policy_preprocessor.json").read_text())["steps"]]
    assert "salt_action_tokenizer" in steps
    loaded, pre2, post2 = reload_and_compare_actions(ckpt, policy, pre, post, ds)
    raw = fixed_batch(ds)
    loaded.train(), policy.train()
    assert float(loaded.forward(pre2(raw))[0].detach()) == float(policy.forward(pre(raw))[0].detach())
    policy.eval()


def test_saved_policy_needs_no_tokenizer_backbone_or_lm_directory(tiny_policies, tmp_path):
    """Point every source path of a saved policy nowhere: it still reloads and acts identically."""
    import json

    policy, pre, post, ds = tiny_policies("vqvae")
    ckpt = tmp_path / "ckpt"
    policy.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)
    config = json.loads((ckpt / "config.json").read_text())
    config.update(
        action_tokenizer="/gone/tokenizer", vision_backbones=["/gone/a", "/gone/b"], lm_backbone="/gone/lm"
    )
    (ckpt / "config.json").write_text(json.dumps(config))
    spec = json.loads((ckpt / "policy_preprocessor.json").read_text())
    for step in spec["steps"]:
        if step.get("registry_name") == "salt_minivla_prompt":
            step["config"]["lm_tokenizer"] = "/gone/lm"
    (ckpt / "policy_preprocessor.json").write_text(json.dumps(spec))
    validate_salt_minivla_processors(*reload_and_compare_actions(ckpt, policy, pre, post, ds))


def test_gradient_checkpointing_and_frozen_towers(policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir):
    policy, pre, _, ds = make_tiny_policy(
        "bin",
        policy_dataset,
        tokenizer_dirs,
        vision_dirs,
        tiny_lm_dir,
        gradient_checkpointing=True,
        freeze_vision_backbone=True,
    )
    assert policy.model.lm.is_gradient_checkpointing
    assert not any(p.requires_grad for p in policy.model.vision.parameters())
    policy.train()
    loss, _ = policy.forward(pre(fixed_batch(ds)))
    loss.backward()
    assert all(p.grad is None for p in policy.model.vision.parameters())
    assert policy.model.projector.mlp[0].weight.grad.abs().sum() > 0


def test_validate_processors_names_what_was_lost(tiny_policies):
    from lerobot.processor import NormalizerProcessorStep

    policy, pre, post, _ = tiny_policies("bin")
    validate_salt_minivla_processors(policy, pre, post)
    norm = next(s for s in pre.steps if isinstance(s, NormalizerProcessorStep))
    saved = norm.stats
    norm.stats = {k: v for k, v in saved.items() if k != ACTION}
    try:
        with pytest.raises(ValueError, match="no q01/q99 stats"):
            validate_salt_minivla_processors(policy, pre, post)
    finally:
        norm.stats = saved
    lost = type(pre)(
        steps=[s for s in pre.steps if not isinstance(s, SaltMinivlaPromptProcessorStep)], name=pre.name
    )
    with pytest.raises(ValueError, match="lost its salt_minivla_prompt step"):
        validate_salt_minivla_processors(policy, lost, post)


def _episode_actions(ds, episodes):
    """Raw actions of each episode, straight from the parquet files (not through the dataset's indexing)."""
    import numpy as np
    import pyarrow.dataset as pa_ds

    table = pa_ds.dataset(str(ds.root / "data"), format="parquet").to_table(
        columns=["action", "episode_index"]
    )
    actions = np.stack(table.column("action").to_numpy(zero_copy_only=False)).astype(np.float64)
    ep = table.column("episode_index").to_numpy()
    return {e: actions[ep == e] for e in episodes}


def _frames_of(ds, episodes):
    meta = ds.meta.episodes
    rows = {int(e): i for i, e in enumerate(meta["episode_index"])}
    return [
        f
        for e in episodes
        for f in range(int(meta[rows[e]]["dataset_from_index"]), int(meta[rows[e]]["dataset_to_index"]))
    ]


def test_evaluate_policy_on_dataset_against_direct_computation(distinct_policies):
    """``baseline_l1`` and ``action_l1`` equal |prediction - truth| averaged over the real steps only (frame f's
    chunk is steps f..f+7 of its episode; steps past the end are padding and must not count)."""
    import numpy as np
    from torch.utils.data import default_collate

    policy, pre, post, ds = distinct_policies("vqvae")
    result = evaluate_policy_on_dataset(policy, pre, post, ds, episodes=[6, 7], batch_size=8)
    assert result["frames"] == 32 and result["episodes"] == [6, 7] and result["invalid_chunks"] == 0
    assert result["decode_steps_per_chunk"] == 7
    truth = _episode_actions(ds, (6, 7))
    mean = np.asarray(ds.meta.stats[ACTION]["mean"], dtype=np.float64)
    frames = _frames_of(ds, (6, 7))
    predicted = []
    for i in range(0, len(frames), 8):  # the same frames, in the same batches, through the policy directly
        batch = default_collate([ds[f] for f in frames[i : i + 8]])
        predicted.append(post(policy.predict_action_chunk(pre(batch))).double().numpy())
    predicted = np.concatenate(predicted)  # (32, 8, 7)
    err, base = [], []
    for k, (e, f) in enumerate((e, f) for e in (6, 7) for f in range(16)):
        real = truth[e][f : f + 8]  # (<= 8, 7): only the steps inside the episode
        err.append(np.abs(predicted[k, : len(real)] - real))
        base.append(np.abs(mean - real))
    err, base = np.concatenate(err), np.concatenate(base)
    assert len(err) == sum(min(8, 16 - f) for f in range(16)) * 2  # 200 real steps of 256
    assert result["baseline_l1"] == pytest.approx(float(base.mean()), rel=1e-5)
    assert result["baseline_l1_per_dim"] == pytest.approx(base.mean(axis=0).tolist(), rel=1e-5)
    assert result["action_l1"] == pytest.approx(float(err.mean()), rel=1e-5)
    assert result["action_l1_per_dim"] == pytest.approx(err.mean(axis=0).tolist(), rel=1e-5)
    # Scoring the 56 padded steps too (LeRobot repeats the last action there) would move action_l1 by > 1%.
    padded = np.concatenate(
        [np.abs(predicted[k] - truth[e][np.minimum(np.arange(f, f + 8), 15)]) for k, (e, f) in
         enumerate((e, f) for e in (6, 7) for f in range(16))]
    )  # fmt: skip
    assert abs(float(padded.mean()) - float(err.mean())) > 0.01 * float(err.mean())


def test_evaluate_token_accuracy_counts_real_tokens_only(distinct_policies):
    """``token_accuracy`` = correct / real target tokens, against the teacher-forced argmax computed here; FAST's
    rows have different lengths, so padded positions exist and would change the value if they were counted."""
    from torch.utils.data import default_collate

    policy, pre, post, ds = distinct_policies("fast")
    result = evaluate_policy_on_dataset(policy, pre, post, ds, episodes=[5], batch_size=8)
    frames = _frames_of(ds, (5,))
    correct = real = everywhere = positions = 0
    for i in range(0, len(frames), 8):
        batch = pre(default_collate([ds[f] for f in frames[i : i + 8]]))
        targets, mask = policy.action_targets(batch)
        expected = policy.action_tokenizer.encode(
            policy.action_tokenizer.normalize(default_collate([ds[f] for f in frames[i : i + 8]])[ACTION])
        )
        assert torch.equal(
            torch.where(expected.mask, expected.ids, 0),
            torch.where(mask, targets, 0)[:, : expected.ids.shape[1]],
        )
        with torch.no_grad():
            hit = policy.model.teacher_forced_logits(batch, targets, mask).argmax(-1) == targets  # (B, L)
        correct += int(hit[mask].sum())
        real += int(mask.sum())
        everywhere += int(hit.sum())
        positions += mask.numel()
    assert real < positions and correct > 0  # padding exists and some tokens are right: the test has power
    assert result["token_accuracy"] == pytest.approx(correct / real, rel=1e-9)
    assert abs(everywhere / positions - correct / real) > 1e-3


def test_unknown_episode_is_named(tiny_policies):
    policy, pre, post, ds = tiny_policies("bin")
    with pytest.raises(ValueError, match=r"episodes \[99\]"):
        evaluate_policy_on_dataset(policy, pre, post, ds, episodes=[99])
