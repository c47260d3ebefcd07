"""The sections of ``lerobot-salt-report`` (:mod:`lerobot_salt.analysis.report`): numbers, Markdown, figures.

Each ``section_<name>(data, options, figures_dir)`` returns ``{"markdown": ..., "figures": [...], ...}`` with
plain-JSON numbers, or raises :class:`~lerobot_salt.analysis.report.SectionSkippedError` with the reason.
"""

from __future__ import annotations

import itertools
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from lerobot_salt.analysis.plots import plot_confusion
from lerobot_salt.analysis.probes import ProbeInputs, token_inputs
from lerobot_salt.analysis.report import ProbeJob, ReportData, ReportOptions, SectionSkippedError
from lerobot_salt.analysis.report_cooccurrence import analyse_tokenizer, mcnemar_exact
from lerobot_salt.atomic import atomic_save_figure
from lerobot_salt.tokenizers.chunking import collate_episodes
from lerobot_salt.tokenizers.normalization import compute_action_stats
from lerobot_salt.tokenizers.training import evaluate_reconstruction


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


# ================================================================================================ summary
PROBE_KEYS = ("macro_f1", "macro_f1_se", "accuracy", "accuracy_se", "mutual_information_bits",
              "mutual_information_bits_se", "label_entropy_bits", "n_episodes")  # fmt: skip


ROW_LABELS = {"continuous": "continuous (raw actions)", "policy": "policy's tokenizer (`--policy`)"}


def section_summary(data: ReportData, options: ReportOptions, figures: Path) -> dict[str, Any]:
    """The paper's Table 3 shape: rate, held-out reconstruction L1, token-id probe; the continuous reference."""
    heldout = data.heldout_episodes() if data.heldout_indices else []
    jobs = [*data.tokenizers, "continuous"]
    cfg = options.probe
    # probe_tokenizer's and probe_continuous's probes, run side by side (and once per report: the sweep's too)
    results = data.probes(
        [ProbeJob(data.token_inputs(n, cfg.max_chunks), cfg, "tokens") for n in data.tokenizers]
        + [ProbeJob(data.continuous_inputs(cfg.max_chunks), cfg, "continuous")],
        desc="summary probes",
    )
    rows, figs = {}, []
    for name, res in zip(jobs, results, strict=True):
        if name == "continuous":
            row: dict[str, Any] = {"bits_per_timestep": None, "recon_l1": None}
        else:
            tok = data.tokenizers[name]
            recon = None
            if heldout:
                batch = collate_episodes(heldout, tok.stats, tok.config.chunk_size)
                recon = evaluate_reconstruction(tok, batch)
            row = {
                "bits_per_timestep": float(tok.bits_per_timestep),
                "recon_l1": recon["l1"] if recon else None,
                "recon_valid_fraction": recon["valid_fraction"] if recon else None,
            }
        row["probe"] = {k: getattr(res, k) for k in PROBE_KEYS}
        row["probe"]["confusion"] = res.confusion
        rows[name] = row
        figs.append(
            Path(
                plot_confusion(
                    res, figures / f"confusion_{name}.png", title=f"{name}: {options.probe.preset} probe"
                )
            ).name
        )
    if options.policy is not None:  # the paper's E_in column: the policy's tokenizer, before the reference
        cont = rows.pop("continuous")
        rows["policy"] = _policy_row(data, options, heldout)
        rows["continuous"] = cont
    p = options.probe
    e_col = options.policy is not None
    md = [
        "| tokenizer | bits / timestep | recon L1 (held-out) | token-id macro-F1 | accuracy | verb MI (bits) |"
        + (" E_in macro-F1 |" if e_col else ""),
        "|---|---|---|---|---|---|" + ("---|" if e_col else ""),
    ]
    for name, r in rows.items():
        pr = r["probe"]
        bits = "-" if r["bits_per_timestep"] is None else f"{r['bits_per_timestep']:.2f}"
        l1 = "-" if r["recon_l1"] is None else f"{r['recon_l1']:.4f}"
        label = ROW_LABELS.get(name, name)
        e_in = ""
        if e_col:
            e_in = f" {_pm(r['e_in']['macro_f1'], r['e_in']['macro_f1_se']) if 'e_in' in r else '-'} |"
        md.append(
            f"| {label} | {bits} | {l1} | {_pm(pr['macro_f1'], pr['macro_f1_se'])} | "
            f"{_pm(pr['accuracy'], pr['accuracy_se'])} | "
            f"{_pm(pr['mutual_information_bits'], pr['mutual_information_bits_se'])} |{e_in}"
        )
    h = rows["continuous"]["probe"]["label_entropy_bits"]
    md += [
        "",
        f"Recon L1: mean |decode(encode(x)) - x| in normalized units over the {len(heldout)} episodes of the "
        f"held-out split (`--dataset.val_fraction`, `--dataset.split_seed`; the tokenizer-training split), "
        "gripper included. Probe (`lerobot_salt.analysis.probes`): the "
        f"`{p.preset}` preset (`--probe.preset=paper` for the paper's), {p.num_folds}-fold StratifiedKFold "
        f"(seed {p.seed}) over the {len(data.episodes)} labelled episodes, mean ± SE over folds; "
        f"MI = H(Y) - CE with H(Y) = {h:.3f} bits. The continuous reference probes the raw normalized actions. "
        + (
            "E_in: the same probe on the policy's action-token input embeddings of those ids (section E_in probe)."
            if e_col
            else "The E_in column of the paper's Table 3 needs a policy (`--policy=<salt_minivla checkpoint>`)."
        ),
        "",
        *(f"![{n} confusion](figures/confusion_{n}.png)" for n in rows if n != "policy"),
    ]
    return {"markdown": "\n".join(md), "figures": figs, "rows": rows}


