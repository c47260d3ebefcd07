"""Residual vector quantization with EMA codebooks (our own implementation, no vector-quantize-pytorch).

Residual VQ (Zeghidour et al. 2021, SoundStream, Algorithm 1): group ``g`` quantizes what groups ``< g`` left
over, ``r_1 = x``, ``r_{g+1} = r_g - c_g[k_g]``, and the code of ``x`` is the sum ``sum_g c_g[k_g]``. Codebooks
follow VQ-VAE's EMA update (van den Oord et al. 2017, appendix A.1) with Laplace smoothing, optional k-means
initialisation on the first training batch (as in SoundStream) and re-seeding of dead codes from the current
residuals (as in Jukebox / vector-quantize-pytorch's ``threshold_ema_dead_code``).

**How codebooks move in each mode.**

- ``learnable_codebook=False`` (default, miniVLA): codebooks are *buffers*. In training mode each forward
  updates them by EMA (:meth:`ResidualVQ._ema_update`); they receive no gradient. Gradients of any loss on
  the quantized output flow to the input ``x`` only (straight-through).
- ``learnable_codebook=True`` (SALT): codebooks are an ``nn.Parameter`` and the optimizer moves them. They get
  gradients from (a) ``codebook_loss = sum_g mean ||sg(r_g) - c_g[k_g]||^2`` (the VQ-VAE codebook term) and
  (b) every downstream loss on the quantized output (e.g. SALT's alignment loss), since the output is
  ``sum_g c_g[k_g] + x - sg(x)``: its gradient is the identity w.r.t. ``x`` *and* w.r.t. each selected code.
  No EMA update of the code vectors runs in this mode (the EMA cluster sizes are still tracked for usage and
  dead-code detection); k-means init and dead-code re-seeding still write the codebooks in place.

In both modes the output's value is exactly ``sum_g c_g[k_g]`` (equal to :meth:`get_output_from_indices`), and
``commit_loss = commitment_weight * sum_g mean ||r_g - sg(c_g[k_g])||^2`` pulls the encoder towards its codes.
EMA state (``cluster_size``, ``embed_avg``, ``initted``) is kept in buffers, so ``state_dict`` restores it
exactly.

**Several processes** (``torch.distributed``, each holding a share of the batch): the EMA counts and sums are
all-reduced, k-means runs on the rows of every process (in rank order) and a dead code is re-seeded from a
row of any process, both picked by rank 0 and broadcast; the commitment / codebook losses are each process's
share of the global batch's mean (:func:`lerobot_salt.optim.mean_share`). So every process holds the same
codebooks, and W processes train as one process with the concatenated batch would (up to float rounding).
Only a training-mode forward communicates.

Axis letters: B batch, G residual groups (7), K codes per group (256).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.distributed as dist
import torch.nn.functional as F  # noqa: N812
from torch import nn

from lerobot_salt.optim import gather_rows, is_distributed, mean_share

# Laplace smoothing constant of the EMA cluster sizes (VQ-VAE / Sonnet's epsilon).
LAPLACE_EPS = 1e-5


class RVQOutput(NamedTuple):
    """Result of :meth:`ResidualVQ.forward`."""

    quantized: torch.Tensor  # (B, dim) sum of the selected codes, straight-through w.r.t. the input
    indices: torch.Tensor  # (B, G) int64 in [0, K)
    commit_loss: torch.Tensor  # () commitment_weight * sum_g mse(r_g, sg(q_g))
    codebook_loss: torch.Tensor  # () sum_g mse(sg(r_g), q_g) when learnable_codebook, else 0
    perplexity: torch.Tensor  # (G,) exp(entropy) of each group's code histogram in this batch
    usage: torch.Tensor  # (G,) fraction of each group's K codes used in this batch


def nearest_code(x: torch.Tensor, codebook: torch.Tensor) -> torch.Tensor:
    """Index of the nearest code (squared Euclidean) for every row, with one matmul.

    ``||x - c||^2 = ||x||^2 - 2 x.c + ||c||^2``; ``||x||^2`` is the same for every code of a row, so the
    argmin is taken over ``||c||^2 - 2 x C^T``, computed as a single fused ``addmm``.

    Args:
        x: (B, dim) vectors.
        codebook: (K, dim) codes.

    Returns:
        (B,) int64 indices.
    """
    c_sq = codebook.pow(2).sum(dim=1)  # (K,)
    scores = torch.addmm(c_sq.unsqueeze(0), x, codebook.t(), beta=1.0, alpha=-2.0)  # (B, K)
    return scores.argmin(dim=1)


def code_histogram_metrics(indices: torch.Tensor, codebook_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-group perplexity and usage of a batch of codes.

    Args:
        indices: (B, G) int64 codes.
        codebook_size: K.

    Returns:
        ``(perplexity (G,), usage (G,))``: exp of the histogram entropy (1 = collapsed, K = uniform) and the
        fraction of codes used at least once.
    """
    b, g = indices.shape
    offsets = torch.arange(g, device=indices.device) * codebook_size  # (G,)
    counts = torch.bincount((indices + offsets).flatten(), minlength=g * codebook_size)
    counts = counts.view(g, codebook_size).float()  # (G, K)
    p = counts / max(b, 1)
    entropy = -(p * torch.log(p.clamp_min(1e-12))).sum(dim=1)  # (G,)
    return entropy.exp(), (counts > 0).float().mean(dim=1)


