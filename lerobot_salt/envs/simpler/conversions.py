"""BridgeV2 <-> ManiSkill3 WidowX: the action, state and image conversions (pure functions).

Conventions (both robots share the WidowX ``base_link`` frame: x forward, y left, z up; metres, radians):

- BridgeV2 Euler angles are extrinsic x-y-z ("sxyz" in transforms3d): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
  (``eulerAnglesToRotationMatrix`` of rail-berkeley/bridge_data_robot).
- A BridgeV2 action rotates the EE about its own position with base-aligned axes and translates it in the
  base frame: ``R_next = R_delta @ R_prev``, ``p_next = p_prev + dxyz`` (``action2transform_local``).
- ManiSkill3 3.0.1's ``PDEEPoseController`` (frame ``root_translation:root_aligned_body_rotation``) composes
  the same way, but reads ``action[3:6]`` as intrinsic XYZ Euler angles: ``R_delta = Rx(a) @ Ry(b) @ Rz(c)``
  (SimplerEnv's original SAPIEN 2 controller read an axis-angle). The conversion re-parametrizes the same
  matrix, so it is exact.
- BridgeV2's state orientation is relative to the gripper pointing straight down
  (``DEFAULT_ROTATION = Ry(pi/2)``): ``rpy = sxyz(R_ee @ DEFAULT_ROTATION.T)``; the gripper is 1 open, 0
  closed.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from lerobot_salt.envs.simpler.rotations import (
    euler_sxyz_to_matrix,
    matrix_to_euler_intrinsic_xyz,
    matrix_to_euler_sxyz,
    quat_wxyz_to_matrix,
)

# BridgeV2 robot action bounds (bridge_data_robot RobotBaseEnv.action_space). Informative: actions are not
# clipped, as in SimplerEnv.
BRIDGE_ACTION_LOW = np.array([-0.05, -0.05, -0.05, -0.25, -0.25, -0.25, 0.0], dtype=np.float32)
BRIDGE_ACTION_HIGH = np.array([0.05, 0.05, 0.05, 0.25, 0.25, 0.25, 1.0], dtype=np.float32)
# Gripper binarization of the Octo / OpenVLA SimplerEnv wrappers: open (+1) iff gripper > 0.5.
GRIPPER_OPEN_THRESHOLD = 0.5
# BridgeV2 state orientation reference, the gripper pointing down (bridge_data_robot DEFAULT_ROTATION).
BRIDGE_DEFAULT_ROTATION = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
# Finger joint range of the ManiSkill3 WidowX (closed 0.015 m, open 0.037 m), mapped to BridgeV2's 0..1.
FINGER_CLOSED, FINGER_OPEN = 0.015, 0.037


def bridge_to_maniskill_action(action: np.ndarray) -> np.ndarray:
    """BridgeV2 action (..., 7) -> ManiSkill3 WidowX action (..., 7), float32.

    ``[dx, dy, dz, droll, dpitch, dyaw, gripper]`` with gripper in [0, 1] (1 open) becomes
    ``[dx, dy, dz, a, b, c, g]`` where ``Rx(a) Ry(b) Rz(c) == Rz(dyaw) Ry(dpitch) Rx(droll)`` and
    ``g = +1`` (open) if gripper > 0.5 else ``-1`` (closed). Translations pass through unchanged.

    Raises:
        ValueError: if the last axis is not 7 or a value is not finite.
    """
    action = np.asarray(action, dtype=np.float64)
    if action.shape[-1:] != (7,):
        raise ValueError(
            f"BridgeV2 action must have 7 values (dxyz, drpy, gripper), got shape {action.shape}"
        )
    if not np.all(np.isfinite(action)):
        raise ValueError(f"BridgeV2 action has non-finite values: {action.tolist()}")
    rotation = matrix_to_euler_intrinsic_xyz(euler_sxyz_to_matrix(action[..., 3:6]))
    gripper = np.where(action[..., 6:7] > GRIPPER_OPEN_THRESHOLD, 1.0, -1.0)
    return np.concatenate([action[..., :3], rotation, gripper], axis=-1).astype(np.float32)


def bridge_state_from_ee_pose(
    position: np.ndarray, quat_wxyz: np.ndarray, finger: float | np.ndarray
) -> np.ndarray:
    """ManiSkill3 EE pose in the base frame + finger joint (m) -> BridgeV2 state (..., 7), float32.

    ``[x, y, z, roll, pitch, yaw, gripper]``: the EE position, ``sxyz(R_ee @ BRIDGE_DEFAULT_ROTATION.T)``, and
    the finger opening mapped linearly from [0.015, 0.037] m to [0, 1] (clipped), 1 = open.
    """
    rot = quat_wxyz_to_matrix(quat_wxyz) @ BRIDGE_DEFAULT_ROTATION.T
    gripper = np.clip(
        (np.asarray(finger, dtype=np.float64) - FINGER_CLOSED) / (FINGER_OPEN - FINGER_CLOSED), 0.0, 1.0
    )
    parts = [np.asarray(position, dtype=np.float64), matrix_to_euler_sxyz(rot), gripper[..., None]]
    return np.concatenate(parts, axis=-1).astype(np.float32)


def resize_rgb(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize an (H, W, 3) uint8 frame with antialiased area resampling, squashing the aspect ratio.

    BridgeV2 stores its 640x480 frames squashed to 256x256, and the Octo / OpenVLA SimplerEnv wrappers squash
    the 640x480 render the same way (with Lanczos-3; area resampling differs from it by 0.7 grey levels on
    average on these frames and is 3x faster, ~8 ms against ~25 ms per step on a CPU).
    """
    if image.shape[:2] == (height, width):
        return image
    import cv2  # opencv-python-headless, a LeRobot dependency

    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def observation_space(image_key: str, height: int, width: int) -> spaces.Dict:
    """One env's observation format, as the functions above produce it.

    The resized camera image under ``pixels/<image_key>`` (uint8, (height, width, 3)) and the BridgeV2 state as
    ``agent_pos`` (7 floats).
    """
    return spaces.Dict(
        {
            "pixels": spaces.Dict({image_key: spaces.Box(0, 255, (height, width, 3), np.uint8)}),
            "agent_pos": spaces.Box(-np.inf, np.inf, (7,), np.float32),
        }
    )
