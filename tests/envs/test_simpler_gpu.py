"""``--env.sim_backend=gpu``: one batched ManiSkill env per task, run on a CPU against a stand-in ManiSkill env.

No GPU is needed: ``FakeManiSkill`` has the interface the plugin uses of a ManiSkill3 bridge env (``reset(seed=,
options={"episode_id": ids})``, ``step(actions)`` returning batched torch tensors and ``info["success"]``, the
arm controller's ``ee_pose_at_base``, ``qpos``, the 3rd-view camera frame, the instruction), batched over
``num_envs``, with toy dynamics that depend on the episode id, the seed and the actions. The GPU path (one fake
of ``num_envs`` sub-envs) and the CPU path (``SyncVectorEnv`` of ``SimplerWidowXEnv``, each on a fake of one
env) are stepped through lerobot-eval's own ``rollout`` with eval_policy's seeds: every action, reward,
success, done, frame and per-episode record must be the same, and the episodes, seeds and final-step
successes the ones the protocol prescribes.
"""

import sys
import types
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.envs.utils import check_env_attributes_and_types
from lerobot.scripts.lerobot_eval import rollout

from lerobot_salt.envs.simpler import (
    SIMPLER_TASKS,
    SimplerWidowXBatchedEnv,
    SimplerWidowXEnvConfig,
    bridge_state_from_ee_pose,
    bridge_to_maniskill_action,
    resize_rgb,
)
from lerobot_salt.envs.simpler import batched as batched_module
from lerobot_salt.envs.simpler import env as env_module
from tests.envs.conftest import SHARED_ASSETS

H, W = 24, 32  # observation size: the 480x640 frame is resized, as on the real env
SHORT = 5  # steps per episode
EPISODES = 4  # episodes_per_task: 6 rollouts wrap around the ids
SEED = 1000  # lerobot-eval's default --seed
PATTERN = (torch.arange(480 * 640 * 3).reshape(480, 640, 3) % 199).to(torch.uint8)  # the fake's frame
SUCCESS_X = (0.30, 0.33)  # the fake's success: the EE's x inside this window (passed through, or stopped in)


class FakeManiSkill:
    """A batched stand-in for ``gym.make(<bridge env id>, num_envs=N, ...)``: torch tensors with a leading N."""

    def __init__(self, task: str, num_envs: int, sim_backend: str):
        self.num_envs, self.sim_backend = num_envs, sim_backend
        self.device = torch.device("cpu")
        self.unwrapped = self
        self.agent = types.SimpleNamespace(controller=types.SimpleNamespace(controllers={"arm": self}))
        self.instruction = SIMPLER_TASKS[task].instruction
        self.reset_calls: list[tuple[list, list[int]]] = []
        self.actions: list[torch.Tensor] = []
        self.success_log: list[torch.Tensor] = []  # per step of the current episode
        self.closed = False

    @property
    def ee_pose_at_base(self):
        return types.SimpleNamespace(p=self.p.clone(), q=self.q.clone())

    def get_language_instruction(self):
        return [self.instruction] * self.num_envs

    def reset(self, seed=None, options=None):
        ids = options["episode_id"]
        assert isinstance(ids, torch.Tensor) and ids.shape == (self.num_envs,)
        seeds = [None] * self.num_envs if seed is None else [seed] if isinstance(seed, int) else list(seed)
        assert len(seeds) == self.num_envs
        self.reset_calls.append((seeds, ids.tolist()))
        jitter = torch.tensor([0.0 if s is None else (s % 5) * 1e-3 for s in seeds])
        self.p = torch.stack(
            [0.25 + 0.01 * ids + jitter, -0.01 * ids, torch.full_like(jitter, 0.1)], 1
        ).float()
        self.yaw = 0.1 * ids.float()
        self.qpos = torch.full((self.num_envs, 8), 0.037)
        self.success_log = []
        return self._obs(), {"reconfigure": False}

    def step(self, action):
        assert isinstance(action, torch.Tensor) and action.dtype == torch.float32
        assert action.shape == (self.num_envs, 7) and action.device == self.device
        self.actions.append(action.clone())
        self.p = self.p + action[:, :3]
        self.yaw = self.yaw + action[:, 5]
        self.qpos[:, 6:] = torch.where(action[:, 6:7] > 0, 0.037, 0.015)
        success = (self.p[:, 0] > SUCCESS_X[0]) & (self.p[:, 0] < SUCCESS_X[1])
        self.success_log.append(success.clone())
        zeros = torch.zeros(self.num_envs, dtype=torch.bool)
        return self._obs(), torch.zeros(self.num_envs), success.clone(), zeros, {"success": success}

    def close(self):
        self.closed = True

    @property
    def q(self):  # a turn about z by the accumulated yaw, (w, x, y, z)
        half = self.yaw / 2
        return torch.stack([half.cos(), torch.zeros_like(half), torch.zeros_like(half), half.sin()], 1)

    def _obs(self):
        level = (self.p[:, 0] * 1000).long().to(torch.uint8) % 50
        rgb = PATTERN[None] + level[:, None, None, None]  # < 199 + 50: no uint8 wrap-around
        return {"sensor_data": {"3rd_view_camera": {"rgb": rgb}}, "agent": {"qpos": self.qpos.clone()}}


