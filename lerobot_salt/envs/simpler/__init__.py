"""SimplerEnv WidowX (BridgeV2) tasks for ``lerobot-eval``, through the ManiSkill3 port of SimplerEnv.

Implements the visual-matching WidowX evaluation of SimplerEnv (Li et al. 2024, "Evaluating Real-World
Robot Manipulation Policies in Simulation") as a LeRobot ``EnvConfig`` (``--env.type=simpler_widowx``), on
``mani-skill==3.0.1`` (SAPIEN 3), which simulates and renders on a CPU (Mesa >= 25 lavapipe) or a GPU::

    policy action, BridgeV2 convention (dxyz, droll/dpitch/dyaw, gripper 0..1)          (7,)
        └─ bridge_to_maniskill_action ─→ ManiSkill3 controller (dxyz, XYZ Euler delta, gripper ±1)
    ManiSkill3 observation
        ├─ 3rd-view camera (480, 640, 3), resized ─→ pixels/<image_key> ─→ observation.images.image_0
        └─ EE pose + fingers ─→ bridge_state_from_ee_pose ─→ agent_pos ─→ observation.state   (7,)
    ManiSkill3 success, every step ─→ info["is_success"]            (LeRobot's "any step" rule)
                        final step ─→ info["final_step_success"]    (SimplerEnv's rule), and
                                      reward 1.0 on the final step iff successful, 0.0 otherwise

Protocol: an episode always runs ``max_steps`` steps (60; 120 for eggplant) and is never cut at success,
so SimplerEnv's final-step rule can be read after the fact. Since the reward is paid once, on the final
step, lerobot-eval's own ``eval_info.json`` carries both rules per episode: ``successes`` (any step) and
``sum_rewards`` (final step). Rollout ``k`` of a task (``k = rollout_index * n_envs + env_index``, the
order in which lerobot-eval hands out its seeds ``seed + k``) plays episode id ``k % episodes_per_task``;
:mod:`lerobot_salt.envs.simpler_report` turns the JSON into per-task rates with Wilson intervals.

One concern per module:

- ``tasks.py``: the four tasks (env id, instruction, horizon, asset files) and task-name parsing;
- ``rotations.py``: rotation matrices <-> BridgeV2 / ManiSkill3 Euler angles, SAPIEN quaternions;
- ``conversions.py``: BridgeV2 action -> ManiSkill3 action, EE pose -> BridgeV2 state, frame resizing, and
  the conventions both robots follow;
- ``assets.py``: the ManiSkill asset root, per-task asset checks, official vs stand-in copy;
- ``maniskill.py``: building a task's ManiSkill3 env (and the fix of its class-level greenscreen state);
- ``env.py``: :class:`SimplerWidowXEnv` and the vector envs lerobot-eval steps (episode schedule:
  :mod:`lerobot_salt.envs.rollouts`);
- ``batched.py``: :class:`SimplerWidowXBatchedEnv`, ManiSkill's GPU simulation (``--env.sim_backend=gpu``):
  ``--eval.batch_size`` episodes in one ManiSkill env, presented to lerobot-eval as the CPU vector env;
- ``config.py``: :class:`SimplerWidowXEnvConfig`, registered as ``simpler_widowx`` when this package is
  imported.

Every public name is importable from ``lerobot_salt.envs.simpler``, as when this package was one module.
"""

from lerobot_salt.envs.rollouts import episode_schedule
from lerobot_salt.envs.simpler.assets import (
    SimplerAssetsError,
    asset_source,
    check_assets,
    resolve_asset_root,
)
from lerobot_salt.envs.simpler.batched import (
    GPU_SIM_BACKENDS,
    SIM_BACKENDS,
    SimplerWidowXBatchedEnv,
    check_sim_backend,
)
from lerobot_salt.envs.simpler.config import SimplerWidowXEnvConfig
from lerobot_salt.envs.simpler.conversions import (
    BRIDGE_ACTION_HIGH,
    BRIDGE_ACTION_LOW,
    BRIDGE_DEFAULT_ROTATION,
    FINGER_CLOSED,
    FINGER_OPEN,
    GRIPPER_OPEN_THRESHOLD,
    bridge_state_from_ee_pose,
    bridge_to_maniskill_action,
    resize_rgb,
)
from lerobot_salt.envs.simpler.env import SimplerWidowXEnv, create_simpler_envs
from lerobot_salt.envs.simpler.maniskill import (
    CAMERA,
    MANISKILL_VERSION,
    SimplerRenderError,
    make_maniskill_env,
)
from lerobot_salt.envs.simpler.rotations import (
    euler_sxyz_to_matrix,
    matrix_to_euler_intrinsic_xyz,
    matrix_to_euler_sxyz,
    quat_wxyz_to_matrix,
)
from lerobot_salt.envs.simpler.tasks import (
    BRIDGE_ASSETS,
    CONTROL_FPS,
    SIMPLER_TASKS,
    SimplerTask,
    resolve_tasks,
)

__all__ = [
    "BRIDGE_ACTION_HIGH",
    "BRIDGE_ACTION_LOW",
    "BRIDGE_ASSETS",
    "BRIDGE_DEFAULT_ROTATION",
    "CAMERA",
    "CONTROL_FPS",
    "FINGER_CLOSED",
    "FINGER_OPEN",
    "GPU_SIM_BACKENDS",
    "GRIPPER_OPEN_THRESHOLD",
    "MANISKILL_VERSION",
    "SIMPLER_TASKS",
    "SIM_BACKENDS",
    "SimplerAssetsError",
    "SimplerRenderError",
    "SimplerTask",
    "SimplerWidowXBatchedEnv",
    "SimplerWidowXEnv",
    "SimplerWidowXEnvConfig",
    "asset_source",
    "bridge_state_from_ee_pose",
    "bridge_to_maniskill_action",
    "check_assets",
    "check_sim_backend",
    "create_simpler_envs",
    "episode_schedule",
    "euler_sxyz_to_matrix",
    "make_maniskill_env",
    "matrix_to_euler_intrinsic_xyz",
    "matrix_to_euler_sxyz",
    "quat_wxyz_to_matrix",
    "resize_rgb",
    "resolve_asset_root",
    "resolve_tasks",
]
