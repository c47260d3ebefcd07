"""Episodes -> fixed-length action chunks: the data path every tokenizer is fitted, trained and scored on.

A LeRobotDataset (v3.0) is read column-wise (only the action, index and task columns of its parquet files;
images and videos are never decoded), split into episodes, and each episode's actions are cut into
non-overlapping chunks of ``T = chunk_size`` steps:

    episode actions (T_ep, D) --chunk_episode--> chunks (N, T, D) + step_mask (N, T),  N = ceil(T_ep / T)

**Last-chunk rule.** When ``T_ep`` is not a multiple of ``T`` the last chunk is partial: its missing steps are
filled by repeating the episode's last action (edge padding, the value LeRobot gives ``action_is_pad``
frames) and are marked ``False`` in ``step_mask``. Every real step is therefore covered exactly once, the
padding is a plausible "hold still" continuation for the tokenizer to encode, and losses and metrics
ignore padded steps through the mask.

Training iterates over batches of *episodes* (SALT's alignment needs all chunks of an episode together):
:func:`collate_episodes` turns a list of episodes into one :class:`EpisodeBatch` holding every chunk of
every episode, normalized with :func:`~lerobot_salt.tokenizers.normalization.normalize_actions`.

Axis letters: C chunks in a batch, T chunk steps (8), D action dims (7), N chunks per episode.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_salt.tokenizers.normalization import ActionStats, check_raw_actions, normalize_actions

# Columns read from the dataset's parquet files besides the action column.
INDEX_COLUMNS = ("episode_index", "frame_index", "task_index")


@dataclass
class Episode:
    """One episode's raw actions and instruction.

    Args:
        index: the dataset's ``episode_index``.
        actions: raw actions in frame order, shape (T_ep, D), float32.
        task: the episode's instruction (the task of its first frame).
    """

    index: int
    actions: np.ndarray
    task: str

    @property
    def length(self) -> int:
        """Number of frames T_ep."""
        return int(self.actions.shape[0])


@dataclass
class EpisodeBatch:
    """Every chunk of a batch of episodes, normalized; the unit a training step consumes.

    Args:
        chunks: normalized chunks of all episodes, concatenated in episode order, shape (C, T, D).
        step_mask: True on real steps, False on edge-padded ones, shape (C, T).
        episode_of_chunk: position in this batch (0..E-1, not the dataset index) of each chunk's episode,
            shape (C,), int64, non-decreasing.
        chunk_pos: position of each chunk within its episode (0..N-1), shape (C,), int64.
        tasks: the instruction of each episode, length E.
        episode_index: the dataset ``episode_index`` of each episode, length E.
    """

    chunks: torch.Tensor
    step_mask: torch.Tensor
    episode_of_chunk: torch.Tensor
    chunk_pos: torch.Tensor
    tasks: list[str]
    episode_index: list[int]

    @property
    def num_episodes(self) -> int:
        """Number of episodes E."""
        return len(self.episode_index)

    @property
    def num_chunks(self) -> int:
        """Number of chunks C."""
        return int(self.chunks.shape[0])

    def to(self, device: torch.device | str) -> EpisodeBatch:
        """A copy with the tensors on ``device``."""
        return EpisodeBatch(
            chunks=self.chunks.to(device),
            step_mask=self.step_mask.to(device),
            episode_of_chunk=self.episode_of_chunk.to(device),
            chunk_pos=self.chunk_pos.to(device),
            tasks=list(self.tasks),
            episode_index=list(self.episode_index),
        )


def chunk_episode(actions: np.ndarray | torch.Tensor, chunk_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut one episode into non-overlapping chunks, edge-padding the last partial chunk.

    Chunk ``n`` holds steps ``n*T .. n*T + T - 1``. When ``T_ep`` is not a multiple of ``T``, the missing
    steps of the last chunk repeat the episode's last action and are False in ``step_mask``.

    Args:
        actions: one episode's actions, shape (T_ep, D), T_ep >= 1.
        chunk_size: chunk length T >= 1.

    Returns:
        ``(chunks, step_mask)``: float32 (N, T, D) and bool (N, T) with ``N = ceil(T_ep / T)``.

    Raises:
        ValueError: on a non-2-D or empty ``actions`` or a chunk size below 1.
    """
    a = np.asarray(actions, dtype=np.float32)
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"chunk_episode expects a non-empty (T_ep, D) array, got shape {a.shape}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    t_ep, d = a.shape
    n = math.ceil(t_ep / chunk_size)
    pad = n * chunk_size - t_ep
    padded = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a  # (N*T, D)
    mask = np.arange(n * chunk_size) < t_ep  # (N*T,)
    return padded.reshape(n, chunk_size, d), mask.reshape(n, chunk_size)


