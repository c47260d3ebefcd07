"""SimplerEnv WidowX results from lerobot-eval's ``eval_info.json``: both success rules, Wilson intervals.

The rate helpers (:func:`wilson_interval`, :func:`success_rate`, :class:`Rate`, :func:`plot_rates`,
:func:`write_report`) are shared with the ``salt_synthetic`` report (:mod:`lerobot_salt.envs.synthetic.report`).

lerobot-eval writes, per task (its ``task_group``), one entry per rollout in ``metrics.successes`` (success
at any step: LeRobot's rule) and ``metrics.sum_rewards`` (the ``simpler_widowx`` env pays 1.0 only on a
successful final step: SimplerEnv's rule). Which episode each rollout played follows from the protocol
(:func:`lerobot_salt.envs.simpler.episode_schedule`): rollout ``k`` of a task is episode id
``k % episodes_per_task`` with seed ``seed + k`` (lerobot-eval's ``--seed``, default 1000), and every
episode runs ``max_steps`` steps. :func:`summarize_eval_info` rebuilds those per-episode records and the
per-task and mean rates, each with a 95% Wilson score interval.

The interval treats episodes as independent Bernoulli trials. With the default protocol (3 x 24 episodes
per task) the 24 initial configurations repeat with distinct seeds, so it also covers the policy's own
randomness; a deterministic policy repeats itself and the interval is then too narrow.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from lerobot_salt.atomic import atomic_save_figure, atomic_write_text
from lerobot_salt.envs.simpler import SIMPLER_TASKS, asset_source, episode_schedule, resolve_tasks

Z_95 = 1.959963984540054  # two-sided 95% standard normal quantile
STAND_IN_NOTE = (
    "assets: offline stand-in copy (box stage meshes); success rates are NOT comparable to published "
    "SimplerEnv numbers"
)


@dataclass
class SimplerProtocol:
    """What lerobot-eval was asked to run: the ``--env.*`` and ``--seed`` values of that call."""

    tasks: list[str]
    episodes_per_task: int = 24
    max_steps: int | None = None
    seed: int | None = 1000

    def steps(self, task: str) -> int:
        """Episode length of a task (episodes are never cut short)."""
        return self.max_steps or SIMPLER_TASKS[task].max_steps


@dataclass
class Rate:
    """A success count with its rate and 95% Wilson interval."""

    successes: int
    episodes: int
    rate: float
    ci_low: float
    ci_high: float


def wilson_interval(successes: int, episodes: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (Wilson 1927); (0, 1) for no episodes."""
    if not 0 <= successes <= episodes:
        raise ValueError(f"need 0 <= successes <= episodes, got {successes} of {episodes}")
    if episodes == 0:
        return 0.0, 1.0
    p, z2 = successes / episodes, z * z
    center = (p + z2 / (2 * episodes)) / (1 + z2 / episodes)
    half = z * math.sqrt(p * (1 - p) / episodes + z2 / (4 * episodes * episodes)) / (1 + z2 / episodes)
    # The bounds at 0 and n successes are exactly 0 and 1; in floating point center - half can be 1e-17.
    low = 0.0 if successes == 0 else max(0.0, center - half)
    high = 1.0 if successes == episodes else min(1.0, center + half)
    return low, high


def success_rate(successes: int, episodes: int) -> Rate:
    """:class:`Rate` of ``successes`` out of ``episodes``."""
    low, high = wilson_interval(successes, episodes)
    return Rate(successes, episodes, successes / episodes if episodes else float("nan"), low, high)


