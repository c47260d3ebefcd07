r"""Where ``lerobot-salt-report``'s time goes: every probe it trains, every section, CPU and wall (issue 12).

Runs ``lerobot-salt-report`` in this process with the given arguments (everything after ``--``) and records:

- per section: wall and CPU seconds (this process + finished child processes: the probe workers);
- per ``run_probe`` call made in this process (``--probe_workers=1``; a worker's probes are counted only in its
  section's CPU): the mode, the rows, the padded width S and the mean real length, CPU and wall seconds, the
  optimizer steps, the rows trained (summed over the steps: the row-epochs) and CPU milliseconds per row-epoch
  (the probe's evaluation passes included), and a sha256 of its inputs and settings
  (``report.probe_key`` when the code has it): calls with one key are one computation done twice;
- the whole run: wall, CPU (process + children), the load average (``os.getloadavg``) before, after and its
  range sampled every 5 s.

It works on a checkout without the report's probe cache too (``PYTHONPATH=<old checkout>``), so that a
before/after pair runs the same benchmark::

    PYTHONPATH=/tmp/old python benchmarks/bench_report.py --label=before --out=outputs/bench_report/before -- \
        --dataset.repo_id=local/syn400 --dataset.root=outputs/syn400 --tokenizers='[...]' \
        --output_dir=outputs/bench_report/before/report --probe.max_epochs=1
    python benchmarks/bench_report.py --label=after --out=outputs/bench_report/after -- ... --probe_workers=1

writes ``<out>/results.json`` (the report's own output goes to its ``--output_dir``) and prints a table.
``--compare=<other results.json>`` also checks that the two reports' numbers (report.json's sections) are
equal, and lists the paths that differ. ``--project=<results.json> --episodes=5000 --epochs=7,20,40`` projects
the probes' CPU time of the same report on more episodes from the measured CPU per row-epoch of each distinct
probe (a projection, not a measurement: the number of epochs early stopping runs is not known in advance).
"""

import argparse
import hashlib
import json
import os
import resource
import sys
import threading
import time
from pathlib import Path

import numpy as np


def _cpu() -> tuple[float, float]:
    """(this process, its finished children) user + system CPU seconds."""
    me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, ch.ru_utime + ch.ru_stime


class LoadSampler(threading.Thread):
    """The 1-min load average every ``period`` seconds, in the background."""

    def __init__(self, period: float = 5.0):
        super().__init__(daemon=True)
        self.period, self.samples, self._halt = period, [os.getloadavg()[0]], threading.Event()

    def run(self) -> None:
        while not self._halt.wait(self.period):
            self.samples.append(os.getloadavg()[0])

    def stop(self) -> list[float]:
        self._halt.set()
        self.join()
        self.samples.append(os.getloadavg()[0])
        return self.samples


def _key(inputs, labels, classes, cfg) -> str:
    """report.probe_key where the code has it, else a sha256 of the same things."""
    try:
        from lerobot_salt.analysis.report import probe_key

        return probe_key(inputs, labels, classes, cfg)
    except ImportError:
        from dataclasses import asdict

        h = hashlib.sha256()
        for t in inputs:
            h.update(b"-" if t is None else t.contiguous().numpy().tobytes() + str(tuple(t.shape)).encode())
        h.update(np.asarray(labels, dtype=np.int64).tobytes())
        h.update(json.dumps([list(classes), asdict(cfg)], sort_keys=True).encode())
        return h.hexdigest()


