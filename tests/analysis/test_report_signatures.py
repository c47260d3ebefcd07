"""Motion-signature features (report section 4): the set, hand-computed values, edge cases, bad input, the docs."""

import re
from pathlib import Path

import numpy as np
import pytest

from lerobot_salt.analysis.report_signatures import (
    FAMILIES,
    FEATURE_NAMES,
    FEATURES,
    FIRST_FEATURE_NAMES,
    feature_matrix,
    motion_features,
)


def _features(a: np.ndarray) -> dict[str, float]:
    return dict(zip(FEATURE_NAMES, motion_features(a), strict=True))


def _check(f: dict[str, float], expect: dict[str, float]) -> None:
    for k, v in expect.items():
        assert f[k] == pytest.approx(v, abs=1e-6), k


def _episode(xyz, gripper=None, rot=None) -> np.ndarray:
    xyz = np.asarray(xyz, dtype=float)
    a = np.zeros((len(xyz), 7))
    a[:, :3] = xyz
    a[:, 6] = 1.0 if gripper is None else gripper
    if rot is not None:
        a[:, 3:6] = rot
    return a


def test_the_set_is_63_features_in_eight_families_and_keeps_the_first_28():
    assert len(FEATURES) == 63 and len(set(FEATURE_NAMES)) == 63
    assert FAMILIES == (
        "displacement",
        "path",
        "speed",
        "height",
        "rotation",
        "gripper",
        "direction",
        "timing",
    )
    counts = {fam: sum(1 for f, _ in FEATURES if f == fam) for fam in FAMILIES}
    assert counts == {"displacement": 8, "path": 8, "speed": 9, "height": 7, "rotation": 9, "gripper": 8,
                      "direction": 7, "timing": 7}  # fmt: skip
    # features are grouped by family (one contiguous block each), the first 28 kept in their old order
    assert [f for f, _ in FEATURES] == [fam for fam in FAMILIES for _ in range(counts[fam])]
    assert len(FIRST_FEATURE_NAMES) == 28
    assert sorted(FIRST_FEATURE_NAMES, key=FEATURE_NAMES.index) == list(FIRST_FEATURE_NAMES)


def test_a_straight_line_with_a_bell_speed_profile():
    # five steps along (1, 2, 2) / 3 of lengths 1, 2, 3, 2, 1 (x 0.01): positions on one line from the start
    s = np.array([1, 2, 3, 2, 1]) * 0.01
    f = _features(_episode(s[:, None] * np.array([1, 2, 2]) / 3))
    _check(f, {
        "straightness": 1, "linearity": 1, "out_of_plane": 0, "mean_turn_angle": 0,
        "reversals_x": 0, "reversals_y": 0, "reversals_z": 0, "return_ratio": 0, "max_excursion": 0.09,
        "extent_x": 0.03, "extent_y": 0.06,
        "speed_peaks": 1, "peak_to_mean": 0.03 / 0.018, "mean_abs_accel": 0.01,
        "time_to_half_peak": 1 / 4,  # the first step of at least 0.015 is step 1 of 0..4
        "end_speed_ratio": 0.015 / 0.018,  # the last ceil(5 / 4) = 2 steps
        "travel_share_y": 0.4, "travel_share_z": 0.4, "approach_dz": 2 / 3, "departure_dz": 2 / 3,
        # h_k = (0, 1, 3, 6, 8, 9) x 0.02 / 3: mean 27 / 6 x 0.02 / 3 = 0.03, top at k = 5 of T = 5
        "mean_height": 0.03, "top_time": 1, "descent_after_top": 0, "ascent_after_bottom": 0.06,
        "motion_onset": 0, "motion_end": 1, "pause_count": 0,
        "release_time": 1, "longest_grasp": 0, "closed_dz": 0, "closed_path_share": 0,
    })  # fmt: skip


