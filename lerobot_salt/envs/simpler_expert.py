"""A privileged scripted expert for the four SimplerEnv WidowX tasks, acting through BridgeV2 actions.

The expert reads the objects' poses and collision meshes from the ManiSkill3 env (privileged information a
policy does not have) but acts only through :meth:`SimplerWidowXEnv.step` with BridgeV2-convention actions
``[dx, dy, dz, droll, dpitch, dyaw, gripper]`` (gripper 1 open, 0 closed), so the actions it records are
exactly what a policy must output. One episode is a sequence of phases::

    approach (above the grasp point, gripper yawed to the object) -> descend -> close -> lift
        -> transport (the held object above the target) -> lower -> open -> retreat -> hold still

- **Grasp orientation.** The gripper points straight down and is yawed so that its fingers close across the
  object's long horizontal axis, found by a principal-axis fit of the object's collision mesh in the robot
  base frame (mod pi for elongated objects, mod pi/2 for the cubes, the yaw nearest the arm's own heading).
- **Placement.** After the lift the expert measures where the object sits relative to the gripper and moves
  the gripper so that the *object* (not the gripper) ends above the target's centre.
- **Control.** The EE controller of ManiSkill3 3.0.1 accumulates a target pose (``R_next = R_delta R``,
  ``p_next = p + dxyz``). The expert integrates the same target from the actions that were *executed* and
  commands ``goal - target``, clipped to ``max_step_m`` and ``max_step_rad`` per step. With DART-style noise
  (executed = clean + noise) the next clean action therefore corrects the executed noise, as DART intends.

:func:`run_episode` plays one episode (optionally from a perturbed start and with noisy execution) and
returns its frames with the clean actions. :func:`sample_start` and :func:`start_from` move the objects' start poses away from
the 24 evaluation configurations: carrot, spoon and stack have exactly 24 start configurations in
ManiSkill3 (``episode_id`` wraps modulo 24), so only perturbed starts are disjoint from the evaluation set.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from lerobot_salt.envs.simpler import (
    BRIDGE_DEFAULT_ROTATION,
    SimplerWidowXEnv,
    euler_sxyz_to_matrix,
    matrix_to_euler_sxyz,
    quat_wxyz_to_matrix,
)

OPEN, CLOSED = 1.0, 0.0
# The expert's phases, in order (``EpisodeRecord.phases`` holds one per step).
PHASES = ("approach", "descend", "close", "lift", "transport", "lower", "open", "retreat", "hold")


# --------------------------------------------------------------------------------------------------------
# Geometry (robot base frame: x forward, y left, z up).
# --------------------------------------------------------------------------------------------------------


def _rotvec(rot: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a rotation matrix."""
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = math.acos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:  # angle ~ pi: the axis from the symmetric part
        axis = np.sqrt(np.clip((np.diag(rot) + 1.0) / 2.0, 0.0, None))
        i = int(np.argmax(axis))
        axis = np.array([axis[i] if j == i else rot[i, j] / (2 * axis[i]) for j in range(3)])
        norm = np.linalg.norm(axis)
    return axis / norm * angle


def _rotvec_to_matrix(vec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula."""
    angle = float(np.linalg.norm(vec))
    if angle < 1e-12:
        return np.eye(3)
    k = vec / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(angle: float, period: float) -> float:
    """``angle`` wrapped into ``(-period / 2, period / 2]``."""
    return angle - period * math.floor(angle / period + 0.5)


@dataclass
class ObjectGeometry:
    """An object's collision mesh summarized in the robot base frame."""

    center: np.ndarray  # (3,) centre of its oriented xy box, z the middle of its height
    yaw: float  # direction of its long horizontal axis (rad, mod pi)
    length: float  # extent along that axis (m)
    width: float  # extent across it (m)
    bottom: float  # lowest z
    top: float  # highest z
    points: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))  # (N, 3) mesh vertices

    def highest_section(self, bin_m: float = 0.01, margin_m: float = 0.01) -> np.ndarray:
        """Centre (x, y, z) of the 1 cm cross-section along the long axis whose top is highest.

        The outermost ``margin_m`` at both ends is skipped (a grasp there slips off). Falls back to the
        centre when the mesh has no vertices inside.
        """
        axis = np.array([math.cos(self.yaw), math.sin(self.yaw)])
        along = (self.points[:, :2] - self.center[:2]) @ axis
        half = self.length / 2 - margin_m
        best, best_top = self.center, -np.inf
        for lo in np.arange(-half, half, bin_m):
            inside = (along >= lo) & (along < lo + bin_m)
            if inside.any() and self.points[inside, 2].max() > best_top:
                best_top = self.points[inside, 2].max()
                mid = lo + bin_m / 2
                best = np.r_[self.center[:2] + mid * axis, self.center[2]]
        return best


