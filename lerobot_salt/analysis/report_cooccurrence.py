"""Code-verb co-occurrence (report section 3): which verbs each code appears with, and a probe-free lookup.

For every residual group ``g`` of a tokenizer (the token positions of a ``codebook_per_position`` tokenizer,
VQ-VAE / SALT; one group of all ids for Bin and FAST, whose ids mean the same at every position), every chunk
of every episode contributes one count ``N[y, c]`` for its code ``c`` at ``g`` and its episode's verb ``y``.

- **Heatmap**: ``P(verb | code) = N[:, c] / N[:, c].sum()``, codes ordered by their dominant verb (then by the
  share of that verb, descending), so a selective group shows a block diagonal.
- **Selectivity**: the entropy ``H(verb | code = c)`` in bits of each used code's verb distribution; the
  group's figure is the usage-weighted mean, beside ``H(verb)`` of the chunks (a code that says nothing about
  the verb has the entropy of the chunk labels; a perfectly selective one has 0).
- **Majority-vote lookup** (no probe): on the training episodes of a fold every key (a group's code, or the
  tuple of the first ``k`` groups' codes, a "cumulative prefix") is mapped to its most frequent verb; a held-out
  episode is predicted by the majority of its chunks' votes (keys never seen in training do not vote; an episode
  with no vote gets the training set's most frequent verb; ties go to the verb more frequent in training, then
  the lower class index). Folds: 5-fold ``StratifiedKFold`` (seed 42), the probes' protocol.
- **McNemar**: the exact (binomial) McNemar test (``statsmodels``) on two lookups' per-episode held-out
  correctness on the same episodes.

Axis letters: E episodes, C chunks, L token positions, G groups, Y verb classes, V codes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from sklearn.model_selection import StratifiedKFold

from lerobot_salt.data.reading import Episode
from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.chunking import collate_episodes


# ------------------------------------------------------------------------------------------------ codes
def episode_codes(
    tokenizer: ActionTokenizer, episodes: Sequence[Episode], chunk_batch: int = 4096
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Encode every chunk of ``episodes`` (all chunks, the last edge-padded).

    Returns:
        ``(ids, mask, episode_of_chunk)``: int64 (C, L) ids, bool (C, L) real positions, int64 (C,) the position
        of each chunk's episode in ``episodes``.
    """
    batch = collate_episodes(list(episodes), tokenizer.stats, tokenizer.config.chunk_size)
    width = int(tokenizer.max_tokens_per_chunk)
    ids = np.zeros((batch.num_chunks, width), dtype=np.int64)
    mask = np.zeros((batch.num_chunks, width), dtype=bool)
    tokenizer.eval()
    with torch.no_grad():
        for lo in range(0, batch.num_chunks, chunk_batch):
            enc = tokenizer.encode(batch.chunks[lo : lo + chunk_batch])
            w = min(width, enc.ids.shape[1])
            ids[lo : lo + len(enc.ids), :w] = enc.ids[:, :w].cpu().numpy()
            mask[lo : lo + len(enc.ids), :w] = enc.mask[:, :w].cpu().numpy()
    return ids, mask, batch.episode_of_chunk.numpy()