def _policy_row(data: ReportData, options: ReportOptions, heldout) -> dict[str, Any]:
    """The summary row of ``--policy``'s tokenizer: rate, held-out L1, its token-id and E_in probes."""
    from lerobot_salt.analysis.report_e_in import e_in_results

    r = e_in_results(data, options)
    tok = data.cache["e_in_tokenizer"]
    recon = (
        evaluate_reconstruction(tok, collate_episodes(heldout, tok.stats, tok.config.chunk_size))
        if heldout
        else None
    )
    return {
        "bits_per_timestep": r["tokenizer"]["bits_per_timestep"],
        "recon_l1": recon["l1"] if recon else None,
        "recon_valid_fraction": recon["valid_fraction"] if recon else None,
        "probe": {k: r["token_ids"][k] for k in (*PROBE_KEYS, "confusion")},
        "e_in": {k: r["e_in"][k] for k in PROBE_KEYS},
    }


# ================================================================================================ rate-distortion
def _sweep_base(data: ReportData) -> dict[str, Any]:
    """chunk_size / action_dim / gripper_dims of the refitted tokenizers: the first given tokenizer's."""
    if data.tokenizers:
        c = next(iter(data.tokenizers.values())).config
        return {"chunk_size": c.chunk_size, "action_dim": c.action_dim, "gripper_dims": list(c.gripper_dims)}
    d = int(data.episodes[0].actions.shape[1])
    return {"chunk_size": 8, "action_dim": d, "gripper_dims": [6] if d == 7 else []}


def _rate_point(
    data: ReportData, options: ReportOptions, tok, heldout, name: str | None = None
) -> tuple[dict[str, Any], ProbeInputs | None]:
    """A tokenizer's sweep point without its probe, and the inputs of its probe (None: ``--sweep_probe=false``).

    ``name``: a given tokenizer's (its inputs are the summary's); None for a refitted one.
    """
    point: dict[str, Any] = {"bits_per_timestep": float(tok.bits_per_timestep),
                             "tokens_per_chunk": float(tok.tokens_per_chunk), "vocab_size": int(tok.vocab_size)}  # fmt: skip
    point["l1"] = (
        evaluate_reconstruction(tok, collate_episodes(heldout, tok.stats, tok.config.chunk_size))["l1"]
        if heldout
        else None
    )
    if not options.sweep_probe:
        return point, None
    if name is not None:
        return point, data.token_inputs(name, options.probe.max_chunks)
    return point, token_inputs(tok, data.episodes, options.probe.max_chunks)


def _add_probe(point: dict[str, Any], res) -> dict[str, Any]:
    point["mi_bits"], point["mi_bits_se"] = res.mutual_information_bits, res.mutual_information_bits_se
    point["macro_f1"] = res.macro_f1
    return point


