r"""Generate the synthetic BridgeV2-like LeRobotDataset (generator: ``lerobot_salt.data.synthetic``).

500 episodes at 128x128 (the defaults), then a summary::

    lerobot-salt-make-dataset --output_dir=outputs/synthetic_bridge --repo_id=local/synthetic_bridge \
        --num_episodes=500 --seed=0

Corrective demonstrations (DART: the closed-loop tracking expert executed with noise, the clean actions
recorded; ``lerobot_salt.envs.synthetic.dart``), 2,000 episodes at 64 px without distractors::

    lerobot-salt-make-dataset --output_dir=outputs/synthetic_dart --num_episodes=2000 --image_size=64 \
        --distractors=false --dart_xyz=0.003 --dart_rot=0.02

From the ready config, smaller images, replacing an earlier run (the new dataset is built beside the old one
and swapped in only once complete)::

    lerobot-salt-make-dataset --config_path=configs/dataset/synthetic.json \
        --output_dir=outputs/synthetic_bridge --image_size=64 --overwrite=true

Output: the dataset at ``output_dir`` (load it with ``LeRobotDataset(repo_id, root=output_dir)``), with
``meta/verb_labels.json`` (ground-truth verbs), ``meta/synthetic.json`` (generator config) and
``summary/`` (``summary.json``, ``verb_distribution.png``, ``example_trajectories.png``,
``example_frames.png``).
"""

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_salt.analysis.dataset_summary import format_summary, write_summary
from lerobot_salt.data.synthetic import SyntheticConfig, make_dataset
from lerobot_salt.scripts import run_cli


@dataclass
class MakeDatasetConfig(SyntheticConfig):
    """Generator settings (every ``SyntheticConfig`` field) plus where to write."""

    # Dataset root to create (refused if it exists, unless --overwrite=true).
    output_dir: Path | None = None
    # repo_id recorded in the dataset (load with LeRobotDataset(repo_id, root=output_dir)).
    repo_id: str = "local/synthetic_bridge"
    # Replace an existing dataset at output_dir (only a LeRobot dataset; swapped in once the new one is done).
    overwrite: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.output_dir is None:
            raise ValueError("`output_dir` is required, e.g. --output_dir=outputs/synthetic_bridge")


@parser.wrap()
def make_synthetic_dataset(cfg: MakeDatasetConfig) -> dict:
    """Generate the dataset, then write and log its summary; returns the summary."""
    start = time.perf_counter()
    root = make_dataset(cfg, cfg.output_dir, cfg.repo_id, overwrite=cfg.overwrite)
    seconds = time.perf_counter() - start
    summary = write_summary(root, root / "summary", extra={"generation_seconds": round(seconds, 1)})
    logging.info("Synthetic dataset at %s (%.1f s)\n%s", root, seconds, format_summary(summary))
    return summary


def main() -> None:
    """Console entry point ``lerobot-salt-make-dataset``; a bad option exits with its one-line message."""
    init_logging()
    run_cli(make_synthetic_dataset)


if __name__ == "__main__":
    main()
