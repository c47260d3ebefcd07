"""The open-loop ceilings of the closed-loop env: expert, normalization clipping, tokenizer round trip."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_salt.data.synthetic import SyntheticConfig, episode_rng, episode_verbs, generate_episode
from lerobot_salt.envs.synthetic.replay import replay_success, round_trip
from lerobot_salt.tokenizers.bin import BinConfig, BinTokenizer
from lerobot_salt.tokenizers.normalization import compute_action_stats


@pytest.fixture(scope="module")
def bin_tokenizer() -> BinTokenizer:
    """A 256-bin tokenizer on the actions of 300 generated training episodes (seed 0, no frames)."""
    cfg = SyntheticConfig(num_episodes=300, seed=0)
    actions = np.concatenate(
        [
            generate_episode(episode_rng(0, i), v, cfg, render=False)["action"]
            for i, v in enumerate(episode_verbs(cfg))
        ]
    )
    return BinTokenizer(BinConfig(n_bins=256), stats=compute_action_stats(actions))


def test_expert_replay_succeeds_and_round_trip_modes(bin_tokenizer):
    assert all(replay_success("put", range(3), mode="expert").successes)
    a = np.random.default_rng(0).normal(0, 0.01, (13, 7)).astype(np.float32)
    a[:, 6] = 1.0
    assert round_trip(a, None, "expert") is a
    clipped = round_trip(a, bin_tokenizer, "normalization")
    stats = bin_tokenizer.stats
    q01, q99 = np.asarray(stats.q01), np.asarray(stats.q99)
    np.testing.assert_allclose(clipped[:, :6], np.clip(a, q01, q99)[:, :6], atol=1e-6)
    binned = round_trip(a, bin_tokenizer, "tokenizer")
    assert binned.shape == a.shape
    assert np.abs(binned[:, :6] - clipped[:, :6]).max() <= (q99 - q01)[:6].max() / 256 + 1e-6
    with pytest.raises(ValueError, match="Unknown replay mode"):
        round_trip(a, bin_tokenizer, "perfect")
    with pytest.raises(ValueError, match="needs a tokenizer"):
        round_trip(a, None, "tokenizer")


def test_quantile_clipping_alone_makes_flip_impossible(bin_tokenizer):
    """A flip rolls 2.2-3.0 rad in ~6 steps, beyond the data's q99 per-step roll: clipped, it never flips."""
    assert all(replay_success("flip", range(3), mode="expert").successes)
    clipped = replay_success("flip", range(3), mode="normalization", tokenizer=bin_tokenizer)
    assert not any(clipped.successes)
    assert clipped.failed_checks["outcome:upside_down"] == 3