def prefix_l1(tok, heldout, chunk_batch: int = 4096) -> list[float]:
    """Held-out L1 of a residual-VQ tokenizer decoded from its first g groups, for g = 1..G.

    The same average as :func:`~lerobot_salt.tokenizers.training.evaluate_reconstruction` (mean |decoded -
    target| over the real steps and all dims of every chunk, normalized units), with ``decode_prefix`` in place
    of ``decode``: its last entry is that function's ``l1``.
    """
    g_total = tok.prefix_groups
    batch = collate_episodes(heldout, tok.stats, tok.config.chunk_size)
    was_training = tok.training
    tok.eval()
    device = tok.stats_q01.device
    err, n_steps = [0.0] * g_total, 0.0
    for lo in range(0, batch.num_chunks, chunk_batch):
        chunks = batch.chunks[lo : lo + chunk_batch].to(device)  # (b, T, D)
        mask = batch.step_mask[lo : lo + chunk_batch].to(device)  # (b, T)
        enc = tok.encode(chunks)
        for g in range(1, g_total + 1):
            dec = tok.decode_prefix(enc.ids, g, enc.mask)
            err[g - 1] += float(((dec.actions - chunks).abs() * mask.unsqueeze(-1)).sum())
        n_steps += float(mask.sum()) * chunks.shape[-1]
    tok.train(was_training)
    return [e / max(n_steps, 1.0) for e in err]


def prefix_inputs(inputs: ProbeInputs, num_groups: int) -> ProbeInputs:
    """Token-probe inputs cut to each chunk's first ``num_groups`` tokens (slot < g), real positions first.

    With g = G (every slot) the result equals ``inputs``, so the probe gives the tokenizer's own numbers.
    """
    keep = inputs.mask & (inputs.slot < num_groups)  # (E, S)
    order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)  # kept positions first, in time order
    s = int(keep.sum(1).max())
    mask = keep.gather(1, order)[:, :s]
    ids = torch.where(mask, inputs.ids.gather(1, order)[:, :s], 0)
    slot = torch.where(mask, inputs.slot.gather(1, order)[:, :s], 0)
    return ProbeInputs(ids, None, slot, mask)


def _prefix_point(
    data: ReportData, options: ReportOptions, name: str, g: int, heldout
) -> tuple[dict[str, Any], ProbeInputs | None]:
    """The rate point of tokenizer ``name`` decoded from its first ``g`` residual groups, without its probe.

    Returns the point and the inputs of its probe on those groups (None: not probed at this g).
    """
    tok = data.tokenizers[name]
    c = tok.config
    point: dict[str, Any] = {"setting": f"groups={g}", "groups": g,
                             "bits_per_timestep": g * math.log2(c.codebook_size) / c.chunk_size,
                             "tokens_per_chunk": float(g), "vocab_size": int(tok.vocab_size)}  # fmt: skip
    if heldout:
        if f"prefix_l1/{name}" not in data.cache:
            data.cache[f"prefix_l1/{name}"] = prefix_l1(tok, heldout)
        point["l1"] = data.cache[f"prefix_l1/{name}"][g - 1]
    else:
        point["l1"] = None
    wanted = options.vq_prefix_probe
    if options.sweep_probe and (wanted is None or g in wanted):
        return point, prefix_inputs(data.token_inputs(name, options.probe.max_chunks), g)
    return point, None


def plot_rate_distortion(series: dict[str, list[dict]], continuous_mi: float | None, h_y: float | None,
                         path: Path) -> str:  # fmt: skip
    """Held-out L1 and verb MI vs bits per timestep; a line per refitted family, a marker per given tokenizer."""
    plt = _pyplot()
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, pts in series.items():
        pts = [p for p in pts if "bits_per_timestep" in p]
        if not pts:
            continue
        x = [p["bits_per_timestep"] for p in pts]
        style = (
            {"marker": "o", "linestyle": "-"}
            if len(pts) > 1
            else {"marker": "s", "linestyle": "none", "markersize": 8}
        )
        if all(p["l1"] is not None for p in pts):
            (line,) = ax1.plot(x, [p["l1"] for p in pts], label=name, **style)
            _mark_given(ax1, pts, [p["l1"] for p in pts], line.get_color())
        with_mi = [p for p in pts if "mi_bits" in p]  # a residual-VQ line may probe only some prefixes
        if with_mi:
            bars = ax2.errorbar([p["bits_per_timestep"] for p in with_mi], [p["mi_bits"] for p in with_mi],
                                yerr=[p["mi_bits_se"] for p in with_mi], label=name, capsize=3,
                                **style)  # fmt: skip
            _mark_given(ax2, with_mi, [p["mi_bits"] for p in with_mi], bars.lines[0].get_color())
    ax1.axhline(0.0, color="k", linestyle="--", linewidth=1, label="continuous (L1 = 0)")
    if continuous_mi is not None:
        ax2.axhline(continuous_mi, color="k", linestyle="--", linewidth=1, label="continuous actions")
    if h_y is not None:
        ax2.axhline(h_y, color="grey", linestyle=":", linewidth=1, label="H(verb)")
    for ax, ylab in ((ax1, "held-out L1 (normalized units)"), (ax2, "verb MI = H(Y) - CE (bits)")):
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("bits per timestep")
        ax.set_ylabel(ylab)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle("Rate-distortion sweep", fontsize=10)
    return _save(fig, path)


