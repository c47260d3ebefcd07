"""What an env episode is: its horizon, its expert (the generator's script, then idle), its gripper noise.

Episode ``k`` of a verb is :func:`lerobot_salt.data.synthetic.plan_episode` drawn from
``episode_rng(eval_seed, k)`` (default ``EVAL_SEED``, a seed ``SyntheticConfig`` refuses); the motion-only
siblings of a verb are the other verbs of its ``MOTION_ONLY_GROUPS`` group.
"""

from __future__ import annotations

import numpy as np

from lerobot_salt.data.synthetic import ACTION_KEY, MOTION_ONLY_GROUPS, SyntheticConfig
from lerobot_salt.envs.synthetic.world import GRIPPER_NOISE

# Steps per env episode: the generator's longest episode (SyntheticConfig.max_length).
HORIZON = SyntheticConfig().max_length


def siblings(verb: str) -> tuple[str, ...]:
    """The other verbs of ``verb``'s motion-only group (empty outside the groups)."""
    for group in MOTION_ONLY_GROUPS.values():
        if verb in group:
            return tuple(v for v in group if v != verb)
    return ()


def expert_actions(plan: dict, horizon: int = HORIZON) -> np.ndarray:
    """The plan's scripted actions, then idle actions (zero delta, last gripper command) up to ``horizon``."""
    actions = plan[ACTION_KEY].astype(np.float64)
    if len(actions) > horizon:
        raise ValueError(f"expert script has {len(actions)} steps, more than the horizon {horizon}")
    idle = np.zeros((horizon - len(actions), 7))
    idle[:, 6] = actions[-1, 6]
    return np.concatenate([actions, idle])


def gripper_noise(plan: dict, eval_seed: int, episode: int, horizon: int = HORIZON) -> np.ndarray:
    """The measured opening's noise of every frame: the plan's (the dataset's), then a stream of its own."""
    noise = plan["gripper_noise"]
    extra = max(0, horizon + 1 - len(noise))
    more = np.random.default_rng([eval_seed, episode, 1]).normal(0.0, GRIPPER_NOISE, size=extra)
    return np.concatenate([noise, more])