def test_an_l_shaped_path_turns_once_by_a_right_angle():
    f = _features(_episode([[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0]]))
    # positions (0,0) (1,0) (2,0) (2,1) (2,2): var x = var y = 0.64, cov 0.36 -> eigenvalues 1.0, 0.28, 0
    _check(f, {
        "mean_turn_angle": np.pi / 6, "linearity": 1 / 1.28, "out_of_plane": 0, "extent_x": 2, "extent_y": 2,
        "max_excursion": np.sqrt(8), "return_ratio": 0, "straightness": np.sqrt(8) / 4, "travel_share_y": 0.5,
        "approach_dz": 0, "speed_peaks": 1, "mean_abs_accel": 0, "end_speed_ratio": 1, "peak_to_mean": 1,
    })  # fmt: skip


def test_a_sine_oscillation_reverses_at_each_zero_crossing():
    # x_t = sin(pi (t + 0.5) / 10), t = 0..39: four half periods -> 3 reversals, 4 speed humps, back at the start
    t = np.arange(40)
    x = 0.01 * np.sin(np.pi * (t + 0.5) / 10)
    yaw = 0.05 * np.sign(np.sin(np.pi * (t + 0.5) / 20))  # two half periods of yaw -> 1 reversal
    f = _features(_episode(np.column_stack([x, 0 * x, 0 * x]), rot=np.column_stack([0 * x, 0 * x, yaw])))
    _check(f, {
        "reversals_x": 3, "reversals_y": 0, "reversals_z": 0, "yaw_reversals": 1, "speed_peaks": 4,
        "mean_turn_angle": 3 * np.pi / 39,  # 3 of the 39 consecutive pairs flip direction
        "linearity": 1, "return_ratio": 1, "net_dx": 0, "pause_count": 0, "pause_fraction": 0,
        "path_yaw": 2.0, "net_yaw": 0, "rotation_straightness": 0, "path_roll": 0,
    })  # fmt: skip
    # a ripple under 10% of the largest step is not a reversal
    x2 = np.where(np.arange(40) < 20, 0.01, 0.0) + 0.0005 * (-1) ** t
    assert _features(_episode(np.column_stack([x2, 0 * x2, 0 * x2])))["reversals_x"] == 0


def test_two_strokes_with_a_pause_between():
    # stroke 1 along +x, a stop, stroke 2 along +z; idle first and last steps
    s = np.array([0, 1, 2, 1, 0, 0, 1, 2, 1, 0]) * 0.01
    xyz = np.zeros((10, 3))
    xyz[:5, 0], xyz[5:, 2] = s[:5], s[5:]
    f = _features(_episode(xyz))
    _check(f, {
        "speed_peaks": 2, "pause_count": 1, "pause_fraction": 0.4, "motion_onset": 1 / 9, "motion_end": 8 / 9,
        "mean_turn_angle": 0,  # the turn happens across the pause, between no two consecutive active steps
        "approach_dz": 0, "departure_dz": 1, "time_to_half_peak": 1 / 9, "top_time": 0.9,  # h_9 = h_10 = 0.04, the first max
        "travel_share_z": 0.5, "out_of_plane": 0,
    })  # fmt: skip


def test_gripper_timing_of_a_pick_and_lift():
    # T = 10: open 0..2, closed 3..6 (lifting 1 cm per step on 4..6), open 7..9; x moves 1 cm on 0..2 and 7..9
    g = np.array([1, 1, 1, 0, 0, 0, 0, 1, 1, 1], dtype=float)
    xyz = np.zeros((10, 3))
    xyz[[0, 1, 2, 7, 8, 9], 0] = 0.01
    xyz[[4, 5, 6], 2] = 0.01
    f = _features(_episode(xyz, gripper=g))
    _check(f, {
        "first_close_time": 3 / 9, "release_time": 7 / 9, "longest_grasp": 0.4, "closed_fraction": 0.4,
        "transitions": 2, "closed_dz": 0.03, "closed_path_share": 1 / 3, "ends_open": 1,
        "pause_count": 1, "descent_after_top": 0, "ascent_after_bottom": 0.03,
    })  # fmt: skip
    # two grasps (1..2 and 5..8): the release is the first reopening, the longest grasp the second one
    g2 = np.array([1, 0, 0, 1, 1, 0, 0, 0, 0, 1], dtype=float)
    f2 = _features(_episode(xyz, gripper=g2))
    _check(f2, {"first_close_time": 1 / 9, "release_time": 3 / 9, "longest_grasp": 0.4, "transitions": 4,
                "closed_dz": 0.02})  # fmt: skip