def _mark_given(ax, pts: list[dict], y: list[float], color) -> None:
    """A square on the given tokenizer's own (all-groups) point of a residual-group prefix line."""
    if len(pts) > 1:
        for p, v in zip(pts, y, strict=True):
            if p["setting"] == "given":
                ax.plot(
                    [p["bits_per_timestep"]], [v], marker="s", markersize=8, color=color, linestyle="none"
                )


def section_rate_distortion(data: ReportData, options: ReportOptions, figures: Path) -> dict[str, Any]:
    """Held-out L1 and verb MI vs bits per timestep: Bin and FAST refitted at several rates, the given tokenizers.

    A given residual-VQ tokenizer is a series through its group prefixes g = 1..G-1 (:func:`_prefix_point`)
    ending at its own point (g = G).
    """
    from lerobot_salt.tokenizers import BinConfig, FastConfig
    from lerobot_salt.tokenizers.training import fit_tokenizer

    heldout = data.heldout_episodes() if data.heldout_indices else []
    base = _sweep_base(data)
    train = data.train_episodes()
    stats = compute_action_stats(
        np.concatenate([ep.actions for ep in train]), gripper_dims=tuple(base["gripper_dims"])
    )
    jobs = [("bin (refit)", f"bins={b}", lambda b=b: BinConfig(n_bins=b, **base)) for b in options.bin_bins]
    jobs += [
        ("fast (refit)", f"scale={s:g}", lambda s=s: FastConfig(scale=s, **base)) for s in options.fast_scales
    ]
    for name, tok in data.tokenizers.items():
        if tok.prefix_groups:  # residual-group prefixes 1..G-1, then the tokenizer itself (G)
            jobs += [(name, f"groups={g}", g) for g in range(1, tok.prefix_groups)]
        jobs.append((name, "given", None))
    # Each unfinished point is computed without its probe first; then every probe of the sweep (and the
    # continuous reference) runs as one batch of data.probes (side by side, each distinct probe once per
    # report); each point is saved to parts/ as soon as its probe is in, as the probe results are.
    cfg = options.probe
    points: list[dict[str, Any] | None] = []
    pending: list[tuple[int, str, ProbeInputs, str]] = []  # (index into points, part key, inputs, mode)
    for family, setting, make in tqdm(jobs, desc="rate-distortion points", unit="point"):
        if isinstance(make, int):
            key = f"prefix_{family}_g{make}"
        else:
            key = f"{family.split()[0]}_{setting.replace('=', '')}" if make is not None else f"given_{family}"
        done = data.load_part(key)
        if done is not None:
            points.append(done)
            continue
        inputs, mode = None, "tokens"
        if isinstance(make, int):
            point, inputs = _prefix_point(data, options, family, make, heldout)
            mode = f"tokens, groups 1..{make}"
        elif make is None:
            tok = data.tokenizers[family]
            point, inputs = _rate_point(data, options, tok, heldout, name=family)
            point = {"setting": setting, **point}
            if tok.prefix_groups:
                point["groups"] = tok.prefix_groups
        else:
            tok = make().build(stats)
            try:
                fit_tokenizer(tok, train)
            except ValueError as err:  # e.g. a FAST scale whose alphabet does not fit the vocabulary
                point = {"setting": setting, "skipped": str(err)}
            else:
                point, inputs = _rate_point(data, options, tok, heldout)
                point = {"setting": setting, **point}
        if inputs is None:
            points.append(data.save_part(key, point))
        else:
            points.append(point)
            pending.append((len(points) - 1, key, inputs, mode))
    cont = data.load_part("continuous") if options.sweep_probe else None
    probe_jobs = [ProbeJob(inputs, cfg, mode) for _, _, inputs, mode in pending]
    if options.sweep_probe and cont is None:  # the summary's continuous reference (the same probe)
        probe_jobs.append(ProbeJob(data.continuous_inputs(cfg.max_chunks), cfg, "continuous"))
    results = data.probes(probe_jobs, desc="rate-distortion probes")
    for (i, key, _, _), res in zip(pending, results, strict=False):
        points[i] = data.save_part(key, _add_probe(points[i], res))
    if options.sweep_probe and cont is None:
        res = results[-1]
        cont = data.save_part("continuous", {"mi_bits": res.mutual_information_bits,
                                             "mi_bits_se": res.mutual_information_bits_se,
                                             "label_entropy_bits": res.label_entropy_bits})  # fmt: skip
    series: dict[str, list[dict]] = {}
    for (family, _, _), point in zip(jobs, points, strict=True):
        series.setdefault(family, []).append(point)
    continuous_mi = h_y = None
    if cont is not None:
        continuous_mi, h_y = cont["mi_bits"], cont["label_entropy_bits"]
    fig = plot_rate_distortion(series, continuous_mi, h_y, figures / "rate_distortion.png")
    md = [
        f"Held-out L1 over the {len(heldout)} held-out-split episodes (normalized units); verb MI = H(Y) - CE of "
        f"the `{options.probe.preset}` probe over the {len(data.episodes)} labelled episodes (mean ± SE over "
        f"folds). Bin and FAST are refitted on the {len(train)} train-split episodes at each rate; each given "
        "tokenizer is one point at its own rate. A residual-VQ tokenizer (VQ-VAE, SALT) is also a line through "
        "its residual-group prefixes `groups=g`, g = 1..G-1 (`VQVAETokenizer.decode_prefix`: the decoder on "
        "the sum of the first g codes, g log2(K) / T bits per timestep; the probe reads the first g tokens of "
        "each chunk); its own point (square) is g = G. "
        + (
            f"Prefix MI only at g in `--vq_prefix_probe` = {options.vq_prefix_probe} (`-` elsewhere)."
            if options.sweep_probe and options.vq_prefix_probe is not None
            else ""
        ),
        "",
        "| family | setting | bits / timestep | tokens / chunk | held-out L1 | verb MI (bits) |",
        "|---|---|---|---|---|---|",
    ]
    for family, pts in series.items():
        for p in pts:
            if "skipped" in p:
                md.append(f"| {family} | {p['setting']} | - | - | - | skipped: {p['skipped']} |")
                continue
            l1 = "-" if p["l1"] is None else f"{p['l1']:.4f}"
            mi = _pm(p["mi_bits"], p["mi_bits_se"]) if "mi_bits" in p else "-"
            md.append(f"| {family} | {p['setting']} | {p['bits_per_timestep']:.2f} | {p['tokens_per_chunk']:.2f} | "
                      f"{l1} | {mi} |")  # fmt: skip
    if continuous_mi is not None:
        md.append(
            f"| continuous (raw actions) | - | - | - | 0 | {_pm(cont['mi_bits'], cont['mi_bits_se'])} |"
        )
    md += ["", "![rate-distortion](figures/rate_distortion.png)"]
    return {"markdown": "\n".join(md), "figures": [fig], "series": series,
            "continuous_mi_bits": continuous_mi, "label_entropy_bits": h_y}  # fmt: skip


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


