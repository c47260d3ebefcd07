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
    NORMALIZED_TOLERANCE,  # noqa: F401  (moved to base; kept here for one release)
    ActionTokenizer,
    TokenIds,
    TokenizerConfig,
    check_normalized_chunks,  # (moved to base; kept here for one release)
    compact_ids,  # (moved to base; kept here for one release)
)
from lerobot_salt.tokenizers.normalization import ActionStats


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

    def _encode(self, actions: torch.Tensor) -> TokenIds:
        """Normalized chunks (B, T, D) -> ids (B, T * D), time-major; the mask is all True."""
        k = self.config.n_bins
        x = actions.double()  # (B, T, D)
        ids = torch.floor((x + 1.0) * (k / 2.0)).clamp_(0, k - 1).long()  # (B, T, D)
        ids = ids.reshape(actions.shape[0], self.config.chunk_size * self.config.action_dim)  # (B, T * D)
        return TokenIds(ids=ids, mask=torch.ones_like(ids, dtype=torch.bool))

    def _decode(self, ids: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Ids (B, L) -> bin centers (B, T, D) (the base class snaps the gripper to -1 / +1).

        A row is valid when it has exactly T * D real ids (per ``mask``), all in [0, n_bins). Otherwise
        ``valid`` is False and the row holds a best-effort chunk: out-of-range ids clamped, missing
        positions filled with the bin just above zero, extra ids dropped.
        """
        t, d, k = self.config.chunk_size, self.config.action_dim, self.config.n_bins
        compact, n_real = compact_ids(ids, mask, t * d, fill=k // 2)  # (B, T * D)
        in_range = ((compact >= 0) & (compact < k)).all(dim=1)  # (B,)
        valid = (n_real == t * d) & in_range
        centers = self.bin_centers.to(compact.device)
        return centers[compact.clamp(0, k - 1)].reshape(-1, t, d), valid  # (B, T, D) float64, (B,)
