r"""Report a lerobot-eval run on ``salt_synthetic``: per-verb success with 95% Wilson intervals, failures.

Reads lerobot-eval's ``eval_info.json`` (one task per verb: ``per_task[*].metrics.successes``, in rollout
order) and the env's per-episode log (``--env.episode_log``, one JSON line per episode with the outcome and
manner flags and every check), checks that they agree episode by episode, and writes per verb: success,
outcome-only and manner-only rates (Wilson 95%), the failure breakdown (outcome only / manner only / both,
and the count per failed check); per motion-only group and overall (pooled episodes; the macro mean of the
verbs beside it)::

    lerobot-eval --policy.path=<ckpt> --env.type=salt_synthetic --env.verbs=[put,push] \
        --env.episode_log=outputs/eval/episodes.jsonl --eval.n_episodes=20 --eval.batch_size=1 \
        --output_dir=outputs/eval
    lerobot-salt-closed-loop-report --eval_dir=outputs/eval

Writes ``<eval_dir>/closed_loop_report.json`` and ``<eval_dir>/closed_loop_success.png`` and logs the table.
The intervals treat episodes as independent Bernoulli trials (distinct scenes; a deterministic policy).
"""

import json
import logging
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from lerobot_salt.data.synthetic import MOTION_ONLY_GROUPS
from lerobot_salt.envs.simpler_report import plot_rates, read_eval_info, success_rate, write_report
from lerobot_salt.envs.synthetic.env import EPISODE_LOG


