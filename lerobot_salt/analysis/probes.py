"""The verb probe (SALT paper, Sec. 4.2): how much of an episode's verb can be read from its action tokens.

A Transformer classifier reads the token-id sequence of each episode (every chunk's ids, in time order)
and predicts the episode's verb class. It is trained with plain cross-entropy on the natural class
distribution, under 5-fold ``StratifiedKFold`` (seed 42) over episodes; inside each training fold a stratified
10% is held out for early stopping on its cross-entropy. Reported, as mean and standard error over folds:

- accuracy, per-class accuracy (the mean of per-class recalls, "balanced accuracy"), macro-F1;
- the mutual-information estimate ``I(Y; tokens) >= H(Y) - CE`` in bits, with ``H(Y)`` the plug-in entropy of
  the labels of all probed episodes and ``CE`` the probe's held-out cross-entropy in bits (a variational lower
  bound: a better probe only raises it).

The "continuous" reference reads the raw normalized actions instead (one input vector per step), the upper
reference a tokenizer can approach. Inputs per episode (N chunks, L ids per chunk)::

    ids (N, L) --flatten real tokens--> (S,) + slot in chunk (S,) + position (S,)
        --embed + slot emb + pos emb--> (S, d) --Transformer encoder--> pooled (d) --head--> logits (classes)

Two presets (:data:`PRESETS`, ``ProbeConfig(preset=...)`` / ``--probe.preset=``), every field overridable:

- ``paper``: the SALT paper's probe (appendix): encoder of 4 layers, d_model 128, 8 heads, feed-forward
  4 x d_model, dropout 0.1 (PyTorch's post-norm ReLU ``TransformerEncoderLayer``), a learned CLS token
  prepended to the sequence and read by LayerNorm -> ReLU -> Dropout -> Linear; AdamW at lr 1e-4 under
  ``OneCycleLR`` (stepped per batch over ``max_epochs`` x batches per epoch), batch 32, gradient-norm
  clipping at 1, <= 100 epochs, patience 15; length-aware batching. ``lerobot-salt-probe``'s default.
- ``fast``: this project's earlier, much smaller probe (width 32, 2 pre-norm GELU layers, 2 heads, FF
  2 x d_model, masked mean -> LayerNorm -> Linear; constant lr 3e-3, batch 64, no clipping, <= 40 epochs,
  patience 6), ~30x cheaper. The Python default (``ProbeConfig()``), and what the report, the demo and
  ``benchmarks/salt_vs_vqvae.py`` use. It pads every batch to the dataset's longest episode by default
  (``length_bucketing=False``), so its results stay bit-identical to the probe before presets existed (the
  README's figures); ``--probe.length_bucketing=true`` gives the same gradient up to rounding and other dropout
  draws at less cost on long sequences (Bin); ``benchmarks/bench_probe.py`` measures both batchings
  (docs/report.md, "Cost").

Length-aware batching (``length_bucketing``; on in ``paper``, opt-in in ``fast``). Training batches are drawn exactly as without
it (one seeded shuffle per epoch, cut into ``batch_size`` rows), but each batch is computed as a few
*micro-batches* of rows of similar length, each trimmed to its own longest sequence, whose losses (weighted by
their share of the batch) are summed before the one clipped optimizer step: the gradient of the padded batch,
with no attention paid on padding (its cost grows with the square of the padded length; Bin's 56 tokens per
chunk make the longest sequences). The split (:func:`micro_batches`) minimises a cost model of the rows'
lengths. Evaluation batches are sorted by length and trimmed. The masked positions never reach a real one and
the probe has no batch-wide layer, so the outputs, the gradient and the steps are the padded batching's up to
float rounding; only the dropout masks are drawn differently (another draw of the same randomness).
Batches sorted by length across the epoch (buckets) were tried first and rejected: an episode's length tells
its verb, so length-sorted batches are nearly single-verb, and on 400 synthetic episodes the continuous probe
lost 9 macro-F1 points (3 fold SEs) against padded batches (docs/report.md, "Cost").

``attention_dropout`` (default: ``dropout``, as PyTorch's layer) is the dropout on the attention weights alone.
Training with it at 0 lets PyTorch run its fused attention kernel, which never builds the S x S weight matrix
(with dropout on those weights it must): about 3x cheaper per step on Bin-length sequences. That is a change of
the probe model, not of the batching; no preset sets it.

Axis letters: E episodes, S sequence positions, F input features (continuous mode), Y classes.
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from sklearn.metrics import confusion_matrix, f1_score
from sklearn.model_selection import StratifiedKFold, train_test_split
from torch import nn
from tqdm import tqdm

from lerobot_salt.data.reading import Episode
from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.chunking import chunk_episode, evenly_spaced
from lerobot_salt.tokenizers.normalization import ActionStats, normalize_actions

logger = logging.getLogger(__name__)


PRESET_NAMES = ("fast", "paper")
# The architecture and optimisation fields each preset sets (a field given explicitly wins over its preset).
PRESETS: dict[str, dict[str, Any]] = {
    "fast": {
        "d_model": 32, "num_layers": 2, "num_heads": 2, "ff_mult": 2, "dropout": 0.1, "activation": "gelu",
        "norm_first": True, "pooling": "mean", "head": "norm_linear", "lr": 3e-3, "weight_decay": 0.01,
        "batch_size": 64, "max_epochs": 40, "patience": 6, "schedule": "constant", "grad_clip": 0.0,
        "length_bucketing": False,
    },
    "paper": {
        "d_model": 128, "num_layers": 4, "num_heads": 8, "ff_mult": 4, "dropout": 0.1, "activation": "relu",
        "norm_first": False, "pooling": "cls", "head": "norm_relu_dropout_linear", "lr": 1e-4,
        "weight_decay": 0.01, "batch_size": 32, "max_epochs": 100, "patience": 15, "schedule": "onecycle",
        "grad_clip": 1.0, "length_bucketing": True,
    },
}  # fmt: skip
# Length-aware batching's cost model of a micro-batch of n rows padded to S positions: n * S * (S + MICRO_LINEAR)
# (attention ~ S^2, the rest ~ S; fitted to fast-preset step times at S = 56..448) + MICRO_OVERHEAD per micro-batch.
MICRO_LINEAR = 64
MICRO_OVERHEAD = 32 * 32 * (32 + MICRO_LINEAR)


@dataclass
class ProbeConfig:
    """Probe model and protocol: a preset (``fast`` / ``paper``), any field of which can be overridden.

    Fields left ``None`` take the preset's value (:data:`PRESETS`) in ``__post_init__``.
    """

    # fast: this project's small probe (the Python default; demo, benchmark); paper: the SALT paper's probe.
    preset: str = "fast"
    # Transformer width, depth, heads, feed-forward width (ff_mult x d_model), dropout.
    d_model: int | None = None
    num_layers: int | None = None
    num_heads: int | None = None
    ff_mult: int | None = None
    dropout: float | None = None
    # Dropout on the attention weights alone (None: = dropout, PyTorch's layer; 0: the fused kernel, module
    # docstring). No preset sets it.
    attention_dropout: float | None = None
    # Encoder layer: activation (gelu / relu) and pre-norm (true) or post-norm (false, PyTorch's default).
    activation: str | None = None
    norm_first: bool | None = None
    # Sequence read-out: mean (masked mean over real positions) or cls (a learned token prepended).
    pooling: str | None = None
    # Classifier on the pooled vector: norm_linear (LayerNorm -> Linear) or norm_relu_dropout_linear.
    head: str | None = None
    # Episodes longer than this many chunks keep this many, evenly spaced (first and last kept).
    max_chunks: int = 32
    # Optimisation: AdamW, plain cross-entropy (no class weights: the natural class distribution).
    lr: float | None = None
    weight_decay: float | None = None
    batch_size: int | None = None
    max_epochs: int | None = None
    # Stop when the early-stopping cross-entropy has not improved for this many epochs.
    patience: int | None = None
    # Learning-rate schedule: constant, or onecycle (OneCycleLR, max_lr = lr, over max_epochs, per batch).
    schedule: str | None = None
    # Gradient-norm clipping (0: none).
    grad_clip: float | None = None
    # Length-aware batching (module docstring): batches of similar lengths, each trimmed to its longest
    # (false: shuffled batches padded to the longest episode, the earlier fast probe's batching).
    length_bucketing: bool | None = None
    # Cross-validation: StratifiedKFold folds and seed (the paper: 5, 42).
    num_folds: int = 5
    seed: int = 42
    # Fraction of each training fold held out for early stopping.
    early_stopping_fraction: float = 0.1

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"--probe.preset must be one of {PRESET_NAMES}, got {self.preset!r}")
        for name, value in PRESETS[self.preset].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        if self.attention_dropout is None:
            self.attention_dropout = self.dropout
        if not 0.0 <= self.attention_dropout < 1.0:
            raise ValueError(f"--probe.attention_dropout must be in [0, 1), got {self.attention_dropout}")
        if self.num_folds < 2:
            raise ValueError(f"num_folds must be >= 2, got {self.num_folds}")
        if not 0.0 < self.early_stopping_fraction < 0.5:
            raise ValueError(
                f"early_stopping_fraction must be in (0, 0.5), got {self.early_stopping_fraction}"
            )
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model {self.d_model} must be divisible by num_heads {self.num_heads}")
        choices = {
            "activation": ("gelu", "relu"),
            "pooling": ("mean", "cls"),
            "head": ("norm_linear", "norm_relu_dropout_linear"),
            "schedule": ("constant", "onecycle"),
        }
        for name, valid in choices.items():
            if getattr(self, name) not in valid:
                raise ValueError(f"--probe.{name} must be one of {valid}, got {getattr(self, name)!r}")
        if self.grad_clip < 0:
            raise ValueError(f"--probe.grad_clip must be >= 0 (0: no clipping), got {self.grad_clip}")


class ProbeInputs(NamedTuple):
    """Padded per-episode sequences; exactly one of ``ids`` / ``features`` is set."""

    ids: torch.Tensor | None  # (E, S) int64 token ids (token mode)
    features: torch.Tensor | None  # (E, S, F) float32 (continuous mode)
    slot: torch.Tensor  # (E, S) int64 position of the token inside its chunk (0 in continuous mode)
    mask: torch.Tensor  # (E, S) bool, True on real positions


@dataclass
class ProbeResult:
    """Cross-validated probe scores (fractions in [0, 1]; information in bits)."""

    mode: str
    classes: list[str]
    n_episodes: int
    accuracy: float
    accuracy_se: float
    per_class_accuracy: float
    per_class_accuracy_se: float
    macro_f1: float
    macro_f1_se: float
    mutual_information_bits: float
    mutual_information_bits_se: float
    cross_entropy_bits: float
    label_entropy_bits: float
    recall_per_class: dict[str, float]
    confusion: list[list[int]]
    folds: list[dict[str, float]] = field(default_factory=list)
    # The probe preset and every resolved setting (ProbeConfig as a dict).
    preset: str = ""
    probe_config: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON form."""
        return asdict(self)


