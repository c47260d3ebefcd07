"""The generator's scripts as the env's expert, and the measurement of what the success checks accept.

An env episode ``k`` of a verb is :func:`lerobot_salt.data.synthetic.plan_episode` drawn from
``episode_rng(eval_seed, k)``; its scripted actions are the expert, which idles (zero pose delta, gripper
command held) after its script until the horizon. :func:`measure` runs, for every verb:

- the verb's own expert (should succeed);
- each motion-only sibling's expert in this verb's scene (``plan_episode(..., script_verb=sibling)``), judged
  as this verb (should fail: only the manner tells them apart);
- a zero policy (all-zero actions) and a random policy (uniform in BridgeV2's action bounds, gripper command
  0 or 1 at random) (should fail).

Command (the table in docs/closed_loop.md)::

    python -m lerobot_salt.envs.synthetic.expert --episodes_per_verb=200 --output=outputs/closed_loop_expert.json
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Callable

import numpy as np

from lerobot_salt.data.synthetic import EVAL_SEED, episode_rng, plan_episode
from lerobot_salt.envs.synthetic.episodes import HORIZON, expert_actions, gripper_noise, siblings
from lerobot_salt.envs.synthetic.success import CHECKS, judge, trajectory_features
from lerobot_salt.envs.synthetic.world import World

# BridgeV2 robot action bounds, used by the random policy.
RANDOM_LOW = np.array([-0.05, -0.05, -0.05, -0.25, -0.25, -0.25])
RANDOM_HIGH = -RANDOM_LOW

Policy = Callable[[int, np.ndarray], np.ndarray]  # (step, observed state (7,)) -> action (7,)


logger = logging.getLogger(__name__)


def run_policy(plan: dict, policy: Policy, noise: np.ndarray, horizon: int = HORIZON) -> World:
    """Execute ``policy`` in the plan's world for ``horizon`` steps."""
    world = World(plan["scene"], plan["start"], noise)
    for t in range(horizon):
        world.step(policy(t, world.observed_state()))
    return world


def zero_policy(t: int, state: np.ndarray) -> np.ndarray:
    """All-zero actions: the EE stays put and the gripper closes."""
    return np.zeros(7)


def random_policy(seed: int) -> Policy:
    """Uniform actions in BridgeV2's bounds, gripper command 0 or 1 at random."""
    rng = np.random.default_rng(seed)

    def act(t: int, state: np.ndarray) -> np.ndarray:
        return np.concatenate([rng.uniform(RANDOM_LOW, RANDOM_HIGH), [float(rng.integers(0, 2))]])

    return act


def replay(actions: np.ndarray) -> Policy:
    """The policy that plays ``actions`` (T, 7) open loop."""
    return lambda t, state: actions[t]


def measure(
    verbs: list[str], episodes: int, eval_seed: int = EVAL_SEED, horizon: int = HORIZON
) -> dict[str, dict]:
    """Success rates per verb of its expert, its siblings' experts, the zero and the random policy.

    Returns:
        ``{verb: {"expert": {...}, "sibling:<v>": {...}, "zero": {...}, "random": {...}}}``, each with
        ``episodes``, ``success`` (rate), ``failed`` ({check: count}) and, for the expert, ``features``
        (per-feature min / 5% / median / 95% / max over its episodes).
    """
    out: dict[str, dict] = {}
    for verb in verbs:
        runs: dict[str, list[dict]] = {}
        feats: list[dict] = []
        for k in range(episodes):
            plan = plan_episode(episode_rng(eval_seed, k), verb)
            noise = gripper_noise(plan, eval_seed, k, horizon)
            sc = plan["scene"]
            world = run_policy(plan, replay(expert_actions(plan, horizon)), noise, horizon)
            runs.setdefault("expert", []).append(judge(verb, world.traj, sc))
            feats.append(trajectory_features(world.traj, sc))
            for sib in siblings(verb):
                splan = plan_episode(episode_rng(eval_seed, k), verb, script_verb=sib)
                sworld = run_policy(splan, replay(expert_actions(splan, horizon)), noise, horizon)
                runs.setdefault(f"sibling:{sib}", []).append(judge(verb, sworld.traj, splan["scene"]))
            runs.setdefault("zero", []).append(
                judge(verb, run_policy(plan, zero_policy, noise, horizon).traj, sc)
            )
            rand = run_policy(plan, random_policy(k), noise, horizon)
            runs.setdefault("random", []).append(judge(verb, rand.traj, sc))
        out[verb] = {name: _rate(results) for name, results in runs.items()}
        out[verb]["expert"]["features"] = {
            key: [round(float(np.quantile([f[key] for f in feats], q)), 4) for q in (0, 0.05, 0.5, 0.95, 1)]
            for key in feats[0]
        }
    return out