def read_episode_log(path: str | Path) -> list[dict]:
    """The env's per-episode records (one JSON object per line).

    Raises:
        ValueError: naming the line that is not a record.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: run lerobot-eval with --env.episode_log={path} (or pass --episode_log)"
        )
    records = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} line {n}: not JSON ({err})") from err
        missing = {"verb", "rollout", "success", "outcome_success", "manner_success", "failed"} - set(rec)
        if missing:
            raise ValueError(
                f"{path} line {n}: not a salt_synthetic episode record (missing {sorted(missing)})"
            )
        records.append(rec)
    return records


def summarize_closed_loop(eval_info: dict, records: list[dict]) -> dict[str, Any]:
    """Per-verb, per-group and overall rates of one lerobot-eval run, checked against its episode log.

    Raises:
        ValueError: when the log and ``eval_info`` disagree (verbs, episode counts, a rollout's success).
    """
    per_task = {entry["task_group"]: entry["metrics"]["successes"] for entry in eval_info.get("per_task", [])}
    by_verb: dict[str, dict[int, dict]] = {}
    for rec in records:
        if rec["rollout"] is None:
            raise ValueError(
                f"verb '{rec['verb']}': a record without a rollout index (reset with an episode_id)"
            )
        slot = by_verb.setdefault(rec["verb"], {})
        if rec["rollout"] in slot:
            raise ValueError(
                f"verb '{rec['verb']}' rollout {rec['rollout']} appears twice in the episode log"
            )
        slot[rec["rollout"]] = rec
    if sorted(by_verb) != sorted(per_task):
        raise ValueError(
            f"eval_info has verbs {sorted(per_task)} but the episode log has {sorted(by_verb)}: pass the log of "
            "this lerobot-eval run"
        )
    verbs, episodes = {}, []
    for verb, successes in per_task.items():
        rollouts = by_verb[verb]
        # lerobot-eval drops the surplus rollouts of the last batch; the env logged them too.
        if len(rollouts) < len(successes):
            raise ValueError(
                f"verb '{verb}': eval_info has {len(successes)} episodes but the log only {len(rollouts)}"
            )
        recs = []
        for k, ok in enumerate(successes):
            if k not in rollouts:
                raise ValueError(f"verb '{verb}': rollout {k} is missing from the episode log")
            rec = rollouts[k]
            if bool(rec["success"]) != bool(ok):
                raise ValueError(
                    f"verb '{verb}' rollout {k}: eval_info success {ok} but the episode log says {rec['success']}"
                )
            recs.append(rec)
        episodes.extend(recs)
        verbs[verb] = _rates(recs)
    groups = {}
    for group, members in MOTION_ONLY_GROUPS.items():
        recs = [r for r in episodes if r["verb"] in members]
        if recs:
            groups[group] = _rates(recs)
    overall = _rates(episodes)
    overall["macro_success"] = sum(v["success"]["rate"] for v in verbs.values()) / len(verbs)
    pc = eval_info.get("overall", {}).get("pc_success")
    if pc is not None and abs(pc - 100 * overall["success"]["rate"]) > 1e-6:
        raise ValueError(
            f"eval_info pc_success {pc} differs from the episodes' mean {100 * overall['success']['rate']}"
        )
    return {
        "benchmark": "salt_synthetic closed loop (lerobot_salt.envs.synthetic)",
        "eval_seed": episodes[0].get("eval_seed") if episodes else None,
        "generator_version": episodes[0].get("generator_version") if episodes else None,
        "eval_s": eval_info.get("overall", {}).get("eval_s"),
        "verbs": verbs,
        "groups": groups,
        "overall": overall,
        "episodes": episodes,
    }


def _rates(recs: list[dict]) -> dict[str, Any]:
    n = len(recs)
    outcome_only = sum((not r["outcome_success"]) and r["manner_success"] for r in recs)
    manner_only = sum(r["outcome_success"] and not r["manner_success"] for r in recs)
    both = sum(not r["outcome_success"] and not r["manner_success"] for r in recs)
    checks = Counter(name for r in recs for name in r["failed"])
    return {
        "episodes": n,
        "success": asdict(success_rate(sum(bool(r["success"]) for r in recs), n)),
        "outcome": asdict(success_rate(sum(bool(r["outcome_success"]) for r in recs), n)),
        "manner": asdict(success_rate(sum(bool(r["manner_success"]) for r in recs), n)),
        "failures": {"outcome_only": outcome_only, "manner_only": manner_only, "both": both},
        "failed_checks": dict(checks.most_common()),
    }


def format_report(report: dict[str, Any]) -> str:
    """The report as a plain-text table."""
    lines = [
        f"{'verb':<10}{'n':>5}  {'success':<22}{'outcome ok':<12}{'manner ok':<11}"
        f"{'fail: outcome/manner/both':<27}top failed checks",
    ]
    rows = [*report["verbs"].items(), *((f"[{g}]", v) for g, v in report["groups"].items())]
    rows.append(("overall", report["overall"]))
    for name, r in rows:
        s = r["success"]
        f = r["failures"]
        top = ", ".join(f"{k} {v}" for k, v in list(r["failed_checks"].items())[:3])
        lines.append(
            f"{name:<10}{r['episodes']:>5}  {100 * s['rate']:5.1f}% [{100 * s['ci_low']:4.1f}, {100 * s['ci_high']:5.1f}]  "
            f"{100 * r['outcome']['rate']:6.1f}%     {100 * r['manner']['rate']:6.1f}%    "
            f"{f['outcome_only']:>5} /{f['manner_only']:>5} /{f['both']:>5}          {top}"
        )
    lines.append(
        f"macro mean over verbs: {100 * report['overall']['macro_success']:.1f}%; 95% Wilson intervals"
    )
    return "\n".join(lines)


def plot_report(report: dict[str, Any], path: str | Path) -> None:
    """Per-verb (and overall) success, outcome-ok and manner-ok rates with Wilson intervals, as a PNG."""
    names = [*report["verbs"], "overall"]
    rows = [*report["verbs"].values(), report["overall"]]
    series = {label: [r[key] for r in rows] for key, label in
              (("success", "success"), ("outcome", "outcome ok"), ("manner", "manner ok"))}  # fmt: skip
    title = f"salt_synthetic closed loop, {report['overall']['episodes']} episodes"
    plot_rates(names, series, title, path)


@dataclass
class ClosedLoopReportConfig:
    """Where lerobot-eval wrote its results."""

    # lerobot-eval's --output_dir (holding eval_info.json); the report is written beside it.
    eval_dir: Path
    # The env's --env.episode_log (default: <eval_dir>/episodes.jsonl).
    episode_log: Path | None = None


def closed_loop_report(cfg: ClosedLoopReportConfig) -> dict:
    """Summarize a run into ``closed_loop_report.json`` and ``closed_loop_success.png`` in ``eval_dir``."""
    info = read_eval_info(cfg.eval_dir)
    log = Path(cfg.episode_log) if cfg.episode_log else Path(cfg.eval_dir) / EPISODE_LOG
    report = summarize_closed_loop(info, read_episode_log(log))
    write_report(report, Path(cfg.eval_dir) / "closed_loop_report.json")
    plot_report(report, Path(cfg.eval_dir) / "closed_loop_success.png")
    logging.info("\n%s", format_report(report))
    return report


def main() -> None:
    """Console entry point ``lerobot-salt-closed-loop-report``."""
    from lerobot.configs import parser
    from lerobot.utils.utils import init_logging

    from lerobot_salt.scripts import run_cli

    init_logging()
    run_cli(parser.wrap()(closed_loop_report))


if __name__ == "__main__":
    main()