def summarize_points(points: np.ndarray, rotation: np.ndarray | None = None) -> ObjectGeometry:
    """Oriented xy box and z range of points (N, 3) in the base frame.

    The box's long axis is the principal axis of the xy points. When the points have no clear long axis
    (the two xy variances within a factor 1.5, e.g. a cube's 8 corners) and the object's ``rotation`` is
    given, the axis is the object's own x axis projected on the table instead.
    """
    xy = points[:, :2]
    mean = xy.mean(axis=0)
    cov = np.cov((xy - mean).T)
    eigvals, eigvecs = np.linalg.eigh(cov)
    major = eigvecs[:, int(np.argmax(eigvals))]
    if rotation is not None and eigvals.max() < 1.5 * eigvals.min():
        major = rotation[:2, 0] / max(np.linalg.norm(rotation[:2, 0]), 1e-9)
    yaw = math.atan2(major[1], major[0])
    axes = np.stack([major, [-major[1], major[0]]])  # (2, 2): long axis, short axis
    proj = (xy - mean) @ axes.T
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    center_xy = mean + ((lo + hi) / 2) @ axes
    bottom, top = float(points[:, 2].min()), float(points[:, 2].max())
    return ObjectGeometry(
        center=np.array([center_xy[0], center_xy[1], (bottom + top) / 2]),
        yaw=yaw,
        length=float(hi[0] - lo[0]),
        width=float(hi[1] - lo[1]),
        bottom=bottom,
        top=top,
        points=points,
    )


class SceneReader:
    """Privileged read-out of a :class:`SimplerWidowXEnv`'s ManiSkill3 scene, in the robot base frame."""

    def __init__(self, env: SimplerWidowXEnv):
        self.env = env
        self._local_vertices: dict[str, np.ndarray] = {}

    @property
    def raw(self):
        """The unwrapped ManiSkill3 env."""
        return self.env.maniskill_env.unwrapped

    def _base(self) -> tuple[np.ndarray, np.ndarray]:
        pose = self.raw.agent.robot.pose
        return quat_wxyz_to_matrix(pose.q[0].cpu().numpy()), pose.p[0].cpu().numpy().astype(np.float64)

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(R, p)`` of an object in the base frame."""
        rot_b, p_b = self._base()
        pose = self.raw.objs[name].pose
        rot = quat_wxyz_to_matrix(pose.q[0].cpu().numpy())
        return rot_b.T @ rot, rot_b.T @ (pose.p[0].cpu().numpy() - p_b)

    def object_geometry(self, name: str) -> ObjectGeometry:
        """:class:`ObjectGeometry` of an object's collision mesh at its current pose."""
        if name not in self._local_vertices:
            mesh = self.raw.objs[name].get_first_collision_mesh(to_world_frame=False)
            self._local_vertices[name] = np.asarray(mesh.vertices, dtype=np.float64)
        rot, p = self.object_pose(name)
        return summarize_points(self._local_vertices[name] @ rot.T + p, rot)

    def source(self) -> ObjectGeometry:
        """The object to move."""
        return self.object_geometry(self.raw.source_obj_name)

    def target(self) -> ObjectGeometry:
        """Where it goes."""
        return self.object_geometry(self.raw.target_obj_name)

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R, p)`` of the EE in the base frame, R in BridgeV2's convention (identity = pointing down)."""
        pose = self.raw.agent.controller.controllers["arm"].ee_pose_at_base
        rot = quat_wxyz_to_matrix(pose.q[0].cpu().numpy()) @ BRIDGE_DEFAULT_ROTATION.T
        return rot, pose.p[0].cpu().numpy().astype(np.float64)


