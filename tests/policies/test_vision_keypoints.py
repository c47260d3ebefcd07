"""``vision_keypoints``: each tower's feature map pooled by a spatial softmax into K (x, y) keypoints."""

from __future__ import annotations

import pytest
import torch

from lerobot_salt.policies.salt_minivla import SaltMinivlaPolicy
from lerobot_salt.policies.salt_minivla.backbones import (
    SpatialSoftmax,
    VisionEncoder,
    build_small_resnet_tower,
    build_vision_tower,
    resolve_vision_backbone,
)
from lerobot_salt.policies.salt_minivla.configuration_salt_minivla import SaltMinivlaConfigError
from tests.policies.conftest import fixed_batch, make_tiny_policy, policy_config


def reload_and_compare_ids(policy: SaltMinivlaPolicy, batch: dict, path) -> SaltMinivlaPolicy:
    """Save ``policy`` (put in eval mode) to ``path`` and reload it; the copy decodes the same ids on ``batch``."""
    policy.eval()
    ids, _ = policy.generate_action_ids(batch)
    policy.save_pretrained(path)
    loaded = SaltMinivlaPolicy.from_pretrained(path)
    assert torch.equal(loaded.generate_action_ids(batch)[0], ids)
    return loaded


def test_spatial_softmax_returns_the_peak_cells_centre_in_minus_one_to_one():
    ssm = SpatialSoftmax(channels=3, keypoints=2)
    with torch.no_grad():  # keypoint 0 scores channel 0, keypoint 1 channel 2; sharp softmax
        ssm.score.weight.zero_()
        ssm.score.bias.zero_()
        ssm.score.weight[0, 0] = 1.0
        ssm.score.weight[1, 2] = 1.0
        ssm.log_temperature.fill_(torch.log(torch.tensor(100.0)))
    fmap = torch.zeros(1, 3, 8, 6)  # 8 rows, 6 columns
    fmap[0, 0, 2, 5] = 1.0  # row 2, column 5 -> x = 1, y = -1 + 2 * 2 / 7
    fmap[0, 2, 7, 0] = 1.0  # bottom-left corner -> (-1, 1)
    out = ssm(fmap)
    assert out.shape == (1, 4)
    torch.testing.assert_close(out[0], torch.tensor([1.0, -1 + 4 / 7, -1.0, 1.0]), atol=1e-4, rtol=0)
    # A flat map weighs every cell equally: the centre.
    torch.testing.assert_close(ssm(torch.zeros(2, 3, 8, 6)), torch.zeros(2, 4), atol=1e-6, rtol=0)


@pytest.fixture(scope="module")
def resnet(tmp_path_factory):
    path = build_small_resnet_tower(tmp_path_factory.mktemp("kp") / "resnet64")
    record = resolve_vision_backbone(str(path))
    return path, record


def test_a_conv_tower_becomes_one_token_of_2k_coordinates_that_follow_the_image(resnet):
    path, record = resnet
    tower = build_vision_tower(str(path), record, -2, load_weights=True)
    encoder = VisionEncoder([tower], [record], keypoints=16).eval()
    assert encoder.num_patches == 1 and encoder.feature_dim == 32 and encoder.grids == [(8, 8)]
    assert not hasattr(encoder, "pos_0")  # coordinates are explicit: no position code
    images = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        feats = encoder(images)
        fmap = tower(pixel_values=(images - 0.5) / 0.25, output_hidden_states=True).hidden_states[-1]
        expected = encoder.spatial_softmax[0](fmap)
    assert feats.shape == (2, 1, 32)
    torch.testing.assert_close(feats[:, 0], expected)
    assert float(feats.abs().max()) <= 1.0
    # A bright square moved across the image moves the keypoints with it (a pure position readout).
    with torch.no_grad():
        encoder.spatial_softmax[0].log_temperature.fill_(3.0)
        left, right = torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 64)
        left[..., 28:36, 4:12] = 1.0
        right[..., 28:36, 52:60] = 1.0
        xs = encoder(torch.cat([left, right]))[:, 0, 0::2]  # (2, K) keypoint x coordinates
    assert float((xs[1] - xs[0]).mean()) > 0.05


