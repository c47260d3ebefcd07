"""Normalization: exact statistics and maps on hand values, and bad raw input refused at every entry point."""

import numpy as np
import pytest
import torch
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import create_transition
from lerobot.utils.constants import ACTION_TOKENS

from lerobot_salt.tokenizers import BinConfig, BinTokenizer
from lerobot_salt.tokenizers.chunking import Episode, collate_episodes, locate_in_episodes
from lerobot_salt.tokenizers.normalization import (
    ActionStats,
    compute_action_stats,
    normalize_actions,
    unnormalize_actions,
)
from lerobot_salt.tokenizers.processor import SaltActionTokenizerProcessorStep

NAN, INF = float("nan"), float("inf")


def _actions(n: int = 500, seed: int = 0) -> np.ndarray:
    """(n, 7) raw actions: heavy-tailed motion dims and a {0, 1} gripper."""
    rng = np.random.default_rng(seed)
    motion = rng.standard_t(3, size=(n, 6)) * np.array([0.01, 0.02, 0.005, 0.1, 0.05, 0.2])
    gripper = (rng.uniform(size=(n, 1)) < 0.6).astype(np.float64)
    return np.concatenate([motion, gripper], axis=1)


# ------------------------------------------------------------------------------------------- statistics
def test_stats_are_numpys_linear_1st_and_99th_percentiles():
    a = _actions()
    stats = compute_action_stats(a)
    ref = np.quantile(a, [0.01, 0.99], axis=0)  # numpy's default "linear" method
    np.testing.assert_allclose(stats.q01[:6].numpy(), ref[0, :6].astype(np.float32), rtol=1e-6, atol=0)
    np.testing.assert_allclose(stats.q99[:6].numpy(), ref[1, :6].astype(np.float32), rtol=1e-6, atol=0)
    assert stats.q01[6].item() == 0.0 and stats.q99[6].item() == 1.0  # gripper fixed, whatever the data
    assert stats.q01.dtype == stats.q99.dtype == torch.float32 and stats.gripper_dims == (6,)


def test_stats_on_hand_values():
    # 0..100 in each of two dims (the second reversed): the 1st / 99th percentiles are exactly 1 and 99.
    a = np.stack([np.arange(101.0), np.arange(101.0)[::-1] * 2.0 - 50.0], axis=1)
    stats = compute_action_stats(a, gripper_dims=())
    assert stats.q01.tolist() == [1.0, -48.0] and stats.q99.tolist() == [99.0, 148.0]
    # 0, 10, ..., 90 (10 values): q01 = 0 + 0.01 * 9 * 10 = 0.9, q99 = 90 - 0.9 = 89.1 (linear interpolation).
    stats = compute_action_stats(np.arange(0.0, 100.0, 10.0)[:, None], gripper_dims=())
    torch.testing.assert_close(stats.q01, torch.tensor([0.9]), rtol=0, atol=1e-6)
    torch.testing.assert_close(stats.q99, torch.tensor([89.1]), rtol=0, atol=1e-5)


def test_normalize_and_unnormalize_on_hand_values():
    stats = ActionStats(
        q01=torch.tensor([1.0, -2.0, 0.0]), q99=torch.tensor([99.0, 2.0, 1.0]), gripper_dims=(2,)
    )
    raw = torch.tensor(
        [
            [1.0, -2.0, 0.0],  # the quantiles map to -1 / +1; gripper 0 closed -> -1
            [50.0, 0.0, 1.0],  # midpoints -> 0; gripper 1 open -> +1
            [25.5, 1.0, 0.7],  # 2 * 24.5 / 98 - 1 = -0.5, 2 * 3 / 4 - 1 = 0.5; 0.7 > 0.5 -> open
            [200.0, -9.0, 0.5],  # beyond the quantiles: clipped; exactly 0.5 is not open -> closed
        ]
    )
    expected = torch.tensor(
        [[-1.0, -1.0, -1.0], [0.0, 0.0, 1.0], [-0.5, 0.5, 1.0], [1.0, -1.0, -1.0]], dtype=torch.float32
    )
    torch.testing.assert_close(normalize_actions(raw, stats), expected, rtol=0, atol=1e-7)
    back = unnormalize_actions(torch.tensor([[0.5, -0.25, 0.2], [-1.0, 3.0, -0.1]]), stats)
    # (0.5 + 1) * 98 / 2 + 1 = 74.5; (-0.25 + 1) * 4 / 2 - 2 = -0.5; gripper sign -> {0, 1}; 3 is clipped to 1
    torch.testing.assert_close(back, torch.tensor([[74.5, -0.5, 1.0], [1.0, 2.0, 0.0]]), rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    ("q01", "q99", "match"),
    [
        ([0.0, NAN, 0.0], [1.0, 1.0, 1.0], r"q01\[1\] = nan is not finite"),
        ([0.0, 0.0, 0.0], [1.0, INF, 1.0], r"q99\[1\] = inf is not finite"),
        ([0.0, 0.5, 0.0], [1.0, 0.2, 1.0], r"q99\[1\] = 0.2 < q01\[1\] = 0.5"),
        ([0.0, 0.0, 0.5], [1.0, 1.0, 0.5], r"gripper dim 2 has q01 = q99 = 0.5"),
    ],
)
def test_invalid_stats_cannot_be_built(q01, q99, match):
    with pytest.raises(ValueError, match=match):
        ActionStats(q01=torch.tensor(q01), q99=torch.tensor(q99), gripper_dims=(2,))


