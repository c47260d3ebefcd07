"""Per-verb success of an executed episode: the outcome AND the manner the verb names.

:func:`trajectory_features` measures an executed :class:`~lerobot_salt.envs.synthetic.world.Trajectory` (what
happened to the manipulated thing, and how the EE moved while it happened); :func:`judge` applies the verb's
checks (``CHECKS``), each an ``outcome`` (where the thing ended up) or a ``manner`` (how it got there: grasped
or not, carry and release height, speed profile, oscillation, rotation axis) check. An episode succeeds when
every check of its verb passes; the result names the checks that failed.

The thresholds sit between the ranges the generator's scripts draw for each verb (``synthetic_motion``), and
are checked against measured expert statistics in docs/closed_loop.md (``python -m
lerobot_salt.envs.synthetic.expert --tables``). Within a motion-only group the checks exclude each other (carry
height ranges, grasped or not, side push or pressing on top, pile or rigid object, rolled or yawed), so one
executed trajectory passes at most one verb of its group: a policy that ignores the instruction cannot beat
chance among the verbs whose scenes look alike.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

import numpy as np

from lerobot_salt.data.synthetic_scene import Scene, as_scene
from lerobot_salt.envs.synthetic.world import Trajectory, rest_height

# Steps where the thing moves faster than this (m/step) count as its transport.
MOVING_SPEED = 0.002
# The stroke of a speed profile: from the first to the last step at >= this fraction of the peak speed.
STROKE_FRACTION = 0.4
# Lateral EE velocity (m/step) below this is not counted in oscillation reversals (as motion_features does).
LATERAL_MIN = 0.004
# The thing is "on the goal" within this horizontal distance (m) of the goal's centre (plates: 4.5 cm radius,
# towels, trays and dustpans: 4 cm half side).
GOAL_RADIUS = 0.04


@dataclass(frozen=True)
class Check:
    """One condition on a feature: ``feature <op> threshold``."""

    name: str
    part: str  # "outcome" or "manner"
    feature: str
    op: str  # ">=", "<=", "==" (booleans)
    threshold: float
    why: str

    def passes(self, value: float) -> bool:
        """Whether ``value`` satisfies the check."""
        return bool({">=": operator.ge, "<=": operator.le, "==": operator.eq}[self.op](value, self.threshold))


def _c(name, part, feature, op, threshold, why) -> Check:
    return Check(name, part, feature, op, threshold, why)


_ON_GOAL = _c("on_goal", "outcome", "goal_dist", "<=", GOAL_RADIUS, "on the goal: centre within 4 cm of it")
_LET_GO = _c("released", "outcome", "held_end", "==", False, "left on the table, not held")
_GRASPED = _c("grasped", "manner", "grasped", "==", True, "the verb grasps")
_NOT_GRASPED = _c("not_grasped", "manner", "grasped", "==", False, "the verb never grasps")
_NEAR_START = _c("in_place", "outcome", "start_dist", "<=", GOAL_RADIUS, "stays where it was (within 4 cm)")

# fmt: off
CHECKS: dict[str, tuple[Check, ...]] = {
    # relocate: same start and goal distributions, told apart by the manner.
    "put": (_ON_GOAL, _LET_GO, _GRASPED,
            _c("high_carry", "manner", "carry_height", ">=", 0.095,
               "lifted high: scripts lift put 11-15 cm, move 5-8, place 3-4.5"),
            _c("dropped", "manner", "release_height", ">=", 0.04,
               "released from a height: put opens 5-7 cm up, move/place set it down (< 3 cm)")),
    "move": (_ON_GOAL, _LET_GO, _GRASPED,
             _c("moderate_carry", "manner", "carry_height", ">=", 0.05,
                "lifted 5-8 cm (scripts; measured EE max 5.1-8.4 cm; place 3.1-4.9)"),
             _c("not_high", "manner", "carry_height", "<=", 0.095, "not lifted high (put: 11-15 cm)"),
             _c("set_down", "manner", "release_height", "<=", 0.035, "set down before release"),
             _c("bell_speed", "manner", "speed_bell", ">=", 1.15,
                "min-jerk transport: middle of the stroke faster than its ends (measured >= 1.16)")),
    "place": (_ON_GOAL, _LET_GO, _GRASPED,
              _c("low_carry", "manner", "carry_height", "<=", 0.05, "kept low: 3-4.5 cm (move 5-8, put 11-15)"),
              _c("set_down", "manner", "release_height", "<=", 0.035, "set down fully before release"),
              _c("steady_speed", "manner", "speed_bell", "<=", 1.5,
                 "constant-speed transport (measured <= 1.47 in 99%; min-jerk: ~1.6)")),
    "push": (_ON_GOAL, _NOT_GRASPED,
             _c("pushed", "manner", "push_steps", ">=", 3, "moved by side contact"),
             _c("steady_speed", "manner", "speed_bell", "<=", 1.5, "slow constant-speed push (measured <= 1.44)"),
             _c("no_oscillation", "manner", "reversals", "<=", 1, "straight stroke (sweep oscillates)"),
             _c("not_on_top", "manner", "drag_steps", "<=", 1, "pushed from the side, not pressed on its top")),
    "slide": (_ON_GOAL, _NOT_GRASPED,
              _c("pressed_on_top", "manner", "drag_steps", ">=", 2, "moved by fingers pressed on its top"),
              _c("not_from_side", "manner", "push_steps", "<=", 2, "pressed on top, not pushed from the side"),
              _c("no_oscillation", "manner", "reversals", "<=", 1, "one straight stroke (sweep oscillates)"),
              _c("fast_stroke", "manner", "peak_speed", ">=", 0.017,
                 "fast stroke: peak >= 1.7 cm/step (measured slide >= 1.86; push <= 1.66)")),
    "sweep": (_ON_GOAL, _NOT_GRASPED,
              _c("ploughed", "manner", "plough_steps", ">=", 3, "moved by the fingers in the heap"),
              _c("oscillating", "manner", "reversals", ">=", 2, "lateral back-and-forth while moving it")),
    # reorient: the object ends where it started, rolled over or yawed.
    "flip": (_NEAR_START, _LET_GO, _GRASPED,
             _c("upside_down", "outcome", "cos_roll", "<=", 0.0, "rolled over: cos(roll) < 0"),
             _c("lifted", "manner", "object_lift", ">=", 0.03, "lifted to turn over (5-8 cm)"),
             _c("about_roll", "manner", "abs_yaw", "<=", 0.5, "turned about its roll axis, not its yaw")),
    "turn": (_NEAR_START, _LET_GO, _GRASPED,
             _c("yawed", "outcome", "signed_yaw", ">=", 0.5,
                "yawed >= 0.5 rad in the instructed direction (scripts: 0.8-1.6)"),
             _c("upright", "outcome", "cos_roll", ">=", 0.5, "still upright"),
             _c("in_place", "manner", "object_lift", "<=", 0.02, "turned on the table, not lifted")),
    # cloth: the grasped corner goes to the opposite corner.
    "fold": (_ON_GOAL, _LET_GO, _GRASPED,
             _c("high_arc", "manner", "carry_height", ">=", 0.045, "corner lifted over in a high arc (6-9 cm)")),
    "unfold": (_ON_GOAL, _LET_GO, _GRASPED,
               _c("low_drag", "manner", "carry_height", "<=", 0.04, "corner dragged low (< 3 cm)")),
    # the other verbs: mostly outcomes.
    "pick up": (_GRASPED, _c("held", "outcome", "held_end", "==", True, "still held at the end"),
                _c("lifted", "outcome", "object_lift", ">=", 0.05, "lifted >= 5 cm (scripts: 10-16 cm EE)")),
    "take": (_GRASPED, _c("held", "outcome", "held_end", "==", True, "still held at the end"),
             _c("out", "outcome", "object_lift", ">=", 0.05, "lifted out of the container")),
    "remove": (_LET_GO, _GRASPED,
               _c("out", "outcome", "start_dist", ">=", 0.06, "set down outside the container (5 cm radius)"),
               _c("lifted_out", "manner", "carry_height", ">=", 0.09, "lifted straight up out (13-17 cm)")),
    "reach": (_NOT_GRASPED,
              _c("at_object", "outcome", "ee_object_dist", "<=", 0.025, "EE above the object at the end"),
              _c("close_above", "outcome", "ee_height", "<=", 0.09, "EE within 9 cm of the table"),
              _c("untouched", "outcome", "start_dist", "<=", 0.02,
                 "the object was not moved away (the expert nudges it up to 1.4 cm)")),
    "open": (_c("opened", "outcome", "drawer_open", ">=", 0.06, "drawer pulled >= 6 cm open (scripts: 8-13)"),),
    "close": (_c("closed", "outcome", "drawer_open", "<=", 0.015, "drawer within 1.5 cm of closed"),),
    "cover": (_ON_GOAL, _LET_GO, _GRASPED),
    "unzip": (_GRASPED, _c("unzipped", "outcome", "zip_progress", ">=", 0.7, ">= 70% of the zipper pulled open")),
}
# fmt: on


def _bell(speed: np.ndarray) -> float:
    """How bell-shaped the thing's speed profile is: middle-half over outer-half mean speed of its stroke.

    The stroke is the steps from the first to the last at >= ``STROKE_FRACTION`` of the peak speed.

    A constant-speed stroke gives ~1, a min-jerk one ~2-4 (3.8 in continuous time); 0 when it never moved.
    """
    if speed.size == 0 or speed.max() <= MOVING_SPEED:
        return 0.0
    idx = np.flatnonzero(speed >= STROKE_FRACTION * speed.max())
    stroke = speed[idx[0] : idx[-1] + 1]
    n = len(stroke)
    if n < 3:
        return 10.0  # a one- or two-step jerk: nothing like a constant-speed stretch
    lo, hi = n // 4, n - n // 4
    inner, outer = stroke[lo:hi], np.concatenate([stroke[:lo], stroke[hi:]])
    return float(inner.mean() / max(outer.mean(), 1e-9)) if len(outer) else 1.0


def trajectory_features(traj: Trajectory, sc: Scene) -> dict[str, float]:
    """What an executed episode did (the features ``CHECKS`` reads), all floats (booleans as 0/1)."""
    sc = as_scene(sc)
    a = traj.arrays()
    ee, obj, held = a["ee"], a["obj"], a["held"]
    o, d = np.asarray(sc.o, float), np.asarray(sc.d, float)
    rest = rest_height(sc)
    speed = np.linalg.norm(np.diff(obj[:, :2], axis=0), axis=1)  # (T,) the thing's horizontal speed
    moving = speed > MOVING_SPEED
    mean_speed = float(speed[moving].mean()) if moving.any() else 0.0
    reversals = 0
    if moving.any():
        net = obj[-1, :2] - obj[0, :2]
        u = net / max(float(np.linalg.norm(net)), 1e-9)
        vel = np.diff(ee[:, :2], axis=0)[moving]
        lateral = vel @ np.array([-u[1], u[0]])
        signs = np.sign(lateral[np.abs(lateral) > LATERAL_MIN])
        reversals = int((np.diff(signs) != 0).sum())
    releases = [t for t, e in traj.events if e in ("release", "slip")]
    contact = list(a["contact"])
    feats = {
        "goal_dist": float(np.linalg.norm(obj[-1, :2] - d)),
        "start_dist": float(np.linalg.norm(obj[-1, :2] - o)),
        "grasped": float(held.any()),
        "held_end": float(held[-1]),
        "carry_height": float(ee[held, 2].max()) if held.any() else 0.0,
        "release_height": float(ee[releases[-1], 2]) if releases else 0.0,
        "object_lift": float(obj[:, 2].max() - rest),
        "speed_bell": _bell(speed),
        "peak_speed": float(speed.max()) if speed.size else 0.0,
        "mean_speed": mean_speed,
        "transport_steps": float(moving.sum()),
        "reversals": float(reversals),
        "push_steps": float(contact.count("push")),
        "drag_steps": float(contact.count("drag")),
        "plough_steps": float(contact.count("plough")),
        "cos_roll": float(math.cos(obj[-1, 3])),
        "abs_yaw": float(abs(obj[-1, 4])),
        "signed_yaw": float(obj[-1, 4] * sc.rot_sign),
        "ee_object_dist": float(np.linalg.norm(ee[-1, :2] - obj[-1, :2])),
        "ee_height": float(ee[-1, 2]),
    }
    if sc.kind == "drawer":
        feats["drawer_open"] = float(sc.cabinet_x - obj[-1, 0])
    if sc.kind == "zipper":
        length = float(np.linalg.norm(d - o))
        feats["zip_progress"] = float((obj[-1, :2] - o) @ (d - o)) / max(length * length, 1e-12)
    return feats


def judge(verb: str, traj: Trajectory, sc: Scene) -> dict:
    """Success of ``verb`` for an executed episode.

    Returns:
        ``success`` (every check passed), ``outcome`` / ``manner`` (every check of that part passed),
        ``failed`` (names of the failed checks, ``part:name``), ``checks`` ({name: {part, value, op,
        threshold, passed}}) and ``features``.
    """
    if verb not in CHECKS:
        raise ValueError(f"No success checks for verb {verb!r}; verbs with checks: {list(CHECKS)}")
    feats = trajectory_features(traj, sc)
    checks, failed = {}, []
    for c in CHECKS[verb]:
        value = feats[c.feature]
        ok = c.passes(value)
        checks[c.name] = {"part": c.part, "feature": c.feature, "value": value, "op": c.op,
                          "threshold": c.threshold, "passed": ok}  # fmt: skip
        if not ok:
            failed.append(f"{c.part}:{c.name}")
    parts = {p: all(v["passed"] for v in checks.values() if v["part"] == p) for p in ("outcome", "manner")}
    return {"success": not failed, **parts, "failed": failed, "checks": checks, "features": feats}