def noise_sweep(
    verbs: list[str], episodes: int, sigmas: list[float], eval_seed: int = EVAL_SEED, horizon: int = HORIZON
) -> dict[str, dict[float, float]]:
    """Success of the expert with i.i.d. Gaussian noise added to its pose deltas, per verb and noise level.

    ``sigma`` is the std (m) of the noise on each translation delta per step; rotations get ``5 * sigma`` rad
    (the generator's own pose-noise ratio). The expert is open loop, so the noise accumulates (a random walk:
    ~``sigma * sqrt(t)`` after t steps): how precisely a policy must act for the checks to pass.
    """
    out: dict[str, dict[float, float]] = {}
    for verb in verbs:
        out[verb] = {}
        for sigma in sigmas:
            wins = 0
            for k in range(episodes):
                plan = plan_episode(episode_rng(eval_seed, k), verb)
                actions = expert_actions(plan, horizon).copy()
                rng = np.random.default_rng([eval_seed, k, 3])
                actions[:, :6] += (
                    rng.normal(0.0, 1.0, size=(horizon, 6)) * sigma * np.array([1.0] * 3 + [5.0] * 3)
                )
                world = run_policy(plan, replay(actions), gripper_noise(plan, eval_seed, k, horizon), horizon)
                wins += judge(verb, world.traj, plan["scene"])["success"]
            out[verb][sigma] = wins / episodes
    return out


def format_noise_sweep(result: dict[str, dict[float, float]]) -> str:
    """The noise sweep as a Markdown table (success % per verb and noise std)."""
    sigmas = list(next(iter(result.values())))
    lines = ["| verb | " + " | ".join(f"σ {1000 * s:g} mm" for s in sigmas) + " |",
             "| --- |" + " ---: |" * len(sigmas)]  # fmt: skip
    for verb, row in result.items():
        lines.append(f"| {verb} | " + " | ".join(f"{100 * row[s]:.0f}" for s in sigmas) + " |")
    mean = {s: np.mean([row[s] for row in result.values()]) for s in sigmas}
    lines.append("| mean | " + " | ".join(f"{100 * mean[s]:.1f}" for s in sigmas) + " |")
    return "\n".join(lines)


def _rate(results: list[dict]) -> dict:
    failed: dict[str, int] = {}
    for r in results:
        for name in r["failed"]:
            failed[name] = failed.get(name, 0) + 1
    return {
        "episodes": len(results),
        "success": sum(r["success"] for r in results) / len(results),
        "failed": dict(sorted(failed.items(), key=lambda kv: -kv[1])),
    }


def format_measurement(result: dict[str, dict]) -> str:
    """The measurement as a Markdown table: success (%) of the expert, each sibling's expert, zero, random."""
    lines = [
        "| verb | n | expert | siblings' experts judged as this verb | zero | random |",
        "| --- | ---: | ---: | --- | ---: | ---: |",
    ]
    for verb, r in result.items():
        sibs = ", ".join(
            f"{name.split(':', 1)[1]} {100 * v['success']:.1f}"
            for name, v in r.items()
            if name.startswith("sibling:")
        )
        lines.append(
            f"| {verb} | {r['expert']['episodes']} | {100 * r['expert']['success']:.1f} | {sibs or '-'} | "
            f"{100 * r['zero']['success']:.1f} | {100 * r['random']['success']:.1f} |"
        )
    return "\n".join(lines)


def format_check_tables(result: dict[str, dict]) -> str:
    """One Markdown table per verb: its checks, thresholds and the expert's measured feature quantiles."""
    out = []
    for verb, r in result.items():
        feats = r["expert"]["features"]
        out += [f"#### {verb}", "", "| check | part | feature | pass if | expert min / 5% / median / 95% / max | why |",
                "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
        for c in CHECKS[verb]:
            q = " / ".join(f"{v:g}" for v in feats[c.feature])
            threshold = bool(c.threshold) if c.op == "==" else c.threshold
            out.append(f"| {c.name} | {c.part} | `{c.feature}` | {c.op} {threshold} | {q} | {c.why} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    """``python -m lerobot_salt.envs.synthetic.expert``: print (and save) the measurement table."""
    from lerobot_salt.atomic import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes_per_verb", type=int, default=50)
    parser.add_argument(
        "--verbs", default="all", help="comma-separated verbs, or 'all' (every verb with checks)"
    )
    parser.add_argument("--eval_seed", type=int, default=EVAL_SEED)
    parser.add_argument("--output", default=None, help="write the full result (JSON) here")
    parser.add_argument("--tables", action="store_true", help="also print one check table per verb")
    parser.add_argument(
        "--noise_sweep",
        default="",
        help="comma-separated noise stds (m) on the expert's deltas, e.g. 0.001,0.003",
    )
    args = parser.parse_args(argv)
    from lerobot_salt.envs.synthetic.env import resolve_verbs

    verbs = list(CHECKS) if args.verbs == "all" else resolve_verbs(args.verbs.split(","))
    start = time.perf_counter()
    result = measure(verbs, args.episodes_per_verb, args.eval_seed)
    took = time.perf_counter() - start
    footer = f"({args.episodes_per_verb} episodes per verb, eval seed {args.eval_seed}, {took:.0f} s)"
    text = format_measurement(result) + "\n" + footer
    if args.tables:
        text += "\n\n" + format_check_tables(result)
    if args.noise_sweep:
        sigmas = [float(x) for x in args.noise_sweep.split(",")]
        sweep = noise_sweep(verbs, args.episodes_per_verb, sigmas, args.eval_seed)
        text += "\n\nExpert with Gaussian noise on its pose deltas (success %):\n" + format_noise_sweep(sweep)
        result = {
            **result,
            "noise_sweep": {v: {str(s): r for s, r in row.items()} for v, row in sweep.items()},
        }
    print(text)  # noqa: T201  (the CLI's output)
    if args.output:
        atomic_write_json(args.output, result)


if __name__ == "__main__":
    main()