# ------------------------------------------------------------------------------------------------ inputs
def _spaced(n: int, cap: int) -> np.ndarray:
    """Indices of ``min(n, cap)`` evenly spaced items of ``n`` (all when n <= cap; SALT's prefix rule)."""
    return evenly_spaced(torch.tensor([n]), cap)[0, : min(n, cap)].numpy()


def token_inputs(
    tokenizer: ActionTokenizer, episodes: Sequence[Episode], max_chunks: int = 32, chunk_batch: int = 4096
) -> ProbeInputs:
    """Encode every episode's chunks with ``tokenizer`` and lay out the ids as probe sequences.

    Each episode's actions are normalized with the tokenizer's own statistics, chunked (last-chunk rule of
    :mod:`lerobot_salt.tokenizers.chunking`), encoded in large batches, and the real tokens flattened in
    time order.
    """
    t = tokenizer.config.chunk_size
    chunks, owner = [], []
    for e, ep in enumerate(episodes):
        c, _ = chunk_episode(ep.actions, t)
        c = c[_spaced(len(c), max_chunks)]
        chunks.append(c)
        owner.append(np.full(len(c), e))
    raw = torch.from_numpy(np.concatenate(chunks))  # (C, T, D)
    owner_t = torch.from_numpy(np.concatenate(owner))  # (C,)
    tokenizer.eval()
    ids_list, mask_list = [], []
    with torch.no_grad():
        for lo in range(0, raw.shape[0], chunk_batch):
            enc = tokenizer.encode(tokenizer.normalize(raw[lo : lo + chunk_batch]))
            width = int(tokenizer.max_tokens_per_chunk)
            ids = torch.zeros(enc.ids.shape[0], width, dtype=torch.long)
            msk = torch.zeros(enc.ids.shape[0], width, dtype=torch.bool)
            w = min(width, enc.ids.shape[1])
            ids[:, :w], msk[:, :w] = enc.ids[:, :w], enc.mask[:, :w]
            ids_list.append(ids)
            mask_list.append(msk)
    ids, msk = torch.cat(ids_list), torch.cat(mask_list)  # (C, L)
    slot = torch.arange(ids.shape[1]).expand_as(ids)
    seqs = []
    for e in range(len(episodes)):
        sel = owner_t == e
        m = msk[sel]
        seqs.append((ids[sel][m], slot[sel][m]))
    return _pad([s[0] for s in seqs], None, [s[1] for s in seqs])


