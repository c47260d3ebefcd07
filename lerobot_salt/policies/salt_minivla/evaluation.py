"""Held-out evaluation of a trained ``salt_minivla`` on dataset frames (no simulator).

For every frame of the chosen episodes, the policy sees the frame's observation and instruction and is scored
two ways against the dataset's own next ``T`` actions:

- ``token_accuracy``: teacher-forced action-token accuracy (argmax over each position's allowed ids equals
  the tokenizer's encoding of the true chunk), as OpenVLA reports during training;
- ``action_l1``: mean absolute error, in dataset units, between the greedily decoded chunk (through the
  postprocessor) and the true chunk, over real (not padded) steps and all dims; ``baseline_l1`` is the same
  error for predicting the dataset's mean action at every step (the "predict-the-mean" baseline), and
  ``action_l1_per_dim`` / ``baseline_l1_per_dim`` break both down by dimension;
- with ``image_swap``, ``action_l1_swapped_images``: the same error when every frame's camera images are
  those of a frame of *another* episode in its batch (state and instruction kept), and ``image_reliance`` =
  swapped / own - 1 on the same frames: how much the chunks depend on what the camera shows (0: the policy
  ignores it; ``image_reliance_per_dim`` per action dim). Frames are swapped within a batch, so evenly
  spaced frames (``max_frames``) mix episodes best.

Axis letters: B batch, T chunk steps, D action dims.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from lerobot.utils.constants import ACTION

from lerobot_salt.policies.salt_minivla.processor_salt_minivla import validate_salt_minivla_processors


@torch.no_grad()
def evaluate_policy_on_dataset(
    policy: Any,
    preprocessor: Any,
    postprocessor: Any,
    dataset: Any,
    episodes: Sequence[int],
    batch_size: int = 8,
    mean_action: torch.Tensor | None = None,
    max_frames: int | None = None,
    image_swap: bool = False,
) -> dict[str, Any]:
    """Score ``policy`` on every frame of ``episodes`` of ``dataset``.

    Args:
        policy: a :class:`SaltMinivlaPolicy`.
        preprocessor: its preprocessor (normalizer, action-token and prompt steps).
        postprocessor: its postprocessor (unnormalizer).
        dataset: a ``LeRobotDataset`` built with the policy's ``delta_timestamps`` (so that ``action`` is a
            (T, D) chunk per frame): ``LeRobotDataset(repo_id, root=..., delta_timestamps=
            resolve_delta_timestamps(policy.config, meta))``.
        episodes: held-out episode indices.
        batch_size: frames per forward pass.
        mean_action: the baseline's constant prediction (D,) in dataset units; default the dataset's mean
            action (``dataset.meta.stats["action"]["mean"]``).
        max_frames: score at most this many frames (evenly spaced), None for all.
        image_swap: also score with each frame's images swapped for another episode's (:func:`swap_images`;
            a batch whose frames all come from one episode is left out of that score).

    Returns:
        ``{"token_accuracy", "action_l1", "baseline_l1", "action_l1_per_dim", "baseline_l1_per_dim",
        "frames", "episodes", "invalid_chunks", "decode_steps_per_chunk"}`` (plain floats / ints / lists).

    Raises:
        ValueError: on an unknown episode, a dataset without action chunks, or pipelines that lost a step.
    """
    validate_salt_minivla_processors(policy, preprocessor, postprocessor)
    frames = _frames_of(dataset, episodes)
    if max_frames is not None and len(frames) > max_frames:
        frames = [frames[int(i)] for i in torch.linspace(0, len(frames) - 1, max_frames).round().long()]
    mean = torch.as_tensor(dataset.meta.stats[ACTION]["mean"] if mean_action is None else mean_action).float()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, frames), batch_size=batch_size)
    policy.eval()
    correct = tokens = 0
    err_sum = base_sum = None
    steps = 0
    decode_steps = []
    invalid_before = policy.invalid_chunks
    swap_sum, own_on_swapped, swap_steps = torch.zeros(()), torch.zeros(()), 0
    for batch in loader:
        raw = batch[ACTION].float()  # (B, T, D) dataset units
        if raw.ndim != 3:
            raise ValueError(
                f"dataset gives one action per frame {tuple(raw.shape)}; build it with the policy's "
                "delta_timestamps (lerobot.datasets.factory.resolve_delta_timestamps(policy.config, meta))"
            )
        real = ~batch.get(f"{ACTION}_is_pad", torch.zeros(raw.shape[:2], dtype=torch.bool))  # (B, T)
        processed = preprocessor(batch)
        predicted, targets, mask = policy.teacher_forced_ids(processed)  # (B, L) each
        correct += int((predicted == targets)[mask].sum())
        tokens += int(mask.sum())
        chunk = postprocessor(policy.predict_action_chunk(processed)).float().cpu()  # (B, T, D)
        decode_steps.append(policy.last_decode_steps)
        w = real[..., None].float()  # (B, T, 1)
        err = ((chunk - raw).abs() * w).sum(dim=(0, 1))  # (D,)
        base = ((mean - raw).abs() * w).sum(dim=(0, 1))  # (D,)
        err_sum = err if err_sum is None else err_sum + err
        base_sum = base if base_sum is None else base_sum + base
        steps += int(real.sum())
        swapped = swap_images(batch) if image_swap else None
        if swapped is not None:
            other = postprocessor(policy.predict_action_chunk(preprocessor(swapped))).float().cpu()
            swap_sum = swap_sum + ((other - raw).abs() * w).sum(dim=(0, 1))  # (D,), summed as err_sum is
            own_on_swapped = own_on_swapped + err  # the own-image error on the same frames
            swap_steps += int(real.sum())
    per_dim = (err_sum / max(steps, 1)).tolist()
    base_per_dim = (base_sum / max(steps, 1)).tolist()
    extra = {}
    if image_swap:
        if swap_steps:
            swapped, own = (swap_sum / swap_steps).tolist(), (own_on_swapped / swap_steps).tolist()
        else:  # no batch mixed two episodes: nothing was swapped
            swapped = own = [float("nan")] * len(per_dim)
        swapped_l1 = sum(swapped) / len(swapped)
        extra = {
            "action_l1_swapped_images": swapped_l1,
            "image_reliance": swapped_l1 / (sum(own) / len(own)) - 1.0,
            # Per action dim (NaN where the own-image error is 0: nothing to compare against).
            "image_reliance_per_dim": [
                w / o - 1.0 if o else float("nan") for w, o in zip(swapped, own, strict=True)
            ],
        }
    return {
        "token_accuracy": correct / max(tokens, 1),
        "action_l1": sum(per_dim) / len(per_dim),
        "baseline_l1": sum(base_per_dim) / len(base_per_dim),
        "action_l1_per_dim": per_dim,
        "baseline_l1_per_dim": base_per_dim,
        "frames": len(frames),
        "episodes": sorted(int(e) for e in episodes),
        "invalid_chunks": policy.invalid_chunks - invalid_before,
        "decode_steps_per_chunk": sum(decode_steps) / max(len(decode_steps), 1),
        **extra,
    }


def swap_images(batch: dict[str, Any]) -> dict[str, Any] | None:
    """``batch`` with every camera image replaced by that of another episode's frame of the same batch.

    Frame ``i`` gets frame ``(i + k) % B``'s images for the smallest shift ``k`` that pairs every frame with a
    frame of another episode (so consecutive frames of one episode never swap near-identical images); None
    when no shift does (e.g. all frames from one episode).
    """
    episodes = torch.as_tensor(batch["episode_index"]).reshape(-1)
    for k in range(1, len(episodes)):
        if bool((episodes.roll(-k) != episodes).all()):
            keys = [key for key in batch if key.startswith("observation.images.")]
            return {**batch, **{key: batch[key].roll(-k, dims=0) for key in keys}}
    return None


def evaluate_checkpoint_on_dataset(
    checkpoint: str | Path,
    repo_id: str,
    root: str | Path,
    episodes: Sequence[int],
    batch_size: int = 8,
    max_frames: int | None = None,
    image_swap: bool = False,
) -> dict[str, Any]:
    """:func:`evaluate_policy_on_dataset` of a saved policy (its own pipelines, on the CPU) on a local dataset."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_salt.data.video import video_backend
    from lerobot_salt.policies.salt_minivla.modeling_salt_minivla import SaltMinivlaPolicy
    from lerobot_salt.policies.salt_minivla.processor_salt_minivla import load_salt_minivla_processors

    policy = SaltMinivlaPolicy.from_pretrained(checkpoint)
    pre, post = load_salt_minivla_processors(checkpoint, device="cpu")
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    dataset = LeRobotDataset(
        repo_id,
        root=root,
        delta_timestamps=resolve_delta_timestamps(policy.config, meta),
        video_backend=video_backend(),
    )
    return evaluate_policy_on_dataset(
        policy,
        pre,
        post,
        dataset,
        episodes,
        batch_size=batch_size,
        max_frames=max_frames,
        image_swap=image_swap,
    )


def _frames_of(dataset: Any, episodes: Sequence[int]) -> list[int]:
    """Dataset indices of every frame of ``episodes``."""
    if getattr(dataset, "episodes", None) is not None:
        raise ValueError(
            "pass the full LeRobotDataset (episodes=None): frames are addressed by dataset index"
        )
    meta = dataset.meta.episodes
    row_of = {int(e): i for i, e in enumerate(meta["episode_index"])}
    missing = sorted({int(e) for e in episodes} - set(row_of))
    if missing:
        raise ValueError(f"episodes {missing} are not in the dataset (it has {len(row_of)} episodes)")
    frames: list[int] = []
    for e in sorted({int(e) for e in episodes}):
        row = meta[row_of[e]]
        frames.extend(range(int(row["dataset_from_index"]), int(row["dataset_to_index"])))
    return frames