def instrument(records: list[dict], sections: dict[str, dict]) -> None:
    """Wrap probes.run_probe (and the names the report modules imported it as) and each section function."""
    import importlib

    from lerobot_salt.analysis import probes
    from lerobot_salt.analysis import report as report_mod

    orig_run, orig_step = probes.run_probe, probes.accumulated_step
    counter = {"steps": 0, "rows": 0}

    def counted_step(model, opt, sched, parts, grad_clip):
        counter["steps"] += 1
        counter["rows"] += sum(len(y) for _, y in parts)
        return orig_step(model, opt, sched, parts, grad_clip)

    def timed_run(inputs, labels, classes, cfg=None, mode="", progress=None):
        cfg = cfg or probes.ProbeConfig()
        counter["steps"] = counter["rows"] = 0
        lengths = inputs.mask.sum(1).float()
        c0, w0 = time.process_time(), time.perf_counter()
        res = orig_run(inputs, labels, classes, cfg, mode=mode, progress=False)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        records.append({
            "mode": mode, "rows": int(inputs.mask.shape[0]), "width": int(inputs.mask.shape[1]),
            "mean_length": float(lengths.mean()), "cpu_s": cpu, "wall_s": wall, "steps": counter["steps"],
            "row_epochs": counter["rows"], "ms_per_row_epoch": 1000 * cpu / max(counter["rows"], 1),
            "key": _key(inputs, labels, classes, cfg), "mi_bits": res.mutual_information_bits,
        })  # fmt: skip
        return res

    probes.run_probe, probes.accumulated_step = timed_run, counted_step
    for name in ("report_sections", "report_e_in", "report_motion_goal"):
        mod = importlib.import_module(f"lerobot_salt.analysis.{name}")
        if hasattr(mod, "run_probe"):
            mod.run_probe = timed_run
    orig_functions = report_mod.section_functions

    def timed_functions():
        out = {}
        for name, fn in orig_functions().items():

            def timed(data, options, figures, fn=fn, name=name):
                n0, w0 = len(records), time.perf_counter()
                (s0, k0) = _cpu()
                try:
                    return fn(data, options, figures)
                finally:
                    s1, k1 = _cpu()
                    sections[name] = {"wall_s": time.perf_counter() - w0, "cpu_s": s1 - s0,
                                      "children_cpu_s": k1 - k0, "probes_here": len(records) - n0}  # fmt: skip

            out[name] = timed
        return out

    report_mod.section_functions = timed_functions


