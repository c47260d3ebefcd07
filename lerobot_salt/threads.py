"""The torch CPU thread count of our training / probing commands (``--num_threads``; None or 0: auto).

Our models are tiny (a 64-wide instruction LM, small MLP tokenizers, a d_model-128 probe): their ops are too
small to share between threads, and on a shared machine every extra OpenMP thread competes with the other
processes for the same cores. Measured on this project's 2-core machine (load average 6.8-10, other jobs
running), per step of the demo instruction LM (``LMPretrainConfig`` 64 wide, 2 layers, batch 32; a script
timing ``lm.builder.pretrain_instruction_lm`` over 40 steps after 3 warm-up steps, in a fresh process per
thread count):

=========  =================  ================  ============
threads    wall per step      CPU per step      load average
=========  =================  ================  ============
1          94-147 ms          38-49 ms          6.8-8.8
2          3,296 ms (5 steps) 1,067 ms          10.0
=========  =================  ================  ============

Two threads were 22-35x slower (and 40 steps at 2 threads did not finish within a 100 s timeout, imports included, twice): threads that
wait for a core busy-spin. That is the README's 216 s vs 15 s instruction-LM stage. So ``work="small"`` is
capped at :data:`SMALL_WORK_CAP` = 1 thread; the idle-machine gain of a second thread was not measured here.
``work="large"`` (a Qwen2.5-0.5B-sized LM on CPU) takes every free core.

Auto (``num_threads`` None or 0), in order:

1. ``OMP_NUM_THREADS`` (then ``MKL_NUM_THREADS``) set by the user, e.g. ``OMP_NUM_THREADS=1`` or torchrun's
   per-process default, wins: that count is used;
2. otherwise the free cores: the cores this process may run on (``os.sched_getaffinity``, and a cgroup
   ``cpu.max`` quota when there is one) minus the load of other processes (``os.getloadavg`` 1-min average,
   scaled to those cores), rounded, at least 1; then capped by the work's cap.
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path

import torch

logger = logging.getLogger(__name__)

# Threads worth giving a tiny model (measurements above).
SMALL_WORK_CAP = 1
# Cap per kind of work (None: no cap beyond the free cores).
WORK_CAPS: dict[str, int | None] = {"small": SMALL_WORK_CAP, "large": None}
# Environment variables through which a user sets the thread count explicitly (first one set wins).
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
# An LM with more (approximate) parameters than this is "large" work.
LARGE_LM_PARAMS = 20_000_000
# cgroup v2 CPU quota of this process's container ("quota period", or "max ..." when unlimited).
CGROUP_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")

_INTEROP_SET = False


def _env_threads() -> tuple[str, int] | None:
    """``(variable, count)`` of the first of THREAD_ENV_VARS the user set to a positive integer, else None."""
    for var in THREAD_ENV_VARS:
        raw = os.environ.get(var, "").strip()
        if not raw:
            continue
        try:
            value = int(raw)
        except ValueError:
            logger.warning("%s=%r is not an integer: ignored", var, raw)
            continue
        if value >= 1:
            return var, value
        logger.warning("%s=%r is not a positive integer: ignored", var, raw)
    return None


def _cgroup_cpus(path: Path | None = None) -> float | None:
    """CPUs allowed by a cgroup v2 quota (``cpu.max`` "quota period"), or None when unlimited / unreadable."""
    try:
        quota, period = (path or CGROUP_CPU_MAX).read_text().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        return None


def free_cores() -> tuple[int, str]:
    """Cores free for this process (>= 1) and how they were counted (for the log line)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    quota = _cgroup_cpus()
    cores = min(float(usable), quota) if quota else float(usable)
    try:
        load = os.getloadavg()[0]
    except OSError:  # not available on this platform
        return max(1, math.floor(cores)), f"{cores:g} usable cores, load unknown"
    # The load average counts every CPU of the machine; the share on our cores scales with their number.
    others = load * usable / max(usable, os.cpu_count() or usable)
    free = max(1, round(cores - others))
    return free, f"{cores:g} usable cores, load {load:.2f} -> {free} free"


def lm_work(lm: str | None) -> str:
    """``"large"`` for an LM of more than LARGE_LM_PARAMS (a hub id counts as large), else ``"small"``."""
    if not lm:
        return "small"
    config = Path(lm) / "config.json"
    if not config.is_file():
        return "large"  # a hub id such as Qwen/Qwen2.5-0.5B
    try:
        c = json.loads(config.read_text())
        h, layers = int(c["hidden_size"]), int(c["num_hidden_layers"])
        ffn, vocab = int(c.get("intermediate_size", 4 * h)), int(c.get("vocab_size", 0))
    except (OSError, ValueError, KeyError, TypeError):
        return "large"
    return lm_size_work(h, layers, ffn, vocab)


def lm_size_work(
    hidden_size: int, num_hidden_layers: int, intermediate_size: int, vocab_size: int = 0
) -> str:
    """``"large"`` for a transformer LM of more than LARGE_LM_PARAMS (approximate count), else ``"small"``."""
    h = hidden_size
    params = num_hidden_layers * (4 * h * h + 3 * h * intermediate_size) + vocab_size * h
    return "large" if params > LARGE_LM_PARAMS else "small"


def configure_threads(num_threads: int | None, work: str = "small") -> int:
    """Set torch's CPU threads for ``work`` ("small" or "large"); logs one INFO line and returns the count.

    ``num_threads`` > 0 is used as given; None or 0 is auto (module docstring). Inter-op threads are set to
    the same count once per process (torch allows it only before any inter-op work), if still possible.
    """
    if work not in WORK_CAPS:
        raise ValueError(f"work must be one of {sorted(WORK_CAPS)}, got {work!r}")
    if num_threads is not None and num_threads < 0:
        raise ValueError(f"--num_threads must be >= 0 (0 or null: auto), got {num_threads}")
    if num_threads:
        n, why = num_threads, "--num_threads"
    elif (env := _env_threads()) is not None:
        n, why = env[1], f"auto: {env[0]}={env[1]} set by the user"
    else:
        free, counted = free_cores()
        cap = WORK_CAPS[work]
        n = free if cap is None else min(free, cap)
        why = f"auto: {counted}, {work} work" + ("" if cap is None else f" capped at {cap}")
    torch.set_num_threads(n)
    global _INTEROP_SET
    if not _INTEROP_SET:
        _INTEROP_SET = True
        try:
            torch.set_num_interop_threads(n)
        except RuntimeError:  # inter-op work already ran in this process: torch refuses a change
            logger.debug("torch inter-op threads already fixed at %d", torch.get_num_interop_threads())
    logger.info("torch threads: %d (%s)", n, why)
    return n
