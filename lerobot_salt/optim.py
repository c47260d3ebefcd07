"""Optimisation helpers shared by the trainers (action tokenizers, the instruction LM).

- :func:`warmup_cosine_lr`: linear warmup, then a cosine decay to a floor, as a pure function of the step (no
  scheduler state to checkpoint, so a resumed run continues exactly);
- :func:`is_distributed`: whether this process is one of several of a ``torch.distributed`` group (gradient
  and statistic reductions happen only then);
- :func:`all_sum`, :func:`mean_share`, :func:`gather_rows`: what makes W processes with a share of the batch
  each train like one process with the whole (global) batch. DDP averages gradients over the W processes, so
  a loss that is a mean over this process's units (chunks, steps, tokens) is rescaled to its share of the
  global mean (:func:`mean_share`), and statistics that are not sums (k-means, a random pick among rows) are
  taken over the rows of every process, in rank order (:func:`gather_rows`). Outside a group they return
  their input unchanged, so a single-process run is bit for bit what it was without them.
"""

from __future__ import annotations

import math

import torch
import torch.distributed as dist


def warmup_cosine_lr(
    step: int, lr: float, warmup_steps: int, decay_steps: int, min_ratio: float, decay_start: int = 0
) -> float:
    """Learning rate of optimizer step ``step`` (0-based).

    The cosine goes from ``lr`` (at ``decay_start``) to ``lr * min_ratio`` over ``decay_steps`` steps, then
    stays there (``decay_steps`` = 0: constant ``lr``); during the first ``warmup_steps`` steps it is scaled by
    ``(step + 1) / warmup_steps``. The action tokenizers decay from step 0 over a fixed horizon (warmup and
    decay overlap); the instruction LM decays from the end of its warmup to its last step.
    """
    factor = 1.0
    if decay_steps > 0:
        progress = min(max(step - decay_start, 0), decay_steps) / decay_steps
        factor = min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))
    if step < warmup_steps:
        factor *= (step + 1) / warmup_steps
    return lr * factor


def is_distributed() -> bool:
    """True in a ``torch.distributed`` group of more than one process (``accelerate launch --multi_gpu``)."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def all_sum(values: list[float], device: torch.device | str = "cpu") -> list[float]:
    """``values`` summed over every process of the group (float64; returned as is in a single process).

    Every process must call it at the same point with as many values (it is one collective).
    """
    if not is_distributed():
        return list(values)
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return t.tolist()


def mean_share(count: float, device: torch.device | str = "cpu") -> float:
    """Factor that turns this process's mean over ``count`` units into its share of the global batch's mean.

    With ``N`` = the units of all W processes, a process whose loss is ``local_mean * count * W / N`` makes
    DDP's average gradient ``(1 / W) sum_r count_r * W / N * grad(local_mean_r) = grad(sum of all units / N)``:
    the gradient of the mean over the global batch, which a single process holding the whole batch computes,
    whatever the shares' sizes; the values' mean over processes is that global mean too. 1.0 in a single
    process (the loss is left exactly as it was), 0.0 when no process has a unit. One collective.
    """
    if not is_distributed():
        return 1.0
    (total,) = all_sum([float(count)], device)
    return float(count) * dist.get_world_size() / total if total > 0 else 0.0


def gather_rows(x: torch.Tensor) -> torch.Tensor:
    """Rows of ``x`` (B_r, ...) of every process, concatenated in rank order: (sum_r B_r, ...).

    Row counts may differ between processes; ``x`` itself outside a group. Two collectives.
    """
    if not is_distributed():
        return x
    world = dist.get_world_size()
    size = torch.tensor([x.shape[0]], dtype=torch.long, device=x.device)
    sizes = [torch.zeros_like(size) for _ in range(world)]
    dist.all_gather(sizes, size)
    n = [int(s) for s in sizes]
    padded = x.new_zeros((max(n), *x.shape[1:]))
    padded[: x.shape[0]] = x
    parts = [torch.empty_like(padded) for _ in range(world)]
    dist.all_gather(parts, padded.contiguous())
    return torch.cat([p[:k] for p, k in zip(parts, n, strict=True)])
