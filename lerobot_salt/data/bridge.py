r"""BridgeData V2 as a LeRobotDataset v3.0: the RLDS release read without TensorFlow, and the v2.1 Hub path.

Two sources give one schema (fps 5, robot ``widowx``):

- ``observation.images.image_0`` .. ``image_3``: the camera views ``features.json`` declares (or ``cameras``);
  a view an episode lacks is stored as the release stores it (black frames), see ``bridge/has_image_k``;
- ``observation.state`` float32[7]: x, y, z, roll, pitch, yaw, gripper;
- ``action`` float32[7]: delta x, y, z, roll, pitch, yaw, gripper (see ``action_mode`` below);
- ``task``: the step's ``language_instruction`` (BridgeV2 often leaves it blank; see
  ``keep_blank_instructions``);
- per-episode columns in ``meta/episodes``: ``bridge/file_path``, ``bridge/episode_id``, ``bridge/shard``,
  ``bridge/record_index``, ``bridge/has_language``, ``bridge/has_image_k`` (the release's own flags).

1. The RLDS/TFDS release (``bridge_dataset/1.0.0``: ``dataset_info.json``, ``features.json`` and
   ``bridge_dataset-<split>.tfrecord-XXXXX-of-YYYYY`` shards)::

       lerobot-salt-convert-bridge --raw_dir=/data/bridge_dataset/1.0.0 --output_dir=/data/bridge_lerobot \
           --split=train --num_workers=8

   One TFRecord record is one episode, a ``tf.train.Example`` whose ``steps/*`` features hold every step.
   Records stream one at a time (memory is bounded by one episode per worker, whatever the dataset size);
   each shard becomes a partial dataset in ``<output_dir>.parts/`` with a completion marker, so a rerun
   skips finished shards; LeRobot's ``aggregate_datasets`` then merges the parts and the result is renamed
   into place. On the shared sample (``../shared/data/bridge_rlds_sample/1.0.0``, 25 episodes of 10 steps,
   4 instructions) the default conversion writes 25 episodes and 200 frames (250 with ``action_mode=raw``).

2. A LeRobot v2.1 conversion on the Hub (``IPEC-COMMUNITY/bridge_orig_lerobot``): ``source=lerobot_v21``
   upgrades a downloaded copy with LeRobot's own ``lerobot.scripts.convert_dataset_v21_to_v30`` and renames
   its feature keys with ``rename_map``; that path is :mod:`lerobot_salt.data.bridge_v21` (see docs/bridge.md
   for the exact commands).

``action_mode`` (default ``bridge_orig``, the relabelling of Octo / OpenVLA ``bridge_orig_dataset_transform``
that ``IPEC-COMMUNITY/bridge_orig_lerobot`` and SimplerEnv-evaluated policies use):

- ``bridge_orig``: drop step 0 (as Octo does; its movement is ~0, its gripper 1.0 in the sample); binarize the gripper command (> 0.95 -> 1 open,
  < 0.05 -> 0 closed, values in between take the next decided value); action ``t`` = state ``t+1`` - state
  ``t`` on xyz/rpy (plain differences, no angle wrapping) with the binarized gripper; the last step, which
  has no next state, is dropped. An episode of S steps gives S - 2 frames, frame ``t`` showing step ``t+1``.
- ``raw``: the release's commanded actions, every step, gripper continuous in [0, 1].

``jpeg_decoder`` (default ``tfds``): the camera views are decoded into the pixels TFDS gives (libjpeg's
INTEGER_FAST IDCT, through ``simplejpeg``), as every TFDS-based BridgeV2 pipeline saw them; ``pil`` decodes
with Pillow's accurate IDCT instead (see ``decode_jpeg``).

The TensorFlow-free reader (CRC-32C, TFRecord framing, ``tf.train.Example``, the RLDS layout) lives in
:mod:`lerobot_salt.data.rlds`: import its names from there.
"""

from __future__ import annotations

import difflib
import json
import logging
import multiprocessing
import os
import shutil
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field
from io import BytesIO
from pathlib import Path

import numpy as np
import simplejpeg
from PIL import Image
from tqdm import tqdm

