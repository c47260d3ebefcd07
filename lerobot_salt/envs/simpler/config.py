"""``--env.type=simpler_widowx``: the LeRobot ``EnvConfig`` of the SimplerEnv WidowX tasks."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_salt.envs.simpler.batched import check_sim_backend
from lerobot_salt.envs.simpler.env import create_simpler_envs
from lerobot_salt.envs.simpler.tasks import CONTROL_FPS, resolve_tasks


@EnvConfig.register_subclass("simpler_widowx")
@dataclass
class SimplerWidowXEnvConfig(EnvConfig):
    """SimplerEnv WidowX/BridgeV2 visual-matching tasks (ManiSkill3 port) for ``lerobot-eval``.

    Example: ``lerobot-eval --env.type=simpler_widowx --env.task=all --eval.n_episodes=72 --eval.batch_size=1
    --policy.path=<checkpoint> --output_dir=outputs/eval/simpler``, then
    ``lerobot-salt-simpler-report --eval_dir=outputs/eval/simpler`` (docs/simpler.md).
    """

    # Tasks: "all", or comma-separated names among spoon, carrot, stack, eggplant.
    task: str = "all"
    # Control frequency (Hz) of BridgeV2 and the ManiSkill3 port; also the fps of lerobot-eval's videos.
    fps: int = CONTROL_FPS
    # Episode ids 0..episodes_per_task-1 (SimplerEnv: 24). --eval.n_episodes runs that many rollouts per task,
    # cycling through the ids with seeds seed, seed+1, ...: use a multiple (72 = 3 x 24 is the protocol).
    episodes_per_task: int = 24
    # Steps per episode; None = upstream (60; 120 for eggplant). Episodes are never cut at success.
    max_steps: int | None = None
    # Camera name under `pixels`: the policy sees observation.images.<image_key> (BridgeV2's main camera is
    # image_0).
    image_key: str = "image_0"
    # Size the 640x480 frame is resized to (squashed, as BridgeV2 stores it).
    observation_height: int = 256
    observation_width: int = 256
    # ManiSkill asset root holding data/ (or that data folder itself); None: $MS_ASSET_DIR, else ~/.maniskill.
    asset_dir: str | None = None
    # Renderer: "auto" (GPU when torch sees CUDA, else CPU through Mesa lavapipe), "cpu" or "gpu".
    render_backend: str = "auto"
    # Physics: "cpu" (ManiSkill's CPU PhysX, one env per sub-env of lerobot-eval's vector env), or "gpu" /
    # "physx_cuda" (ManiSkill's GPU PhysX: one env of --eval.batch_size sub-envs per task; needs CUDA).
    sim_backend: str = "cpu"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        resolve_tasks(self.task)
        if self.episodes_per_task < 1:
            raise ValueError(f"episodes_per_task must be >= 1, got {self.episodes_per_task}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {self.max_steps}")
        if min(self.observation_height, self.observation_width) < 8:
            raise ValueError(
                f"observation_height and observation_width must be >= 8, got {self.observation_height}x"
                f"{self.observation_width}"
            )
        if self.render_backend not in ("auto", "cpu", "gpu"):
            raise ValueError(f"render_backend must be 'auto', 'cpu' or 'gpu', got '{self.render_backend}'")
        check_sim_backend(self.sim_backend, need_cuda=False)  # CUDA is checked when the envs are built
        pixels = f"pixels/{self.image_key}"
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,)),
            pixels: PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.observation_height, self.observation_width, 3)
            ),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
        }
        self.features_map = {ACTION: ACTION, pixels: f"{OBS_IMAGES}.{self.image_key}", "agent_pos": OBS_STATE}

    @property
    def task_names(self) -> list[str]:
        """The selected friendly task names."""
        return resolve_tasks(self.task)

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`SimplerWidowXEnv` besides the task."""
        return {
            "episodes_per_task": self.episodes_per_task,
            "max_steps": self.max_steps,
            "image_key": self.image_key,
            "observation_height": self.observation_height,
            "observation_width": self.observation_width,
            "asset_dir": self.asset_dir,
            "render_backend": self.render_backend,
        }

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{task: {0: vector env}}`` for every selected task (one batched ManiSkill env each on a GPU sim)."""
        return create_simpler_envs(
            self.task_names, n_envs, use_async_envs, sim_backend=self.sim_backend, **self.gym_kwargs
        )
