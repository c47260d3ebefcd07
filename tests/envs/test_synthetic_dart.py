"""Corrective (DART) demonstrations of the synthetic world: the tracking expert, the noise, the dataset, bad input."""

import io
import json
import sys
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from lerobot_salt.data.synthetic import (
    ACTION_KEY,
    IMAGE_KEY,
    STATE_KEY,
    SyntheticConfig,
    episode_rng,
    episode_verbs,
    generate_episode,
    generator_config,
    make_dataset,
    plan_episode,
    render_frames,
)
from lerobot_salt.data.verbs import VerbLabels
from lerobot_salt.envs.synthetic.dart import (
    DART_STREAM,
    TrackingExpert,
    collect_episodes,
    dart_rng,
    measure,
    parse_levels,
)
from lerobot_salt.envs.synthetic.episodes import expert_actions
from lerobot_salt.envs.synthetic.world import run_actions

# 18 episodes, every verb once, 8 px.
CFG = SyntheticConfig(num_episodes=18, seed=3, image_size=8, num_workers=0, min_episodes_per_verb=1)
DART = replace(CFG, dart_xyz=0.003, dart_rot=0.02)


def _episodes(root):
    """Per episode index: state, action (F, 7) float32 and frames (F, H, W, 3) uint8 as written."""
    table = pq.read_table(next((root / "data").glob("chunk-*/file-*.parquet"))).to_pydict()
    ep_col = np.array(table["episode_index"])
    out = {}
    for i in np.unique(ep_col):
        rows = np.flatnonzero(ep_col == i)
        out[int(i)] = {
            STATE_KEY: np.array([table[STATE_KEY][r] for r in rows], dtype=np.float32),
            ACTION_KEY: np.array([table[ACTION_KEY][r] for r in rows], dtype=np.float32),
            IMAGE_KEY: np.stack(
                [np.asarray(Image.open(io.BytesIO(table[IMAGE_KEY][r]["bytes"]))) for r in rows]
            ),
        }
    return out


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    return make_dataset(CFG, tmp_path_factory.mktemp("dart") / "scripted")


@pytest.fixture(scope="module")
def dart(tmp_path_factory):
    return make_dataset(DART, tmp_path_factory.mktemp("dart") / "dart")


def test_zero_noise_is_the_scripted_dataset_bit_for_bit(scripted):
    """The tracking expert run without noise records exactly the written scripted episodes, every verb."""
    written = _episodes(scripted)
    episodes, meta = collect_episodes(CFG, episode_verbs(CFG))  # dart_xyz = dart_rot = 0
    assert len(episodes) == len(written) == 18
    assert len({ep["verb"] for ep in episodes}) == 18
    assert meta["first_run_success"] >= 17 / 18  # the script's own rate (~99%)
    for i, ep in enumerate(episodes):
        for key in (STATE_KEY, ACTION_KEY):
            assert ep[key].dtype == np.float32
            assert ep[key].tobytes() == written[i][key].tobytes(), f"episode {i} ({ep['verb']}) {key}"
        frames = np.stack([np.asarray(im) for im in render_frames(ep, CFG.image_size)])
        np.testing.assert_array_equal(frames, written[i][IMAGE_KEY], err_msg=f"episode {i} frames")