# STAGING_MARKER (conversion_staging's marker) lives in lerobot_salt.atomic; named here too (tests use it).
from lerobot_salt.atomic import STAGING_MARKER as STAGING_MARKER
from lerobot_salt.atomic import (
    atomic_write,
    atomic_write_json,
    check_staging,
    staged_directory,
    staging_holder,
)
from lerobot_salt.data.rlds import RLDSLayout, TFRecord, iter_tfrecord, load_rlds_layout, parse_example

# Moved to lerobot_salt.data.rlds; kept for one release (benchmarks/bench_convert_bridge.py imports it here).
from lerobot_salt.data.rlds import crc32c as crc32c

# The episode schema every lerobot-salt dataset shares (fps, robot type, feature keys, dim names).
from lerobot_salt.data.schema import ACTION_KEY, FPS, IMAGE_PREFIX, ROBOT_TYPE, STATE_KEY, STATE_NAMES

logger = logging.getLogger(__name__)

MOTOR_NAMES = STATE_NAMES  # moved to lerobot_salt.data.schema.STATE_NAMES; kept for one release
ACTION_MODES = ("bridge_orig", "raw")
SOURCES = ("rlds", "lerobot_v21")
JPEG_DECODERS = ("tfds", "pil")
SUMMARY_FILE = "meta/bridge_conversion.json"
_DONE_FILE = "shard_done.json"
_OPTIONS_FILE = "options.json"


# ---------------------------------------------------------------------------------------------------------
# BridgeV2 episodes.
# ---------------------------------------------------------------------------------------------------------
@dataclass
class BridgeEpisode:
    """One RLDS record: S steps as arrays, images still encoded (JPEG), the episode metadata."""

    actions: np.ndarray  # (S, 7) float32
    states: np.ndarray  # (S, 7) float32
    instructions: list[str]  # (S,)
    images: dict[str, list[bytes]]  # view -> S encoded frames
    metadata: dict[str, str | int | bool]  # file_path, episode_id, has_language, has_image_k

    @property
    def blank_instruction(self) -> bool:
        """True when no step carries a non-blank instruction."""
        return not any(s.strip() for s in self.instructions)


def decode_episode(example: dict, layout: RLDSLayout, views: list[str], where: str) -> BridgeEpisode:
    """Check and reshape one parsed record; ``where`` ("<shard> record <i>") prefixes every error."""

    def get(key: str):
        if key not in example:
            raise ValueError(
                f"{where}: feature {key!r} is missing from the record (present: {sorted(example)})"
            )
        return example[key]

    actions = np.asarray(get("steps/action"), dtype=np.float32)
    n_steps = len(actions) // 7
    state_dim = (layout.features["steps/observation/state"]["shape"] or (7,))[0]
    states = np.asarray(get("steps/observation/state"), dtype=np.float32)
    instructions = [b.decode("utf-8", errors="replace") for b in get("steps/language_instruction")]
    images = {v: get(f"steps/observation/{v}") for v in views}
    sizes = {"steps/action": len(actions) / 7, "steps/observation/state": len(states) / state_dim}
    sizes |= {"steps/language_instruction": len(instructions)}
    sizes |= {f"steps/observation/{v}": len(frames) for v, frames in images.items()}
    bad = {k: n for k, n in sizes.items() if n != n_steps}
    if bad or n_steps == 0:
        raise ValueError(f"{where}: step counts disagree or are zero: {sizes}")
    meta = {
        "file_path": b"".join(example.get("episode_metadata/file_path", [b""])).decode(
            "utf-8", errors="replace"
        ),
        "episode_id": int(example.get("episode_metadata/episode_id", [-1])[0]),
        "has_language": bool(example.get("episode_metadata/has_language", [1])[0]),
    }
    for v in views:
        meta[f"has_{v}"] = bool(example.get(f"episode_metadata/has_{v}", [1])[0])
    return BridgeEpisode(
        actions.reshape(n_steps, 7), states.reshape(n_steps, state_dim), instructions, images, meta
    )


def binarize_gripper(gripper: np.ndarray) -> np.ndarray:
    """Octo's ``binarize_gripper_actions`` (the ``bridge_orig`` gripper relabelling).

    > 0.95 -> 1 (open), < 0.05 -> 0 (closed); values in between take the next decided value, and a trailing
    run of in-between values keeps the episode's last raw value (Octo's scan starts from ``gripper[-1]``).
    """
    out = np.empty_like(gripper)
    carry = gripper[-1]
    for i in range(len(gripper) - 1, -1, -1):
        if gripper[i] > 0.95:
            carry = 1.0
        elif gripper[i] < 0.05:
            carry = 0.0
        out[i] = carry
    return out


