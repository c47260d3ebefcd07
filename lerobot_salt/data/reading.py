"""Reading a LeRobotDataset (v3.0) column-wise, and the by-episode split: the one place datasets are read.

Tokenizers (:mod:`lerobot_salt.tokenizers.chunking` cuts these episodes into chunks), probes
(:mod:`lerobot_salt.analysis.probes`), verb labels (:mod:`lerobot_salt.data.verbs`) and dataset summaries
(:mod:`lerobot_salt.analysis.dataset_summary`) all read through this module; it imports nothing above
``data/``. Only the parquet columns asked for are read: images and videos are never decoded unless a caller
names an image column.

- :func:`load_episodes`: the actions and instruction of every (or some) episode, as :class:`Episode`;
- :func:`read_columns`, :func:`vector_column`: any columns of the data files, filtered by episode;
- :func:`task_names`, :func:`episode_instructions`: ``meta/tasks.parquet`` and ``meta/episodes``;
- :func:`split_episodes`: the deterministic held-out split by episode (90/10, seed 42);
- :func:`check_dataset_dir`, :func:`dataset_root`: a dataset folder given on the command line;
- :class:`ActionDatasetConfig`: a CLI's ``--dataset.*`` options naming a dataset's action column.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Columns read from the dataset's parquet files besides the action column.
INDEX_COLUMNS = ("episode_index", "frame_index", "task_index")


class MissingDataFilesError(FileNotFoundError, ValueError):
    """A dataset folder without ``data/*/*.parquet``.

    A ``FileNotFoundError`` (a CLI prints it as one ``error:`` line) that is also the ``ValueError``
    :func:`load_episodes` raised for it before the readers were merged.
    """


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
class ActionDatasetConfig:
    """The LeRobotDataset whose actions a command reads (the first arguments of :func:`load_episodes`)."""

    # Dataset repo id (any name for a local dataset).
    repo_id: str = "local/dataset"
    # Local dataset directory (holding meta/info.json); None: LeRobot's cache / the Hub.
    root: str | None = None
    # The action feature.
    action_key: str = "action"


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
    root_path = dataset_root(repo_id, root)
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

    table = read_columns(root_path, [action_key, *INDEX_COLUMNS], episodes)
    if table.num_rows == 0:
        raise ValueError(f"{root_path}: no frames found for episodes {list(episodes) if episodes else 'all'}")
    ep_idx = table.column("episode_index").to_numpy()
    frame_idx = table.column("frame_index").to_numpy()
    task_idx = table.column("task_index").to_numpy()
    actions = vector_column(table.column(action_key), d)  # (frames, D)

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
    tasks = task_names(root_path)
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


def dataset_root(repo_id: str, root: str | Path | None) -> Path:
    """The directory holding the dataset, fetching it through LeRobot when it is not there yet.

    Raises:
        FileNotFoundError: a missing ``root`` (:func:`check_dataset_dir`), or a dataset that is neither on disk
            (an empty ``root``, or not in LeRobot's cache) nor fetchable from the Hub (offline, no such repo,
            an invalid repo id, no connection): one line naming the folder, the repo id and the Hub's reason.
    """
    check_dataset_dir(root)
    if root is not None and (Path(root) / "meta" / "info.json").is_file():
        return Path(root)
    if root is not None and Path(root).is_dir() and any(Path(root).iterdir()):
        raise ValueError(f"{root}: not a LeRobotDataset (no meta/info.json)")
    # Not on disk: LeRobot downloads metadata and data files (videos are not needed for actions).
    from huggingface_hub.errors import HfHubHTTPError, HFValidationError, LocalEntryNotFoundError
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_salt.data.video import video_backend

    try:
        return Path(
            LeRobotDataset(repo_id, root=root, download_videos=False, video_backend=video_backend()).root
        )
    except (HfHubHTTPError, HFValidationError, LocalEntryNotFoundError, ConnectionError, TimeoutError) as e:
        if root is not None:
            where = f"{root} is empty (no meta/info.json)"
        else:
            from lerobot.utils.constants import HF_LEROBOT_HOME

            where = f"{repo_id!r} is not in LeRobot's cache ({HF_LEROBOT_HOME / repo_id})"
        reason = (str(e).strip().splitlines() or [""])[0]
        raise FileNotFoundError(
            f"{where}, and the Hub dataset {repo_id!r} could not be fetched ({type(e).__name__}: {reason}); "
            "pass --dataset.root=<the folder holding meta/info.json>, or a Hub repo id with the Hub reachable"
        ) from e


def read_columns(root: str | os.PathLike, columns: Sequence[str], episodes: Sequence[int] | None = None):
    """A pyarrow table of ``columns`` of every data file (in file order), filtered to ``episodes`` (None: all).

    Raises:
        MissingDataFilesError: when ``root`` has no ``data/*/*.parquet``.
    """
    import pyarrow.dataset as pa_ds

    root = Path(root)
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise MissingDataFilesError(
            f"{root}: the dataset has no data files under data/ (data/chunk-*/file-*.parquet of a "
            "LeRobotDataset v3.0)"
        )
    dataset = pa_ds.dataset([str(f) for f in files], format="parquet")
    filt = pa_ds.field("episode_index").isin([int(e) for e in episodes]) if episodes is not None else None
    return dataset.to_table(columns=list(columns), filter=filt)


def vector_column(column, d: int) -> np.ndarray:
    """A list/fixed-size-list arrow column of D-vectors -> float32 (frames, D)."""
    flat = column.combine_chunks().flatten().to_numpy(zero_copy_only=False)
    if flat.size != len(column) * d:
        raise ValueError(f"column holds {flat.size} values for {len(column)} frames of dimension {d}")
    return flat.astype(np.float32).reshape(len(column), d)


def task_names(root: str | os.PathLike) -> dict[int, str]:
    """task_index -> instruction, from ``meta/tasks.parquet``."""
    import pyarrow.parquet as pq

    table = pq.read_table(Path(root) / "meta" / "tasks.parquet").to_pandas()
    # LeRobot writes the task string as the dataframe index (restored as a "task" column or as the index).
    names = table["task"].tolist() if "task" in table.columns else table.index.tolist()
    return {int(i): str(n) for i, n in zip(table["task_index"].tolist(), names, strict=True)}


def episode_instructions(root: str | os.PathLike) -> dict[int, str]:
    """Each episode's instruction from ``meta/episodes`` (the first non-blank of its tasks, else "")."""
    import pyarrow.parquet as pq

    out = {}
    paths = sorted((Path(root) / "meta" / "episodes").glob("*/*.parquet"))
    if not paths:
        raise FileNotFoundError(f"{root}: no meta/episodes/*/*.parquet (not a LeRobotDataset v3.0 folder?)")
    for path in paths:
        table = pq.read_table(path, columns=["episode_index", "tasks"]).to_pydict()
        for i, tasks in zip(table["episode_index"], table["tasks"], strict=True):
            bad = [t for t in tasks or [] if not isinstance(t, str)]
            if bad:
                raise ValueError(
                    f"{path}: episode {i} has tasks {tasks!r}, with {bad[0]!r} not a string; every task of a "
                    "LeRobotDataset is a text instruction"
                )
            out[int(i)] = next((t for t in tasks or [] if t.strip()), "")
    return out
