r"""The verb probe's batching: padded to the longest episode vs length-aware, time and numbers (issue 12).

Runs ``lerobot_salt.analysis.probes.run_probe`` on the token ids of each given tokenizer (and optionally the
continuous reference) on one dataset, once per batching variant, on the same episodes, folds and fold seeds:

- ``padded``: ``length_bucketing=False``, shuffled batches padded to the dataset's longest sequence (the
  ``fast`` preset's batching before it had length-aware batching; its numbers are bit-identical to that code);
- ``bucketed``: ``length_bucketing=True``, the same batches, each computed as length-sorted micro-batches
  trimmed to their own longest sequence, gradients accumulated (``probes.micro_batches``);
- ``bucketed_attn0``: also ``attention_dropout=0`` (a change of the probe model: PyTorch's fused attention
  kernel; not a preset's setting);
- ``padded_seed1``, ``bucketed_seed1``: those batchings with every fold model trained from another seed (the
  folds unchanged): the probe's run-to-run noise, the scale a batching's difference is to be judged on.

Per run: wall and process CPU seconds, ``os.getloadavg()`` before and after, the optimizer steps (counted by
wrapping ``probes.accumulated_step``) and the padded shape ``(B, S)`` of every (micro-)batch they compute: the
sums of B*S and B*S^2 over all steps are the machine-independent work of the linear layers and of attention. Scores: macro-F1, accuracy,
MI (mean ± SE over folds), per fold; for each non-padded variant the difference from ``padded`` in macro-F1 and
MI, with the SE of the paired per-fold differences (the folds are the same) and the two SEs combined.

    python benchmarks/bench_probe.py --dataset_root=outputs/syn400 \
        --tokenizers='[bin=outputs/tok/bin/tokenizer,fast=outputs/tok/fast/tokenizer]' --probe.num_folds=2 \
        --out=outputs/bench_probe

writes ``results.json`` (after every run: a rerun skips finished runs) and ``table.md`` into ``--out``.
"""

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import draccus
import numpy as np
import torch
from sklearn.model_selection import train_test_split

from lerobot_salt.analysis import probes
from lerobot_salt.analysis.probes import ProbeConfig, continuous_inputs, load_labeled_episodes, token_inputs
from lerobot_salt.atomic import atomic_write_json, atomic_write_text
from lerobot_salt.tokenizers import ActionTokenizer
from lerobot_salt.tokenizers.normalization import compute_action_stats

VARIANTS: dict[str, dict] = {
    "padded": {"length_bucketing": False},
    "bucketed": {"length_bucketing": True},
    "bucketed_attn0": {"length_bucketing": True, "attention_dropout": 0.0},
    # The same batchings with other training seeds (fold seeds + 1000; the folds are the same): the
    # run-to-run noise of the probe, the scale against which a batching's difference is judged.
    "padded_seed1": {"length_bucketing": False, "seed_offset": 1000},
    "bucketed_seed1": {"length_bucketing": True, "seed_offset": 1000},
}


@dataclass
class BenchProbeConfig:
    dataset_repo_id: str = "local/synthetic_bridge"
    dataset_root: Path = Path("outputs/synthetic_bridge")
    # Labelled episodes probed: all, or the heldout / train side of the by-episode split.
    split: str = "all"
    val_fraction: float = 0.2
    # At most this many episodes, a stratified subset (seed 0); null: all of the split.
    max_episodes: int | None = None
    # name=path of saved tokenizers; the name `continuous` (no path) adds the continuous reference.
    tokenizers: list[str] = field(default_factory=list)
    variants: list[str] = field(default_factory=lambda: ["padded", "bucketed"])
    # The probe (fast preset by default, as the report); the variants override its batching fields.
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    threads: int = 1
    out: Path = Path("outputs/bench_probe")