# --------------------------------------------------------------------------------------------------------
# The expert.
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExpertParams:
    """Per-task geometry of the scripted motion (metres in the base frame, z up from the table)."""

    # Gripper height at the grasp, as a fraction of the object's height above its bottom (0.5: its middle).
    grasp_height: float = 0.5
    grasp_min_z: float = 0.012  # never lower the gripper frame below this above the object's bottom
    approach_clearance: float = 0.06  # approach this far above the grasp height
    lift: float = 0.08  # lift the object's bottom this far above the target's top
    place_clearance: float = 0.015  # release with the object's bottom this far above the target's top
    symmetric_quarter_turn: bool = False  # a cube: its grasp yaw is defined mod pi/2
    grasp_highest_section: bool = False  # grasp where the object is tallest (a spoon's raised end)
    retreat: float = 0.06  # move up this far after the release
    close_steps: int = 3
    open_steps: int = 3


EXPERT_PARAMS: dict[str, ExpertParams] = {
    "carrot": ExpertParams(),
    "spoon": ExpertParams(grasp_height=0.4, grasp_highest_section=True),
    "stack": ExpertParams(symmetric_quarter_turn=True, place_clearance=0.008, lift=0.05),
    "eggplant": ExpertParams(lift=0.06, place_clearance=0.03),
}


@dataclass
class _Phase:
    name: str
    gripper: float
    goal: Any = None  # callable () -> (position, rotation) or None to hold the target
    steps: int = 0  # fixed duration (gripper phases) or 0: until the goal is reached
    max_steps: int = 25
    tolerance: float = 0.004