def test_a_vit_tower_keypoints_read_its_patch_grid_row_major(vision_dirs):
    record = resolve_vision_backbone(str(vision_dirs[0]))  # the tiny DINOv2 with registers: 4 x 4 patches
    tower = build_vision_tower(str(vision_dirs[0]), record, -2, load_weights=True)
    encoder = VisionEncoder([tower], [record], keypoints=4).eval()
    assert encoder.grids == [(4, 4)] and encoder.feature_dim == 8
    x = torch.rand(2, 3, *record["image_size"])
    with torch.no_grad():
        hidden = tower(pixel_values=x, output_hidden_states=True).hidden_states[-1]
        fmap = encoder._feature_map(tower, x, (4, 4))
    assert fmap.shape == (2, hidden.shape[-1], 4, 4)
    torch.testing.assert_close(fmap[:, :, 1, 3], hidden[:, hidden.shape[1] - 16 + 4 * 1 + 3])


def test_negative_keypoints_are_refused(tokenizer_dirs, vision_dirs, tiny_lm_dir):
    with pytest.raises(SaltMinivlaConfigError, match="vision_keypoints must be >= 0"):
        policy_config(tokenizer_dirs["vqvae"], vision_dirs, tiny_lm_dir, vision_keypoints=-1)


def test_policy_with_keypoints_trains_and_reloads(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    policy, pre, _, ds = make_tiny_policy(
        "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, vision_keypoints=8
    )
    assert policy.model.vision.feature_dim == 2 * 8 * 2  # two fused towers, 8 keypoints each
    batch = pre(fixed_batch(ds))
    prefix, _ = policy.model.embed_prefix(batch)
    prompt = batch["observation.language.tokens"].shape[1]
    assert prefix.shape[1] == len(policy.config.camera_keys) + prompt  # one vision token per camera
    loss, _ = policy.forward(batch)
    loss.backward()
    grad = policy.model.vision.spatial_softmax[0].score.weight.grad
    assert grad is not None and float(grad.abs().sum()) > 0  # the keypoint scores are trained
    loaded = reload_and_compare_ids(policy, batch, tmp_path / "ckpt")
    assert loaded.config.vision_keypoints == 8
    torch.testing.assert_close(
        loaded.model.vision.spatial_softmax[1].score.weight,
        policy.model.vision.spatial_softmax[1].score.weight,
    )


def test_aux_action_head_adds_a_weighted_l1_and_trains_the_vision_path(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    policy, pre, _, ds = make_tiny_policy(
        "vqvae",
        policy_dataset,
        tokenizer_dirs,
        vision_dirs,
        tiny_lm_dir,
        vision_keypoints=4,
        aux_action_weight=0.5,
    )
    batch = pre(fixed_batch(ds))
    loss, metrics = policy.forward(batch)
    targets, mask = policy.action_targets(batch)
    out = policy.model.teacher_forced(batch, targets, mask)
    ce = torch.nn.functional.cross_entropy(out.logits[mask], targets[mask])
    pred = policy.model.aux_action_head(out.aux_input).view(batch["action"].shape)
    real = ~batch["action_is_pad"]
    l1 = (pred - batch["action"]).abs()[real].mean()  # over real steps and every dimension
    torch.testing.assert_close(torch.tensor(metrics["aux_action_l1"]), l1.detach())
    torch.testing.assert_close(loss, ce + 0.5 * l1)
    # Its gradient alone reaches the keypoints (the auxiliary path trains the vision tower).
    policy.zero_grad()
    policy.aux_action_l1(batch, out.aux_input).backward()
    assert float(policy.model.vision.spatial_softmax[0].score.weight.grad.abs().sum()) > 0
    # Decoding ignores the head; the head is saved and reloaded.
    loaded = reload_and_compare_ids(policy, batch, tmp_path / "ckpt")
    assert loaded.config.aux_action_weight == 0.5
    torch.testing.assert_close(
        loaded.model.aux_action_head.mlp[0].weight, policy.model.aux_action_head.mlp[0].weight
    )


def test_without_aux_weight_there_is_no_head_and_the_loss_is_the_cross_entropy(tiny_policies):
    policy, pre, _, ds = tiny_policies("vqvae")
    assert policy.model.aux_action_head is None
    batch = pre(fixed_batch(ds))
    loss, metrics = policy.forward(batch)
    assert "aux_action_l1" not in metrics
    targets, mask = policy.action_targets(batch)
    logits = policy.model.teacher_forced_logits(batch, targets, mask)
    torch.testing.assert_close(loss, torch.nn.functional.cross_entropy(logits[mask], targets[mask]))


def test_negative_aux_weight_is_refused(tokenizer_dirs, vision_dirs, tiny_lm_dir):
    with pytest.raises(SaltMinivlaConfigError, match="aux_action_weight must be >= 0"):
        policy_config(tokenizer_dirs["vqvae"], vision_dirs, tiny_lm_dir, aux_action_weight=-0.1)


def test_aux_decode_executes_the_heads_chunk_from_the_prompt_state(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir
):
    policy, pre, _, ds = make_tiny_policy(
        "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, aux_action_weight=1.0
    )
    policy.eval()
    batch = pre(fixed_batch(ds))
    tokens_chunk = policy.predict_action_chunk(batch)
    targets, mask = policy.action_targets(batch)
    with torch.no_grad():
        state = policy.model.teacher_forced(batch, targets, mask).aux_input  # same position, full forward
        expected = policy.model.aux_action_head(state).view(tokens_chunk.shape)
    policy.config.aux_decode = True
    chunk = policy.predict_action_chunk(batch)
    torch.testing.assert_close(chunk, expected, rtol=1e-4, atol=1e-5)
    assert not torch.allclose(chunk, tokens_chunk)


def test_aux_decode_without_a_head_is_refused(tokenizer_dirs, vision_dirs, tiny_lm_dir):
    with pytest.raises(SaltMinivlaConfigError, match="aux_decode executes the auxiliary head"):
        policy_config(tokenizer_dirs["vqvae"], vision_dirs, tiny_lm_dir, aux_decode=True)


def test_action_head_skip_starts_as_the_plain_policy_and_decodes_consistently(
    policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, tmp_path
):
    plain, pre, _, ds = make_tiny_policy(
        "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, use_state=True, vision_keypoints=4
    )
    skip, _, _, _ = make_tiny_policy(
        "vqvae", policy_dataset, tokenizer_dirs, vision_dirs, tiny_lm_dir, use_state=True, vision_keypoints=4,
        action_head_skip=True, aux_action_weight=1.0,
    )  # fmt: skip
    missing = skip.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert all(k.startswith(("model.action_skip.", "model.aux_action_head.")) for k in missing) and missing
    plain.eval(), skip.eval()
    batch = pre(fixed_batch(ds))
    targets, mask = skip.action_targets(batch)
    with torch.no_grad():  # zero-initialised: exactly the plain policy's logits
        torch.testing.assert_close(
            skip.model.teacher_forced_logits(batch, targets, mask),
            plain.model.teacher_forced_logits(batch, targets, mask),
        )
        prefix, _ = skip.model.embed_prefix(batch)
        feats = skip.model.skip_features(prefix)
    assert feats.shape == (4, 2 * prefix.shape[-1])
    torch.testing.assert_close(feats[:, : prefix.shape[-1]], prefix[:, 0])  # the state token
    torch.testing.assert_close(feats[:, prefix.shape[-1] :], prefix[:, 1])  # one camera, one keypoint token
    with torch.no_grad():  # a trained skip: cached greedy decoding still equals the teacher-forced argmax
        skip.model.action_skip.weight.normal_(0, 0.5, generator=torch.Generator().manual_seed(1))
        ids, mask = skip.generate_action_ids(batch)
        logits = skip.model.teacher_forced_logits(batch, ids, mask)
        assert not torch.equal(ids, plain.generate_action_ids(batch)[0])
    assert torch.equal(torch.where(mask, logits.argmax(-1), 0), ids)
    out = skip.model.teacher_forced(batch, ids, mask)
    assert out.aux_input.shape == (4, 3 * prefix.shape[-1])  # the aux head reads the skip features too
    assert reload_and_compare_ids(skip, batch, tmp_path / "ckpt").config.action_head_skip