def _episodes(cfg: BenchProbeConfig):
    k = cfg.probe.num_folds
    eps, y, classes = load_labeled_episodes(
        cfg.dataset_repo_id, str(cfg.dataset_root), split=cfg.split, val_fraction=cfg.val_fraction,
        min_class_count=k,
    )  # fmt: skip
    if cfg.max_episodes is not None and cfg.max_episodes < len(eps):
        keep, _ = train_test_split(
            np.arange(len(eps)), train_size=cfg.max_episodes, random_state=0, stratify=y
        )
        keep = np.sort(keep)
        eps, y = [eps[i] for i in keep], y[keep]
        counts = np.bincount(y, minlength=len(classes))
        # A subset may leave a class with fewer than k episodes: dropped.
        ok = [c for c in range(len(classes)) if counts[c] >= k]
        sel = np.isin(y, ok)
        eps, y = [e for e, s in zip(eps, sel, strict=True) if s], np.searchsorted(ok, y[sel])
        classes = [classes[c] for c in ok]
    return eps, y, classes


class StepCounter:
    """Wraps ``probes.accumulated_step``: counts optimizer steps, sums B*S and B*S^2 of the padded (micro-)batches."""

    def __init__(self):
        self.steps, self.bs, self.bs2, self._orig = 0, 0, 0, probes.accumulated_step

    def __enter__(self):
        def counted(model, opt, sched, parts, grad_clip):
            self.steps += 1
            for batch, _ in parts:
                b, s = batch[0].shape[:2]
                self.bs, self.bs2 = self.bs + b * s, self.bs2 + b * s * s
            return self._orig(model, opt, sched, parts, grad_clip)

        probes.accumulated_step = counted  # train_step (the padded batching) calls it too
        return self

    def __exit__(self, *exc):
        probes.accumulated_step = self._orig


def _run(inputs, y, classes, cfg: ProbeConfig, mode: str, seed_offset: int = 0) -> dict:
    load0 = os.getloadavg()
    w0, c0 = time.perf_counter(), time.process_time()
    fit_fold = probes._fit_fold

    def shifted(*args, seed, **kwargs):  # run_probe's fold models, trained from other seeds
        return fit_fold(*args, seed=seed + seed_offset, **kwargs)

    probes._fit_fold = shifted
    try:
        with StepCounter() as sc:
            res = probes.run_probe(inputs, y, classes, cfg, mode=mode, progress=False)
    finally:
        probes._fit_fold = fit_fold
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {
        "wall_s": wall, "cpu_s": cpu, "load_before": list(load0), "load_after": list(os.getloadavg()),
        "steps": sc.steps, "sum_bs": sc.bs, "sum_bs2": sc.bs2,
        "macro_f1": res.macro_f1, "macro_f1_se": res.macro_f1_se, "accuracy": res.accuracy,
        "accuracy_se": res.accuracy_se, "mi_bits": res.mutual_information_bits,
        "mi_bits_se": res.mutual_information_bits_se, "folds": res.folds, "probe_config": res.probe_config,
    }  # fmt: skip


def _paired(a: dict, b: dict, key: str) -> dict:
    """b - a on ``key``: the mean difference, the SE of the per-fold differences, the two SEs combined."""
    d = np.array([fb[key] for fb in b["folds"]]) - np.array([fa[key] for fa in a["folds"]])
    se_key = {"macro_f1": "macro_f1_se", "mutual_information_bits": "mi_bits_se"}[key]
    mean_key = {"macro_f1": "macro_f1", "mutual_information_bits": "mi_bits"}[key]
    return {
        "diff": float(b[mean_key] - a[mean_key]),
        "paired_se": float(d.std(ddof=1) / math.sqrt(len(d))),
        "combined_se": float(math.hypot(a[se_key], b[se_key])),
    }


