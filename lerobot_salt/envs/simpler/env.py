"""One SimplerEnv WidowX task as a LeRobot-style gym env, and the vector envs lerobot-eval steps."""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from lerobot_salt.envs.rollouts import next_episode, vector_env
from lerobot_salt.envs.simpler.assets import check_assets, resolve_asset_root
from lerobot_salt.envs.simpler.batched import GPU_SIM_BACKENDS, SimplerWidowXBatchedEnv, check_sim_backend
from lerobot_salt.envs.simpler.conversions import (
    BRIDGE_ACTION_HIGH,
    BRIDGE_ACTION_LOW,
    bridge_state_from_ee_pose,
    bridge_to_maniskill_action,
    observation_space,
    resize_rgb,
)
from lerobot_salt.envs.simpler.maniskill import CAMERA, check_instruction, make_maniskill_env
from lerobot_salt.envs.simpler.tasks import CONTROL_FPS, SIMPLER_TASKS, resolve_tasks


class SimplerWidowXEnv(gym.Env):
    """One SimplerEnv WidowX task as a LeRobot-style gym env: BridgeV2 actions in, LeRobot observations out.

    The ManiSkill3 env is built on the first ``reset`` (lerobot-eval builds every task's envs up front) and
    freed by ``close``. ``reset(options={"episode_id": i})`` plays episode ``i``; a plain ``reset`` plays the
    next episode of the schedule (:mod:`lerobot_salt.envs.rollouts`). The episode is never terminated: it is
    truncated after ``max_steps`` steps.

    Args:
        task: friendly task name (spoon, carrot, stack, eggplant).
        episodes_per_task: episode ids cycle through ``0..episodes_per_task-1``.
        env_index: this env's index in its vector env, and ``num_envs`` the vector env's size.
        max_steps: episode length; None for the upstream horizon.
        image_key: camera name under ``pixels`` (policy key ``observation.images.<image_key>``).
        observation_height: height of that image; ``observation_width`` its width.
        asset_dir: see :func:`resolve_asset_root`.
        render_backend: "auto" (GPU when torch sees CUDA), "cpu" or "gpu".
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_FPS}

    def __init__(
        self,
        task: str = "carrot",
        *,
        episodes_per_task: int = 24,
        env_index: int = 0,
        num_envs: int = 1,
        max_steps: int | None = None,
        image_key: str = "image_0",
        observation_height: int = 256,
        observation_width: int = 256,
        asset_dir: str | None = None,
        render_backend: str = "auto",
    ):
        super().__init__()
        resolve_tasks(task)
        self.task = task
        self.task_description = SIMPLER_TASKS[task].instruction
        self.render_mode = "rgb_array"
        self._max_episode_steps = max_steps or SIMPLER_TASKS[task].max_steps
        self._episodes_per_task, self._env_index, self._num_envs = episodes_per_task, env_index, num_envs
        self._image_key, self._image_hw = image_key, (observation_height, observation_width)
        self._asset_dir, self._render_backend = asset_dir, render_backend
        self._env: gym.Env | None = None
        self._rollouts = 0  # plain resets so far: the schedule position
        self._episode: dict[str, Any] | None = None
        self._last_frame = np.zeros((480, 640, 3), dtype=np.uint8)
        self.observation_space = observation_space(image_key, observation_height, observation_width)
        self.action_space = spaces.Box(BRIDGE_ACTION_LOW, BRIDGE_ACTION_HIGH, dtype=np.float32)

    @property
    def maniskill_env(self) -> gym.Env:
        """The underlying ManiSkill3 env (built on first use)."""
        if self._env is None:
            asset_root = resolve_asset_root(self._asset_dir)
            self._env = make_maniskill_env(
                self.task, asset_root, self._render_backend, self._max_episode_steps
            )
            check_instruction(self._env, self.task)
        return self._env

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: ``options["episode_id"]`` if given, else the schedule's next one."""
        super().reset(seed=seed)
        episode_id, rollout, self._rollouts = next_episode(
            options, self._rollouts, self._env_index, self._num_envs, self._episodes_per_task
        )
        raw_obs, _ = self.maniskill_env.reset(seed=seed, options={"episode_id": torch.tensor([episode_id])})
        self._episode = {
            "episode_id": episode_id,
            "rollout": rollout,
            "seed": seed,
            "steps": 0,
            "any_success": False,
        }
        return self._observation(raw_obs), {"episode_id": episode_id, "is_success": False}

    def step(self, action: np.ndarray):
        """Apply one BridgeV2 action; the reward is 1.0 on the final step iff the task is solved then."""
        ep = self._episode
        if ep is None:
            raise RuntimeError("SimplerWidowXEnv.step() called before reset()")
        try:
            ms_action = bridge_to_maniskill_action(action)
        except ValueError as err:
            raise ValueError(
                f"task '{self.task}' episode {ep['episode_id']} step {ep['steps']}: {err}"
            ) from err
        raw_obs, _, _, _, raw_info = self.maniskill_env.step(torch.from_numpy(ms_action).reshape(1, 7))
        success = bool(raw_info["success"][0])
        ep["steps"] += 1
        ep["any_success"] |= success
        truncated = ep["steps"] >= self._max_episode_steps
        info = {"is_success": success, "episode_id": ep["episode_id"], "steps": ep["steps"]}
        if truncated:
            info.update(final_step_success=success, any_step_success=ep["any_success"])
        return self._observation(raw_obs), float(success and truncated), False, truncated, info

    def render(self) -> np.ndarray:
        """The last full-resolution camera frame (480, 640, 3) uint8, as the policy saw it before resizing."""
        return self._last_frame

    def close(self) -> None:
        """Free the ManiSkill3 env; a later reset builds it again."""
        if self._env is not None:
            self._env.close()
            self._env = None

    def _observation(self, raw_obs: dict) -> dict[str, Any]:
        frame = raw_obs["sensor_data"][CAMERA]["rgb"][0].cpu().numpy()  # (480, 640, 3) uint8
        self._last_frame = frame
        pose = self.maniskill_env.unwrapped.agent.controller.controllers["arm"].ee_pose_at_base
        state = bridge_state_from_ee_pose(
            pose.p[0].cpu().numpy(), pose.q[0].cpu().numpy(), float(raw_obs["agent"]["qpos"][0, 6])
        )
        return {"pixels": {self._image_key: resize_rgb(frame, *self._image_hw)}, "agent_pos": state}


