"""The scripted SimplerEnv expert and its demonstration collector, on the shared (stand-in) assets.

Sim tests play full-length episodes (60 steps, 120 for eggplant): 5-15 s each on 2 busy cores, plus ~20 s
for the first render in the process.
"""

import json
import math

import numpy as np
import pytest

from lerobot_salt.data.verbs import VerbLabels
from lerobot_salt.envs.simpler import BRIDGE_ACTION_HIGH, SimplerWidowXEnv
from lerobot_salt.envs.simpler_expert import (
    PHASES,
    ActionNoise,
    ScriptedExpert,
    StartPose,
    run_episode,
    sample_start,
    start_from,
    summarize_points,
)
from lerobot_salt.scripts.collect_simpler import (
    SUMMARY_FILE,
    CollectEnvConfig,
    CollectSimplerConfig,
    ExpertFailedError,
    collect,
    dataset_features,
)
from tests.envs.conftest import SHARED_ASSETS

ASSETS = str(SHARED_ASSETS)


@pytest.fixture(scope="module")
def stack_env():
    env = SimplerWidowXEnv("stack", asset_dir=ASSETS)
    yield env
    env.close()


def check_actions(actions: list[np.ndarray]) -> None:
    """Inside BridgeV2's robot bounds, gripper exactly 0 or 1 (binarized, as the converted BridgeV2)."""
    a = np.stack(actions)
    assert a.shape[1] == 7 and a.dtype == np.float32
    assert np.all(np.abs(a[:, :6]) <= BRIDGE_ACTION_HIGH[:6] + 1e-6), np.abs(a[:, :6]).max(0)
    assert set(np.unique(a[:, 6])) == {0.0, 1.0}


# ---- geometry (no sim) -------------------------------------------------------------------------------


def test_long_axis_and_box_of_a_turned_bar():
    """A 12 x 3 x 2 cm bar turned by 30 degrees: its long axis, extents and centre."""
    corners = np.array([[x, y, z] for x in (-0.06, 0.06) for y in (-0.015, 0.015) for z in (0.0, 0.02)])
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    geo = summarize_points(corners @ rot.T + [0.3, 0.1, 0.0], rot)
    assert math.isclose(math.degrees(geo.yaw) % 180, 30, abs_tol=1e-6)
    assert math.isclose(geo.length, 0.12, abs_tol=1e-9) and math.isclose(geo.width, 0.03, abs_tol=1e-9)
    np.testing.assert_allclose(geo.center, [0.3, 0.1, 0.01], atol=1e-9)
    # A cube has no principal axis: its own frame gives the yaw.
    cube = np.array([[x, y, z] for x in (-0.015, 0.015) for y in (-0.015, 0.015) for z in (0.0, 0.03)])
    assert math.isclose(math.degrees(summarize_points(cube @ rot.T, rot).yaw), 30, abs_tol=1e-6)


# ---- the expert on evaluation episodes -----------------------------------------------------------------


@pytest.mark.sim
@pytest.mark.parametrize(
    ("task", "episode_id"), [("carrot", 1), ("spoon", 0), ("stack", 5), ("eggplant", 11)]
)
def test_expert_succeeds_on_evaluation_episodes(task, episode_id, stack_env):
    """Episodes a fixed-orientation centre grasp failed or that need a turned grasp (carrot 1: 90 degrees)."""
    env = stack_env if task == "stack" else SimplerWidowXEnv(task, asset_dir=ASSETS)
    try:
        expert = ScriptedExpert(env)
        record = run_episode(env, expert, episode_id, record_frames=False)
    finally:
        if env is not stack_env:
            env.close()
    assert record.final_success, (task, episode_id, record.phases)
    first = record.success_per_step.index(True)
    assert all(record.success_per_step[first:]), "success must hold once the object is placed"
    assert [p for i, p in enumerate(record.phases) if i == 0 or p != record.phases[i - 1]] == list(PHASES)
    check_actions(record.actions)
    np.testing.assert_array_equal(record.executed, record.actions)  # no noise: sent == recorded


@pytest.mark.sim
def test_dart_noise_is_executed_not_recorded(stack_env):
    noise = ActionNoise(0.004, 0.02)
    rng = np.random.default_rng(3)
    record = run_episode(stack_env, ScriptedExpert(stack_env, noise=noise), 2, noise=noise, rng=rng)
    assert record.final_success, record.phases  # the clean actions correct the executed noise
    diff = np.stack(record.executed) - np.stack(record.actions)
    np.testing.assert_allclose(diff[:, :3].std(), 0.004, rtol=0.25)
    np.testing.assert_allclose(diff[:, 3:6].std(), 0.02, rtol=0.25)
    assert np.all(diff[:, 6] == 0)  # the gripper command is never noised
    check_actions(record.actions)
    assert len(record.images) == len(record.states) == len(record.actions) == 60