def table(results: dict, n_eps: int, cfg: BenchProbeConfig) -> str:
    k = cfg.probe.num_folds
    lines = [
        f"{n_eps} episodes, {k}-fold StratifiedKFold (seed {cfg.probe.seed}), `{cfg.probe.preset}` preset, "
        f"max_epochs {cfg.probe.max_epochs}, {cfg.threads} thread(s)",
        "",
        "| input | batching | wall s | CPU s | load (1 min) | steps | sum B*S | sum B*S^2 | macro-F1 (%) | MI (bits) |",
        "|---|---|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    for name, runs in results.items():
        for v, r in runs.items():
            lines.append(
                f"| {name} | {v} | {r['wall_s']:.0f} | {r['cpu_s']:.0f} | "
                f"{r['load_before'][0]:.1f} -> {r['load_after'][0]:.1f} | {r['steps']} | {r['sum_bs']:.3g} | "
                f"{r['sum_bs2']:.3g} | {100 * r['macro_f1']:.1f} ± {100 * r['macro_f1_se']:.1f} | "
                f"{r['mi_bits']:.3f} ± {r['mi_bits_se']:.3f} |"
            )
    lines += ["", "| input | batching vs padded | d macro-F1 (pts) | paired SE | combined SE | d MI (bits) | paired SE | "
              "CPU s ratio | B*S^2 ratio |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for name, runs in results.items():
        if "padded" not in runs:
            continue
        a = runs["padded"]
        for v, r in runs.items():
            if v == "padded":
                continue
            f1, mi = _paired(a, r, "macro_f1"), _paired(a, r, "mutual_information_bits")
            lines.append(
                f"| {name} | {v} | {100 * f1['diff']:+.1f} | {100 * f1['paired_se']:.1f} | "
                f"{100 * f1['combined_se']:.1f} | {mi['diff']:+.3f} | {mi['paired_se']:.3f} | "
                f"{a['cpu_s'] / r['cpu_s']:.2f}x | {a['sum_bs2'] / r['sum_bs2']:.2f}x |"
            )
    return "\n".join(lines) + "\n"


@draccus.wrap()
def main(cfg: BenchProbeConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(cfg.threads)
    unknown = [v for v in cfg.variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"error: unknown variants {unknown}; valid: {list(VARIANTS)}")
    eps, y, classes = _episodes(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    path = cfg.out / "results.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    results: dict = saved.get("results", {})
    logging.info("%d episodes, %d classes", len(eps), len(classes))
    for spec in cfg.tokenizers:
        name, _, src = spec.partition("=")
        if name == "continuous":
            stats = compute_action_stats(np.concatenate([e.actions for e in eps]))
            inputs, mode = continuous_inputs(eps, stats, max_steps=cfg.probe.max_chunks * 8), "continuous"
        else:
            if not src:
                raise SystemExit(f"error: --tokenizers entry {spec!r} is not name=path")
            tok = ActionTokenizer.from_pretrained(src)
            inputs, mode = token_inputs(tok, eps, cfg.probe.max_chunks), "tokens"
        lengths = inputs.mask.sum(1).float()
        logging.info("%s: sequence length mean %.0f, max %d", name, lengths.mean(), int(lengths.max()))
        for v in cfg.variants:
            if v in results.get(name, {}):
                continue
            spec = dict(VARIANTS[v])
            offset = spec.pop("seed_offset", 0)
            r = _run(inputs, y, classes, replace(cfg.probe, **spec), mode, offset)
            r["length_mean"], r["length_max"] = float(lengths.mean()), int(lengths.max())
            results.setdefault(name, {})[v] = r
            logging.info("%s %s: %.0f s wall, %.0f s CPU, macro-F1 %.3f", name, v, r["wall_s"], r["cpu_s"],
                         r["macro_f1"])  # fmt: skip
            payload = {"config": {**asdict(cfg), "dataset_root": str(cfg.dataset_root), "out": str(cfg.out)},
                       "n_episodes": len(eps), "classes": classes, "results": results}  # fmt: skip
            atomic_write_json(path, payload)
    md = table(results, len(eps), cfg)
    atomic_write_text(cfg.out / "table.md", md)
    print(md)


if __name__ == "__main__":
    main()
