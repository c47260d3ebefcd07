"""Convolutional vision towers (ResNet) in salt_minivla: feature map -> tokens, truncation by stage, reload."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file, save_file

from lerobot_salt.policies.salt_minivla.backbones import (
    VisionEncoder,
    build_small_resnet_tower,
    build_vision_tower,
    resolve_vision_backbone,
    sincos_2d,
)
from tests.policies.conftest import fixed_batch, make_tiny_policy


@pytest.fixture(scope="module")
def resnet_dir(tmp_path_factory):
    return build_small_resnet_tower(tmp_path_factory.mktemp("resnet") / "resnet64")


def test_resnet_reads_the_second_to_last_stage_as_row_major_tokens(resnet_dir):
    record = resolve_vision_backbone(str(resnet_dir))
    assert record["image_size"] == [64, 64] and record["config"]["depths"] == [1, 1, 1]
    tower = build_vision_tower(str(resnet_dir), record, -2, load_weights=True)
    assert tower.config.depths == [1, 1] and tower.config.hidden_sizes == [32, 64]  # stage 3 never built
    encoder = VisionEncoder([tower], [record]).eval()
    assert encoder.num_patches == 64 and encoder.feature_dim == 64  # stride 8: 8 x 8 tokens of 64 channels
    images = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        feats = encoder(images)
        fmap = tower(pixel_values=(images - 0.5) / 0.25, output_hidden_states=True).hidden_states[-1]
    assert fmap.shape == (2, 64, 8, 8)
    # Token k = map cell (k // 8, k % 8) plus that cell's position code.
    pos = sincos_2d(8, 8, 64)
    torch.testing.assert_close(feats[:, 8 * 3 + 5], fmap[:, :, 3, 5] + pos[8 * 3 + 5])
    # A local change of the image moves only the tokens whose receptive field holds it.
    moved = images.clone()
    moved[:, :, :8, :8] = 1.0
    with torch.no_grad():
        delta = (encoder(moved) - feats).abs().sum(-1)[0]
    assert delta[0] > 0 and delta[63] == 0
    with pytest.raises(ValueError, match="out of range for a 3-stage vision tower"):
        build_vision_tower(str(resnet_dir), record, -4, load_weights=True)


def test_a_policy_on_a_resnet_tower_trains_and_reloads(
    resnet_dir, policy_dataset, tokenizer_dirs, tiny_lm_dir, tmp_path
):
    policy, pre, _, ds = make_tiny_policy(
        "vqvae", policy_dataset, tokenizer_dirs, [str(resnet_dir)], tiny_lm_dir
    )
    batch = pre(fixed_batch(ds))
    loss, _ = policy.forward(batch)
    loss.backward()
    grads = [p.grad for n, p in policy.named_parameters() if "vision" in n and p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)  # the tower learns through the LM
    policy.eval()
    with torch.no_grad():
        chunk = policy.predict_action_chunk(batch)
    policy.save_pretrained(tmp_path / "ckpt")
    weights = load_file(tmp_path / "ckpt" / "model.safetensors")
    assert any("running_mean" in k for k in weights)  # BatchNorm statistics are saved with the weights
    save_file(weights, tmp_path / "ckpt" / "model.safetensors")
    type(policy).from_pretrained(tmp_path / "ckpt")
    loaded = type(policy).from_pretrained(tmp_path / "ckpt").eval()
    with torch.no_grad():
        torch.testing.assert_close(loaded.predict_action_chunk(batch), chunk)


def test_sincos_2d_codes_rows_and_columns():
    pos = sincos_2d(4, 6, 8)  # 2 frequencies per half: [sin r, sin r/10, cos r, cos r/10 | same for columns]
    assert pos.shape == (24, 8)
    torch.testing.assert_close(
        pos[6 * 2 + 3, :4], torch.cat([torch.tensor([2.0, 0.2]).sin(), torch.tensor([2.0, 0.2]).cos()])
    )
    torch.testing.assert_close(
        pos[6 * 2 + 3, 4:], torch.cat([torch.tensor([3.0, 0.3]).sin(), torch.tensor([3.0, 0.3]).cos()])
    )
    assert len({tuple(row.tolist()) for row in pos}) == 24  # every cell has its own code
    with pytest.raises(ValueError, match="divisible by 4"):
        sincos_2d(2, 2, 6)
