"""Rendering of the synthetic episodes' camera frames: a pinhole camera behind and above the robot base.

:class:`Renderer` (and :func:`render_frames`, over an episode) draws, with PIL polygons, the table, the static scene (goal marker, container, cabinet,
bag, distractors), the manipulated thing at its tracked pose, the EE's shadow, the arm and the two gripper
fingers, one RGB image per state of an episode from :func:`lerobot_salt.data.synthetic.generate_episode`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
from PIL import Image, ImageDraw

from lerobot_salt.data.synthetic_motion import STATE_KEY, unit_vector
from lerobot_salt.data.synthetic_scene import Scene, as_scene


class _Camera:
    def __init__(self, size: int, jitter: np.ndarray):
        self.eye = np.array([-0.10, 0.0, 0.50]) + jitter
        forward = unit_vector(np.array([0.33, 0.0, 0.0]) - self.eye)
        right = unit_vector(np.cross(forward, [0.0, 0.0, 1.0]))
        self.rot = np.stack([right, np.cross(right, forward), forward])  # (3, 3) world -> camera
        self.focal, self.center = 1.7 * size, size / 2

    def project(self, pts: np.ndarray) -> list[float]:
        """World points (N, 3) -> flat pixel list [u0, v0, u1, v1, ...] for PIL."""
        c = (np.atleast_2d(pts) - self.eye) @ self.rot.T  # (N, 3)
        uv = np.stack(
            [self.center + self.focal * c[:, 0] / c[:, 2], self.center - self.focal * c[:, 1] / c[:, 2]], 1
        )
        return uv.ravel().tolist()


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (3, 3): BridgeV2's roll/pitch/yaw (transforms3d ``sxyz``)."""
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return rz @ ry @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])


def _rect(
    center: np.ndarray, half: tuple[float, float], yaw: float, z: float, roll: float = 0.0
) -> np.ndarray:
    """Corners (4, 3) of a rectangle of half sizes ``half`` rotated by roll (about its x) then yaw."""
    lx, ly = half
    local = np.array([[lx, ly, 0.0], [lx, -ly, 0.0], [-lx, -ly, 0.0], [-lx, ly, 0.0]])
    return local @ _rotation(roll, 0.0, yaw).T + np.array([center[0], center[1], z])


def _disc(center: np.ndarray, radius: float, z: float, n: int = 12) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.full(n, z)], 1)


def _rgb(c: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(v) for v in np.clip(c, 0, 255))


def _background(sc: Scene, cam: _Camera, size: int) -> Image.Image:
    """Wall, table, goal marker, container, cabinet, bag and distractors: whatever does not move."""
    im = Image.new("RGB", (size, size), (88, 92, 100))
    draw = ImageDraw.Draw(im)
    draw.polygon(cam.project(_rect(np.array([0.35, 0.0]), (0.27, 0.34), 0.0, 0.0)), fill=_rgb(sc.table))
    for dis in sc.distractors:
        draw.polygon(cam.project(_rect(dis.xy, (0.018, 0.014), dis.yaw, 0.03)), fill=_rgb(dis.color))
    kind, o, d = sc.kind, sc.o, sc.d
    if kind in ("rigid", "pile") and sc.loc:
        shape = (
            _disc(d, 0.045, 0.001)
            if sc.loc in ("plate", "pan", "corner")
            else _rect(d, (0.04, 0.04), 0.3, 0.001)
        )
        draw.polygon(cam.project(shape), fill=_rgb(sc.loc_color))
    elif kind == "container":
        draw.polygon(cam.project(_disc(o, 0.05, 0.002)), fill=_rgb(sc.loc_color))
        draw.polygon(cam.project(_disc(o, 0.038, 0.002)), fill=_rgb(0.7 * sc.loc_color))
    elif kind == "sheet":
        draw.polygon(cam.project(_rect(d, (0.018, 0.014), 0.0, 0.03)), fill=_rgb(sc.loc_color))
    elif kind == "drawer":
        body = _rect(np.array([sc.cabinet_x + 0.07, o[1]]), (0.07, 0.08), 0.0, 0.06)
        draw.polygon(cam.project(body), fill=_rgb(0.6 * sc.obj_color))
    elif kind == "zipper":
        mid, u = 0.5 * (o + d), unit_vector(d - o)
        half = (0.5 * np.linalg.norm(d - o) + 0.03, 0.05)
        draw.polygon(cam.project(_rect(mid, half, math.atan2(u[1], u[0]), 0.02)), fill=_rgb(sc.obj_color))
        draw.line(cam.project(np.array([[*o, 0.021], [*d, 0.021]])), fill=(20, 20, 20), width=1)
    return im