@pytest.mark.sim
def test_collected_starts_avoid_the_evaluation_configurations(stack_env):
    with pytest.raises(ValueError, match="24 start configurations, all of them SimplerEnv evaluation"):
        sample_start(stack_env, np.random.default_rng(0), xy=0.0, yaw=0.0)
    raw = stack_env.maniskill_env.unwrapped
    start = sample_start(stack_env, np.random.default_rng(0), xy=0.02, yaw=0.3)
    assert np.linalg.norm(start.source_dxy) >= 0.005 and max(map(abs, start.source_dxy)) <= 0.02
    stack_env.reset(options={"episode_id": start.config_id})
    plain = raw.objs[raw.source_obj_name].pose.p[0, :2].numpy().copy()
    with start_from(stack_env, start) as reset_id:
        stack_env.reset(options={"episode_id": reset_id})
    moved = raw.objs[raw.source_obj_name].pose.p[0, :2].numpy()
    np.testing.assert_allclose(moved - plain, start.source_dxy, atol=2e-3)  # settling moves it < 2 mm
    assert len(raw.xyz_configs) == 24  # the env's own configurations are restored


# ---- the collector -------------------------------------------------------------------------------------


@pytest.mark.sim
def test_collected_dataset_loads_and_its_actions_replay_to_success(tmp_path, stack_env):
    from lerobot.datasets import LeRobotDataset

    out = tmp_path / "demos"
    cfg = CollectSimplerConfig(
        env=CollectEnvConfig(task="stack", asset_dir=ASSETS), num_episodes=2, output_dir=out, seed=5
    )
    summary = collect(cfg)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos"]  # no staging folder left behind
    ds = LeRobotDataset("local/simpler_demos", root=out)
    assert ds.fps == 5 and ds.meta.robot_type == "widowx" and ds.num_episodes == 2
    for key, spec in dataset_features(cfg.env).items():
        assert (
            ds.features[key]["dtype"] == spec["dtype"] and tuple(ds.features[key]["shape"]) == spec["shape"]
        )
    item = ds[0]
    assert item["task"] == "stack the green block on the yellow block"
    assert item["observation.images.image_0"].shape == (3, 256, 256)
    saved = json.loads((out / SUMMARY_FILE).read_text())
    assert saved["tasks"]["stack"]["kept"] == 2 == summary["tasks"]["stack"]["kept"]
    assert saved["tasks"]["stack"]["success"]["episodes"] == saved["tasks"]["stack"]["attempts"] >= 2
    labels = VerbLabels.load(out)
    assert labels.classes == ["stack"] and labels.episodes == {0: "stack", 1: "stack"}

    for episode in saved["episodes"]:
        lo, hi = (
            int(ds.meta.episodes[k][episode["episode_index"]])
            for k in ("dataset_from_index", "dataset_to_index")
        )
        frames = [ds[i] for i in range(lo, hi)]
        actions = np.stack([f["action"].numpy() for f in frames])
        states = np.stack([f["observation.state"].numpy() for f in frames])
        assert len(frames) == episode["frames"] < episode["played_steps"] == 60
        check_actions(list(actions))
        with start_from(stack_env, StartPose(**episode["start"])) as reset_id:
            obs, _ = stack_env.reset(options={"episode_id": reset_id})
        replayed, success = [], []
        for step in range(60):  # the stored actions, then still with the gripper open (as the expert holds)
            action = actions[step] if step < len(actions) else np.r_[np.zeros(6), 1.0].astype(np.float32)
            replayed.append(obs["agent_pos"])
            obs, _, _, truncated, info = stack_env.step(action)
            success.append(info["is_success"])
        np.testing.assert_allclose(np.stack(replayed[: len(states)]), states, atol=1e-5)
        assert truncated and success[-1] and success.index(True) == episode["first_success_step"]


def test_unknown_task_gets_a_did_you_mean():
    with pytest.raises(ValueError, match="Unknown SimplerEnv task 'carot'.*Did you mean 'carrot'"):
        CollectEnvConfig(task="carot")
    with pytest.raises(ValueError, match="--output_dir is required"):
        CollectSimplerConfig()


def test_an_output_folder_with_another_dataset_is_refused(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text("{}")
    cfg = CollectSimplerConfig(env=CollectEnvConfig(task="stack", asset_dir=ASSETS), output_dir=tmp_path)
    with pytest.raises(FileExistsError, match="already holds a LeRobot dataset"):
        collect(cfg)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not empty"):
        collect(CollectSimplerConfig(env=cfg.env, output_dir=other))
    assert (other / "notes.txt").read_text() == "mine" and (
        tmp_path / "meta" / "info.json"
    ).read_text() == "{}"


@pytest.mark.sim
def test_an_expert_that_never_succeeds_writes_nothing(tmp_path, monkeypatch):
    still = np.r_[np.zeros(6), 1.0].astype(np.float32)
    monkeypatch.setattr(ScriptedExpert, "act", lambda self: still)
    cfg = CollectSimplerConfig(
        env=CollectEnvConfig(task="stack", asset_dir=ASSETS), num_episodes=3, give_up_after=1,
        output_dir=tmp_path / "demos",
    )  # fmt: skip
    with pytest.raises(
        ExpertFailedError, match=r"never succeeded on task 'stack': 1 attempts, 1 failures .*1 in 'approach'"
    ):
        collect(cfg)
    assert list(tmp_path.iterdir()) == []  # neither the dataset nor its staging folder
