r"""BridgeData V2 from a LeRobot v2.1 copy on the Hub: upgraded to v3.0 with LeRobot's converter, keys renamed.

``lerobot-salt-convert-bridge --source=lerobot_v21`` (options:
:class:`lerobot_salt.data.bridge.BridgeConvertConfig`) reads a downloaded LeRobot v2.1 dataset such as
``IPEC-COMMUNITY/bridge_orig_lerobot`` (docs/bridge.md, "2. From a LeRobot v2.1 conversion on the Hub")::

    hf download IPEC-COMMUNITY/bridge_orig_lerobot --repo-type=dataset --local-dir=/data/bridge_orig_v21
    lerobot-salt-convert-bridge --config_path=configs/bridge/ipec_bridge_orig_lerobot.json \
        --raw_dir=/data/bridge_orig_v21 --output_dir=/data/bridge_orig_lerobot

The download is left untouched: LeRobot's ``lerobot.scripts.convert_dataset_v21_to_v30`` runs on a
hard-linked copy in a staging folder beside the output (``<output_dir>.tmp/``, ours only when it holds our
marker: :func:`lerobot_salt.data.bridge.conversion_staging`), whose feature keys are then renamed with
``rename_map`` and checked against the keys our tokenizers and policy read (``action``, ``observation.state``,
``observation.images.<view>``), before the copy is renamed into place.
"""

from __future__ import annotations

import difflib
import json
import logging
import os
import shutil
from pathlib import Path

from lerobot_salt.atomic import atomic_write, atomic_write_json
from lerobot_salt.data.bridge import BridgeConvertConfig, check_new_output_dir, conversion_staging
from lerobot_salt.data.schema import ACTION_KEY, IMAGE_PREFIX, STATE_KEY

logger = logging.getLogger(__name__)


def rename_features(root: str | os.PathLike, rename_map: dict[str, str]) -> None:
    """Rename features of a v3.0 dataset in place: info.json, data and episode parquet columns, stats, videos.

    Each file is rewritten beside itself and renamed over the original; ``info.json`` goes last.

    Raises:
        ValueError: for an unknown source key or a target key that already exists.
    """
    import pyarrow.parquet as pq

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    rename_map = {k: v for k, v in rename_map.items() if k != v}
    for old, new in rename_map.items():
        if old not in info["features"]:
            hint = difflib.get_close_matches(old, list(info["features"]), n=1)
            raise ValueError(
                f"rename_map: {old!r} is not a feature of {root} ({sorted(info['features'])})"
                + (f"; did you mean {hint[0]!r}?" if hint else "")
            )
        if new in info["features"] and new not in rename_map:
            raise ValueError(f"rename_map: {old!r} -> {new!r}, but {root} already has a {new!r} feature")
    if not rename_map:
        return

    def column(name: str) -> str:
        for old, new in rename_map.items():
            for prefix in ("", "stats/", "videos/"):
                if name == prefix + old or name.startswith(f"{prefix}{old}/"):
                    return prefix + new + name[len(prefix + old) :]
        return name

    for path in sorted((root / "data").glob("*/*.parquet")) + sorted(
        (root / "meta" / "episodes").glob("*/*.parquet")
    ):
        table = pq.read_table(path)
        table = table.rename_columns([column(c) for c in table.column_names])
        meta = dict(table.schema.metadata or {})
        if b"huggingface" in meta:  # datasets' feature types (Image columns) are keyed by column name
            hf = json.loads(meta[b"huggingface"])
            features = hf.get("info", {}).get("features", {})
            hf.setdefault("info", {})["features"] = {column(k): v for k, v in features.items()}
            meta[b"huggingface"] = json.dumps(hf).encode()
            table = table.replace_schema_metadata(meta)
        atomic_write(path, lambda tmp, table=table: pq.write_table(table, tmp))
    stats_path = root / "meta" / "stats.json"
    if stats_path.is_file():
        stats = json.loads(stats_path.read_text())
        atomic_write_json(stats_path, {rename_map.get(k, k): v for k, v in stats.items()}, indent=1)
    for old, new in rename_map.items():
        if (root / "videos" / old).is_dir():
            os.rename(root / "videos" / old, root / "videos" / new)
    info["features"] = {rename_map.get(k, k): v for k, v in info["features"].items()}
    atomic_write_json(root / "meta" / "info.json", info, indent=1)


def check_bridge_keys(root: str | os.PathLike) -> dict[str, list[str]]:
    """Check that a dataset has the keys our tokenizers and policy read; return them by role.

    Raises:
        ValueError: when ``action`` is missing or not 7-D, or no ``observation.images.*`` view exists; the
            error lists the dataset's features and says to pass ``rename_map``.
    """
    features = json.loads((Path(root) / "meta" / "info.json").read_text())["features"]
    images = sorted(
        k for k, f in features.items() if k.startswith(IMAGE_PREFIX) and f["dtype"] in ("image", "video")
    )
    problems = []
    if ACTION_KEY not in features or tuple(features[ACTION_KEY]["shape"]) != (7,):
        problems.append(f"a 7-D {ACTION_KEY!r} feature")
    if not images:
        problems.append(f"an image feature named {IMAGE_PREFIX}<view>")
    if problems:
        raise ValueError(
            f"{root} lacks {' and '.join(problems)}; its features are {sorted(features)}: map them with "
            '--rename_map=\'{"<their key>": "<our key>"}\''
        )
    if STATE_KEY not in features:
        logger.warning("%s has no %r feature; policies that read the robot state will fail", root, STATE_KEY)
    return {"action": [ACTION_KEY], "state": [STATE_KEY] if STATE_KEY in features else [], "images": images}


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)  # LeRobot's converter only writes new files, so sharing the source's is safe
    except OSError:
        shutil.copy2(src, dst)


def convert_lerobot_v21(cfg: BridgeConvertConfig) -> Path:
    """Upgrade a local LeRobot v2.1 dataset to v3.0 with LeRobot's converter, rename keys, check them.

    The source folder is left untouched: LeRobot's converter runs on a hard-linked copy in the staging folder
    beside the output (:func:`~lerobot_salt.data.bridge.conversion_staging`).
    """
    from lerobot.scripts.convert_dataset_v21_to_v30 import convert_dataset

    output_dir = check_new_output_dir(cfg.output_dir)
    if cfg.raw_dir is None or not (Path(cfg.raw_dir) / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{cfg.raw_dir}: not a LeRobot dataset folder (no meta/info.json)")
    version = json.loads((Path(cfg.raw_dir) / "meta" / "info.json").read_text()).get("codebase_version")
    if version not in ("v2.1", "v3.0"):
        raise ValueError(
            f"{cfg.raw_dir} is a LeRobot {version} dataset; LeRobot 0.6.1 converts v2.1 only "
            "(upgrade v2.0 datasets to v2.1 with an older LeRobot's convert_dataset_v20_to_v21 first)"
        )
    # In our marked <output_dir>.tmp/ folder, which also holds the converter's <copy>_old / <copy>_v30 siblings.
    with conversion_staging(output_dir) as staging:
        shutil.copytree(cfg.raw_dir, staging, copy_function=_link_or_copy)
        if version == "v2.1":
            convert_dataset(repo_id=cfg.repo_id, root=staging, push_to_hub=False, force_conversion=True)
            shutil.rmtree(staging.with_name(staging.name + "_old"))  # the converter's move of our v2.1 copy
        rename_features(staging, cfg.rename_map)
        check_bridge_keys(staging)
    logger.info("LeRobot %s dataset %s -> v3.0 at %s", version, cfg.raw_dir, output_dir)
    return output_dir