class ScriptedExpert:
    """The privileged expert of one task; :meth:`reset` after each env reset, then :meth:`act` each step.

    Args:
        env: the env it acts in (it reads the scene through ``env.maniskill_env``).
        max_step_m: largest translation per step (BridgeV2's robot bounds: 0.05).
        max_step_rad: largest rotation per step (rotation-vector norm; BridgeV2's bounds: 0.25 per axis).
        noise: the executed-action noise it will face, if any. Each executed step then leaves the target
            off the goal by that step's noise, so a phase counts its goal as reached within 3 standard
            deviations of it (without noise: within 0.1 mm and 1 mrad).
    """

    def __init__(
        self,
        env: SimplerWidowXEnv,
        max_step_m: float = 0.025,
        max_step_rad: float = 0.2,
        noise: ActionNoise | None = None,
    ):
        self.env = env
        noise = noise or ActionNoise()
        self._reach_m, self._reach_rad = 1e-4 + 3 * noise.xyz, 1e-3 + 3 * noise.rot
        self._settle_margin_m = 3 * noise.xyz
        self.task = env.task
        self.params = EXPERT_PARAMS[env.task]
        self.scene = SceneReader(env)
        self.max_step_m, self.max_step_rad = max_step_m, max_step_rad
        self._phases: list[_Phase] = []

    # ---- planning -----------------------------------------------------------------------------------
    def grasp_yaw(self, obj: ObjectGeometry) -> float:
        """Gripper yaw that closes the fingers across the object's long axis, nearest the arm's heading.

        The fingers close along the gripper's y axis, ``(-sin yaw, cos yaw)`` in the base frame, so the yaw
        equals the long axis' direction; it is defined mod pi (mod pi/2 for a cube), and the representative
        nearest the direction from the base to the object is taken (the wrist turns least).
        """
        period = math.pi / 2 if self.params.symmetric_quarter_turn else math.pi
        heading = math.atan2(obj.center[1], obj.center[0])
        return heading + _wrap(obj.yaw - heading, period)

    def reset(self) -> None:
        """Plan the episode from the current scene (call right after ``env.reset``)."""
        p = self.params
        src = self.scene.source()
        rot0, pos0 = self.scene.ee_pose()
        self._target = (rot0.copy(), pos0.copy())
        self._yaw = self.grasp_yaw(src)
        grasp_rot = _rot_z(self._yaw)
        height = src.top - src.bottom
        grasp_z = src.bottom + max(p.grasp_min_z, p.grasp_height * height)
        xy = src.highest_section()[:2] if p.grasp_highest_section else src.center[:2]
        grasp = np.array([xy[0], xy[1], grasp_z])
        self._grasp = grasp
        # (object centre - EE position, EE z - object bottom), measured once the object is lifted
        self._carry: tuple[np.ndarray, float] | None = None

        def above_grasp():
            return grasp + [0, 0, p.approach_clearance], grasp_rot

        def at_grasp():
            return grasp, grasp_rot

        def lifted():
            tgt = self.scene.target()
            return np.r_[grasp[:2], max(grasp_z, tgt.top + p.lift + (grasp_z - src.bottom))], grasp_rot

        def over_target(clearance):
            def goal():
                if self._carry is None:
                    self._measure_carry()
                tgt, obj = self.scene.target(), self._carry
                # EE such that the held object's centre is above the target's centre, its bottom at
                # target top + clearance.
                xy = tgt.center[:2] - obj[0][:2]
                z = tgt.top + clearance + obj[1]
                return np.r_[xy, z], grasp_rot

            return goal

        def retreat():
            return self._target[1] + [0, 0, p.retreat], self._target[0]

        self._phases = [
            _Phase("approach", OPEN, above_grasp, max_steps=20),
            _Phase("descend", OPEN, at_grasp, max_steps=8, tolerance=0.002),
            _Phase("close", CLOSED, None, steps=p.close_steps),
            _Phase("lift", CLOSED, lifted, max_steps=8),
            _Phase("transport", CLOSED, over_target(p.lift), max_steps=20),
            _Phase("lower", CLOSED, over_target(p.place_clearance), max_steps=8, tolerance=0.002),
            _Phase("open", OPEN, None, steps=p.open_steps),
            _Phase("retreat", OPEN, retreat, steps=3),
            _Phase("hold", OPEN, None, steps=10**6),
        ]
        self._phase_index, self._phase_steps, self._goal = 0, 0, None

    def _measure_carry(self) -> None:
        """Where the held object is relative to the EE: (centre - EE position, EE z - object bottom)."""
        obj = self.scene.source()
        _, ee = self.scene.ee_pose()
        self._carry = (obj.center - ee, ee[2] - obj.bottom)

    @property
    def phase(self) -> str:
        """Name of the current phase."""
        return self._phases[self._phase_index].name

    # ---- acting ---------------------------------------------------------------------------------------
    def act(self) -> np.ndarray:
        """The clean expert action for the current step (BridgeV2 convention, float32 (7,))."""
        while True:
            phase = self._phases[self._phase_index]
            if self._goal is None:
                if phase.goal is not None:
                    self._goal = phase.goal()
                else:
                    self._goal = (self._target[1].copy(), self._target[0].copy())
            pos_goal, rot_goal = self._goal
            rot_t, pos_t = self._target
            d_pos = pos_goal - pos_t
            d_rot = _rotvec(rot_goal @ rot_t.T)
            reached = np.linalg.norm(d_pos) < self._reach_m and np.linalg.norm(d_rot) < self._reach_rad
            if phase.steps:
                done = self._phase_steps >= phase.steps
            else:
                _, ee = self.scene.ee_pose()
                settled = np.linalg.norm(ee - pos_goal) < phase.tolerance + self._settle_margin_m
                done = (reached and settled) or self._phase_steps >= phase.max_steps
            if not done:
                break
            self._phase_index += 1
            self._phase_steps, self._goal = 0, None
        self._phase_steps += 1
        n = np.linalg.norm(d_pos)
        if n > self.max_step_m:
            d_pos = d_pos * (self.max_step_m / n)
        a = np.linalg.norm(d_rot)
        if a > self.max_step_rad:
            d_rot = d_rot * (self.max_step_rad / a)
        rpy = matrix_to_euler_sxyz(_rotvec_to_matrix(d_rot))
        return np.r_[d_pos, rpy, phase.gripper].astype(np.float32)

    def executed(self, action: np.ndarray) -> None:
        """Integrate the action the env executed into the controller-target estimate."""
        rot_t, pos_t = self._target
        self._target = (euler_sxyz_to_matrix(np.asarray(action[3:6], np.float64)) @ rot_t, pos_t + action[:3])


# --------------------------------------------------------------------------------------------------------
# Episodes: perturbed starts, noisy execution, recording.
# --------------------------------------------------------------------------------------------------------