def test_noise_changes_the_observations_and_records_the_tracking_expert(scripted, dart):
    """Noisy runs: same schema, labels, tasks; states off the script; actions = the expert from the saved state."""
    clean, noisy = _episodes(scripted), _episodes(dart)
    meta = json.loads((dart / "meta" / "synthetic.json").read_text())
    assert meta["config"]["dart_xyz"] == 0.003 and meta["dart"]["episode_draw"] == [0] * 18
    for name in ("info.json",):
        a, b = (json.loads((r / "meta" / name).read_text()) for r in (scripted, dart))
        assert a["features"] == b["features"] and a["fps"] == b["fps"] and a["total_episodes"] == 18
    assert VerbLabels.load(dart).episodes == VerbLabels.load(scripted).episodes
    tasks = [pq.read_table(r / "meta" / "tasks.parquet").to_pandas().index.tolist() for r in (scripted, dart)]
    assert tasks[0] == tasks[1]
    low, high = (np.array(meta["dart"]["action_bounds"][k]) for k in ("low", "high"))
    residuals, moved = [], []
    for i, verb in enumerate(episode_verbs(DART)):
        state, action = noisy[i][STATE_KEY], noisy[i][ACTION_KEY]
        assert state.shape == clean[i][STATE_KEY].shape  # the plan's length
        plan = plan_episode(episode_rng(DART.seed, i), verb, DART)
        ref = np.array(run_actions(plan["scene"], plan["start"], expert_actions(plan)).traj.ee)
        np.testing.assert_array_equal(state[0], clean[i][STATE_KEY][0])  # the same start
        moved.append(np.abs(state[1:, :3] - clean[i][STATE_KEY][1:, :3]).max())
        # The recorded action is the tracking expert's, recomputed from the saved (float32) state.
        want = np.clip(plan[ACTION_KEY][:, :6] + ref[: len(state)] - state[:, :6], low, high)
        np.testing.assert_allclose(action[:, :6], want, rtol=0, atol=2e-6, err_msg=f"episode {i}")
        np.testing.assert_array_equal(action[:, 6], plan[ACTION_KEY][:, 6])  # the gripper as planned
        # Where nothing was clipped, it is the delta back to the script's next pose.
        free = (want > low + 1e-9) & (want < high - 1e-9)
        back = ref[1 : len(state) + 1] - state[:, :6]
        np.testing.assert_allclose(action[:, :6][free], back[free], rtol=0, atol=2e-6)
        # The observation after each step is the state + the clean action + that step's noise.
        kicks = dart_rng(DART.seed, i, 0).normal(0.0, 1.0, size=(len(state), 6)) * ([0.003] * 3 + [0.02] * 3)
        seen = state[1:, :6] - state[:-1, :6] - action[:-1, :6]
        keep = state[1:, 2] > 0.0031  # not clamped at the table
        np.testing.assert_allclose(
            seen[keep][:, [0, 1, 3, 4, 5]], kicks[:-1][keep][:, [0, 1, 3, 4, 5]], atol=2e-6
        )
        residuals.append(seen[keep] - kicks[:-1][keep])
    assert np.median(moved) > 0.003  # observations are not the script's (3 mm noise per step)
    assert np.abs(np.concatenate(residuals)[:, [0, 1]]).max() < 2e-6
    # The bounds are the scripted data's: every DART action lies within the scripted dataset's range.
    stats = [json.loads((r / "meta" / "stats.json").read_text())[ACTION_KEY] for r in (scripted, dart)]
    assert np.all(np.array(stats[1]["min"]) >= np.array(stats[0]["min"]) - 1e-7)
    assert np.all(np.array(stats[1]["max"]) <= np.array(stats[0]["max"]) + 1e-7)
    assert DART_STREAM == 5


def test_executed_noisy_expert_still_succeeds_on_most_episodes():
    """At 3 mm / 0.02 rad the executed run succeeds on most episodes of put, pick up, close, fold; at 1 cm less.

    Measured on these 32 episodes (the first 8 per verb of the 400-episode seed-0 dataset): 3 mm 31/32, 1 cm
    22/32 (``grasped`` fails: a kick at the grasp step moves the fingers off the object); on the first 30 per
    verb (88 episodes): 87/88 and 49/88.
    """
    cfg = SyntheticConfig(num_episodes=400, seed=0)
    result = measure(cfg, ["put", "pick up", "close", "fold"], 8, [(0.003, 0.02), (0.01, 0.06)])
    small = sum(r["0.003:0.02"]["success"] * r["0.003:0.02"]["episodes"] for r in result.values())
    large = sum(r["0.01:0.06"]["success"] * r["0.01:0.06"]["episodes"] for r in result.values())
    assert all(r["0.003:0.02"]["episodes"] == 8 for r in result.values())
    assert round(small) >= 29  # >= 90%
    assert round(large) <= 25  # <= 80%
    assert result["pick up"]["0.01:0.06"]["failed"].get("manner:grasped", 0) >= 1
    assert all(r["0.003:0.02"]["deviation"] > 0.002 for r in result.values())