def _draw_object(draw: ImageDraw.ImageDraw, sc: Scene, obj: np.ndarray, cam: _Camera) -> None:
    """The manipulated thing at pose ``obj`` (x, y, z, roll, yaw)."""
    kind, color, xy, z = sc.kind, sc.obj_color, obj[:2], float(obj[2])
    if kind in ("rigid", "container"):
        if z > 0.5 * sc.height + 0.005:  # shadow while lifted
            draw.polygon(cam.project(_disc(xy, sc.radius, 0.001, 8)), fill=_rgb(0.55 * sc.table))
        flipped = math.cos(obj[3]) < 0
        top = _rect(xy, (sc.radius, 0.7 * sc.radius), float(obj[4]), z + 0.5 * sc.height, float(obj[3]))
        draw.polygon(cam.project(top), fill=_rgb(0.55 * color if flipped else color))
    elif kind == "pile":
        for k in range(7):
            a = 2 * np.pi * k / 7
            p = cam.project(np.array([xy[0] + 0.015 * np.cos(a), xy[1] + 0.015 * np.sin(a), 0.005]))
            r = max(1.0, cam.focal * 0.006 / 0.6)
            draw.ellipse([p[0] - r, p[1] - r, p[0] + r, p[1] + r], fill=_rgb(color))
    elif kind == "cloth":  # a square with diagonal o-d: a flat half plus the flap the grasped corner moves
        o, d = sc.o, sc.d
        mid, half = 0.5 * (o + d), 0.5 * (d - o)
        side1, side2 = mid + np.array([-half[1], half[0]]), mid - np.array([-half[1], half[0]])
        flat = d if sc.verb == "fold" else o  # unfold starts folded: the flap lies on the flat half
        draw.polygon(
            cam.project(np.array([[*side1, 0.002], [*flat, 0.002], [*side2, 0.002]])), fill=_rgb(color)
        )
        flap = np.array([[*side1, 0.003], [*xy, z], [*side2, 0.003]])
        draw.polygon(cam.project(flap), fill=_rgb(0.8 * color + 0.2 * 255))
    elif kind == "sheet":
        u = unit_vector(sc.d - sc.o)
        draw.polygon(
            cam.project(_rect(xy + 0.04 * u, (0.045, 0.045), math.atan2(u[1], u[0]), z)), fill=_rgb(color)
        )
    elif kind == "drawer":
        x0, y = sc.cabinet_x + 0.1, float(obj[1])  # the drawer box from inside the cabinet to the handle
        top = _rect(np.array([0.5 * (x0 + obj[0]), y]), (0.5 * (x0 - obj[0]), 0.075), 0.0, 0.055)
        draw.polygon(cam.project(top), fill=_rgb(color))
        draw.line(
            cam.project(np.array([[obj[0], y - 0.03, z], [obj[0], y + 0.03, z]])), fill=(30, 30, 30), width=2
        )
    elif kind == "zipper":
        draw.line(cam.project(np.array([[*sc.o, 0.022], [*xy, 0.022]])), fill=(230, 230, 230), width=2)
        draw.polygon(cam.project(_rect(xy, (0.008, 0.008), 0.0, z)), fill=(210, 180, 40))


def _draw_gripper(draw: ImageDraw.ImageDraw, state: np.ndarray, cam: _Camera, size: int) -> None:
    """The arm (a thick line from the base) and the two fingers, rotated by the EE roll/pitch/yaw."""
    x, y, z, roll, pitch, yaw, g = (float(v) for v in state)
    width = max(1, size // 24)
    draw.line(cam.project(np.array([[0.02, 0.0, 0.16], [x, y, z + 0.05]])), fill=(40, 40, 45), width=width)
    rot = _rotation(roll, pitch, yaw)
    half = 0.006 + 0.022 * g
    for side in (-1.0, 1.0):
        finger = np.array([[0.0, side * half, 0.035], [0.0, side * half, 0.0]]) @ rot.T + np.array([x, y, z])
        draw.line(cam.project(finger), fill=(235, 235, 240), width=max(1, width // 2 + 1))


class Renderer:
    """Draws one scene's frames: the static background once, then the moving parts per frame."""

    def __init__(self, sc: Scene, image_size: int):
        sc = as_scene(sc)
        self.sc, self.size = sc, image_size
        self.cam = _Camera(image_size, sc.camera)
        self.background = _background(sc, self.cam, image_size)

    def frame(self, state: np.ndarray, obj: np.ndarray) -> Image.Image:
        """The camera frame for EE/gripper ``state`` (7,) and manipulated thing pose ``obj`` (5,)."""
        sc, cam = self.sc, self.cam
        im = self.background.copy()
        draw = ImageDraw.Draw(im)
        shadow = _disc(state[:2], 0.012 + 0.08 * float(state[2]), 0.001, 8)
        draw.polygon(cam.project(shadow), fill=_rgb(0.7 * sc.table))
        _draw_object(draw, sc, obj, cam)
        _draw_gripper(draw, state, cam, self.size)
        return im


def render_frames(episode: dict, image_size: int) -> Iterator[Image.Image]:
    """The episode's camera frames as PIL RGB images (one per state)."""
    renderer = Renderer(episode["scene"], image_size)
    for state, obj in zip(episode[STATE_KEY], episode["object"], strict=True):
        yield renderer.frame(state, obj)
