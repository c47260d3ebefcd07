"""The synthetic episode's ``Scene``: frozen and typed, its legacy dict (0.1.0) still read and accepted."""

import dataclasses

import numpy as np
import pytest

from lerobot_salt.data.synthetic import (
    ACTION_KEY,
    Distractor,
    Scene,
    SyntheticConfig,
    as_scene,
    episode_rng,
    fill_template,
    make_instruction,
    plan_episode,
)
from lerobot_salt.data.synthetic_render import Renderer
from lerobot_salt.envs.synthetic.success import judge
from lerobot_salt.envs.synthetic.world import run_actions

# The 0.1.0 scene dict's keys, in its order (cabinet_x only in a drawer's).
LEGACY_KEYS = [
    "verb", "kind", "obj", "loc", "obj_color", "loc_color", "height", "radius", "width", "grasp_z", "hover",
    "retreat", "neutral", "rot_sign", "handle_z", "cabinet_x", "o", "d", "distractors", "camera", "table",
]  # fmt: skip


def _legacy(sc: Scene) -> dict:
    """The scene as an old caller built it: a plain dict, arrays as lists."""
    out = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in sc.to_dict().items()}
    out["distractors"] = [{k: np.asarray(v).tolist() for k, v in d.items()} for d in out["distractors"]]
    return out


def test_scene_is_frozen_and_typed_and_to_dict_is_the_legacy_dict():
    drawer = plan_episode(episode_rng(0, 1), "open")["scene"]
    put = plan_episode(episode_rng(0, 1), "put")["scene"]
    assert isinstance(drawer, Scene) and drawer.kind == "drawer" and put.kind == "rigid"
    assert list(drawer.to_dict()) == LEGACY_KEYS
    assert list(put.to_dict()) == [k for k in LEGACY_KEYS if k != "cabinet_x"] and put.cabinet_x is None
    assert drawer.cabinet_x == max(drawer.o[0], drawer.d[0])  # open: the handle starts at the closed front
    assert all(isinstance(d, Distractor) for d in put.distractors) and 1 <= len(put.distractors) <= 3
    assert put.to_dict()["distractors"] == [d.to_dict() for d in put.distractors]
    with pytest.raises(dataclasses.FrozenInstanceError):
        put.o = np.zeros(2)
    with pytest.raises(ValueError, match="read-only"):
        put.o[0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        put.distractors[0].xy[0] = 0.0
    with pytest.raises(TypeError, match=r"frozen.*dataclasses.replace\(scene, d=\.\.\.\)"):
        put["d"] = np.zeros(2)


def test_legacy_item_reads_warn_and_give_the_dict_values():
    sc = plan_episode(episode_rng(2, 0), "turn")["scene"]
    with pytest.warns(DeprecationWarning, match=r"scene\['o'\] is deprecated.*scene\.o"):
        o = sc["o"]
    assert o is sc.o
    with pytest.warns(DeprecationWarning):
        assert sc.get("rot_sign") == sc.rot_sign in (-1.0, 1.0)
        assert sc.get("cabinet_x", "none") == "none"  # not a drawer: the dict had no such key
        assert sc["distractors"] == [d.to_dict() for d in sc.distractors]
        with pytest.raises(KeyError):
            sc["nope"]


def test_a_legacy_scene_dict_gives_the_same_world_verdict_frames_and_instructions():
    for verb in ("push", "open", "unzip"):
        plan = plan_episode(episode_rng(5, 3), verb)
        sc, legacy = plan["scene"], _legacy(plan["scene"])
        args = (plan["start"], plan[ACTION_KEY], plan["gripper_noise"])
        new, old = run_actions(sc, *args), run_actions(legacy, *args)
        for key, value in new.traj.arrays().items():
            np.testing.assert_array_equal(old.traj.arrays()[key], value)
        assert judge(verb, old.traj, legacy) == judge(verb, new.traj, sc)
        state, obj = np.r_[plan["start"], 1.0], np.array([*sc.o, 0.02, 0.0, 0.0])
        np.testing.assert_array_equal(
            np.asarray(Renderer(legacy, 32).frame(state, obj)), np.asarray(Renderer(sc, 32).frame(state, obj))
        )
        rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
        assert make_instruction(rng_a, legacy, 1.0, 1.0) == make_instruction(rng_b, sc, 1.0, 1.0)
        assert fill_template("{obj} {loc} {dir} {rot}", legacy) == fill_template(
            "{obj} {loc} {dir} {rot}", sc
        )
        again = as_scene(legacy)
        for key, value in sc.to_dict().items():
            if key == "distractors":
                assert [d.xy.tolist() + d.color.tolist() + [d.yaw] for d in again.distractors] == [
                    d.xy.tolist() + d.color.tolist() + [d.yaw] for d in sc.distractors
                ]
            else:
                np.testing.assert_array_equal(getattr(again, key), value)
        assert as_scene(sc) is sc


def test_bad_scene_dicts_are_named():
    legacy = _legacy(plan_episode(episode_rng(0, 0), "put")["scene"])
    del legacy["d"]
    with pytest.raises(ValueError, match=r"missing keys \['d'\], unknown keys \['extra'\]"):
        Scene.from_dict({**legacy, "extra": 1})
    with pytest.raises(TypeError, match="expected a Scene.*got int"):
        as_scene(42)
    drawer = plan_episode(episode_rng(0, 0), "close")["scene"]
    with pytest.raises(ValueError, match="'drawer' scene must have cabinet_x"):
        dataclasses.replace(drawer, cabinet_x=None)


def test_without_distractors_is_the_scene_of_distractors_false():
    full = plan_episode(episode_rng(4, 1), "sweep")["scene"]
    bare = plan_episode(episode_rng(4, 1), "sweep", SyntheticConfig(distractors=False))["scene"]
    assert (
        len(full.distractors) >= 1 and bare.distractors == () and full.without_distractors().distractors == ()
    )
    for key, value in full.without_distractors().to_dict().items():
        np.testing.assert_array_equal(bare.to_dict()[key], value)
