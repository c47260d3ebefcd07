"""The summary of any LeRobotDataset v3.0 with 7-D state/action and verb labels: numbers and plots.

:func:`summarize` (counts, lengths, per-verb :func:`motion_features`), :func:`plot_summary` (PNGs),
:func:`write_summary` (both, into a folder; :func:`update_summary` only when the dataset is newer) and
:func:`format_summary` (log lines). They read the dataset
through :mod:`lerobot_salt.data.reading` and its ``meta/verb_labels.json`` (ground truth or parsed labels,
:class:`lerobot_salt.data.verbs.VerbLabels`), so they work on the synthetic set, a converted BridgeV2 or a
collected SimplerEnv dataset alike. (Before, this lived in the synthetic writer, ``data/synthetic_io.py``;
``lerobot_salt.data.synthetic`` still re-exports these names.)
"""

from __future__ import annotations

import io
import json
import logging
import os
from collections import Counter
from pathlib import Path

import numpy as np
from PIL import Image

from lerobot_salt.atomic import atomic_save_figure, atomic_write_json
from lerobot_salt.data.reading import read_columns
from lerobot_salt.data.schema import ACTION_KEY, IMAGE_KEY, STATE_KEY
from lerobot_salt.data.synthetic_io import SYNTHETIC_FILE
from lerobot_salt.data.synthetic_motion import MOTION_ONLY_GROUPS, unit_vector
from lerobot_salt.data.verbs import VerbLabels

logger = logging.getLogger(__name__)

# EE heights below this count as "at the table" (contact phase) in motion_features.
LOW_Z = 0.06


def motion_features(state: np.ndarray, action: np.ndarray) -> dict[str, float]:
    """Motion statistics of one episode from its state (F, 7) and action (F, 7) alone.

    Returns:
        ``length`` frames; ``path_length`` EE path (m); ``max_height`` EE z (m); ``closed_fraction`` of steps
        with the gripper commanded closed; ``carry_height`` highest EE z while commanded closed (0 if never);
        ``release_height`` EE z where the command last opens after a closed phase (0 if never closed);
        ``low_speed`` mean xy speed (m/step) of moving steps near the table (z < ``LOW_Z``) and
        ``low_peak_ratio`` their peak / mean; ``lateral_reversals`` sign changes of the velocity across the
        net direction of those steps (oscillation); ``roll_range``, ``yaw_range`` (rad).
    """
    poses = np.concatenate([state[:, :6], state[-1:, :6] + action[-1:, :6]])  # (F+1, 6)
    z, closed = state[:, 2], action[:, 6] < 0.5
    velocity = action[:, :3]
    speed_xy = np.linalg.norm(velocity[:, :2], axis=1)
    low = (z < LOW_Z) & (speed_xy > 0.003)
    reversals, low_speed, peak = 0, 0.0, 0.0
    if low.any():
        low_speed, peak = float(speed_xy[low].mean()), float(speed_xy[low].max())
        u = unit_vector(velocity[low, :2].sum(axis=0))
        lateral = velocity[low, :2] @ np.array([-u[1], u[0]])
        signs = np.sign(lateral[np.abs(lateral) > 0.004])
        reversals = int((np.diff(signs) != 0).sum())
    opens = np.flatnonzero(closed[:-1] & ~closed[1:]) + 1
    return {
        "length": float(len(state)),
        "path_length": float(np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1).sum()),
        "max_height": float(z.max()),
        "closed_fraction": float(closed.mean()),
        "carry_height": float(z[closed].max()) if closed.any() else 0.0,
        "release_height": float(z[opens[-1]]) if len(opens) else 0.0,
        "low_speed": low_speed,
        "low_peak_ratio": peak / low_speed if low_speed else 0.0,
        "lateral_reversals": float(reversals),
        "roll_range": float(np.ptp(poses[:, 3])),
        "yaw_range": float(np.ptp(poses[:, 5])),
    }