def continuous_inputs(episodes: Sequence[Episode], stats: ActionStats, max_steps: int = 256) -> ProbeInputs:
    """Raw actions normalized with ``stats``, one input per step (evenly subsampled beyond ``max_steps``)."""
    feats = []
    for ep in episodes:
        a = normalize_actions(torch.from_numpy(np.asarray(ep.actions, dtype=np.float32)), stats).float()
        feats.append(a[_spaced(a.shape[0], max_steps)])
    return _pad(None, feats, [torch.zeros(f.shape[0], dtype=torch.long) for f in feats])


def _pad(ids: list | None, feats: list | None, slots: list) -> ProbeInputs:
    lengths = [len(s) for s in slots]
    if min(lengths) == 0:
        raise ValueError(f"episode {lengths.index(0)} has no tokens to probe")
    e, s = len(slots), max(lengths)
    mask = torch.zeros(e, s, dtype=torch.bool)
    slot = torch.zeros(e, s, dtype=torch.long)
    out_ids = torch.zeros(e, s, dtype=torch.long) if ids is not None else None
    out_f = torch.zeros(e, s, feats[0].shape[1]) if feats is not None else None
    for i, n in enumerate(lengths):
        mask[i, :n] = True
        slot[i, :n] = slots[i]
        if out_ids is not None:
            out_ids[i, :n] = ids[i]
        if out_f is not None:
            out_f[i, :n] = feats[i]
    return ProbeInputs(out_ids, out_f, slot, mask)