def create_simpler_envs(
    tasks: list[str],
    n_envs: int = 1,
    use_async_envs: bool = False,
    sim_backend: str = "cpu",
    **env_kwargs: Any,
) -> dict[str, dict[int, gym.vector.VectorEnv]]:
    """One vector env of ``n_envs`` envs per task, as ``{task: {0: vector env}}`` (lerobot-eval's layout).

    Assets are checked here, before lerobot-eval loads the policy. Async vector envs (one process per env)
    are created lazily, one task at a time, through lerobot's ``_LazyAsyncVectorEnv``. With a GPU
    ``sim_backend`` ("gpu" / "physx_cuda") each task's vector env is one ManiSkill env of ``n_envs`` sub-envs
    instead (:class:`~lerobot_salt.envs.simpler.batched.SimplerWidowXBatchedEnv`, built on its first reset;
    ``use_async_envs`` does not apply); CUDA is checked here.
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    check_sim_backend(sim_backend)
    asset_root = resolve_asset_root(env_kwargs.get("asset_dir"))
    for task in tasks:
        check_assets(task, asset_root)
    out: dict[str, dict[int, gym.vector.VectorEnv]] = {}
    if sim_backend in GPU_SIM_BACKENDS:
        for task in tasks:
            out[task] = {
                0: SimplerWidowXBatchedEnv(task, num_envs=n_envs, sim_backend=sim_backend, **env_kwargs)
            }
        return out
    for task in tasks:
        fns = [
            partial(SimplerWidowXEnv, task, env_index=i, num_envs=n_envs, **env_kwargs) for i in range(n_envs)
        ]
        out[task] = {0: vector_env(fns, use_async_envs)}
    return out
