"""The SimplerEnv tasks' ManiSkill3 assets: where they are, whether a task has them, which copy they are.

ManiSkill reads its assets from ``<root>/data`` (``$MS_ASSET_DIR``, else ``~/.maniskill``). A folder that is a
``data`` folder itself (like ``../shared/assets/maniskill``) is given a root in the temp directory holding a
``data`` link to it, made beside its final name and renamed into place.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any

from lerobot_salt.envs.simpler.tasks import BRIDGE_ASSETS, SIMPLER_TASKS

# Upstream stage meshes are > 4 MiB; smaller ones are the offline stand-in boxes.
_STAND_IN_STAGE_BYTES = 1 << 20


class SimplerAssetsError(FileNotFoundError):
    """The ManiSkill3 assets of a task are missing (raised before ManiSkill could prompt or exit)."""


def resolve_asset_root(asset_dir: str | os.PathLike | None = None) -> Path:
    """The ManiSkill asset root (holding ``data/``): ``asset_dir``, else ``$MS_ASSET_DIR``, else ~/.maniskill.

    ``asset_dir`` may also be a ``data`` folder itself (holding ``robots/`` and ``tasks/``, like
    ``../shared/assets/maniskill``): a root with a ``data`` link to it is then made in the temp directory.
    """
    given = asset_dir or os.environ.get("MS_ASSET_DIR") or Path.home() / ".maniskill"
    path = Path(given).expanduser().resolve()
    if (path / "data").is_dir() or not ((path / "robots").is_dir() or (path / "tasks").is_dir()):
        return path
    root = (
        Path(tempfile.gettempdir())
        / f"lerobot_salt_maniskill_{hashlib.sha1(str(path).encode()).hexdigest()[:12]}"
    )
    if not (root / "data").exists():
        partial_root = Path(tempfile.mkdtemp(prefix=root.name + ".", suffix=".partial"))
        (partial_root / "data").symlink_to(path, target_is_directory=True)
        try:
            partial_root.rename(root)
        except OSError:  # another process made it first
            (partial_root / "data").unlink()
            partial_root.rmdir()
    if (root / "data").resolve() != path:
        raise SimplerAssetsError(
            f"{root}/data should link to {path} but points to {(root / 'data').resolve()}"
        )
    return root


def check_assets(task: str, asset_root: Path) -> None:
    """Check the sentinel files a task needs under ``asset_root/data``.

    Raises:
        SimplerAssetsError: naming the missing files and the commands that download them. A failed ManiSkill
            download leaves empty directories that ManiSkill counts as downloaded, so files are checked.
    """
    data = asset_root / "data"
    missing = [rel for rel in SIMPLER_TASKS[task].asset_files if not (data / rel).is_file()]
    if missing:
        raise SimplerAssetsError(
            f"SimplerEnv assets for task '{task}' are missing under {data}: {', '.join(missing)}.\n"
            "Download them with:\n"
            f"  MS_ASSET_DIR={asset_root} python -m mani_skill.utils.download_asset bridge_v2_real2sim -y\n"
            f"  MS_ASSET_DIR={asset_root} python -m mani_skill.utils.download_asset widowx250s -y\n"
            "or point --env.asset_dir (or MS_ASSET_DIR) at a copy: a folder holding data/, or data/ itself."
        )


def asset_source(asset_root: Path) -> dict[str, Any]:
    """Describe the assets behind an evaluation: where, and ``kind`` "official", "stand-in" or "missing".

    The offline stand-in copy replaces the two > 4 MiB stage meshes by small boxes; its success rates are not
    comparable to published SimplerEnv numbers.
    """
    data = (asset_root / "data").resolve()
    stages = [data / BRIDGE_ASSETS / "stages" / f"bridge_table_1_v{i}.glb" for i in (1, 2)]
    if not all(s.is_file() for s in stages):
        kind = "missing"
    elif any(s.stat().st_size < _STAND_IN_STAGE_BYTES for s in stages):
        kind = "stand-in"
    else:
        kind = "official"
    return {"asset_dir": str(data), "kind": kind, "comparable_to_published": kind == "official"}