EVAL_EPISODES = 24  # SimplerEnv's evaluation episode ids are 0..23
# A collected start moves the source object at least this far from its configuration: carrot, spoon and stack
# have exactly 24 start configurations (ManiSkill3 wraps episode_id mod 24), all of them evaluation episodes.
MIN_START_OFFSET = 0.005


@dataclass(frozen=True)
class StartPose:
    """A start state: the task's start configuration ``config_id`` with its objects moved on the table.

    ``source_dxy`` / ``target_dxy`` shift the objects (m, world frame), ``source_yaw`` turns the source
    object about the vertical (rad). The eggplant's target (the basket, part of the sink) never moves.
    """

    config_id: int
    source_dxy: tuple[float, float] = (0.0, 0.0)
    target_dxy: tuple[float, float] = (0.0, 0.0)
    source_yaw: float = 0.0

    @property
    def perturbed(self) -> bool:
        """Whether it differs from configuration ``config_id``."""
        return any(self.source_dxy) or any(self.target_dxy) or self.source_yaw != 0.0


def num_start_configs(env: SimplerWidowXEnv) -> int:
    """How many distinct start configurations the task has (``episode_id`` wraps modulo this)."""
    raw = env.maniskill_env.unwrapped
    return len(raw.xyz_configs) * len(raw.quat_configs)


def sample_start(
    env: SimplerWidowXEnv, rng: np.random.Generator, xy: float, yaw: float, target_xy: float | None = None
) -> StartPose:
    """A random start away from the evaluation set.

    The configuration is drawn among ids >= 24 when the task has more than 24 (eggplant: 64), else among
    all 24; the source object then moves uniformly within +-``xy`` (and, on a task whose configurations are
    all evaluation episodes, at least ``MIN_START_OFFSET`` from where its configuration puts it) and turns
    within +-``yaw``; the target moves within +-``target_xy`` (default ``xy``).

    Raises:
        ValueError: if ``xy`` cannot reach ``MIN_START_OFFSET`` on a task whose configurations are all
            evaluation episodes.
    """
    n = num_start_configs(env)
    if n <= EVAL_EPISODES and xy < 2 * MIN_START_OFFSET:
        raise ValueError(
            f"task '{env.task}' has {n} start configurations, all of them SimplerEnv evaluation episodes "
            f"0..{EVAL_EPISODES - 1}: collected starts must be perturbed, and perturb_xy={xy} m is too "
            f"small (use >= {2 * MIN_START_OFFSET} m)"
        )
    config_id = int(rng.integers(EVAL_EPISODES, n)) if n > EVAL_EPISODES else int(rng.integers(n))
    while True:
        dxy = rng.uniform(-xy, xy, 2) if xy > 0 else np.zeros(2)
        if n > EVAL_EPISODES or np.linalg.norm(dxy) >= MIN_START_OFFSET:
            break
    txy = xy if target_xy is None else target_xy
    target = (0.0, 0.0) if env.task == "eggplant" else tuple(float(v) for v in rng.uniform(-txy, txy, 2))
    turn = float(rng.uniform(-yaw, yaw)) if yaw > 0 else 0.0
    return StartPose(config_id, (float(dxy[0]), float(dxy[1])), target, turn)


@contextlib.contextmanager
def start_from(env: SimplerWidowXEnv, start: StartPose) -> Iterator[int]:
    """Make the next ``env.reset(options={"episode_id": i})`` start from ``start``; yields that ``i``.

    ManiSkill3's bridge envs draw a start from ``xyz_configs`` (both objects' positions) and
    ``quat_configs``: these are replaced for the duration by the single perturbed configuration, so the
    env's own reset (settling, the bounding boxes its success check uses) runs unchanged.
    """
    raw = env.maniskill_env.unwrapped
    xyz, quat = raw.xyz_configs, raw.quat_configs
    n_quat = len(quat)
    pos_id = (start.config_id % (len(xyz) * n_quat)) // n_quat
    quat_id = start.config_id % n_quat
    new_xyz = xyz[pos_id : pos_id + 1].clone()
    new_quat = quat[quat_id : quat_id + 1].clone()
    new_xyz[0, 0, :2] += torch.tensor(start.source_dxy, dtype=xyz.dtype)
    new_xyz[0, 1, :2] += torch.tensor(start.target_dxy, dtype=xyz.dtype)
    half = start.source_yaw / 2
    turn = torch.tensor([math.cos(half), 0.0, 0.0, math.sin(half)], dtype=quat.dtype)
    new_quat[0, 0] = _quat_mul(turn, new_quat[0, 0])  # the configured orientation, then a world-z turn
    raw.xyz_configs, raw.quat_configs = new_xyz, new_quat
    try:
        yield 0
    finally:
        raw.xyz_configs, raw.quat_configs = xyz, quat


