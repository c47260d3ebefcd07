"""Motion signatures (report section 4): interpretable trajectory features and each verb's one-vs-rest profile.

Each episode's raw actions (BridgeV2's 7-D layout: xyz deltas, roll/pitch/yaw deltas, a gripper with the raw
convention 0 closed ... 1 open) become :data:`FEATURES`, 63 features in 8 families (displacement, path, speed,
height, rotation, gripper, direction, timing) that depend on the 7-D action sequence only (not on where in
the scene it happens, nor on the images). The count and the families follow the SALT paper's appendix (~63
features in eight families); the features themselves are this project's set, not a copy of the paper's. The
first 28 (the set before the extension) keep their names and values; docs/report.md lists all 63 with their
formulas and units.

Notation (one episode of T >= 1 steps, t = 0..T-1): ``x_t`` the xyz delta (m), ``s_t = |x_t|`` the step
length ("speed", m/step), ``r_t`` the roll/pitch/yaw delta (rad), ``g_t`` the gripper, closed where
``g_t < 0.5``; positions ``p_0 = 0, p_k = x_0 + ... + x_{k-1}`` (k = 0..T), height ``h_k = p_k,z``; a step is
active where ``s_t > 0.1 max s`` (none when nothing moves); times are fractions of the episode,
``t / max(T - 1, 1)``. Every feature is finite on every input of T >= 1 finite steps (a 1-step episode, a
constant gripper, no motion): where a ratio's denominator is 0 its value is the one documented.

Per (verb, feature): Cohen's d of the verb's episodes against all others,
``d = (mean_in - mean_out) / s_pooled`` with ``s_pooled = sqrt(((n_in - 1) s_in^2 + (n_out - 1) s_out^2) /
(n_in + n_out - 2))`` (sample variances); undefined (NaN) when both groups are constant. A verb's profile is
its 3 features of largest |d|.

Axis letters: E episodes, T steps, F features, Y verbs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# (family, feature) in the order of the feature vector: within each family the 28 features of the first set
# come first (in their old order), then the additions.
FEATURES: tuple[tuple[str, str], ...] = (
    ("displacement", "net_dx"), ("displacement", "net_dy"), ("displacement", "net_dz"),
    ("displacement", "net_distance"),
    ("displacement", "extent_x"), ("displacement", "extent_y"), ("displacement", "max_excursion"),
    ("displacement", "return_ratio"),
    ("path", "path_length"), ("path", "straightness"),
    ("path", "reversals_x"), ("path", "reversals_y"), ("path", "reversals_z"), ("path", "mean_turn_angle"),
    ("path", "linearity"), ("path", "out_of_plane"),
    ("speed", "mean_speed"), ("speed", "peak_speed"), ("speed", "peak_time"), ("speed", "speed_cv"),
    ("speed", "peak_to_mean"), ("speed", "speed_peaks"), ("speed", "mean_abs_accel"),
    ("speed", "time_to_half_peak"), ("speed", "end_speed_ratio"),
    ("height", "max_height"), ("height", "min_height"), ("height", "height_range"),
    ("height", "mean_height"), ("height", "top_time"), ("height", "descent_after_top"),
    ("height", "ascent_after_bottom"),
    ("rotation", "net_roll"), ("rotation", "net_pitch"), ("rotation", "net_yaw"), ("rotation", "rotation_path"),
    ("rotation", "path_roll"), ("rotation", "path_pitch"), ("rotation", "path_yaw"),
    ("rotation", "rotation_straightness"), ("rotation", "yaw_reversals"),
    ("gripper", "closed_fraction"), ("gripper", "transitions"), ("gripper", "first_close_time"),
    ("gripper", "ends_open"),
    ("gripper", "release_time"), ("gripper", "longest_grasp"), ("gripper", "closed_path_share"),
    ("gripper", "closed_dz"),
    ("direction", "heading_cos"), ("direction", "heading_sin"), ("direction", "vertical_share"),
    ("direction", "approach_dz"), ("direction", "departure_dz"), ("direction", "travel_share_y"),
    ("direction", "travel_share_z"),
    ("timing", "duration"), ("timing", "pause_fraction"), ("timing", "mean_abs_jerk"),
    ("timing", "active_time_center"),
    ("timing", "motion_onset"), ("timing", "motion_end"), ("timing", "pause_count"),
)  # fmt: skip
FEATURE_NAMES = tuple(name for _, name in FEATURES)
FAMILIES = tuple(dict.fromkeys(family for family, _ in FEATURES))
# The 28 features of the first set, in its order (their values are unchanged by the extension).
FIRST_FEATURE_NAMES: tuple[str, ...] = (
    "net_dx", "net_dy", "net_dz", "net_distance", "path_length", "straightness", "mean_speed", "peak_speed",
    "peak_time", "speed_cv", "max_height", "min_height", "height_range", "net_roll", "net_pitch", "net_yaw",
    "rotation_path", "closed_fraction", "transitions", "first_close_time", "ends_open", "heading_cos",
    "heading_sin", "vertical_share", "duration", "pause_fraction", "mean_abs_jerk", "active_time_center",
)  # fmt: skip
EPS = 1e-9


def _reversals(v: np.ndarray) -> np.ndarray:
    """(T, k) -> (k,) sign changes per column between its consecutive steps above 10% of its largest |step|."""
    mag = np.abs(v)
    sig = np.where(mag > 0.1 * mag.max(0), np.sign(v), 0.0)  # 0 for a small step (and an all-zero column)
    # the sign of the last significant step at or before t (0 before the first one), per column
    last = np.maximum.accumulate(np.where(sig != 0, np.arange(len(v))[:, None], 0), axis=0)
    held = np.take_along_axis(sig, last, axis=0)
    return ((sig[1:] != 0) & (held[:-1] != 0) & (sig[1:] != held[:-1])).sum(0).astype(np.float64)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and ends (exclusive) of the maximal runs of True in a 1-D boolean mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def motion_features(actions: np.ndarray, gripper_dim: int = 6) -> np.ndarray:
    """The :data:`FEATURES` vector (F,) of one episode's raw actions (T, 7); ``actions[:, :3]`` xyz deltas."""
    return feature_matrix([actions], gripper_dim)[0]


