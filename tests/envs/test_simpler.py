"""The real ManiSkill3 SimplerEnv WidowX envs on the shared assets (software Vulkan on CPU).

No skips: a machine that cannot render fails here with SimplerRenderError, which names the install step
(tools/install_system_deps.sh). Envs are module-scoped: the first render in a process costs ~20 s (lavapipe
compiles its shaders), a further env ~1 s, a step 40-120 ms on 2 cores.
"""

import builtins
import warnings

import numpy as np
import pytest
import torch
from lerobot.envs.utils import preprocess_observation
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from lerobot_salt.envs.simpler import (
    SIMPLER_TASKS,
    SimplerAssetsError,
    SimplerWidowXEnv,
    SimplerWidowXEnvConfig,
    check_assets,
    euler_sxyz_to_matrix,
    resize_rgb,
    resolve_asset_root,
)
from tests.envs._bridge_actions import load_real_episodes
from tests.envs.conftest import SHARED_ASSETS

pytestmark = pytest.mark.sim

OPEN_STILL = np.array([0, 0, 0, 0, 0, 0, 1.0])  # zero motion, gripper open
SHORT = 3  # steps per episode of the short envs

# Interbotix wx250s kinematics (interbotix_xs_modules mr_descriptions.py), the model the BridgeV2 robot
# computed its EE pose with: space-frame screw axes and the home pose of ee_gripper_link.
WX250S_SLIST = np.array(
    [
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, -0.11065, 0.0, 0.0],
        [0.0, 1.0, 0.0, -0.36065, 0.0, 0.04975],
        [1.0, 0.0, 0.0, 0.0, 0.36065, 0.0],
        [0.0, 1.0, 0.0, -0.36065, 0.0, 0.29975],
        [1.0, 0.0, 0.0, 0.0, 0.36065, 0.0],
    ]
)
WX250S_HOME = np.array([[1.0, 0, 0, 0.458325], [0, 1.0, 0, 0], [0, 0, 1.0, 0.36065], [0, 0, 0, 1.0]])


def wx250s_fk(q: np.ndarray) -> np.ndarray:
    """Product-of-exponentials forward kinematics, pose = exp([S1] q1) ... exp([S6] q6) M."""
    pose = np.eye(4)
    for (wx, wy, wz, *v), theta in zip(WX250S_SLIST, q, strict=True):
        twist = np.array([[0, -wz, wy, v[0]], [wz, 0, -wx, v[1]], [-wy, wx, 0, v[2]], [0, 0, 0, 0]])
        pose = pose @ expm(twist * theta)
    return pose @ WX250S_HOME


def bridge_state_reference(pose: np.ndarray, finger: float) -> np.ndarray:
    """bridge_data_robot's transform2state: xyz, ZYX Euler of R @ DEFAULT_ROTATION.T, gripper 0..1."""
    default_rotation = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    with warnings.catch_warnings():  # gimbal lock at q = 0: scipy, like bridge_data_robot, sets yaw = 0
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(pose[:3, :3] @ default_rotation.T).as_euler("xyz")  # extrinsic x-y-z
    return np.r_[pose[:3, 3], rpy, np.clip((finger - 0.015) / 0.022, 0, 1)]


def relative_rotvec(rpy_start: np.ndarray, rpy_end: np.ndarray) -> np.ndarray:
    """Rotation vector of R_end @ R_start.T: the EE's turn in base-aligned axes."""
    return Rotation.from_matrix(euler_sxyz_to_matrix(rpy_end) @ euler_sxyz_to_matrix(rpy_start).T).as_rotvec()


def teleport_source(env: SimplerWidowXEnv, onto_target: bool) -> None:
    """Put the task's source object on its target (or back where it settled at reset), inside the sim."""
    from mani_skill.utils.structs.pose import Pose

    raw = env.maniskill_env.unwrapped
    src, tgt = raw.objs[raw.source_obj_name], raw.objs[raw.target_obj_name]
    if onto_target:
        lift = (raw.episode_source_obj_bbox_world.abs()[2] + raw.episode_target_obj_bbox_world.abs()[2]) / 2
        p = tgt.pose.p.clone()
        p[:, 2] += lift + 0.005
    else:
        p = raw.episode_source_obj_xyz_after_settle.clone()
    src.set_pose(Pose.create_from_pq(p=p, q=src.pose.q))


@pytest.fixture(scope="module")
def carrot_env():
    env = SimplerWidowXEnv("carrot", asset_dir=str(SHARED_ASSETS))
    yield env
    env.close()


