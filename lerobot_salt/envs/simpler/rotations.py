"""Rotations in the BridgeV2 and ManiSkill3 conventions (pure numpy; batched over leading axes).

Both robots share the WidowX ``base_link`` frame: x forward, y left, z up; radians.

- BridgeV2 Euler angles are extrinsic x-y-z ("sxyz" in transforms3d): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
  (``eulerAnglesToRotationMatrix`` of rail-berkeley/bridge_data_robot).
- ManiSkill3 3.0.1's EE-pose controller reads intrinsic XYZ Euler angles: ``R = Rx(a) @ Ry(b) @ Rz(c)``.
- SAPIEN stores quaternions in (w, x, y, z) order.
"""

from __future__ import annotations

import numpy as np


def euler_sxyz_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """BridgeV2 roll/pitch/yaw (..., 3) -> rotation (..., 3, 3), ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    rpy = np.asarray(rpy, dtype=np.float64)
    (cr, cp, cy), (sr, sp, sy) = np.moveaxis(np.cos(rpy), -1, 0), np.moveaxis(np.sin(rpy), -1, 0)
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def matrix_to_euler_sxyz(rot: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) -> BridgeV2 roll/pitch/yaw (..., 3), inverse of :func:`euler_sxyz_to_matrix`.

    Pitch is in [-pi/2, pi/2]; at gimbal lock (|pitch| = pi/2) yaw is set to 0, as bridge_data_robot does.
    """
    rot = np.asarray(rot, dtype=np.float64)
    cos_p = np.hypot(rot[..., 0, 0], rot[..., 1, 0])
    locked = cos_p < 1e-6
    roll = np.where(
        locked, np.arctan2(-rot[..., 1, 2], rot[..., 1, 1]), np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    )
    pitch = np.arctan2(-rot[..., 2, 0], cos_p)
    yaw = np.where(locked, 0.0, np.arctan2(rot[..., 1, 0], rot[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def matrix_to_euler_intrinsic_xyz(rot: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) -> ManiSkill3 "XYZ" Euler angles (..., 3) with ``R = Rx(a) @ Ry(b) @ Rz(c)``.

    The inverse of ``mani_skill.utils.geometry.rotation_conversions.euler_angles_to_matrix(angles, "XYZ")``,
    which ManiSkill3 3.0.1's EE-pose controller applies to ``action[3:6]``. At gimbal lock (|b| = pi/2),
    c is set to 0.
    """
    rot = np.asarray(rot, dtype=np.float64)
    cos_b = np.hypot(rot[..., 0, 0], rot[..., 0, 1])
    locked = cos_b < 1e-6
    a = np.where(
        locked, np.arctan2(rot[..., 2, 1], rot[..., 1, 1]), np.arctan2(-rot[..., 1, 2], rot[..., 2, 2])
    )
    b = np.arctan2(rot[..., 0, 2], cos_b)
    c = np.where(locked, 0.0, np.arctan2(-rot[..., 0, 1], rot[..., 0, 0]))
    return np.stack([a, b, c], axis=-1)


def quat_wxyz_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) in SAPIEN's (w, x, y, z) order -> rotation (..., 3, 3)."""
    q = np.asarray(quat, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)