# ------------------------------------------------------------------------------------------------ model
class ProbeTransformer(nn.Module):
    """Embeddings (+ slot and position) -> Transformer encoder -> masked mean or CLS -> head -> class logits."""

    def __init__(
        self, num_classes: int, cfg: ProbeConfig, vocab_size: int = 0, in_features: int = 0, max_len: int = 512,
        num_slots: int = 1,
    ):  # fmt: skip
        super().__init__()
        d = cfg.d_model
        self.pooling, self.head_kind = cfg.pooling, cfg.head
        self.embed = nn.Embedding(vocab_size, d) if vocab_size else nn.Linear(in_features, d)
        self.slot = nn.Embedding(num_slots, d)
        self.pos = nn.Embedding(max_len, d)
        layer = nn.TransformerEncoderLayer(
            d, cfg.num_heads, cfg.ff_mult * d, cfg.dropout, batch_first=True, norm_first=cfg.norm_first,
            activation=cfg.activation,
        )  # fmt: skip
        self.encoder = nn.TransformerEncoder(layer, cfg.num_layers, enable_nested_tensor=False)
        attention_dropout = cfg.dropout if cfg.attention_dropout is None else cfg.attention_dropout
        for encoder_layer in self.encoder.layers:  # the layer's own dropout applies to its weights too
            encoder_layer.self_attn.dropout = attention_dropout
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, num_classes)
        if self.head_kind == "norm_relu_dropout_linear":
            self.head_dropout = nn.Dropout(cfg.dropout)
        if self.pooling == "cls":
            # Created last so that the fast preset's parameters draw the same random numbers as before.
            self.cls = nn.Parameter(torch.randn(1, 1, d) * 0.02)

    def forward(self, x: torch.Tensor, slot: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``x`` ids (E, S) or features (E, S, F), ``slot`` (E, S), ``mask`` (E, S) -> logits (E, Y)."""
        pos = torch.arange(x.shape[1], device=x.device)[None]  # (1, S)
        h = self.embed(x) + self.slot(slot) + self.pos(pos)  # (E, S, d)
        if self.pooling == "cls":
            h = torch.cat([self.cls.expand(h.shape[0], -1, -1), h], dim=1)  # (E, 1 + S, d)
            mask = torch.cat([mask.new_ones(mask.shape[0], 1), mask], dim=1)
        h = self.encoder(h, src_key_padding_mask=~mask)
        if self.pooling == "cls":
            pooled = h[:, 0]  # (E, d)
        else:
            m = mask.unsqueeze(-1).to(h.dtype)
            pooled = (h * m).sum(1) / m.sum(1).clamp_min(1.0)  # (E, d)
        z = self.norm(pooled)
        if self.head_kind == "norm_relu_dropout_linear":
            z = self.head_dropout(F.relu(z))
        return self.head(z)


# ------------------------------------------------------------------------------------------------ protocol
def label_entropy_bits(labels: np.ndarray) -> float:
    """Plug-in entropy H(Y) of integer labels, in bits."""
    p = np.bincount(labels) / len(labels)
    p = p[p > 0]
    return float(-(p * np.log2(p)).sum())


def mutual_information_bits(labels: np.ndarray, cross_entropy_bits: float) -> float:
    """The variational estimate ``H(Y) - CE`` (bits) of I(Y; inputs)."""
    return label_entropy_bits(labels) - cross_entropy_bits


def _select(inputs: ProbeInputs, idx: np.ndarray) -> ProbeInputs:
    i = torch.as_tensor(idx)
    return ProbeInputs(
        inputs.ids[i] if inputs.ids is not None else None,
        inputs.features[i] if inputs.features is not None else None,
        inputs.slot[i],
        inputs.mask[i],
    )


def _batch(
    inputs: ProbeInputs, idx: torch.Tensor, trim: bool
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rows ``idx`` as model inputs ``(x, slot, mask)``; ``trim`` cuts them to their longest real sequence."""
    x = inputs.ids if inputs.ids is not None else inputs.features
    xb, sb, mb = x[idx], inputs.slot[idx], inputs.mask[idx]
    if trim:
        s = int(mb.sum(1).max())  # real positions come first in every row (_pad)
        xb, sb, mb = xb[:, :s], sb[:, :s], mb[:, :s]
    return xb, sb, mb


def micro_batches(lengths: torch.Tensor) -> list[torch.Tensor]:
    """Split one batch (its rows' real ``lengths``) into micro-batches of similar lengths (module docstring).

    The rows sorted by length (stable) are cut into contiguous groups that minimise the summed cost
    ``n * S * (S + MICRO_LINEAR) + MICRO_OVERHEAD`` of each group (``n`` rows, ``S`` its longest row), by dynamic
    programming. Returns row indices into ``lengths``; every row appears exactly once.
    """
    order = torch.argsort(lengths, stable=True)
    ls = lengths[order].tolist()
    n = len(ls)
    best, cut = [0.0] + [math.inf] * n, [0] * (n + 1)
    for j in range(1, n + 1):
        s = ls[j - 1]  # the longest row of a group ending at j - 1
        per_row = s * (s + MICRO_LINEAR)
        for i in range(j):
            c = best[i] + (j - i) * per_row + MICRO_OVERHEAD
            if c < best[j]:
                best[j], cut[j] = c, i
    groups, j = [], n
    while j > 0:
        groups.append(order[cut[j] : j])
        j = cut[j]
    return groups[::-1]


def _logits(
    model: ProbeTransformer, inputs: ProbeInputs, batch_size: int = 512, length_aware: bool = False
) -> torch.Tensor:
    """Eval-mode logits of every row; ``length_aware`` batches rows sorted by length, each trimmed."""
    model.eval()
    x = inputs.ids if inputs.ids is not None else inputs.features
    out = []
    with torch.no_grad():
        if not length_aware:
            for lo in range(0, x.shape[0], batch_size):
                sl = slice(lo, lo + batch_size)
                out.append(model(x[sl], inputs.slot[sl], inputs.mask[sl]))
            return torch.cat(out)
        order = torch.argsort(inputs.mask.sum(1), stable=True)
        for idx in order.split(batch_size):
            out.append(model(*_batch(inputs, idx, trim=True)))
        logits = torch.empty(x.shape[0], out[0].shape[1], dtype=out[0].dtype)
        logits[order] = torch.cat(out)
        return logits


def make_optimizer(
    model: nn.Module, cfg: ProbeConfig, steps_per_epoch: int
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler | None]:
    """AdamW at ``cfg.lr``; for ``schedule=onecycle`` also a per-batch ``OneCycleLR``.

    OneCycleLR: max_lr ``cfg.lr`` and PyTorch's defaults otherwise (30% warm-up from lr/25, cosine annealing to
    lr/25e4, beta1 cycled 0.95 <-> 0.85) over ``max_epochs * steps_per_epoch`` steps (early stopping may end
    training before the schedule does).
    """
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.schedule == "constant":
        return opt, None
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.max_epochs * steps_per_epoch
    )
    return opt, sched


