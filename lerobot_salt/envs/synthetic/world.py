"""The synthetic tabletop world, stepped from actions: EE integration, gripper lag, grasp, push, drag, drop.

One model serves both the dataset generator (:func:`lerobot_salt.data.synthetic.generate_episode` executes its
scripted actions here) and the closed-loop env (:mod:`lerobot_salt.envs.synthetic.env` executes a policy's), so
a scripted episode replayed in the env reproduces the dataset episode of the same seed exactly.

Per step, with action ``a`` = (dx, dy, dz, droll, dpitch, dyaw, gripper command) at fps 5:

1. **EE**: ``pose += a[:6]``, then clamped to the workspace box ``WORKSPACE`` (z >= 3 mm: the fingers stay above
   the table). Actions are not clipped.
2. **Gripper**: the command is binarised (open iff ``a[6] > 0.5``); the opening ``g`` follows it with a first-order
   lag of at most ``GRIPPER_RATE`` per step and stalls at the held thing's width (the generator's rule).
3. **Grasp** (the command closes while nothing is held): the thing is grasped when the EE is at its grasp point
   (``_GRASP`` tolerances, e.g. fingertips within 12 mm of a rigid object's centre axis and below its top) and the
   fingers are still open wider than it (``g >= width + 0.2``). Piles cannot be grasped.
4. **Held** thing: follows the EE translation with the offset it had at the grasp and turns with the EE roll and
   yaw; a drawer handle follows the EE along x only (travel ``DRAWER_TRAVEL``), a zipper pull along the zipper;
   both slip out when the EE moves more than ``SLIP`` away. The command opening releases it: a rigid thing, a
   cloth corner or a sheet falls onto the table within the step (a 5 cm drop takes 0.1 s).
5. **Contact** of a free rigid object or pile, computed on ``SUBSTEPS`` linear sub-steps of the EE move, the
   gripper modelled as a vertical cylinder of radius ``PUSHER_RADIUS`` from the fingertips up:

   - *push* (rigid): fingertips below the object's top (``z < top + 2 mm``), the cylinder outside the object at
     the sub-step start and overlapping it at its end, the EE moving more horizontally than down: the object
     is moved along the EE's horizontal motion until they just touch (no rotation, no friction with the table:
     it stops when the EE stops);
   - *drag* (rigid): fingertips resting on the object's top (``top - 5 mm <= z <= top + 15 mm``, EE within the
     object's radius) after coming to rest there (a step moving less than ``PRESS_SETTLE``; they stay resting
     while they remain on it): friction carries it with the EE's horizontal motion;
   - *plough* (pile): fingers in the heap (below ``PILE_TOP``, within its radius + the cylinder's): the heap
     moves with the EE's horizontal motion;
   - otherwise nothing happens: e.g. open fingers lowered around an object straddle it (how it is grasped),
     and a fast pass over its top does not drag it.

   A drawer's handle is pushed along +x (never past closed) by an EE that moves into it from the robot's side.

The world records every step (:class:`Trajectory`); :mod:`lerobot_salt.envs.synthetic.success` judges a verb from
it. The observed state is the EE pose and the gripper opening plus a measurement noise (std 0.004) given by the
caller (the generator draws it from the episode's random stream, as it always has).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lerobot_salt.data.synthetic_scene import Scene, as_scene

# fmt: off
# Workspace box of the EE position (m): x forward, y left, z up; z >= 3 mm keeps the fingers above the table.
WORKSPACE = (np.array([0.0, -0.40, 0.003]), np.array([0.65, 0.40, 0.45]))
GRIPPER_RATE = 0.55     # most the opening changes in one step (fraction of the full opening)
GRIPPER_NOISE = 0.004   # std of the measured opening's noise
SUBSTEPS = 4            # contact sub-steps per step (an EE step is at most ~6 cm: 1.5 cm per sub-step)
PUSHER_RADIUS = 0.006   # the gripper's horizontal contact radius (m)
PUSH_ABOVE_TOP = 0.002  # fingertips up to this far above an object's top still push its side
DRAG_BAND = (-0.005, 0.015)  # fingertip z relative to the top that drags an object by friction
DRAWER_TRAVEL = 0.16    # how far a drawer opens (m)
SLIP = 0.04             # a held handle or zipper pull slips out beyond this EE distance (m)
PRESS_SETTLE = 0.005    # the EE has come to rest on a top when it moves less than this in a step (m)
PILE_RADIUS, PILE_TOP = 0.02, 0.035  # a heap of beans/rice/crumbs: footprint, and below what EE z fingers are in it
DRAWER_HANDLE_WIDTH = 0.3  # the fingers close on a handle to this opening
# Grasp tolerances per kind: (max horizontal distance EE-grasp point (m), z range relative to the grasp point).
_GRASP = {
    "rigid": (0.012, None), "container": (0.012, None), "cloth": (0.02, (-1.0, 0.02)),
    "sheet": (0.02, (-1.0, 0.02)), "zipper": (0.015, (-0.015, 0.015)), "drawer": (None, (-0.015, 0.015)),
}
# fmt: on


def world_state(ee: np.ndarray, g: float, noise: float) -> np.ndarray:
    """The observed state (7,) float64: EE pose and the measured opening ``clip(g + noise, 0, 1)``."""
    return np.concatenate([ee, [min(max(g + noise, 0.0), 1.0)]])


def rest_height(sc: Scene) -> float:
    """Height (m) of the manipulated thing's reference point when it lies on the table (or in its cabinet)."""
    sc = as_scene(sc)
    kind = sc.kind
    if kind == "zipper":
        return float(sc.height)
    if kind == "drawer":
        return float(sc.handle_z)
    if kind in ("pile", "cloth", "sheet"):
        return 0.002
    return 0.5 * float(sc.height)


