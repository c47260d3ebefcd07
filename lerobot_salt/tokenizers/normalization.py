"""Action normalization shared by tokenizer fitting, the LeRobot processor step and the CLIs.

One function pair serves every caller (fit, serve, CLI), so they cannot disagree. The map is LeRobot's
``QUANTILES`` mode, ``2 * (x - q01) / (q99 - q01) - 1``, followed by a clip to ``[-1, 1]``; gripper
dimensions are binary signals and are thresholded instead: raw ``g > 0.5`` -> ``+1``, else ``-1``
(their stats are fixed to q01 = 0, q99 = 1, so LeRobot's own normalizer maps raw {0, 1} to {-1, +1} too).

**Bad input is an error, never a silent value.** Every raw entry point (:func:`normalize_actions`,
:func:`compute_action_stats`, ``collate_episodes``, the LeRobot processor step) raises a ``ValueError``
naming the row (and, for a dataset, the episode and frame) of

- a non-finite (NaN / inf) action: it would otherwise be clipped to q01 / q99 or, on a gripper, read as
  "closed";
- a gripper value outside its declared range ``[q01, q99]`` (the raw convention ``0`` closed ... ``1`` open
  that :func:`compute_action_stats` fixes) by more than ``GRIPPER_TOLERANCE`` of that range: a gripper given
  as -1/+1 or 0/255 would otherwise come back from :func:`unnormalize_actions` as 0/1 without notice. The
  message says how to convert (``(g + 1) / 2``, ``g / 255``). Values inside the range (continuous BridgeV2
  commands) are thresholded at its midpoint as before.

Statistics themselves are validated (:func:`check_stats`): finite, ``q99 >= q01``, and ``q99 > q01`` on
gripper dims; an :class:`ActionStats` that breaks this cannot be built, and a tokenizer refuses to load it.

Inside a policy pipeline the action is normalized exactly once, by LeRobot's ``NormalizerProcessorStep``
with these statistics (see :func:`lerobot_stats`); tokenizers then call :func:`canonicalize` (clip and
gripper sign, idempotent on already-normalized input), never the affine map again.

Axis letters: N samples, D action dims.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

# Same guard LeRobot's normalizer uses for a degenerate (constant) dimension: eps replaces a zero range.
EPS = 1e-8
# A raw gripper value may leave its declared range [q01, q99] by this fraction of the range (float noise,
# a 1.005 command) before it is an error; -1/+1 or 0/255 grippers are far outside it.
GRIPPER_TOLERANCE = 0.01

# Maps the index of a bad value in the leading (non-D) axes of a raw array to a human-readable place, e.g.
# ``lambda idx: f"episode 3, frame {idx[0]}"``; None names the index itself (``row (4, 2)``).
Locate = Callable[[tuple[int, ...]], str]


def check_stats(q01: torch.Tensor, q99: torch.Tensor, gripper_dims: tuple[int, ...] = ()) -> None:
    """Raise a ValueError unless the statistics are usable.

    They must be finite, same-shaped (D,), ``q99 >= q01``, and ``q99 > q01`` on gripper dims (their range
    defines the open / closed threshold).
    """
    q01, q99 = torch.as_tensor(q01), torch.as_tensor(q99)
    if q01.shape != q99.shape or q01.ndim != 1:
        raise ValueError(
            f"action stats: q01 and q99 must both have shape (D,), got {tuple(q01.shape)} and {tuple(q99.shape)}"
        )
    for name, q in (("q01", q01), ("q99", q99)):
        bad = ~torch.isfinite(q)
        if bad.any():
            d = int(bad.nonzero()[0])
            raise ValueError(
                f"action stats: {name}[{d}] = {q[d].item()} is not finite; recompute the statistics"
            )
    inverted = q99 < q01
    if inverted.any():
        d = int(inverted.nonzero()[0])
        raise ValueError(
            f"action stats: q99[{d}] = {q99[d].item():.6g} < q01[{d}] = {q01[d].item():.6g}; recompute the statistics"
        )
    for g in gripper_dims:
        if not 0 <= g < q01.numel():
            raise ValueError(f"gripper_dims {list(gripper_dims)} out of range for action_dim {q01.numel()}")
        if not q99[g] > q01[g]:
            raise ValueError(
                f"action stats: gripper dim {g} has q01 = q99 = {q01[g].item():.6g}; a gripper needs a range "
                "(compute_action_stats fixes it to [0, 1])"
            )


def check_stats_quantile(quantile: float, name: str = "stats quantile") -> None:
    """Raise a ValueError unless ``quantile`` (the lower normalization bound's quantile) is in ``[0, 0.5)``."""
    if not 0.0 <= quantile < 0.5:
        raise ValueError(f"{name} must be in [0, 0.5) (0.01: q01/q99, 0: min/max), got {quantile}")


def _where(idx: tuple[int, ...], locate: Locate | None) -> str:
    if locate is not None:
        return locate(idx)
    if not idx:
        return "the action"
    return f"row {idx[0]}" if len(idx) == 1 else f"row {idx}"


def check_raw_actions(
    raw: torch.Tensor | np.ndarray,
    stats: ActionStats | None = None,
    gripper_dims: tuple[int, ...] | None = None,
    locate: Locate | None = None,
    name: str = "raw action",
) -> None:
    """Raise a ValueError naming the first NaN/inf value or off-convention gripper value of ``raw``.

    A gripper value is off-convention when it leaves its declared range (``[q01, q99]`` of ``stats``, or
    ``[0, 1]`` when only ``gripper_dims`` is given) by more than :data:`GRIPPER_TOLERANCE` of that range.

    Args:
        raw: raw actions, last axis D.
        stats: the statistics whose gripper range is declared; None checks finiteness and ``[0, 1]`` grippers.
        gripper_dims: gripper dims when ``stats`` is None (default: none).
        locate: names a bad value's place from its index in the leading axes (see :data:`Locate`).
        name: what to call the values in the message.
    """
    a = torch.as_tensor(raw)
    if a.ndim == 0:
        raise ValueError(f"{name}: expected an array (..., D), got a scalar")
    finite = torch.isfinite(a)
    if not bool(finite.all()):
        *idx, d = (int(i) for i in (~finite).nonzero()[0])
        raise ValueError(
            f"{name}: non-finite value {a[(*idx, d)].item()} in {_where(tuple(idx), locate)}, dim {d}: "
            "NaN/inf actions are never clipped or thresholded; fix or drop that frame"
        )
    if stats is not None:
        dims = list(stats.gripper_dims)
        lo_all, hi_all = stats.q01.double(), stats.q99.double()
    else:
        dims = list(gripper_dims or ())
        lo_all = hi_all = None
    for g in dims:
        lo, hi = (float(lo_all[g]), float(hi_all[g])) if lo_all is not None else (0.0, 1.0)
        tol = GRIPPER_TOLERANCE * (hi - lo)
        v = a[..., g]
        out = (v < lo - tol) | (v > hi + tol)
        if bool(out.any()):
            idx = tuple(int(i) for i in out.nonzero()[0])
            raise ValueError(
                f"{name}: gripper dim {g} = {v[idx].item():.6g} in {_where(idx, locate)} is outside the declared "
                f"gripper range [{lo:g}, {hi:g}] ({lo:g} closed, {hi:g} open, thresholded at "
                f"{(lo + hi) / 2:g}); convert the gripper to that convention first (a -1/+1 gripper: (g + 1) / 2, "
                "a 0/255 one: g / 255), or drop the dim from gripper_dims if it is not a binary gripper"
            )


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

    def __post_init__(self) -> None:
        check_stats(self.q01, self.q99, tuple(self.gripper_dims))

    @property
    def action_dim(self) -> int:
        """Number of action dimensions D."""
        return int(self.q01.numel())


def _range(stats: ActionStats, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(q01, q99 - q01) on ``like``'s device/dtype, with LeRobot's zero-range rule."""
    q01 = stats.q01.to(like.device, like.dtype)
    denom = stats.q99.to(like.device, like.dtype) - q01
    return q01, torch.where(denom == 0, torch.full_like(denom, EPS), denom)


def compute_action_stats(
    actions: np.ndarray | torch.Tensor,
    gripper_dims: tuple[int, ...] = (6,),
    locate: Locate | None = None,
    quantile: float = 0.01,
) -> ActionStats:
    """Quantile statistics of raw actions.

    ``q01``, ``q99`` are ``torch.quantile`` at ``quantile`` / ``1 - quantile`` per dimension (default 0.01 /
    0.99, OpenVLA's and LeRobot's ``QUANTILES`` bounds; 0 gives min / max; linear interpolation, as
    ``np.quantile``'s default) computed in float64 and stored as float32. The names stay ``q01`` / ``q99``
    whatever the quantile: they are the bounds that map to -1 / +1.

    Args:
        actions: raw actions, shape (N, D), finite; gripper dims in ``[0, 1]`` (0 closed, 1 open).
        gripper_dims: binary dimensions; their stats are fixed to (0, 1).
        locate: names row ``i`` in error messages (e.g. its episode and frame); None says ``row i``.
        quantile: lower bound quantile in ``[0, 0.5)``; the upper bound is ``1 - quantile``.

    Raises:
        ValueError: on an empty array, wrong rank, non-finite values, a gripper value outside ``[0, 1]``
            (see :func:`check_raw_actions`) or an out-of-range gripper dim.
    """
    a = torch.as_tensor(np.asarray(actions), dtype=torch.float64)
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"compute_action_stats expects a non-empty (N, D) array, got shape {tuple(a.shape)}")
    bad = [g for g in gripper_dims if not 0 <= g < a.shape[1]]
    if bad:
        raise ValueError(f"gripper_dims {bad} out of range for action_dim {a.shape[1]}")
    check_stats_quantile(quantile)
    check_raw_actions(a, gripper_dims=tuple(gripper_dims), locate=locate, name="compute_action_stats")
    q = torch.quantile(a, torch.tensor([quantile, 1.0 - quantile], dtype=torch.float64), dim=0)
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


def normalize_actions(raw: torch.Tensor, stats: ActionStats, locate: Locate | None = None) -> torch.Tensor:
    """Raw actions (..., D) -> normalized [-1, 1] (..., D).

    Raises:
        ValueError: on a wrong D, a non-finite value or a gripper outside its declared range, naming the row
            (through ``locate`` when given); see :func:`check_raw_actions`.
    """
    if raw.shape[-1] != stats.action_dim:
        raise ValueError(f"action dim {raw.shape[-1]} does not match the tokenizer's {stats.action_dim}")
    check_raw_actions(raw, stats, locate=locate)
    q01, denom = _range(stats, raw)
    x = 2.0 * (raw - q01) / denom - 1.0
    return canonicalize(x, stats.gripper_dims)


def unnormalize_actions(x: torch.Tensor, stats: ActionStats) -> torch.Tensor:
    """Normalized actions (..., D) -> raw units (..., D); gripper dims come back as {q01, q99} ({0, 1}).

    Raises:
        ValueError: on a wrong D or a non-finite value (naming its row).
    """
    if x.shape[-1] != stats.action_dim:
        raise ValueError(f"action dim {x.shape[-1]} does not match the tokenizer's {stats.action_dim}")
    check_raw_actions(x, name="normalized action")
    x = canonicalize(x, stats.gripper_dims)
    q01, denom = _range(stats, x)
    return (x + 1.0) * denom / 2.0 + q01


def lerobot_stats(stats: ActionStats) -> dict[str, np.ndarray]:
    """The tokenizer's statistics in the form LeRobot's normalizer reads (``QUANTILES`` mode)."""
    return {"q01": stats.q01.numpy().astype(np.float32), "q99": stats.q99.numpy().astype(np.float32)}