# ================================================================================================ signatures
def plot_signatures(d: np.ndarray, classes: list[str], path: Path) -> str:
    """The verb x feature grid of Cohen's d (clipped to +-3), features grouped by family."""
    from lerobot_salt.analysis.report_signatures import FEATURE_NAMES, FEATURES

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(2 + 0.26 * len(FEATURE_NAMES), 1.6 + 0.3 * len(classes)))
    im = ax.imshow(np.clip(np.nan_to_num(d), -3, 3), cmap="RdBu_r", vmin=-3, vmax=3, aspect="auto")
    ax.set_xticks(range(len(FEATURE_NAMES)), FEATURE_NAMES, rotation=70, ha="right", fontsize=7)
    ax.set_yticks(range(len(classes)), classes, fontsize=7)
    families = [f for f, _ in FEATURES]
    starts = [i for i, f in enumerate(families) if i == 0 or f != families[i - 1]] + [len(families)]
    for lo, hi in zip(starts[:-1], starts[1:], strict=True):  # the families: separators and names on top
        if lo:
            ax.axvline(lo - 0.5, color="black", linewidth=0.8)
        ax.text((lo + hi - 1) / 2, -0.6, families[lo], ha="center", va="bottom", fontsize=7)
    fig.colorbar(im, ax=ax, shrink=0.8, label="Cohen's d (verb vs rest)")
    ax.set_title("Motion signatures", fontsize=10, pad=14)
    return _save(fig, path)


