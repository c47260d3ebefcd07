"""Episodes -> fixed-length action chunks: the data path every tokenizer is fitted, trained and scored on.

A LeRobotDataset (v3.0) is read column-wise into episodes by :mod:`lerobot_salt.data.reading` (only the
action, index and task columns of its parquet files; images and videos are never decoded; the held-out split
by episode lives there too), and each episode's actions are cut into non-overlapping chunks of
``T = chunk_size`` steps:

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

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

# Moved to lerobot_salt.data.reading (dataset reading and the split); kept here for one release.
from lerobot_salt.data.reading import INDEX_COLUMNS as INDEX_COLUMNS
from lerobot_salt.data.reading import Episode as Episode
from lerobot_salt.data.reading import check_dataset_dir as check_dataset_dir
from lerobot_salt.data.reading import load_episodes as load_episodes
from lerobot_salt.data.reading import split_episodes as split_episodes
from lerobot_salt.tokenizers.normalization import ActionStats, check_raw_actions, normalize_actions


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


def evenly_spaced(counts: torch.Tensor, cap: int) -> torch.Tensor:
    """Which of ``n`` items to keep when at most ``cap`` may be: the rule the SALT prefix and the probes share.

    An episode of ``n <= cap`` items keeps them all (positions ``0 .. n-1``); a longer one keeps ``cap``
    evenly spaced ones, first and last included: position ``k`` -> ``round_half_up(k (n - 1) / (cap - 1))``,
    computed in integers (exact for any ``n``).

    Args:
        counts: items per episode, shape (E,), integer.
        cap: the most items kept, >= 1.

    Returns:
        Item positions, shape (E, M) with ``M = min(max(counts), cap)``, int64; row ``e`` is valid in its first
        ``min(counts[e], cap)`` entries (the rest repeat ``k``: mask them).
    """
    counts = counts.long()
    k = torch.arange(int(counts.clamp(max=cap).max()), device=counts.device)[None]  # (1, M)
    den = max(cap - 1, 1)
    spaced = (2 * k * (counts[:, None] - 1) + den) // (2 * den)  # floor(k (n-1) / den + 1/2), (E, M)
    return torch.where(counts[:, None] > cap, spaced, k)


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
