"""Residual VQ-VAE action tokenizer (miniVLA's Bridge VQ; SALT trains the same model with an alignment loss).

    normalized chunk (B, T, D) --flatten--> (B, T*D) --MLP encoder--> z (B, latent_dim)
        --ResidualVQ--> ids (B, G) in [0, K)   (G = 7 groups x K = 256 codes; every group uses ids 0..K-1)
        --sum of codes--> q (B, latent_dim) --MLP decoder--> (B, T*D) --> chunk (B, T, D)

miniVLA (Belkhale & Sadigh 2024, ``bridge_vq_extra``): 8 x 7 chunks, MLP 56 -> 128 -> 128 -> 512 with ReLU,
mirrored decoder, 7 residual groups of 256 EMA codes (decay 0.8), loss = L1 reconstruction + 5 x
commitment. These stay the config defaults; ``configs/tokenizer/vqvae.json`` is the tuned recipe (512-wide
hidden layers, commitment 0.25, lr 3e-3 with warmup + cosine: see docs/tokenizers.md, "Tuning").
Rate: ``G * log2(K) / T`` bits per timestep (7 bits/step at the defaults). :meth:`VQVAETokenizer.decode_prefix`
decodes from the first g groups alone (``g * log2(K) / T`` bits per timestep), the rate ladder that
``lerobot-salt-report``'s rate-distortion sweep walks.

**Decode contract.** :meth:`VQVAETokenizer.decode` never raises on id *values*: every row gets a finite chunk
within ``[-1, 1]`` (gripper dims in ``{-1, +1}``) and ``valid[b]`` says whether row ``b`` was a well-formed
sequence: exactly G real tokens (all of them when no mask is given), each in ``[0, K)``. Rows that are not
well-formed are decoded from their ids clamped into range (missing positions read as code 0) and flagged
``valid=False``, so a policy can reject them instead of executing silent zeros. Only a malformed *tensor*
raises: not integer (TypeError, the base class's rule for every tokenizer), not 2-D or a mask of another
shape (ValueError).

Axis letters: B batch, T chunk steps (8), D action dims (7), G residual groups (7), K codes per group (256).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from torch import nn

from lerobot_salt.optim import mean_share
from lerobot_salt.tokenizers.base import (
    ActionTokenizer,
    Decoded,
    TokenIds,
    TokenizerConfig,
    TrainingObjective,
    compact_ids,
)
from lerobot_salt.tokenizers.chunking import Episode, EpisodeBatch
from lerobot_salt.tokenizers.normalization import ActionStats, canonicalize
from lerobot_salt.tokenizers.rvq import ResidualVQ, RVQOutput


@TokenizerConfig.register_subclass("vqvae")
@dataclass
class VQVAEConfig(TokenizerConfig):
    """Residual VQ-VAE tokenizer (defaults: miniVLA's Bridge VQ)."""

    # Residual groups G = tokens per chunk (miniVLA: 7).
    num_quantizers: int = 7
    # Codes per group K = vocabulary size; all groups share the id range [0, K) (miniVLA: 256).
    codebook_size: int = 256
    # Latent / code width (miniVLA: 512; SALT sets it to the LM width, 896 for Qwen2.5-0.5B).
    latent_dim: int = 512
    # Hidden widths of the MLP encoder T*D -> ... -> latent_dim; the decoder mirrors them (miniVLA: [128, 128]).
    # configs/tokenizer/vqvae.json uses [512, 512]: at 128 the MLP under-fits the near-white rotation dims
    # (held-out L1 0.135 vs 0.151 at 1,500 steps, latent 64; docs/tokenizers.md, "Tuning").
    encoder_hidden: list[int] = field(default_factory=lambda: [128, 128])
    # EMA decay of the codebooks (miniVLA: 0.8; the VQ-VAE paper uses 0.99, which adapts more slowly).
    decay: float = 0.8
    # Weight of the commitment loss ||z - sg(q)||^2 summed over groups (miniVLA: 5.0; VQ-VAE paper: 0.25).
    # configs/tokenizer/vqvae.json uses 0.25: with EMA codebooks 5.0 pins the encoder to its codes (held-out
    # L1 0.132 vs 0.151 at 1,500 steps, latent 64; docs/tokenizers.md, "Tuning").
    commitment_weight: float = 5.0
    # Initialise each group's codes by k-means on its residuals of the first training batch.
    kmeans_init: bool = True
    # Lloyd iterations of that k-means.
    kmeans_iters: int = 10
    # Re-seed a code from a current residual when its EMA cluster size (about its count per batch, since
    # decay is short) falls below this; 0 disables. 0.05 with decay 0.8 means "unused for ~15 steps" for a
    # code used once per batch, which keeps usage healthy without churning codes that are merely rare.
    threshold_dead_code: float = 0.05
    # Train the codebooks by gradient (nn.Parameter) instead of EMA buffers, so that a downstream loss (SALT's
    # alignment) reaches the codes directly (see lerobot_salt.tokenizers.rvq for exactly how each mode updates).
    # SALT keeps EMA by default: it measured better (docs/salt.md, "What was tried").
    learnable_codebook: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_quantizers < 1 or self.codebook_size < 2 or self.latent_dim < 1:
            raise ValueError(
                f"need num_quantizers >= 1, codebook_size >= 2, latent_dim >= 1; got {self.num_quantizers}, "
                f"{self.codebook_size} and {self.latent_dim}"
            )
        if any(h < 1 for h in self.encoder_hidden):
            raise ValueError(f"encoder_hidden widths must be >= 1, got {self.encoder_hidden}")
        if not 0.0 <= self.decay < 1.0:
            raise ValueError(f"decay must be in [0, 1), got {self.decay}")

    def make_objective(self, tokenizer: ActionTokenizer, episodes: list[Episode]) -> TrainingObjective:
        """The VQ-VAE objective (reconstruction + commitment): a trained family."""
        return ReconstructionObjective(tokenizer)


class VQVAEForward(NamedTuple):
    """One training-mode pass over a batch of chunks."""

    reconstruction: torch.Tensor  # (C, T, D) raw decoder output (not clipped), normalized units
    latents: torch.Tensor  # (C, latent_dim) quantized latents, straight-through to the encoder
    rvq: RVQOutput


def mlp(widths: list[int]) -> nn.Sequential:
    """Linear layers of the given widths with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class VQVAETokenizer(ActionTokenizer):
    """MLP encoder -> residual VQ -> MLP decoder over flattened normalized chunks."""

    config_class = VQVAEConfig
    codebook_per_position = True  # position g's id indexes residual group g's codebook

    def __init__(self, config: VQVAEConfig, stats: ActionStats | None = None):
        super().__init__(config, stats)
        flat = config.chunk_size * config.action_dim
        self.encoder = mlp([flat, *config.encoder_hidden, config.latent_dim])
        self.decoder = mlp([config.latent_dim, *reversed(config.encoder_hidden), flat])
        self.rvq = ResidualVQ(
            dim=config.latent_dim,
            num_quantizers=config.num_quantizers,
            codebook_size=config.codebook_size,
            decay=config.decay,
            commitment_weight=config.commitment_weight,
            kmeans_init=config.kmeans_init,
            kmeans_iters=config.kmeans_iters,
            threshold_dead_code=config.threshold_dead_code,
            learnable_codebook=config.learnable_codebook,
        )

    @property
    def vocab_size(self) -> int:
        """K: every group's ids share [0, K)."""
        return self.config.codebook_size

    @property
    def tokens_per_chunk(self) -> float:
        """G tokens per chunk, always."""
        return float(self.config.num_quantizers)

    # ------------------------------------------------------------------------------------ model passes
    def _encode_chunks(self, chunks: torch.Tensor) -> torch.Tensor:
        """Canonical chunks (B, T, D) -> encoder latents (B, latent_dim), before quantization."""
        return self.encoder(chunks.flatten(1))

    def _decode_latents(self, latents: torch.Tensor) -> torch.Tensor:
        """Latents (B, latent_dim) -> raw decoder output (B, T, D), not clipped."""
        c = self.config
        return self.decoder(latents).view(-1, c.chunk_size, c.action_dim)  # (B, T, D)

    def forward(self, chunks: torch.Tensor) -> VQVAEForward:
        """Encode, quantize and decode normalized chunks (C, T, D); in training mode the RVQ updates its EMA.

        Call it once per training step and reuse the result (:meth:`training_loss` accepts it), since each
        training-mode call is one EMA step.
        """
        self.check_chunks(chunks)
        x = canonicalize(chunks, tuple(self.config.gripper_dims))  # (C, T, D), idempotent on normalized input
        out = self.rvq(self._encode_chunks(x))
        return VQVAEForward(self._decode_latents(out.quantized), out.quantized, out)

    def encode_latents(self, chunks: torch.Tensor) -> torch.Tensor:
        """Quantized latents (C, latent_dim) of normalized chunks (C, T, D), keeping the graph.

        Gradients of a loss on the result reach the encoder (straight-through) and, with
        ``learnable_codebook=True``, the selected codes. Same EMA caveat as :meth:`forward`.
        """
        return self(chunks).latents

    def training_loss(
        self, batch: EpisodeBatch, output: VQVAEForward | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Masked L1 reconstruction (normalized units, gripper included) + commitment (+ codebook) loss.

        Args:
            batch: every chunk of a batch of episodes.
            output: ``self(batch.chunks)`` when the caller already ran it (SALT reuses the latents).

        Returns:
            ``(loss, metrics)`` with ``recon_l1``, ``commit_loss``, ``codebook_loss`` and per-group
            ``perplexity/g{i}`` and ``usage/g{i}``.
        """
        out = output if output is not None else self(batch.chunks)
        mask = batch.step_mask.unsqueeze(-1).to(out.reconstruction.dtype)  # (C, T, 1)
        err = (out.reconstruction - batch.chunks).abs() * mask  # (C, T, D)
        count = mask.sum() * self.config.action_dim
        recon = err.sum() / count.clamp_min(1.0)
        if self.training:  # several processes: this one's share of the global batch's mean (else * 1.0)
            recon = recon * mean_share(float(count), recon.device)
        loss = recon + out.rvq.commit_loss + out.rvq.codebook_loss
        metrics = {
            "recon_l1": float(recon.detach()),
            "commit_loss": float(out.rvq.commit_loss.detach()),
            "codebook_loss": float(out.rvq.codebook_loss.detach()),
        }
        for g in range(self.config.num_quantizers):
            metrics[f"perplexity/g{g}"] = float(out.rvq.perplexity[g])
            metrics[f"usage/g{g}"] = float(out.rvq.usage[g])
        return loss, metrics

    # ------------------------------------------------------------------------------------ the contract
    @torch.no_grad()
    def _encode(self, actions: torch.Tensor) -> TokenIds:
        """Normalized chunks (B, T, D) -> ids (B, G) in [0, K), mask all True. Never updates the codebooks."""
        if actions.shape[0] == 0:  # an empty batch encodes to no rows (the RVQ refuses empty input)
            ids = torch.zeros(0, self.config.num_quantizers, dtype=torch.long, device=actions.device)
            return TokenIds(ids=ids, mask=torch.ones_like(ids, dtype=torch.bool))
        ids = self.rvq.encode_indices(self._encode_chunks(actions))  # (B, G)
        return TokenIds(ids=ids, mask=torch.ones_like(ids, dtype=torch.bool))

    @torch.no_grad()
    def _decode(self, ids: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Ids (B, L) [+ mask (B, L)] -> chunks (B, T, D) and ``valid`` (B,).

        A row is valid when it has exactly G real tokens (mask True; all L when no mask) and every one is in
        [0, K). Real tokens are read in order; see the module docstring for how invalid rows are decoded.
        """
        return self._decode_groups(ids, mask, self.config.num_quantizers)

    def _decode_groups(
        self, ids: torch.Tensor, mask: torch.Tensor | None, num_groups: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_decode` from the sum of the first ``num_groups`` codes only (all G: :meth:`_decode`)."""
        g, k = self.config.num_quantizers, self.config.codebook_size
        packed, n_real = compact_ids(ids, mask, g, fill=0)  # (B, G); missing positions read as code 0
        in_range = ((packed >= 0) & (packed < k)).all(dim=1)  # (B,)
        valid = ((n_real == g) | (n_real == num_groups)) & in_range
        codes = packed.clamp(0, k - 1)  # (B, G)
        if num_groups == g:
            latents = self.rvq.get_output_from_indices(codes)  # (B, latent_dim)
        else:
            groups = torch.arange(num_groups, device=codes.device)  # (g,)
            latents = self.rvq.codebooks[groups.unsqueeze(0), codes[:, :num_groups]].sum(
                dim=1
            )  # (B, latent_dim)
        return self._decode_latents(latents), valid

    @property
    def prefix_groups(self) -> int:
        """Every residual group: ``decode_prefix(ids, g)`` decodes for g in ``[1, num_quantizers]``."""
        return int(self.config.num_quantizers)

    @torch.no_grad()
    def decode_prefix(self, ids: torch.Tensor, num_groups: int, mask: torch.Tensor | None = None) -> Decoded:
        """Decode from the first ``num_groups`` residual groups only: the coarse-to-fine rate ladder of an RVQ.

        The decoder reads the sum of the first ``num_groups`` codes of each row (the later groups' codes are
        ignored), so ``num_groups = g`` is a tokenizer of ``g * log2(K) / T`` bits per timestep;
        ``num_groups = G`` is :meth:`decode` exactly. Same contract as :meth:`decode`: never raises on id
        values; ``valid[b]`` is True when row ``b`` has exactly G real tokens (an :meth:`encode` output) or
        exactly ``num_groups`` (the prefix alone), every one in ``[0, K)``.

        Args:
            ids: (B, L) integer ids; the first ``num_groups`` real positions are read, in order.
            num_groups: g in ``[1, G]``.
            mask: (B, L) bool, or None when every position is real.

        Returns:
            ``Decoded`` (normalized chunks (B, T, D), canonical, and ``valid`` (B,)).
        """
        g = self.config.num_quantizers
        if (
            isinstance(num_groups, bool)
            or not isinstance(num_groups, numbers.Integral)
            or not 1 <= num_groups <= g
        ):
            raise ValueError(
                f"num_groups must be an int in [1, {g}] (this tokenizer's groups), got {num_groups!r}"
            )
        ids = self.as_id_tensor(ids)
        if ids.ndim != 2:
            raise ValueError(f"expected integer ids of shape (B, L), got {ids.dtype} {tuple(ids.shape)}")
        if mask is not None and tuple(mask.shape) != tuple(ids.shape):
            raise ValueError(f"mask shape {tuple(mask.shape)} does not match ids shape {tuple(ids.shape)}")
        actions, valid = self._decode_groups(ids, mask, int(num_groups))
        actions = canonicalize(actions, tuple(self.config.gripper_dims)).float()
        return Decoded(actions=actions.to(ids.device), valid=valid.to(ids.device))


class ReconstructionObjective(TrainingObjective):
    """The plain VQ-VAE objective: ``tokenizer.training_loss`` (L1 reconstruction + VQ losses)."""

    def __init__(self, tokenizer: ActionTokenizer):
        super().__init__()
        self.tokenizer = tokenizer

    def loss(self, batch: EpisodeBatch) -> tuple[torch.Tensor, dict[str, float]]:
        """L1 reconstruction + commitment (+ codebook) loss of the VQ-VAE on every chunk of ``batch``."""
        return self.tokenizer.training_loss(batch)