def _episode_features(a: np.ndarray, gripper_dim: int) -> tuple[dict[str, float], np.ndarray]:
    """One episode's features but ``linearity`` / ``out_of_plane``, and its positions' covariance (3, 3)."""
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
    rot_path = np.linalg.norm(rot, axis=1).sum()
    first = [
        net[0], net[1], net[2], net_dist,
        path, net_dist / (path + EPS),
        speed.mean(), speed.max(), peak / max(t - 1, 1), speed.std() / (speed.mean() + EPS),
        height.max(), height.min(), height.max() - height.min(),
        rot[:, 0].sum(), rot[:, 1].sum(), rot[:, 2].sum(), rot_path,
        closed.mean(), np.count_nonzero(np.diff(closed.astype(int))), closes[0] / max(t - 1, 1) if len(closes) else 1.0,
        float(not closed[-1]),
        net[0] / (horizontal + EPS), net[1] / (horizontal + EPS), abs(net[2]) / (net_dist + EPS),
        float(t), 1.0 - active.mean(), np.abs(jerk).sum(1).mean() if len(jerk) else 0.0,
        float((steps * speed).sum() / (speed.sum() + EPS)),
    ]  # fmt: skip
    f = dict(zip(FIRST_FEATURE_NAMES, first, strict=True))

    # displacement
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(xyz, axis=0)])  # (T + 1, 3)
    f["extent_x"], f["extent_y"] = (pos.max(0) - pos.min(0))[:2]
    excursion = float(np.linalg.norm(pos, axis=1).max())
    f["max_excursion"] = excursion
    f["return_ratio"] = 1.0 - net_dist / excursion if excursion > 0 else 0.0
    # path
    f["reversals_x"], f["reversals_y"], f["reversals_z"], yaw_rev = _reversals(
        np.column_stack([xyz, rot[:, 2]])
    )
    both = active[:-1] & active[1:]  # consecutive active steps
    if both.any():
        u = xyz / np.where(speed > 0, speed, 1.0)[:, None]
        cos = np.clip((u[:-1] * u[1:]).sum(1)[both], -1.0, 1.0)
        f["mean_turn_angle"] = float(np.arccos(cos).mean())
    else:
        f["mean_turn_angle"] = 0.0
    centred = pos - pos.mean(0)
    cov = centred.T @ centred / len(pos)  # the eigenvalues: feature_matrix, for all episodes at once
    f["linearity"] = f["out_of_plane"] = 0.0  # filled in by feature_matrix
    # speed
    top = float(speed.max())
    f["peak_to_mean"] = top / (speed.mean() + EPS)
    level = speed[np.concatenate([[True], speed[1:] != speed[:-1]])]  # a plateau as one value
    padded = np.concatenate([[0.0], level, [0.0]])
    f["speed_peaks"] = float(
        np.count_nonzero((level > padded[:-2]) & (level > padded[2:]) & (level >= 0.5 * top))
    )
    f["mean_abs_accel"] = float(np.abs(np.diff(speed)).mean()) if t > 1 else 0.0
    f["time_to_half_peak"] = int(np.argmax(speed >= 0.5 * top)) / max(t - 1, 1) if top > 0 else 1.0
    quarter = -(-t // 4)  # ceil(T / 4) steps
    f["end_speed_ratio"] = float(speed[-quarter:].mean() / (speed.mean() + EPS))
    # height
    f["mean_height"] = float(height.mean())
    f["top_time"] = int(height.argmax()) / t
    f["descent_after_top"] = float(height.max() - height[-1])
    f["ascent_after_bottom"] = float(height[-1] - height.min())
    # rotation
    f["path_roll"], f["path_pitch"], f["path_yaw"] = np.abs(rot).sum(0)
    f["rotation_straightness"] = float(np.linalg.norm(rot.sum(0)) / (rot_path + EPS))
    f["yaw_reversals"] = yaw_rev
    # gripper
    reopen = np.flatnonzero(~closed[closes[0] :]) + closes[0] if len(closes) else np.zeros(0, dtype=int)
    f["release_time"] = reopen[0] / max(t - 1, 1) if len(reopen) else 1.0
    starts, ends = _runs(closed)
    f["longest_grasp"] = float((ends - starts).max()) / t if len(starts) else 0.0
    f["closed_path_share"] = float(speed[closed].sum() / (path + EPS))
    f["closed_dz"] = float(xyz[closed, 2].sum())
    # direction
    head, tail = xyz[:quarter].sum(0), xyz[-quarter:].sum(0)
    f["approach_dz"] = float(head[2] / (np.linalg.norm(head) + EPS))
    f["departure_dz"] = float(tail[2] / (np.linalg.norm(tail) + EPS))
    travel = np.abs(xyz).sum(0)
    f["travel_share_y"], f["travel_share_z"] = travel[1:] / (travel.sum() + EPS)
    # timing
    on = np.flatnonzero(active)
    f["motion_onset"] = on[0] / max(t - 1, 1) if len(on) else 1.0
    f["motion_end"] = on[-1] / max(t - 1, 1) if len(on) else 0.0
    starts, ends = _runs(~active)
    f["pause_count"] = float(np.count_nonzero((starts > 0) & (ends < t)))
    return f, cov


def feature_matrix(
    episodes: Sequence[np.ndarray], gripper_dim: int = 6, episode_ids: Sequence[int] | None = None
) -> np.ndarray:
    """(E, F) features of each episode's raw actions; ``episode_ids`` name the episodes in an error."""
    ids = list(range(len(episodes))) if episode_ids is None else list(episode_ids)
    rows, covs = [], []
    for ep, actions in zip(ids, episodes, strict=True):
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 2 or len(a) == 0 or a.shape[1] <= max(gripper_dim, 5):
            raise ValueError(
                f"episode {ep}: motion features need actions of shape (T >= 1, 7), got {a.shape}"
            )
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"episode {ep}, frame {bad[0]}: action[{bad[1]}] is {a[tuple(bad)]}")
        f, cov = _episode_features(a, gripper_dim)
        rows.append([f[name] for name in FEATURE_NAMES])
        covs.append(cov)
    out = np.array(rows, dtype=np.float64).reshape(len(rows), len(FEATURE_NAMES))
    if rows:  # the positions' principal variances l3 <= l2 <= l1, one batched call
        lam = np.linalg.eigvalsh(np.stack(covs))
        spread = lam.sum(1)
        safe = np.where(spread > 0, spread, 1.0)
        out[:, FEATURE_NAMES.index("linearity")] = np.where(spread > 0, lam[:, 2] / safe, 0.0)
        out[:, FEATURE_NAMES.index("out_of_plane")] = np.where(
            spread > 0, np.maximum(lam[:, 0], 0.0) / safe, 0.0
        )
    return out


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
