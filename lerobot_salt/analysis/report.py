"""``lerobot-salt-report``: the SALT paper's diagnostics of a labelled dataset and its tokenizers, as one report.

:func:`run_report` loads the verb-labelled episodes and the tokenizers once (:func:`prepare`), runs each chosen
section (:data:`SECTIONS`), and writes into ``output_dir``::

    report.md          the report: summary table first, then each section with its figures
    report.json        every section's numbers (``sections.<name>``), the dataset, the tokenizers
    figures/*.png      the figures report.md links
    sections/<name>.json   one finished section each: the resume points
    sections/parts/<name>/ the finished parts of a section (e.g. one sweep point), reused after an interruption

Resumable: a section whose ``sections/<name>.json`` exists with the same inputs (dataset episodes, tokenizer
files, section options: the ``fingerprint``) is not run again; report.md and report.json are rebuilt from the
section files on every run.

Probes: every section asks :meth:`ReportData.probes` for its verb probes, which runs each distinct probe once
per report: a probe is keyed by a sha256 of everything ``run_probe`` reads (the input tensors, the labels, the
class names, the probe settings; the torch version and thread count), so the summary's token-id probe of a
tokenizer and the rate sweep's point of that tokenizer, or the summary's continuous reference and the sweep's,
are one computation. Each result is also saved as ``sections/probes/<key>.json``, so a resumed or extended
report reuses it. The probes one call asks for run side by side in ``probe_workers`` processes (auto: the free
cores of :func:`lerobot_salt.threads.free_cores` over the torch threads per process), started once per report
(:func:`probe_pool`: forked when torch runs on one thread), each at the report's torch thread count; a probe's
numbers do not depend on the process that trains it (every fold model seeds itself). A section that cannot run on the given inputs is recorded as skipped, with the
reason, and the other sections go on; a skip is not saved as finished, so a rerun tries that section again.

Bad input: no ``meta/verb_labels.json`` (the error says to run ``lerobot-salt-label-verbs``); classes with fewer
than ``min_class_episodes`` episodes are dropped and listed in the report; a tokenizer whose action dimension
differs from the dataset's, or whose chunk size differs from the first tokenizer's, is named in the error.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from lerobot_salt.analysis import probes as probe_lib
from lerobot_salt.analysis.probes import (
    ProbeConfig,
    ProbeInputs,
    ProbeResult,
    continuous_inputs,
    load_labeled_episodes,
    token_inputs,
)
from lerobot_salt.atomic import atomic_write_json, atomic_write_text
from lerobot_salt.data.reading import Episode, episode_instructions, load_episodes, split_episodes
from lerobot_salt.tokenizers.base import ActionTokenizer, file_sha256

logger = logging.getLogger(__name__)

# Report sections in the order report.md shows them (the summary table, paper Table 3 shape, comes first).
SECTION_ORDER = ("summary", "motion_goal", "rate_distortion", "cooccurrence", "signatures", "e_in")
SECTION_TITLES = {
    "summary": "Summary",
    "motion_goal": "Motion vs goal",
    "rate_distortion": "Rate-distortion sweep",
    "cooccurrence": "Code-verb co-occurrence",
    "signatures": "Motion signatures",
    "e_in": "E_in probe",
}
# The module of each section's ``section_<name>`` function (lerobot_salt.analysis.<module>).
SECTION_MODULES = {"motion_goal": "report_motion_goal", "e_in": "report_e_in"}
# Bump when a section's output format changes: an older section file is then recomputed.
FORMAT_VERSION = 1


class SectionSkippedError(Exception):
    """Raised by a section that cannot run on these inputs; its message is the reason shown in the report."""


@dataclass
class ReportOptions:
    """What the report runs and how (the library form of ``lerobot-salt-report``'s options)."""

    # Sections to run, in any order (SECTION_ORDER lists them).
    sections: list[str] = field(default_factory=lambda: list(SECTION_ORDER))
    # Classes with fewer episodes than this are dropped (and listed); at least the probes' fold count.
    min_class_episodes: int = 5
    # The probe of the summary table (fast preset by default; --probe.preset=paper for the paper's probe).
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    # Rate-distortion sweep: Bin bins per dim and FAST scales, each refitted on the train split.
    bin_bins: list[int] = field(default_factory=lambda: [4, 16, 64, 256])
    fast_scales: list[float] = field(default_factory=lambda: [2.0, 10.0, 50.0])
    # Rate-distortion sweep: probe the verb MI at every rate (the slow part; false: L1 only).
    sweep_probe: bool = True
    # Rate-distortion sweep: the residual-group prefixes g of each given residual-VQ tokenizer (VQ-VAE, SALT)
    # whose verb MI is probed (null: every g < G; []: none). Held-out L1 is computed at every g = 1..G (cheap);
    # g >= a tokenizer's G is ignored for it (g = G is its own point).
    vq_prefix_probe: list[int] | None = None
    # Motion vs goal: the frozen vision model of the goal probe (hub id or local directory; any transformers
    # vision model with an image processor), the camera it reads (null: observation.images.image_0 if the
    # dataset has it, else its first camera) and the frames per forward pass.
    goal_model: str = "facebook/dinov2-small"
    goal_image_key: str | None = None
    goal_batch_size: int = 32
    # E_in probe: a saved salt_minivla policy (its pretrained_model directory); null skips the section.
    policy: str | None = None
    # E_in probe: principal components of the action rows the probe reads (0: all of the LM's dimensions).
    e_in_components: int = 64
    # Processes that train the probes one section asks for side by side (null or 0: auto, the free cores of
    # lerobot_salt.threads.free_cores divided by the torch threads per process). No number depends on it.
    probe_workers: int | None = None

    def __post_init__(self) -> None:
        unknown = [s for s in self.sections if s not in SECTION_ORDER]
        if unknown:
            raise ValueError(f"unknown report sections {unknown}; choose from {list(SECTION_ORDER)}")
        if self.probe_workers is not None and self.probe_workers < 0:
            raise ValueError(f"--probe_workers must be >= 0 (0 or null: auto), got {self.probe_workers}")
        if self.e_in_components < 0 or self.goal_batch_size < 1:
            raise ValueError(
                f"--e_in_components must be >= 0 (0: all dimensions) and --goal_batch_size >= 1; got "
                f"{self.e_in_components} and {self.goal_batch_size}"
            )
        if self.vq_prefix_probe is not None and any(g < 1 for g in self.vq_prefix_probe):
            raise ValueError(
                f"--vq_prefix_probe lists residual-group counts (>= 1), got {self.vq_prefix_probe}"
            )
        if self.min_class_episodes < self.probe.num_folds:
            raise ValueError(
                f"min_class_episodes={self.min_class_episodes} must be >= the probe's num_folds="
                f"{self.probe.num_folds} (every fold needs an episode of every class)"
            )


@dataclass
class ReportData:
    """Everything the sections read: labelled episodes, the held-out split, the tokenizers."""

    repo_id: str
    root: str
    action_key: str
    episodes: list[Episode]
    labels: np.ndarray  # (E,) class index per episode
    classes: list[str]
    dropped_classes: dict[str, int]  # class -> episodes, dropped for having < min_class_episodes
    train_indices: list[int]  # dataset episode indices of the tokenizer-training split's sides
    heldout_indices: list[int]
    tokenizers: dict[str, ActionTokenizer]
    tokenizer_sources: dict[str, str]
    fingerprint: dict[str, Any]
    cache: dict[str, Any] = field(default_factory=dict)
    # Where a running section keeps its finished parts (sections/parts/<section>/), and their fingerprint.
    parts_dir: Path | None = None
    parts_fingerprint: dict[str, Any] = field(default_factory=dict)
    # Where finished probes are saved (sections/probes/; None: kept in memory only), the ones of this run by
    # key, and the processes that train them (1: in this process).
    probe_dir: Path | None = None
    probe_results: dict[str, ProbeResult] = field(default_factory=dict)
    probe_workers: int = 1
    # The worker processes (started by the first call that needs them, kept for the report: close_pool).
    pool: Any = None

    def load_part(self, name: str) -> dict[str, Any] | None:
        """The part ``name`` saved by an earlier run of the running section with the same inputs, else None."""
        if self.parts_dir is None:
            return None
        done = _load_done(self.parts_dir / f"{name}.json", self.parts_fingerprint)
        return None if done is None else done["part"]

    def save_part(self, name: str, part: dict[str, Any]) -> dict[str, Any]:
        """Save a finished part of the running section (a no-op outside a section); returns ``part``."""
        if self.parts_dir is not None:
            atomic_write_json(
                self.parts_dir / f"{name}.json", {"fingerprint": self.parts_fingerprint, "part": part}
            )
        return part

    def cached_part(self, name: str, compute: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        """``compute()``, or its JSON saved by an earlier run of the same section with the same inputs."""
        done = self.load_part(name)
        return done if done is not None else self.save_part(name, compute())

    def token_inputs(self, name: str, max_chunks: int) -> ProbeInputs:
        """The token-id probe inputs of given tokenizer ``name`` on the labelled episodes, encoded once."""
        key = f"token_inputs/{name}/{max_chunks}"
        if key not in self.cache:
            self.cache[key] = token_inputs(self.tokenizers[name], self.episodes, max_chunks)
        return self.cache[key]

    def continuous_inputs(self, max_chunks: int) -> ProbeInputs:
        """The continuous reference's inputs (``probe_continuous``'s: the labelled episodes' statistics)."""
        key = f"continuous_inputs/{max_chunks}"
        if key not in self.cache:
            from lerobot_salt.tokenizers.normalization import compute_action_stats

            stats = compute_action_stats(np.concatenate([ep.actions for ep in self.episodes]))
            self.cache[key] = continuous_inputs(self.episodes, stats, max_steps=max_chunks * 8)
        return self.cache[key]

    def probes(self, jobs: Sequence[ProbeJob], desc: str = "probes") -> list[ProbeResult]:
        """``run_probe`` of each job on the labelled episodes, each distinct probe computed once per report.

        A job whose key (:func:`probe_key`) was computed earlier in this report, or saved in ``probe_dir`` by an
        earlier run, is not trained again; the rest run in ``probe_workers`` processes. Each result is
        ``run_probe``'s, with the job's ``mode``.
        """
        keys = [probe_key(j.inputs, self.labels, self.classes, j.cfg) for j in jobs]
        todo: dict[str, ProbeJob] = {}
        for key, job in zip(keys, jobs, strict=True):
            if key in self.probe_results or key in todo:
                continue
            saved = self._load_probe(key)
            if saved is not None:
                self.probe_results[key] = saved
            else:
                todo[key] = job
        if len(todo) > 1 and self.probe_workers > 1 and self.pool is None:
            self.pool = probe_pool(self.probe_workers)
        pool = self.pool if len(todo) > 1 else None
        for key, res in run_probe_jobs(todo, self.labels, self.classes, pool, desc):
            self.probe_results[key] = res
            if self.probe_dir is not None:
                atomic_write_json(self.probe_dir / f"{key}.json", {"key": key, "result": res.to_dict()})
        return [
            dataclasses.replace(self.probe_results[k], mode=j.mode) for k, j in zip(keys, jobs, strict=True)
        ]

    def close_pool(self) -> None:
        """Stop the probe worker processes (if any were started)."""
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None

    def _load_probe(self, key: str) -> ProbeResult | None:
        if self.probe_dir is None:
            return None
        path = self.probe_dir / f"{key}.json"
        try:
            saved = json.loads(path.read_text()) if path.is_file() else None
        except json.JSONDecodeError:
            return None
        return ProbeResult(**saved["result"]) if saved and saved.get("key") == key else None

    def heldout_episodes(self) -> list[Episode]:
        """The held-out side of the by-episode split (labelled or not), read once."""
        if "heldout" not in self.cache:
            self.cache["heldout"] = load_episodes(
                self.repo_id, self.root, self.action_key, episodes=self.heldout_indices
            )
        return self.cache["heldout"]

    def train_episodes(self) -> list[Episode]:
        """The training side of the by-episode split, read once."""
        if "train" not in self.cache:
            self.cache["train"] = load_episodes(
                self.repo_id, self.root, self.action_key, episodes=self.train_indices
            )
        return self.cache["train"]


# ------------------------------------------------------------------------------------------------ probes
class ProbeJob(NamedTuple):
    """One verb probe a section asks for: ``run_probe(inputs, labels, classes, cfg, mode)``."""

    inputs: ProbeInputs
    cfg: ProbeConfig
    mode: str


def probe_key(inputs: ProbeInputs, labels: np.ndarray, classes: Sequence[str], cfg: ProbeConfig) -> str:
    """sha256 of everything ``run_probe`` reads: equal keys, equal results (bit for bit, one torch install).

    The input tensors (dtype, shape, bytes: the padded width sets the probe's position table), the labels, the
    class names, every probe setting, and the torch version and thread count (float rounding may depend on them).
    """
    h = hashlib.sha256()
    for name, t in zip(ProbeInputs._fields, inputs, strict=True):
        h.update(name.encode())
        if t is None:
            h.update(b"-")
            continue
        t = t.detach().cpu().contiguous()
        h.update(f"{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    h.update(np.ascontiguousarray(labels, dtype=np.int64).tobytes())
    meta = {"classes": list(classes), "probe": asdict(cfg), "torch": torch.__version__,
            "threads": torch.get_num_threads()}  # fmt: skip
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()


def _probe_worker(job: ProbeJob, labels: np.ndarray, classes: list[str]) -> ProbeResult:
    """A worker process's probe (no progress bars)."""
    return probe_lib.run_probe(job.inputs, labels, classes, job.cfg, mode=job.mode, progress=False)


def _init_worker(threads: int) -> None:
    torch.set_num_threads(threads)


def probe_pool(workers: int):
    """``workers`` processes for :func:`run_probe_jobs`, each at this process's torch thread count.

    Forked when this process runs torch on one thread (no OpenMP pool to inherit; a spawned worker would
    import the whole package again, ~17 CPU s each on this project's machine), else spawned.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    threads = torch.get_num_threads()
    method = "fork" if threads == 1 and "fork" in multiprocessing.get_all_start_methods() else "spawn"
    return ProcessPoolExecutor(
        workers, mp_context=multiprocessing.get_context(method), initializer=_init_worker, initargs=(threads,)
    )


def run_probe_jobs(
    jobs: dict[str, ProbeJob], labels: np.ndarray, classes: Sequence[str], pool=None, desc: str = "probes"
):
    """Yield ``(key, run_probe result)`` of each job, trained here (``pool`` None) or in ``pool``'s processes.

    With a pool (:func:`probe_pool`) the jobs are handed out longest first (by total real positions), so that
    the long probes do not come last; the results come in the order they finish.
    """
    if not jobs:
        return
    if pool is None:
        for key, job in tqdm(jobs.items(), desc=desc, unit="probe"):
            yield key, probe_lib.run_probe(job.inputs, labels, list(classes), job.cfg, mode=job.mode)
        return
    from concurrent.futures import as_completed

    order = sorted(jobs, key=lambda k: -int(jobs[k].inputs.mask.sum()))
    futures = {pool.submit(_probe_worker, jobs[k], labels, list(classes)): k for k in order}
    for fut in tqdm(
        as_completed(futures), total=len(futures), desc=f"{desc} (worker processes)", unit="probe"
    ):
        yield futures[fut], fut.result()


def probe_workers(requested: int | None) -> tuple[int, str]:
    """Processes for the probes: ``requested`` (> 0), else the free cores over the torch threads per process.

    Auto follows :mod:`lerobot_salt.threads`: each process keeps the report's thread count (1 for the probe's
    small models), and only the cores no other job is using are taken (``free_cores``: the load average counts).
    """
    if requested:
        return requested, "--probe_workers"
    from lerobot_salt.threads import free_cores

    free, counted = free_cores()
    n = max(1, free // max(1, torch.get_num_threads()))
    return n, f"auto: {counted}, {torch.get_num_threads()} torch thread(s) each"


# ------------------------------------------------------------------------------------------------ inputs
def tokenizer_name(source: str, taken: set[str]) -> str:
    """A short unique name: the directory's name (its parent's when it is called ``tokenizer``)."""
    p = Path(source.rstrip("/"))
    base = p.parent.name if p.name == "tokenizer" and p.parent.name else p.name
    name, k = base or source, 2
    while name in taken:
        name, k = f"{base}-{k}", k + 1
    return name


def _artifact_hash(source: str) -> str:
    """sha256 over the files of a local tokenizer directory (the source string for a Hub id)."""
    p = Path(source)
    if not p.is_dir():
        return hashlib.sha256(source.encode()).hexdigest()
    h = hashlib.sha256()
    for f in sorted(x for x in p.rglob("*") if x.is_file()):
        h.update(f.relative_to(p).as_posix().encode())
        h.update(file_sha256(f).encode())
    return h.hexdigest()


def drop_thin_classes(
    labels: np.ndarray, classes: Sequence[str], min_count: int
) -> tuple[np.ndarray, np.ndarray, list[str], dict[str, int]]:
    """Drop classes with fewer than ``min_count`` episodes.

    Returns:
        ``(keep, labels, classes, dropped)``: bool mask of kept episodes, their labels re-indexed into the kept
        ``classes`` (order preserved), and ``{dropped class: its episode count}``.
    """
    counts = Counter(int(y) for y in labels)
    dropped = {classes[c]: n for c, n in sorted(counts.items()) if n < min_count}
    kept = [c for c in range(len(classes)) if counts.get(c, 0) >= min_count]
    remap = np.full(len(classes), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    keep = remap[labels] >= 0
    return keep, remap[labels[keep]], [classes[c] for c in kept], dropped


def check_tokenizers(
    tokenizers: dict[str, ActionTokenizer], action_dim: int, sources: dict[str, str]
) -> None:
    """Every tokenizer must read the dataset's actions and share one chunk size; the error names the culprit."""
    first = None
    for name, tok in tokenizers.items():
        if tok.config.action_dim != action_dim:
            raise ValueError(
                f"tokenizer {name} ({sources[name]}) has action_dim={tok.config.action_dim} but the dataset's "
                f"actions have dimension {action_dim}; train it on this dataset (lerobot-salt-train-tokenizer) "
                "or pick another --dataset.action_key"
            )
        if first is None:
            first = (name, tok.config.chunk_size)
        elif tok.config.chunk_size != first[1]:
            raise ValueError(
                f"tokenizer {name} ({sources[name]}) has chunk_size={tok.config.chunk_size} but {first[0]} has "
                f"{first[1]}; the report compares tokenizers chunk by chunk: pass tokenizers of one chunk size"
            )


def prepare(
    repo_id: str,
    root: str,
    tokenizer_sources: Sequence[str],
    options: ReportOptions,
    action_key: str = "action",
    split: str = "all",
    val_fraction: float = 0.1,
    split_seed: int = 42,
) -> ReportData:
    """Load the labelled episodes (``split`` as in ``lerobot-salt-probe``) and the tokenizers; check them."""
    episodes, labels, classes = load_labeled_episodes(
        repo_id, root, action_key, split, val_fraction, split_seed, min_class_count=1
    )
    keep, labels, classes, dropped = drop_thin_classes(labels, classes, options.min_class_episodes)
    if dropped:
        logger.warning("dropping classes with < %d episodes: %s", options.min_class_episodes, dropped)
    episodes = [ep for ep, k in zip(episodes, keep, strict=True) if k]
    if len(classes) < 2:
        raise ValueError(
            f"{root}: {len(classes)} verb class(es) with >= {options.min_class_episodes} episodes "
            f"(dropped: {dropped}); the report needs at least 2"
        )
    train, heldout = split_episodes(sorted(episode_instructions(root)), val_fraction, split_seed)
    toks, sources = {}, {}
    for src in tqdm(
        list(tokenizer_sources), desc="load tokenizers", unit="tok", disable=not tokenizer_sources
    ):
        name = tokenizer_name(str(src), set(toks))
        toks[name] = ActionTokenizer.from_pretrained(src).eval()
        sources[name] = str(src)
    check_tokenizers(toks, int(episodes[0].actions.shape[1]), sources)
    if options.policy is not None:
        from lerobot_salt.analysis.report_e_in import check_policy

        check_policy(options.policy, int(episodes[0].actions.shape[1]))
    fingerprint = {
        "format": FORMAT_VERSION,
        "dataset": {"repo_id": repo_id, "root": str(Path(root).resolve()), "action_key": action_key,
                    "split": split, "val_fraction": val_fraction, "split_seed": split_seed,
                    "episodes": [ep.index for ep in episodes], "labels": labels.tolist()},
        "tokenizers": {n: {"source": sources[n], "sha256": _artifact_hash(sources[n])} for n in toks},
    }  # fmt: skip
    return ReportData(
        repo_id, str(root), action_key, episodes, labels, classes, dropped, train, heldout, toks, sources,
        fingerprint,
    )  # fmt: skip


# ------------------------------------------------------------------------------------------------ sections
# A section: (data, options, figures_dir) -> {"markdown": str, "figures": [names], ...numbers}.
SectionFn = Callable[[ReportData, ReportOptions, Path], dict[str, Any]]


def section_functions() -> dict[str, SectionFn]:
    """The implemented sections by name (imported lazily: each pulls in its own analysis module)."""
    import importlib

    return {
        name: getattr(
            importlib.import_module(f"lerobot_salt.analysis.{SECTION_MODULES.get(name, 'report_sections')}"),
            f"section_{name}",
        )
        for name in SECTION_ORDER
    }


def section_options(name: str, options: ReportOptions) -> dict[str, Any]:
    """The options a section's result depends on (part of its fingerprint)."""
    opts: dict[str, Any] = {"probe": asdict(options.probe), "min_class_episodes": options.min_class_episodes}
    if name == "rate_distortion":
        opts.update(
            bin_bins=options.bin_bins,
            fast_scales=options.fast_scales,
            sweep_probe=options.sweep_probe,
            vq_prefix_probe=options.vq_prefix_probe,
        )
    if name == "motion_goal":
        opts.update(goal_model=options.goal_model, goal_model_sha256=_artifact_hash(options.goal_model),
                    goal_image_key=options.goal_image_key)  # fmt: skip
    if name == "signatures":  # a saved section of another feature set is recomputed, not reused
        from lerobot_salt.analysis.report_signatures import FEATURE_NAMES

        opts.update(features=list(FEATURE_NAMES))
    if name in ("e_in", "summary") and options.policy is not None:
        opts.update(policy=options.policy, policy_sha256=_artifact_hash(options.policy),
                    e_in_components=options.e_in_components)  # fmt: skip
    return opts


def _load_done(path: Path, fingerprint: dict[str, Any]) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return saved if saved.get("fingerprint") == fingerprint else None


def check_output_dir(output_dir: Path) -> None:
    """An existing, non-empty ``output_dir`` must be an earlier report (it holds ``sections/``)."""
    if output_dir.exists() and not output_dir.is_dir():
        raise FileExistsError(f"--output_dir={output_dir} exists and is not a directory")
    if output_dir.is_dir() and any(output_dir.iterdir()) and not (output_dir / "sections").is_dir():
        raise FileExistsError(
            f"--output_dir={output_dir} is not empty and holds no earlier report (no sections/); "
            "pass a new or empty directory"
        )


def run_sections(
    data: ReportData, options: ReportOptions, output_dir: Path, functions: dict[str, SectionFn] | None = None
) -> dict[str, dict[str, Any]]:
    """Run (or resume) each chosen section; returns ``{name: saved section}`` in report order."""
    functions = functions or section_functions()
    figures = output_dir / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    (output_dir / "sections").mkdir(parents=True, exist_ok=True)
    chosen = [s for s in SECTION_ORDER if s in options.sections]
    data.probe_dir = output_dir / "sections" / "probes"
    data.probe_dir.mkdir(parents=True, exist_ok=True)
    data.probe_workers, why = probe_workers(options.probe_workers)
    logger.info("probe processes: %d (%s)", data.probe_workers, why)
    out = {}
    try:
        for name in tqdm(chosen, desc="report sections", unit="section"):
            out[name] = _run_section(name, data, options, output_dir, functions, figures)
    finally:
        data.close_pool()
    return out


def _run_section(
    name: str, data: ReportData, options: ReportOptions, output_dir: Path, functions: dict[str, SectionFn],
    figures: Path,
) -> dict[str, Any]:  # fmt: skip
    """Run (or reuse) one section; returns its saved form."""
    path = output_dir / "sections" / f"{name}.json"
    fingerprint = {**data.fingerprint, "section": name, "options": section_options(name, options)}
    done = _load_done(path, fingerprint)
    if done is not None:
        logger.info("section %s: finished earlier (%s), skipped", name, path)
        return done
    data.parts_dir = output_dir / "sections" / "parts" / name
    data.parts_dir.mkdir(parents=True, exist_ok=True)
    data.parts_fingerprint = fingerprint
    try:
        result = {"status": "done", **functions[name](data, options, figures)}
    except SectionSkippedError as why:
        logger.warning("section %s skipped: %s", name, why)
        result = {"status": "skipped", "reason": str(why), "markdown": ""}
    finally:
        data.parts_dir = None
    saved = {"fingerprint": fingerprint, **result}
    if result["status"] == "done":  # a skipped section is not finished: a rerun tries it again
        atomic_write_json(path, saved)
    return saved


def render_markdown(data: ReportData, sections: dict[str, dict[str, Any]]) -> str:
    """report.md: the dataset and tokenizers, then each section (the summary first)."""
    counts = Counter(data.labels.tolist())
    lines = [
        "# lerobot-salt report",
        "",
        f"Dataset `{data.repo_id}` at `{data.root}`: {len(data.episodes)} labelled episodes, "
        f"{len(data.classes)} verb classes ({', '.join(f'{c} {counts[i]}' for i, c in enumerate(data.classes))}).",
    ]
    if data.dropped_classes:
        dropped = ", ".join(f"{c} ({n})" for c, n in data.dropped_classes.items())
        lines.append(f"Dropped for too few episodes (`--min_class_episodes`): {dropped}.")
    lines += ["", "Tokenizers:", ""]
    for name, tok in data.tokenizers.items():
        lines.append(
            f"- **{name}**: `{data.tokenizer_sources[name]}` ({tok.config.type}, vocabulary {tok.vocab_size}, "
            f"{tok.tokens_per_chunk:g} tokens per chunk of {tok.config.chunk_size} steps, "
            f"{tok.bits_per_timestep:.2f} bits per timestep)"
        )
    for name, sec in sections.items():
        lines += ["", f"## {SECTION_TITLES[name]}", ""]
        if sec["status"] == "skipped":
            lines.append(f"Skipped: {sec['reason']}")
        else:
            lines.append(sec["markdown"].rstrip())
    return "\n".join(lines) + "\n"


def run_report(
    data: ReportData,
    options: ReportOptions,
    output_dir: str | Path,
    functions: dict[str, SectionFn] | None = None,
) -> dict[str, Any]:
    """Run the sections and write report.md and report.json; returns the report.json payload."""
    output_dir = Path(output_dir)
    check_output_dir(output_dir)
    sections = run_sections(data, options, output_dir, functions)
    payload = {
        "dataset": {"repo_id": data.repo_id, "root": data.root, "episodes": len(data.episodes),
                    "classes": data.classes, "class_counts": np.bincount(data.labels).tolist(),
                    "dropped_classes": data.dropped_classes},
        "tokenizers": {n: {"source": data.tokenizer_sources[n], "type": t.config.type,
                           "bits_per_timestep": t.bits_per_timestep} for n, t in data.tokenizers.items()},
        "sections": {n: {k: v for k, v in s.items() if k not in ("markdown", "fingerprint")}
                     for n, s in sections.items()},
    }  # fmt: skip
    atomic_write_json(output_dir / "report.json", payload)
    atomic_write_text(output_dir / "report.md", render_markdown(data, sections))
    return payload
