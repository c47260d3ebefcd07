r"""``lerobot-salt-report``: the SALT paper's diagnostics of a verb-labelled dataset and its tokenizers.

Writes ``report.md`` (summary first, then each section with its figures), ``report.json``, ``figures/*.png``
and one ``sections/<name>.json`` per finished section into ``output_dir``; a rerun skips finished sections
(same inputs and options). See docs/report.md for every section's protocol::

    lerobot-salt-report --dataset.repo_id=local/synthetic_bridge --dataset.root=outputs/synthetic_bridge \
        --tokenizers='[outputs/tok/vqvae/tokenizer,outputs/tok/salt/tokenizer]' --output_dir=outputs/report

    # only some sections; the paper's probe instead of the fast one
    lerobot-salt-report ... --sections='[cooccurrence]' --probe.preset=paper

Needs ``<root>/meta/verb_labels.json`` (``lerobot-salt-label-verbs``; synthetic datasets ship ground truth).
"""

import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_salt.analysis.probes import ProbeConfig
from lerobot_salt.analysis.report import SECTION_ORDER, ReportOptions, check_output_dir, prepare, run_report
from lerobot_salt.data.reading import check_dataset_dir
from lerobot_salt.scripts import run_cli
from lerobot_salt.threads import configure_threads


@dataclass
class ReportDatasetConfig:
    """The labelled dataset (``split`` as in ``lerobot-salt-probe``; the held-out split also scores recon)."""

    # Dataset repo id (any name for a local dataset given by root).
    repo_id: str = "local/dataset"
    # Dataset folder holding meta/info.json and meta/verb_labels.json.
    root: str | None = None
    # The action feature.
    action_key: str = "action"
    # Which labelled episodes the verb analyses use: all, or the heldout / train side of the by-episode split.
    split: str = "all"
    # The by-episode split of lerobot-salt-train-tokenizer (reconstruction is scored on its held-out side).
    val_fraction: float = 0.1
    split_seed: int = 42


@dataclass
class ReportCLIConfig:
    """Options of ``lerobot-salt-report``."""

    dataset: ReportDatasetConfig = field(default_factory=ReportDatasetConfig)
    # Saved tokenizers (directories or Hub repo ids), one chunk size and the dataset's action dimension.
    tokenizers: list[str] = field(default_factory=list)
    # Where report.md, report.json, figures/ and sections/ go (new, empty, or an earlier report to resume).
    output_dir: Path | None = None
    # Sections to run (default: all of them).
    sections: list[str] = field(default_factory=lambda: list(SECTION_ORDER))
    # Classes with fewer episodes are dropped (and listed in the report).
    min_class_episodes: int = 5
    # The verb probe: --probe.preset=fast (default here) or paper, and any field of it.
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    # Rate-distortion sweep: Bin bins per dim and FAST scales, each refitted on the train split.
    bin_bins: list[int] = field(default_factory=lambda: [4, 16, 64, 256])
    fast_scales: list[float] = field(default_factory=lambda: [2.0, 10.0, 50.0])
    # Rate-distortion sweep: probe the verb MI at every rate (false: held-out L1 only, much faster).
    sweep_probe: bool = True
    # Torch CPU threads (null or 0: auto, lerobot_salt.threads.configure_threads; OMP_NUM_THREADS wins).
    num_threads: int | None = None

    def __post_init__(self) -> None:
        if self.dataset.root is None or self.output_dir is None:
            raise ValueError("--dataset.root and --output_dir are required")

    def options(self) -> ReportOptions:
        """The library options."""
        return ReportOptions(
            sections=list(self.sections), min_class_episodes=self.min_class_episodes, probe=self.probe,
            bin_bins=list(self.bin_bins), fast_scales=list(self.fast_scales), sweep_probe=self.sweep_probe,
        )  # fmt: skip


@parser.wrap()
def report(cfg: ReportCLIConfig) -> dict:
    """Prepare, run (or resume) the sections, write the report; returns report.json's payload."""
    configure_threads(cfg.num_threads, "small")
    options = cfg.options()
    d = cfg.dataset
    check_dataset_dir(d.root)
    check_output_dir(Path(cfg.output_dir))
    data = prepare(
        d.repo_id, d.root, cfg.tokenizers, options, d.action_key, d.split, d.val_fraction, d.split_seed
    )
    logging.info(
        "report on %d labelled episodes, %d classes, %d tokenizers; sections %s",
        len(data.episodes), len(data.classes), len(data.tokenizers), options.sections,
    )  # fmt: skip
    payload = run_report(data, options, Path(cfg.output_dir))
    logging.info("report -> %s", Path(cfg.output_dir) / "report.md")
    return payload


def main() -> None:
    """Console entry point ``lerobot-salt-report``."""
    init_logging()
    run_cli(report)


if __name__ == "__main__":
    main()
