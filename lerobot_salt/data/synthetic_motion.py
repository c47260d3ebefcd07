"""Motion of the synthetic Bridge-like episodes: primitives, verb scripts and their rollout.

A verb's episode is a script (:class:`Script`): a list of segments (:class:`Segment`), each interpolating the
end-effector pose with a speed profile (``_PROFILES``), an optional height arc and lateral oscillation, and
holding a gripper command. ``VERB_SCRIPTS`` maps every verb class to the function that builds its segments from a
scene (see :func:`lerobot_salt.data.synthetic.sample_scene`); :func:`fit_length` fits the script into the
configured length and :func:`rollout` integrates it into poses with smooth AR(1) noise, whose differences (and
the segments' gripper commands) are the episode's actions. What those actions do to the gripper and the objects
is not scripted: the world (:mod:`lerobot_salt.envs.synthetic.world`) executes them.

This module also holds ``MOTION_ONLY_GROUPS``, the verbs whose scripts share start and end distributions (the
episode schema, ``FPS`` and the feature keys, is :mod:`lerobot_salt.data.schema`).
The public entry is :mod:`lerobot_salt.data.synthetic`, which re-exports the public names.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

# The episode schema moved to lerobot_salt.data.schema (one source for every dataset); kept here for one release.
from lerobot_salt.data.schema import ACTION_KEY as ACTION_KEY
from lerobot_salt.data.schema import FPS as FPS
from lerobot_salt.data.schema import IMAGE_KEY as IMAGE_KEY
from lerobot_salt.data.schema import STATE_KEY as STATE_KEY
from lerobot_salt.data.schema import STATE_NAMES as STATE_NAMES
from lerobot_salt.data.synthetic_scene import Scene

# Verbs whose start and end states share one distribution: within a group only the motion tells them apart.
MOTION_ONLY_GROUPS: dict[str, tuple[str, ...]] = {
    "relocate": ("put", "move", "place", "push", "slide", "sweep"),
    "reorient": ("flip", "turn"),
    "cloth": ("fold", "unfold"),
}


# ----------------------------------------------------------------------------------------------------------
# Motion primitives: a script is a list of segments, each interpolating the EE pose with a speed profile.

_PROFILES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    # Minimum jerk: bell-shaped speed, peak 1.875x the mean.
    "minjerk": lambda t: t**3 * (10 - 15 * t + 6 * t**2),
    # Constant speed.
    "linear": lambda t: t,
    # Fast start, decelerating (a careful arrival).
    "ease_out": lambda t: 1 - (1 - t) ** 2,
    # Accelerating (a shove).
    "ease_in": lambda t: t**2,
    # Three stops along the way (stick-slip pulling).
    "stick_slip": lambda t: t - np.sin(6 * np.pi * t) / (6 * np.pi),
}


@dataclass
class Segment:
    """One piece of a script: ``steps`` frames from pose ``start`` to ``end`` holding one gripper command."""

    steps: int
    start: np.ndarray  # (6,) EE pose at the segment start
    end: np.ndarray  # (6,) EE pose at the segment end
    grip: float  # gripper command during the segment (1 open, 0 closed)
    profile: str = "minjerk"
    arc: float = 0.0  # extra height at mid-segment (m)
    osc: tuple[float, float] = (0.0, 0.0)  # lateral oscillation (amplitude m, cycles)


class Script:
    """Builds an episode's segments; every duration is scaled by the episode speed and jittered."""

    def __init__(self, rng: np.random.Generator, start: np.ndarray, speed: float):
        self.rng, self.speed = rng, speed
        self.pose = start.copy()
        self.segments: list[Segment] = []
        self.grip = 1.0

    def move(self, xyz=None, rpy=None, steps=5, profile="minjerk", arc=0.0, osc=(0.0, 0.0), jitter=True):
        """Append a segment from the current pose to ``xyz`` / ``rpy`` (unchanged where None)."""
        end = self.pose.copy()
        if xyz is not None:
            end[:3] = xyz
        if rpy is not None:
            end[3:] = rpy
        n = steps * self.speed * self.rng.uniform(0.85, 1.15) if jitter else steps
        seg = Segment(max(1, round(n)), self.pose, end, self.grip, profile, arc, osc)
        self.segments.append(seg)
        self.pose = end

    def idle(self, steps: int) -> None:
        """Hold the pose for ``steps`` frames (not speed-scaled)."""
        if steps > 0:
            self.move(steps=steps, profile="linear", jitter=False)

    def grasp(self, steps: int) -> None:
        """Close the gripper where it is; the world decides whether the fingers hold something."""
        self.grip = 0.0
        self.move(steps=steps, profile="linear")

    def release(self, steps: int) -> None:
        """Open the gripper where it is."""
        self.grip = 1.0
        self.move(steps=steps, profile="linear")

    def fist(self, steps: int) -> None:
        """Close the empty gripper (to push with the closed fingers)."""
        self.grip = 0.0
        self.move(steps=steps, profile="linear")