def test_a_constant_dimension_is_still_valid():
    stats = ActionStats(q01=torch.tensor([3.0, 0.0]), q99=torch.tensor([3.0, 1.0]), gripper_dims=(1,))
    assert normalize_actions(torch.tensor([[3.0, 1.0]]), stats).tolist() == [[-1.0, 1.0]]


# ------------------------------------------------------------------------------------------- bad raw input
STATS = ActionStats(q01=torch.tensor([-0.1] * 6 + [0.0]), q99=torch.tensor([0.1] * 6 + [1.0]))


def _episode(index: int, bad_frame: int | None = None, dim: int = 6, value: float = NAN) -> Episode:
    a = np.zeros((11, 7), dtype=np.float32)
    a[:, 6] = (np.arange(11) < 6).astype(np.float32)
    if bad_frame is not None:
        a[bad_frame, dim] = value
    return Episode(index=index, actions=a, task="t")


@pytest.mark.parametrize(
    ("dim", "value", "match"),
    [
        (6, NAN, r"non-finite value nan in row 4, dim 6"),  # a NaN gripper was "closed"
        (2, INF, r"non-finite value inf in row 4, dim 2"),  # an inf was q99
        (3, -INF, r"non-finite value -inf in row 4, dim 3"),
        (
            6,
            -1.0,
            r"gripper dim 6 = -1 in row 4 is outside the declared gripper range \[0, 1\].*\(g \+ 1\) / 2",
        ),
        (6, 255.0, r"gripper dim 6 = 255 in row 4 is outside the declared gripper range \[0, 1\].*g / 255"),
    ],
)
def test_normalize_refuses_non_finite_and_off_convention_grippers(dim, value, match):
    raw = torch.zeros(9, 7)
    raw[4, dim] = value
    with pytest.raises(ValueError, match=match):
        normalize_actions(raw, STATS)
    with pytest.raises(ValueError, match=match):
        BinTokenizer(BinConfig(), STATS).normalize(raw)
    with pytest.raises(ValueError, match=match.replace("row 4", "row 104")):
        compute_action_stats(np.concatenate([np.zeros((100, 7)), raw.numpy()]))


def test_a_chunk_batch_names_the_chunk_and_step():
    raw = torch.zeros(3, 8, 7)
    raw[2, 5, 6] = 2.0
    with pytest.raises(ValueError, match=r"gripper dim 6 = 2 in row \(2, 5\)"):
        normalize_actions(raw, STATS)


def test_grippers_inside_the_range_and_its_tolerance_pass():
    raw = torch.zeros(4, 7)
    raw[:, 6] = torch.tensor([0.0, 0.3, 0.97, 1.005])  # continuous BridgeV2 commands; float noise
    assert normalize_actions(raw, STATS)[:, 6].tolist() == [-1.0, -1.0, 1.0, 1.0]
    raw[3, 6] = 1.02  # beyond 1% of the range
    with pytest.raises(ValueError, match="gripper dim 6 = 1.02 in row 3"):
        normalize_actions(raw, STATS)


def test_unnormalize_refuses_non_finite_input():
    x = torch.zeros(2, 7)
    x[1, 6] = NAN  # would have come back as gripper 0 (closed)
    with pytest.raises(ValueError, match=r"normalized action: non-finite value nan in row 1, dim 6"):
        unnormalize_actions(x, STATS)


@pytest.mark.parametrize(
    ("dim", "value", "match"),
    [
        (6, NAN, "non-finite value nan in episode 9, frame 7, dim 6"),
        (1, INF, "non-finite value inf in episode 9, frame 7, dim 1"),
        (6, -1.0, "gripper dim 6 = -1 in episode 9, frame 7 is outside"),
        (6, 255.0, "gripper dim 6 = 255 in episode 9, frame 7 is outside"),
    ],
)
def test_collate_names_the_episode_and_frame(dim, value, match):
    eps = [_episode(4), _episode(9, bad_frame=7, dim=dim, value=value)]
    with pytest.raises(ValueError, match=match):
        collate_episodes(eps, STATS, 8)


