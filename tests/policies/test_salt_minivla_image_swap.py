"""The image-swap diagnostic of ``evaluate_policy_on_dataset``: does a policy's output depend on its camera?"""

from __future__ import annotations

import copy
import math

import pytest
import torch

from lerobot_salt.policies.salt_minivla.evaluation import evaluate_policy_on_dataset, swap_images


def test_swap_pairs_every_frame_with_another_episode():
    images = torch.arange(5.0).view(5, 1, 1, 1).expand(5, 3, 2, 2)
    batch = {
        "observation.images.image_0": images,
        "observation.state": torch.arange(5.0)[:, None],
        "episode_index": torch.tensor([3, 3, 4, 4, 5]),
    }
    out = swap_images(batch)
    # k = 1 would pair frame 0 with frame 1 (both episode 3); k = 2 is the smallest shift that never does.
    assert out["observation.images.image_0"][:, 0, 0, 0].tolist() == [2.0, 3.0, 4.0, 0.0, 1.0]
    assert torch.equal(out["observation.state"], batch["observation.state"])  # only the cameras move
    assert swap_images({**batch, "episode_index": torch.tensor([1, 1, 1, 1, 1])}) is None


def test_image_reliance_is_zero_for_a_blind_policy_and_not_for_a_seeing_one(distinct_policies):
    policy, pre, post, ds = distinct_policies("vqvae")
    seeing = evaluate_policy_on_dataset(
        policy, pre, post, ds, episodes=[4, 5, 6, 7], batch_size=32, image_swap=True
    )
    assert math.isfinite(seeing["image_reliance"]) and seeing["image_reliance"] != 0.0  # untrained: small
    assert seeing["action_l1_swapped_images"] == pytest.approx(
        seeing["action_l1"] * (1 + seeing["image_reliance"])
    )
    blind = copy.deepcopy(policy)
    with torch.no_grad():  # the projector maps every image to the same tokens: the camera cannot matter
        for p in blind.model.projector.parameters():
            p.zero_()
    result = evaluate_policy_on_dataset(
        blind, pre, post, ds, episodes=[4, 5, 6, 7], batch_size=32, image_swap=True
    )
    assert result["image_reliance"] == 0.0
    assert all(r == 0.0 or math.isnan(r) for r in result["image_reliance_per_dim"])
    assert len(seeing["image_reliance_per_dim"]) == 7
    assert "image_reliance" not in evaluate_policy_on_dataset(
        blind, pre, post, ds, episodes=[4], batch_size=8
    )