def summarize_eval_info(
    eval_info: dict, protocol: SimplerProtocol, asset_root: Path | None
) -> dict[str, Any]:
    """Per-episode records, per-task and mean success (both rules) of one lerobot-eval run.

    The mean is the mean of the task rates (SimplerEnv's average); its interval is the Wilson interval of
    all episodes pooled, which is the same proportion when every task has the same episode count.

    Raises:
        ValueError: when the JSON does not match the protocol (tasks, list lengths) or its rewards are not
            the 0/1 final-step successes of the ``simpler_widowx`` env; the message names task and rollout.
    """
    per_task = {entry["task_group"]: entry["metrics"] for entry in eval_info.get("per_task", [])}
    if sorted(per_task) != sorted(protocol.tasks):
        raise ValueError(
            f"eval_info has tasks {sorted(per_task)} but the protocol lists {sorted(protocol.tasks)}: "
            "pass the same --task as the lerobot-eval call's --env.task"
        )
    episodes, tasks, warnings = [], {}, []
    for task in protocol.tasks:
        anys, rewards = per_task[task]["successes"], per_task[task]["sum_rewards"]
        if len(anys) != len(rewards):
            raise ValueError(f"task '{task}': {len(anys)} successes but {len(rewards)} sum_rewards")
        for rollout, (any_step, reward) in enumerate(zip(anys, rewards, strict=True)):
            if reward not in (0, 1) or (reward and not any_step):
                raise ValueError(
                    f"task '{task}' rollout {rollout}: sum_reward {reward} with success {any_step} is not a "
                    "simpler_widowx final-step success (0 or 1, and only on a successful episode)"
                )
            episode_id, repeat = episode_schedule(rollout, protocol.episodes_per_task)
            seed = None if protocol.seed is None else protocol.seed + rollout
            episodes.append(
                {"task": task, "rollout": rollout, "episode_id": episode_id, "repeat": repeat, "seed": seed,
                 "steps": protocol.steps(task), "final_step_success": bool(reward),
                 "any_step_success": bool(any_step)}
            )  # fmt: skip
        if len(anys) % protocol.episodes_per_task:
            warnings.append(
                f"task '{task}': {len(anys)} episodes is not a multiple of episodes_per_task="
                f"{protocol.episodes_per_task}, so some episode ids ran once more than others"
            )
        tasks[task] = {
            "instruction": SIMPLER_TASKS[task].instruction,
            "final_step": asdict(success_rate(int(sum(rewards)), len(rewards))),
            "any_step": asdict(success_rate(sum(map(bool, anys)), len(anys))),
        }
    mean = {}
    for rule in ("final_step", "any_step"):
        pooled = success_rate(sum(t[rule]["successes"] for t in tasks.values()), len(episodes))
        mean[rule] = asdict(pooled) | {"rate": sum(t[rule]["rate"] for t in tasks.values()) / len(tasks)}
    if len({t["final_step"]["episodes"] for t in tasks.values()}) > 1:
        warnings.append("tasks have different episode counts: the mean's interval is that of pooled episodes")
    source = asset_source(asset_root) if asset_root is not None else None
    return {
        "benchmark": "SimplerEnv WidowX visual matching, ManiSkill3 port",
        "mani_skill_version": importlib.metadata.version("mani-skill"),
        "asset_source": source,
        "note": STAND_IN_NOTE if source and source["kind"] == "stand-in" else None,
        "protocol": asdict(protocol),
        "eval_s": eval_info.get("overall", {}).get("eval_s"),
        "tasks": tasks,
        "mean": mean,
        "warnings": warnings,
        "episodes": episodes,
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table: success on the final step (SimplerEnv) and at any step (LeRobot)."""
    source = report["asset_source"]
    lines = [
        f"SimplerEnv WidowX, mani-skill {report['mani_skill_version']}, "
        f"assets {source['kind'] + ' at ' + source['asset_dir'] if source else 'unknown'}",
        f"{'task':<10}{'episodes':>9}  {'final step (SimplerEnv)':<26}{'any step (LeRobot)':<26}",
    ]
    for name, row in [*report["tasks"].items(), ("mean", report["mean"])]:
        cells = [
            f"{100 * r['rate']:5.1f}% [{100 * r['ci_low']:4.1f}, {100 * r['ci_high']:5.1f}]"
            for r in (row["final_step"], row["any_step"])
        ]
        lines.append(f"{name:<10}{row['final_step']['episodes']:>9}  {cells[0]:<26}{cells[1]:<26}")
    lines.append("95% Wilson intervals; mean = mean of task rates, interval over pooled episodes")
    if report["note"]:
        lines.append(f"NOTE: {report['note']}")
    lines.extend(f"WARNING: {w}" for w in report["warnings"])
    return "\n".join(lines)


def plot_rates(
    names: list[str], series: dict[str, list[dict]], title: str, path: str | os.PathLike, ylabel: str = ""
) -> None:
    """Grouped bar chart of rates with their 95% Wilson intervals, as a PNG written atomically.

    ``series`` maps a legend label to one ``Rate`` dict per name. Shared by the SimplerEnv and
    ``salt_synthetic`` reports.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(max(7.0, 0.45 * len(names) * max(len(series), 1)), 3.5))
    for i, (label, rows) in enumerate(series.items()):
        offset = (i - (len(series) - 1) / 2) * width
        rates = [100 * r["rate"] for r in rows]
        errors = [[max(0.0, rate - 100 * r["ci_low"]) for rate, r in zip(rates, rows, strict=True)],
                  [max(0.0, 100 * r["ci_high"] - rate) for rate, r in zip(rates, rows, strict=True)]]  # fmt: skip
        ax.bar(
            [j + offset for j in range(len(names))], rates, width=width, yerr=errors, capsize=3, label=label
        )
    ax.set_xticks(
        range(len(names)),
        names,
        rotation=45 if len(names) > 8 else 0,
        ha="right" if len(names) > 8 else "center",
    )
    ax.set_ylim(0, 100)
    ax.set_ylabel(ylabel or "success (%), 95% Wilson CI")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path, format="png", dpi=120)
    plt.close(fig)


def plot_success(report: dict[str, Any], path: str | os.PathLike) -> None:
    """Bar chart of per-task and mean success, both rules, with 95% Wilson intervals, as a PNG."""
    names = [*report["tasks"], "mean"]
    rows = [*report["tasks"].values(), report["mean"]]
    title = f"SimplerEnv WidowX, {report['mean']['final_step']['episodes']} episodes"
    series = {
        "final step (SimplerEnv)": [r["final_step"] for r in rows],
        "any step (LeRobot)": [r["any_step"] for r in rows],
    }
    plot_rates(names, series, title + (" (stand-in assets: not comparable)" if report["note"] else ""), path)


def write_report(report: dict[str, Any], path: str | os.PathLike) -> None:
    """Write the report as JSON, atomically."""
    atomic_write_text(path, json.dumps(report, indent=2) + "\n")


def read_eval_info(eval_dir: str | os.PathLike) -> dict[str, Any]:
    """``<eval_dir>/eval_info.json`` of a lerobot-eval run, or a FileNotFoundError that says what to pass."""
    info_path = Path(eval_dir) / "eval_info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"{info_path} not found: pass lerobot-eval's --output_dir as --eval_dir")
    return json.loads(info_path.read_text())


def protocol_from_flags(
    task: str, episodes_per_task: int, max_steps: int | None, seed: int | None
) -> SimplerProtocol:
    """A :class:`SimplerProtocol` from the lerobot-eval flags (``--env.task`` etc.), validated."""
    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    return SimplerProtocol(resolve_tasks(task), episodes_per_task, max_steps, seed)