class ResidualVQ(nn.Module):
    """G residual groups of K EMA (or learnable) codes over a ``dim``-dimensional latent.

    Args:
        dim: latent width.
        num_quantizers: number of residual groups G.
        codebook_size: codes per group K.
        decay: EMA decay of cluster sizes and code sums (miniVLA: 0.8; VQ-VAE paper: 0.99).
        commitment_weight: weight of the commitment term (miniVLA: 5.0).
        kmeans_init: initialise each group by k-means on its residuals of the first training batch.
        kmeans_iters: Lloyd iterations of that k-means.
        threshold_dead_code: a code whose EMA cluster size falls below this is re-seeded from a random
            current residual (0 disables re-seeding).
        learnable_codebook: codebooks are an ``nn.Parameter`` trained by gradients instead of EMA buffers.
    """

    def __init__(
        self,
        dim: int,
        num_quantizers: int = 7,
        codebook_size: int = 256,
        decay: float = 0.8,
        commitment_weight: float = 1.0,
        kmeans_init: bool = True,
        kmeans_iters: int = 10,
        threshold_dead_code: float = 0.0,
        learnable_codebook: bool = False,
    ):
        super().__init__()
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"decay must be in [0, 1), got {decay}")
        if dim < 1 or num_quantizers < 1 or codebook_size < 2:
            raise ValueError(
                f"need dim >= 1, num_quantizers >= 1, codebook_size >= 2; got {dim}, {num_quantizers}, "
                f"{codebook_size}"
            )
        self.dim, self.num_quantizers, self.codebook_size = dim, num_quantizers, codebook_size
        self.decay, self.commitment_weight = decay, commitment_weight
        self.kmeans_init, self.kmeans_iters = kmeans_init, kmeans_iters
        self.threshold_dead_code, self.learnable_codebook = threshold_dead_code, learnable_codebook

        g, k = num_quantizers, codebook_size
        init = torch.empty(g, k, dim)
        for i in range(g):
            nn.init.kaiming_uniform_(init[i])
        if learnable_codebook:
            self.codebooks = nn.Parameter(init)  # (G, K, dim)
        else:
            self.register_buffer("codebooks", init)  # (G, K, dim)
        # EMA state. Every code starts with a pseudo-count of 1 and embed_avg = code * count, so the first
        # update of a code no batch used leaves it where it is instead of dividing by a ~0 count.
        self.register_buffer("cluster_size", torch.ones(g, k))  # (G, K)
        self.register_buffer("embed_avg", init.clone())  # (G, K, dim)
        self.register_buffer("initted", torch.tensor(not kmeans_init))  # () bool

    # ------------------------------------------------------------------------------------------ public
    def forward(self, x: torch.Tensor) -> RVQOutput:
        """Quantize ``x`` (B, dim); in training mode also initialise / EMA-update / re-seed the codebooks."""
        self._check_input(x)
        update = self.training
        if update and not bool(self.initted):
            self._kmeans_init_all(x.detach())
        residual = x
        q_total = torch.zeros_like(x)  # (B, dim)
        indices, commit, cb_loss = [], x.new_zeros(()), x.new_zeros(())
        for g in range(self.num_quantizers):
            idx = nearest_code(residual.detach(), self.codebooks[g].detach())  # (B,)
            q = self.codebooks[g][idx]  # (B, dim); differentiable w.r.t. the codebook when learnable
            commit = commit + F.mse_loss(residual, q.detach())
            if self.learnable_codebook:
                cb_loss = cb_loss + F.mse_loss(q, residual.detach())
            if update:
                self._ema_update(g, residual.detach(), idx)
                self._reseed_dead_codes(g, residual.detach())
            residual = residual - q.detach()
            q_total = q_total + q
            indices.append(idx)
        ids = torch.stack(indices, dim=1)  # (B, G)
        perplexity, usage = code_histogram_metrics(ids, self.codebook_size)
        quantized = q_total + (x - x.detach())  # value: the code sum; gradient: identity to x (STE)
        share = mean_share(x.shape[0], x.device) if update else 1.0  # 1.0 in a single process
        commit, cb_loss = commit * share, cb_loss * share
        return RVQOutput(quantized, ids, self.commitment_weight * commit, cb_loss, perplexity, usage)

    @torch.no_grad()
    def encode_indices(self, x: torch.Tensor) -> torch.Tensor:
        """Codes (B, G) of ``x`` (B, dim); never updates any state."""
        self._check_input(x)
        residual = x
        indices = []
        for g in range(self.num_quantizers):
            idx = nearest_code(residual, self.codebooks[g])  # (B,)
            residual = residual - self.codebooks[g][idx]
            indices.append(idx)
        return torch.stack(indices, dim=1)

    def get_output_from_indices(self, indices: torch.Tensor) -> torch.Tensor:
        """Sum of the code vectors, (B, G) int64 -> (B, dim)."""
        g, k = self.num_quantizers, self.codebook_size
        if indices.ndim != 2 or indices.shape[1] != g:
            raise ValueError(f"expected indices of shape (B, {g}), got {tuple(indices.shape)}")
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= k):
            raise ValueError(
                f"code indices must be in [0, {k}), got min {int(indices.min())}, max {int(indices.max())}"
            )
        groups = torch.arange(g, device=indices.device)  # (G,)
        return self.codebooks[groups.unsqueeze(0), indices].sum(dim=1)  # (B, G, dim) -> (B, dim)

    # ------------------------------------------------------------------------------------------ updates
    @torch.no_grad()
    def _ema_update(self, g: int, residual: torch.Tensor, idx: torch.Tensor) -> None:
        """One EMA step of group ``g`` from this batch's assignments.

        ``N_k <- decay N_k + (1 - decay) n_k``, ``m_k <- decay m_k + (1 - decay) sum_{i: k_i = k} r_i`` and
        ``c_k = m_k / N~_k`` with Laplace smoothing ``N~_k = (N_k + eps) / (N + K eps) * N``, ``N = sum_k N_k``.
        Only ``N_k`` is tracked when the codebook is learnable.
        """
        k = self.codebook_size
        counts = torch.bincount(idx, minlength=k).to(residual.dtype)  # (K,)
        sums = torch.zeros(k, self.dim, dtype=residual.dtype, device=residual.device)
        sums.index_add_(0, idx, residual)  # (K, dim)
        if is_distributed():
            dist.all_reduce(counts)
            dist.all_reduce(sums)
        self.cluster_size[g].mul_(self.decay).add_(counts, alpha=1.0 - self.decay)
        if self.learnable_codebook:
            return
        self.embed_avg[g].mul_(self.decay).add_(sums, alpha=1.0 - self.decay)
        n = self.cluster_size[g].sum()
        smoothed = (self.cluster_size[g] + LAPLACE_EPS) / (n + k * LAPLACE_EPS) * n  # (K,)
        self.codebooks[g].copy_(self.embed_avg[g] / smoothed.unsqueeze(1))

    @torch.no_grad()
    def _reseed_dead_codes(self, g: int, residual: torch.Tensor) -> None:
        """Replace group ``g``'s codes with EMA cluster size below the threshold by random residuals."""
        if self.threshold_dead_code <= 0:
            return
        dead = self.cluster_size[g] < self.threshold_dead_code  # (K,)
        n_dead = int(dead.sum())  # the same on every process: cluster_size is all-reduced
        if n_dead == 0:
            return
        residual = gather_rows(residual)  # the global batch's rows (this process's alone outside a group)
        # Indices drawn on the CPU generator: identical across devices and restored with the RNG state.
        pick = torch.randint(residual.shape[0], (n_dead,)).to(residual.device)
        self.codebooks.data[g, dead] = residual[pick]
        self.embed_avg[g, dead] = residual[pick]
        self.cluster_size[g, dead] = 1.0
        self._broadcast_group(g)

    @torch.no_grad()
    def _kmeans_init_all(self, x: torch.Tensor) -> None:
        """Initialise every group by k-means on its residuals of ``x`` (B, dim), group after group.

        Under ``torch.distributed`` on the rows of every process; rank 0's result is broadcast.
        """
        residual = gather_rows(x)
        for g in range(self.num_quantizers):
            centroids, counts = kmeans(residual, self.codebook_size, self.kmeans_iters)
            self.codebooks.data[g] = centroids
            self.cluster_size[g] = counts.clamp_min(1.0)
            self.embed_avg[g] = centroids * self.cluster_size[g].unsqueeze(1)
            self._broadcast_group(g)
            residual = residual - self.codebooks[g][nearest_code(residual, self.codebooks[g])]
        self.initted.fill_(True)

    def _broadcast_group(self, g: int) -> None:
        if is_distributed():
            for t in (self.codebooks.data[g], self.embed_avg[g], self.cluster_size[g]):
                buf = t.contiguous()
                dist.broadcast(buf, src=0)
                t.copy_(buf)

    def _check_input(self, x: torch.Tensor) -> None:
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"ResidualVQ expects (B, {self.dim}) latents, got {tuple(x.shape)}")
        if x.shape[0] == 0:
            raise ValueError("ResidualVQ got an empty batch")

    def extra_repr(self) -> str:
        """Hyper-parameters shown by ``print(module)``."""
        return (
            f"dim={self.dim}, num_quantizers={self.num_quantizers}, codebook_size={self.codebook_size}, "
            f"decay={self.decay}, learnable_codebook={self.learnable_codebook}"
        )


@torch.no_grad()
def kmeans(x: torch.Tensor, k: int, iters: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Lloyd's k-means on the rows of ``x`` (B, dim).

    Centroids start at ``k`` distinct random rows (sampled with replacement plus a tiny jitter when
    ``B < k``); an empty cluster keeps its previous centroid.

    Returns:
        ``(centroids (k, dim), counts (k,))``, counts of the final assignment.
    """
    b = x.shape[0]
    if b >= k:
        pick = torch.randperm(b)[:k].to(x.device)
        centroids = x[pick].clone()
    else:
        pick = torch.randint(b, (k,)).to(x.device)
        jitter = torch.randn(k, x.shape[1]).to(x) * (1e-3 * x.std().clamp_min(1e-6))
        centroids = x[pick] + jitter
    for _ in range(iters):
        idx = nearest_code(x, centroids)
        counts = torch.bincount(idx, minlength=k).to(x.dtype)
        sums = torch.zeros_like(centroids).index_add_(0, idx, x)
        filled = counts > 0
        centroids[filled] = sums[filled] / counts[filled].unsqueeze(1)
    counts = torch.bincount(nearest_code(x, centroids), minlength=k).to(x.dtype)
    return centroids, counts
