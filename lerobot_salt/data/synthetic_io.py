"""Writing the synthetic LeRobotDataset (v3.0, image features).

:func:`write_fast` renders and PNG-encodes episodes in worker processes and writes the data parquet files
directly (:class:`FastWriter`, through LeRobot's own ``LeRobotDatasetMetadata`` for tasks, episodes, info and
stats), ~8x faster than :func:`write_lerobot`, LeRobot's ``add_frame`` / ``save_episode`` writer kept as the
reference. The summary of a written dataset (counts, motion features, plots) is
:mod:`lerobot_salt.analysis.dataset_summary`.
"""

from __future__ import annotations

import io
import multiprocessing
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lerobot_salt.data.schema import ACTION_KEY, FPS, IMAGE_KEY, ROBOT_TYPE, STATE_KEY, STATE_NAMES
from lerobot_salt.data.synthetic_render import render_frames

if TYPE_CHECKING:
    from lerobot_salt.data.synthetic import SyntheticConfig

# Where make_dataset writes the generator config.
SYNTHETIC_FILE = "meta/synthetic.json"


# ----------------------------------------------------------------------------------------------------------
# Writing the LeRobotDataset (v3.0, image features).


def dataset_features(image_size: int) -> dict:
    """LeRobot feature spec of the synthetic (and BridgeV2-converted) schema."""
    return {
        IMAGE_KEY: {
            "dtype": "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        },
        STATE_KEY: {"dtype": "float32", "shape": (7,), "names": list(STATE_NAMES)},
        ACTION_KEY: {"dtype": "float32", "shape": (7,), "names": list(STATE_NAMES)},
    }


def _image_stats(hist: np.ndarray, num_frames: int) -> dict[str, np.ndarray]:
    """LeRobot's per-episode image stats from per-channel uint8 histograms ``hist`` (3, 256).

    The statistics ``lerobot.datasets.compute_stats.compute_episode_stats`` computes on the frames, from the
    histograms PIL returns instead of LeRobot's float pass over every pixel (~0.2 s per 128x128 episode).
    min, max and the quantiles (LeRobot's 5000-bin histogram interpolation, reproduced) agree to ~1e-7; mean
    and std are exact here, while LeRobot's accumulate float32 sequentially (off by up to ~1 grey level).
    """
    values = np.arange(256.0)
    count = hist.sum(axis=1)  # (3,) pixels per channel
    mean = (hist * values).sum(axis=1) / count
    std = np.sqrt(np.maximum((hist * values**2).sum(axis=1) / count - mean**2, 0.0))
    lo = np.argmax(hist > 0, axis=1).astype(float)
    hi = 255.0 - np.argmax(hist[:, ::-1] > 0, axis=1)
    stats = {"min": lo, "max": hi, "mean": mean, "std": std}
    quantiles = {f"q{int(q * 100):02d}": np.zeros(3) for q in (0.01, 0.10, 0.50, 0.90, 0.99)}
    for c in range(3):
        edges = np.linspace(lo[c] - 1e-10, hi[c] + 1e-10, 5001)
        cumsum = np.cumsum(np.histogram(values, bins=edges, weights=hist[c])[0])
        for key, q in zip(quantiles, (0.01, 0.10, 0.50, 0.90, 0.99), strict=True):
            target = q * count[c]
            i = int(np.searchsorted(cumsum, target))
            if i == 0:
                quantiles[key][c] = edges[0]
            elif i >= len(cumsum):
                quantiles[key][c] = edges[-1]
            else:
                in_bin = cumsum[i] - cumsum[i - 1]
                frac = (target - cumsum[i - 1]) / in_bin if in_bin else 0.0
                quantiles[key][c] = edges[i] + frac * (edges[i + 1] - edges[i])
    stats = {k: v.reshape(3, 1, 1) / 255.0 for k, v in {**stats, **quantiles}.items()}
    return {**{k: stats[k] for k in ("min", "max", "mean", "std")}, "count": np.array([num_frames]),
            **{k: stats[k] for k in quantiles}}  # fmt: skip


def _encode_episode(job: tuple) -> tuple[list[bytes], dict]:
    """Render, PNG-encode and compute the LeRobot stats of one episode (runs in a worker process).

    Args:
        job: (episode, image_size, episode_index, first global frame index, task_index).

    Returns:
        PNG bytes per frame and the episode's stats, keyed like LeRobot's ``compute_episode_stats``.
    """
    from lerobot.datasets.compute_stats import compute_episode_stats

    episode, image_size, episode_index, from_index, task_index = job
    pngs, hist = [], np.zeros(768, dtype=np.int64)
    for im in render_frames(episode, image_size):
        buf = io.BytesIO()
        im.save(buf, format="PNG", compress_level=6)  # LeRobot's level for image features
        pngs.append(buf.getvalue())
        hist += np.asarray(im.histogram(), dtype=np.int64)
    columns = _numeric_columns(episode, episode_index, from_index, task_index)
    features = {k: {"dtype": str(v.dtype), "shape": v.shape[1:] or (1,)} for k, v in columns.items()}
    stats = {
        IMAGE_KEY: _image_stats(hist.reshape(3, 256), len(pngs)),
        **compute_episode_stats(columns, features),
    }
    return pngs, stats


def _numeric_columns(
    episode: dict, episode_index: int, from_index: int, task_index: int
) -> dict[str, np.ndarray]:
    """The non-image columns of an episode's rows, in LeRobot's feature order (``DEFAULT_FEATURES`` last)."""
    num = len(episode[STATE_KEY])
    frame_index = np.arange(num, dtype=np.int64)
    return {
        STATE_KEY: episode[STATE_KEY], ACTION_KEY: episode[ACTION_KEY],
        "timestamp": frame_index / FPS, "frame_index": frame_index,  # float64 like LeRobot's buffer
        "episode_index": np.full(num, episode_index, dtype=np.int64), "index": from_index + frame_index,
        "task_index": np.full(num, task_index, dtype=np.int64),
    }  # fmt: skip


def _check_episode(episode: dict, episode_index: int) -> None:
    for key in (STATE_KEY, ACTION_KEY):
        arr = episode[key]
        if arr.dtype != np.float32 or arr.ndim != 2 or arr.shape[1] != 7:
            raise ValueError(
                f"episode {episode_index}: `{key}` must be float32 (F, 7), got {arr.dtype} {arr.shape}"
            )
        bad = np.argwhere(~np.isfinite(arr))
        if len(bad):
            raise ValueError(f"episode {episode_index}, frame {bad[0][0]}: `{key}` is not finite")


class FastWriter:
    """Writes what ``LeRobotDataset.create`` + ``add_frame`` / ``save_episode`` / ``finalize`` write.

    LeRobot's ``LeRobotDatasetMetadata`` keeps tasks, episode metadata, info and stats (its own code); only
    the data parquet rows and the per-episode stats are produced here, the way ``DatasetWriter`` produces
    them (same schema, PNG level, file roll-over rule, stats functions). Profile of LeRobot's writer on this
    machine: ~0.3 s of CPU per 35-frame 128x128 episode, ~0.16 s in image stats and ~0.15 s in
    ``embed_images`` (a per-row ``datasets.map``), independent of the image-writer threads/processes options.
    ``tests/data/test_synthetic.py`` checks that both writers give the same dataset.
    """

    def __init__(self, root: Path, repo_id: str, cfg: SyntheticConfig):
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
        from lerobot.datasets.feature_utils import get_hf_features_from_features

        self.meta = LeRobotDatasetMetadata.create(
            repo_id=repo_id, fps=FPS, features=dataset_features(cfg.image_size), robot_type=ROBOT_TYPE,
            root=root, use_videos=False, data_files_size_in_mb=cfg.data_files_size_in_mb,
        )  # fmt: skip
        self.schema = get_hf_features_from_features(self.meta.features).arrow_schema
        self.writer, self.path = None, None
        self.chunk = self.file = 0
        self.file_start = self.frames = 0

    def add_episode(self, episode: dict, pngs: list[bytes], stats: dict, task_index: int) -> None:
        """Append one episode's rows and metadata (``stats`` and ``task_index`` from ``_encode_episode``)."""
        from lerobot.datasets.utils import update_chunk_file_indices

        index, num = self.meta.total_episodes, len(pngs)
        _check_episode(episode, index)
        self.meta.save_episode_tasks([episode["task"]])
        if self.meta.get_task_index(episode["task"]) != task_index:
            raise RuntimeError(f"episode {index}: planned task_index {task_index} differs from LeRobot's")
        columns = _numeric_columns(episode, index, self.frames, task_index)
        arrays = {
            IMAGE_KEY: pa.StructArray.from_arrays(
                [
                    pa.array(pngs, pa.binary()),
                    pa.array([f"frame-{i:06d}.png" for i in range(num)], pa.string()),
                ],
                names=["bytes", "path"],
            ),
            **{
                k: pa.FixedSizeListArray.from_arrays(pa.array(columns[k].ravel()), 7)
                for k in (STATE_KEY, ACTION_KEY)
            },
            **{
                k: pa.array(v, self.schema.field(k).type)
                for k, v in columns.items()
                if k not in (STATE_KEY, ACTION_KEY)
            },
        }
        table = pa.Table.from_arrays([arrays[name] for name in self.schema.names], schema=self.schema)
        if self.writer is not None:  # DatasetWriter's roll-over rule, on the file size so far
            size_mb = os.path.getsize(self.path) / 1024**2
            per_frame = size_mb / max(self.frames - self.file_start, 1)
            if size_mb + per_frame * num >= self.meta.data_files_size_in_mb:
                self.writer.close()
                self.writer = None
                self.chunk, self.file = update_chunk_file_indices(
                    self.chunk, self.file, self.meta.chunks_size
                )
                self.file_start = self.frames
        if self.writer is None:
            self.path = self.meta.root / self.meta.data_path.format(
                chunk_index=self.chunk, file_index=self.file
            )
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(
                self.path, schema=table.schema, compression="snappy", use_dictionary=True
            )
        self.writer.write_table(table)
        location = {
            "data/chunk_index": self.chunk, "data/file_index": self.file,
            "dataset_from_index": self.frames, "dataset_to_index": self.frames + num,
        }  # fmt: skip
        self.meta.save_episode(index, num, [episode["task"]], stats, location)
        self.frames += num

    def finalize(self) -> None:
        """Close the last data file and let LeRobot write the metadata (info, stats, episodes)."""
        if self.writer is not None:
            self.writer.close()
        self.meta.finalize()


def write_fast(root: Path, repo_id: str, cfg: SyntheticConfig, episodes: list[dict], progress) -> None:
    """Write ``episodes`` (unrendered, from ``generate_episode``) as a dataset at ``root`` (:class:`FastWriter`).

    Frames are rendered and PNG-encoded in ``cfg.num_workers`` processes; ``progress.update(1)`` per episode.
    """
    writer = FastWriter(root, repo_id, cfg)
    task_index: dict[str, int] = {}  # LeRobot numbers tasks by first appearance
    starts = np.concatenate([[0], np.cumsum([len(ep[STATE_KEY]) for ep in episodes])])
    jobs = [
        (ep, cfg.image_size, i, int(starts[i]), task_index.setdefault(ep["task"], len(task_index)))
        for i, ep in enumerate(episodes)
    ]
    if cfg.num_workers > 0:
        # fork: workers inherit the imported modules instead of re-importing lerobot and torch.
        ctx = multiprocessing.get_context(
            "fork" if "fork" in multiprocessing.get_all_start_methods() else None
        )
        with ctx.Pool(cfg.num_workers) as pool:
            for job, (pngs, stats) in zip(jobs, pool.imap(_encode_episode, jobs, chunksize=2), strict=True):
                writer.add_episode(job[0], pngs, stats, job[4])
                progress.update(1)
    else:
        for job in jobs:
            writer.add_episode(job[0], *_encode_episode(job), job[4])
            progress.update(1)
    writer.finalize()


def write_lerobot(root: Path, repo_id: str, cfg: SyntheticConfig, episodes: list[dict], progress) -> None:
    """The same dataset as :func:`write_fast` through LeRobot's ``add_frame`` / ``save_episode`` (the reference)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_salt.data.video import video_backend

    ds = LeRobotDataset.create(
        repo_id, fps=FPS, features=dataset_features(cfg.image_size), root=root, robot_type=ROBOT_TYPE,
        use_videos=False, data_files_size_in_mb=cfg.data_files_size_in_mb, video_backend=video_backend(),
    )  # fmt: skip
    for index, ep in enumerate(episodes):
        _check_episode(ep, index)
        for f, im in enumerate(render_frames(ep, cfg.image_size)):
            frame = {IMAGE_KEY: np.asarray(im), STATE_KEY: ep[STATE_KEY][f], ACTION_KEY: ep[ACTION_KEY][f]}
            ds.add_frame({**frame, "task": ep["task"]})
        ds.save_episode()
        progress.update(1)
    ds.finalize()