def _at(xy: np.ndarray, z: float) -> np.ndarray:
    return np.array([xy[0], xy[1], z])


def unit_vector(v: np.ndarray) -> np.ndarray:
    """``v`` scaled to length 1 (a zero vector stays ~0)."""
    return v / max(float(np.linalg.norm(v)), 1e-9)


# ----------------------------------------------------------------------------------------------------------
# Verb scripts. ``sc`` is the scene: o = object xy, d = goal xy, plus heights drawn once per episode. Verbs of
# one MOTION_ONLY_GROUP start at the home pose and end at the same place (goal, or object for reorient) with
# the gripper open and the wrist back to a neutral orientation.


def _approach_and_grasp(s: Script, sc: Scene, z_grasp: float, hover_steps=6, descend_steps=3, grasp_steps=2):
    s.move(_at(sc.o, sc.hover), steps=hover_steps)
    s.move(_at(sc.o, z_grasp), steps=descend_steps)
    s.grasp(grasp_steps)


def _retreat(s: Script, xy: np.ndarray, sc: Scene, steps=4) -> None:
    s.move(_at(xy, sc.retreat), sc.neutral, steps=steps)


def _script_move(s, sc, rng):
    _approach_and_grasp(s, sc, sc.grasp_z)
    lift = rng.uniform(0.05, 0.08)
    s.move(_at(sc.o, lift), steps=3)
    s.move(_at(sc.d, lift), steps=7)
    s.move(_at(sc.d, sc.grasp_z + 0.005), steps=3)
    s.release(2)
    _retreat(s, sc.d, sc, steps=3)


def _script_put(s, sc, rng):
    s.move(_at(sc.o, sc.grasp_z + 0.01), steps=5, profile="ease_out", arc=0.04)  # swoop straight down
    s.move(_at(sc.o, sc.grasp_z), steps=1)
    s.grasp(1)
    high = rng.uniform(0.11, 0.15)
    s.move(_at(sc.o, high), steps=3, profile="ease_out")
    s.move(_at(sc.d, 0.8 * high), steps=5, arc=0.03)
    s.move(_at(sc.d, rng.uniform(0.05, 0.07)), steps=2)
    s.release(1)  # the object drops from a height
    _retreat(s, sc.d, sc, steps=3)


def _script_place(s, sc, rng):
    _approach_and_grasp(s, sc, sc.grasp_z, hover_steps=8, descend_steps=5, grasp_steps=3)
    low = rng.uniform(0.03, 0.045)
    s.move(_at(sc.o, low), steps=3)
    s.move(_at(sc.d, low), steps=10, profile="linear")
    s.move(_at(sc.d, sc.grasp_z), steps=4, profile="ease_out")  # set it down fully
    s.release(3)
    s.idle(2)
    _retreat(s, sc.d, sc, steps=4)


def _script_push(s, sc, rng):
    u, r = unit_vector(sc.d - sc.o), sc.radius
    behind, z = sc.o - u * (r + 0.03), rng.uniform(0.012, 0.025)
    s.move(_at(behind, sc.hover), steps=6)
    s.move(_at(behind, z), steps=3)
    s.move(_at(sc.o - u * r, z), steps=2, profile="linear")
    s.move(_at(sc.d - u * r, z), steps=12, profile="linear")  # slow, constant speed
    _retreat(s, sc.d, sc)


def _script_slide(s, sc, rng):
    top = sc.height + rng.uniform(0.003, 0.008)  # fingers pressed on the object's top
    s.move(_at(sc.o, sc.hover), steps=6)
    s.move(_at(sc.o, top), steps=3)
    s.idle(1)
    s.move(_at(sc.d, top), steps=5, profile="minjerk")  # short, fast, bell-shaped stroke
    _retreat(s, sc.d, sc)


