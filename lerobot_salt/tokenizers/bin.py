"""Per-dimension uniform binning of normalized actions (RT-1, Brohan et al. 2022; OpenVLA, Kim et al. 2024).

Every scalar of a normalized chunk in [-1, 1] becomes one token: the index of the uniform bin it falls in,

    edges   e_k = -1 + 2k / K,            k = 0..K
    id      b(x) = clip(floor((x + 1) K / 2), 0, K - 1)
    decode  c_b = -1 + (2b + 1) / K       (the bin center; |x - c_b(x)| <= 1 / K)

with K = ``n_bins`` ids shared by all dimensions. A chunk gives T * D tokens in time-major order (step 0's D
dims, then step 1's, ...), so an autoregressive policy emits actions step by step. Gripper dims are binary
after normalization (-1 closed, +1 open) and land in the extreme bins 0 and K - 1; decoding snaps them back
to exactly -1 / +1 (:func:`~lerobot_salt.tokenizers.normalization.canonicalize`).

Axis letters: B batch, T chunk steps (8), D action dims (7), L token positions (T * D = 56).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lerobot_salt.tokenizers.base import (
    ActionTokenizer,
    Decoded,
    TokenIds,
    TokenizerConfig,
    register_tokenizer,
)
from lerobot_salt.tokenizers.normalization import ActionStats, canonicalize

# Normalized values may exceed [-1, 1] by float rounding; anything further out was not normalized.
NORMALIZED_TOLERANCE = 1e-5


def check_normalized_chunks(
    chunks: torch.Tensor | np.ndarray, tokenizer: ActionTokenizer, name: str = "chunks"
) -> torch.Tensor:
    """Validate chunks given to ``fit``: finite, shaped (N, T, D), within [-1, 1], binary gripper dims.

    Args:
        chunks: normalized chunks, shape (N, T, D) (numpy or torch).
        tokenizer: the tokenizer whose config gives T, D and the gripper dims.
        name: what to call the array in error messages.

    Returns:
        The chunks as a float64 CPU tensor (N, T, D).

    Raises:
        ValueError: naming the chunk, step and dim of the first bad value, and what to do about it.
    """
    x = torch.as_tensor(np.asarray(chunks) if not isinstance(chunks, torch.Tensor) else chunks)
    x = x.detach().to("cpu", torch.float64)
    tokenizer.check_chunks(x)
    if x.shape[0] == 0:
        raise ValueError(f"{name} is empty: fit needs at least one (T, D) chunk")
    out = x.abs() > 1.0 + NORMALIZED_TOLERANCE
    if out.any():
        n, t, d = (int(i) for i in out.nonzero()[0])
        raise ValueError(
            f"{name}[{n}] step {t} dim {d} = {x[n, t, d].item():.4g} is outside [-1, 1]: fit expects "
            "normalized chunks; call tokenizer.normalize(raw) (with fitted stats) first"
        )
    for g in tokenizer.config.gripper_dims:
        bad = x[..., g].abs() != 1.0
        if bad.any():
            n, t = (int(i) for i in bad.nonzero()[0])
            raise ValueError(
                f"{name}[{n}] step {t} gripper dim {g} = {x[n, t, g].item():.4g} is not -1 or +1: "
                "gripper dims must be binary after normalization (tokenizer.normalize thresholds them)"
            )
    return x


def compact_ids(
    ids: torch.Tensor, mask: torch.Tensor | None, length: int, fill: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gather each row's real ids, in order, into exactly ``length`` slots.

    Args:
        ids: (B, L) integer ids.
        mask: (B, L) bool, True where a position is real; None means all are real.
        length: slots per row in the output.
        fill: value for slots beyond a row's real ids.

    Returns:
        ``(compact (B, length) int64, n_real (B,) int64)``; rows with more than ``length`` real ids are cut.
    """
    ids = torch.as_tensor(ids).long()
    if ids.ndim != 2:
        raise ValueError(f"expected token ids of shape (B, L), got {tuple(ids.shape)}")
    if mask is None:
        mask = torch.ones_like(ids, dtype=torch.bool)
    mask = torch.as_tensor(mask, dtype=torch.bool, device=ids.device)
    if mask.shape != ids.shape:
        raise ValueError(f"mask shape {tuple(mask.shape)} does not match ids shape {tuple(ids.shape)}")
    b, seq = ids.shape
    n_real = mask.sum(dim=1)  # (B,)
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)  # real positions first, in order
    gathered = ids.gather(1, order)  # (B, L)
    out = torch.full((b, length), fill, dtype=torch.long, device=ids.device)
    k = min(length, seq)
    out[:, :k] = gathered[:, :k]
    slot = torch.arange(length, device=ids.device).expand(b, length)
    out = torch.where(slot < n_real[:, None], out, torch.full_like(out, fill))
    return out, n_real


