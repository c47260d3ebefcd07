"""ManiSkill's GPU simulation backend: one ManiSkill3 env of ``num_envs`` sub-envs as lerobot-eval's vector env.

``--env.sim_backend=gpu`` (or ``physx_cuda``) with ``--eval.batch_size=N`` builds, per task, one
:class:`SimplerWidowXBatchedEnv`: one ManiSkill3 env with ``num_envs=N`` on PhysX GPU, whose observations,
rewards and infos are torch tensors with a leading ``N`` dimension. It presents itself to lerobot-eval as the
CPU path's ``SyncVectorEnv`` of ``N`` :class:`~lerobot_salt.envs.simpler.env.SimplerWidowXEnv` does, with the
same results format:

- episode schedule: sub-env ``i``'s ``r``-th plain reset plays rollout ``r * N + i``, episode id
  ``rollout % episodes_per_task`` (:func:`lerobot_salt.envs.rollouts.next_episode`, as each CPU sub-env);
- seeds: ``reset(seed=[s_0, .., s_N-1])`` hands ``s_i`` to sub-env ``i`` (ManiSkill seeds each sub-env's
  episode RNG with its own seed); an int ``s`` means ``s, s+1, ..`` and None leaves ManiSkill unseeded;
- success: ManiSkill's ``info["success"]`` per sub-env, every step as ``info["is_success"]``; on the final
  step ``final_step_success`` / ``any_step_success``, and reward 1.0 iff successful then (SimplerEnv's rule);
- the conversions are the CPU path's, row by row (same functions, same inputs, so the same bits): BridgeV2
  actions -> ManiSkill actions, EE pose -> BridgeV2 state, the 640x480 frame resized with ``resize_rgb``;
- observations, rewards, ``terminated`` / ``truncated`` and infos are numpy, shaped and typed as
  ``SyncVectorEnv`` concatenates them (infos through gymnasium's own ``_add_info``: value arrays and
  ``_key`` masks); a step after the episode's end resets first (gymnasium's next-step autoreset).

The ManiSkill env is built on the first ``reset`` (lerobot-eval builds every task's env up front and steps
one task at a time) and freed by ``close``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from lerobot_salt.envs.rollouts import next_episode
from lerobot_salt.envs.simpler.assets import resolve_asset_root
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

# --env.sim_backend values: ManiSkill's CPU PhysX (one env per process, today's path) or its GPU PhysX.
SIM_BACKENDS = ("cpu", "gpu", "physx_cuda")
GPU_SIM_BACKENDS = ("gpu", "physx_cuda")
# Attributes every sub-env has, as lerobot-eval reads them through ``call`` / ``get_attr``.
_SUB_ENV_ATTRS = ("task", "task_description", "_max_episode_steps", "render_mode", "metadata")


def check_sim_backend(sim_backend: str, *, need_cuda: bool = True, flag: str = "--env.sim_backend") -> None:
    """Raise a one-line error naming ``flag`` for an unknown backend, or a GPU one where torch sees no CUDA."""
    if sim_backend not in SIM_BACKENDS:
        raise ValueError(f"{flag} must be one of {list(SIM_BACKENDS)}, got '{sim_backend}'")
    if need_cuda and sim_backend in GPU_SIM_BACKENDS and not torch.cuda.is_available():
        raise RuntimeError(
            f"{flag}={sim_backend} needs a CUDA GPU, but torch.cuda.is_available() is False on this machine: "
            f"use {flag}=cpu (the default)"
        )


class SimplerWidowXBatchedEnv(gym.vector.VectorEnv):
    """One SimplerEnv WidowX task on ManiSkill's GPU simulation: ``num_envs`` episodes in one ManiSkill env.

    A ``gym.vector.VectorEnv`` that lerobot-eval steps like the CPU path's ``SyncVectorEnv`` (module
    docstring). ``reset(options={"episode_id": i})`` plays episode ``i`` in every sub-env (as the options of a
    ``SyncVectorEnv`` reach every sub-env); a sequence of ``num_envs`` ids plays one per sub-env. Neither
    moves the schedule.

    Args:
        task: friendly task name (spoon, carrot, stack, eggplant).
        num_envs: sub-envs of the ManiSkill env (lerobot-eval's ``--eval.batch_size``).
        sim_backend: "gpu" or "physx_cuda" (ManiSkill's names of its GPU PhysX backend).
        episodes_per_task, max_steps, image_key, observation_height, observation_width, asset_dir,
            render_backend: as for :class:`~lerobot_salt.envs.simpler.env.SimplerWidowXEnv`.

    Raises:
        ValueError: for an unknown ``sim_backend`` or ``num_envs < 1``.
        RuntimeError: if torch sees no CUDA device (one line naming ``--env.sim_backend``).
    """

    def __init__(
        self,
        task: str = "carrot",
        *,
        num_envs: int = 1,
        sim_backend: str = "gpu",
        episodes_per_task: int = 24,
        max_steps: int | None = None,
        image_key: str = "image_0",
        observation_height: int = 256,
        observation_width: int = 256,
        asset_dir: str | None = None,
        render_backend: str = "auto",
    ):
        resolve_tasks(task)
        check_sim_backend(sim_backend)
        if sim_backend not in GPU_SIM_BACKENDS:
            raise ValueError(
                f"SimplerWidowXBatchedEnv runs ManiSkill's GPU simulation ({list(GPU_SIM_BACKENDS)}), got "
                f"'{sim_backend}': the CPU backend is SimplerWidowXEnv's, one env per process"
            )
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.task = task
        self.task_description = SIMPLER_TASKS[task].instruction
        self.render_mode = "rgb_array"
        self._max_episode_steps = max_steps or SIMPLER_TASKS[task].max_steps
        self.num_envs = num_envs
        self._sim_backend = "physx_cuda"
        self._episodes_per_task = episodes_per_task
        self._image_key, self._image_hw = image_key, (observation_height, observation_width)
        self._asset_dir, self._render_backend = asset_dir, render_backend
        self.metadata = {
            "render_modes": ["rgb_array"],
            "render_fps": CONTROL_FPS,
            "autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP,
        }
        self._env: gym.Env | None = None
        self._resets = 0  # plain resets so far (every sub-env's schedule position: they reset together)
        self._episodes: list[dict[str, Any]] | None = None
        self._needs_reset = False  # the episodes ended: the next step resets first (next-step autoreset)
        self._last_frames = np.zeros((num_envs, 480, 640, 3), dtype=np.uint8)
        self.single_observation_space = observation_space(image_key, observation_height, observation_width)
        self.single_action_space = spaces.Box(BRIDGE_ACTION_LOW, BRIDGE_ACTION_HIGH, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    @property
    def maniskill_env(self) -> gym.Env:
        """The underlying batched ManiSkill3 env (built on first use)."""
        if self._env is None:
            self._env = make_maniskill_env(
                self.task,
                resolve_asset_root(self._asset_dir),
                self._render_backend,
                self._max_episode_steps,
                num_envs=self.num_envs,
                sim_backend=self._sim_backend,
            )
            check_instruction(self._env, self.task)
        return self._env

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        """Start ``num_envs`` episodes: the schedule's next ones, or ``options["episode_id"]``'s."""
        seeds = self._seeds(seed)
        if options and "episode_id" in options:
            ids = options["episode_id"]
            ids = [int(ids)] * self.num_envs if np.ndim(ids) == 0 else [int(i) for i in ids]
            if len(ids) != self.num_envs:
                raise ValueError(
                    f"task '{self.task}': options['episode_id'] has {len(ids)} ids for {self.num_envs} envs"
                )
            rollouts: list[int | None] = [None] * self.num_envs
        else:
            scheduled = [
                next_episode(None, self._resets, i, self.num_envs, self._episodes_per_task)
                for i in range(self.num_envs)
            ]
            ids, rollouts = [s[0] for s in scheduled], [s[1] for s in scheduled]
            self._resets += 1
        env = self.maniskill_env
        device = getattr(env.unwrapped, "device", torch.device("cpu"))
        raw_obs, _ = env.reset(
            seed=None if seeds is None else list(seeds),
            options={"episode_id": torch.tensor(ids, device=device)},
        )
        self._episodes = [
            {"episode_id": ids[i], "rollout": rollouts[i], "seed": None if seeds is None else seeds[i]}
            for i in range(self.num_envs)
        ]
        self._steps = 0
        self._any_success = np.zeros(self.num_envs, dtype=bool)
        self._needs_reset = False
        infos: dict[str, Any] = {}
        for i in range(self.num_envs):
            infos = self._add_info(infos, {"episode_id": ids[i], "is_success": False}, i)
        return self._observation(raw_obs), infos

    def step(self, actions: np.ndarray):
        """Apply one BridgeV2 action per sub-env, (num_envs, 7); rewards as the CPU path pays them."""
        if self._episodes is None:
            raise RuntimeError("SimplerWidowXBatchedEnv.step() called before reset()")
        if self._needs_reset:  # gymnasium's next-step autoreset, as SyncVectorEnv does it
            obs, infos = self.reset()
            zeros = np.zeros(self.num_envs, dtype=np.bool_)
            return obs, np.zeros(self.num_envs, dtype=np.float64), zeros, zeros.copy(), infos
        env = self.maniskill_env
        raw_obs, _, _, _, raw_info = env.step(self._maniskill_actions(actions))
        success = raw_info["success"].reshape(self.num_envs).cpu().numpy().astype(bool)
        self._steps += 1
        self._any_success |= success
        truncated = self._steps >= self._max_episode_steps
        infos: dict[str, Any] = {}
        for i, ep in enumerate(self._episodes):
            info = {"is_success": bool(success[i]), "episode_id": ep["episode_id"], "steps": self._steps}
            if truncated:
                info.update(final_step_success=bool(success[i]), any_step_success=bool(self._any_success[i]))
            infos = self._add_info(infos, info, i)
        self._needs_reset = truncated
        rewards = np.array([float(bool(s) and truncated) for s in success], dtype=np.float64)
        return (
            self._observation(raw_obs),
            rewards,
            np.zeros(self.num_envs, dtype=np.bool_),
            np.full(self.num_envs, truncated, dtype=np.bool_),
            infos,
        )

    def render(self) -> tuple[np.ndarray, ...]:
        """Each sub-env's last full-resolution frame (480, 640, 3) uint8, as its policy saw it before resizing."""
        return tuple(self._last_frames[i] for i in range(self.num_envs))

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """A sub-env attribute, once per sub-env (``task``, ``task_description``, ``_max_episode_steps``, ..)."""
        if name not in _SUB_ENV_ATTRS:
            raise AttributeError(f"SimplerWidowXBatchedEnv sub-envs have no attribute '{name}'")
        return (getattr(self, name),) * self.num_envs

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """``render`` gives each sub-env's frame; other names their :meth:`get_attr` value."""
        if name == "render":
            return self.render()
        return self.get_attr(name)

    def close(self, **kwargs: Any) -> None:
        """Free the ManiSkill3 env; a later reset builds it again (lerobot-eval closes each task's env)."""
        if self._env is not None:
            self._env.close()
            self._env = None

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int] | None:
        """Per-sub-env seeds as ``SyncVectorEnv.reset`` hands them out; None when no sub-env is seeded."""
        if seed is None:
            return None
        if isinstance(seed, int | np.integer):
            return [int(seed) + i for i in range(self.num_envs)]
        seed = list(seed)
        if len(seed) != self.num_envs:
            raise ValueError(f"task '{self.task}': {len(seed)} seeds for {self.num_envs} envs")
        if all(s is None for s in seed):
            return None
        if any(s is None for s in seed):
            raise ValueError(
                f"task '{self.task}': seeds {seed} mix None and ints; ManiSkill seeds all or none"
            )
        return [int(s) for s in seed]

    def _maniskill_actions(self, actions: np.ndarray) -> torch.Tensor:
        """(num_envs, 7) BridgeV2 actions -> ManiSkill actions on the env's device, converted row by row."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, 7):
            raise ValueError(
                f"task '{self.task}' step {self._steps}: actions must have shape ({self.num_envs}, 7), got "
                f"{actions.shape}"
            )
        rows = []
        for i, (row, ep) in enumerate(zip(actions, self._episodes, strict=True)):
            try:
                rows.append(bridge_to_maniskill_action(row))
            except ValueError as err:
                raise ValueError(
                    f"task '{self.task}' env {i} episode {ep['episode_id']} step {self._steps}: {err}"
                ) from err
        device = getattr(self.maniskill_env.unwrapped, "device", torch.device("cpu"))
        return torch.from_numpy(np.stack(rows)).to(device)

    def _observation(self, raw_obs: dict) -> dict[str, Any]:
        frames = raw_obs["sensor_data"][CAMERA]["rgb"].cpu().numpy()  # (num_envs, 480, 640, 3) uint8
        self._last_frames = frames
        pose = self.maniskill_env.unwrapped.agent.controller.controllers["arm"].ee_pose_at_base
        p, q = pose.p.cpu().numpy(), pose.q.cpu().numpy()
        fingers = raw_obs["agent"]["qpos"][:, 6].cpu().numpy()
        states = [bridge_state_from_ee_pose(p[i], q[i], float(fingers[i])) for i in range(self.num_envs)]
        images = [resize_rgb(frames[i], *self._image_hw) for i in range(self.num_envs)]
        obs = {"pixels": {self._image_key: np.stack(images)}, "agent_pos": np.stack(states)}
        return {key: obs[key] for key in self.single_observation_space}  # SyncVectorEnv's (sorted) key order