def test_stats_over_episodes_name_episode_and_frame():
    eps = [_episode(4), _episode(9), _episode(12, bad_frame=10, value=-1.0)]
    with pytest.raises(ValueError, match=r"gripper dim 6 = -1 in episode 12, frame 10 "):
        compute_action_stats(np.concatenate([e.actions for e in eps]), locate=locate_in_episodes(eps))
    locate = locate_in_episodes(eps)
    assert [locate((i,)) for i in (0, 10, 11, 32)] == [
        "episode 4, frame 0",
        "episode 4, frame 10",
        "episode 9, frame 0",
        "episode 12, frame 10",
    ]


# ------------------------------------------------------------------------------------------- pipeline step
def _step_call(action: torch.Tensor, **complementary):
    step = SaltActionTokenizerProcessorStep(tokenizer=BinTokenizer(BinConfig(), STATS))
    return step(create_transition(action=action, complementary_data=complementary))


def test_processor_step_refuses_nan_and_inf_naming_episode_and_frame():
    # The action reaches the step normalized by LeRobot's normalizer, which passes NaN / inf through.
    x = torch.zeros(3, 8, 7)
    x[2, 3, 6] = NAN  # canonicalize would have made it -1: "closed"
    ep, index = torch.tensor([0, 5, 7]), torch.tensor([0, 40, 96])
    with pytest.raises(
        ValueError,
        match=r"non-finite value nan in batch row 2, step 3, dim 6 \(episode 7, dataset index 99\)",
    ):
        _step_call(x, episode_index=ep, index=index)
    x[2, 3, 6] = 1.0
    x[0, 1, 0] = INF  # canonicalize would have clipped it to +1: q99
    with pytest.raises(
        ValueError, match=r"non-finite value inf in batch row 0, step 1, dim 0 \(episode 0, dataset index 1\)"
    ):
        _step_call(x, episode_index=ep, index=index)
    with pytest.raises(ValueError, match=r"batch row 0, step 1, dim 0: NaN"):
        _step_call(x)  # no dataset context: the row and step alone


@pytest.mark.parametrize(("raw", "normalized"), [(-1.0, -3.0), (255.0, 509.0)])
def test_processor_step_refuses_an_off_convention_gripper(raw, normalized):
    x = torch.zeros(2, 8, 7)
    x[1, 6, 6] = normalized  # LeRobot's 2 * (g - 0) / (1 - 0) - 1 of the raw value
    with pytest.raises(
        ValueError,
        match=rf"gripper dim 6 = {raw:g} \(raw; {normalized:g} normalized\) in batch row 1, step 6 \(episode 3\)",
    ):
        _step_call(x, episode_index=torch.tensor([2, 3]))


def test_processor_step_output_is_unchanged_on_valid_input():
    x = torch.rand(4, 8, 7, generator=torch.Generator().manual_seed(0)) * 2.4 - 1.2  # some beyond [-1, 1]
    x[..., 6] = torch.where(x[..., 6] > 0, 1.0, -1.0)
    out = _step_call(x)
    tok = BinTokenizer(BinConfig(), STATS)
    ids = out[TransitionKey.COMPLEMENTARY_DATA][ACTION_TOKENS]
    assert torch.equal(ids, tok.encode(x.clamp(-1, 1)).ids)


def test_stats_quantile_sets_the_bounds_min_max_at_zero():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.normal(0.0, 0.01, (500, 7)), [[0.5, -0.4, 0.0, 1.0, 0.0, 0.0, 0.0]]])
    a[:, 6] = rng.integers(0, 2, len(a))
    wide = compute_action_stats(a, quantile=0.0)
    np.testing.assert_allclose(wide.q01[:6].numpy(), a[:, :6].min(0), rtol=1e-6)
    np.testing.assert_allclose(wide.q99[:6].numpy(), a[:, :6].max(0), rtol=1e-6)
    assert (wide.q01[6].item(), wide.q99[6].item()) == (0.0, 1.0)  # the gripper keeps its fixed range
    # The default is q01 / q99: the one outlier per dim lies outside it and is clipped, but not at min/max.
    default = compute_action_stats(a)
    assert default.q99[0] < 0.1 < wide.q99[0] == pytest.approx(0.5)
    x = torch.tensor(a[-1:], dtype=torch.float32)
    assert normalize_actions(x, default)[0, 0] == 1.0
    np.testing.assert_allclose(
        unnormalize_actions(normalize_actions(x, wide), wide)[0, :6], x[0, :6], atol=1e-6
    )
    with pytest.raises(ValueError, match=r"stats quantile must be in \[0, 0.5\)"):
        compute_action_stats(a, quantile=0.5)