class StatePolicy(torch.nn.Module):
    """A policy whose action depends on the image and the state, so both paths must convert them alike."""

    def reset(self):
        pass

    def select_action(self, obs):
        state, image = obs["observation.state"], obs["observation.images.image_0"]
        assert image.shape[1:] == (3, H, W) and state.shape[1:] == (7,)
        action = torch.zeros(state.shape[0], 7)
        action[:, 0] = 0.006 + 0.02 * image.mean(dim=(1, 2, 3))  # ~0.01-0.017 m per step
        action[:, 3] = 2.0 * state[:, 1]  # roll from y: a rotation through both conversions
        action[:, 5] = 0.05
        action[:, 6] = (state[:, 0] < 0.31).float()  # close the gripper past x = 0.31
        return action


def identity(x):
    return x


@pytest.fixture
def fakes(monkeypatch):
    """Both ManiSkill builders replaced by fakes (recorded in order); torch told it has CUDA."""
    made: list[FakeManiSkill] = []

    def make(task, asset_root, render_backend, max_episode_steps, *, num_envs=1, sim_backend="cpu"):
        made.append(FakeManiSkill(task, num_envs, sim_backend))
        made[-1].max_episode_steps = max_episode_steps
        return made[-1]

    monkeypatch.setattr(env_module, "make_maniskill_env", make)
    monkeypatch.setattr(batched_module, "make_maniskill_env", make)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    return made


def make_vec(sim_backend: str, n_envs: int, task: str = "carrot"):
    cfg = SimplerWidowXEnvConfig(
        task=task, episodes_per_task=EPISODES, max_steps=SHORT, observation_height=H, observation_width=W,
        asset_dir=str(SHARED_ASSETS), sim_backend=sim_backend,
    )  # fmt: skip
    return cfg.create_envs(n_envs=n_envs, use_async_envs=False)[task][0]


