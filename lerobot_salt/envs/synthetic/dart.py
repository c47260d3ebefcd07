r"""Corrective demonstrations for the synthetic world: a closed-loop tracking expert executed with DART noise.

The generator's expert is an open-loop script (:func:`lerobot_salt.data.synthetic.plan_episode`): a policy
trained on it only ever sees the states the script visits, and drifts away from them once it acts itself
(docs/closed_loop.md, "The ladder"). DART (Laskey et al. 2017) shows the learner the states near the expert's
path together with the action that corrects them: execute the expert's action plus noise, record the clean
action with the observation actually seen.

**The tracking expert** (:class:`TrackingExpert`). The reference is the scripted episode executed in the
world: EE poses ``ref[0..T]`` (the poses of the dataset episode of the same seed). The world integrates an
action by ``pose += a[:6]`` (translation clamped to the workspace box; roll, pitch, yaw are added as they are,
:mod:`lerobot_salt.envs.synthetic.world`), so from the actual pose ``ee[t]`` the action that brings the EE
back to the reference at ``t + 1`` is ``a[t] + (ref[t] - ee[t])`` with ``a[t]`` the script's own delta (it is
``ref[t+1] - ee[t]`` wherever the script's step is not clamped), the gripper command as planned. It is clipped
per pose dimension to the action bounds of the data (the min / max of the scripted actions of every episode
of the dataset, and 0), which always contain the script's own action: on the script's path the correction
is exactly 0.0 and the expert's action is the dataset's, bit for bit. After its script the expert idles (zero
delta, last command) like the env's, holding the reference's final pose.

**DART** (:func:`dart_episode`). The executed action is the clean one plus i.i.d. Gaussian noise on every
step of the episode, std ``xyz`` (m) on each translation and ``rot`` (rad) on each rotation, the gripper
command never perturbed; the world's observation of that frame, the thing's pose and the CLEAN action are
recorded, so the EE visits states one noise kick away from the plan and the label steers it back. The run
continues, noise-free, to the env's 60-step horizon and is judged like an env episode
(:func:`lerobot_salt.envs.synthetic.success.judge`). The noise comes from its own stream,
``default_rng([seed, episode, DART_STREAM, draw])``, so the plan (scene, instruction, gripper noise) is
the plain dataset's episode of the same seed.

``lerobot-salt-make-dataset --dart_xyz=0.003 --dart_rot=0.02`` (``SyntheticConfig.dart_*``) writes such a
dataset, the synthetic schema unchanged; ``--dart_success_only=true`` keeps only episodes whose noisy run
succeeds, drawing new noise up to ``--dart_tries`` times, else writing the noise-free demonstration (counted
in ``meta/synthetic.json``'s ``dart``). Measurement (docs/closed_loop.md, "Corrective demonstrations")::

    python -m lerobot_salt.envs.synthetic.dart --num_episodes=2000 --episodes_per_verb=10 \
        --levels=0.002:0.01,0.003:0.02,0.006:0.04
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from lerobot_salt.data.schema import ACTION_KEY, STATE_KEY
from lerobot_salt.envs.synthetic.episodes import HORIZON, expert_actions, gripper_noise
from lerobot_salt.envs.synthetic.expert import run_policy
from lerobot_salt.envs.synthetic.success import judge
from lerobot_salt.envs.synthetic.world import run_actions, world_state

if TYPE_CHECKING:
    from lerobot_salt.data.synthetic import SyntheticConfig

# The DART noise's random stream: default_rng([seed, episode, DART_STREAM, draw]) (the env uses [seed, k, 1]
# for its extra gripper noise, [seed, k, 2] for instruction files, the noise sweep [seed, k, 3]).
DART_STREAM = 5


def action_bounds(plans: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Per pose dimension, the min and max (6,) float64 of the plans' scripted actions, widened to contain 0."""
    actions = np.concatenate([np.asarray(p[ACTION_KEY], dtype=np.float64)[:, :6] for p in plans])
    return np.minimum(actions.min(axis=0), 0.0), np.maximum(actions.max(axis=0), 0.0)


def dart_horizon(plan: dict) -> int:
    """Steps a collected episode is run for before it is judged: the env's horizon (or the plan's length)."""
    return max(HORIZON, len(plan[ACTION_KEY]))


