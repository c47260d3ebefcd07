r"""Report a lerobot-eval run on SimplerEnv WidowX: per-task success with 95% Wilson intervals.

Both rules, side by side: SimplerEnv's (success on the final step, the published numbers' rule) and
LeRobot's (success at any step, lerobot-eval's ``pc_success``). Also per-episode records (task, episode
id, repeat, seed, steps, both successes), the mani-skill version and the asset source. Pass the values of
the lerobot-eval call (its ``--env.task``, ``--env.episodes_per_task``, ``--env.max_steps``,
``--env.asset_dir`` and ``--seed``)::

    lerobot-eval --env.type=simpler_widowx --env.task=all --eval.n_episodes=72 --eval.batch_size=1 \
        --policy.path=outputs/train/salt_minivla/checkpoints/last/pretrained_model \
        --output_dir=outputs/eval/simpler
    lerobot-salt-simpler-report --eval_dir=outputs/eval/simpler --task=all

Writes ``<eval_dir>/simpler_report.json`` and ``<eval_dir>/simpler_success.png`` and logs the table.
"""

import logging
from dataclasses import dataclass
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_salt.envs.simpler import resolve_asset_root
from lerobot_salt.envs.simpler_report import (
    format_table,
    plot_success,
    protocol_from_flags,
    read_eval_info,
    summarize_eval_info,
    write_report,
)
from lerobot_salt.scripts import run_cli


@dataclass
class SimplerReportConfig:
    """Where lerobot-eval wrote its results, and the protocol flags it ran with."""

    # lerobot-eval's --output_dir: the folder holding its eval_info.json; the report is written beside it.
    eval_dir: Path
    # The lerobot-eval call's --env.task ("all", or comma-separated spoon, carrot, stack, eggplant).
    task: str = "all"
    # Its --env.episodes_per_task: rollout k of a task played episode id (k mod episodes_per_task).
    episodes_per_task: int = 24
    # Its --env.max_steps (None: upstream 60; 120 for eggplant).
    max_steps: int | None = None
    # Its --seed (lerobot-eval's default 1000): rollout k ran with seed + k. None when it ran unseeded.
    seed: int | None = 1000
    # Its --env.asset_dir (None: $MS_ASSET_DIR, else ~/.maniskill), reported as the asset source.
    asset_dir: str | None = None


@parser.wrap()
def simpler_report(cfg: SimplerReportConfig) -> dict:
    """Summarize ``<eval_dir>/eval_info.json`` into ``simpler_report.json`` and ``simpler_success.png``."""
    protocol = protocol_from_flags(cfg.task, cfg.episodes_per_task, cfg.max_steps, cfg.seed)
    report = summarize_eval_info(read_eval_info(cfg.eval_dir), protocol, resolve_asset_root(cfg.asset_dir))
    write_report(report, Path(cfg.eval_dir) / "simpler_report.json")
    plot_success(report, Path(cfg.eval_dir) / "simpler_success.png")
    logging.info("\n%s", format_table(report))
    return report


def main() -> None:
    """Console entry point ``lerobot-salt-simpler-report``."""
    init_logging()
    run_cli(simpler_report)


if __name__ == "__main__":
    main()