@pytest.mark.parametrize(
    ("speeds", "peaks"),
    [([2, 2, 3], 1), ([1, 2, 2, 1], 1), ([3, 3, 3], 1), ([1, 3, 1, 3, 1], 2), ([1, 3, 2.5, 3, 1], 2),
     ([4, 1, 1, 4], 2), ([4, 1.5, 1.9, 1.6, 4], 2), ([4, 2.1, 2.5, 2.2, 4], 3)],
)  # fmt: skip
def test_speed_peaks_count_a_plateau_once_and_only_peaks_of_half_the_top(speeds, peaks):
    # steps along x: speed = the step length; a peak counts from 0.5 x the top speed (here 2 of 4)
    xyz = np.zeros((len(speeds), 3))
    xyz[:, 0] = speeds
    assert _features(_episode(xyz))["speed_peaks"] == peaks


def test_reversals_skip_small_steps_between_significant_ones():
    # x steps +1, -0.05 (under 10% of 1: skipped), +1, -1, 0, -1, +0.5 -> signs + + - - + -> 2 reversals
    x = np.array([1, -0.05, 1, -1, 0, -1, 0.5])
    f = _features(_episode(np.column_stack([x, 0 * x, -x])))
    assert (f["reversals_x"], f["reversals_z"], f["reversals_y"]) == (2, 2, 0)


@pytest.mark.parametrize("gripper", [0.0, 1.0, 0.3])
def test_edge_cases_have_their_documented_values(gripper):
    one = _features(_episode([[0.01, 0, 0]], gripper=gripper))
    assert all(np.isfinite(list(one.values())))
    _check(one, {
        "straightness": 1, "linearity": 1, "out_of_plane": 0, "mean_turn_angle": 0, "speed_peaks": 1,
        "time_to_half_peak": 0, "mean_abs_accel": 0, "end_speed_ratio": 1, "top_time": 0, "motion_onset": 0,
        "motion_end": 0, "pause_count": 0, "return_ratio": 0, "duration": 1, "mean_abs_jerk": 0,
    })  # fmt: skip
    still = _features(_episode(np.zeros((5, 3)), gripper=gripper))
    assert all(np.isfinite(list(still.values())))
    _check(still, {
        "straightness": 0, "linearity": 0, "out_of_plane": 0, "return_ratio": 0, "max_excursion": 0,
        "speed_peaks": 0, "peak_to_mean": 0, "time_to_half_peak": 1, "end_speed_ratio": 0, "top_time": 0,
        "motion_onset": 1, "motion_end": 0, "pause_count": 0, "pause_fraction": 1, "mean_turn_angle": 0,
        "approach_dz": 0, "departure_dz": 0, "travel_share_y": 0, "travel_share_z": 0, "closed_path_share": 0,
        "rotation_straightness": 0, "yaw_reversals": 0, "release_time": 1, "closed_dz": 0,
    })  # fmt: skip
    closed = gripper < 0.5
    _check(still, {"closed_fraction": float(closed), "first_close_time": 0.0 if closed else 1.0,
                   "longest_grasp": float(closed), "transitions": 0, "ends_open": float(not closed)})  # fmt: skip


def test_feature_matrix_names_the_episode_of_bad_input():
    good = _episode(np.ones((3, 3)) * 0.01)
    x = feature_matrix([good, good[:1]], episode_ids=[4, 9])
    assert x.shape == (2, 63) and np.isfinite(x).all()
    with pytest.raises(ValueError, match=r"^episode 9: motion features need actions of shape \(T >= 1, 7\)"):
        feature_matrix([good, good[:0]], episode_ids=[4, 9])
    bad = good.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match=r"^episode 7, frame 2: action\[4\] is nan$"):
        feature_matrix([good, bad], episode_ids=[3, 7])


def test_docs_table_lists_every_feature_in_order():
    text = (Path(__file__).parents[2] / "docs" / "report.md").read_text()
    rows = re.findall(r"^\| (\w+) \| `(\w+)` \| .+ \| .+ \|$", text, flags=re.M)
    assert [tuple(r) for r in rows] == list(FEATURES)
