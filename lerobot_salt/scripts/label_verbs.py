"""Label each episode of a LeRobotDataset with the main verb of its instruction (the paper's verb probe).

Writes ``<root>/meta/verb_labels.json`` (``lerobot_salt.data.verbs.VerbLabels``: classes, labels, dropped
episodes and why, the 90/10 split and the 5 StratifiedKFold folds, seed 42) and the class distribution
``<root>/meta/verb_labels.png``::

    lerobot-salt-label-verbs --root=/data/bridge_lerobot

The converted shared sample (4 instructions) has too few episodes for the paper's threshold of 30::

    lerobot-salt-label-verbs --root=outputs/bridge_sample --min_count=1 --n_folds=2

An existing ``meta/verb_labels.json`` (a synthetic dataset's ground truth, or an earlier labelling) is never
replaced silently: the command refuses unless ``--overwrite=true``, and then keeps the old file as
``meta/verb_labels.json.bak-<n>`` (the PNG likewise). No verb reaching ``--min_count`` is an error.

With an English spaCy pipeline that has a parser (``pip install <en_core_web_sm wheel>``) the verb comes from
the dependency parse; without one, from the lookup fallback (see ``lerobot_salt.data.verbs``).
"""

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import draccus
from lerobot.utils.utils import init_logging

from lerobot_salt.data.reading import check_dataset_dir, episode_instructions
from lerobot_salt.data.verbs import (
    LABELS_FILE,
    VerbExtractor,
    label_episodes,
    plot_verb_distribution,
)
from lerobot_salt.scripts import run_cli


@dataclass
class LabelVerbsConfig:
    """Options of ``lerobot-salt-label-verbs``."""

    # The dataset folder (holding meta/info.json); the labels are written into its meta/ folder.
    root: Path | None = None
    # A verb becomes a class when at least this many training-split episodes carry it (the paper: 30).
    min_count: int = 30
    # spaCy pipeline with a dependency parser (package name or folder); when it does not load, the lookup
    # fallback runs. null forces the fallback.
    spacy_model: str | None = "en_core_web_sm"
    # Held-out fraction and seed of the episode split (the same split as lerobot-salt-train-tokenizer).
    val_fraction: float = 0.1
    seed: int = 42
    # StratifiedKFold folds over the labelled episodes, for the probes (shuffled with `seed`).
    n_folds: int = 5
    # Replace an existing meta/verb_labels.json (e.g. a synthetic dataset's ground truth); the old file (and
    # its PNG) is kept as meta/verb_labels.json.bak-<n>. Without it an existing file is refused.
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.min_count < 1 or self.n_folds < 2:
            raise ValueError(
                f"min_count must be >= 1 and n_folds >= 2, got {self.min_count} and {self.n_folds}"
            )


PLOT_FILE = "meta/verb_labels.png"


def _describe(path: Path) -> str:
    try:
        raw = json.loads(path.read_text())
        return f"source {raw['source']!r}, {len(raw['episodes'])} labelled episodes, {len(raw['classes'])} classes"
    except (OSError, ValueError, KeyError, TypeError):
        return "not a readable label file"


def back_up(path: Path) -> Path | None:
    """Copy ``path`` to the first free ``<path>.bak-<n>`` (never over an earlier backup); None if absent."""
    if not path.exists():
        return None
    n = 1
    while path.with_name(f"{path.name}.bak-{n}").exists():
        n += 1
    backup = path.with_name(f"{path.name}.bak-{n}")
    shutil.copy2(path, backup)
    return backup


@draccus.wrap()
def label_verbs(cfg: LabelVerbsConfig) -> None:
    """Extract, filter, split, save and plot the verb labels of ``cfg.root``."""
    if cfg.root is None:
        raise ValueError("--root is required (a LeRobotDataset v3.0 folder)")
    check_dataset_dir(cfg.root)
    root = Path(cfg.root)
    existing = root / LABELS_FILE
    if existing.exists() and not cfg.overwrite:
        raise FileExistsError(
            f"{existing} already exists ({_describe(existing)}); pass --overwrite=true to replace it (the old "
            "file is kept as a .bak-<n> copy beside it)"
        )
    instructions = episode_instructions(root)
    extractor = VerbExtractor.load(cfg.spacy_model)
    labels, counts = label_episodes(
        instructions, extractor, min_count=cfg.min_count, val_fraction=cfg.val_fraction, seed=cfg.seed,
        n_folds=cfg.n_folds,
    )  # fmt: skip
    if not labels.classes:
        top = ", ".join(f"{v!r}: {n}" for v, n in counts.most_common(5)) or "none"
        raise ValueError(
            f"no verb has --min_count={cfg.min_count} training-split episodes in {root} ({len(instructions)} "
            f"episodes; most frequent verbs, all episodes: {top}); lower --min_count. Nothing was written"
        )
    backups = [b for b in (back_up(existing), back_up(root / PLOT_FILE)) if b is not None]
    path = labels.save(root)
    png = plot_verb_distribution(labels, counts, root / PLOT_FILE)
    logging.info(
        "%d of %d episodes labelled with %d classes (%s): %s; %d dropped %s; wrote %s and %s%s",
        len(labels.episodes), len(instructions), len(labels.classes), labels.source,
        {c: counts[c] for c in labels.classes}, len(labels.dropped), dict(labels.drop_counts()), path, png,
        f" (previous files kept as {', '.join(map(str, backups))})" if backups else "",
    )  # fmt: skip


def main() -> None:
    """Console entry point ``lerobot-salt-label-verbs``."""
    init_logging()  # LeRobot's console handler at INFO (a plain basicConfig is a no-op once a handler exists)
    run_cli(label_verbs)


if __name__ == "__main__":
    main()