class TrackingExpert:
    """The closed-loop expert of one plan: ``(step, observed state) -> action`` (7,) float32.

    Args:
        plan: :func:`lerobot_salt.data.synthetic.plan_episode`'s output.
        low: (6,) lower pose action bounds (:func:`action_bounds`); must contain the plan's own actions.
        high: (6,) upper pose action bounds.
        horizon: steps (the script, then idle).
    """

    def __init__(self, plan: dict, low: np.ndarray, high: np.ndarray, horizon: int | None = None):
        horizon = horizon or dart_horizon(plan)
        self.script = expert_actions(plan, horizon)  # (H, 7) float64 of the float32 plan, then idle
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        inside = (self.script[:, :6] >= self.low) & (self.script[:, :6] <= self.high)
        if not inside.all():
            t, d = np.argwhere(~inside)[0]
            raise ValueError(
                f"action bounds [{self.low[d]}, {self.high[d]}] of dimension {d} exclude the plan's own "
                f"action {self.script[t, d]} at step {t}: bounds must come from the data's actions"
            )
        # The reference: the script executed in the world (the dataset episode's poses), frames 0..H.
        self.ref = np.array(run_actions(plan["scene"], plan["start"], self.script).traj.ee)
        self.clipped = 0  # pose action components the bounds changed, over every call

    def __call__(self, t: int, state: np.ndarray) -> np.ndarray:
        """The action at step ``t`` from the observed state (its pose dims are the EE pose)."""
        raw = self.script[t, :6] + (self.ref[t] - np.asarray(state[:6], np.float64))
        pose = np.clip(raw, self.low, self.high)
        self.clipped += int((pose != raw).sum())
        return np.concatenate([pose, self.script[t, 6:]]).astype(np.float32)


def dart_episode(
    plan: dict,
    xyz: float,
    rot: float,
    rng: np.random.Generator,
    low: np.ndarray,
    high: np.ndarray,
    noise: np.ndarray,
) -> dict:
    """The plan executed by the tracking expert with DART noise on its ``F`` recorded steps, then judged.

    Args:
        plan: the episode's plan (``F`` scripted steps).
        xyz: noise std (m) on each translation delta.
        rot: noise std (rad) on each rotation delta.
        rng: the noise stream (``F`` x 6 normal draws, taken up front).
        low: (6,) lower pose action bounds.
        high: (6,) upper pose action bounds.
        noise: the measured opening's noise per frame, at least horizon + 1 values.

    Returns:
        the plan's keys with ``observation.state`` (F, 7) float32 (what the world showed at each recorded
        frame), ``action`` (F, 7) float32 (the clean tracking actions), ``object`` (F, 5) float32, and
        ``verdict`` (:func:`judge` of the executed run at the horizon), ``executed`` (F, 7) float64 (what was
        executed), ``reference`` (F + 1, 6) (the script's poses), ``clipped`` (pose components the bounds
        changed on the recorded steps).
    """
    steps = len(plan[ACTION_KEY])
    expert = TrackingExpert(plan, low, high)
    kicks = rng.normal(0.0, 1.0, size=(steps, 6)) * np.array([xyz] * 3 + [rot] * 3)
    clean, executed = [], []
    clipped = [0]  # the expert's clip count after the last recorded step

    def act(t: int, state: np.ndarray) -> np.ndarray:
        action = expert(t, state)
        out = action.astype(np.float64)
        if t < steps:
            out[:6] += kicks[t]
            clean.append(action)
            executed.append(out)
            clipped[0] = expert.clipped
        return out

    world = run_policy(plan, act, noise, len(expert.script))
    traj = world.traj
    state = [
        world_state(ee, g, n) for ee, g, n in zip(traj.ee[:steps], traj.grip[:steps], noise, strict=False)
    ]
    return {
        **plan,
        STATE_KEY: np.array(state, dtype=np.float32),
        ACTION_KEY: np.array(clean, dtype=np.float32),
        "object": np.array(traj.obj[:steps], dtype=np.float32),
        "verdict": judge(plan["verb"], traj, plan["scene"]),
        "executed": np.array(executed),
        "reference": expert.ref[: steps + 1],
        "clipped": clipped[0],
    }


def dart_rng(seed: int, episode: int, draw: int = 0) -> np.random.Generator:
    """The DART noise stream of a dataset episode's ``draw``-th attempt."""
    return np.random.default_rng([seed, episode, DART_STREAM, draw])