def _quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return torch.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


@dataclass(frozen=True)
class ActionNoise:
    """DART-style noise on the executed action (Gaussian std per step); the clean action is recorded."""

    xyz: float = 0.0  # metres
    rot: float = 0.0  # radians, per Euler angle

    @property
    def active(self) -> bool:
        """Whether it changes anything."""
        return self.xyz > 0 or self.rot > 0


@dataclass
class EpisodeRecord:
    """One played episode: what the policy saw, the clean expert actions, and the outcome."""

    task: str
    episode_id: int  # the evaluation episode id, or the configuration a perturbed start came from
    seed: int | None
    start: StartPose | None = None  # None: the unperturbed episode ``episode_id``
    images: list[np.ndarray] = field(default_factory=list)  # (H, W, 3) uint8 before each action
    states: list[np.ndarray] = field(default_factory=list)  # (7,) float32 before each action
    actions: list[np.ndarray] = field(default_factory=list)  # (7,) clean expert actions
    executed: list[np.ndarray] = field(default_factory=list)  # (7,) what the env was sent
    phases: list[str] = field(default_factory=list)
    success_per_step: list[bool] = field(default_factory=list)

    @property
    def final_success(self) -> bool:
        """SimplerEnv's rule: success on the final step."""
        return bool(self.success_per_step) and self.success_per_step[-1]

    @property
    def any_success(self) -> bool:
        """LeRobot's rule: success at any step."""
        return any(self.success_per_step)

    @property
    def failure_phase(self) -> str:
        """Where a failed episode's expert was when it ended (its last phase); "" on success."""
        return "" if self.final_success else self.phases[-1]


def run_episode(
    env: SimplerWidowXEnv,
    expert: ScriptedExpert,
    start: int | StartPose,
    *,
    seed: int | None = None,
    noise: ActionNoise | None = None,
    rng: np.random.Generator | None = None,
    record_frames: bool = True,
) -> EpisodeRecord:
    """Play one full-length episode of the expert in ``env``.

    ``start`` is an episode id (the evaluation protocol) or a :class:`StartPose`. ``noise`` (drawn from
    ``rng``) perturbs the executed action while the clean one is recorded. ``record_frames=False`` keeps
    only the outcome, actions and phases.
    """
    rng = rng if rng is not None else np.random.default_rng(seed)
    noise = noise or ActionNoise()
    pose = start if isinstance(start, StartPose) else None
    if pose is not None and pose.perturbed:
        with start_from(env, pose) as reset_id:
            obs, _ = env.reset(seed=seed, options={"episode_id": reset_id})
    else:
        obs, _ = env.reset(seed=seed, options={"episode_id": pose.config_id if pose else int(start)})
    expert.reset()
    image_key = next(iter(obs["pixels"]))
    record = EpisodeRecord(env.task, pose.config_id if pose else int(start), seed, pose)
    for _ in range(env._max_episode_steps):
        action = expert.act()
        sent = action.copy()
        if noise.active:
            sent[:3] += rng.normal(0.0, noise.xyz, 3).astype(np.float32)
            sent[3:6] += rng.normal(0.0, noise.rot, 3).astype(np.float32)
        if record_frames:
            record.images.append(obs["pixels"][image_key])
            record.states.append(obs["agent_pos"].copy())
        record.actions.append(action)
        record.executed.append(sent)
        record.phases.append(expert.phase)
        obs, _, _, truncated, info = env.step(sent)
        expert.executed(sent)
        record.success_per_step.append(bool(info["is_success"]))
        if truncated:
            break
    return record