def evaluate(vec, n_episodes: int) -> dict:
    """lerobot-eval's eval_policy loop: its seeds, rollout(), per-episode sums and any-step successes."""
    policy, n = StatePolicy(), vec.num_envs
    out = {"rollouts": [], "frames": [], "sum_rewards": [], "successes": [], "seeds": []}
    for batch_ix in range(-(-n_episodes // n)):
        seeds = list(range(SEED + batch_ix * n, SEED + (batch_ix + 1) * n))
        frames = []

        def render(env, frames=frames):  # eval_policy's render_frame: sub-env renders, or call("render")
            if hasattr(env, "envs"):
                frames.append(np.stack([e.render() for e in env.envs]))
            else:
                frames.append(np.stack(env.call("render")))

        data = rollout(
            vec, policy, identity, identity, identity, identity, seeds=seeds, render_callback=render
        )
        done_indices = torch.argmax(data["done"].to(int), dim=1)
        mask = (torch.arange(data["done"].shape[1]) <= (done_indices + 1)[:, None]).int()
        out["rollouts"].append(data)
        out["frames"].append(np.stack(frames, axis=1))
        out["sum_rewards"] += (data["reward"] * mask).sum(1).tolist()
        out["successes"] += (data["success"] * mask).any(1).tolist()
        out["seeds"] += seeds
    return out


@pytest.mark.parametrize("n_envs", [2, 3])
def test_gpu_path_plays_the_cpu_paths_episodes_through_lerobot_eval(fakes, n_envs):
    gpu = make_vec("gpu", n_envs)
    assert isinstance(gpu, SimplerWidowXBatchedEnv) and fakes == []  # built on the first reset
    got = evaluate(gpu, n_episodes=6)
    (fake,) = fakes
    assert fake.num_envs == n_envs and fake.sim_backend == "physx_cuda" and fake.max_episode_steps == SHORT

    cpu = make_vec("cpu", n_envs)
    want = evaluate(cpu, n_episodes=6)
    assert len(fakes) == 1 + n_envs and all(f.num_envs == 1 for f in fakes[1:])

    # The protocol: rollout k plays episode id k % 4 with seed 1000 + k, in both paths.
    batches = -(-6 // n_envs)
    rollouts = np.arange(batches * n_envs).reshape(batches, n_envs)
    assert fake.reset_calls == [(list(SEED + r), list(r % EPISODES)) for r in rollouts]
    for i, cpu_fake in enumerate(fakes[1:]):
        assert cpu_fake.reset_calls == [([SEED + r[i]], [r[i] % EPISODES]) for r in rollouts]

    for g, w in zip(got["rollouts"], want["rollouts"], strict=True):
        assert g.keys() == w.keys()
        for key in g:
            assert g[key].dtype == w[key].dtype and torch.equal(g[key], w[key]), key
    for g, w in zip(got["frames"], want["frames"], strict=True):
        assert g.shape == (n_envs, SHORT + 1, 480, 640, 3)
        np.testing.assert_array_equal(g, w)
    for key in ("sum_rewards", "successes", "seeds"):
        assert got[key] == want[key], key
    # The toy episodes all pass through the success window; one of six ends inside it: the rules differ.
    assert got["sum_rewards"] == [1.0] + [0.0] * 5 and got["successes"] == [True] * 6


def test_lerobot_eval_policy_gives_the_cpu_paths_records_and_videos(fakes, tmp_path):
    """LeRobot's own eval_policy (lerobot-eval's per-task loop): per-episode records and episode data."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
    from lerobot.scripts.lerobot_eval import eval_policy

    class Policy(ACTPolicy):
        def reset(self):
            pass

        def select_action(self, batch):
            return StatePolicy().select_action(batch)

    features = {"observation.environment_state": PolicyFeature(FeatureType.ENV, (7,))}  # never read
    policy = Policy(ACTConfig(input_features=features, device="cpu", dim_model=8, n_heads=1,
        dim_feedforward=8, n_encoder_layers=1, n_decoder_layers=1, use_vae=False, chunk_size=1, n_action_steps=1,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))}))  # fmt: skip
    identity_pipe = PolicyProcessorPipeline(steps=[])
    actions = PolicyProcessorPipeline(
        steps=[], to_transition=policy_action_to_transition, to_output=transition_to_policy_action
    )
    infos = {}
    for backend in ("gpu", "cpu"):
        infos[backend] = eval_policy(
            make_vec(backend, 2), policy, identity_pipe, identity_pipe, identity_pipe, actions, n_episodes=5,
            max_episodes_rendered=3, videos_dir=tmp_path / backend, return_episode_data=True, start_seed=SEED,
        )  # fmt: skip
    gpu, cpu = infos["gpu"], infos["cpu"]
    assert gpu["per_episode"] == cpu["per_episode"]
    assert [e["seed"] for e in gpu["per_episode"]] == [1000, 1001, 1002, 1003, 1004]
    assert [e["sum_reward"] for e in gpu["per_episode"]] == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert gpu["aggregated"]["pc_success"] == cpu["aggregated"]["pc_success"] == 100.0
    assert (
        gpu["episodes"].keys() == cpu["episodes"].keys() and "observation.images.image_0" in gpu["episodes"]
    )
    for key, value in gpu["episodes"].items():
        assert value.dtype == cpu["episodes"][key].dtype and torch.equal(value, cpu["episodes"][key]), key
    assert len(gpu["video_paths"]) == 3 and all(Path(p).stat().st_size > 1000 for p in gpu["video_paths"])
    # Rollouts 0..5 in 3 batches of 2 (the sixth is discarded by eval_policy): ids 0,1,2,3,0,1.
    assert fakes[0].reset_calls == [([1000, 1001], [0, 1]), ([1002, 1003], [2, 3]), ([1004, 1005], [0, 1])]


def test_success_is_judged_on_the_final_step(fakes):
    vec = make_vec("gpu", 4)
    obs, info = vec.reset(seed=SEED)  # rollouts 0..3: ids 0..3, start x 0.25 .. 0.28 (+ seed jitter)
    assert info["episode_id"].tolist() == [0, 1, 2, 3] and not info["is_success"].any()
    (fake,) = fakes
    assert fake.reset_calls == [([1000, 1001, 1002, 1003], [0, 1, 2, 3])]
    # Per step and env: env 0 never reaches the window, env 1 passes through it, env 2 stops in it, env 3
    # enters, leaves and comes back on the last step.
    dx = np.array(
        [[0, 0.02, 0.01, 0.02], [0, 0.03, 0.01, 0.03], [0, 0.03, 0.01, 0], [0, 0, 0, 0], [0, 0, 0, -0.02]]
    )
    rewards, infos = [], []
    for step in range(SHORT):
        action = np.zeros((4, 7), dtype=np.float32)
        action[:, 0], action[:, 6] = dx[step], 1.0
        obs, reward, terminated, truncated, info = vec.step(action)
        rewards.append(reward)
        infos.append(info)
        assert not terminated.any() and truncated.tolist() == [step == SHORT - 1] * 4
    log = torch.stack(fake.success_log).numpy()  # (steps, envs): the fake's own success per step
    assert log.any(0).tolist() == [False, True, True, True] and log[-1].tolist() == [False, False, True, True]
    assert log[:, 3].tolist() == [True, False, False, False, True]
    assert [i["is_success"].tolist() for i in infos] == log.tolist()
    assert infos[-1]["final_step_success"].tolist() == [False, False, True, True]
    assert infos[-1]["any_step_success"].tolist() == [False, True, True, True]
    assert "final_step_success" not in infos[-2]
    assert np.array(rewards).tolist() == [[0.0] * 4] * (SHORT - 1) + [[0.0, 0.0, 1.0, 1.0]]
    assert infos[-1]["steps"].tolist() == [SHORT] * 4 and infos[-1]["episode_id"].tolist() == [0, 1, 2, 3]


def test_observations_and_actions_are_converted_per_sub_env(fakes):
    vec = make_vec("gpu", 3)
    assert vec.observation_space["pixels"]["image_0"].shape == (3, H, W, 3)
    assert vec.action_space.shape == (3, 7) and vec.single_action_space.shape == (7,)
    obs, _ = vec.reset(seed=7)
    (fake,) = fakes
    assert fake.reset_calls == [([7, 8, 9], [0, 1, 2])]  # an int seed: seed, seed + 1, ... as SyncVectorEnv
    action = np.array(
        [
            [0.01, -0.02, 0.03, 0.1, -0.2, 0.25, 0.9],
            [0, 0, 0, 0, 0, 0, 0.2],
            [-0.01, 0, 0, 1.2, 0.4, -0.3, 0.5],
        ],
        dtype=np.float32,
    )
    obs, *_ = vec.step(action)
    sent = fake.actions[-1].numpy()
    for i in range(3):
        np.testing.assert_array_equal(sent[i], bridge_to_maniskill_action(action[i]))
    assert sent[:, 6].tolist() == [1.0, -1.0, -1.0]  # 0.5 is not open
    frames = fake._obs()["sensor_data"]["3rd_view_camera"]["rgb"].numpy()
    assert obs["pixels"]["image_0"].shape == (3, H, W, 3) and obs["pixels"]["image_0"].dtype == np.uint8
    assert obs["agent_pos"].shape == (3, 7) and obs["agent_pos"].dtype == np.float32
    for i in range(3):
        np.testing.assert_array_equal(obs["pixels"]["image_0"][i], resize_rgb(frames[i], H, W))
        want = bridge_state_from_ee_pose(fake.p[i].numpy(), fake.q[i].numpy(), float(fake.qpos[i, 6]))
        np.testing.assert_array_equal(obs["agent_pos"][i], want)
        np.testing.assert_array_equal(vec.render()[i], frames[i])
    assert obs["agent_pos"][:, 6].tolist() == [1.0, 0.0, 0.0]  # the fingers: open, closed, closed
    assert not np.array_equal(obs["agent_pos"][0], obs["agent_pos"][1])


def test_infos_autoreset_and_attributes_match_the_sync_vector_env(fakes):
    gpu, cpu = make_vec("gpu", 2), make_vec("cpu", 2)
    calls = (
        [("reset", {"seed": [5, 6]})]
        + [("step", None)] * (SHORT + 2)
        + [("reset", {"options": {"episode_id": 3}})]
    )
    action = np.tile(np.array([0.01, 0, 0, 0, 0, 0.1, 1.0], dtype=np.float32), (2, 1))
    for name, kwargs in calls + [("step", None)]:
        g = gpu.reset(**kwargs) if name == "reset" else gpu.step(action)
        w = cpu.reset(**kwargs) if name == "reset" else cpu.step(action)
        assert_same(g, w, name)
    # The step after the final one reset both (next-step autoreset): rollouts 2, 3 played ids 2, 3.
    gpu_fake, *cpu_fakes = fakes
    assert gpu_fake.reset_calls == [([5, 6], [0, 1]), ([None, None], [2, 3]), ([None, None], [3, 3])]
    assert [f.reset_calls for f in cpu_fakes] == [[([5], [0]), ([None], [2]), ([None], [3])], [([6], [1]), ([None], [3]), ([None], [3])]]  # fmt: skip
    for name in ("task", "task_description", "_max_episode_steps", "render_mode"):
        assert gpu.call(name) == cpu.call(name) == gpu.get_attr(name), name
    assert gpu.metadata["render_fps"] == cpu.metadata["render_fps"] == 5
    assert gpu.metadata["autoreset_mode"] == cpu.metadata["autoreset_mode"]
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        gpu.get_attr("nonsense")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env_attributes_and_types(gpu)  # lerobot-eval's check: task and task_description are there
    gpu.close()
    assert gpu_fake.closed
    gpu.reset(seed=0)  # a closed env builds again, as the CPU env does
    assert len(fakes) == 4 and fakes[-1].num_envs == 2


def assert_same(got, want, where: str) -> None:
    """Equal values, types, dtypes and keys (dict key order included), recursively."""
    assert type(got) is type(want), (where, type(got), type(want))
    if isinstance(got, dict):
        assert list(got) == list(want), (where, list(got), list(want))
        for key in got:
            assert_same(got[key], want[key], f"{where}.{key}")
    elif isinstance(got, tuple | list):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same(g, w, f"{where}[{i}]")
    elif isinstance(got, np.ndarray):
        assert got.dtype == want.dtype and got.shape == want.shape, (where, got.dtype, want.dtype)
        np.testing.assert_array_equal(got, want, err_msg=where)
    else:
        assert got == want, where


def test_per_sub_env_episode_ids_and_bad_input(fakes):
    vec = make_vec("gpu", 3)
    _, info = vec.reset(seed=[1, 2, 3], options={"episode_id": [5, 0, 9]})
    assert info["episode_id"].tolist() == [5, 0, 9] and fakes[0].reset_calls == [([1, 2, 3], [5, 0, 9])]
    _, info = vec.reset()  # a named episode leaves the schedule where it was: rollouts 0..2
    assert info["episode_id"].tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match=r"task 'carrot': options\['episode_id'\] has 2 ids for 3 envs"):
        vec.reset(options={"episode_id": [1, 2]})
    with pytest.raises(ValueError, match="task 'carrot': seeds \\[1, None, 3\\] mix None and ints"):
        vec.reset(seed=[1, None, 3])
    with pytest.raises(
        ValueError, match=r"task 'carrot' step 0: actions must have shape \(3, 7\), got \(3, 6\)"
    ):
        vec.step(np.zeros((3, 6)))
    bad = np.zeros((3, 7))
    bad[1, 2] = np.nan
    with pytest.raises(
        ValueError, match="task 'carrot' env 1 episode 1 step 0: BridgeV2 action has non-finite"
    ):
        vec.step(bad)
    with pytest.raises(RuntimeError, match=r"step\(\) called before reset\(\)"):
        make_vec("gpu", 2).step(np.zeros((2, 7)))


@pytest.mark.parametrize("backend", ["gpu", "physx_cuda"])
def test_a_gpu_backend_without_cuda_fails_in_one_line_naming_the_flag(monkeypatch, backend):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    cfg = SimplerWidowXEnvConfig(task="carrot", sim_backend=backend, asset_dir=str(SHARED_ASSETS))  # parses
    expected = rf"^--env\.sim_backend={backend} needs a CUDA GPU, but torch\.cuda\.is_available\(\) is False"
    for build in (
        lambda: cfg.create_envs(n_envs=2),
        lambda: SimplerWidowXBatchedEnv("carrot", num_envs=2, sim_backend=backend),
    ):
        with pytest.raises(RuntimeError, match=expected) as err:
            build()
        assert "\n" not in str(err.value) and "--env.sim_backend=cpu" in str(err.value)


def test_an_unknown_sim_backend_is_refused_at_parse_time():
    with pytest.raises(
        ValueError, match=r"--env\.sim_backend must be one of \['cpu', 'gpu', 'physx_cuda'\], got 'tpu'"
    ):
        SimplerWidowXEnvConfig(sim_backend="tpu")
    assert SimplerWidowXEnvConfig().sim_backend == "cpu"  # the default is today's CPU path
    with pytest.raises(ValueError, match="the CPU backend is SimplerWidowXEnv's"):
        SimplerWidowXBatchedEnv("carrot", sim_backend="cpu")


def test_the_gpu_suites_simpler_stage_runs_the_batched_env(fakes, tmp_path, monkeypatch):
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import gpu_suite

    cfg = gpu_suite.GpuSuiteConfig(
        stages=["simpler"], simpler_episodes=2, simpler_num_envs=3, asset_dir=str(SHARED_ASSETS),
        output_dir=tmp_path, device="cpu", render_backend="cpu",
    )  # fmt: skip
    assert gpu_suite.gpu_sim_backend(cfg) == "gpu"  # auto, and torch (told so by the fixture) sees CUDA
    out = gpu_suite.simpler_stage(cfg)
    cpu_fake, gpu_fake = fakes  # the CPU-physics env first, then one batched env of 3
    assert cpu_fake.num_envs == 1 and gpu_fake.num_envs == 3 and gpu_fake.sim_backend == "physx_cuda"
    assert gpu_fake.max_episode_steps == 60 and gpu_fake.closed  # carrot's upstream horizon
    # The build's reset names episode 0; then two batches seeded as lerobot-eval seeds them (seed 0).
    assert gpu_fake.reset_calls == [([None] * 3, [0, 0, 0]), ([0, 1, 2], [0, 1, 2]), ([3, 4, 5], [3, 4, 5])]
    assert len(gpu_fake.actions) == 120 and all(a[:, 6].tolist() == [1.0] * 3 for a in gpu_fake.actions)
    gpu = out["gpu_sim"]
    assert gpu["episodes"] == 6 and gpu["episode_ids"] == [0, 1, 2, 3, 4, 5]
    assert gpu["final_step_success"][3:] == gpu_fake.success_log[-1].tolist()
    assert gpu["env_steps_per_s"] == pytest.approx(3 * gpu["batch_steps_per_s"])
    assert out["task"] == "carrot" and out["steps"] == 120 and out["gpu_vs_cpu_env_steps"] > 0
    text = "\n".join(gpu_suite.simpler_lines(out, "cpu"))
    assert "SimplerEnv carrot on gpu physics (cpu render), 3 episodes in one env" in text
    assert "GPU vs CPU physics" in text and "SimplerEnv carrot on cpu physics" in text
    assert gpu_suite.simpler_lines(None, "gpu") == []

    with pytest.raises(ValueError, match="--simpler_sim_backend must be one of"):
        gpu_suite.GpuSuiteConfig(simpler_sim_backend="tpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(RuntimeError, match=r"^--simpler_sim_backend=gpu needs a CUDA GPU"):
        gpu_suite.GpuSuiteConfig(stages=["simpler"], simpler_sim_backend="gpu")
    assert gpu_suite.GpuSuiteConfig(stages=["salt"], simpler_sim_backend="gpu").stages == ["salt"]  # no stage
    assert gpu_suite.gpu_sim_backend(cfg) is None  # auto without CUDA: the CPU-physics episodes only
    assert (
        gpu_suite.gpu_sim_backend(gpu_suite.GpuSuiteConfig(stages=["salt"], simpler_sim_backend="cpu"))
        is None
    )