def test_success_only_redraws_then_keeps_the_script():
    """push's noisy runs fail its straight-stroke check: redrawn, then the noise-free episode is kept."""
    cfg = SyntheticConfig(
        num_episodes=6, seed=5, verbs=["push", "put"], min_episodes_per_verb=2, dart_xyz=0.003,
        dart_rot=0.02, dart_success_only=True, dart_tries=2,
    )  # fmt: skip
    verbs = episode_verbs(cfg)
    episodes, meta = collect_episodes(cfg, verbs)
    rows = meta["per_verb"]
    assert sum(r["episodes"] for r in rows.values()) == 6
    assert sum(r["noise_free"] for r in rows.values()) == meta["episode_draw"].count(-1) >= 1
    for i, (ep, draw) in enumerate(zip(episodes, meta["episode_draw"], strict=True)):
        assert ep["verdict"]["success"] or draw == -1
        if draw == -1:  # the scripted episode, bit for bit
            ref = generate_episode(episode_rng(cfg.seed, i), verbs[i], cfg, render=False)
            assert ep[STATE_KEY].tobytes() == ref[STATE_KEY].tobytes()
            assert ep[ACTION_KEY].tobytes() == ref[ACTION_KEY].tobytes()
    assert meta["kept_success"] >= meta["first_run_success"]


def test_tracking_expert_refuses_bounds_that_cut_the_script():
    plan = plan_episode(episode_rng(0, 1), "put")
    with pytest.raises(ValueError, match="exclude the plan's own action"):
        TrackingExpert(plan, np.full(6, -0.001), np.full(6, 0.001))


def test_scripted_config_keeps_the_earlier_generator_config():
    assert not any(k.startswith("dart") for k in generator_config(CFG))
    assert generator_config(DART)["dart_rot"] == 0.02


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dart_xyz": -0.001}, "`dart_xyz` is the std"),
        ({"dart_xyz": float("nan")}, "`dart_xyz` is the std"),
        ({"dart_xyz": 3.0}, r"in \[0, 0.05\]"),
        ({"dart_rot": 2.0}, r"`dart_rot` .* in \[0, 0.5\]"),
        ({"dart_success_only": True}, "set `dart_xyz` or `dart_rot` > 0"),
        ({"dart_xyz": 0.003, "dart_tries": 0}, "`dart_tries` must be >= 1"),
    ],
)
def test_bad_dart_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SyntheticConfig(**kwargs)


def test_bad_levels_and_cli_errors_are_one_line(tmp_path, monkeypatch):
    for bad in ("0.003", "a:b", "-0.001:0.01", "0.003:nan"):
        with pytest.raises(ValueError, match="is not 'xyz:rot'"):
            parse_levels(bad)
    assert parse_levels("0.002:0.01,0.003:0.02") == [(0.002, 0.01), (0.003, 0.02)]
    from lerobot_salt.scripts import make_dataset as cli

    monkeypatch.setattr(
        sys, "argv", ["lerobot-salt-make-dataset", f"--output_dir={tmp_path / 'x'}", "--dart_xyz=-1"]
    )
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    message = str(exit_info.value.code)  # sys.exit(str): printed on stderr, exit status 1
    assert message.startswith("lerobot-salt-make-dataset: error: `dart_xyz` is the std")
    assert "\n" not in message
    assert not (tmp_path / "x").exists()


def test_measure_cli_rejects_bad_options(capsys):
    from lerobot_salt.envs.synthetic import dart

    for argv, match in (
        (["--levels=0.003"], "is not 'xyz:rot'"),
        (["--episodes_per_verb=0"], "--episodes_per_verb must be >= 1"),
        (["--seed=1000000007"], "reserved for the closed-loop env's evaluation episodes"),
        (["--verbs=put,jump"], "jump"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            dart.main(argv)
        assert exit_info.value.code == 2
        assert match in capsys.readouterr().err.strip().splitlines()[-1]