def split_episodes(
    indices: Sequence[int], val_fraction: float = 0.1, seed: int = 42
) -> tuple[list[int], list[int]]:
    """Deterministic held-out split by episode (the paper's 90/10, seed 42).

    The sorted indices are permuted with ``numpy.random.default_rng(seed)``; the first
    ``round(val_fraction * n)`` (at least 1 when ``val_fraction > 0`` and ``n >= 2``) form the held-out set.
    The result depends only on the set of indices, the fraction and the seed, not on their order.

    Args:
        indices: episode indices (unique).
        val_fraction: held-out fraction in [0, 1).
        seed: permutation seed.

    Returns:
        ``(train, val)``, each sorted ascending.

    Raises:
        ValueError: on duplicates or a fraction outside [0, 1).
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    ordered = sorted(int(i) for i in indices)
    if len(set(ordered)) != len(ordered):
        raise ValueError("split_episodes: episode indices must be unique")
    n = len(ordered)
    n_val = round(val_fraction * n)
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    perm = np.random.default_rng(seed).permutation(n)
    val = sorted(ordered[i] for i in perm[:n_val])
    val_set = set(val)
    return [i for i in ordered if i not in val_set], val


def collate_episodes(episodes: Sequence[Episode], stats: ActionStats, chunk_size: int) -> EpisodeBatch:
    """Chunk and normalize a batch of episodes into one :class:`EpisodeBatch` covering every chunk.

    Args:
        episodes: the episodes of the batch (at least one).
        stats: normalization statistics (the tokenizer's).
        chunk_size: chunk length T.

    Raises:
        ValueError: on an empty list, an action dimension that differs from ``stats``, or a NaN/inf action or
            a gripper outside the stats' declared range (naming the episode and frame).
    """
    if not episodes:
        raise ValueError("collate_episodes needs at least one episode")
    chunks, masks, ep_of, pos = [], [], [], []
    for e, ep in enumerate(episodes):
        if ep.actions.ndim != 2 or ep.actions.shape[1] != stats.action_dim:
            raise ValueError(
                f"episode {ep.index}: actions of shape {tuple(ep.actions.shape)} do not match the "
                f"tokenizer's action_dim={stats.action_dim}"
            )
        # Checked per episode so that a NaN/inf or an off-convention gripper names its episode and frame.
        check_raw_actions(
            ep.actions, stats, locate=lambda idx, e=ep.index: f"episode {e}, frame {idx[0]}", name="action"
        )
        c, m = chunk_episode(ep.actions, chunk_size)
        chunks.append(c)
        masks.append(m)
        ep_of.append(np.full(len(c), e, dtype=np.int64))
        pos.append(np.arange(len(c), dtype=np.int64))
    raw = torch.from_numpy(np.concatenate(chunks))  # (C, T, D)
    return EpisodeBatch(
        chunks=normalize_actions(raw, stats).float(),
        step_mask=torch.from_numpy(np.concatenate(masks)),
        episode_of_chunk=torch.from_numpy(np.concatenate(ep_of)),
        chunk_pos=torch.from_numpy(np.concatenate(pos)),
        tasks=[ep.task for ep in episodes],
        episode_index=[ep.index for ep in episodes],
    )


def locate_in_episodes(episodes: Sequence[Episode]) -> Callable[[tuple[int, ...]], str]:
    """For errors on ``np.concatenate([ep.actions for ep in episodes])``: row ``i`` -> "episode E, frame F".

    Pass it as ``locate`` to :func:`~lerobot_salt.tokenizers.normalization.compute_action_stats`.
    """
    ends = np.cumsum([ep.length for ep in episodes])  # (E,) exclusive end row of each episode

    def locate(idx: tuple[int, ...]) -> str:
        k = int(np.searchsorted(ends, idx[0], side="right"))
        start = int(ends[k - 1]) if k else 0
        return f"episode {episodes[k].index}, frame {idx[0] - start}"

    return locate


# ---------------------------------------------------------------------------------------------- reading


def load_episodes(
    repo_id: str,
    root: str | Path | None = None,
    action_key: str = "action",
    episodes: Sequence[int] | None = None,
    action_dim: int | None = None,
) -> list[Episode]:
    """Read the actions and instructions of a LeRobotDataset (v3.0) episode by episode.

    Only the ``action_key``, ``episode_index``, ``frame_index`` and ``task_index`` columns of the parquet
    files under ``data/`` are read. A dataset that is not on disk at ``root`` is fetched through LeRobot
    (metadata and data files, no videos).

    Args:
        repo_id: dataset repo id (``user/name``; any name for a local dataset).
        root: local dataset directory (the one holding ``meta/info.json``); None uses LeRobot's cache.
        action_key: the action feature.
        episodes: episode indices to read (None: all), returned in ascending order.
        action_dim: expected action dimension (the tokenizer's); None skips the check.

    Returns:
        Episodes sorted by index, actions in frame order.

    Raises:
        ValueError: on an empty dataset, a missing action feature (the error lists the features), a wrong
            action dimension, requested episodes that do not exist, or a NaN/inf action (naming the episode
            and frame).
    """
    root_path = _local_root(repo_id, root)
    info = json.loads((root_path / "meta" / "info.json").read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise ValueError(
            f"{root_path}: dataset codebase_version {version!r}; lerobot-salt reads v3.0 datasets. Convert it "
            "with `python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=...`."
        )
    features = info.get("features", {})
    if action_key not in features:
        raise ValueError(
            f"{root_path}: no {action_key!r} feature; the dataset has features {sorted(features)}"
        )
    shape = tuple(features[action_key].get("shape", ()))
    if len(shape) != 1:
        raise ValueError(f"{root_path}: feature {action_key!r} has shape {shape}; expected a 1-D action (D,)")
    d = int(shape[0])
    if action_dim is not None and d != action_dim:
        raise ValueError(
            f"{root_path}: feature {action_key!r} has dimension {d} but the tokenizer expects "
            f"action_dim={action_dim}; set --tokenizer.action_dim={d} or pick another --dataset.action_key"
        )
    if int(info.get("total_episodes", 0)) == 0:
        raise ValueError(f"{root_path}: the dataset has no episodes")

    table = _read_columns(root_path, action_key, episodes)
    if table.num_rows == 0:
        raise ValueError(f"{root_path}: no frames found for episodes {list(episodes) if episodes else 'all'}")
    ep_idx = table.column("episode_index").to_numpy()
    frame_idx = table.column("frame_index").to_numpy()
    task_idx = table.column("task_index").to_numpy()
    actions = _action_matrix(table.column(action_key), d)  # (frames, D)

    order = np.lexsort((frame_idx, ep_idx))
    ep_idx, frame_idx, task_idx, actions = ep_idx[order], frame_idx[order], task_idx[order], actions[order]
    bad = ~np.isfinite(actions).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"{root_path}: non-finite {action_key!r} in episode {int(ep_idx[i])}, frame {int(frame_idx[i])}: "
            f"{actions[i].tolist()}"
        )
    found, starts = np.unique(ep_idx, return_index=True)
    if episodes is not None:
        missing = sorted({int(e) for e in episodes} - set(found.tolist()))
        if missing:
            raise ValueError(f"{root_path}: episodes {missing} not found (the dataset has {len(found)} here)")
    tasks = _task_names(root_path)
    bounds = [*starts.tolist(), len(ep_idx)]
    out = []
    for k, e in enumerate(found.tolist()):
        lo, hi = bounds[k], bounds[k + 1]
        t = int(task_idx[lo])
        if t not in tasks:
            raise ValueError(
                f"{root_path}: episode {e} frame {int(frame_idx[lo])} has unknown task_index {t}"
            )
        out.append(Episode(index=int(e), actions=np.ascontiguousarray(actions[lo:hi]), task=tasks[t]))
    return out


def check_dataset_dir(root: str | Path | None) -> None:
    """The check every lerobot-salt CLI runs on a dataset folder it is given (``--dataset.root``, ``--root``).

    A named folder that does not exist is a typo, not a download request: LeRobot would create it empty and
    go to the Hub for ``repo_id``. ``None`` (LeRobot's cache, or the Hub) passes.

    Raises:
        FileNotFoundError: ``no such dataset directory: <root>``, or ``<root> is not a directory``.
    """
    if root is None or Path(root).is_dir():
        return
    if Path(root).exists():
        raise FileNotFoundError(f"{root} is not a directory (a dataset folder holds meta/info.json)")
    raise FileNotFoundError(
        f"no such dataset directory: {root} (pass the folder holding meta/info.json; "
        "leave the root unset to download a Hub dataset by repo_id)"
    )


def _local_root(repo_id: str, root: str | Path | None) -> Path:
    """The directory holding the dataset, fetching it through LeRobot when it is not there yet."""
    check_dataset_dir(root)
    if root is not None and (Path(root) / "meta" / "info.json").is_file():
        return Path(root)
    if root is not None and Path(root).is_dir() and any(Path(root).iterdir()):
        raise ValueError(f"{root}: not a LeRobotDataset (no meta/info.json)")
    # Not on disk: LeRobot downloads metadata and data files (videos are not needed for actions).
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return Path(LeRobotDataset(repo_id, root=root, download_videos=False).root)


def _read_columns(root: Path, action_key: str, episodes: Sequence[int] | None):
    """A pyarrow table of the action and index columns, filtered to ``episodes``."""
    import pyarrow.dataset as pa_ds

    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise ValueError(f"{root}: the dataset has no data files under data/")
    dataset = pa_ds.dataset([str(f) for f in files], format="parquet")
    filt = pa_ds.field("episode_index").isin([int(e) for e in episodes]) if episodes is not None else None
    return dataset.to_table(columns=[action_key, *INDEX_COLUMNS], filter=filt)


def _action_matrix(column, d: int) -> np.ndarray:
    """A list/fixed-size-list arrow column of D-vectors -> float32 (frames, D)."""
    flat = column.combine_chunks().flatten().to_numpy(zero_copy_only=False)
    if flat.size != len(column) * d:
        raise ValueError(f"action column holds {flat.size} values for {len(column)} frames of dimension {d}")
    return flat.astype(np.float32).reshape(len(column), d)


def _task_names(root: Path) -> dict[int, str]:
    """task_index -> instruction, from ``meta/tasks.parquet``."""
    import pyarrow.parquet as pq

    table = pq.read_table(root / "meta" / "tasks.parquet").to_pandas()
    # LeRobot writes the task string as the dataframe index (restored as a "task" column or as the index).
    names = table["task"].tolist() if "task" in table.columns else table.index.tolist()
    return {int(i): str(n) for i, n in zip(table["task_index"].tolist(), names, strict=True)}
