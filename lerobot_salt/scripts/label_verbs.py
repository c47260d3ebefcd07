"""Label each episode of a LeRobotDataset with the main verb of its instruction (the paper's verb probe).

Writes ``<root>/meta/verb_labels.json`` (``lerobot_salt.data.verbs.VerbLabels``: classes, labels, dropped
episodes and why, the 90/10 split and the 5 StratifiedKFold folds, seed 42) and the class distribution
``<root>/meta/verb_labels.png``::

    lerobot-salt-label-verbs --root=/data/bridge_lerobot

The converted shared sample (4 instructions) has too few episodes for the paper's threshold of 30::

    lerobot-salt-label-verbs --root=outputs/bridge_sample --min_count=1 --n_folds=2

With an English spaCy pipeline that has a parser (``pip install <en_core_web_sm wheel>``) the verb comes from
the dependency parse; without one, from the lookup fallback (see ``lerobot_salt.data.verbs``).
"""

import logging
from dataclasses import dataclass
from pathlib import Path

import draccus

from lerobot_salt.data.verbs import (
    VerbExtractor,
    episode_instructions,
    label_episodes,
    plot_verb_distribution,
)
from lerobot_salt.tokenizers.chunking import check_dataset_dir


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

    def __post_init__(self) -> None:
        if self.min_count < 1 or self.n_folds < 2:
            raise ValueError(
                f"min_count must be >= 1 and n_folds >= 2, got {self.min_count} and {self.n_folds}"
            )


@draccus.wrap()
def label_verbs(cfg: LabelVerbsConfig) -> None:
    """Extract, filter, split, save and plot the verb labels of ``cfg.root``."""
    if cfg.root is None:
        raise ValueError("--root is required (a LeRobotDataset v3.0 folder)")
    check_dataset_dir(cfg.root)
    instructions = episode_instructions(cfg.root)
    extractor = VerbExtractor.load(cfg.spacy_model)
    labels, counts = label_episodes(
        instructions, extractor, min_count=cfg.min_count, val_fraction=cfg.val_fraction, seed=cfg.seed,
        n_folds=cfg.n_folds,
    )  # fmt: skip
    path = labels.save(cfg.root)
    png = plot_verb_distribution(labels, counts, Path(cfg.root) / "meta" / "verb_labels.png")
    logging.info(
        "%d of %d episodes labelled with %d classes (%s): %s; %d dropped; wrote %s and %s",
        len(labels.episodes), len(instructions), len(labels.classes), labels.source,
        {c: counts[c] for c in labels.classes}, len(labels.dropped), path, png,
    )  # fmt: skip


def main() -> None:
    """Console entry point ``lerobot-salt-label-verbs``."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    label_verbs()


if __name__ == "__main__":
    main()
