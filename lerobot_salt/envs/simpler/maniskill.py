"""Building a task's ManiSkill3 env: asset path, version check, renderer errors, the class-level patch."""

from __future__ import annotations

import logging
import os
import sys
import threading
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

from lerobot_salt.envs.simpler.assets import SimplerAssetsError, check_assets
from lerobot_salt.envs.simpler.tasks import SIMPLER_TASKS

logger = logging.getLogger(__name__)

CAMERA = "3rd_view_camera"  # ManiSkill3's name for the BridgeV2 over-the-shoulder camera (image_0).
MANISKILL_VERSION = "3.0.1"  # the version whose EE controller convention conversions.py converts to


class SimplerRenderError(RuntimeError):
    """SAPIEN could not start a Vulkan renderer."""


def _point_maniskill_at(asset_root: Path) -> None:
    """Make ManiSkill read ``asset_root/data``: it fixes its asset path when first imported."""
    mani_skill = sys.modules.get("mani_skill")
    if mani_skill is None:
        os.environ["MS_ASSET_DIR"] = str(asset_root)
        return
    if Path(mani_skill.ASSET_DIR).resolve() != (asset_root / "data").resolve():
        raise SimplerAssetsError(
            f"mani_skill was already imported with its assets at {mani_skill.ASSET_DIR}, not "
            f"{asset_root / 'data'}: set MS_ASSET_DIR={asset_root} before anything imports mani_skill, "
            "or use one asset_dir per process."
        )


_MAKE_LOCK = threading.Lock()


def make_maniskill_env(
    task: str,
    asset_root: Path,
    render_backend: str,
    max_episode_steps: int,
    *,
    num_envs: int = 1,
    sim_backend: str = "cpu",
) -> gym.Env:
    """Build the ManiSkill3 env of a task after checking its assets: CPU physics and one env by default.

    ``sim_backend="physx_cuda"`` with ``num_envs=N`` builds ManiSkill's batched GPU env instead (one env of
    ``N`` sub-envs, :mod:`lerobot_salt.envs.simpler.batched`).

    ManiSkill3 3.0.1 keeps two greenscreen containers at class level (``BaseDigitalTwinEnv``): the background
    photo per camera and the objects kept in front of it. A second bridge env in the same process overwrites
    the first one's background (carrot shows the sink photo once an eggplant env exists) and inherits its
    object list. Each env built here gets fresh containers and keeps its own background. The renderer is kept
    alive between envs (:func:`_keep_renderer_alive`).
    """
    check_assets(task, asset_root)
    _point_maniskill_at(asset_root)
    import mani_skill
    import mani_skill.envs  # noqa: F401  (registers the env ids)
    from mani_skill.envs.tasks.digital_twins.base_env import BaseDigitalTwinEnv

    if mani_skill.__version__ != MANISKILL_VERSION:
        logger.warning(
            "mani-skill %s is installed; the action conversion follows %s's EE controller (XYZ Euler deltas)",
            mani_skill.__version__,
            MANISKILL_VERSION,
        )

    backend = ("gpu" if _cuda_available() else "cpu") if render_backend == "auto" else render_backend
    with _MAKE_LOCK:
        BaseDigitalTwinEnv._rgb_overlay_images = {}
        BaseDigitalTwinEnv._objects_to_remove_from_greenscreen = []
        try:
            env = gym.make(
                SIMPLER_TASKS[task].env_id,
                obs_mode="rgb+segmentation",
                num_envs=num_envs,
                sim_backend=sim_backend,
                render_backend=backend,
                max_episode_steps=max_episode_steps,
            )
        except SystemExit as err:  # ManiSkill's exit() after its download prompt
            raise SimplerAssetsError(
                f"ManiSkill refused to build '{task}' for missing assets under {asset_root}"
            ) from err
        except RuntimeError as err:
            if "vk::" in str(err) or "vulkan" in str(err).lower():
                raise SimplerRenderError(
                    f"SAPIEN could not start its Vulkan renderer ({err}). A CPU-only machine needs Mesa "
                    ">= 25 software Vulkan (lavapipe): run `bash tools/install_system_deps.sh` as root on "
                    "Debian 12, or install mesa-vulkan-drivers >= 25 and libvulkan1."
                ) from err
            raise
        env.unwrapped._rgb_overlay_images = dict(BaseDigitalTwinEnv._rgb_overlay_images)
        _keep_renderer_alive(env.unwrapped._render_device)
    return env


def check_instruction(env: gym.Env, task: str) -> None:
    """Refuse a built env whose language instruction is not the task's (the policy would be prompted wrongly)."""
    instruction = env.unwrapped.get_language_instruction()[0]
    expected = SIMPLER_TASKS[task].instruction
    if instruction != expected:
        raise RuntimeError(f"ManiSkill's '{task}' instruction is {instruction!r}, expected {expected!r}")


_RENDER_ANCHORS: dict[str, Any] = {}


def _keep_renderer_alive(device) -> None:
    """Hold one SAPIEN render system per device for the life of the process.

    SAPIEN shuts its renderer down when the last scene goes, and the next env then pays its start-up again
    (~20 s on lavapipe: the shaders are compiled anew). lerobot-eval closes each task's envs before the next
    task, so without this every task of ``--env.task=all`` would pay it.
    """
    import sapien

    if device is not None and str(device) not in _RENDER_ANCHORS:
        _RENDER_ANCHORS[str(device)] = sapien.render.RenderSystem(device)


def _cuda_available() -> bool:
    return torch.cuda.is_available()