@pytest.fixture(scope="module")
def carrot_first_frame(carrot_env):
    obs, _ = carrot_env.reset(options={"episode_id": 0})
    return obs["pixels"]["image_0"].copy()


@pytest.fixture(scope="module")
def short_envs():
    """All four tasks through the EnvConfig, as lerobot-eval builds them: {task: {0: SyncVectorEnv}}."""
    cfg = SimplerWidowXEnvConfig(task="all", max_steps=SHORT, asset_dir=str(SHARED_ASSETS))
    envs = cfg.create_envs(n_envs=1, use_async_envs=False)
    yield envs
    for group in envs.values():
        group[0].close()


def test_observation_action_contract(carrot_env, carrot_first_frame):
    obs, info = carrot_env.reset(seed=7, options={"episode_id": 0})
    assert carrot_env.observation_space.contains(obs)
    assert obs["pixels"]["image_0"].shape == (256, 256, 3) and obs["pixels"]["image_0"].dtype == np.uint8
    np.testing.assert_array_equal(obs["pixels"]["image_0"], resize_rgb(carrot_env.render(), 256, 256))
    assert carrot_env.render().shape == (480, 640, 3)
    # SimplerEnv's WidowX start pose, in BridgeV2's state convention: gripper ~down and open.
    np.testing.assert_allclose(
        obs["agent_pos"], [0.2921, -0.0061, 0.1353, -0.0045, 0.0568, -0.0190, 1.0], atol=2e-3
    )
    assert info == {"episode_id": 0, "is_success": False}
    raw = carrot_env.maniskill_env.unwrapped
    assert raw.get_language_instruction() == ["put carrot on plate"] == [carrot_env.task_description]
    assert raw.control_mode == "arm_pd_ee_target_delta_pose_align2_gripper_pd_joint_pos"
    obs, reward, terminated, truncated, info = carrot_env.step(OPEN_STILL)
    assert (reward, terminated, truncated) == (0.0, False, False)
    assert info == {"is_success": False, "episode_id": 0, "steps": 1}
    with pytest.raises(ValueError, match="episode 0 step 1.*7 values"):
        carrot_env.step(np.zeros(6))


def test_episode_id_determinism(carrot_env, carrot_first_frame):
    first, _ = carrot_env.reset(seed=1, options={"episode_id": 3})
    again, _ = carrot_env.reset(seed=2, options={"episode_id": 3})
    other, _ = carrot_env.reset(seed=1, options={"episode_id": 4})
    np.testing.assert_array_equal(first["pixels"]["image_0"], again["pixels"]["image_0"])
    np.testing.assert_array_equal(first["agent_pos"], again["agent_pos"])
    assert np.abs(first["pixels"]["image_0"].astype(int) - other["pixels"]["image_0"]).mean() > 1.0
    zero, _ = carrot_env.reset(options={"episode_id": 0})
    np.testing.assert_array_equal(zero["pixels"]["image_0"], carrot_first_frame)


def test_state_matches_the_bridge_robot_kinematics(carrot_env):
    """The sim EE frame is the real robot's: FK of the interbotix model, to 1e-5, at three joint configs."""
    carrot_env.reset(options={"episode_id": 0})
    raw = carrot_env.maniskill_env.unwrapped
    for q in (
        np.zeros(6),
        [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015],
        [0.3, -0.2, 0.4, 0.5, 0.9, -0.7],
    ):
        raw.agent.robot.set_qpos(torch.tensor([[*q, 0.03, 0.03]], dtype=torch.float32))
        obs = carrot_env._observation(raw.get_obs())
        np.testing.assert_allclose(
            obs["agent_pos"], bridge_state_reference(wx250s_fk(np.array(q)), 0.03), atol=1e-5
        )


