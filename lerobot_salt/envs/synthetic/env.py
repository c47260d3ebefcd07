"""The synthetic dataset's world as a LeRobot env: ``lerobot-eval --env.type=salt_synthetic``.

Each verb is one lerobot-eval task (its ``task_group``), run for ``--eval.n_episodes`` rollouts. Rollout ``k`` of
a verb (``k = reset_count * n_envs + env_index``, lerobot-eval's order) plays episode id ``k % episodes``, whose
scene, EE start, instruction and expert are :func:`lerobot_salt.data.synthetic.plan_episode` drawn from
``episode_rng(eval_seed, id)``: ``eval_seed`` (default ``EVAL_SEED``) is refused by ``SyntheticConfig``, so no
dataset ever shares an evaluation episode's random stream. The reset seed lerobot-eval passes is recorded, not
used: the world is deterministic given the episode id.

Observations are the dataset's: ``pixels/image_0`` -> ``observation.images.image_0`` (uint8, image_size²,
the generator's renderer) and ``agent_pos`` -> ``observation.state`` (float32[7]: EE pose, measured gripper
opening); ``task_description`` is the instruction. Actions are the dataset's (7-D: EE pose deltas, gripper
command, open iff > 0.5) and are executed by :class:`lerobot_salt.envs.synthetic.world.World`.

An episode always runs ``max_steps`` steps (default 60, the generator's longest episode) and is judged at its
end by :func:`lerobot_salt.envs.synthetic.success.judge`: ``info["is_success"]`` is False before the final step
and the verdict on it (so lerobot-eval's any-step rule is the final-step rule), the reward 1.0 on the final
step iff successful. The final info also carries ``outcome_success``, ``manner_success`` and ``failed`` (the
checks that failed); every finished episode appends one JSON line to ``episode_log`` (default
``<lerobot-eval --output_dir>/episodes.jsonl``: verb, episode id, rollout, instruction, flags, every check).
"""

from __future__ import annotations

import difflib
import inspect
import json
import logging
import os
import string
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_salt.data.synthetic import (
    EVAL_SEED,
    FPS,
    GENERATOR_VERSION,
    INSTRUCTION_TEMPLATES,
    VERB_CLASSES,
    SyntheticConfig,
    episode_rng,
    fill_template,
    plan_episode,
)
from lerobot_salt.data.synthetic_render import Renderer
from lerobot_salt.envs.rollouts import next_episode, vector_env
from lerobot_salt.envs.synthetic.episodes import HORIZON, expert_actions, gripper_noise
from lerobot_salt.envs.synthetic.success import CHECKS, judge
from lerobot_salt.envs.synthetic.world import World

EPISODE_LOG = "episodes.jsonl"  # the per-episode log's name under lerobot-eval's --output_dir ("auto")

logger = logging.getLogger(__name__)

IMAGE_KEY = "image_0"  # the camera under `pixels`: the policy sees observation.images.image_0
ENV_VERBS: tuple[str, ...] = tuple(v for v in VERB_CLASSES if v in CHECKS)
_SLOTS = {"obj", "loc", "dir", "rot"}