def _script_sweep(s, sc, rng):
    u = unit_vector(sc.d - sc.o)
    z = rng.uniform(0.012, 0.03)
    s.move(_at(sc.o - u * 0.04, sc.hover), steps=6)
    s.move(_at(sc.o - u * 0.04, z), steps=3)
    osc = (rng.uniform(0.02, 0.035), float(rng.integers(2, 5)))  # >= 3.4 frames per cycle: no aliasing
    s.move(_at(sc.d - u * 0.02, z), steps=16, profile="linear", osc=osc)
    _retreat(s, sc.d, sc)


def _script_flip(s, sc, rng):
    _approach_and_grasp(s, sc, sc.grasp_z)
    s.move(_at(sc.o, rng.uniform(0.05, 0.08)), steps=3)
    roll = rng.choice([-1.0, 1.0]) * rng.uniform(2.2, 3.0)
    s.move(rpy=s.pose[3:] + np.array([roll, 0.0, 0.0]), steps=6)
    s.move(_at(sc.o, sc.grasp_z + 0.01), steps=3)
    s.release(2)
    _retreat(s, sc.o, sc, steps=5)


def _script_turn(s, sc, rng):
    _approach_and_grasp(s, sc, sc.grasp_z)
    yaw = sc.rot_sign * rng.uniform(0.8, 1.6)
    s.move(_at(sc.o, sc.grasp_z + 0.005), s.pose[3:] + np.array([0.0, 0.0, yaw]), steps=7)
    s.release(2)
    _retreat(s, sc.o, sc, steps=5)


def _script_fold(s, sc, rng):
    _approach_and_grasp(s, sc, 0.008)
    s.move(_at(sc.d, 0.02), steps=8, arc=rng.uniform(0.06, 0.09))  # lift the corner over
    s.release(2)
    _retreat(s, sc.d, sc)


def _script_unfold(s, sc, rng):
    _approach_and_grasp(s, sc, 0.008)
    s.move(_at(sc.d, 0.015), steps=10, profile="linear", arc=rng.uniform(0.005, 0.015))  # drag it flat
    s.release(2)
    _retreat(s, sc.d, sc)


def _script_cover(s, sc, rng):
    _approach_and_grasp(s, sc, 0.008)
    high = rng.uniform(0.08, 0.11)
    s.move(_at(sc.o, high), steps=3)
    s.move(_at(sc.d, high), steps=8)
    s.move(_at(sc.d, 0.03), steps=3)
    s.release(2)
    _retreat(s, sc.d, sc)


def _script_pick_up(s, sc, rng):
    _approach_and_grasp(s, sc, sc.grasp_z)
    s.move(_at(sc.o, rng.uniform(0.10, 0.16)), steps=5, profile="ease_in")
    s.idle(int(rng.integers(2, 5)))


def _script_take(s, sc, rng):
    s.move(_at(sc.o, rng.uniform(0.12, 0.15)), steps=6)
    s.move(_at(sc.o, sc.grasp_z), steps=4)
    s.grasp(2)
    s.move(_at(sc.o, rng.uniform(0.08, 0.11)), steps=3)
    home = np.array([rng.uniform(0.24, 0.28), 0.3 * sc.o[1], rng.uniform(0.10, 0.14)])
    s.move(home, steps=6)  # bring it back toward the robot and hold it
    s.idle(2)


def _script_remove(s, sc, rng):
    s.move(_at(sc.o, rng.uniform(0.12, 0.15)), steps=6)
    s.move(_at(sc.o, sc.grasp_z), steps=5)
    s.grasp(2)
    high = rng.uniform(0.13, 0.17)
    s.move(_at(sc.o, high), steps=5, profile="linear")  # straight up, out of the container
    s.move(_at(sc.d, high), steps=5)
    s.move(_at(sc.d, sc.grasp_z + 0.01), steps=4)
    s.release(2)
    _retreat(s, sc.d, sc, steps=3)


def _script_reach(s, sc, rng):
    z = rng.uniform(0.03, 0.06)
    mid = 0.5 * (s.pose[:2] + sc.o)
    s.move(_at(mid, sc.hover + 0.03), steps=5)
    s.move(_at(sc.o, z), steps=7, profile="ease_out")  # long deceleration, no grasp
    s.idle(int(rng.integers(2, 5)))


