"""The scene of one synthetic episode: what :func:`lerobot_salt.data.synthetic.sample_scene` draws.

A :class:`Scene` is read by the verb scripts (:mod:`lerobot_salt.data.synthetic_motion`), the world that executes
the actions (:mod:`lerobot_salt.envs.synthetic.world`), the success checks
(:mod:`lerobot_salt.envs.synthetic.success`), the renderer (:mod:`lerobot_salt.data.synthetic_render`) and the
instruction filler. It is frozen, and so are its arrays (read-only copies): a scene is drawn once and never
changed; ``dataclasses.replace(scene, distractors=())`` gives the same scene without its clutter.

In lerobot-salt 0.1.0 a scene was a plain dict; :meth:`Scene.to_dict` gives that dict (same keys, order and
values), ``scene["o"]`` / ``scene.get("rot_sign")`` still read it (deprecated), and every function that took the
dict accepts one (:func:`as_scene`).

Coordinates are the world frame's (x forward, y left, z up, table at z = 0), metres and radians; colours RGB in
[0, 255] as floats.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np


def _frozen(value: Any) -> np.ndarray:
    """A read-only float64 copy of ``value`` (bit-identical for a float64 array)."""
    arr = np.array(value, dtype=np.float64)
    arr.flags.writeable = False
    return arr


def _freeze_arrays(obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        object.__setattr__(obj, name, _frozen(getattr(obj, name)))


@dataclass(frozen=True, eq=False, kw_only=True)
class Distractor:
    """A rigid thing on the table that no verb touches (drawn, not simulated)."""

    xy: np.ndarray  # (2,) position
    color: np.ndarray  # (3,) RGB
    yaw: float

    def __post_init__(self) -> None:
        _freeze_arrays(self, ("xy", "color"))

    def to_dict(self) -> dict[str, Any]:
        """The legacy dict (``{"xy", "color", "yaw"}``)."""
        return {"xy": self.xy, "color": self.color, "yaw": self.yaw}


# The array fields of a Scene (read-only float64 copies).
_ARRAYS = ("obj_color", "loc_color", "neutral", "o", "d", "camera", "table")


@dataclass(frozen=True, eq=False, kw_only=True)
class Scene:
    """One episode's scene; verbs of one motion-only group draw it identically (see ``sample_scene``)."""

    verb: str  # the instructed verb class
    kind: str  # what the verb manipulates: rigid, container, pile, drawer, cloth, sheet or zipper
    obj: str  # the manipulated thing's name (an instruction slot word)
    loc: str  # the goal's or container's name; "" when the verb has none
    obj_color: np.ndarray  # (3,) the thing's RGB
    loc_color: np.ndarray  # (3,) the goal's RGB (zeros without a goal)
    height: float  # the thing's height (m)
    radius: float  # its horizontal radius (m)
    width: float  # the gripper opening at which the fingers stall on it (fraction of the full opening)
    grasp_z: float  # the EE height the scripts grasp it at (m)
    hover: float  # the scripts' approach height above it (m)
    retreat: float  # the scripts' final EE height (m)
    neutral: np.ndarray  # (3,) the wrist roll, pitch, yaw the scripts end at (rad)
    rot_sign: float  # +1 counterclockwise, -1 clockwise (turn's instructed direction)
    handle_z: float  # a drawer handle's height (m)
    cabinet_x: float | None = None  # a drawer's closed handle x (m); None for the other kinds
    o: np.ndarray  # (2,) the thing's start xy
    d: np.ndarray  # (2,) its goal xy (the start for in-place verbs)
    distractors: tuple[Distractor, ...] = ()
    camera: np.ndarray  # (3,) camera eye jitter (m)
    table: np.ndarray  # (3,) the table's RGB

    def __post_init__(self) -> None:
        _freeze_arrays(self, _ARRAYS)
        object.__setattr__(self, "distractors", tuple(self.distractors))
        if (self.kind == "drawer") != (self.cabinet_x is not None):
            raise ValueError(
                f"a {self.kind!r} scene must {'' if self.kind == 'drawer' else 'not '}have cabinet_x"
            )

    # ------------------------------------------------------------------------------------ the legacy dict

    def to_dict(self) -> dict[str, Any]:
        """The scene as the dict it used to be (0.1.0), the same keys in the same order.

        ``cabinet_x`` only for a drawer; distractors as a list of ``{"xy", "color", "yaw"}`` dicts.
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "cabinet_x" and value is None:
                continue
            out[f.name] = [d.to_dict() for d in value] if f.name == "distractors" else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scene:
        """A scene from its legacy dict (what :meth:`to_dict` gives; arrays may be lists).

        Raises:
            ValueError: naming the missing or unknown keys.
        """
        names = {f.name for f in fields(cls)}
        required = names - {"cabinet_x", "distractors"}
        missing, unknown = sorted(required - set(data)), sorted(set(data) - names)
        if missing or unknown:
            raise ValueError(f"not a synthetic scene dict: missing keys {missing}, unknown keys {unknown}")
        kwargs = dict(data)
        kwargs["distractors"] = tuple(
            d if isinstance(d, Distractor) else Distractor(**d) for d in data.get("distractors", ())
        )
        return cls(**kwargs)

    def __getitem__(self, key: str) -> Any:
        """``scene[key]``: the legacy dict's value (deprecated: read the attribute)."""
        warnings.warn(
            f"scene[{key!r}] is deprecated: the scene is a Scene dataclass, read scene.{key} "
            "(or scene.to_dict())",
            DeprecationWarning,
            stacklevel=2,
        )
        legacy = self.to_dict()
        if key not in legacy:
            raise KeyError(key)
        return legacy[key]

    def get(self, key: str, default: Any = None) -> Any:
        """``scene.get(key, default)``: the legacy dict's (deprecated: read the attribute)."""
        try:
            return self[key]
        except KeyError:
            return default

    def __setitem__(self, key: str, value: Any) -> None:
        raise TypeError(
            f"a Scene is frozen: build a changed copy with dataclasses.replace(scene, {key}=...) instead of "
            f"scene[{key!r}] = ..."
        )

    def without_distractors(self) -> Scene:
        """The same scene with no distractor objects on the table."""
        return dataclasses.replace(self, distractors=())


def as_scene(scene: Scene | Mapping[str, Any]) -> Scene:
    """``scene`` itself, or the :class:`Scene` of a legacy scene dict (:meth:`Scene.from_dict`)."""
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping):
        return Scene.from_dict(scene)
    raise TypeError(f"expected a Scene (or its legacy dict), got {type(scene).__name__}")