def resolve_verbs(verbs: list[str] | tuple[str, ...]) -> list[str]:
    """Validate verb names ("pick_up" = "pick up"); ``["all"]`` or empty = every verb of the env.

    Raises:
        ValueError: for an unknown or repeated verb, with the closest valid name.
    """
    names = [v.strip().replace("_", " ") for v in verbs if v.strip()]
    if not names or names == ["all"]:
        return list(ENV_VERBS)
    for name in names:
        if name not in ENV_VERBS:
            close = difflib.get_close_matches(name, ENV_VERBS, n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise ValueError(f"Unknown verb '{name}' in --env.verbs. Valid: {list(ENV_VERBS)}.{hint}")
    if len(set(names)) != len(names):
        raise ValueError(f"--env.verbs {names} names a verb twice")
    return names


def load_instructions(path: str | os.PathLike, verbs: list[str]) -> dict[str, list[str]]:
    """Instruction templates per verb from a JSON file ``{verb: [template, ...]}`` (slots {obj} {loc} {dir} {rot}).

    Raises:
        ValueError: naming the file and the verb or template at fault.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(
            f"--env.instructions={path}: cannot read a JSON object of templates ({err})"
        ) from err
    if not isinstance(data, dict):
        raise ValueError(
            f"--env.instructions={path}: expected {{verb: [template, ...]}}, got {type(data).__name__}"
        )
    out = {}
    for key, templates in data.items():
        verb = key.replace("_", " ")
        if verb not in ENV_VERBS:
            close = difflib.get_close_matches(verb, ENV_VERBS, n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise ValueError(f"--env.instructions={path}: unknown verb '{key}'.{hint}")
        if not isinstance(templates, list) or not templates or not all(isinstance(t, str) for t in templates):
            raise ValueError(f"--env.instructions={path}: '{key}' must map to a non-empty list of strings")
        for t in templates:
            try:
                slots = {f for _, f, _, _ in string.Formatter().parse(t) if f is not None}
            except ValueError as err:
                raise ValueError(f"--env.instructions={path}: template {t!r} of '{key}': {err}") from err
            if slots - _SLOTS:
                raise ValueError(
                    f"--env.instructions={path}: template {t!r} of '{key}' uses slots {sorted(slots - _SLOTS)}; "
                    f"allowed: {sorted(_SLOTS)}"
                )
            if t in INSTRUCTION_TEMPLATES[verb]:
                logger.warning("instruction template %r of '%s' is one the training data uses", t, verb)
        out[verb] = list(templates)
    missing = [v for v in verbs if v not in out]
    if missing:
        raise ValueError(
            f"--env.instructions={path} has no templates for {missing}: give every --env.verbs verb some"
        )
    return out


def validate_action(action: Any, where: str) -> np.ndarray:
    """``action`` as a finite float64 (7,) array, else a ValueError starting with ``where``."""
    arr = np.asarray(action, dtype=np.float64)
    if arr.shape != (7,):
        raise ValueError(
            f"{where}: action must have shape (7,) (dx, dy, dz, droll, dpitch, dyaw, gripper), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = [i for i in range(7) if not np.isfinite(arr[i])]
        raise ValueError(f"{where}: action has non-finite values at dims {bad}: {arr.tolist()}")
    return arr


class SyntheticEnv(gym.Env):
    """One verb of the synthetic world as a gym env (see the module docstring).

    Args:
        verb: the verb every episode of this env plays.
        episodes: episode ids cycle through ``0..episodes-1``.
        env_index, num_envs: this env's index in its vector env and that vector env's size.
        image_size: side of the observed image; ``render_size`` the side of ``render()``'s (videos).
        eval_seed: the seed of the episodes' random streams.
        max_steps: steps per episode (judged at the last).
        instructions: templates per verb replacing the generator's instructions (None: the generator's).
        episode_log: append one JSON line per finished episode to this file (None: no log).
        distractors: draw the scene's distractor objects (False: the same episodes without them, as a dataset
            made with ``--distractors=false``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        verb: str = "put",
        *,
        episodes: int = 1000,
        env_index: int = 0,
        num_envs: int = 1,
        image_size: int = 128,
        render_size: int = 256,
        eval_seed: int = EVAL_SEED,
        max_steps: int = HORIZON,
        instructions: dict[str, list[str]] | None = None,
        episode_log: str | None = None,
        distractors: bool = True,
    ):
        super().__init__()
        self.verb = resolve_verbs([verb])[0]
        self.task = self.verb
        self.task_description = ""
        self.render_mode = "rgb_array"
        self._max_episode_steps = max_steps
        self._episodes, self._env_index, self._num_envs = episodes, env_index, num_envs
        self._image_size, self._render_size = image_size, render_size
        self._eval_seed, self._instructions, self._episode_log = eval_seed, instructions, episode_log
        self._distractors = distractors
        self._rollouts = 0
        self._episode: dict[str, Any] | None = None
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({IMAGE_KEY: spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)}),
                "agent_pos": spaces.Box(-np.inf, np.inf, (7,), np.float32),
            }
        )
        self.action_space = spaces.Box(-np.inf, np.inf, (7,), np.float32)

    # -------------------------------------------------------------------------------------------- episodes

    def episode_plan(self, episode_id: int) -> dict:
        """The scene, start, expert actions, gripper noise and instruction of episode ``episode_id``."""
        plan = plan_episode(episode_rng(self._eval_seed, episode_id), self.verb, SyntheticConfig(
            image_size=self._image_size, distractors=self._distractors))  # fmt: skip
        if self._instructions is not None:
            templates = self._instructions[self.verb]
            pick = np.random.default_rng([self._eval_seed, episode_id, 2]).integers(len(templates))
            plan["task"] = fill_template(templates[pick], plan["scene"])
        return plan

    def expert_actions(self) -> np.ndarray:
        """The current episode's expert: its scripted actions, then idle up to ``max_steps`` (max_steps, 7)."""
        if self._episode is None:
            raise RuntimeError("SyntheticEnv.expert_actions() called before reset()")
        return expert_actions(self._episode["plan"], self._max_episode_steps)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: ``options["episode_id"]`` if given, else the schedule's next one."""
        super().reset(seed=seed)
        episode_id, rollout, self._rollouts = next_episode(
            options, self._rollouts, self._env_index, self._num_envs, self._episodes
        )
        plan = self.episode_plan(episode_id)
        noise = gripper_noise(plan, self._eval_seed, episode_id, self._max_episode_steps)
        self.world = World(plan["scene"], plan["start"], noise)
        self.renderer = Renderer(plan["scene"], self._image_size)
        self._video = (
            Renderer(plan["scene"], self._render_size) if self._render_size != self._image_size else None
        )
        self.task_description = plan["task"]
        self._episode = {
            "episode_id": episode_id,
            "rollout": rollout,
            "seed": seed,
            "plan": plan,
            "done": False,
        }
        return self._observation(), {"episode_id": episode_id, "is_success": False}

    def step(self, action: np.ndarray):
        """Execute one action; the last of ``max_steps`` steps is judged (reward 1.0 iff successful)."""
        ep = self._episode
        if ep is None:
            raise RuntimeError("SyntheticEnv.step() called before reset()")
        where = f"salt_synthetic verb '{self.verb}' episode {ep['episode_id']} step {self.world.t}"
        if ep["done"]:
            raise RuntimeError(
                f"{where}: the episode ended after {self._max_episode_steps} steps; call reset()"
            )
        self.world.step(validate_action(action, where))
        truncated = self.world.t >= self._max_episode_steps
        info: dict[str, Any] = {"episode_id": ep["episode_id"], "steps": self.world.t, "is_success": False}
        reward = 0.0
        if truncated:
            ep["done"] = True
            verdict = judge(self.verb, self.world.traj, ep["plan"]["scene"])
            reward = float(verdict["success"])
            info.update(
                is_success=verdict["success"], outcome_success=verdict["outcome"],
                manner_success=verdict["manner"], failed=verdict["failed"],
            )  # fmt: skip
            self.last_verdict = verdict
            if self._episode_log:
                self._log(verdict)
        return self._observation(), reward, False, truncated, info

    def render(self) -> np.ndarray:
        """The current frame at ``render_size`` (lerobot-eval's videos); black before the first reset."""
        if self._episode is None:
            return np.zeros((self._render_size, self._render_size, 3), dtype=np.uint8)
        if self._video is None:
            return self._frame(self.renderer)
        return self._frame(self._video)

    # ------------------------------------------------------------------------------------------- helpers

    def _frame(self, renderer: Renderer) -> np.ndarray:
        state = self.world.observed_state().astype(np.float32)
        return np.asarray(renderer.frame(state, self.world.obj.astype(np.float32)))

    def _observation(self) -> dict[str, Any]:
        state = self.world.observed_state().astype(np.float32)
        image = np.asarray(self.renderer.frame(state, self.world.obj.astype(np.float32)))
        return {"pixels": {IMAGE_KEY: image}, "agent_pos": state}

    def _log(self, verdict: dict) -> None:
        ep = self._episode
        record = {
            "verb": self.verb, "episode_id": ep["episode_id"], "rollout": ep["rollout"], "seed": ep["seed"],
            "eval_seed": self._eval_seed, "generator_version": GENERATOR_VERSION, "steps": self.world.t,
            "instruction": self.task_description,
            "success": verdict["success"], "outcome_success": verdict["outcome"],
            "manner_success": verdict["manner"], "failed": verdict["failed"],
            "checks": {k: {"value": v["value"], "passed": v["passed"]} for k, v in verdict["checks"].items()},
        }  # fmt: skip
        path = Path(self._episode_log)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a") as f:  # one line per write: appends from several processes do not interleave
            f.write(json.dumps(record) + "\n")