def _script_open(s, sc, rng):
    h = sc.handle_z
    s.move(_at(sc.o - np.array([0.05, 0.0]), h + 0.03), steps=6)
    s.move(_at(sc.o, h), steps=3, profile="ease_out")
    s.grasp(2)  # the fingers stall on the handle (world.DRAWER_HANDLE_WIDTH)
    s.move(_at(sc.d, h), steps=9, profile="linear")  # pull toward the robot
    s.release(2)
    _retreat(s, sc.d - np.array([0.04, 0.0]), sc)


def _script_close(s, sc, rng):
    h = sc.handle_z
    s.move(_at(sc.o - np.array([0.05, 0.0]), h + 0.03), steps=6)
    s.move(_at(sc.o - np.array([0.01, 0.0]), h), steps=3, profile="ease_out")
    s.fist(1)
    s.move(_at(sc.d - np.array([0.01, 0.0]), h), steps=6, profile="ease_in")  # shove it shut
    s.release(1)
    _retreat(s, sc.d - np.array([0.06, 0.0]), sc)


def _script_unzip(s, sc, rng):
    _approach_and_grasp(s, sc, sc.height)
    s.move(_at(sc.d, sc.height + 0.005), steps=12, profile="stick_slip")
    s.release(2)
    _retreat(s, sc.d, sc)


VERB_SCRIPTS: dict[str, Callable[[Script, Scene, np.random.Generator], None]] = {
    "put": _script_put, "move": _script_move, "pick up": _script_pick_up, "place": _script_place,
    "push": _script_push, "slide": _script_slide, "flip": _script_flip, "turn": _script_turn,
    "open": _script_open, "close": _script_close, "sweep": _script_sweep, "fold": _script_fold,
    "take": _script_take, "remove": _script_remove, "unfold": _script_unfold, "reach": _script_reach,
    "cover": _script_cover, "unzip": _script_unzip,
}  # fmt: skip


# ----------------------------------------------------------------------------------------------------------
# From a script to the episode's actions: length fitting and pose rollout.


def fit_length(segments: list[Segment], s: Script, min_length: int, max_length: int) -> list[Segment]:
    """Time-scale the script down to ``max_length`` frames or pad it with idle frames up to ``min_length``."""
    total = sum(seg.steps for seg in segments)
    if total > max_length:
        scale = max_length / total
        for seg in segments:
            seg.steps = max(1, math.floor(seg.steps * scale))
        while sum(seg.steps for seg in segments) > max_length:
            max(segments, key=lambda g: g.steps).steps -= 1
    total = sum(seg.steps for seg in segments)
    if total < min_length:
        s.segments = segments
        s.idle(min_length - total)
        segments = s.segments
    return segments


def rollout(segments: list[Segment], start: np.ndarray, rng: np.random.Generator, noise: float) -> dict:
    """Integrate segments into F+1 poses (the last one unrecorded) and the F gripper commands."""
    poses, grip = [start[None]], []
    for seg in segments:
        tau = np.arange(1, seg.steps + 1) / seg.steps  # (n,)
        s = _PROFILES[seg.profile](tau)
        p = seg.start + s[:, None] * (seg.end - seg.start)  # (n, 6)
        p[:, 2] += seg.arc * np.sin(np.pi * s)
        if seg.osc[0] > 0:
            u = unit_vector(seg.end[:2] - seg.start[:2])
            lateral = seg.osc[0] * np.sin(2 * np.pi * seg.osc[1] * tau)  # (n,)
            p[:, :2] += lateral[:, None] * np.array([-u[1], u[0]])
        poses.append(p)
        grip += [seg.grip] * seg.steps
    poses = np.concatenate(poses)  # (F+1, 6)
    # Smooth AR(1) pose noise (the start pose is already random).
    eps = rng.normal(0.0, 1.0, size=poses.shape) * noise * np.array([0.0012] * 3 + [0.006] * 3)
    eps[0] = 0.0
    poses = poses + lfilter([1.0], [1.0, -0.7], eps, axis=0)  # ar[t] = 0.7 ar[t-1] + eps[t]
    poses[:, 2] = np.maximum(poses[:, 2], 0.003)  # fingers stay above the table
    return {"poses": poses, "grip": np.array(grip)}