def test_real_bridge_actions_replayed_open_loop(carrot_env):
    """Real BridgeV2 commands move the sim EE as they moved the real one: translation, rotation, gripper."""
    episodes = load_real_episodes()
    for ep in (episodes[1], episodes[3], episodes[13], episodes[19]):  # roll, yaw, and every axis both ways
        obs, _ = carrot_env.reset(options={"episode_id": 0})
        start = obs["agent_pos"].copy()
        commanded = np.eye(3)
        for action in ep.actions[:-1]:  # the last state shows the effect of all but the last action
            obs, *_ = carrot_env.step(action)
            commanded = euler_sxyz_to_matrix(action[3:6]) @ commanded  # R_next = R_delta @ R_prev
        for _ in range(2):  # let the PD controller reach the last target
            obs, *_ = carrot_env.step(np.r_[np.zeros(6), ep.actions[-2, 6]])
        moved = obs["agent_pos"][:3] - start[:3]
        real_moved = ep.states[-1, :3] - ep.states[0, :3]
        np.testing.assert_allclose(
            moved, ep.actions[:-1, :3].sum(0), atol=0.006, err_msg=f"episode {ep.index}"
        )
        big = np.abs(real_moved) > 0.01
        assert big.any() and np.all(np.sign(moved[big]) == np.sign(real_moved[big])), (
            ep.index,
            moved,
            real_moved,
        )
        assert (obs["agent_pos"][6] > 0.5) == (ep.actions[-2, 6] > 0.5), (ep.index, obs["agent_pos"][6])
        turned = relative_rotvec(start[3:6], obs["agent_pos"][3:6])
        for reference in (
            Rotation.from_matrix(commanded).as_rotvec(),
            relative_rotvec(ep.states[0, 3:6], ep.states[-1, 3:6]),
        ):
            cosine = turned @ reference / (np.linalg.norm(turned) * np.linalg.norm(reference))
            assert cosine > 0.9 and abs(np.linalg.norm(turned) / np.linalg.norm(reference) - 1) < 0.25, (
                ep.index,
                turned,
                reference,
            )


def test_each_commanded_axis_moves_the_ee_its_way(carrot_env):
    """+/- 2 cm along one axis, +/- 0.15 rad about one base axis: the EE follows with the commanded sign.

    One move after the other, from a settled pose, measured after one more still step (the PD controller
    lags a little).
    """
    obs, _ = carrot_env.reset(options={"episode_id": 0})
    for axis in range(6):
        for sign in (1.0, -1.0):
            obs, *_ = carrot_env.step(OPEN_STILL)  # settle the previous move
            start = obs["agent_pos"].copy()
            action = OPEN_STILL.copy()
            action[axis] = sign * (0.02 if axis < 3 else 0.15)
            carrot_env.step(action)
            obs, *_ = carrot_env.step(OPEN_STILL)
            if axis < 3:
                delta = obs["agent_pos"][:3] - start[:3]
                assert np.sign(delta[axis]) == sign and abs(delta[axis]) > 0.01, (axis, sign, delta)
                assert np.abs(np.delete(delta, axis)).max() < 0.005, (axis, sign, delta)
            else:
                turned = relative_rotvec(start[3:6], obs["agent_pos"][3:6])
                assert np.sign(turned[axis - 3]) == sign and abs(turned[axis - 3]) > 0.075, (
                    axis,
                    sign,
                    turned,
                )
                assert np.abs(np.delete(turned, axis - 3)).max() < 0.03, (axis, sign, turned)


def test_vector_env_as_lerobot_eval_sees_it(short_envs):
    assert list(short_envs) == ["spoon", "carrot", "stack", "eggplant"]
    vec = short_envs["carrot"][0]
    assert vec.call("task_description") == ("put carrot on plate",) and vec.call("task") == ("carrot",)
    assert vec.call("_max_episode_steps") == (SHORT,) and vec.metadata["render_fps"] == 5
    first = vec.envs[0]._rollouts
    for rollout in range(first, first + 2):  # plain resets follow the schedule: rollout k plays episode id k
        obs, _ = vec.reset(seed=[1000 + rollout])
        batch = preprocess_observation(obs)
        assert batch["observation.images.image_0"].shape == (1, 3, 256, 256)
        assert batch["observation.state"].shape == (1, 7)
        for step in range(SHORT):
            obs, reward, terminated, truncated, info = vec.step(np.zeros((1, 7)))
            assert not terminated[0] and truncated[0] == (step == SHORT - 1)
        assert info["episode_id"][0] == rollout and not info["final_step_success"][0] and reward[0] == 0.0