def section_signatures(data: ReportData, options: ReportOptions, figures: Path) -> dict[str, Any]:
    """One-vs-rest Cohen's d per (verb, feature); each verb's top 3; the same on each tokenizer's reconstruction."""
    from scipy.stats import pearsonr

    from lerobot_salt.analysis.report_signatures import (
        FAMILIES,
        FEATURE_NAMES,
        cohens_d_one_vs_rest,
        episode_reconstructions,
        feature_matrix,
        top_features,
    )

    d_dim = int(data.episodes[0].actions.shape[1])
    if d_dim != 7:
        raise SectionSkippedError(
            f"the motion features read BridgeV2's 7-D actions (xyz, roll/pitch/yaw deltas, gripper); this "
            f"dataset's actions have dimension {d_dim}"
        )
    y = len(data.classes)
    ids = [ep.index for ep in data.episodes]
    d = cohens_d_one_vs_rest(
        feature_matrix([ep.actions for ep in data.episodes], episode_ids=ids), data.labels, y
    )
    top = top_features(d)
    recon = {}
    for name, tok in tqdm(data.tokenizers.items(), desc="signatures of reconstructions", unit="tok"):
        rec = episode_reconstructions(tok, data.episodes)
        dr = cohens_d_one_vs_rest(feature_matrix(rec, episode_ids=ids), data.labels, y)
        ok = np.isfinite(d) & np.isfinite(dr)
        r = float(pearsonr(d[ok], dr[ok]).statistic) if ok.sum() > 2 else None
        kept = [len(set(t) & set(tr)) for t, tr in zip(top, top_features(dr), strict=True)]
        recon[name] = {"cohens_d": np.where(np.isfinite(dr), dr, None).tolist(), "pearson_r": r,
                       "mean_abs_diff": float(np.abs(d[ok] - dr[ok]).mean()) if ok.any() else None,
                       "top3_kept": kept}  # fmt: skip
    fig = plot_signatures(d, data.classes, figures / "signatures.png")
    md = [
        f"{len(FEATURE_NAMES)} interpretable trajectory features in {len(FAMILIES)} families ({', '.join(FAMILIES)}; "
        "`lerobot_salt.analysis.report_signatures`, this project's set after the paper's appendix) of each "
        "episode's raw actions; Cohen's d of each verb's episodes against all others (pooled SD). Each verb's "
        "three features of largest |d|:",
        "",
        "| verb | episodes | 1st | 2nd | 3rd |",
        "|---|---|---|---|---|",
    ]
    counts = np.bincount(data.labels, minlength=y)
    for c, cls in enumerate(data.classes):
        cells = [f"{FEATURE_NAMES[i]} ({d[c, i]:+.2f})" for i in top[c]] + ["-"] * (3 - len(top[c]))
        md.append(f"| {cls} | {counts[c]} | " + " | ".join(cells) + " |")
    md += ["", "![motion signatures](figures/signatures.png)"]
    if recon:
        md += ["", "The same on each tokenizer's reconstructions (encode -> decode of every chunk): Pearson r and "
               "mean |difference| of the d grids, and how many of each verb's top 3 stay in its top 3.", "",
               "| tokenizer | r | mean abs diff of d | top-3 kept (mean of 3) |", "|---|---|---|---|"]  # fmt: skip
        for name, rr in recon.items():
            r = "-" if rr["pearson_r"] is None else f"{rr['pearson_r']:.3f}"
            diff = "-" if rr["mean_abs_diff"] is None else f"{rr['mean_abs_diff']:.3f}"
            md.append(f"| {name} | {r} | {diff} | {np.mean(rr['top3_kept']):.2f} |")
    return {
        "markdown": "\n".join(md), "figures": [fig], "features": list(FEATURE_NAMES),
        "cohens_d": np.where(np.isfinite(d), d, None).tolist(),
        "top3": {cls: [FEATURE_NAMES[i] for i in top[c]] for c, cls in enumerate(data.classes)},
        "reconstructions": recon,
    }  # fmt: skip