def summarize(root: str | os.PathLike) -> dict:
    """Episodes, frames, length stats, verb counts and mean motion features per verb of a dataset at ``root``.

    Works on any LeRobotDataset v3.0 with 7-D state/action and ``meta/verb_labels.json`` (ground truth or
    parsed labels).
    """
    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    labels = VerbLabels.load(root)
    table = read_columns(root, [STATE_KEY, ACTION_KEY, "episode_index"])
    ep = table["episode_index"].to_numpy()
    order = np.argsort(ep, kind="stable")
    ep = ep[order]
    state = table[STATE_KEY].combine_chunks().flatten().to_numpy().reshape(-1, 7)[order]
    action = table[ACTION_KEY].combine_chunks().flatten().to_numpy().reshape(-1, 7)[order]
    bounds = np.flatnonzero(np.diff(ep)) + 1
    per_episode = {
        int(e[0]): motion_features(s, a)
        for e, s, a in zip(
            np.split(ep, bounds), np.split(state, bounds), np.split(action, bounds), strict=True
        )
    }
    lengths = np.array([f["length"] for f in per_episode.values()])
    counts = Counter(labels.episodes.values())
    motion = {}
    for verb in labels.classes:
        feats = [per_episode[i] for i, v in labels.episodes.items() if v == verb and i in per_episode]
        if feats:
            motion[verb] = {k: round(float(np.mean([f[k] for f in feats])), 4) for k in feats[0]}
    synthetic = root / SYNTHETIC_FILE
    return {
        "root": str(root),
        "episodes": int(info["total_episodes"]),
        "frames": int(info["total_frames"]),
        "tasks": int(info["total_tasks"]),
        "fps": int(info["fps"]),
        "image_shape": info["features"].get(IMAGE_KEY, {}).get("shape"),
        "length": {
            "min": int(lengths.min()),
            "max": int(lengths.max()),
            "mean": round(float(lengths.mean()), 2),
            "median": float(np.median(lengths)),
            "std": round(float(lengths.std()), 2),
        },  # fmt: skip
        "label_source": labels.source,
        "verb_counts": {v: counts[v] for v in sorted(counts, key=lambda v: (-counts[v], v))},
        "motion_by_verb": motion,
        "generator": json.loads(synthetic.read_text()) if synthetic.is_file() else None,
    }