@pytest.mark.parametrize(
    ("task", "episode_id"), [("spoon", 0), ("carrot", 7), ("stack", 13), ("eggplant", 23)]
)
def test_success_plumbing(short_envs, task, episode_id):
    """Zero motion never succeeds; the source object teleported onto the target succeeds on the final step."""
    env = short_envs[task][0].envs[0]
    env.reset(options={"episode_id": episode_id})
    rewards, infos = [], []
    for _ in range(SHORT):
        _, reward, _, truncated, info = env.step(OPEN_STILL)
        rewards.append(reward)
        infos.append(info)
    assert rewards == [0.0] * SHORT and truncated and not infos[-1]["any_step_success"]
    env.reset(options={"episode_id": episode_id})
    teleport_source(env, onto_target=True)
    rewards, infos = zip(*[env.step(OPEN_STILL)[1::3] for _ in range(SHORT)], strict=True)
    assert rewards == (0.0,) * (SHORT - 1) + (1.0,), (task, episode_id, infos)
    assert infos[-1]["final_step_success"] and all(i["is_success"] for i in infos)


def test_any_step_success_is_not_final_step_success(short_envs):
    env = short_envs["carrot"][0].envs[0]
    env.reset(options={"episode_id": 2})
    teleport_source(env, onto_target=True)
    _, _, _, _, info = env.step(OPEN_STILL)
    assert info["is_success"]
    teleport_source(env, onto_target=False)
    for _ in range(SHORT - 1):
        _, reward, _, truncated, info = env.step(OPEN_STILL)
    assert truncated and reward == 0.0 and info["any_step_success"] and not info["final_step_success"]


def test_greenscreen_state_is_per_env(carrot_env, carrot_first_frame, short_envs):
    """ManiSkill keeps the background photo at class level; building the sink scene must not change carrot's."""
    for group in short_envs.values():
        group[0].reset(seed=0)  # builds spoon, carrot, stack and eggplant (sink) after carrot_env
    obs, _ = carrot_env.reset(options={"episode_id": 0})
    np.testing.assert_array_equal(obs["pixels"]["image_0"], carrot_first_frame)


def test_missing_assets_fail_clearly_without_prompting(tmp_path, monkeypatch):
    def no_prompt(*args):
        raise AssertionError("ManiSkill's interactive prompt was reached")

    monkeypatch.setattr(builtins, "input", no_prompt)
    # A failed ManiSkill download leaves empty folders that ManiSkill itself counts as downloaded.
    (tmp_path / "data" / "tasks" / "bridge_v2_real2sim_dataset").mkdir(parents=True)
    (tmp_path / "data" / "robots" / "widowx").mkdir(parents=True)
    expected = r"(?s)missing under .*wx250s\.urdf.*MS_ASSET_DIR=.* -m mani_skill\.utils\.download_asset bridge_v2_real2sim"
    with pytest.raises(SimplerAssetsError, match=expected):
        check_assets("carrot", resolve_asset_root(tmp_path))
    with pytest.raises(SimplerAssetsError, match="'spoon' are missing"):
        SimplerWidowXEnvConfig(task="all", asset_dir=str(tmp_path)).create_envs(n_envs=1)
    with pytest.raises(SimplerAssetsError, match="widowx250s"):
        SimplerWidowXEnv("eggplant", asset_dir=str(tmp_path / "empty")).reset()


def test_asset_dir_may_be_the_data_folder_itself(tmp_path):
    root = resolve_asset_root(SHARED_ASSETS)
    assert (root / "data").resolve() == SHARED_ASSETS.resolve()
    assert resolve_asset_root(root) == root
    for task in SIMPLER_TASKS:
        check_assets(task, root)


def test_renderer_and_exit_failures_become_clear_errors(carrot_env, monkeypatch, tmp_path):
    """No Vulkan -> SimplerRenderError naming the install step; ManiSkill's exit() -> SimplerAssetsError."""
    from lerobot_salt.envs.simpler import maniskill

    carrot_env.maniskill_env  # noqa: B018  (mani_skill is imported with the shared assets)
    root = resolve_asset_root(SHARED_ASSETS)

    def no_vulkan(*args, **kwargs):
        raise RuntimeError("vk::createInstanceUnique: ErrorIncompatibleDriver")

    monkeypatch.setattr(maniskill.gym, "make", no_vulkan)
    with pytest.raises(maniskill.SimplerRenderError, match=r"Mesa >= 25.*tools/install_system_deps\.sh"):
        maniskill.make_maniskill_env("carrot", root, "cpu", 5)
    monkeypatch.setattr(maniskill.gym, "make", lambda *a, **k: exit())
    with pytest.raises(SimplerAssetsError, match="refused to build 'carrot'"):
        maniskill.make_maniskill_env("carrot", root, "cpu", 5)
    other = tmp_path / "other"
    (other / "data").mkdir(parents=True)
    with pytest.raises(SimplerAssetsError, match="already imported"):
        maniskill._point_maniskill_at(other)
