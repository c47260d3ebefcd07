r"""A synthetic BridgeV2-like dataset whose verbs are partly recoverable only from the motion.

SALT (Semantically ALigned action Tokenizer) claims that aligning action tokens with language makes the
instruction's verb readable from the tokens. Measuring that honestly needs episodes where the verb is NOT
visible in the start and end states: here verbs come in groups whose start and end states are drawn from the
same distributions (same EE start, same object and goal placement, same final EE pose and gripper) while the
arm moves differently (see ``MOTION_ONLY_GROUPS`` and docs/synthetic.md):

- relocate: ``move`` (grasp, lift, transport), ``put`` (fast swoop, high arc, release from a height),
  ``place`` (slow, low lift, set down fully, slow release), ``push`` (no grasp, low contact, constant speed),
  ``slide`` (no grasp, pressing on top, fast bell-shaped stroke), ``sweep`` (no grasp, lateral oscillation);
- reorient: ``flip`` (lift and roll) vs ``turn`` (yaw in place);
- cloth: ``fold`` (corner lifted over in a high arc) vs ``unfold`` (corner dragged low and slow).

Episodes are scripted from parameterised primitives (approach, descend, grasp, lift, transport, rotate,
oscillate, push, release, idle) with per-episode speed, per-segment timing jitter and smooth pose noise, so a
tokenizer must read the motion, not memorise a template. Verb frequencies follow BridgeV2's imbalance (two
dominant verbs, ``put`` and ``move``, and a long tail); instructions use paraphrases ("set the carrot on the
plate" is a ``put``), traps whose surface verb is another class ("take the spoon out of the pot" is a
``remove``) and distractor words ("now", "please"). The ground-truth class is the motion's verb.

Schema (BridgeV2 as in ``IPEC-COMMUNITY/bridge_orig_lerobot``, 7-D state without its pad), fps 5:

- ``observation.images.image_0``: uint8 RGB (image_size x image_size), rendered with PIL: a tabletop
  seen from behind the robot, the arm, the gripper fingers and the objects, which the world
  (:mod:`lerobot_salt.envs.synthetic.world`, also the closed-loop env's) grasps, carries, pushes and drops
  as the scripted actions make it, so the first and last frames show the goal;
- ``observation.state`` float32[7]: EE x, y, z (m), roll, pitch, yaw (rad), gripper opening in [0, 1];
- ``action`` float32[7]: ``state[t+1] - state[t]`` on the 6 pose dims (the last action leads to the
  episode's final, unrecorded pose), gripper command in {0 closed, 1 open} that drives the next state;
- ``task``: the instruction; ``<root>/meta/verb_labels.json`` the ground-truth verb per episode
  (:class:`lerobot_salt.data.verbs.VerbLabels`); ``<root>/meta/synthetic.json`` the generator config.

World frame: x forward (away from the robot base), y left, z up, table at z = 0; F is an episode's frame
count.

Command::

    lerobot-salt-make-dataset --output_dir=outputs/synthetic_bridge --repo_id=local/synthetic_bridge \\
        --num_episodes=500 --seed=0

writes 500 episodes, 17,078 frames (20 to 59 per episode, mean 34.2), 446 distinct instructions and 18 verb
classes (put 135, move 80, ..., unzip 5) at 128x128 in ~50 s of CPU (~25 s on two free cores; LeRobot's own
add_frame/save_episode writer needs ~185 s of CPU: see docs/synthetic.md).

Layout: this module is the public entry (config, verb classes, vocabulary, scene sampling, instructions,
:func:`plan_episode`, :func:`generate_episode`, :func:`make_dataset`) and re-exports the public names of its siblings:
:mod:`lerobot_salt.data.schema` (FPS, robot type, feature keys), :mod:`lerobot_salt.data.synthetic_motion`
(motion primitives, verb scripts, rollout), :mod:`lerobot_salt.data.synthetic_render` (PIL camera frames),
:mod:`lerobot_salt.data.synthetic_io` (fast parquet writer, LeRobot reference writer) and, for one release,
:mod:`lerobot_salt.analysis.dataset_summary` (summary and plots of any dataset, moved out of the writer).
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from lerobot_salt.atomic import staged_directory
from lerobot_salt.data.schema import ACTION_KEY, FPS, IMAGE_KEY, ROBOT_TYPE, STATE_KEY, STATE_NAMES
from lerobot_salt.data.synthetic_io import SYNTHETIC_FILE, dataset_features, write_fast, write_lerobot
from lerobot_salt.data.synthetic_motion import MOTION_ONLY_GROUPS, VERB_SCRIPTS, Script, fit_length, rollout
from lerobot_salt.data.synthetic_render import render_frames
from lerobot_salt.data.synthetic_scene import Distractor, Scene, as_scene
from lerobot_salt.data.verbs import VerbLabels
from lerobot_salt.envs.synthetic.world import GRIPPER_NOISE, run_actions, world_state

__all__ = [
    "ACTION_KEY", "DIRECTION_WORDS", "EVAL_SEED", "FPS", "GENERATOR_VERSION", "IMAGE_KEY",
    "INSTRUCTION_TEMPLATES", "MOTION_ONLY_GROUPS", "PREFIXES", "ROBOT_TYPE", "ROTATION_WORDS", "STATE_KEY",
    "STATE_NAMES", "SUFFIXES", "SYNTHETIC_FILE", "VERB_CLASSES", "VERB_KIND", "VERB_WEIGHTS", "VOCABULARY",
    "as_scene", "dart_enabled", "dataset_features", "Distractor", "ensure_dataset", "episode_rng",
    "episode_verbs", "fill_template", "generate_episode", "generator_config", "instruction_corpus", "make_dataset",
    "make_instruction", "plan_episode", "render_frames", "sample_scene", "Scene", "SyntheticConfig",
    "verb_counts",
]  # fmt: skip

logger = logging.getLogger(__name__)

# The dataset summary moved to lerobot_salt.analysis.dataset_summary; these names resolve there for one release,
# lazily (module __getattr__), so that importing data/ never imports analysis/.
_MOVED_TO_ANALYSIS = (
    "LOW_Z",
    "format_summary",
    "motion_features",
    "plot_summary",
    "summarize",
    "write_summary",
)


def __getattr__(name: str):
    if name in _MOVED_TO_ANALYSIS:
        from lerobot_salt.analysis import dataset_summary

        return getattr(dataset_summary, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# Bump when a change alters the arrays a given seed produces. 2: states, object track and frames come from the
# world executing the scripted actions (the actions and instructions of every seed are those of version 1).
GENERATOR_VERSION = 2
# The closed-loop env's evaluation seed (lerobot_salt.envs.synthetic): its episode k draws from
# episode_rng(EVAL_SEED, k). SyntheticConfig refuses it, so no dataset shares a random stream with evaluation.
EVAL_SEED = 1_000_000_007

# fmt: off
# Verb classes (the SALT paper's names) in BridgeV2-like frequency order, with their weights.
VERB_WEIGHTS: dict[str, float] = {
    "put": 0.27, "move": 0.16, "pick up": 0.08, "place": 0.06, "push": 0.05, "slide": 0.04, "flip": 0.04,
    "turn": 0.04, "open": 0.04, "close": 0.04, "sweep": 0.03, "fold": 0.03, "take": 0.03, "remove": 0.025,
    "unfold": 0.02, "reach": 0.02, "cover": 0.015, "unzip": 0.01,
}
VERB_CLASSES: tuple[str, ...] = tuple(VERB_WEIGHTS)


# What the verb manipulates (how the scene is sampled and drawn).
VERB_KIND: dict[str, str] = {
    **dict.fromkeys(("put", "move", "place", "push", "slide", "flip", "turn", "pick up", "reach"), "rigid"),
    "take": "container", "remove": "container", "sweep": "pile", "open": "drawer", "close": "drawer",
    "fold": "cloth", "unfold": "cloth", "cover": "sheet", "unzip": "zipper",
}

# Instruction templates per class: the first uses the class verb, the others are paraphrases (some with
# another class's surface verb: the class is always the motion's verb). Slots: {obj} the manipulated thing,
# {loc} the goal or container, {dir} the direction of the displacement, {rot} the turning direction.
INSTRUCTION_TEMPLATES: dict[str, tuple[str, ...]] = {
    "put": ("put the {obj} on the {loc}", "put the {obj} in the {loc}", "set the {obj} on the {loc}",
            "drop the {obj} onto the {loc}", "put {obj} on {loc}"),
    "move": ("move the {obj} to the {loc}", "move the {obj} {dir}", "shift the {obj} over to the {loc}",
             "relocate the {obj} {dir}"),
    "pick up": ("pick up the {obj}", "pick the {obj} up", "lift the {obj}", "grab the {obj} and hold it"),
    "place": ("place the {obj} on the {loc}", "carefully lay the {obj} on the {loc}",
              "position the {obj} on the {loc}"),
    "push": ("push the {obj} {dir}", "push the {obj} to the {loc}", "shove the {obj} {dir}",
             "nudge the {obj} toward the {loc}"),
    "slide": ("slide the {obj} {dir}", "slide the {obj} to the {loc}", "glide the {obj} over to the {loc}"),
    "flip": ("flip the {obj}", "flip the {obj} over", "turn the {obj} upside down", "flip {obj} upright"),
    "turn": ("turn the {obj} {rot}", "rotate the {obj} {rot}", "twist the {obj} {rot}", "turn the {obj}"),
    "open": ("open the {obj}", "pull the {obj} open", "pull open the {obj}"),
    "close": ("close the {obj}", "shut the {obj}", "push the {obj} closed"),
    "sweep": ("sweep the {obj} {dir}", "sweep the {obj} into the {loc}", "brush the {obj} into the {loc}"),
    "fold": ("fold the {obj}", "fold the {obj} in half", "fold the {obj} {dir}"),
    "take": ("take the {obj} out of the {loc}", "take the {obj}", "get the {obj} from the {loc}"),
    "remove": ("remove the {obj} from the {loc}", "take the {obj} out of the {loc}",
               "pull the {obj} out of the {loc}"),
    "unfold": ("unfold the {obj}", "spread out the {obj}", "lay the {obj} out flat"),
    "reach": ("reach for the {obj}", "reach toward the {obj}", "go to the {obj}", "move toward the {obj}"),
    "cover": ("cover the {loc} with the {obj}", "put the {obj} over the {loc}",
              "drape the {obj} over the {loc}"),
    "unzip": ("unzip the {obj}", "open the zipper of the {obj}", "pull the zipper on the {obj}"),
}
PREFIXES = ("now ", "please ", "next, ", "robot, ", "can you ")
SUFFIXES = (" please", " now", " carefully", " on the table", " with the gripper")

# Slot words and the RGB colour each is drawn with.
_RIGID = {
    "carrot": (232, 118, 30), "spoon": (185, 188, 198), "red block": (205, 40, 40),
    "green block": (50, 160, 60), "blue cup": (45, 85, 205), "pot": (75, 75, 80), "banana": (236, 212, 60),
    "eggplant": (112, 50, 132), "corn": (242, 200, 80), "mushroom": (204, 170, 128),
    "sponge": (178, 222, 62), "lid": (35, 35, 38),
}
_PLACES = {
    "plate": (238, 238, 238), "towel": (70, 110, 192), "pan": (60, 60, 64), "cutting board": (205, 160, 110),
    "basket": (150, 100, 50), "tray": (125, 125, 135), "napkin": (232, 222, 200),
}
_CLOTHS = {"towel": (70, 110, 192), "cloth": (200, 60, 80), "napkin": (232, 222, 200)}
# Per kind: (manipulated things, goal or container things).
VOCABULARY: dict[str, tuple[dict[str, tuple[int, int, int]], dict[str, tuple[int, int, int]]]] = {
    "rigid": (_RIGID, _PLACES),
    "container": (_RIGID, {"bowl": (236, 236, 226), "pot": (75, 75, 80), "basket": (150, 100, 50)}),
    "pile": ({"beans": (122, 62, 40), "rice": (242, 240, 222), "crumbs": (190, 150, 92)},
             {"dustpan": (50, 50, 52), "tray": (125, 125, 135), "corner": (170, 130, 90)}),
    "drawer": ({"drawer": (120, 84, 52), "top drawer": (110, 78, 50), "cabinet drawer": (132, 94, 60)}, {}),
    "cloth": (_CLOTHS, {}),
    "sheet": (_CLOTHS, _RIGID),
    "zipper": ({"bag": (40, 90, 60), "backpack": (160, 40, 40), "pencil case": (40, 60, 140)}, {}),
}
# fmt: on
DIRECTION_WORDS = {"+x": "forward", "-x": "backward", "+y": "to the left", "-y": "to the right"}
ROTATION_WORDS = {1: "counterclockwise", -1: "clockwise"}

# Workspace (m) of object and goal positions.
_X_RANGE, _Y_RANGE = (0.22, 0.44), (-0.15, 0.15)


@dataclass
class SyntheticConfig:
    """What the synthetic generator draws; a seed and this config fix every array."""

    # Number of episodes.
    num_episodes: int = 500
    # Seed of everything (verb order, scenes, motions, instructions).
    seed: int = 0
    # Side of the square RGB camera image in pixels.
    image_size: int = 128
    # Episode length bounds in frames (BridgeV2 averages ~35 at 5 fps); scripts are time-scaled or padded
    # with idle frames to fit.
    min_length: int = 20
    max_length: int = 60
    # Verb classes to generate (default: all 18, VERB_CLASSES); frequencies follow VERB_WEIGHTS.
    verbs: list[str] = field(default_factory=lambda: list(VERB_CLASSES))
    # Every verb gets at least this many episodes (5 keeps a 5-fold stratified probe possible).
    min_episodes_per_verb: int = 5
    # Scale of the smooth pose noise (1.0: ~2 mm and ~0.01 rad per step, AR(1) with decay 0.7).
    noise: float = 1.0
    # Probability that an instruction uses a paraphrase template instead of the class verb's own.
    paraphrase_prob: float = 0.35
    # Probability of a distractor prefix ("now ", "please ") and, independently, of a suffix.
    distractor_prob: float = 0.25
    # Draw the 1-3 distractor objects on the table. False keeps every random draw (the same seed gives the
    # same scenes, motions, instructions and actions) and only leaves them out of the scene: the camera then
    # shows the manipulated thing and its goal alone (no instruction grounding needed to find the object).
    distractors: bool = True
    # Processes that render and PNG-encode episodes while the main process writes (0: all in-process).
    num_workers: int = 2
    # "fast": LeRobot metadata + direct parquet writing (the same files, faster); "lerobot": LeRobot's own
    # add_frame / save_episode writer (the reference). Their measured times: docs/synthetic.md, "Writing".
    writer: str = "fast"
    # Parquet data file size (MB) before rolling over to the next file (LeRobot's default: 100).
    data_files_size_in_mb: float = 100.0
    # Corrective demonstrations (DART, lerobot_salt.envs.synthetic.dart): when either std is > 0, every episode
    # is executed by a closed-loop expert tracking the script's poses, with Gaussian noise of this std added to
    # each executed translation (m) and rotation (rad) delta; the observations seen and the clean (corrective)
    # actions are recorded. 0 and 0: the scripted episodes (the dataset of every earlier version).
    dart_xyz: float = 0.0
    dart_rot: float = 0.0
    # Keep only episodes whose noisy run succeeds (the env's success checks): re-run with new noise up to
    # dart_tries times, else keep the noise-free demonstration (counted in meta/synthetic.json's "dart").
    dart_success_only: bool = False
    dart_tries: int = 4

    def __post_init__(self) -> None:
        unknown = [v for v in self.verbs if v not in VERB_WEIGHTS]
        if unknown:
            raise ValueError(f"Unknown verb classes {unknown} in `verbs`; valid: {list(VERB_CLASSES)}")
        if not self.verbs:
            raise ValueError("`verbs` is empty: name at least one of " + str(list(VERB_CLASSES)))
        if self.seed == EVAL_SEED:
            raise ValueError(
                f"`seed` {EVAL_SEED} is reserved for the closed-loop env's evaluation episodes "
                "(lerobot_salt.envs.synthetic): training data must not share their random streams; pick another"
            )
        if self.num_episodes < 1:
            raise ValueError(f"`num_episodes` must be >= 1. Got {self.num_episodes}.")
        if self.num_episodes < self.min_episodes_per_verb * len(self.verbs):
            raise ValueError(
                f"{self.num_episodes} episodes cannot give {len(self.verbs)} verbs "
                f"{self.min_episodes_per_verb} episodes each: raise `num_episodes` or lower "
                "`min_episodes_per_verb`."
            )
        if not 8 <= self.image_size <= 1024:
            raise ValueError(f"`image_size` must be in [8, 1024]. Got {self.image_size}.")
        if not 8 <= self.min_length <= self.max_length:
            raise ValueError(
                f"Need 8 <= `min_length` <= `max_length`. Got {self.min_length} and {self.max_length}."
            )
        if self.writer not in ("fast", "lerobot"):
            raise ValueError(f"`writer` must be 'fast' or 'lerobot'. Got {self.writer!r}.")
        if self.data_files_size_in_mb <= 0:
            raise ValueError(f"`data_files_size_in_mb` must be > 0. Got {self.data_files_size_in_mb}.")
        for name in ("paraphrase_prob", "distractor_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"`{name}` must be in [0, 1]. Got {getattr(self, name)}.")
        for name, unit, most in (("dart_xyz", "m", 0.05), ("dart_rot", "rad", 0.5)):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= most):
                raise ValueError(
                    f"`{name}` is the std ({unit}) of the noise on each executed step: it must be in [0, {most}] "
                    f"(the largest scripted steps are ~0.07 m and ~1.2 rad). Got {value}."
                )
        if self.dart_success_only and not dart_enabled(self):
            raise ValueError("`dart_success_only` filters noisy runs: set `dart_xyz` or `dart_rot` > 0 too")
        if self.dart_tries < 1:
            raise ValueError(f"`dart_tries` must be >= 1. Got {self.dart_tries}.")


_DART_FIELDS = ("dart_xyz", "dart_rot", "dart_success_only", "dart_tries")


def dart_enabled(cfg: SyntheticConfig) -> bool:
    """Whether ``cfg`` collects corrective (DART) demonstrations instead of the scripted episodes."""
    return cfg.dart_xyz > 0.0 or cfg.dart_rot > 0.0


def generator_config(cfg: SyntheticConfig) -> dict:
    """The generator fields of ``cfg`` (a subclass's extra fields dropped), as written to synthetic.json.

    The ``dart_*`` fields only when DART is on: a scripted dataset's config is the one earlier versions wrote
    (so ``ensure_dataset`` still reuses their datasets).
    """
    keep = [f.name for f in fields(SyntheticConfig) if dart_enabled(cfg) or f.name not in _DART_FIELDS]
    return {name: getattr(cfg, name) for name in keep}


# ----------------------------------------------------------------------------------------------------------
# Scenes and episodes.


def _sample_xy(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(*_X_RANGE), rng.uniform(*_Y_RANGE)])


def _sample_goal(rng: np.random.Generator, o: np.ndarray, dist: tuple[float, float]) -> np.ndarray:
    """A goal at a distance in ``dist`` from ``o``, inside the workspace (rejection sampling)."""
    while True:
        a, r = rng.uniform(0, 2 * np.pi), rng.uniform(*dist)
        d = o + r * np.array([np.cos(a), np.sin(a)])
        if (
            _X_RANGE[0] - 0.02 <= d[0] <= _X_RANGE[1] + 0.02
            and _Y_RANGE[0] - 0.02 <= d[1] <= _Y_RANGE[1] + 0.02
        ):
            return d


def sample_scene(rng: np.random.Generator, verb: str) -> Scene:
    """Object, goal and per-episode heights; verbs of one motion-only group draw them identically."""
    kind = VERB_KIND[verb]
    things, places = VOCABULARY[kind]
    obj = list(things)[rng.integers(len(things))]
    loc = list(places)[rng.integers(len(places))] if places else ""
    if verb in ("pick up", "reach", "flip", "turn"):  # in place: no goal
        loc = ""
    height = rng.uniform(0.025, 0.04)
    # The draws in this order (the order of the 0.1.0 scene dict's keys): a seed's scenes never change.
    radius, width = rng.uniform(0.018, 0.026), rng.uniform(0.2, 0.4)
    grasp_z = 0.5 * height + rng.uniform(-0.003, 0.003)
    hover, retreat = rng.uniform(0.07, 0.11), rng.uniform(0.10, 0.15)
    neutral, rot_sign = rng.normal(0.0, 0.03, size=3), float(rng.choice([-1.0, 1.0]))
    handle_z = rng.uniform(0.04, 0.06)
    o = _sample_xy(rng)
    cabinet_x = None
    if kind == "drawer":  # the handle moves along -x (open) or +x (close) by the pull distance
        o = np.array([rng.uniform(0.30, 0.40), rng.uniform(-0.10, 0.10)])
        front, pull = o.copy(), rng.uniform(0.08, 0.13)
        out = front - np.array([pull, 0.0])
        o, d = (front, out) if verb == "open" else (out, front)
        cabinet_x = front[0]
    elif kind in ("cloth", "zipper"):
        d = _sample_goal(rng, o, (0.08, 0.14))
    elif kind == "sheet":
        d = _sample_goal(rng, o, (0.10, 0.16))
    elif verb in ("pick up", "take", "reach", "flip", "turn"):
        d = o.copy()
    else:
        d = _sample_goal(rng, o, (0.08, 0.16))
    distractors = _sample_distractors(rng, [o, d], exclude=obj)
    camera = rng.normal(0.0, [0.01, 0.01, 0.01])
    table = np.array([150.0, 112.0, 72.0]) + rng.normal(0.0, 8.0, size=3)
    return Scene(
        verb=verb, kind=kind, obj=obj, loc=loc, obj_color=np.array(things[obj], dtype=float),
        loc_color=np.array(places[loc], dtype=float) if loc else np.zeros(3), height=height, radius=radius,
        width=width, grasp_z=grasp_z, hover=hover, retreat=retreat, neutral=neutral, rot_sign=rot_sign,
        handle_z=handle_z, cabinet_x=cabinet_x, o=o, d=d, distractors=distractors, camera=camera, table=table,
    )  # fmt: skip


def _sample_distractors(rng: np.random.Generator, avoid: list[np.ndarray], exclude: str) -> list[Distractor]:
    names = [n for n in _RIGID if n != exclude]
    out = []
    for _ in range(int(rng.integers(1, 4))):
        for _attempt in range(20):
            xy = _sample_xy(rng)
            if all(math.hypot(*(xy - a)) > 0.07 for a in avoid):
                break
        name = names[rng.integers(len(names))]
        out.append(Distractor(xy=xy, color=np.array(_RIGID[name], float), yaw=rng.uniform(0, np.pi)))
        avoid = [*avoid, xy]
    return out


def make_instruction(
    rng: np.random.Generator, sc: Scene, paraphrase_prob: float, distractor_prob: float
) -> str:
    """An instruction for the scene's verb: canonical or paraphrase template, optional distractor words."""
    sc = as_scene(sc)
    templates = INSTRUCTION_TEMPLATES[sc.verb]
    template = templates[0]
    if len(templates) > 1 and rng.random() < paraphrase_prob:
        template = templates[1 + rng.integers(len(templates) - 1)]
    text = fill_template(template, sc)
    if rng.random() < distractor_prob:
        text = PREFIXES[rng.integers(len(PREFIXES))] + text
    if rng.random() < distractor_prob:
        text = text + SUFFIXES[rng.integers(len(SUFFIXES))]
    return text


def fill_template(template: str, sc: Scene) -> str:
    """``template`` with the scene's slot words (the generator's instructions and the env's own templates).

    {obj} the manipulated thing, {loc} the goal or container, {dir} the main axis of the goal displacement,
    {rot} the turning direction.
    """
    sc = as_scene(sc)
    v = sc.d - sc.o
    axis = ("+x" if v[0] > 0 else "-x") if abs(v[0]) >= abs(v[1]) else ("+y" if v[1] > 0 else "-y")
    return template.format(
        obj=sc.obj, loc=sc.loc, dir=DIRECTION_WORDS[axis], rot=ROTATION_WORDS[int(sc.rot_sign)]
    )


def instruction_corpus() -> list[str]:
    """Instructions covering every template, slot word, direction, prefix and suffix (sorted, unique).

    Not every combination (there are ~10^5): a text tokenizer trained on these has seen every word the
    generator can produce.
    """
    out: set[str] = set()
    for verb, templates in INSTRUCTION_TEMPLATES.items():
        things, places = VOCABULARY[VERB_KIND[verb]]
        things, places = list(things), list(places) or [""]
        dirs, rots = list(DIRECTION_WORDS.values()), list(ROTATION_WORDS.values())
        for template in templates:
            for i in range(max(len(things), len(places), len(dirs))):
                out.add(
                    template.format(
                        obj=things[i % len(things)], loc=places[i % len(places)], dir=dirs[i % len(dirs)],
                        rot=rots[i % len(rots)],
                    )
                )  # fmt: skip
        canonical = templates[0].format(obj=things[0], loc=places[0], dir=dirs[0], rot=rots[0])
        out.update(p + canonical for p in PREFIXES)
        out.update(canonical + s for s in SUFFIXES)
    return sorted(out)


def plan_episode(
    rng: np.random.Generator, verb: str, cfg: SyntheticConfig | None = None, script_verb: str | None = None
) -> dict:
    """Scene, start pose, scripted actions, gripper noise and instruction of one episode; nothing executed.

    The random draws, in order: scene, start pose, speed, script, pose noise, gripper noise (one value per
    frame), instruction. ``script_verb`` runs another verb's script in ``verb``'s scene (the instruction
    stays ``verb``'s): how a motion-only sibling's expert is judged in this verb's scene.

    Returns:
        ``scene`` (:class:`Scene`), ``start`` (6,) float64, ``action`` (F, 7) float32 (pose deltas and the gripper
        command), ``gripper_noise`` (F + 1,) float64, ``task`` (str), ``verb`` (str).
    """
    script_verb = script_verb or verb
    for name in (verb, script_verb):
        if name not in VERB_SCRIPTS:
            raise ValueError(f"Unknown verb {name!r}; valid: {list(VERB_CLASSES)}")
    cfg = cfg or SyntheticConfig()
    sc = sample_scene(rng, verb)
    if not cfg.distractors:
        sc = sc.without_distractors()
    start = np.concatenate(
        [rng.normal([0.27, 0.0, 0.16], [0.015, 0.02, 0.01]), rng.normal(0.0, 0.03, size=3)]
    )
    script = Script(rng, start, speed=rng.uniform(1.0, 1.5))
    script.idle(int(rng.integers(0, 4)))
    VERB_SCRIPTS[script_verb](script, sc, rng)
    script.idle(int(rng.integers(1, 3)))  # come to rest: the last frames show the final state
    segments = fit_length(script.segments, script, cfg.min_length, cfg.max_length)
    roll = rollout(segments, start, rng, cfg.noise)
    poses = roll["poses"]  # (F+1, 6)
    action = np.concatenate([np.diff(poses, axis=0), roll["grip"][:, None]], axis=1).astype(np.float32)
    gripper_noise = rng.normal(0.0, GRIPPER_NOISE, size=len(poses))
    task = make_instruction(rng, sc, cfg.paraphrase_prob, cfg.distractor_prob)
    return {
        "scene": sc, "start": start, ACTION_KEY: action, "gripper_noise": gripper_noise, "task": task,
        "verb": verb,
    }  # fmt: skip


def generate_episode(
    rng: np.random.Generator,
    verb: str,
    cfg: SyntheticConfig | None = None,
    render: bool = True,
    script_verb: str | None = None,
) -> dict:
    """Script one episode of ``verb`` (:func:`plan_episode`), execute its actions in the world, render it.

    The world (:class:`lerobot_salt.envs.synthetic.world.World`, the closed-loop env's own) integrates the
    actions into EE poses and the gripper opening and moves the objects (grasp, carry, push, drag, fall).

    Args:
        rng: the episode's random generator (all randomness is drawn from it).
        verb: a class of ``VERB_CLASSES``.
        cfg: lengths, noise, instruction and image settings (default ``SyntheticConfig()``).
        render: also render the camera frames (``IMAGE_KEY``); without, ~20x faster.
        script_verb: execute this verb's script instead (see :func:`plan_episode`).

    Returns:
        ``observation.state`` (F, 7) float32, ``action`` (F, 7) float32, ``object`` (F, 5) float32 (x, y, z,
        roll, yaw of the manipulated thing), ``task`` (str), ``verb`` (str), ``scene`` (:class:`Scene`, what the
        renderer draws), ``start`` (6,) and ``gripper_noise`` (F + 1,) (what the world was started with),
        and, with ``render``, ``observation.images.image_0`` (F, H, W, 3) uint8.
    """
    cfg = cfg or SyntheticConfig()
    plan = plan_episode(rng, verb, cfg, script_verb)
    world = run_actions(plan["scene"], plan["start"], plan[ACTION_KEY], plan["gripper_noise"])
    traj = world.traj
    state = [
        world_state(ee, g, n) for ee, g, n in zip(traj.ee, traj.grip, plan["gripper_noise"], strict=True)
    ]
    episode = {
        **plan,
        STATE_KEY: np.array(state[:-1], dtype=np.float32),  # (F, 7): the last frame is unrecorded
        "object": np.array(traj.obj[:-1], dtype=np.float32),
    }
    if render:
        episode[IMAGE_KEY] = np.stack([np.asarray(im) for im in render_frames(episode, cfg.image_size)])
    return episode


def verb_counts(cfg: SyntheticConfig) -> dict[str, int]:
    """Episodes per verb: ``VERB_WEIGHTS`` shares by largest remainder, each raised to the minimum.

    Raised counts are taken from the largest classes, so the total stays ``cfg.num_episodes``.
    """
    weights = np.array([VERB_WEIGHTS[v] for v in cfg.verbs])
    share = weights / weights.sum() * cfg.num_episodes
    counts = np.floor(share).astype(int)
    for i in np.argsort(-(share - counts), kind="stable")[: cfg.num_episodes - counts.sum()]:
        counts[i] += 1
    for i in range(len(counts)):
        while counts[i] < cfg.min_episodes_per_verb:
            counts[int(np.argmax(counts))] -= 1
            counts[i] += 1
    return dict(zip(cfg.verbs, counts.tolist(), strict=True))


def episode_verbs(cfg: SyntheticConfig) -> list[str]:
    """The verb of every episode: ``verb_counts`` shuffled with the seed."""
    verbs = [v for v, n in verb_counts(cfg).items() for _ in range(n)]
    order = np.random.default_rng([cfg.seed, 2**31]).permutation(len(verbs))
    return [verbs[i] for i in order]


def episode_rng(seed: int, episode_index: int) -> np.random.Generator:
    """The independent random stream of one episode (does not depend on the worker count)."""
    return np.random.default_rng([seed, episode_index])


def _check_output(root: Path, overwrite: bool) -> None:
    if not root.exists():
        return
    if not overwrite:
        raise FileExistsError(f"{root} exists: choose another output directory or pass --overwrite=true")
    if not (root / "meta" / "info.json").is_file():
        raise FileExistsError(
            f"{root} exists and is not a LeRobot dataset (no meta/info.json): refusing to replace it even "
            "with --overwrite=true; remove it yourself or choose another output directory"
        )


def make_dataset(
    cfg: SyntheticConfig,
    root: str | os.PathLike,
    repo_id: str = "local/synthetic_bridge",
    overwrite: bool = False,
) -> Path:
    """Generate the dataset into ``root``: built beside it in a temp dir, then renamed into place.

    An existing ``root`` is refused unless ``overwrite`` (then the new dataset replaces it only once complete,
    and ``root`` must be a LeRobot dataset).

    Returns:
        ``root``, holding the LeRobotDataset, ``meta/verb_labels.json`` and ``meta/synthetic.json``.
    """
    from tqdm import tqdm

    root = Path(root)
    _check_output(root, overwrite)
    # Built beside root and renamed into place whole; with overwrite, the old dataset is swapped out last.
    with staged_directory(root, check=lambda r: _check_output(r, overwrite)) as build:
        start = time.perf_counter()
        verbs = episode_verbs(cfg)
        dart = None
        if dart_enabled(cfg):
            from lerobot_salt.envs.synthetic.dart import collect_episodes

            with tqdm(total=len(verbs), desc="DART episodes", unit="ep") as bar:
                episodes, dart = collect_episodes(cfg, verbs, lambda: bar.update(1))
            logger.info(
                "DART (xyz %g m, rot %g rad): the noisy runs succeeded on %.1f%% of the episodes at their first "
                "run; %.1f%% of the written episodes' runs succeed", cfg.dart_xyz, cfg.dart_rot,
                100 * dart["first_run_success"], 100 * dart["kept_success"],
            )  # fmt: skip
        else:
            episodes = [
                generate_episode(episode_rng(cfg.seed, i), v, cfg, render=False) for i, v in enumerate(verbs)
            ]
        write = write_fast if cfg.writer == "fast" else write_lerobot
        with tqdm(total=len(episodes), desc="synthetic episodes", unit="ep") as progress:
            write(build, repo_id, cfg, episodes, progress)
        counts = Counter(verbs)
        classes = sorted(counts, key=lambda v: (-counts[v], v))
        VerbLabels(source="ground_truth", classes=classes, episodes=dict(enumerate(verbs))).save(build)
        meta = {
            "generator": "lerobot_salt.data.synthetic", "generator_version": GENERATOR_VERSION,
            "repo_id": repo_id, "config": generator_config(cfg),
            "verb_counts": {v: counts[v] for v in classes},
            "motion_only_groups": {k: list(v) for k, v in MOTION_ONLY_GROUPS.items()},
        }  # fmt: skip
        if dart is not None:
            meta["dart"] = dart
        (build / SYNTHETIC_FILE).write_text(json.dumps(meta, indent=1))
        frames = sum(len(ep[STATE_KEY]) for ep in episodes)
        logger.info(
            "Wrote %d episodes, %d frames (%d verb classes) in %.1f s", len(episodes), frames, len(classes),
            time.perf_counter() - start,
        )  # fmt: skip
    return root


def ensure_dataset(
    cfg: SyntheticConfig, root: str | os.PathLike, repo_id: str = "local/synthetic_bridge"
) -> tuple[Path, bool]:
    """:func:`make_dataset` unless ``root`` already holds a dataset generated with the same config.

    Returns:
        ``(root, skipped)``.

    Raises:
        FileExistsError: ``root`` holds a dataset generated with other settings (named); it is never reused
            or deleted.
    """
    root = Path(root)
    if (root / SYNTHETIC_FILE).is_file():
        made_with = json.loads((root / SYNTHETIC_FILE).read_text())["config"]
        wanted = json.loads(json.dumps(generator_config(cfg)))
        if made_with != wanted:
            changed = ", ".join(f"{k}: {made_with.get(k)!r}" for k in wanted if made_with.get(k) != wanted[k])
            raise FileExistsError(
                f"{root} was generated with other settings ({changed}); choose another --output_dir, "
                f"or delete {root} to regenerate it"
            )
        logger.info("%s exists with the same config, skipped", root)
        return root, True
    return make_dataset(cfg, root, repo_id), False