def train_step(
    model: ProbeTransformer,
    opt: torch.optim.Optimizer,
    sched: torch.optim.lr_scheduler.LRScheduler | None,
    batch: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    y: torch.Tensor,
    grad_clip: float,
) -> float:
    """One optimizer step on ``batch`` (``(x, slot, mask)``) with labels ``y``; returns the loss.

    The gradient norm is clipped to ``grad_clip`` when it is > 0; ``sched`` (if any) steps once.
    """
    return accumulated_step(model, opt, sched, [(batch, y)], grad_clip)


def accumulated_step(
    model: ProbeTransformer,
    opt: torch.optim.Optimizer,
    sched: torch.optim.lr_scheduler.LRScheduler | None,
    parts: Sequence[tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]],
    grad_clip: float,
) -> float:
    """One optimizer step on the batch made of ``parts`` (``((x, slot, mask), y)`` micro-batches).

    The loss is the batch's mean cross-entropy: each part's mean weighted by its share of the rows; its
    gradient is accumulated part by part, then clipped (``grad_clip`` > 0) and applied; ``sched`` steps once.
    """
    total = sum(len(y) for _, y in parts)
    opt.zero_grad(set_to_none=True)
    loss_sum = 0.0
    for batch, y in parts:
        loss = F.cross_entropy(model(*batch), y) * (len(y) / total)
        loss.backward()
        loss_sum += loss.item()
    if grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    opt.step()
    if sched is not None:
        sched.step()
    return loss_sum