@TokenizerConfig.register_subclass("bin")
@dataclass
class BinConfig(TokenizerConfig):
    """Uniform per-dimension binning.

    Args:
        n_bins: bins K per dimension over [-1, 1], shared by all dims (RT-1 and OpenVLA use 256).
    """

    # Bins per dimension over the normalized range [-1, 1]; ids are in [0, n_bins).
    n_bins: int = 256

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_bins < 2:
            raise ValueError(f"n_bins must be >= 2, got {self.n_bins}")


@register_tokenizer("bin")
class BinTokenizer(ActionTokenizer):
    """T * D tokens per chunk, one uniform bin index per scalar; nothing to learn but the stats."""

    config_class = BinConfig

    def __init__(self, config: BinConfig, stats: ActionStats | None = None):
        super().__init__(config, stats)
        self.config: BinConfig = config

    @property
    def vocab_size(self) -> int:
        """K = ``n_bins``."""
        return self.config.n_bins

    @property
    def tokens_per_chunk(self) -> float:
        """T * D."""
        return float(self.config.chunk_size * self.config.action_dim)

    @property
    def bin_edges(self) -> torch.Tensor:
        """The K + 1 edges ``-1 + 2k / K`` (float64)."""
        return torch.linspace(-1.0, 1.0, self.config.n_bins + 1, dtype=torch.float64)

    @property
    def bin_centers(self) -> torch.Tensor:
        """The K centers ``-1 + (2b + 1) / K`` (float64), the decoded value of id b."""
        k = self.config.n_bins
        return -1.0 + (2.0 * torch.arange(k, dtype=torch.float64) + 1.0) / k

    def fit(self, chunks: torch.Tensor | np.ndarray) -> BinTokenizer:
        """Nothing to learn: validate that ``chunks`` (N, T, D) are normalized, then return ``self``."""
        check_normalized_chunks(chunks, self)
        return self

    def encode(self, actions: torch.Tensor) -> TokenIds:
        """Normalized chunks (B, T, D) -> ids (B, T * D), time-major; the mask is all True."""
        self.check_chunks(actions)
        k = self.config.n_bins
        x = canonicalize(actions.double(), tuple(self.config.gripper_dims))  # (B, T, D)
        ids = torch.floor((x + 1.0) * (k / 2.0)).clamp_(0, k - 1).long()  # (B, T, D)
        ids = ids.reshape(actions.shape[0], self.config.chunk_size * self.config.action_dim)  # (B, T * D)
        return TokenIds(ids=ids, mask=torch.ones_like(ids, dtype=torch.bool))

    def decode(self, ids: torch.Tensor, mask: torch.Tensor | None = None) -> Decoded:
        """Ids (B, L) -> bin centers (B, T, D), gripper snapped to -1 / +1.

        A row is valid when it has exactly T * D real ids (per ``mask``), all in [0, n_bins). Otherwise
        ``valid`` is False and the row holds a best-effort chunk: out-of-range ids clamped, missing
        positions filled with the bin just above zero, extra ids dropped.
        """
        t, d, k = self.config.chunk_size, self.config.action_dim, self.config.n_bins
        compact, n_real = compact_ids(self.as_id_tensor(ids), mask, t * d, fill=k // 2)  # (B, T * D)
        in_range = ((compact >= 0) & (compact < k)).all(dim=1)  # (B,)
        valid = (n_real == t * d) & in_range
        centers = self.bin_centers.to(compact.device)
        x = centers[compact.clamp(0, k - 1)].reshape(-1, t, d)  # (B, T, D)
        x = canonicalize(x, tuple(self.config.gripper_dims)).float()
        return Decoded(actions=x, valid=valid)