def episode_frames(episode: BridgeEpisode, action_mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frames to write: ``(actions (F, 7), states (F, 7), steps (F,))``, ``steps`` the RLDS step of each."""
    n_steps = len(episode.actions)
    if action_mode == "raw":
        return episode.actions, episode.states, np.arange(n_steps)
    if n_steps < 3:  # bridge_orig drops the first and the last step
        return np.zeros((0, 7), np.float32), np.zeros((0, episode.states.shape[1]), np.float32), np.arange(0)
    states, gripper = episode.states[1:], binarize_gripper(episode.actions[1:, 6])  # (S-1, 7), (S-1,)
    movement = states[1:, :6] - states[:-1, :6]  # (S-2, 6)
    actions = np.concatenate([movement, gripper[:-1, None]], axis=1).astype(np.float32)
    return actions, states[:-1], np.arange(1, n_steps - 1)


def decode_jpeg(jpeg: bytes, decoder: str = "tfds") -> np.ndarray:
    """One encoded frame as uint8 (H, W, 3), decoded as ``decoder`` says.

    - ``tfds``: libjpeg-turbo's INTEGER_FAST IDCT with fancy (smooth) chroma upsampling, through
      ``simplejpeg``: the pixels TensorFlow's ``decode_jpeg`` gives at its defaults, so TFDS and every pipeline that reads
      BridgeV2 through it (Octo, OpenVLA, miniVLA). Identical to TFDS 4.9.10 on every frame of the shared
      sample (``tests/data/test_bridge.py``).
    - ``pil``: Pillow's decoding (libjpeg's accurate ISLOW IDCT): up to 17 levels away from ``tfds``.

    Raises:
        ValueError / OSError: on bytes that do not decode (simplejpeg / PIL).
    """
    if decoder == "tfds":
        return simplejpeg.decode_jpeg(jpeg, colorspace="RGB", fastdct=True, fastupsample=False)
    if decoder != "pil":
        raise ValueError(f"jpeg decoder {decoder!r} is not one of {list(JPEG_DECODERS)}")
    image = Image.open(BytesIO(jpeg))
    return np.asarray(image if image.mode == "RGB" else image.convert("RGB"))


# ---------------------------------------------------------------------------------------------------------
# Conversion.
# ---------------------------------------------------------------------------------------------------------
@dataclass
class BridgeConvertConfig:
    """Options of ``lerobot-salt-convert-bridge``."""

    # Source.
    # With source=rlds: the release folder holding dataset_info.json and features.json
    # (e.g. .../bridge_dataset/1.0.0). With source=lerobot_v21: a local LeRobot v2.1 dataset (meta/info.json).
    raw_dir: Path | None = None
    # "rlds" (the original TFDS release) or "lerobot_v21" (e.g. IPEC-COMMUNITY/bridge_orig_lerobot).
    source: str = "rlds"
    # RLDS split to convert: "train" or "val".
    split: str = "train"

    # Output.
    # The LeRobotDataset v3.0 folder to create; it must not exist (nothing is ever overwritten).
    output_dir: Path | None = None
    # repo_id recorded in the dataset (any "user/name" for a local dataset; the Hub repo with push_to_hub).
    repo_id: str = "local/bridge"
    # Upload the finished dataset to the Hub as repo_id (LeRobotDataset.push_to_hub: data, videos, a dataset
    # card, the codebase-version tag); needs a token (`hf auth login` or HF_TOKEN) and HF_HUB_OFFLINE unset.
    push_to_hub: bool = False
    # Create the Hub repo private (None: the account's or organization's default).
    private: bool | None = None
    # Extra tags of the Hub dataset card (LeRobot adds "LeRobot").
    tags: list[str] | None = None

    # Content (RLDS source).
    # "bridge_orig" (state deltas + binarized gripper, S - 2 frames per episode, as the community conversions)
    # or "raw" (the commanded actions as released, S frames).
    action_mode: str = "bridge_orig"
    # Camera views to keep ("image_0".."image_3"); None keeps every view features.json declares.
    cameras: list[str] | None = None
    # Keep episodes whose instruction is blank (common in BridgeV2); they are counted either way.
    keep_blank_instructions: bool = True
    # Store views as AV1 videos, LeRobotDataset.create's default (far smaller, lossy: see docs/bridge.md), or
    # (false) as lossless PNG frames in the parquet files (the pixels TFDS gives, bit for bit).
    use_videos: bool = True
    # JPEG decoding: "tfds" (the pixels TFDS / TensorFlow give, as Octo, OpenVLA and miniVLA trained on) or
    # "pil" (Pillow's accurate IDCT, up to 17 levels away from TFDS's).
    jpeg_decoder: str = "tfds"

    # Robustness and throughput.
    # Skip (and count) records with a CRC mismatch and the rest of a truncated shard instead of raising.
    skip_corrupt_records: bool = False
    # Parallel worker processes, one shard at a time each; 0 converts in this process.
    num_workers: int = 0
    # Keep <output_dir>.parts/ (the per-shard datasets) after a successful merge.
    keep_parts: bool = False

    # LeRobot v2.1 source.
    # Feature renames applied after the v2.1 -> v3.0 upgrade, e.g. {"observation.images.primary":
    # "observation.images.image_0"}, so our tokenizers and policy find action / state / image keys.
    rename_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, value, choices in (
            ("source", self.source, SOURCES),
            ("action_mode", self.action_mode, ACTION_MODES),
            ("jpeg_decoder", self.jpeg_decoder, JPEG_DECODERS),
        ):
            if value not in choices:
                hint = difflib.get_close_matches(value, choices, n=1)
                raise ValueError(
                    f"{name}={value!r} is not one of {list(choices)}"
                    + (f"; did you mean {hint[0]!r}?" if hint else "")
                )
        if self.num_workers < 0:
            raise ValueError(f"num_workers must be >= 0, got {self.num_workers}")
        if self.push_to_hub and (self.repo_id.startswith("local/") or self.repo_id.count("/") != 1):
            raise ValueError(
                f"push_to_hub needs --repo_id=<user or org>/<name> (the Hub repo), got {self.repo_id!r}"
            )


@dataclass
class ShardResult:
    """Counts of one converted shard (also its completion marker)."""

    shard: str
    records: int = 0
    episodes: int = 0
    frames: int = 0
    blank_instructions: int = 0
    instructions: dict[str, int] = field(default_factory=dict)  # instruction -> episodes written
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> records
    blank_views: dict[str, int] = field(default_factory=dict)  # view -> episodes whose frames are all black
    # The source shard as it was when its conversion started: a rerun reuses the part only while both agree.
    source_size: int = -1
    source_mtime_ns: int = -1


def _fingerprint(shard: Path) -> tuple[int, int]:
    """(size, mtime in ns) of a source shard: what keys its finished part (as make and rsync do)."""
    st = os.stat(shard)
    return st.st_size, st.st_mtime_ns


@dataclass
class ConversionSummary:
    """What a conversion wrote and skipped (saved as ``meta/bridge_conversion.json``)."""

    output_dir: str
    split: str
    action_mode: str
    shards: int
    records: int
    episodes: int
    frames: int
    distinct_instructions: int
    blank_instructions: int
    skipped: dict[str, int]
    blank_views: dict[str, int]
    seconds: float

    def log(self) -> None:
        """Write the summary to the log as one line."""
        logger.info(
            "BridgeV2 %s -> %s: %d shards, %d records, %d episodes, %d frames, %d distinct instructions, "
            "%d blank instructions, skipped %s, all-black views %s, %.1f s (%.2f episodes/s)",
            self.split, self.output_dir, self.shards, self.records, self.episodes, self.frames,
            self.distinct_instructions, self.blank_instructions, self.skipped or "nothing", self.blank_views or "none",
            self.seconds, self.episodes / max(self.seconds, 1e-9),
        )  # fmt: skip


def bridge_features(layout: RLDSLayout, views: list[str], use_videos: bool) -> dict[str, dict]:
    """LeRobot feature specs of the converted dataset."""
    state_dim = (layout.features["steps/observation/state"]["shape"] or (7,))[0]
    features = {
        STATE_KEY: {
            "dtype": "float32",
            "shape": (state_dim,),
            "names": STATE_NAMES[:state_dim] if state_dim == 7 else None,
        },
        ACTION_KEY: {"dtype": "float32", "shape": (7,), "names": STATE_NAMES},
    }
    for v in views:
        features[IMAGE_PREFIX + v] = {
            "dtype": "video" if use_videos else "image",
            "shape": tuple(layout.views[v]),
            "names": ["height", "width", "channels"],
        }
    return features


def _resolve_views(cameras: list[str] | None, layout: RLDSLayout) -> list[str]:
    if cameras is None:
        return list(layout.views)
    for cam in cameras:
        if cam not in layout.views:
            hint = difflib.get_close_matches(cam, list(layout.views), n=1)
            raise ValueError(
                f"camera {cam!r} is not declared in {layout.root / 'features.json'}; views: {list(layout.views)}"
                + (f"; did you mean {hint[0]!r}?" if hint else "")
            )
    return list(cameras)


def _attach_episode_metadata(root: Path, rows: list[dict]) -> None:
    """Add the ``bridge/*`` columns to ``meta/episodes`` (rows are in episode order)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    by_index = dict(enumerate(rows))
    for path in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        table = pq.read_table(path)
        indices = table.column("episode_index").to_pylist()
        for name in rows[0]:
            table = table.append_column(f"bridge/{name}", pa.array([by_index[i][name] for i in indices]))
        atomic_write(path, lambda tmp, table=table: pq.write_table(table, tmp))


class _SkippedRecordError(Exception):
    """A record skipped under ``skip_corrupt_records`` (the message is the counted reason)."""


def _record_episode(
    record: TFRecord, shard: Path, layout: RLDSLayout, views: list[str], cfg: BridgeConvertConfig
):
    where = f"{shard} record {record.index} (byte offset {record.offset})"
    if record.error is not None:
        if cfg.skip_corrupt_records:
            raise _SkippedRecordError(record.error.split(":")[0])
        raise ValueError(f"{where}: {record.error}; pass --skip_corrupt_records=true to skip and count it")
    try:
        example = parse_example(record.data)
    except ValueError as err:
        if cfg.skip_corrupt_records:
            raise _SkippedRecordError("malformed tf.train.Example") from err
        raise ValueError(f"{where}: {err}") from err
    episode = decode_episode(example, layout, views, where)
    problem = _nonfinite(episode)
    if problem is not None:
        if cfg.skip_corrupt_records:
            raise _SkippedRecordError("non-finite action or state")
        raise ValueError(f"{where}: {problem}; pass --skip_corrupt_records=true to skip and count it")
    return episode, where


def _nonfinite(episode: BridgeEpisode) -> str | None:
    """The first NaN/inf of the record's actions and states (every step, as released), or None."""
    for name, values in (("steps/action", episode.actions), ("steps/observation/state", episode.states)):
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            step = int(np.argmax(bad))
            return f"non-finite {name} at step {step}: {values[step].tolist()}"
    return None


def check_finite_stats(path: Path) -> None:
    """Raise when a ``meta/stats.json`` holds a NaN or an infinity (a dataset's stats must never do)."""
    stats = json.loads(Path(path).read_text())
    for key, entry in stats.items():
        for stat, values in entry.items():
            if not np.isfinite(np.asarray(values, dtype=np.float64)).all():
                raise ValueError(f"{path}: non-finite statistic {key}/{stat}: {values}")


def _episode_images(
    episode: BridgeEpisode,
    steps: np.ndarray,
    views: list[str],
    layout: RLDSLayout,
    cfg: BridgeConvertConfig,
    where: str,
) -> dict[str, list[np.ndarray]]:
    """The decoded frames of each view at ``steps``, all before the first frame is added to the dataset.

    An undecodable JPEG skips the whole record under ``skip_corrupt_records`` (else raises naming step and
    camera); a decoded shape that differs from the declared one always raises.
    """
    out: dict[str, list[np.ndarray]] = {}
    for v in views:
        out[v] = []
        for step in steps:
            at = f"{where} step {step} camera {v}"
            try:
                image = decode_jpeg(episode.images[v][step], cfg.jpeg_decoder)
            except (OSError, ValueError, SyntaxError) as err:  # PIL's UnidentifiedImageError is an OSError
                if cfg.skip_corrupt_records:
                    raise _SkippedRecordError("undecodable JPEG") from err
                raise ValueError(
                    f"{at}: undecodable JPEG ({type(err).__name__}: {err}); pass --skip_corrupt_records=true "
                    "to skip and count the record"
                ) from err
            shape = layout.views[v]
            if shape and image.shape != tuple(shape):
                raise ValueError(
                    f"{at}: decoded image has shape {image.shape}, features.json declares {shape}"
                )
            out[v].append(image)
    return out


def convert_shard(
    cfg: BridgeConvertConfig, layout: RLDSLayout, shard: Path, declared: int, part_dir: Path
) -> ShardResult:
    """Convert one shard into a partial LeRobotDataset at ``part_dir`` and mark it done."""
    from lerobot.utils.utils import SuppressProgressBars

    with SuppressProgressBars():  # `datasets` draws bars per episode that would bury ours
        return _convert_shard(cfg, layout, shard, declared, part_dir)


def _convert_shard(
    cfg: BridgeConvertConfig, layout: RLDSLayout, shard: Path, declared: int, part_dir: Path
) -> ShardResult:
    from lerobot.datasets import LeRobotDataset  # heavy import, kept out of the reader's import path

    from lerobot_salt.data.video import video_backend

    views = _resolve_views(cfg.cameras, layout)
    features = bridge_features(layout, views, cfg.use_videos)
    if part_dir.exists():  # an unfinished attempt of ours: start the shard again
        shutil.rmtree(part_dir)
    size, mtime_ns = _fingerprint(shard)  # before reading: a change during the conversion is seen on resume
    result, instructions, skipped, blank_views = (
        ShardResult(shard=shard.name, source_size=size, source_mtime_ns=mtime_ns),
        Counter(),
        Counter(),
        Counter(),
    )
    dataset, rows = None, []
    for record in iter_tfrecord(shard):
        result.records += 1
        try:
            episode, where = _record_episode(record, shard, layout, views, cfg)
        except _SkippedRecordError as reason:
            skipped[str(reason)] += 1
            continue
        if episode.blank_instruction:
            result.blank_instructions += 1
            if not cfg.keep_blank_instructions:
                skipped["blank instruction"] += 1
                continue
        actions, states, steps = episode_frames(episode, cfg.action_mode)
        if len(steps) == 0:
            skipped[f"too short for action_mode={cfg.action_mode}"] += 1
            continue
        try:
            images = _episode_images(episode, steps, views, layout, cfg, where)
        except _SkippedRecordError as reason:
            skipped[str(reason)] += 1
            continue
        if dataset is None:
            dataset = LeRobotDataset.create(
                repo_id=f"local/{part_dir.name}", fps=FPS, features=features, root=part_dir,
                robot_type=ROBOT_TYPE, use_videos=cfg.use_videos, video_backend=video_backend(),
            )  # fmt: skip
        for i, step in enumerate(steps):
            frame = {STATE_KEY: states[i], ACTION_KEY: actions[i], "task": episode.instructions[step]}
            for v in views:
                frame[IMAGE_PREFIX + v] = images[v][i]
            dataset.add_frame(frame)
        dataset.save_episode(parallel_encoding=False)
        blank_views.update(v for v in views if not any(image.any() for image in images[v]))
        instructions[episode.instructions[steps[0]]] += 1
        rows.append({"shard": shard.name, "record_index": record.index, **episode.metadata})
        result.episodes += 1
        result.frames += len(steps)
    if result.records < declared:  # the shard ended early, at a record boundary or inside one
        missing = declared - result.records
        if not cfg.skip_corrupt_records:
            raise ValueError(
                f"{shard}: truncated shard: {result.records} records, dataset_info.json declares {declared}; "
                "pass --skip_corrupt_records=true to skip and count the missing ones"
            )
        skipped["records missing from a truncated shard"] += missing
    if dataset is not None:
        dataset.finalize()
        check_finite_stats(part_dir / "meta" / "stats.json")
        _attach_episode_metadata(part_dir, rows)
    result.instructions, result.skipped, result.blank_views = (
        dict(instructions),
        dict(skipped),
        dict(blank_views),
    )
    atomic_write_json(part_dir / _DONE_FILE, asdict(result), indent=1)
    return result


def _worker_context() -> multiprocessing.context.BaseContext:
    # Fork where the OS has it (as PyTorch's DataLoader does): a spawned or forkserver worker re-imports
    # torch and LeRobot, 10-60 s each on a busy 2-core machine. The pool starts before our progress bar's
    # monitor thread, so the CLI forks a single-threaded process.
    return multiprocessing.get_context(
        "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    )


def _run_shards(jobs: dict[int, tuple], num_workers: int, total: int, initial: int) -> dict[int, ShardResult]:
    """Run ``convert_shard`` on each job (shard index -> arguments), here or in worker processes."""
    results = {}
    if num_workers == 0:
        with tqdm(total=total, initial=initial, unit="episode") as progress:
            for i, job in jobs.items():
                results[i] = convert_shard(*job)
                progress.update(results[i].records)
        return results
    with ProcessPoolExecutor(num_workers, mp_context=_worker_context()) as pool:
        futures = {pool.submit(convert_shard, *job): i for i, job in jobs.items()}  # forks all workers now
        with tqdm(total=total, initial=initial, unit="episode") as progress:
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    if future.exception() is not None:  # finished shards keep their markers: rerun resumes
                        pool.shutdown(wait=True, cancel_futures=True)
                        raise future.exception()
                    results[futures[future]] = future.result()
                    progress.update(results[futures[future]].records)
    return results


def _parts_dir(output_dir: Path) -> Path:
    return output_dir.with_name(output_dir.name + ".parts")


def _refuse_taken_output(output_dir: Path) -> None:
    """At commit: an ``output_dir`` that appeared while converting is never replaced (an empty folder is)."""
    empty_dir = output_dir.is_dir() and not output_dir.is_symlink() and not any(output_dir.iterdir())
    if (output_dir.exists() or output_dir.is_symlink()) and not empty_dir:
        raise FileExistsError(
            f"{output_dir} appeared during the conversion; nothing is overwritten: the converted dataset is "
            f"left in {staging_holder(output_dir)}"
        )


def conversion_staging(output_dir: Path) -> AbstractContextManager[Path]:
    """Yield the path (not yet created) to build ``output_dir``'s dataset at; on success it becomes ``output_dir``.

    :func:`lerobot_salt.atomic.staged_directory` with ``keep_on_failure``: the build lives in
    ``<output_dir>.tmp/``, a folder of ours marked by ``STAGING_MARKER`` (LeRobot's v2.1 converter writes its
    ``<build>_old`` / ``<build>_v30`` siblings in there too). A ``<output_dir>.tmp`` left by an interrupted run
    of ours (marker present) is removed first; one we did not write is refused (:func:`check_staging`), never
    deleted. On success the folder is removed; on failure it is left for inspection (the next run removes it).
    """
    return staged_directory(output_dir, check=_refuse_taken_output, keep_on_failure=True)


def check_new_output_dir(output_dir: Path | None) -> Path:
    """``output_dir`` as a Path, refused when None or when it exists (a conversion never overwrites)."""
    if output_dir is None:
        raise ValueError("output_dir is required (a folder that does not exist yet)")
    output_dir = Path(output_dir)
    if output_dir.exists():
        raise FileExistsError(
            f"{output_dir} already exists; choose a new output_dir (nothing is overwritten)"
        )
    check_staging(output_dir)
    return output_dir


def convert_rlds(cfg: BridgeConvertConfig) -> ConversionSummary:
    """Convert one split of the RLDS release into a LeRobotDataset at ``cfg.output_dir`` (see module doc)."""
    from lerobot.datasets.aggregate import aggregate_datasets

    start = time.perf_counter()
    output_dir = check_new_output_dir(cfg.output_dir)
    if cfg.raw_dir is None:
        raise ValueError("raw_dir is required (the RLDS folder holding dataset_info.json)")
    layout = load_rlds_layout(cfg.raw_dir)
    if cfg.split not in layout.shards:
        raise ValueError(
            f"split {cfg.split!r} is not in {layout.root / 'dataset_info.json'}: {sorted(layout.shards)}"
        )
    shards = layout.shards[cfg.split]
    missing = [str(p) for p, _ in shards if not p.is_file()]
    if missing:
        raise FileNotFoundError(
            f"{len(missing)} shard(s) declared by dataset_info.json are missing: {missing[:5]}"
        )
    views = _resolve_views(cfg.cameras, layout)
    parts = _parts_dir(output_dir)
    options = {
        "raw_dir": str(layout.root.resolve()), "split": cfg.split, "action_mode": cfg.action_mode, "cameras": views,
        "keep_blank_instructions": cfg.keep_blank_instructions, "use_videos": cfg.use_videos,
        "jpeg_decoder": cfg.jpeg_decoder,
    }  # fmt: skip
    if parts.is_symlink() or (
        parts.exists() and not (parts / _OPTIONS_FILE).is_file() and any(parts.iterdir())
    ):
        # ours always holds its options file (written before the first shard): this one is never adopted, since
        # its unfinished shards would be removed and the whole folder deleted after the merge
        raise FileExistsError(
            f"{parts} exists and is not a conversion's shard folder (no {_OPTIONS_FILE}): refusing to use or "
            "delete it; move it away or choose another output_dir"
        )
    if (parts / _OPTIONS_FILE).is_file():
        previous = json.loads((parts / _OPTIONS_FILE).read_text())
        if previous != options:
            raise ValueError(
                f"{parts} holds shards converted with other options ({previous}, now {options}): rerun with the "
                "same options to resume, or delete that folder to start over"
            )
    atomic_write_json(parts / _OPTIONS_FILE, options, indent=1)

    results: dict[int, ShardResult] = {}
    todo = []
    for i, (path, declared) in enumerate(shards):
        done = parts / f"{cfg.split}-{i:05d}" / _DONE_FILE
        if done.is_file():
            previous = ShardResult(**json.loads(done.read_text()))
            then, now = (previous.source_size, previous.source_mtime_ns), _fingerprint(path)
            if then == now:
                results[i] = previous
                continue
            logger.warning(
                "%s changed since its part was converted (size, mtime_ns %s -> %s): converting it again",
                path, then, now,
            )  # fmt: skip
        todo.append((i, path, declared))
    if results:
        logger.info("resuming: %d of %d shards already converted in %s", len(results), len(shards), parts)
    jobs = {i: (cfg, layout, path, declared, parts / f"{cfg.split}-{i:05d}") for i, path, declared in todo}
    total, initial = sum(n for _, n in shards), sum(r.records for r in results.values())
    results.update(_run_shards(jobs, cfg.num_workers, total, initial))

    ordered = [results[i] for i in range(len(shards))]
    roots = [parts / f"{cfg.split}-{i:05d}" for i, r in enumerate(ordered) if r.episodes > 0]
    if not roots:
        raise ValueError(
            f"no episode was written from {len(shards)} shard(s); skipped: {_sum(ordered, 'skipped')}"
        )
    with conversion_staging(output_dir) as staging:
        # One output file per part file: LeRobot's default packing re-reads and rewrites the growing
        # destination file for every part, ~10x its size in memory (1.9 GB at 76 MB) and quadratic time.
        aggregate_datasets(
            repo_ids=[f"local/{r.name}" for r in roots], aggr_repo_id=cfg.repo_id, roots=roots, aggr_root=staging,
            concatenate_data=False, concatenate_videos=False,
        )  # fmt: skip
        instructions = _sum(ordered, "instructions")
        summary = ConversionSummary(
            output_dir=str(output_dir), split=cfg.split, action_mode=cfg.action_mode, shards=len(shards),
            records=sum(r.records for r in ordered), episodes=sum(r.episodes for r in ordered),
            frames=sum(r.frames for r in ordered), distinct_instructions=sum(1 for k in instructions if k.strip()),
            blank_instructions=sum(r.blank_instructions for r in ordered), skipped=_sum(ordered, "skipped"),
            blank_views=_sum(ordered, "blank_views"), seconds=time.perf_counter() - start,
        )  # fmt: skip
        check_finite_stats(staging / "meta" / "stats.json")
        atomic_write_json(staging / SUMMARY_FILE, asdict(summary), indent=1)
    if not cfg.keep_parts:
        shutil.rmtree(parts)
    summary.log()
    return summary


def _sum(results: list[ShardResult], name: str) -> dict[str, int]:
    total: Counter = Counter()
    for r in results:
        total.update(getattr(r, name))
    return dict(sorted(total.items()))


# Moved to lerobot_salt.data.bridge_v21; kept for one release (a lazy re-export: bridge_v21 imports this module).
_MOVED_TO_V21 = ("check_bridge_keys", "convert_lerobot_v21", "rename_features")


def __getattr__(name: str):
    """``check_bridge_keys``, ``convert_lerobot_v21`` and ``rename_features``, moved to :mod:`.bridge_v21`."""
    if name in _MOVED_TO_V21:
        from lerobot_salt.data import bridge_v21

        return getattr(bridge_v21, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