def _from_callers(match, depth: int = 6) -> Any:
    """The first local variable ``(name, value)`` accepted by ``match`` in the ``depth`` frames above the caller.

    How the env reads what lerobot-eval does not pass to an ``EnvConfig`` (its ``--output_dir``, the policy
    config, ``--rename_map``); None when not found (the env was built some other way).
    """
    frame = inspect.currentframe()
    try:
        caller = frame.f_back.f_back if frame is not None and frame.f_back is not None else None
        for _ in range(depth):
            if caller is None:
                return None
            for name, value in caller.f_locals.items():
                if match(name, value):
                    return value
            caller = caller.f_back
        return None
    finally:
        del frame


def check_policy_features(policy_cfg: Any, image_keys: list[str], rename_map: dict | None = None) -> None:
    """Refuse a policy whose camera inputs the env does not provide.

    Raises:
        ValueError: naming the missing keys, what the env provides and how to fix it.
    """
    inputs = getattr(policy_cfg, "input_features", None) or {}
    wanted = sorted(k for k, ft in inputs.items() if getattr(ft, "type", None) is FeatureType.VISUAL)
    provided = sorted((rename_map or {}).get(k, k) for k in image_keys)
    missing = [k for k in wanted if k not in provided]
    if missing:
        rename = f'--rename_map=\'{{"{image_keys[0]}": "{missing[0]}"}}\''
        fix = (
            f"salt_synthetic has {len(provided)} camera(s): evaluate a policy trained on the synthetic dataset"
            if len(wanted) > len(provided)
            else f"map the env's camera with {rename} or evaluate a policy trained on the synthetic dataset"
        )
        raise ValueError(
            f"the policy expects camera inputs {wanted} but --env.type=salt_synthetic provides {provided}: "
            f"missing {missing}. Fix: {fix}"
        )


