"""Closed-loop ladder in the ``salt_synthetic`` env: expert -> normalization -> tokenizer -> trained policies.

Two parts, one table (success per rung with 95% Wilson intervals, per verb and overall, and a Fisher exact
test between any two rungs measured on the same episodes):

1. the open-loop ceilings (:mod:`lerobot_salt.envs.synthetic.replay`): the scripted expert as is; its chunks
   through the action normalization only (the first tokenizer's bounds: q01/q99 clipping by default); through each tokenizer (what a policy that
   predicted every token right would execute);
2. trained policies: the per-episode logs (``--env.episode_log``) of ``lerobot-eval --env.type=salt_synthetic``
   runs, given as ``name=path/to/episodes.jsonl``.

    OMP_NUM_THREADS=1 python benchmarks/closed_loop.py --out=outputs/closed_loop --episodes_per_verb=20 \\
        --tokenizers='{salt: outputs/tok/salt/tokenizer, vqvae: outputs/tok/vqvae/tokenizer}' \\
        --policies='{salt_policy: outputs/eval/salt/episodes.jsonl}'

Writes ``ladder.json`` and ``ladder.md`` into ``--out``.
"""

import json
import logging
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus
from scipy.stats import fisher_exact

from lerobot_salt.atomic import atomic_write_json, atomic_write_text
from lerobot_salt.envs.simpler_report import success_rate
from lerobot_salt.envs.synthetic.env import ENV_VERBS, resolve_verbs
from lerobot_salt.envs.synthetic.replay import replay_success
from lerobot_salt.tokenizers.base import ActionTokenizer


@dataclass
class LadderConfig:
    # Output directory (ladder.json, ladder.md).
    out: Path = Path("outputs/closed_loop")
    # Evaluation episodes per verb for the replay rungs (episode ids 0..N-1 of the env's EVAL_SEED).
    episodes_per_verb: int = 20
    # Verbs ("all" = every verb of the env).
    verbs: list[str] = field(default_factory=lambda: ["all"])
    # Tokenizers to replay through: name -> saved tokenizer directory. The first one's statistics give the
    # "normalization" rung.
    tokenizers: dict[str, str] = field(default_factory=dict)
    # Trained policies: name -> the episodes.jsonl a lerobot-eval run wrote (--env.episode_log).
    policies: dict[str, str] = field(default_factory=dict)


def policy_successes(path: str) -> dict[str, dict[int, bool]]:
    """``verb -> episode id -> success`` from a lerobot-eval episode log (the last record of an id wins)."""
    out: dict[str, dict[int, bool]] = defaultdict(dict)
    for line in Path(path).read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            out[row["verb"]][int(row["episode_id"])] = bool(row["success"])
    return out


def rung_row(name: str, per_verb: dict[str, dict[int, bool]], verbs: list[str]) -> dict:
    """Per-verb and pooled success (with Wilson intervals) of one rung."""
    row = {"rung": name, "verbs": {}}
    pooled = []
    for verb in verbs:
        values = list(per_verb.get(verb, {}).values())
        if values:
            row["verbs"][verb] = asdict(success_rate(int(sum(values)), len(values)))
            pooled += values
    row["overall"] = asdict(success_rate(int(sum(pooled)), len(pooled)))
    return row


def fisher(a: dict[str, dict[int, bool]], b: dict[str, dict[int, bool]]) -> dict:
    """Two-sided Fisher exact test of two rungs on the episodes both measured."""
    pairs = [(a[v][i], b[v][i]) for v in a if v in b for i in a[v] if i in b[v]]
    sa, sb = sum(x for x, _ in pairs), sum(y for _, y in pairs)
    n = len(pairs)
    _, p = fisher_exact([[sa, n - sa], [sb, n - sb]])
    return {"episodes": n, "successes": [sa, sb], "p_value": float(p)}


def format_ladder(rows: list[dict], verbs: list[str]) -> str:
    """The ladder as Markdown: one row per rung, overall then each verb (success % and its interval)."""
    head = "| rung | overall (95% CI) | " + " | ".join(verbs) + " |"
    lines = [head, "|" + "---|" * (2 + len(verbs))]
    for row in rows:
        o = row["overall"]
        cells = [
            f"{100 * o['rate']:.1f} [{100 * o['ci_low']:.1f}, {100 * o['ci_high']:.1f}] (n={o['episodes']})"
        ]
        cells += [f"{100 * row['verbs'][v]['rate']:.0f}" if v in row["verbs"] else "-" for v in verbs]
        lines.append(f"| {row['rung']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(cfg: LadderConfig) -> dict:
    verbs = resolve_verbs(cfg.verbs) if cfg.verbs != ["all"] else list(ENV_VERBS)
    episodes = range(cfg.episodes_per_verb)
    rungs: dict[str, dict[str, dict[int, bool]]] = {}
    timings = {}
    tokenizers = {name: ActionTokenizer.from_pretrained(path) for name, path in cfg.tokenizers.items()}
    plan = [("expert", "expert", None)]
    if tokenizers:
        first = next(iter(tokenizers.values()))
        q = first.config.stats_quantile
        bounds = "min/max" if q == 0 else f"q{100 * q:02g}/q{100 * (1 - q):02g} clip"
        plan.append((f"normalization ({bounds})", "normalization", first))
        plan += [(f"tokenizer {name}", "tokenizer", tok) for name, tok in tokenizers.items()]
    for name, mode, tok in plan:
        start = time.perf_counter()
        rungs[name] = {}
        for verb in verbs:
            result = replay_success(verb, episodes, mode=mode, tokenizer=tok)
            rungs[name][verb] = dict(zip(episodes, result.successes, strict=True))
        timings[name] = time.perf_counter() - start
        logging.info("%s: %.1f s", name, timings[name])
    for name, path in cfg.policies.items():
        rungs[f"policy {name}"] = policy_successes(path)
    rows = [rung_row(name, per_verb, verbs) for name, per_verb in rungs.items()]
    names = list(rungs)
    tests = {f"{a} vs {b}": fisher(rungs[a], rungs[b]) for i, a in enumerate(names) for b in names[i + 1 :]}
    result = {"config": {k: str(v) for k, v in vars(cfg).items()}, "rungs": rows, "fisher": tests,
              "replay_seconds": timings}  # fmt: skip
    cfg.out.mkdir(parents=True, exist_ok=True)
    table = format_ladder(rows, verbs)
    atomic_write_json(cfg.out / "ladder.json", result)
    atomic_write_text(cfg.out / "ladder.md", table + "\n")
    print(table)
    for pair, test in tests.items():
        print(f"Fisher {pair}: {test['successes']} of {test['episodes']}, p = {test['p_value']:.3g}")
    return result


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main(draccus.parse(LadderConfig))
