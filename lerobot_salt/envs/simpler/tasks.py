"""The four SimplerEnv WidowX (BridgeV2) visual-matching tasks: env id, instruction, horizon, asset files."""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from lerobot_salt.data.schema import FPS

CONTROL_FPS = FPS  # BridgeV2 and the ManiSkill3 port both control at 5 Hz (data/schema.py).

# Where the bridge tasks' files live under the ManiSkill asset root's data/.
BRIDGE_ASSETS = "tasks/bridge_v2_real2sim_dataset"
_COMMON_ASSETS = ("robots/widowx/wx250s.urdf", "robots/widowx/wx250s.srdf")


@dataclass(frozen=True)
class SimplerTask:
    """One SimplerEnv WidowX task: its ManiSkill3 env id, instruction, horizon and the files it needs."""

    name: str
    env_id: str
    instruction: str
    max_steps: int
    asset_files: tuple[str, ...]


def _task(
    name: str, *, env_id: str, instruction: str, max_steps: int, sink: bool, db: str, objects: tuple[str, ...]
) -> SimplerTask:
    """A task on the flat table (or, ``sink``, in the sink scene) whose objects are in the model db ``db``."""
    stage, overlay = (
        ("bridge_table_1_v2.glb", "bridge_sink.png")
        if sink
        else ("bridge_table_1_v1.glb", "bridge_real_eval_1.png")
    )
    files = (
        *_COMMON_ASSETS,
        f"{BRIDGE_ASSETS}/custom/{db}",
        f"{BRIDGE_ASSETS}/stages/{stage}",
        f"{BRIDGE_ASSETS}/real_inpainting/{overlay}",
        *(f"{BRIDGE_ASSETS}/custom/models/{obj}/collision.obj" for obj in objects),
    )
    return SimplerTask(name, env_id, instruction, max_steps, files)


_DB, _DB_BAKED = "info_bridge_custom_v0.json", "info_bridge_custom_baked_tex_v0.json"
# fmt: off
SIMPLER_TASKS: dict[str, SimplerTask] = {
    "spoon": _task("spoon", env_id="PutSpoonOnTableClothInScene-v1", instruction="put the spoon on the towel",
                   max_steps=60, sink=False, db=_DB,
                   objects=("bridge_spoon_generated_modified", "table_cloth_generated_shorter")),
    "carrot": _task("carrot", env_id="PutCarrotOnPlateInScene-v1", instruction="put carrot on plate",
                    max_steps=60, sink=False, db=_DB,
                    objects=("bridge_carrot_generated_modified", "bridge_plate_objaverse_larger")),
    "stack": _task("stack", env_id="StackGreenCubeOnYellowCubeBakedTexInScene-v1",
                   instruction="stack the green block on the yellow block", max_steps=60, sink=False,
                   db=_DB_BAKED, objects=("baked_green_cube_3cm", "baked_yellow_cube_3cm")),
    "eggplant": _task("eggplant", env_id="PutEggplantInBasketScene-v1",
                      instruction="put eggplant into yellow basket", max_steps=120, sink=True, db=_DB,
                      objects=("eggplant", "dummy_sink_target_plane", "sink")),
}
# fmt: on


def resolve_tasks(spec: str) -> list[str]:
    """Parse ``"all"`` or comma-separated friendly task names into a list of task names.

    Raises:
        ValueError: for an unknown name, with the valid names and the closest match.
    """
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if names == ["all"]:
        return list(SIMPLER_TASKS)
    if not names:
        raise ValueError(f"No SimplerEnv task given: use 'all' or some of {list(SIMPLER_TASKS)}")
    for name in names:
        if name not in SIMPLER_TASKS:
            close = difflib.get_close_matches(name, [*SIMPLER_TASKS, "all"], n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise ValueError(f"Unknown SimplerEnv task '{name}'. Valid: {[*SIMPLER_TASKS, 'all']}.{hint}")
    if len(set(names)) != len(names):
        raise ValueError(f"SimplerEnv task list {names} names a task twice")
    return names