def _flatten(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _flatten(v, f"{path}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _flatten(v, f"{path}[{i}]")
    else:
        yield path, x


def compare(a: dict, b: dict) -> list[str]:
    """Paths of report.json's sections whose values differ (figures and fingerprints ignored)."""
    fa, fb = dict(_flatten(a["sections"])), dict(_flatten(b["sections"]))
    return sorted(p for p in set(fa) | set(fb) if fa.get(p) != fb.get(p))


def table(res: dict) -> str:
    lines = [f"**{res['label']}**: wall {res['wall_s']:.0f} s, CPU {res['cpu_s']:.0f} s (process "
             f"{res['process_cpu_s']:.0f} + children {res['children_cpu_s']:.0f}), load {res['load_min']:.1f}-"
             f"{res['load_max']:.1f}; {len(res['probes'])} probes trained here, {res['distinct_probes']} distinct",
             "", "| section | wall s | CPU s | children CPU s | probes here |", "|---|---:|---:|---:|---:|"]  # fmt: skip
    for name, s in res["sections"].items():
        lines.append(f"| {name} | {s['wall_s']:.0f} | {s['cpu_s']:.1f} | {s['children_cpu_s']:.1f} | "
                     f"{s['probes_here']} |")  # fmt: skip
    lines += ["", "| probe | rows | S | mean length | row-epochs | CPU s | ms / row-epoch | key |",
              "|---|---:|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for r in res["probes"]:
        lines.append(f"| {r['mode']} | {r['rows']} | {r['width']} | {r['mean_length']:.0f} | {r['row_epochs']} | "
                     f"{r['cpu_s']:.1f} | {r['ms_per_row_epoch']:.2f} | {r['key'][:8]} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def fit_rows(episodes: int, folds: int = 5, stop_fraction: float = 0.1) -> int:
    """Rows one epoch of a probe trains over its folds (each fold: its training side less the early-stop set)."""
    train = episodes - episodes // folds  # StratifiedKFold: about (k - 1) / k of the episodes
    return folds * (train - round(stop_fraction * train))


def project(res: dict, episodes: int, epochs: list[int], workers: int) -> str:
    """Probe CPU of the same report at ``episodes`` episodes, from the measured CPU per row-epoch of each
    distinct probe (the rows scale, the per-row cost is kept: the padded width is the longest episode's)."""
    distinct = {}
    for r in res["probes"]:
        distinct.setdefault(r["key"], r)
    rows = fit_rows(episodes)
    per_epoch = sum(r["ms_per_row_epoch"] for r in distinct.values()) * rows / 1000  # CPU s, every probe
    lines = [f"{len(distinct)} distinct probes; at {episodes} episodes each epoch of each trains {rows} rows: "
             f"{per_epoch:.0f} CPU s per epoch of all of them", "",
             "| epochs per fold | probe CPU h | wall h on " + f"{workers} cores (CPU / {workers}) |", "|---:|---:|---:|"]  # fmt: skip
    for e in epochs:
        lines.append(f"| {e} | {per_epoch * e / 3600:.1f} | {per_epoch * e / 3600 / workers:.1f} |")
    by_mode: dict[str, float] = {}
    for r in distinct.values():
        m = r["mode"].split(",")[0] if r["width"] < 400 else f"{r['mode']} (S >= 400)"
        by_mode[m] = by_mode.get(m, 0.0) + r["ms_per_row_epoch"] * rows / 1000
    lines += ["", "| probes | CPU s per epoch |", "|---|---:|"]
    lines += [f"| {m} | {v:.0f} |" for m, v in sorted(by_mode.items(), key=lambda kv: -kv[1])]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--label")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--compare", type=Path, default=None, help="another run's results.json")
    ap.add_argument("--project", type=Path, default=None, help="a results.json to project (no report is run)")
    ap.add_argument("--episodes", type=int, default=5000)
    ap.add_argument("--epochs", default="7,20,40", help="epochs per fold to project (the fast preset: 7..40)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("report_args", nargs=argparse.REMAINDER, help="-- then lerobot-salt-report's arguments")
    args = ap.parse_args()
    if args.project is not None:
        res = json.loads(args.project.read_text())
        print(project(res, args.episodes, [int(e) for e in args.epochs.split(",")], args.workers))
        return
    if args.label is None or args.out is None:
        raise SystemExit("error: --label and --out are required to run a report")
    report_args = args.report_args[1:] if args.report_args[:1] == ["--"] else args.report_args
    out_dir = next((a.split("=", 1)[1] for a in report_args if a.startswith("--output_dir=")), None)
    if out_dir is None:
        raise SystemExit("error: pass the report's --output_dir=... after --")
    from lerobot.utils.utils import init_logging

    from lerobot_salt.scripts.report import report

    init_logging()
    records, sections = [], {}
    instrument(records, sections)
    sys.argv = ["lerobot-salt-report", *report_args]
    sampler = LoadSampler()
    load0 = os.getloadavg()
    sampler.start()
    (s0, k0), w0 = _cpu(), time.perf_counter()
    payload = report()
    (s1, k1), wall = _cpu(), time.perf_counter() - w0
    samples = sampler.stop()
    res = {
        "label": args.label, "report_args": report_args, "wall_s": wall, "cpu_s": s1 - s0 + k1 - k0,
        "process_cpu_s": s1 - s0, "children_cpu_s": k1 - k0, "load_before": list(load0),
        "load_after": list(os.getloadavg()), "load_min": min(samples), "load_max": max(samples),
        "sections": sections, "probes": records, "distinct_probes": len({r["key"] for r in records}),
        "report": {"sections": payload["sections"]},
    }  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    from lerobot_salt.atomic import atomic_write_json

    atomic_write_json(args.out / "results.json", res)
    print(table(res))
    if args.compare is not None:
        other = json.loads(args.compare.read_text())
        diff = compare(other["report"], res["report"])
        print(
            f"numbers vs {args.compare}: " + ("identical" if not diff else f"{len(diff)} differ: {diff[:20]}")
        )


if __name__ == "__main__":
    main()
