"""salt_minivla with ``use_state``: the proprioceptive state as one extra prefix token."""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import NormalizationMode
from lerobot.utils.constants import OBS_STATE

from lerobot_salt.policies.salt_minivla import SaltMinivlaPolicy
from tests.policies.conftest import fixed_batch, make_distinguishable, make_tiny_policy


@pytest.fixture(scope="module")
def state_policy(policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir):
    policy, pre, post, ds = make_tiny_policy(
        "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, use_state=True
    )
    return make_distinguishable(policy), pre, post, ds


def test_state_is_normalized_mean_std_and_projected_to_one_token(state_policy, tiny_policies):
    policy, pre, _, ds = state_policy
    assert policy.config.normalization_mapping["STATE"] == NormalizationMode.MEAN_STD
    raw = fixed_batch(ds)
    batch = pre(raw)
    stats = ds.meta.stats[OBS_STATE]
    expected = (raw[OBS_STATE] - torch.as_tensor(stats["mean"]).float()) / (
        torch.as_tensor(stats["std"]).float() + 1e-8
    )
    torch.testing.assert_close(batch[OBS_STATE].float(), expected, rtol=1e-5, atol=1e-5)
    prefix, mask = policy.model.embed_prefix(batch)
    plain, plain_mask = tiny_policies("vqvae")[0].model.embed_prefix(tiny_policies("vqvae")[1](raw))
    assert prefix.shape[1] == plain.shape[1] + 1 and bool(mask[:, 0].all())
    torch.testing.assert_close(prefix[:, 0], policy.model.state_projector(batch[OBS_STATE].float()))


def test_the_state_drives_the_output_and_survives_save_load(state_policy, tmp_path):
    policy, pre, _, ds = state_policy
    with torch.no_grad():  # a projector at a scale where the state token moves the argmax
        for p in policy.model.state_projector.parameters():
            p.copy_(torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    batch = pre(fixed_batch(ds))
    ids, _ = policy.generate_action_ids(batch)
    other = {**batch, OBS_STATE: batch[OBS_STATE].roll(1, dims=0)}  # each sample sees another's state
    assert not torch.equal(policy.generate_action_ids(other)[0], ids)
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = SaltMinivlaPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.use_state
    assert torch.equal(loaded.generate_action_ids(batch)[0], ids)


def test_state_bad_input_is_named(state_policy):
    policy, pre, _, ds = state_policy
    batch = pre(fixed_batch(ds))
    with pytest.raises(KeyError, match="use_state=true"):
        policy.predict_action_chunk({k: v for k, v in batch.items() if k != OBS_STATE})
    bad = batch[OBS_STATE].clone()
    bad[2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite values in sample\(s\) \[2\]"):
        policy.predict_action_chunk({**batch, OBS_STATE: bad})
    with pytest.raises(ValueError, match=r"must be \(B, 7\)"):
        policy.predict_action_chunk({**batch, OBS_STATE: batch[OBS_STATE][:, :3]})


def test_without_use_state_the_state_is_ignored(tiny_policies):
    policy, pre, _, ds = tiny_policies("vqvae")
    assert policy.model.state_projector is None
    batch = pre(fixed_batch(ds))
    chunk = policy.predict_action_chunk(batch)
    assert torch.equal(policy.predict_action_chunk({**batch, OBS_STATE: batch[OBS_STATE] * 0 + 5}), chunk)


def test_small_dino_tower_reads_64px_as_64_patches(tmp_path):
    from lerobot_salt.policies.salt_minivla.backbones import (
        VisionEncoder,
        build_small_dino_tower,
        build_vision_tower,
        resolve_vision_backbone,
    )

    path = build_small_dino_tower(tmp_path / "dino64")
    record = resolve_vision_backbone(str(path))
    assert record["image_size"] == [64, 64] and record["image_mean"] == [0.5] * 3
    tower = build_vision_tower(str(path), record, -2, load_weights=True)
    encoder = VisionEncoder([tower], [record])
    assert encoder.num_patches == 64 and encoder.feature_dim == 64
    feats = encoder(torch.rand(2, 3, 64, 64))
    assert feats.shape == (2, 64, 64) and not torch.equal(feats[0], feats[1])
    with pytest.raises(ValueError, match="not a multiple"):
        build_small_dino_tower(tmp_path / "bad", image_size=60)