def plot_summary(summary: dict, root: str | os.PathLike, out_dir: str | os.PathLike) -> list[Path]:
    """Write ``verb_distribution.png``, ``example_trajectories.png`` and ``example_frames.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root, out_dir = Path(root), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    labels = VerbLabels.load(root)
    group_of = {v: g for g, vs in MOTION_ONLY_GROUPS.items() for v in vs}
    colors = {"relocate": "tab:blue", "reorient": "tab:orange", "cloth": "tab:green"}
    paths = []

    verbs, counts = list(summary["verb_counts"]), list(summary["verb_counts"].values())
    fig, ax = plt.subplots(figsize=(9, 3.6), layout="constrained")
    ax.bar(verbs, counts, color=[colors.get(group_of.get(v), "tab:gray") for v in verbs])
    ax.set_ylabel("episodes")
    ax.set_title(
        f"{summary['episodes']} episodes, {summary['frames']} frames; colour = motion-only group (gray: none)"
    )
    ax.tick_params(axis="x", rotation=60)
    paths.append(atomic_save_figure(fig, out_dir / "verb_distribution.png", format="png", dpi=100))
    plt.close(fig)

    first = {}
    for i, v in sorted(labels.episodes.items()):
        first.setdefault(v, i)
    table = read_columns(root, [STATE_KEY, ACTION_KEY, "episode_index"], sorted(first.values()))
    ep_col = table["episode_index"].to_numpy()
    state_all = table[STATE_KEY].combine_chunks().flatten().to_numpy().reshape(-1, 7)
    action_all = table[ACTION_KEY].combine_chunks().flatten().to_numpy().reshape(-1, 7)
    fig, axes = plt.subplots(len(MOTION_ONLY_GROUPS), 3, figsize=(12, 8), squeeze=False, layout="constrained")
    for row, (group, group_verbs) in enumerate(MOTION_ONLY_GROUPS.items()):
        for verb in (v for v in group_verbs if v in first):
            sel = ep_col == first[verb]
            s, a = state_all[sel], action_all[sel]
            axes[row, 0].plot(s[:, 2], label=verb)
            axes[row, 1].plot(np.linalg.norm(a[:, :2], axis=1), label=verb)
            axes[row, 2].plot(s[:, 3] if group == "reorient" else s[:, 6], label=verb)
        axes[row, 0].set_ylabel(f"{group}\nEE z (m)")
        axes[row, 1].set_ylabel("xy speed (m/step)")
        axes[row, 2].set_ylabel("roll (rad)" if group == "reorient" else "gripper")
        if axes[row, 0].lines:
            axes[row, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("frame")
    fig.suptitle("One episode per verb of each motion-only group (same start/end distributions)")
    paths.append(atomic_save_figure(fig, out_dir / "example_trajectories.png", format="png", dpi=100))
    plt.close(fig)

    shown = [v for v in ("put", "place", "push", "slide", "flip", "turn", "fold", "sweep") if v in first][:6]
    if shown:  # one mosaic (rows: verbs; columns: first, 1/3, 2/3, last frame) on a single axes
        images = read_columns(root, [IMAGE_KEY, "episode_index"], [first[v] for v in shown])
        ep_col, frames = images["episode_index"].to_numpy(), images[IMAGE_KEY].to_pylist()
        rows = []
        for verb in shown:
            own = [im["bytes"] for im, e in zip(frames, ep_col, strict=True) if e == first[verb]]
            picks = np.linspace(0, len(own) - 1, 4).round().astype(int)
            tiles = [
                np.pad(
                    np.asarray(Image.open(io.BytesIO(own[k]))), ((1, 1), (1, 1), (0, 0)), constant_values=255
                )
                for k in picks
            ]
            rows.append(np.concatenate(tiles, axis=1))
        mosaic = np.concatenate(rows, axis=0)  # (rows * (H + 2), 4 * (W + 2), 3)
        tile = mosaic.shape[0] / len(shown)
        fig, ax = plt.subplots(figsize=(6, 1.5 * len(shown)), layout="constrained")
        ax.imshow(mosaic)
        ax.set_yticks([tile * (r + 0.5) for r in range(len(shown))], shown)
        ax.set_xticks([mosaic.shape[1] / 4 * (c + 0.5) for c in range(4)], ["first", "1/3", "2/3", "last"])
        ax.set_title("Camera frames of one episode per verb")
        paths.append(atomic_save_figure(fig, out_dir / "example_frames.png", format="png", dpi=100))
        plt.close(fig)
    return paths


def write_summary(root: str | os.PathLike, out_dir: str | os.PathLike, extra: dict | None = None) -> dict:
    """``summarize`` (+ ``extra`` entries) and ``plot_summary``: ``summary.json`` and PNGs in ``out_dir``."""
    summary = {**summarize(root), **(extra or {})}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary["plots"] = [str(p) for p in plot_summary(summary, root, out_dir)]
    atomic_write_json(out_dir / "summary.json", summary, indent=1)
    return summary


def format_summary(summary: dict) -> str:
    """A few log lines: counts, lengths, verbs, and the motion features that separate motion-only verbs."""
    n = summary["length"]
    lines = [
        f"{summary['episodes']} episodes, {summary['frames']} frames, {summary['tasks']} instructions, "
        f"fps {summary['fps']}, image {summary['image_shape']}",
        f"length min {n['min']} / median {n['median']} / mean {n['mean']} / max {n['max']}",
        "verbs ("
        + summary["label_source"]
        + "): "
        + ", ".join(f"{v} {c}" for v, c in summary["verb_counts"].items()),
        "verb          carry_z  release_z  low_speed  reversals  roll_rng  yaw_rng  length",
    ]
    for verb, m in summary["motion_by_verb"].items():
        lines.append(
            f"{verb:12s} {m['carry_height']:8.3f} {m['release_height']:10.3f} {m['low_speed']:10.4f} "
            f"{m['lateral_reversals']:10.1f} {m['roll_range']:9.2f} {m['yaw_range']:8.2f} {m['length']:7.1f}"
        )
    return "\n".join(lines)


def update_summary(root: str | os.PathLike, out_dir: str | os.PathLike) -> tuple[Path, bool]:
    """:func:`write_summary` unless ``out_dir/summary.json`` is newer than the dataset's ``meta/info.json``.

    The summary is logged (:func:`format_summary`) either way.

    Returns:
        ``(out_dir, skipped)``.
    """
    out_dir = Path(out_dir)
    path = out_dir / "summary.json"
    if path.is_file() and path.stat().st_mtime >= (Path(root) / "meta" / "info.json").stat().st_mtime:
        logger.info("%s exists, skipped\n%s", path, format_summary(json.loads(path.read_text())))
        return out_dir, True
    logger.info("Dataset summary\n%s", format_summary(write_summary(root, out_dir)))
    return out_dir, False