def collect_episodes(
    cfg: SyntheticConfig, verbs: Sequence[str], progress: Callable[[], None] | None = None
) -> tuple[list[dict], dict]:
    """Every episode of ``cfg`` (verbs ``verbs``) collected by the tracking expert with ``cfg.dart_*`` noise.

    Episode ``i`` is the plan of ``episode_rng(cfg.seed, i)`` (the plain dataset's episode ``i``). With
    ``cfg.dart_success_only``, an episode whose noisy run fails is re-run with new noise (draw 1, 2, ...) up
    to ``cfg.dart_tries`` runs; if none succeeds, its noise-free run (the scripted demonstration) is kept.

    Returns:
        the episodes (unrendered: :func:`dart_episode`'s keys but ``executed``, ``reference``, ``clipped``) and
        the summary written to ``meta/synthetic.json``'s ``dart``: settings, action bounds, per verb episodes /
        first-run successes / re-run (first run failed, with ``success_only``) / written noise-free, and per
        episode the kept draw (-1: noise-free) and whether its run succeeded.
    """
    from lerobot_salt.data.synthetic import episode_rng, plan_episode

    plans = [plan_episode(episode_rng(cfg.seed, i), v, cfg) for i, v in enumerate(verbs)]
    low, high = action_bounds(plans)
    tries = cfg.dart_tries if cfg.dart_success_only else 1
    episodes, kept_draw, success = [], [], []
    per_verb: dict[str, dict[str, int]] = {}
    for i, plan in enumerate(plans):
        noise = gripper_noise(plan, cfg.seed, i, dart_horizon(plan))
        row = per_verb.setdefault(plan["verb"], {"episodes": 0, "first_run_success": 0, "redrawn": 0,
                                                 "noise_free": 0})  # fmt: skip
        row["episodes"] += 1
        draw = 0
        ep = dart_episode(plan, cfg.dart_xyz, cfg.dart_rot, dart_rng(cfg.seed, i, 0), low, high, noise)
        row["first_run_success"] += int(ep["verdict"]["success"])
        while cfg.dart_success_only and not ep["verdict"]["success"]:
            draw += 1
            if draw >= tries:
                draw = -1
                ep = dart_episode(plan, 0.0, 0.0, dart_rng(cfg.seed, i, 0), low, high, noise)
                row["noise_free"] += 1
                break
            ep = dart_episode(plan, cfg.dart_xyz, cfg.dart_rot, dart_rng(cfg.seed, i, draw), low, high, noise)
        row["redrawn"] += int(draw != 0)
        for key in ("executed", "reference", "clipped"):
            ep.pop(key)
        episodes.append(ep)
        kept_draw.append(draw)
        success.append(bool(ep["verdict"]["success"]))
        if progress is not None:
            progress()
    n = len(episodes)
    meta = {
        "xyz": cfg.dart_xyz, "rot": cfg.dart_rot, "success_only": cfg.dart_success_only, "tries": tries,
        "noise_stream": f"default_rng([seed, episode, {DART_STREAM}, draw])",
        "action_bounds": {"low": low.tolist(), "high": high.tolist()},
        "first_run_success": round(sum(r["first_run_success"] for r in per_verb.values()) / n, 4),
        "kept_success": round(sum(success) / n, 4),
        "per_verb": per_verb, "episode_draw": kept_draw, "episode_success": success,
    }  # fmt: skip
    return episodes, meta


# ------------------------------------------------------------------------------------------- measurement


def measure(
    cfg: SyntheticConfig, verbs: Sequence[str], episodes: int, levels: Sequence[tuple[float, float]]
) -> dict[str, dict[str, dict]]:
    """Success of the executed noisy expert per verb and noise level, on the episodes of dataset ``cfg``.

    The first ``episodes`` episodes of each verb of the dataset ``cfg`` describes (its seed, verb order and
    action bounds: the episodes and labels its DART version would record), each run once per level with the
    first noise draw. Also per level: the share of recorded pose action components the bounds clipped, and the
    mean distance (m) of the recorded EE position from the script's.

    Returns:
        ``{verb: {"<xyz>:<rot>": {"episodes", "success", "failed": {check: count}, "clipped", "deviation"}}}``.
    """
    from lerobot_salt.data.synthetic import episode_rng, episode_verbs, plan_episode

    order = episode_verbs(cfg)
    plans = [plan_episode(episode_rng(cfg.seed, i), v, cfg) for i, v in enumerate(order)]
    low, high = action_bounds(plans)
    out: dict[str, dict[str, dict]] = {}
    for verb in verbs:
        ids = [i for i, v in enumerate(order) if v == verb][:episodes]
        out[verb] = {}
        for xyz, rot in levels:
            wins, failed, clipped, dims, dev = 0, {}, 0, 0, []
            for i in ids:
                plan = plans[i]
                noise = gripper_noise(plan, cfg.seed, i, dart_horizon(plan))
                ep = dart_episode(plan, xyz, rot, dart_rng(cfg.seed, i), low, high, noise)
                wins += ep["verdict"]["success"]
                for name in ep["verdict"]["failed"]:
                    failed[name] = failed.get(name, 0) + 1
                clipped += ep["clipped"]
                dims += ep[ACTION_KEY][:, :6].size
                dev.append(np.linalg.norm(ep[STATE_KEY][:, :3] - ep["reference"][:-1, :3], axis=1).mean())
            out[verb][f"{xyz:g}:{rot:g}"] = {
                "episodes": len(ids), "success": wins / max(len(ids), 1),
                "failed": dict(sorted(failed.items(), key=lambda kv: -kv[1])),
                "clipped": clipped / max(dims, 1), "deviation": float(np.mean(dev)) if dev else 0.0,
            }  # fmt: skip
    return out


