"""The sections of ``lerobot-salt-report`` (:mod:`lerobot_salt.analysis.report`): numbers, Markdown, figures.

Each ``section_<name>(data, options, figures_dir)`` returns ``{"markdown": ..., "figures": [...], ...}`` with
plain-JSON numbers, or raises :class:`~lerobot_salt.analysis.report.SectionSkippedError` with the reason.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from lerobot_salt.analysis.report import ReportData, ReportOptions, SectionSkippedError
from lerobot_salt.analysis.report_cooccurrence import analyse_tokenizer, mcnemar_exact
from lerobot_salt.atomic import atomic_save_figure


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> str:
    plt = _pyplot()
    try:
        atomic_save_figure(fig, path, dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path).name


def _pm(mean: float, se: float, digits: int = 3) -> str:
    return f"{mean:.{digits}f} ± {se:.{digits}f}"


def _need_tokenizers(data: ReportData) -> None:
    if not data.tokenizers:
        raise SectionSkippedError("no tokenizer given (--tokenizers='[dir,...]')")


# ================================================================================================ co-occurrence
def plot_cooccurrence(result: dict[str, Any], classes: list[str], title: str, path: Path) -> str:
    """One row per group: P(verb | code) over the used codes, ordered by dominant verb."""
    plt = _pyplot()
    groups = result["groups"]
    fig, axes = plt.subplots(
        len(groups), 1, figsize=(9, 0.4 + (0.9 + 0.16 * len(classes)) * len(groups)), squeeze=False
    )
    for ax, g in zip(axes[:, 0], groups, strict=True):
        counts = np.asarray(g["counts"], dtype=float)[:, g["order"]]
        im = ax.imshow(counts / counts.sum(0, keepdims=True), aspect="auto", cmap="magma", vmin=0, vmax=1,
                       interpolation="nearest")  # fmt: skip
        ax.set_yticks(range(len(classes)), classes, fontsize=6)
        ax.set_xticks([])
        ax.set_title(
            f"{g['name']}: {g['used_codes']} codes, mean H(verb|code) {g['mean_code_entropy_bits']:.2f} of "
            f"{g['verb_entropy_bits']:.2f} bits",
            fontsize=8,
        )
    axes[-1, 0].set_xlabel("codes, ordered by dominant verb")
    fig.colorbar(im, ax=axes[:, 0].tolist(), shrink=0.6, label="P(verb | code)")
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def section_cooccurrence(data: ReportData, options: ReportOptions, figures: Path) -> dict[str, Any]:
    """Per tokenizer and group: counts, selectivity, the majority-vote lookup; McNemar between tokenizers."""
    _need_tokenizers(data)
    k, seed = options.probe.num_folds, options.probe.seed
    results, figs, correct = {}, [], {}
    for name, tok in tqdm(data.tokenizers.items(), desc="co-occurrence", unit="tok"):
        r = analyse_tokenizer(tok, data.episodes, data.labels, data.classes, k, seed)
        correct[name] = r["best"]["lookup"]["correct"]
        figs.append(plot_cooccurrence(r, data.classes, f"{name}: code-verb co-occurrence",
                                      figures / f"cooccurrence_{name}.png"))  # fmt: skip
        results[name] = {
            "chunks": r["chunks"],
            "groups": [
                {**{key: g[key] for key in ("name", "used_codes", "mean_code_entropy_bits", "verb_entropy_bits")},
                 "counts": g["counts"].tolist(), "code_order": g["order"].tolist(),
                 "lookup": _lookup_json(g["lookup"])}
                for g in r["groups"]
            ],
            "prefixes": [{"k": p["k"], "lookup": _lookup_json(p["lookup"])} for p in r["prefixes"]],
            "best_prefix": r["best"]["k"],
        }  # fmt: skip
    tests = []
    for a, b in itertools.combinations(results, 2):
        t = mcnemar_exact(correct[a], correct[b])
        tests.append({"a": a, "b": b, "a_prefix": results[a]["best_prefix"], "b_prefix": results[b]["best_prefix"],
                      **t})  # fmt: skip
    md = [
        f"Per residual group (`g1`..: token positions of a per-position-codebook tokenizer; `all`: every id of "
        f"Bin/FAST), over every chunk of the {len(data.episodes)} episodes. H(verb|code): usage-weighted mean "
        "entropy of each code's verb distribution (0: every code is one verb's; H(verb): codes say nothing). "
        f"Lookup: majority vote of the episode's chunks, each voting for its key's most frequent verb in the "
        f"training folds; held-out accuracy over {k}-fold StratifiedKFold (seed {seed}), mean ± SE. "
        "Prefix 1..k: the key is the tuple of the first k groups' codes. Chance (the majority class): "
        f"{np.bincount(data.labels).max() / len(data.labels):.3f}.",
    ]
    for name, r in results.items():
        md += ["", f"**{name}** ({r['chunks']} chunks)", "",
               "| group | used codes | H(verb\\|code) bits | H(verb) bits | lookup acc. (group) | "
               "lookup acc. (prefix 1..k) | prefix key coverage |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        for g, p in zip(r["groups"], r["prefixes"], strict=True):
            gl, pl = g["lookup"], p["lookup"]
            md.append(
                f"| {g['name']} | {g['used_codes']} | {g['mean_code_entropy_bits']:.3f} | "
                f"{g['verb_entropy_bits']:.3f} | {_pm(gl['accuracy'], gl['accuracy_se'])} | "
                f"{_pm(pl['accuracy'], pl['accuracy_se'])} | {pl['coverage']:.3f} |"
            )
        md += ["", f"![{name} co-occurrence](figures/cooccurrence_{name}.png)"]
    if tests:
        md += ["", "McNemar (exact) on the per-episode held-out correctness of each tokenizer's best prefix "
               "lookup, same episodes:", "",
               "| A | B | A right, B wrong | A wrong, B right | p |", "|---|---|---|---|---|"]  # fmt: skip
        for t in tests:
            md.append(
                f"| {t['a']} (1..{t['a_prefix']}) | {t['b']} (1..{t['b_prefix']}) | {t['a_only']} | "
                f"{t['b_only']} | {t['p_value']:.3g} |"
            )
    return {"markdown": "\n".join(md), "figures": figs, "tokenizers": results, "mcnemar": tests}


def _lookup_json(look: dict[str, Any]) -> dict[str, Any]:
    return {"accuracy": look["accuracy"], "accuracy_se": look["accuracy_se"], "folds": look["folds"],
            "coverage": look["coverage"], "correct": look["correct"].astype(int).tolist()}  # fmt: skip
