"""Action normalization shared by tokenizer fitting, the LeRobot processor step and the CLIs.

One function pair serves every caller (fit, serve, CLI), so they cannot disagree. The map is LeRobot's
``QUANTILES`` mode, ``2 * (x - q01) / (q99 - q01) - 1``, followed by a clip to ``[-1, 1]``; gripper
dimensions are binary signals and are thresholded instead: raw ``g > 0.5`` -> ``+1``, else ``-1``
(their stats are fixed to q01 = 0, q99 = 1, so LeRobot's own normalizer maps raw {0, 1} to {-1, +1} too).

Inside a policy pipeline the action is normalized exactly once, by LeRobot's ``NormalizerProcessorStep``
with these statistics (see :func:`lerobot_stats`); tokenizers then call :func:`canonicalize` (clip and
gripper sign, idempotent on already-normalized input), never the affine map again.

Axis letters: N samples, D action dims.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

# Same guard LeRobot's normalizer uses for a degenerate (constant) dimension: eps replaces a zero range.
EPS = 1e-8


@dataclass(frozen=True)
class ActionStats:
    """Per-dimension normalization statistics saved with every tokenizer.

    Args:
        q01: 1st percentile per dimension, shape (D,).
        q99: 99th percentile per dimension, shape (D,).
        gripper_dims: dimensions treated as binary (thresholded at raw 0.5).
    """

    q01: torch.Tensor
    q99: torch.Tensor
    gripper_dims: tuple[int, ...] = (6,)

    @property
    def action_dim(self) -> int:
        """Number of action dimensions D."""
        return int(self.q01.numel())

    def to_dict(self) -> dict[str, torch.Tensor]:
        """Flat tensors for safetensors (``stats.q01``, ``stats.q99``)."""
        return {"stats.q01": self.q01.float().contiguous(), "stats.q99": self.q99.float().contiguous()}


def _range(stats: ActionStats, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(q01, q99 - q01) on ``like``'s device/dtype, with LeRobot's zero-range rule."""
    q01 = stats.q01.to(like.device, like.dtype)
    denom = stats.q99.to(like.device, like.dtype) - q01
    return q01, torch.where(denom == 0, torch.full_like(denom, EPS), denom)


def compute_action_stats(
    actions: np.ndarray | torch.Tensor, gripper_dims: tuple[int, ...] = (6,)
) -> ActionStats:
    """Quantile statistics of raw actions.

    Args:
        actions: raw actions, shape (N, D), finite.
        gripper_dims: binary dimensions; their stats are fixed to (0, 1).

    Raises:
        ValueError: on an empty array, wrong rank, non-finite values or an out-of-range gripper dim.
    """
    a = torch.as_tensor(np.asarray(actions), dtype=torch.float64)
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"compute_action_stats expects a non-empty (N, D) array, got shape {tuple(a.shape)}")
    if not torch.isfinite(a).all():
        row = int((~torch.isfinite(a)).any(dim=1).nonzero()[0])
        raise ValueError(f"compute_action_stats: non-finite action at row {row}: {a[row].tolist()}")
    bad = [g for g in gripper_dims if not 0 <= g < a.shape[1]]
    if bad:
        raise ValueError(f"gripper_dims {bad} out of range for action_dim {a.shape[1]}")
    q = torch.quantile(a, torch.tensor([0.01, 0.99], dtype=torch.float64), dim=0)
    q01, q99 = q[0].float(), q[1].float()
    for g in gripper_dims:
        q01[g], q99[g] = 0.0, 1.0
    return ActionStats(q01=q01, q99=q99, gripper_dims=tuple(gripper_dims))


def canonicalize(x: torch.Tensor, gripper_dims: tuple[int, ...]) -> torch.Tensor:
    """Clip normalized actions to [-1, 1] and snap gripper dims to {-1, +1}. Idempotent."""
    x = x.clamp(-1.0, 1.0)
    if gripper_dims:
        g = list(gripper_dims)
        x = x.clone()
        x[..., g] = torch.where(x[..., g] > 0, 1.0, -1.0).to(x.dtype)
    return x


def normalize_actions(raw: torch.Tensor, stats: ActionStats) -> torch.Tensor:
    """Raw actions (..., D) -> normalized [-1, 1] (..., D)."""
    if raw.shape[-1] != stats.action_dim:
        raise ValueError(f"action dim {raw.shape[-1]} does not match the tokenizer's {stats.action_dim}")
    q01, denom = _range(stats, raw)
    x = 2.0 * (raw - q01) / denom - 1.0
    return canonicalize(x, stats.gripper_dims)


def unnormalize_actions(x: torch.Tensor, stats: ActionStats) -> torch.Tensor:
    """Normalized actions (..., D) -> raw units (..., D); gripper dims come back as {0, 1}."""
    if x.shape[-1] != stats.action_dim:
        raise ValueError(f"action dim {x.shape[-1]} does not match the tokenizer's {stats.action_dim}")
    x = canonicalize(x, stats.gripper_dims)
    q01, denom = _range(stats, x)
    return (x + 1.0) * denom / 2.0 + q01


def lerobot_stats(stats: ActionStats) -> dict[str, np.ndarray]:
    """The tokenizer's statistics in the form LeRobot's normalizer reads (``QUANTILES`` mode)."""
    return {"q01": stats.q01.numpy().astype(np.float32), "q99": stats.q99.numpy().astype(np.float32)}