def _fit_fold(
    inputs: ProbeInputs, y: np.ndarray, train_idx: np.ndarray, num_classes: int, cfg: ProbeConfig, seed: int,
    progress: bool | None = None, desc: str = "probe epochs",
) -> ProbeTransformer:  # fmt: skip
    """Train one probe on ``train_idx`` with early stopping on a stratified inner split.

    ``progress``: an epoch bar (tqdm, closed when done; None: only on a terminal).
    """
    present = np.unique(y[train_idx])
    n_stop = max(round(cfg.early_stopping_fraction * len(train_idx)), len(present))
    counts = np.bincount(y[train_idx])
    # Stratify when every class can appear on both sides; tiny folds fall back to a plain random split.
    strat = y[train_idx] if counts[present].min() >= 2 and n_stop <= len(train_idx) - len(present) else None
    fit_idx, stop_idx = train_test_split(train_idx, test_size=n_stop, random_state=seed, stratify=strat)
    torch.manual_seed(seed)
    vocab = int(inputs.ids.max()) + 1 if inputs.ids is not None else 0
    feats = inputs.features.shape[-1] if inputs.features is not None else 0
    model = ProbeTransformer(
        num_classes, cfg, vocab_size=vocab, in_features=feats, max_len=inputs.mask.shape[1],
        num_slots=int(inputs.slot.max()) + 1,
    )  # fmt: skip
    opt, sched = make_optimizer(model, cfg, steps_per_epoch=math.ceil(len(fit_idx) / cfg.batch_size))
    fit, stop = _select(inputs, fit_idx), _select(inputs, stop_idx)
    x_fit = fit.ids if fit.ids is not None else fit.features
    fit_lengths = fit.mask.sum(1)
    y_fit, y_stop = torch.as_tensor(y[fit_idx]), torch.as_tensor(y[stop_idx])
    gen = torch.Generator().manual_seed(seed)
    best, best_state, bad = math.inf, copy.deepcopy(model.state_dict()), 0
    epochs = tqdm(range(cfg.max_epochs), desc=desc, unit="epoch", leave=False, disable=_no_bar(progress))
    for _ in epochs:
        model.train()
        perm = torch.randperm(len(fit_idx), generator=gen)
        for lo in range(0, len(perm), cfg.batch_size):
            b = perm[lo : lo + cfg.batch_size]
            if cfg.length_bucketing:
                parts = [(_batch(fit, b[m], trim=True), y_fit[b[m]]) for m in micro_batches(fit_lengths[b])]
                accumulated_step(model, opt, sched, parts, cfg.grad_clip)
            else:
                train_step(model, opt, sched, (x_fit[b], fit.slot[b], fit.mask[b]), y_fit[b], cfg.grad_clip)
        ce = float(F.cross_entropy(_logits(model, stop, length_aware=cfg.length_bucketing), y_stop))
        epochs.set_postfix(stop_ce=f"{ce:.4f}", refresh=False)
        if ce < best - 1e-4:
            best, best_state, bad = ce, copy.deepcopy(model.state_dict()), 0
        else:
            bad += 1
            if bad >= cfg.patience:
                break
    epochs.close()
    model.load_state_dict(best_state)
    return model


def _no_bar(progress: bool | None) -> bool | None:
    """The ``disable`` argument of tqdm for ``progress``: None lets tqdm show the bar only on a terminal."""
    return None if progress is None else not progress


