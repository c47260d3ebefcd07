"""Motion signatures (report section 4): interpretable trajectory features and each verb's one-vs-rest profile.

Each episode's raw actions (BridgeV2's 7-D layout: xyz deltas, roll/pitch/yaw deltas, a gripper with the raw
convention 0 closed ... 1 open) become :data:`FEATURES`, 28 features in 8 families that depend on the motion
only (not on where in the scene it happens). This is this project's set, in the spirit of the SALT paper's
appendix (~63 features in eight families), not a copy of it.

Per (verb, feature): Cohen's d of the verb's episodes against all others,
``d = (mean_in - mean_out) / s_pooled`` with ``s_pooled = sqrt(((n_in - 1) s_in^2 + (n_out - 1) s_out^2) /
(n_in + n_out - 2))`` (sample variances); undefined (NaN) when both groups are constant. A verb's profile is
its 3 features of largest |d|.

Axis letters: E episodes, T steps, F features, Y verbs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# (family, feature) in the order of the feature vector.
FEATURES: tuple[tuple[str, str], ...] = (
    ("displacement", "net_dx"), ("displacement", "net_dy"), ("displacement", "net_dz"),
    ("displacement", "net_distance"),
    ("path", "path_length"), ("path", "straightness"),
    ("speed", "mean_speed"), ("speed", "peak_speed"), ("speed", "peak_time"), ("speed", "speed_cv"),
    ("height", "max_height"), ("height", "min_height"), ("height", "height_range"),
    ("rotation", "net_roll"), ("rotation", "net_pitch"), ("rotation", "net_yaw"), ("rotation", "rotation_path"),
    ("gripper", "closed_fraction"), ("gripper", "transitions"), ("gripper", "first_close_time"),
    ("gripper", "ends_open"),
    ("direction", "heading_cos"), ("direction", "heading_sin"), ("direction", "vertical_share"),
    ("timing", "duration"), ("timing", "pause_fraction"), ("timing", "mean_abs_jerk"),
    ("timing", "active_time_center"),
)  # fmt: skip
FEATURE_NAMES = tuple(name for _, name in FEATURES)
EPS = 1e-9


def motion_features(actions: np.ndarray, gripper_dim: int = 6) -> np.ndarray:
    """The :data:`FEATURES` vector (F,) of one episode's raw actions (T, 7); ``actions[:, :3]`` xyz deltas."""
    a = np.asarray(actions, dtype=np.float64)
    t = len(a)
    xyz, rot, grip = a[:, :3], a[:, 3:6], a[:, gripper_dim]
    net = xyz.sum(0)
    net_dist = float(np.linalg.norm(net))
    speed = np.linalg.norm(xyz, axis=1)  # (T,)
    path = float(speed.sum())
    height = np.concatenate([[0.0], np.cumsum(xyz[:, 2])])
    closed = grip < 0.5
    closes = np.flatnonzero(closed)
    horizontal = float(np.hypot(net[0], net[1]))
    peak = int(speed.argmax())
    active = speed > 0.1 * speed.max() if speed.max() > 0 else np.zeros(t, dtype=bool)
    steps = np.arange(t) / max(t - 1, 1)
    jerk = np.diff(xyz, n=2, axis=0)
    return np.array([
        net[0], net[1], net[2], net_dist,
        path, net_dist / (path + EPS),
        speed.mean(), speed.max(), peak / max(t - 1, 1), speed.std() / (speed.mean() + EPS),
        height.max(), height.min(), height.max() - height.min(),
        rot[:, 0].sum(), rot[:, 1].sum(), rot[:, 2].sum(), np.linalg.norm(rot, axis=1).sum(),
        closed.mean(), np.count_nonzero(np.diff(closed.astype(int))), closes[0] / max(t - 1, 1) if len(closes) else 1.0,
        float(not closed[-1]),
        net[0] / (horizontal + EPS), net[1] / (horizontal + EPS), abs(net[2]) / (net_dist + EPS),
        float(t), 1.0 - active.mean(), np.abs(jerk).sum(1).mean() if len(jerk) else 0.0,
        float((steps * speed).sum() / (speed.sum() + EPS)),
    ], dtype=np.float64)  # fmt: skip


def feature_matrix(episodes: Sequence[np.ndarray], gripper_dim: int = 6) -> np.ndarray:
    """(E, F) features of each episode's raw actions."""
    return np.stack([motion_features(a, gripper_dim) for a in episodes])


def cohens_d_one_vs_rest(features: np.ndarray, labels: np.ndarray, num_classes: int) -> np.ndarray:
    """(Y, F) Cohen's d of each class against all other episodes, per feature (module docstring)."""
    labels = np.asarray(labels)
    out = np.full((num_classes, features.shape[1]), np.nan)
    for c in range(num_classes):
        a, b = features[labels == c], features[labels != c]
        if len(a) < 2 or len(b) < 2:
            continue
        pooled = np.sqrt(
            ((len(a) - 1) * a.var(0, ddof=1) + (len(b) - 1) * b.var(0, ddof=1)) / (len(a) + len(b) - 2)
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            d = (a.mean(0) - b.mean(0)) / pooled
        out[c] = np.where(pooled > 0, d, np.nan)
    return out


def top_features(d: np.ndarray, k: int = 3) -> list[list[int]]:
    """Per class, the indices of its ``k`` features of largest |d| (NaN never chosen), largest first."""
    out = []
    for row in d:
        score = np.where(np.isnan(row), -np.inf, np.abs(row))
        order = np.argsort(-score, kind="stable")
        out.append([int(i) for i in order[:k] if np.isfinite(score[i])])
    return out


def episode_reconstructions(tokenizer, episodes) -> list[np.ndarray]:
    """Each episode's raw actions after encode -> decode -> unnormalize (real steps only, in order)."""
    import torch

    from lerobot_salt.tokenizers.chunking import collate_episodes

    batch = collate_episodes(list(episodes), tokenizer.stats, tokenizer.config.chunk_size)
    tokenizer.eval()
    with torch.no_grad():
        rec = []
        for lo in range(0, batch.num_chunks, 4096):
            enc = tokenizer.encode(batch.chunks[lo : lo + 4096])
            rec.append(tokenizer.unnormalize(tokenizer.decode(enc.ids, enc.mask).actions))
    raw = torch.cat(rec).numpy()  # (C, T, D)
    mask = batch.step_mask.numpy()
    owner = batch.episode_of_chunk.numpy()
    return [raw[owner == e][mask[owner == e]] for e in range(len(episodes))]
