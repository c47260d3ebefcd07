"""Optimisation helpers shared by the trainers (action tokenizers, the instruction LM).

- :func:`warmup_cosine_lr`: linear warmup, then a cosine decay to a floor, as a pure function of the step (no
  scheduler state to checkpoint, so a resumed run continues exactly);
- :func:`is_distributed`: whether this process is one of several of a ``torch.distributed`` group (gradient
  and statistic reductions happen only then).
"""

from __future__ import annotations

import math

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
