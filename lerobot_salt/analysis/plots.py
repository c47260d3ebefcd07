"""Figures of the analyses: each function takes plain results (dicts / dataclasses) and a path, writes a PNG.

Written atomically (temp file + rename), Agg backend, so they run headless in CLIs and tests.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lerobot_salt.analysis.probes import ProbeResult
from lerobot_salt.atomic import atomic_save_figure


def _figure(*args, **kwargs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, *plt.subplots(*args, **kwargs)


def _save(plt, fig, path: str | os.PathLike) -> Path:
    try:
        return atomic_save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def plot_confusion(result: ProbeResult, path: str | os.PathLike, title: str | None = None) -> Path:
    """Row-normalised confusion matrix of a probe (pooled over folds), with per-class recall on the diagonal."""
    conf = np.asarray(result.confusion, dtype=float)
    norm = conf / np.maximum(conf.sum(1, keepdims=True), 1.0)
    n = len(result.classes)
    plt, fig, ax = _figure(figsize=(1.0 + 0.42 * n, 0.8 + 0.4 * n))
    im = ax.imshow(norm, cmap="Blues", vmin=0.0, vmax=1.0)
    ax.set_xticks(range(n), result.classes, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(n), [f"{c} ({int(conf[i].sum())})" for i, c in enumerate(result.classes)], fontsize=7)
    for i in range(n):
        for j in range(n):
            if conf[i, j]:
                color = "white" if norm[i, j] > 0.6 else "black"
                ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=5.5, color=color)
    ax.set(xlabel="predicted", ylabel="true (episodes)")
    ax.set_title(
        title
        or f"{result.mode} probe: macro-F1 {result.macro_f1:.3f}±{result.macro_f1_se:.3f}, "
        f"acc {result.accuracy:.3f}",
        fontsize=8,
    )
    fig.colorbar(im, ax=ax, fraction=0.04)
    fig.tight_layout()
    return _save(plt, fig, path)


def plot_lambda_sweep(
    rows: Sequence[dict],
    path: str | os.PathLike,
    baseline: dict | None = None,
    title: str = "SALT lambda sweep",
) -> Path:
    """Macro-F1 and held-out reconstruction L1 against lambda.

    Args:
        rows: one dict per lambda with ``lambda``, ``macro_f1``, ``macro_f1_std``, ``l1``, ``l1_std``
            (std over seeds; 0 when a single seed).
        path: PNG path.
        baseline: optional VQ-VAE row (``macro_f1``, ``l1`` and their stds), drawn as horizontal bands.
        title: figure title.
    """
    rows = sorted(rows, key=lambda r: r["lambda"])
    lam = np.array([r["lambda"] for r in rows], dtype=float)
    # lambda = 0 on a log axis: place it one decade below the smallest positive value.
    pos = lam[lam > 0]
    x = np.where(lam > 0, lam, (pos.min() / 10.0) if pos.size else 1e-3)
    plt, fig, (ax_f1, ax_l1) = _figure(1, 2, figsize=(10, 3.8))
    for ax, key, label in ((ax_f1, "macro_f1", "token-ID probe macro-F1"), (ax_l1, "l1", "held-out L1")):
        y = np.array([r[key] for r in rows])
        err = np.array([r.get(f"{key}_std", 0.0) for r in rows])
        ax.errorbar(x, y, yerr=err, fmt="o-", capsize=3, label="SALT")
        if baseline is not None:
            b, s = baseline[key], baseline.get(f"{key}_std", 0.0)
            ax.axhline(b, color="gray", ls="--", label="VQ-VAE")
            ax.axhspan(b - s, b + s, color="gray", alpha=0.15)
        ax.set_xscale("log")
        ax.set_xticks(x, [f"{v:g}" for v in lam])
        ax.set(xlabel="lambda (align.weight)", ylabel=label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if baseline is not None:
        ax_l1.axhline(1.15 * baseline["l1"], color="red", ls=":", label="VQ-VAE + 15%")
        ax_l1.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(plt, fig, path)