@EnvConfig.register_subclass("salt_synthetic")
@dataclass
class SaltSyntheticEnvConfig(EnvConfig):
    """The synthetic dataset's world, closed loop (docs/closed_loop.md).

    Example: ``lerobot-eval --policy.path=<checkpoint> --env.type=salt_synthetic --env.verbs=[put,push]
    --eval.n_episodes=20 --eval.batch_size=1 --output_dir=outputs/eval``, then
    ``lerobot-salt-closed-loop-report --eval_dir=outputs/eval``.
    """

    # Verbs to evaluate, one lerobot-eval task each ("pick_up" or "pick up"); empty or [all]: every verb.
    verbs: list[str] = field(default_factory=lambda: list(ENV_VERBS))
    # Episode ids per verb: rollout k plays id k % episodes (ids are the same scenes for every verb of a group).
    episodes: int = 1000
    # Observed image side (the dataset's default 128); videos are rendered at render_size.
    image_size: int = 128
    render_size: int = 256
    # Seed of the evaluation episodes' random streams (SyntheticConfig refuses this seed for datasets).
    eval_seed: int = EVAL_SEED
    # Steps per episode (judged at the last): the generator's longest episode.
    max_steps: int = HORIZON
    # JSON file {verb: [template, ...]} replacing the instructions (paraphrases never seen in training).
    instructions: str | None = None
    # Append one JSON line per finished episode (flags and checks) to this file; the report reads it. "auto":
    # <lerobot-eval's --output_dir>/episodes.jsonl when lerobot-eval builds the env, else no log; None: no log.
    episode_log: str | None = "auto"
    # Draw the distractor objects (the training dataset's --distractors; the same episodes either way).
    distractors: bool = True
    fps: int = FPS
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.verbs = resolve_verbs(self.verbs)
        if self.episodes < 1:
            raise ValueError(f"--env.episodes must be >= 1, got {self.episodes}")
        if not 8 <= self.image_size <= 1024 or not 8 <= self.render_size <= 2048:
            raise ValueError(f"--env.image_size must be in [8, 1024] (got {self.image_size}), render_size in "
                             f"[8, 2048] (got {self.render_size})")  # fmt: skip
        if self.max_steps < HORIZON:
            raise ValueError(
                f"--env.max_steps={self.max_steps} is shorter than the longest expert episode ({HORIZON} steps)"
            )
        if self.eval_seed != EVAL_SEED:
            logger.warning("--env.eval_seed=%d: make sure no training dataset used this seed", self.eval_seed)
        if self.instructions is not None:
            load_instructions(self.instructions, self.verbs)
        pixels = f"pixels/{IMAGE_KEY}"
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,)),
            pixels: PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
        }
        self.features_map = {ACTION: ACTION, pixels: f"{OBS_IMAGES}.{IMAGE_KEY}", "agent_pos": OBS_STATE}

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`SyntheticEnv` besides the verb."""
        return {
            "episodes": self.episodes, "image_size": self.image_size, "render_size": self.render_size,
            "eval_seed": self.eval_seed, "max_steps": self.max_steps, "episode_log": self.episode_log,
            "distractors": self.distractors,
            "instructions": load_instructions(self.instructions, self.verbs) if self.instructions else None,
        }  # fmt: skip

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{verb: {0: vector env of n_envs}}`` for every selected verb."""
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        if self.episode_log == "auto":
            eval_cfg = _from_callers(
                lambda name, v: name == "cfg" and hasattr(v, "output_dir") and hasattr(v, "eval")
            )
            self.episode_log = str(Path(eval_cfg.output_dir) / EPISODE_LOG) if eval_cfg is not None else None
            logger.info(
                "salt_synthetic episode log: %s", self.episode_log or "none (not run by lerobot-eval)"
            )
        if self.episode_log and Path(self.episode_log).exists() and Path(self.episode_log).stat().st_size:
            raise FileExistsError(
                f"--env.episode_log={self.episode_log} already holds episodes (of an earlier run?): appending "
                "would mix two runs; pass a new --output_dir or --env.episode_log, or remove that file"
            )
        kwargs = self.gym_kwargs
        out: dict[str, dict[int, gym.vector.VectorEnv]] = {}
        for verb in self.verbs:
            fns = [partial(SyntheticEnv, verb, env_index=i, num_envs=n_envs, **kwargs) for i in range(n_envs)]
            out[verb] = {0: vector_env(fns, use_async_envs)}
        return out

    def get_env_processors(self):
        """LeRobot's identity pipelines, after checking the policy's camera inputs against the env's.

        lerobot-eval calls this through ``make_env_pre_post_processors(env_cfg, policy_cfg)`` after loading the
        policy and before any rollout: the policy config (and lerobot-eval's ``rename_map``) are read from the
        calling frames, so a policy that needs another camera fails here with a clear message instead of at
        its first step. Called from anywhere else, nothing is checked.
        """
        policy_cfg = _from_callers(lambda name, v: name == "policy_cfg")
        eval_cfg = _from_callers(lambda name, v: name == "cfg" and hasattr(v, "rename_map"))
        rename_map = eval_cfg.rename_map if eval_cfg is not None else None
        if policy_cfg is not None:
            check_policy_features(policy_cfg, [f"{OBS_IMAGES}.{IMAGE_KEY}"], rename_map)
        return super().get_env_processors()
