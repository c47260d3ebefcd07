"""What a tokenizer leaves of the expert: its chunks round-tripped through a tokenizer, replayed open loop.

A policy that predicted every token right would still execute the *decoded* chunk, not the expert's: the
action normalization clips each dimension to the training data's ``[q01, q99]`` and the tokenizer loses what
its rate cannot carry. :func:`replay_success` measures that ceiling in the closed-loop env, per verb: the
episode's expert actions (idle-padded to the horizon) are cut into the tokenizer's chunks and each chunk is

- ``"expert"``: executed as is (the env's own expert check);
- ``"normalization"``: normalized and unnormalized with the tokenizer's statistics (the clipping alone);
- ``"tokenizer"``: normalized, encoded, decoded and unnormalized (what a perfect token predictor executes),

then executed step by step and judged by the env. Command: ``python benchmarks/closed_loop.py ceiling``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import torch

from lerobot_salt.envs.synthetic.env import SyntheticEnv
from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.chunking import chunk_episode

REPLAY_MODES = ("expert", "normalization", "tokenizer")


@dataclass
class ReplayResult:
    """Successes of one verb's episodes under one replay mode, and how often each check failed."""

    verb: str
    mode: str
    successes: list[bool]
    failed_checks: Counter = field(default_factory=Counter)

    @property
    def rate(self) -> float:
        """Fraction of successful episodes."""
        return float(np.mean(self.successes)) if self.successes else float("nan")


def round_trip(actions: np.ndarray, tokenizer: ActionTokenizer | None, mode: str) -> np.ndarray:
    """``actions`` (F, D) in dataset units -> what ``mode`` executes instead (F, D); see the module doc."""
    if mode not in REPLAY_MODES:
        raise ValueError(f"Unknown replay mode {mode!r}; valid: {list(REPLAY_MODES)}")
    if mode == "expert":
        return actions
    if tokenizer is None:
        raise ValueError(f"replay mode {mode!r} needs a tokenizer (its statistics and codes)")
    chunks = torch.from_numpy(
        chunk_episode(actions, tokenizer.config.chunk_size)[0]
    )  # edge-padded, (N, T, D)
    with torch.no_grad():
        normalized = tokenizer.normalize(chunks)
        if mode == "tokenizer":
            ids = tokenizer.encode(normalized)
            normalized = tokenizer.decode(ids.ids, ids.mask).actions
        out = tokenizer.unnormalize(normalized)
    return out.reshape(-1, actions.shape[1]).numpy()[: len(actions)]


def replay_success(
    verb: str,
    episode_ids: list[int] | range,
    mode: str = "tokenizer",
    tokenizer: ActionTokenizer | None = None,
    image_size: int = 32,
) -> ReplayResult:
    """Replay the expert of ``verb``'s evaluation episodes under ``mode`` and judge each in the env."""
    env = SyntheticEnv(verb, image_size=image_size, render_size=image_size)
    result = ReplayResult(verb=verb, mode=mode, successes=[])
    for episode_id in episode_ids:
        env.reset(options={"episode_id": int(episode_id)})
        info: dict = {}
        for action in round_trip(env.expert_actions().astype(np.float32), tokenizer, mode):
            _, _, _, _, info = env.step(action)
        result.successes.append(bool(info["is_success"]))
        result.failed_checks.update(info.get("failed", []))
    return result