def group_codes(
    tokenizer: ActionTokenizer, ids: np.ndarray, mask: np.ndarray, episode_of_chunk: np.ndarray
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The per-group code table of a tokenizer's chunks.

    A ``codebook_per_position`` tokenizer has one group per position (``g1``..``gG``) and one row per chunk;
    any other tokenizer has one group ``all``, one row per real token (its chunk's episode repeated).

    Returns:
        ``(names, codes, owner)``: group names, int64 (R, G) codes, int64 (R,) episode position per row.
    """
    if tokenizer.codebook_per_position:
        if not mask.all():
            raise ValueError(f"a {tokenizer.config.type!r} tokenizer produced padded positions")
        return [f"g{g + 1}" for g in range(ids.shape[1])], ids, episode_of_chunk
    owner = np.broadcast_to(episode_of_chunk[:, None], ids.shape)[mask]
    return ["all"], ids[mask][:, None], owner


def prefix_keys(codes: np.ndarray) -> np.ndarray:
    """Keys (R, G) of cumulative prefixes: column ``k`` numbers the distinct tuples ``codes[:, :k + 1]``."""
    keys = np.empty_like(codes)
    for k in range(codes.shape[1]):
        keys[:, k] = np.unique(codes[:, : k + 1], axis=0, return_inverse=True)[1].reshape(-1)
    return keys


# ------------------------------------------------------------------------------------------------ co-occurrence
def cooccurrence(codes: np.ndarray, verbs: np.ndarray, num_classes: int, vocab_size: int) -> np.ndarray:
    """Counts (Y, V): ``N[y, c]`` = rows whose code is ``c`` and whose verb is ``y`` (``codes``, ``verbs``: (R,))."""
    out = np.zeros((num_classes, vocab_size), dtype=np.int64)
    np.add.at(out, (verbs, codes), 1)
    return out


def order_by_dominant_verb(counts: np.ndarray) -> np.ndarray:
    """The used codes (columns with a count), sorted by dominant verb, then by its share (descending)."""
    used = np.flatnonzero(counts.sum(0) > 0)
    col = counts[:, used]
    dominant = col.argmax(0)
    share = col.max(0) / col.sum(0)
    return used[np.lexsort((-share, dominant))]


def code_entropy_bits(counts: np.ndarray) -> np.ndarray:
    """Entropy (bits) of each used code's verb distribution, in the order of ``np.flatnonzero(used)``."""
    col = counts[:, counts.sum(0) > 0].astype(float)
    p = col / col.sum(0, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, -p * np.log2(p), 0.0)
    return terms.sum(0)


def selectivity(counts: np.ndarray) -> dict[str, float]:
    """Usage-weighted mean of :func:`code_entropy_bits`, the chunks' verb entropy, and the used-code count."""
    usage = counts.sum(0)
    used = usage[usage > 0]
    h = code_entropy_bits(counts)
    py = counts.sum(1) / counts.sum()
    py = py[py > 0]
    return {
        "mean_code_entropy_bits": float((h * used).sum() / used.sum()),
        "verb_entropy_bits": float(-(py * np.log2(py)).sum()),
        "used_codes": int(len(used)),
    }


# ------------------------------------------------------------------------------------------------ lookup
def _scores(votes: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """Integer votes (..., Y) with ties broken by the training prior (counts < its total + 1), then lower index."""
    return votes * (int(prior.sum()) + 1) + prior


def fit_lookup(
    keys: np.ndarray, verbs: np.ndarray, num_classes: int, prior: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each distinct key's most frequent verb among the rows (``keys``, ``verbs``: (R,)); ties by ``prior``.

    Returns:
        ``(table_keys, table_verbs)``: the sorted distinct keys and the verb each maps to.
    """
    uniq, inv = np.unique(keys, return_inverse=True)
    counts = np.zeros((len(uniq), num_classes), dtype=np.int64)
    np.add.at(counts, (inv.reshape(-1), verbs), 1)
    return uniq, _scores(counts, prior).argmax(1)


def predict_lookup(
    table: tuple[np.ndarray, np.ndarray], keys: np.ndarray, owner: np.ndarray, episodes: np.ndarray,
    num_classes: int, prior: np.ndarray,
) -> tuple[np.ndarray, int]:  # fmt: skip
    """The majority vote of each of ``episodes`` over its rows' table verbs (rows: ``keys``, ``owner``).

    Returns:
        ``(predictions (len(episodes),), rows whose key is in the table)``.
    """
    table_keys, table_verbs = table
    pos = np.full(int(max(owner.max(initial=0), episodes.max(initial=0))) + 1, -1, dtype=np.int64)
    pos[episodes] = np.arange(len(episodes))
    votes = np.zeros((len(episodes), num_classes), dtype=np.int64)
    if len(table_keys) == 0 or len(keys) == 0:
        return _scores(votes, prior).argmax(1), 0
    idx = np.searchsorted(table_keys, keys).clip(max=len(table_keys) - 1)
    found = (pos[owner] >= 0) & (table_keys[idx] == keys)
    np.add.at(votes, (pos[owner[found]], table_verbs[idx[found]]), 1)
    return _scores(votes, prior).argmax(1), int(found.sum())


def lookup_cv(
    keys: np.ndarray,
    owner: np.ndarray,
    labels: np.ndarray,
    num_classes: int,
    num_folds: int = 5,
    seed: int = 42,
) -> dict[str, Any]:
    """Cross-validated majority-vote lookup: rows ``keys`` (R,) of episodes ``owner`` (R,), ``labels`` (E,).

    Returns:
        ``accuracy`` / ``accuracy_se`` (mean and standard error over folds), ``folds`` (per-fold accuracy),
        ``correct`` (E,) bool out-of-fold correctness per episode, ``coverage`` (fraction of held-out rows
        whose key was seen in training).
    """
    labels = np.asarray(labels, dtype=np.int64)
    skf = StratifiedKFold(n_splits=num_folds, shuffle=True, random_state=seed)
    correct = np.zeros(len(labels), dtype=bool)
    accs, seen, total = [], 0, 0
    row_verbs = labels[owner]
    for tr, te in skf.split(np.zeros(len(labels)), labels):
        prior = np.bincount(labels[tr], minlength=num_classes)
        in_tr = np.isin(owner, tr)
        table = fit_lookup(keys[in_tr], row_verbs[in_tr], num_classes, prior)
        in_te = np.isin(owner, te)
        pred, found = predict_lookup(table, keys[in_te], owner[in_te], te, num_classes, prior)
        correct[te] = pred == labels[te]
        accs.append(float(correct[te].mean()))
        seen += found
        total += int(in_te.sum())
    a = np.array(accs)
    return {
        "accuracy": float(a.mean()),
        "accuracy_se": float(a.std(ddof=1) / math.sqrt(len(a))),
        "folds": accs,
        "correct": correct,
        "coverage": seen / max(total, 1),
    }


def mcnemar_exact(correct_a: np.ndarray, correct_b: np.ndarray) -> dict[str, float]:
    """Exact McNemar test on paired per-episode correctness (``statsmodels``): the p-value and the table."""
    from statsmodels.stats.contingency_tables import mcnemar

    a, b = np.asarray(correct_a, dtype=bool), np.asarray(correct_b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"McNemar needs the same episodes: {a.shape} vs {b.shape}")
    table = [[int((a & b).sum()), int((a & ~b).sum())], [int((~a & b).sum()), int((~a & ~b).sum())]]
    res = mcnemar(table, exact=True)
    return {"p_value": float(res.pvalue), "a_only": table[0][1], "b_only": table[1][0], "table": table}


# ------------------------------------------------------------------------------------------------ one tokenizer
def analyse_tokenizer(
    tokenizer: ActionTokenizer, episodes: Sequence[Episode], labels: np.ndarray, classes: Sequence[str],
    num_folds: int = 5, seed: int = 42,
) -> dict[str, Any]:  # fmt: skip
    """Counts, selectivity and lookups of every group and cumulative prefix of one tokenizer.

    Returns a dict with ``groups`` (name, ``counts`` (Y, V) list, ``order``, selectivity, ``lookup``),
    ``prefixes`` (``k`` and ``lookup``), and ``best`` (the prefix with the highest mean held-out accuracy, with
    its per-episode ``correct``, for McNemar).
    """
    labels = np.asarray(labels, dtype=np.int64)
    ids, mask, ep_of = episode_codes(tokenizer, episodes)
    names, codes, owner = group_codes(tokenizer, ids, mask, ep_of)
    y = len(classes)
    groups = []
    for g, name in enumerate(names):
        counts = cooccurrence(codes[:, g], labels[owner], y, tokenizer.vocab_size)
        look = lookup_cv(codes[:, g], owner, labels, y, num_folds, seed)
        groups.append(
            {
                "name": name,
                "counts": counts,
                "order": order_by_dominant_verb(counts),
                **selectivity(counts),
                "lookup": look,
            }
        )
    keys = prefix_keys(codes)
    prefixes = [
        {"k": k + 1, "lookup": lookup_cv(keys[:, k], owner, labels, y, num_folds, seed)}
        for k in range(len(names))
    ]
    best = max(prefixes, key=lambda p: p["lookup"]["accuracy"])
    return {"groups": groups, "prefixes": prefixes, "best": best, "chunks": int(len(ids))}