def run_probe(
    inputs: ProbeInputs,
    labels: Sequence[int],
    classes: Sequence[str],
    cfg: ProbeConfig | None = None,
    mode: str = "",
    progress: bool | None = None,
) -> ProbeResult:
    """Cross-validate the probe on ``inputs`` (one row per episode) against integer ``labels``.

    Args:
        inputs: from :func:`token_inputs` or :func:`continuous_inputs`.
        labels: class index per episode, into ``classes``.
        classes: class names.
        cfg: probe settings.
        mode: a name recorded in the result (``tokens``, ``continuous``, ...).
        progress: tqdm bars over the folds and each fold's epochs (None: only on a terminal, as tqdm's
            ``disable=None``; they change no number).
    """
    cfg = cfg or ProbeConfig()
    y = np.asarray(labels, dtype=np.int64)
    n_cls = len(classes)
    if y.min() < 0 or y.max() >= n_cls:
        raise ValueError(f"labels must be in [0, {n_cls}), got min {y.min()}, max {y.max()}")
    counts = np.bincount(y, minlength=n_cls)
    present = counts > 0
    if counts[present].min() < cfg.num_folds:
        thin = [classes[i] for i in np.flatnonzero(present & (counts < cfg.num_folds))]
        raise ValueError(
            f"classes {thin} have fewer than num_folds={cfg.num_folds} episodes; drop them or lower it"
        )
    skf = StratifiedKFold(n_splits=cfg.num_folds, shuffle=True, random_state=cfg.seed)
    folds, all_true, all_pred, ce_sum = [], [], [], 0.0
    labels_present = np.flatnonzero(present)
    bar = tqdm(
        skf.split(np.zeros(len(y)), y), total=cfg.num_folds, desc=f"probe {mode or ''}".strip(), unit="fold",
        disable=_no_bar(progress),
    )  # fmt: skip
    for k, (tr, te) in enumerate(bar):
        model = _fit_fold(inputs, y, tr, n_cls, cfg, seed=cfg.seed + k, progress=progress, desc=f"fold {k}")
        logits = _logits(model, _select(inputs, te), length_aware=cfg.length_bucketing)
        ce_bits = float(F.cross_entropy(logits, torch.as_tensor(y[te]))) / math.log(2)
        pred = logits.argmax(1).numpy()
        recalls = [float((pred[y[te] == c] == c).mean()) for c in labels_present if (y[te] == c).any()]
        folds.append(
            {
                "accuracy": float((pred == y[te]).mean()),
                "per_class_accuracy": float(np.mean(recalls)),
                "macro_f1": float(
                    f1_score(y[te], pred, labels=labels_present, average="macro", zero_division=0)
                ),
                "cross_entropy_bits": ce_bits,
                "mutual_information_bits": mutual_information_bits(y, ce_bits),
            }
        )
        ce_sum += ce_bits * len(te)
        all_true.append(y[te])
        all_pred.append(pred)
        bar.set_postfix(macro_f1=f"{folds[-1]['macro_f1']:.3f}")
    true, pred = np.concatenate(all_true), np.concatenate(all_pred)
    conf = confusion_matrix(true, pred, labels=np.arange(n_cls))
    recall = {classes[c]: float(conf[c, c] / conf[c].sum()) for c in range(n_cls) if conf[c].sum()}

    def mean_se(key: str) -> tuple[float, float]:
        v = np.array([f[key] for f in folds])
        return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v)))

    acc, pca, f1, mi = (
        mean_se(k) for k in ("accuracy", "per_class_accuracy", "macro_f1", "mutual_information_bits")
    )
    result = ProbeResult(
        mode=mode, classes=list(classes), n_episodes=len(y),
        accuracy=acc[0], accuracy_se=acc[1], per_class_accuracy=pca[0], per_class_accuracy_se=pca[1],
        macro_f1=f1[0], macro_f1_se=f1[1], mutual_information_bits=mi[0], mutual_information_bits_se=mi[1],
        cross_entropy_bits=ce_sum / len(y), label_entropy_bits=label_entropy_bits(y),
        recall_per_class=recall, confusion=conf.tolist(), folds=folds, preset=cfg.preset, probe_config=asdict(cfg),
    )  # fmt: skip
    logger.info(
        "probe %s (%s preset): accuracy %.3f±%.3f, per-class %.3f±%.3f, macro-F1 %.3f±%.3f, MI %.3f±%.3f bits",
        mode, cfg.preset, *acc, *pca, *f1, *mi,
    )  # fmt: skip
    return result


class FoldOutputs(NamedTuple):
    """Out-of-fold outputs of :func:`run_probe`'s fold models (:func:`cross_validated_outputs`)."""

    logits: torch.Tensor  # (E, Y) each episode's logits, from the fold model that held it out
    pooled: torch.Tensor  # (E, d) its frozen pooled vector (CLS output or masked mean), what the head reads
    fold: np.ndarray  # (E,) int64 the fold that held it out