def format_measurement(result: dict[str, dict[str, dict]]) -> str:
    """Success % per verb (rows) and noise level (columns), a mean row and the most failed checks."""
    levels = list(next(iter(result.values())))
    head = [f"xyz {1000 * float(lv.split(':')[0]):g} mm, rot {lv.split(':')[1]} rad" for lv in levels]
    lines = ["| verb | " + " | ".join(head) + " |", "| --- |" + " ---: |" * len(levels)]
    for verb, row in result.items():
        lines.append(f"| {verb} | " + " | ".join(f"{100 * row[lv]['success']:.0f}" for lv in levels) + " |")
    mean = [np.mean([row[lv]["success"] for row in result.values()]) for lv in levels]
    lines.append("| mean | " + " | ".join(f"**{100 * m:.1f}**" for m in mean) + " |")
    dev = [np.mean([row[lv]["deviation"] for row in result.values()]) for lv in levels]
    lines.append("| mean EE distance to the plan (mm) | " + " | ".join(f"{1000 * d:.1f}" for d in dev) + " |")
    clip = [np.mean([row[lv]["clipped"] for row in result.values()]) for lv in levels]
    lines.append("| clipped pose actions (%) | " + " | ".join(f"{100 * c:.2f}" for c in clip) + " |")
    for lv, h in zip(levels, head, strict=True):
        total: dict[str, int] = {}
        for row in result.values():
            for name, count in row[lv]["failed"].items():
                total[name] = total.get(name, 0) + count
        top = ", ".join(f"{n} {c}" for n, c in sorted(total.items(), key=lambda kv: -kv[1])[:5])
        lines.append(f"\n{h}: failed checks {top or '-'}")
    return "\n".join(lines)


def parse_levels(text: str) -> list[tuple[float, float]]:
    """``"0.002:0.01,0.003:0.02"`` -> [(0.002, 0.01), (0.003, 0.02)] (xyz m : rot rad), each >= 0 and finite."""
    levels = []
    for item in text.split(","):
        parts = item.split(":")
        try:
            xyz, rot = (float(parts[0]), float(parts[1])) if len(parts) == 2 else (None, None)
        except ValueError:
            xyz = rot = None
        if xyz is None or not (np.isfinite(xyz) and np.isfinite(rot) and xyz >= 0 and rot >= 0):
            raise ValueError(f"--levels: {item!r} is not 'xyz:rot' with two finite numbers >= 0 (m:rad)")
        levels.append((xyz, rot))
    return levels


def main(argv: list[str] | None = None) -> None:
    """``python -m lerobot_salt.envs.synthetic.dart``: the executed noisy expert's success table."""
    from lerobot_salt.atomic import atomic_write_json
    from lerobot_salt.envs.synthetic.env import resolve_verbs
    from lerobot_salt.envs.synthetic.success import CHECKS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes_per_verb", type=int, default=10)
    parser.add_argument("--verbs", default="all", help="comma-separated verbs, or 'all'")
    parser.add_argument("--levels", default="0.002:0.01,0.003:0.02,0.006:0.04", help="xyz:rot,... (m:rad)")
    parser.add_argument(
        "--num_episodes", type=int, default=2000, help="the dataset's size (its verb order, bounds)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the dataset's (training) seed")
    parser.add_argument("--output", default=None, help="write the full result (JSON) here")
    args = parser.parse_args(argv)
    try:
        levels = parse_levels(args.levels)
        if args.episodes_per_verb < 1:
            raise ValueError(f"--episodes_per_verb must be >= 1, got {args.episodes_per_verb}")
        from lerobot_salt.data.synthetic import SyntheticConfig

        cfg = SyntheticConfig(num_episodes=args.num_episodes, seed=args.seed)  # refuses the evaluation seed
        verbs = list(CHECKS) if args.verbs == "all" else resolve_verbs(args.verbs.split(","))
    except ValueError as e:
        parser.error(str(e))
    start = time.perf_counter()
    result = measure(cfg, verbs, args.episodes_per_verb, levels)
    took = time.perf_counter() - start
    print(format_measurement(result))  # noqa: T201  (the CLI's output)
    print(  # noqa: T201
        f"(the first {args.episodes_per_verb} episodes per verb of the {args.num_episodes}-episode seed-{args.seed} "
        f"dataset, {took:.0f} s)"
    )
    if args.output:
        atomic_write_json(args.output, result)


if __name__ == "__main__":
    main()
