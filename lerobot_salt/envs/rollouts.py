"""How lerobot-eval hands out rollouts, shared by the plugin's envs (SimplerEnv WidowX, salt_synthetic).

lerobot-eval steps one vector env of ``n_envs`` envs per task and resets them together; rollout ``k`` of a
task (``k = resets * n_envs + env_index``, the order in which lerobot-eval hands out its seeds ``seed + k``)
plays episode id ``k % episodes``, so a task's episodes are the same whatever ``n_envs`` is. A reset may also
name its episode (``options={"episode_id": i}``), which leaves the schedule where it was.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym


def episode_schedule(rollout: int, episodes: int) -> tuple[int, int]:
    """Episode id and repeat number of a task's ``rollout``-th episode (ids cycle 0..episodes-1)."""
    return rollout % episodes, rollout // episodes


def next_episode(
    options: dict | None, resets: int, env_index: int, num_envs: int, episodes: int
) -> tuple[int, int | None, int]:
    """The episode a reset plays: ``(episode_id, rollout, resets)``, ``resets`` counting plain resets so far.

    ``options["episode_id"]`` when given (rollout None, ``resets`` unchanged), else the schedule's next one:
    rollout ``resets * num_envs + env_index``, its :func:`episode_schedule` id, and ``resets + 1``.
    """
    if options and "episode_id" in options:
        return int(options["episode_id"]), None, resets
    rollout = resets * num_envs + env_index
    return episode_schedule(rollout, episodes)[0], rollout, resets + 1


def vector_env(fns: Sequence[Callable[[], gym.Env]], use_async_envs: bool) -> gym.vector.VectorEnv:
    """A task's vector env: ``SyncVectorEnv(fns)``, or LeRobot's lazy async one.

    With ``use_async_envs`` and several envs: ``_LazyAsyncVectorEnv`` (one process per env, started when
    lerobot-eval reaches the task), whose spaces are read from a probe env built here with ``fns[0]``.
    """
    if use_async_envs and len(fns) > 1:
        from lerobot.envs.utils import _LazyAsyncVectorEnv

        probe = fns[0]()
        return _LazyAsyncVectorEnv(list(fns), probe.observation_space, probe.action_space, probe.metadata)
    return gym.vector.SyncVectorEnv(fns)