def pooled_outputs(
    model: ProbeTransformer, inputs: ProbeInputs, batch_size: int = 512, length_aware: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eval-mode logits (E, Y) of every row, as :func:`_logits` gives them, and the pooled vectors (E, d).

    The pooled vector is the input of the head's LayerNorm: the encoder's output at the CLS token
    (``pooling=cls``) or the masked mean over real positions (``pooling=mean``).
    """
    captured: list[torch.Tensor] = []
    hook = model.norm.register_forward_pre_hook(lambda _m, args: captured.append(args[0].detach()))
    try:
        logits = _logits(model, inputs, batch_size, length_aware)
    finally:
        hook.remove()
    pooled = torch.cat(captured)
    if length_aware:  # _logits ran the rows sorted by length
        order = torch.argsort(inputs.mask.sum(1), stable=True)
        pooled = torch.empty_like(pooled).index_copy_(0, order, pooled)
    return logits, pooled


def cross_validated_outputs(
    inputs: ProbeInputs, labels: Sequence[int], num_classes: int, cfg: ProbeConfig | None = None
) -> FoldOutputs:
    """Train :func:`run_probe`'s fold models; every episode's held-out logits and frozen pooled (CLS) vector.

    The folds and each fold's seed are run_probe's, so these are the models it scores: the cross-entropy of
    ``logits[fold == k]`` is run_probe's fold-``k`` cross-entropy.
    """
    cfg = cfg or ProbeConfig()
    y = np.asarray(labels, dtype=np.int64)
    skf = StratifiedKFold(n_splits=cfg.num_folds, shuffle=True, random_state=cfg.seed)
    logits = pooled = None
    fold = np.full(len(y), -1, dtype=np.int64)
    for k, (tr, te) in enumerate(skf.split(np.zeros(len(y)), y)):
        model = _fit_fold(inputs, y, tr, num_classes, cfg, seed=cfg.seed + k)
        lg, pl = pooled_outputs(model, _select(inputs, te), length_aware=cfg.length_bucketing)
        if logits is None:
            logits, pooled = lg.new_zeros(len(y), lg.shape[1]), pl.new_zeros(len(y), pl.shape[1])
        logits[te], pooled[te], fold[te] = lg, pl, k
    return FoldOutputs(logits, pooled, fold)


# ------------------------------------------------------------------------------------------------ entry points
def load_labeled_episodes(
    repo_id: str,
    root: str,
    action_key: str = "action",
    split: str = "all",
    val_fraction: float = 0.1,
    split_seed: int = 42,
    min_class_count: int = 1,
) -> tuple[list[Episode], np.ndarray, list[str]]:
    """The episodes of a dataset that have a verb label (``meta/verb_labels.json``), with their labels.

    Args:
        repo_id: dataset repo id.
        root: dataset folder.
        action_key: the action feature.
        split: ``all`` labelled episodes, or only the ``heldout`` / ``train`` side of the by-episode split that
            ``lerobot-salt-train-tokenizer`` uses (same ``val_fraction`` and ``split_seed``), e.g. to probe
            episodes a tokenizer never saw.
        val_fraction: held-out fraction of that split.
        split_seed: its seed.
        min_class_count: classes with fewer episodes than this (in the probed set) are dropped (logged).

    Returns:
        ``(episodes, labels, classes)``: episodes in ascending index, class index per episode, class names.
    """
    from collections import Counter

    from lerobot_salt.data.reading import episode_instructions, load_episodes, split_episodes
    from lerobot_salt.data.verbs import VerbLabels

    if split not in ("all", "heldout", "train"):
        raise ValueError(f"split must be all, heldout or train; got {split!r}")
    verbs = VerbLabels.load(root)
    if not verbs.episodes:
        raise ValueError(f"{root}: meta/verb_labels.json labels no episode")
    chosen = sorted(verbs.episodes)
    if split != "all":
        train, val = split_episodes(sorted(episode_instructions(root)), val_fraction, split_seed)
        keep = set(val if split == "heldout" else train)
        chosen = [i for i in chosen if i in keep]
    counts = Counter(verbs.episodes[i] for i in chosen)
    thin = sorted(c for c, n in counts.items() if n < min_class_count)
    if thin:
        logger.warning("dropping classes with < %d episodes in the probed set: %s", min_class_count, thin)
        chosen = [i for i in chosen if verbs.episodes[i] not in thin]
    classes = [c for c in verbs.classes if counts.get(c, 0) >= min_class_count]
    episodes = load_episodes(repo_id, root, action_key, episodes=chosen)
    labels = np.array([classes.index(verbs.episodes[ep.index]) for ep in episodes], dtype=np.int64)
    return episodes, labels, classes


def probe_tokenizer(
    tokenizer: ActionTokenizer,
    episodes: Sequence[Episode],
    labels: Sequence[int],
    classes: Sequence[str],
    cfg: ProbeConfig | None = None,
) -> ProbeResult:
    """The token-id probe of ``tokenizer`` on ``episodes``."""
    cfg = cfg or ProbeConfig()
    return run_probe(token_inputs(tokenizer, episodes, cfg.max_chunks), labels, classes, cfg, mode="tokens")


def probe_continuous(
    episodes: Sequence[Episode],
    labels: Sequence[int],
    classes: Sequence[str],
    stats: ActionStats,
    cfg: ProbeConfig | None = None,
) -> ProbeResult:
    """The continuous reference: the same probe on the raw normalized actions."""
    cfg = cfg or ProbeConfig()
    t = 8
    inputs = continuous_inputs(episodes, stats, max_steps=cfg.max_chunks * t)
    return run_probe(inputs, labels, classes, cfg, mode="continuous")