def object_top(sc: Scene) -> float:
    """Height of the top of a pushable thing (rigid object or pile)."""
    sc = as_scene(sc)
    return PILE_TOP if sc.kind == "pile" else float(sc.height)


def object_radius(sc: Scene) -> float:
    """Horizontal radius of a pushable thing (rigid object or pile)."""
    sc = as_scene(sc)
    return PILE_RADIUS if sc.kind == "pile" else float(sc.radius)


def grasp_width(sc: Scene) -> float:
    """The opening at which the fingers stall on the thing."""
    sc = as_scene(sc)
    return DRAWER_HANDLE_WIDTH if sc.kind == "drawer" else float(sc.width)


@dataclass
class Trajectory:
    """Everything the world did, frame by frame (T + 1 frames for T steps)."""

    ee: list[np.ndarray] = field(default_factory=list)  # (6,) EE pose per frame
    grip: list[float] = field(default_factory=list)  # true opening per frame
    obj: list[np.ndarray] = field(default_factory=list)  # (5,) x, y, z, roll, yaw per frame
    held: list[bool] = field(default_factory=list)  # the thing is held at that frame
    command: list[float] = field(default_factory=list)  # binarised gripper command per step (T)
    contact: list[str] = field(default_factory=list)  # per step: "", "push" or "drag"
    events: list[tuple[int, str]] = field(default_factory=list)  # (step, "grasp" | "release" | "slip")

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-frame lists as arrays: ee (T+1, 6), grip (T+1,), obj (T+1, 5), held (T+1,), command (T,)."""
        return {
            "ee": np.array(self.ee), "grip": np.array(self.grip), "obj": np.array(self.obj),
            "held": np.array(self.held, dtype=bool), "command": np.array(self.command),
            "contact": np.array(self.contact, dtype=object),
        }  # fmt: skip


class World:
    """One episode's world: the scene of :func:`lerobot_salt.data.synthetic.sample_scene`, the EE start pose.

    Args:
        sc: the scene (object, goal, sizes, kind; a legacy scene dict is accepted).
        start: (6,) EE start pose.
        gripper_noise: measurement noise of the opening, one value per frame (at least T + 1 for T steps);
            frames beyond it are observed without noise.
    """

    def __init__(self, sc: Scene, start: np.ndarray, gripper_noise: np.ndarray | None = None):
        self.sc = sc = as_scene(sc)
        self.kind = sc.kind
        self.ee = np.asarray(start, dtype=np.float64).copy()
        self.ee[:3] = np.clip(self.ee[:3], *WORKSPACE)
        self.g = 1.0
        self.rest = rest_height(sc)
        self.obj = np.array([sc.o[0], sc.o[1], self.rest, 0.0, 0.0])
        self.held = False
        self.pressing = False  # fingertips resting on a rigid object's top
        self.offset = np.zeros(3)
        self.noise = np.zeros(0) if gripper_noise is None else np.asarray(gripper_noise, dtype=np.float64)
        self.t = 0
        self.traj = Trajectory()
        self._record()

    # ------------------------------------------------------------------------------------------- stepping

    def step(self, action: np.ndarray) -> None:
        """Apply one 7-D action (already validated: finite, shape (7,))."""
        action = np.asarray(action, dtype=np.float64)
        before = self.ee.copy()
        after = before + action[:6]
        after[:3] = np.clip(after[:3], *WORKSPACE)
        command = 1.0 if action[6] > 0.5 else 0.0
        contact = ""
        if not self.held and command == 0.0 and self._at_grasp_point(after) and self._can_close():
            self.held = True
            self.offset = self.obj[:3] - after[:3]
            self.traj.events.append((self.t, "grasp"))
        elif self.held and command == 1.0:
            self._release("release")
        floor = grasp_width(self.sc) if self.held else 0.0
        self.g += min(max(max(command, floor) - self.g, -GRIPPER_RATE), GRIPPER_RATE)
        if self.held:
            self._follow(before, after)
        elif self.kind in ("rigid", "pile"):
            self._update_pressing(before, after)
            contact = self._contact(before, after)
        elif self.kind == "drawer":
            contact = self._push_drawer(before, after)
        self.ee = after
        self.t += 1
        self.traj.command.append(command)
        self.traj.contact.append(contact)
        self._record()

    def observed_state(self) -> np.ndarray:
        """(7,) float64: EE pose and the measured gripper opening of the current frame."""
        return world_state(self.ee, self.g, self.noise[self.t] if self.t < len(self.noise) else 0.0)

    # --------------------------------------------------------------------------------------------- rules

    def _can_close(self) -> bool:
        return self.kind != "pile" and self.g >= grasp_width(self.sc) + 0.2

    def _at_grasp_point(self, ee: np.ndarray) -> bool:
        xy_tol, z_band = _GRASP.get(self.kind, (None, None))
        if self.kind == "pile":
            return False
        d = ee[:3] - self.obj[:3]
        if self.kind == "drawer":  # the handle is a bar across y: x within 6 mm, y within 3 cm
            if abs(d[0]) > 0.006 or abs(d[1]) > 0.03:
                return False
        elif math.hypot(d[0], d[1]) > xy_tol:
            return False
        if z_band is None:  # rigid: fingertips between the table and the object's top
            return float(ee[2]) <= float(self.sc.height)
        return z_band[0] <= d[2] <= z_band[1]

    def _release(self, event: str) -> None:
        self.held = False
        self.traj.events.append((self.t, event))
        if self.kind in ("rigid", "container", "cloth", "sheet"):
            self.obj[2] = self.rest  # falls onto the table within the step

    def _follow(self, before: np.ndarray, after: np.ndarray) -> None:
        target = after[:3] + self.offset
        if self.kind == "drawer":
            front = float(self.sc.cabinet_x)
            self.obj[0] = min(max(target[0], front - DRAWER_TRAVEL), front)
        elif self.kind == "zipper":
            o, d = np.asarray(self.sc.o, float), np.asarray(self.sc.d, float)
            length = float(np.linalg.norm(d - o))
            u = (d - o) / max(length, 1e-9)
            s = min(max(float((target[:2] - o) @ u), 0.0), length + 0.02)
            self.obj[:2] = o + s * u
        else:
            self.obj[:3] = target
            self.obj[2] = max(self.obj[2], self.rest)
            self.obj[3] += after[3] - before[3]
            self.obj[4] += after[5] - before[5]
        if self.kind in ("drawer", "zipper") and np.linalg.norm(target - self.obj[:3]) > SLIP:
            self._release("slip")

    def _contact(self, before: np.ndarray, after: np.ndarray) -> str:
        """Push, drag or plough a free rigid object or pile over ``SUBSTEPS`` sub-steps of the EE move."""
        top, radius = object_top(self.sc), object_radius(self.sc)
        reach = radius + PUSHER_RADIUS
        mode = ""
        for k in range(SUBSTEPS):
            p0 = before[:3] + (after[:3] - before[:3]) * (k / SUBSTEPS)
            p1 = before[:3] + (after[:3] - before[:3]) * ((k + 1) / SUBSTEPS)
            q = self.obj[:2]
            move = p1[:2] - p0[:2]
            if self.kind == "pile":  # fingers in the heap carry it along
                if p0[2] < top and np.linalg.norm(p0[:2] - q) < reach:
                    self.obj[:2] = q + move
                    mode = "plough"
                continue
            if self.pressing and DRAG_BAND[0] <= p0[2] - top <= DRAG_BAND[1]:
                self.obj[:2] = q + move
                mode = "drag"
                continue
            if p1[2] >= top + PUSH_ABOVE_TOP or np.linalg.norm(q - p0[:2]) < reach - 1e-6:
                continue
            w = q - p1[:2]
            dist = float(np.linalg.norm(w))
            step = float(np.linalg.norm(move))
            if dist >= reach or step < 1e-12 or step <= p0[2] - p1[2]:  # lowered onto it: straddled, no push
                continue
            m = move / step
            wm = float(w @ m)
            t = -wm + math.sqrt(max(wm * wm - dist * dist + reach * reach, 0.0))
            self.obj[:2] = q + t * m
            mode = mode or "push"
        return mode

    def _update_pressing(self, before: np.ndarray, after: np.ndarray) -> None:
        """Fingertips come to rest on a rigid object's top (or stay there): friction will drag it."""
        if self.kind != "rigid" or self.held:
            self.pressing = False
            return
        top, radius = object_top(self.sc), object_radius(self.sc)
        on_top = (
            DRAG_BAND[0] <= before[2] - top <= DRAG_BAND[1]
            and np.linalg.norm(before[:2] - self.obj[:2]) < radius
        )
        settled = np.linalg.norm(after[:2] - before[:2]) < PRESS_SETTLE
        self.pressing = bool(on_top and (self.pressing or settled))

    def _push_drawer(self, before: np.ndarray, after: np.ndarray) -> str:
        """A drawer handle pushed along +x by an EE moving into it from the robot's side."""
        h = self.obj
        if abs(after[1] - h[1]) > 0.04 or abs(after[2] - h[2]) > 0.02:
            return ""
        contact_x = after[0] + PUSHER_RADIUS
        if before[0] + PUSHER_RADIUS <= h[0] + 1e-9 < contact_x + 1e-9 and contact_x > h[0]:
            h[0] = min(contact_x, float(self.sc.cabinet_x))
            return "push"
        return ""

    def _record(self) -> None:
        self.traj.ee.append(self.ee.copy())
        self.traj.grip.append(self.g)
        self.traj.obj.append(self.obj.copy())
        self.traj.held.append(self.held)


def run_actions(
    sc: Scene, start: np.ndarray, actions: np.ndarray, gripper_noise: np.ndarray | None = None
) -> World:
    """A :class:`World` after executing ``actions`` (T, 7) from ``start``."""
    world = World(sc, start, gripper_noise)
    for a in actions:
        world.step(a)
    return world
