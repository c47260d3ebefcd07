"""Fitting and training action tokenizers on a LeRobotDataset: the loop behind ``lerobot-salt-train-tokenizer``.

    dataset --load_episodes--> episodes --split_episodes (90/10, seed 42)--> train / held-out episodes
      train episodes --compute_action_stats--> stats (saved with the tokenizer)
      fitted (Bin, FAST):    tokenizer.fit(all train chunks, normalized (N, T, D))
      trained (VQ-VAE, SALT): config.make_objective(tokenizer, train episodes) -> TrainingObjective
                    loop over batches of EPISODES: collate_episodes -> objective(batch) -> (loss, metrics)
      held-out chunks --encode -> decode--> reconstruction L1 (normalized units), code usage, rate
      output_dir/tokenizer (save_pretrained), metrics.json, training_curves.png [, push_to_hub]

The objective is the family's: a *trained* family's config overrides
:meth:`~lerobot_salt.tokenizers.base.TokenizerConfig.make_objective`, which returns a
:class:`~lerobot_salt.tokenizers.base.TrainingObjective`, an ``nn.Module`` that holds the tokenizer as
``.tokenizer`` and implements ``loss(batch) -> (loss, metrics)``; a fitted family returns None and is fitted
with ``tokenizer.fit``. Only the objective's trainable parameters and its buffers are checkpointed (a frozen LM
inside SALT's objective is not). (``OBJECTIVES`` / ``register_objective`` are gone: the config is the one
registry; ``ReconstructionObjective`` moved to ``lerobot_salt.tokenizers.vqvae``.)

Checkpoints (written atomically: a ``.partial`` directory renamed into place, then ``last`` re-pointed)::

    output_dir/checkpoints/
    ├── 000500/
    │   ├── model.safetensors      # objective: trainable params + buffers (codebooks, EMA state, stats)
    │   ├── optimizer.safetensors  # optimizer state_dict: tensors + JSON metadata (no pickle)
    │   ├── rng_state.json         # python / numpy / torch (+ cuda) RNG states
    │   ├── training_state.json    # {"step": 500, "history": {...}}
    │   └── train_config.json      # the run's config
    └── last -> 000500             # moved only once a checkpoint is complete

Batches are a pure function of (seed, step): epoch ``e`` visits the train episodes in
``randperm(seed + e)`` order, so a resumed run sees exactly the batches the uninterrupted run would.

**Several processes** (``accelerate launch --multi_gpu --num_processes=W``, also on CPU with gloo, or several
machines): ``--batch_size`` is the global batch. Process ``r`` takes the ``r``-th contiguous slice of each
step's episodes, so the slices in rank order are the one-process batch; each loss is the process's share of
the global batch's mean, the EMA statistics are all-reduced and k-means / dead-code re-seeding read every
process's rows (:mod:`lerobot_salt.optim`, :mod:`lerobot_salt.tokenizers.rvq`). W processes therefore train
as one process with the whole batch would, up to float rounding (``tests/tokenizers/test_training_distributed.py``
checks codebooks and losses). The logged loss and loss terms are the global batch's; per-batch code
perplexity / usage and counts are the mean over processes of each process's values. Only the main process
evaluates and writes files (checkpoints atomically, as in a single process).
"""

from __future__ import annotations

import json
import logging
import os
import random
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import draccus
import numpy as np
import torch
from lerobot.configs.default import WandBConfig
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm import tqdm

from lerobot_salt.atomic import atomic_save_figure, atomic_write_json, chmod_like_umask, staged_directory
from lerobot_salt.data.reading import ActionDatasetConfig
from lerobot_salt.optim import warmup_cosine_lr
from lerobot_salt.tokenizers.base import (
    CONFIG_NAME,
    ActionTokenizer,
    TokenizerConfig,
    TrainingObjective,  # moved to base; importable from here for one release
)
from lerobot_salt.tokenizers.chunking import (
    Episode,
    EpisodeBatch,
    collate_episodes,
    load_episodes,
    split_episodes,
)
from lerobot_salt.tokenizers.normalization import compute_action_stats
from lerobot_salt.tokenizers.rvq import code_histogram_metrics
from lerobot_salt.tokenizers.tracking import TokenizerWandBLogger, check_wandb_config, make_logger

logger = logging.getLogger(__name__)

CHECKPOINTS_DIR = "checkpoints"
LAST_LINK = "last"
TOKENIZER_DIR = "tokenizer"
METRICS_FILE = "metrics.json"
CURVES_FILE = "training_curves.png"
TRAIN_CONFIG_FILE = "train_config.json"
OPTIMIZER_FILE = "optimizer.safetensors"
# Options that change the batches or the updates: a resume must keep them (besides --dataset and --tokenizer)
# to stay bit-exact. --steps may grow; the logging, eval, save and Hub options may change.
EXACT_RESUME_FIELDS = (
    "seed", "batch_size", "lr", "warmup_steps", "lr_decay_steps", "min_lr_ratio", "weight_decay", "grad_clip_norm",
)  # fmt: skip
RNG_FILE = "rng_state.json"
# The tokenizer family trained when --tokenizer.type is not given.
DEFAULT_TOKENIZER_TYPE = "vqvae"


def default_tokenizer_config() -> TokenizerConfig:
    """The default ``--tokenizer``: :data:`DEFAULT_TOKENIZER_TYPE` with its defaults."""
    return TokenizerConfig.get_choice_class(DEFAULT_TOKENIZER_TYPE)()


def trained_types() -> list[str]:
    """Registered tokenizer types that are trained by an objective (the rest are fitted)."""
    return sorted(n for n, c in TokenizerConfig.get_known_choices().items() if c.is_trained())


# ================================================================================================ configs
# The dataset reader's --dataset.* options (repo_id, root, action_key: same flags, same order), with a required
# repo_id (`field()`: a bare annotation would inherit ActionDatasetConfig's default), plus which episodes.
@dataclass
class TokenizerDatasetConfig(ActionDatasetConfig):
    """Which dataset and which of its episodes to train on."""

    # Dataset repo id (``user/name``; any name for a local dataset given by ``root``).
    repo_id: str = field()
    # Episode indices to use (None: all).
    episodes: list[int] | None = None
    # Fraction of episodes held out for reconstruction metrics (the paper: 0.1).
    val_fraction: float = 0.1
    # Seed of the by-episode held-out split (the paper: 42).
    split_seed: int = 42


@dataclass
class TrainTokenizerConfig:
    """Fit (Bin, FAST) or train (VQ-VAE, SALT) an action tokenizer and save it as an artifact."""

    dataset: TokenizerDatasetConfig
    # The tokenizer family and its hyper-parameters: --tokenizer.type=bin|fast|vqvae|salt.
    tokenizer: TokenizerConfig = field(default_factory=default_tokenizer_config)
    # Run directory: checkpoints/, tokenizer/, metrics.json, training_curves.png.
    output_dir: Path | None = None
    # Optimizer steps (trained tokenizers only).
    steps: int = 3000
    # Episodes per step, over all processes (every chunk of each episode is in the batch).
    batch_size: int = 32
    # Peak AdamW learning rate (3e-3 with warmup + cosine: tuned on the synthetic set; the measurements are in
    # docs/tokenizers.md, "Tuning").
    lr: float = 3e-3
    # Linear warmup steps from lr / warmup_steps to lr (0: none).
    warmup_steps: int = 100
    # Cosine decay from lr to lr * min_lr_ratio over this many steps, then constant (0: constant lr). A fixed
    # horizon, NOT --steps, so the lr is a pure function of the step and a resumed run with a larger --steps
    # continues exactly like the uninterrupted one.
    lr_decay_steps: int = 3000
    # Final lr as a fraction of lr.
    min_lr_ratio: float = 0.1
    # AdamW weight decay.
    weight_decay: float = 0.0
    # Clip the global gradient norm to this (0 disables).
    grad_clip_norm: float = 1.0
    # Seed of model initialisation, batch order, k-means and dead-code sampling.
    seed: int = 1000
    # Log training metrics every this many steps.
    log_freq: int = 100
    # Score the held-out episodes every this many steps (0: only at the end).
    eval_freq: int = 500
    # Checkpoint every this many steps (the last step is always checkpointed; 0: only the last).
    save_freq: int = 1000
    # Continue from output_dir/checkpoints/last. The dataset, the tokenizer config, --seed, --batch_size and
    # the optimizer / lr-schedule options must be the checkpoint's (refused otherwise, naming the field), so
    # that the resumed run is bit-exact; --steps may grow.
    resume: bool = False
    # Replace the fitted artifact (tokenizer/, metrics.json, training_curves.png) an earlier run left in
    # output_dir; without it such a directory is refused. Checkpoints are never replaced: continue them with
    # --resume=true, or use a new --output_dir.
    overwrite: bool = False
    # Warn when a group's held-out code perplexity falls below this (codebook collapse guard).
    collapse_perplexity: float = 4.0
    # Upload output_dir/tokenizer to the Hub as ``hub_repo_id`` when done, with metrics.json,
    # training_curves.png (when written) and the run's config as train_config.json, in one commit.
    push_to_hub: bool = False
    # Hub repo id of the upload target (required with push_to_hub), as in LeRobot's tokenizer trainer
    # (``--dataset.repo_id`` names the training data).
    hub_repo_id: str | None = None
    # Deprecated spelling of --hub_repo_id (still accepted, with a warning).
    repo_id: str | None = None
    # Create the Hub repo as private.
    private: bool = False
    # Branch to push to (created when missing; None: the default branch).
    hub_revision: str | None = None
    # Open a pull request instead of committing to the branch.
    hub_create_pr: bool = False
    # Commit message of the upload (default: "Upload <type> tokenizer").
    hub_commit_message: str | None = None
    # Torch CPU threads (null or 0: auto, lerobot_salt.threads.configure_threads; OMP_NUM_THREADS wins).
    num_threads: int | None = None
    # Weights & Biases logging as in lerobot-train (LeRobot's WandBConfig; off by default): --wandb.enable=true
    # --wandb.project=... --wandb.entity=... --wandb.mode=online|offline|disabled (unset: WANDB_MODE, else
    # online). See lerobot_salt.tokenizers.tracking.
    wandb: WandBConfig = field(default_factory=WandBConfig)

    def __post_init__(self) -> None:
        if self.output_dir is None:
            raise ValueError("--output_dir is required")
        check_wandb_config(self.wandb)
        self.output_dir = Path(self.output_dir)
        if self.repo_id is not None:
            if self.hub_repo_id is not None and self.hub_repo_id != self.repo_id:
                raise ValueError(
                    f"--repo_id={self.repo_id} and --hub_repo_id={self.hub_repo_id} disagree; pass only "
                    "--hub_repo_id (the upload target; --repo_id is its deprecated spelling)"
                )
            warnings.warn(
                "--repo_id is deprecated for the upload target: use --hub_repo_id (as LeRobot does; the "
                "dataset is --dataset.repo_id)",
                FutureWarning,
                stacklevel=2,
            )
            self.hub_repo_id = self.repo_id
        if self.push_to_hub and not self.hub_repo_id:
            raise ValueError(
                "--push_to_hub=true needs --hub_repo_id=<user/name> (the deprecated --repo_id works too)"
            )
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError(f"steps and batch_size must be >= 1, got {self.steps} and {self.batch_size}")
        if self.warmup_steps < 0 or self.lr_decay_steps < 0 or not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(
                f"need warmup_steps >= 0, lr_decay_steps >= 0 and min_lr_ratio in [0, 1]; got "
                f"{self.warmup_steps}, {self.lr_decay_steps} and {self.min_lr_ratio}"
            )
        if not 0.0 <= self.dataset.val_fraction < 1.0:
            raise ValueError(f"dataset.val_fraction must be in [0, 1), got {self.dataset.val_fraction}")


# ================================================================================================ metrics
@torch.no_grad()
def evaluate_reconstruction(tokenizer: ActionTokenizer, batch: EpisodeBatch, chunk_batch: int = 4096) -> dict:
    """Score a tokenizer's encode -> decode round trip on every chunk of ``batch``.

    Returns:
        ``l1`` (mean |decoded - target| over real steps and all dims, normalized units), ``valid_fraction``,
        ``tokens_per_chunk`` (mean real tokens), ``bits_per_timestep``, ``token_perplexity`` / ``token_usage``
        over all ids, and for residual-VQ tokenizers the per-group ``perplexity/g{i}`` and ``usage/g{i}``.
    """
    was_training = tokenizer.training
    tokenizer.eval()
    device = tokenizer.stats_q01.device
    err_sum, n_steps, n_valid, n_tokens = 0.0, 0.0, 0, 0.0
    all_ids, all_masks = [], []
    for lo in range(0, batch.num_chunks, chunk_batch):
        chunks = batch.chunks[lo : lo + chunk_batch].to(device)  # (b, T, D)
        mask = batch.step_mask[lo : lo + chunk_batch].to(device)  # (b, T)
        enc = tokenizer.encode(chunks)
        dec = tokenizer.decode(enc.ids, enc.mask)
        err_sum += float(((dec.actions - chunks).abs() * mask.unsqueeze(-1)).sum())
        n_steps += float(mask.sum()) * chunks.shape[-1]
        n_valid += int(dec.valid.sum())
        n_tokens += float(enc.mask.sum())
        all_ids.append(enc.ids.cpu())
        all_masks.append(enc.mask.cpu())
    tokenizer.train(was_training)
    out: dict[str, float] = {
        "l1": err_sum / max(n_steps, 1.0),
        "valid_fraction": n_valid / max(batch.num_chunks, 1),
        "tokens_per_chunk": n_tokens / max(batch.num_chunks, 1),
        "bits_per_timestep": float(tokenizer.bits_per_timestep),
    }
    ids = torch.cat([i[m] for i, m in zip(all_ids, all_masks, strict=True)])[:, None]  # (tokens, 1)
    perplexity, usage = code_histogram_metrics(ids, tokenizer.vocab_size)
    out["token_perplexity"], out["token_usage"] = float(perplexity[0]), float(usage[0])
    if tokenizer.codebook_per_position:  # one codebook per position: per-group code statistics
        perplexity, usage = code_histogram_metrics(torch.cat(all_ids), tokenizer.vocab_size)
        for g in range(perplexity.numel()):
            out[f"perplexity/g{g}"] = float(perplexity[g])
            out[f"usage/g{g}"] = float(usage[g])
    return out


def warn_on_collapse(metrics: dict[str, float], threshold: float, where: str) -> list[int]:
    """Log a warning for each group whose code perplexity is below ``threshold``; returns those groups."""
    low = [
        int(k.split("/g")[1]) for k, v in metrics.items() if k.startswith("perplexity/g") and v < threshold
    ]
    for g in low:
        logger.warning(
            "codebook collapse guard: group %d %s code perplexity %.2f < %.2f (usage %.3f); consider a lower "
            "decay, a positive threshold_dead_code or a smaller codebook",
            g, where, metrics[f"perplexity/g{g}"], threshold, metrics.get(f"usage/g{g}", float("nan")),
        )  # fmt: skip
    return low


def plot_curves(history: dict[str, list[dict]], path: Path) -> Path:
    """Training curves PNG: reconstruction L1 (train / held-out) and held-out per-group perplexity."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_l1, ax_ppl) = plt.subplots(1, 2, figsize=(11, 4))
    train, val = history.get("train", []), history.get("val", [])
    if train:
        ax_l1.plot(
            [r["step"] for r in train], [r.get("recon_l1", np.nan) for r in train], label="train (decoder)"
        )
    if val:
        ax_l1.plot(
            [r["step"] for r in val], [r["l1"] for r in val], "o-", label="held-out (encode -> decode)"
        )
        groups = sorted(
            {k for r in val for k in r if k.startswith("perplexity/g")}, key=lambda k: int(k[12:])
        )
        for k in groups:
            ax_ppl.plot([r["step"] for r in val], [r.get(k, np.nan) for r in val], label=k.split("/")[1])
    ax_l1.set(xlabel="step", ylabel="L1 (normalized units)", title="reconstruction")
    ax_ppl.set(xlabel="step", ylabel="perplexity", title="held-out code perplexity per group", yscale="log")
    for ax in (ax_l1, ax_ppl):
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        return atomic_save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


# ================================================================================================ checkpoints
def trainable_state_dict(module: nn.Module) -> dict[str, torch.Tensor]:
    """``state_dict`` without frozen parameters: trainable parameters and persistent buffers (CPU)."""
    frozen = {n for n, p in module.named_parameters() if not p.requires_grad}
    return {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items() if k not in frozen}


def load_trainable_state_dict(module: nn.Module, state: dict[str, torch.Tensor], source: Path) -> None:
    """Inverse of :func:`trainable_state_dict`; every trainable parameter and buffer must be restored."""
    frozen = {n for n, p in module.named_parameters() if not p.requires_grad}
    missing, unexpected = module.load_state_dict(state, strict=False)
    missing = [k for k in missing if k not in frozen]
    if missing or unexpected:
        raise ValueError(
            f"{source}: checkpoint does not match the model: missing {missing}, unexpected {unexpected}"
        )


# Optimizer and RNG state are stored without pickle (a pickle can run code when loaded): the optimizer's
# tensors in safetensors with its param_groups and non-tensor entries as JSON in the header metadata, the RNG
# states as JSON lists of integers. Both round-trip bit for bit.
def save_optimizer_state(optimizer: torch.optim.Optimizer, path: Path) -> None:
    """``optimizer.state_dict()`` as one safetensors file (tensors) with JSON metadata (everything else)."""
    state = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, entry in state["state"].items():
        for name, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"{pid}.{name}"] = value.detach().cpu().contiguous()
            else:
                scalars[f"{pid}.{name}"] = value
    meta = {"param_groups": json.dumps(state["param_groups"]), "scalars": json.dumps(scalars)}
    save_file(tensors, str(path), metadata=meta)


def load_optimizer_state(optimizer: torch.optim.Optimizer, path: Path) -> None:
    """Inverse of :func:`save_optimizer_state` (tuples in param_groups, e.g. AdamW's betas, restored)."""
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118  (safe_open is not iterable)
        groups, scalars = json.loads(meta["param_groups"]), json.loads(meta["scalars"])
    except (OSError, KeyError, ValueError, SafetensorError) as e:
        raise ValueError(f"{path}: not a readable optimizer checkpoint ({type(e).__name__}: {e})") from e
    state: dict[int, dict[str, Any]] = {}
    for key, value in [*tensors.items(), *scalars.items()]:
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = value
    for saved, current in zip(groups, optimizer.param_groups, strict=False):
        for k, v in saved.items():
            if isinstance(current.get(k), tuple) and isinstance(v, list):
                saved[k] = tuple(v)
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def rng_state() -> dict[str, Any]:
    """Python, numpy, torch (and CUDA) RNG states as plain JSON values."""
    version, internal, gauss = random.getstate()
    name, key, pos, has_gauss, cached = np.random.get_state()
    state = {
        "python": [version, list(internal), gauss],
        "numpy": [name, key.tolist(), int(pos), int(has_gauss), float(cached)],
        "torch": torch.get_rng_state().tolist(),
    }
    if torch.cuda.is_available():
        state["cuda"] = [s.tolist() for s in torch.cuda.get_rng_state_all()]
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    name, key, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, np.asarray(key, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([torch.tensor(s, dtype=torch.uint8) for s in state["cuda"]])


def _config_json(cfg: TrainTokenizerConfig) -> dict:
    return json.loads(json.dumps(draccus.encode(cfg), default=str))


def save_checkpoint(
    output_dir: Path,
    step: int,
    objective: nn.Module,
    optimizer: torch.optim.Optimizer,
    cfg: TrainTokenizerConfig,
    history: dict[str, list[dict]],
) -> Path:
    """Write ``checkpoints/<step>/`` atomically, then point ``checkpoints/last`` at it."""
    root = output_dir / CHECKPOINTS_DIR
    root.mkdir(parents=True, exist_ok=True)
    name = f"{step:06d}"
    final = root / name
    with staged_directory(final) as tmp:  # in a .<name>.partial-* folder until complete; replaces an old one
        tmp.mkdir()
        save_file(trainable_state_dict(objective), str(tmp / "model.safetensors"))
        save_optimizer_state(optimizer, tmp / OPTIMIZER_FILE)
        (tmp / RNG_FILE).write_text(json.dumps(rng_state()))
        (tmp / "training_state.json").write_text(json.dumps({"step": step, "history": history}))
        (tmp / "train_config.json").write_text(json.dumps(_config_json(cfg), indent=2))
        for path in tmp.iterdir():  # safetensors' own temp file gives 0600
            chmod_like_umask(path)
    link_tmp = root / f".{LAST_LINK}.tmp-{os.getpid()}"
    if link_tmp.is_symlink() or link_tmp.exists():
        link_tmp.unlink()
    os.symlink(name, link_tmp)
    os.replace(link_tmp, root / LAST_LINK)
    return final


def last_checkpoint(output_dir: Path) -> Path | None:
    """The complete checkpoint ``checkpoints/last`` points at; None when the run has no complete checkpoint.

    Raises:
        FileNotFoundError: ``last`` is dangling, or missing beside complete checkpoints; one message whatever
            the flags, saying how to repair it.
    """
    ckpts = output_dir / CHECKPOINTS_DIR
    last = ckpts / LAST_LINK
    if last.exists():
        return last.resolve()
    complete = sorted(p.name for p in ckpts.glob("[0-9]" * 6) if p.is_dir()) if ckpts.is_dir() else []
    if not last.is_symlink() and not complete:
        return None  # nothing, or only .partial directories a kill left behind: a fresh start is fine
    state = f"points to {os.readlink(last)!r}, which does not exist" if last.is_symlink() else "is missing"
    fix = (
        f"point it at the latest complete checkpoint (`ln -sfn {complete[-1]} {last}`) and pass --resume=true"
        if complete
        else f"no complete checkpoint is left: remove the link (`rm {last}`) to start over"
    )
    raise FileNotFoundError(f"{last} {state}; {fix}, or use a new --output_dir")


def load_checkpoint(
    output_dir: Path, objective: nn.Module, optimizer: torch.optim.Optimizer, cfg: TrainTokenizerConfig
) -> tuple[int, dict[str, list[dict]]]:
    """Restore model, optimizer and RNG from ``checkpoints/last``; returns ``(step, history)``."""
    ckpt = last_checkpoint(output_dir)
    if ckpt is None:
        raise FileNotFoundError(
            f"--resume=true but {output_dir / CHECKPOINTS_DIR / LAST_LINK} does not exist (no complete checkpoint "
            "yet); start without --resume"
        )
    saved = json.loads((ckpt / "train_config.json").read_text())
    current = _config_json(cfg)
    for key in ("dataset", "tokenizer"):
        if saved[key] != current[key]:
            diff = {k: (saved[key].get(k), v) for k, v in current[key].items() if saved[key].get(k) != v}
            raise ValueError(
                f"cannot resume {ckpt}: --{key} differs from the checkpoint's (saved, now): {diff}"
            )
    changed = {k: (saved.get(k), current[k]) for k in EXACT_RESUME_FIELDS if saved.get(k) != current[k]}
    if changed:
        raise ValueError(
            f"cannot resume {ckpt}: {', '.join(f'--{k}' for k in changed)} differ from the checkpoint's "
            f"(saved, now): {changed}; a resumed run is exact only with the same values: pass the saved ones, "
            "or start a new run in another --output_dir"
        )
    if not (ckpt / OPTIMIZER_FILE).is_file() and (ckpt / "optimizer.pt").exists():
        raise ValueError(
            f"cannot resume {ckpt}: its optimizer.pt / rng_state.pt are pickles (an older lerobot-salt), which "
            "are never loaded because unpickling can run code; start a new run in another --output_dir"
        )
    load_trainable_state_dict(objective, load_file(str(ckpt / "model.safetensors")), ckpt)
    load_optimizer_state(optimizer, ckpt / OPTIMIZER_FILE)
    try:
        rng = json.loads((ckpt / RNG_FILE).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"{ckpt / RNG_FILE}: not a readable RNG state ({type(e).__name__}: {e})") from e
    set_rng_state(rng)
    state = json.loads((ckpt / "training_state.json").read_text())
    return int(state["step"]), state["history"]


# ================================================================================================ the loop
def episode_batch_indices(n_episodes: int, batch_size: int, step: int, seed: int) -> list[int]:
    """Positions (into the train episodes) of the batch at ``step``: a pure function of its arguments.

    Epoch ``e`` visits the episodes in ``randperm(n, seed + e)`` order in full batches (the remainder is left
    out of that epoch, as with ``drop_last``, so every process always gets its share); with fewer episodes
    than ``batch_size`` every batch holds all of them.
    """
    per_epoch = max(n_episodes // batch_size, 1)
    epoch, i = divmod(step, per_epoch)
    perm = torch.randperm(n_episodes, generator=torch.Generator().manual_seed(seed + epoch))
    return perm[i * batch_size : (i + 1) * batch_size].tolist()


def process_slice(picked: list[int], rank: int, world: int) -> list[int]:
    """Process ``rank``'s contiguous slice of a step's episodes (sizes differ by at most one).

    Concatenated in rank order the slices are ``picked``, so every statistic read over all processes' rows
    (k-means, re-seeding) sees the one-process batch in its order.
    """
    n = len(picked)
    return picked[rank * n // world : (rank + 1) * n // world]


def accelerate_cpu() -> bool:
    """Whether accelerate must be told ``cpu=True``: several processes, no device with a distributed backend.

    ``accelerate launch --multi_gpu`` (torchrun) on a machine without GPUs otherwise gives W processes that each
    think they are alone (accelerate's ``DistributedType.NO``) and would train W copies writing one
    ``output_dir``; with ``cpu=True`` they form a gloo group, as ``lerobot-train --policy.device=cpu`` does.
    """
    from accelerate.utils import get_distributed_backend, get_torch_accelerator_backend

    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    device_type, _ = get_torch_accelerator_backend()
    return get_distributed_backend(device_type) is None


def learning_rate(cfg: TrainTokenizerConfig, step: int) -> float:
    """Learning rate of optimizer step ``step`` (0-based): linear warmup, then cosine to ``lr * min_lr_ratio``.

    A pure function of the step (no scheduler state to checkpoint), so resuming is exact.
    """
    return warmup_cosine_lr(step, cfg.lr, cfg.warmup_steps, cfg.lr_decay_steps, cfg.min_lr_ratio)


def build_tokenizer(cfg: TrainTokenizerConfig, train_episodes: Sequence[Episode]) -> ActionTokenizer:
    """The tokenizer of ``cfg.tokenizer.type`` with statistics of the train episodes' raw actions."""
    stats = compute_action_stats(
        np.concatenate([ep.actions for ep in train_episodes]),
        gripper_dims=tuple(cfg.tokenizer.gripper_dims),
        quantile=cfg.tokenizer.stats_quantile,
    )
    return cfg.tokenizer.build(stats)


def prepare_data(cfg: TrainTokenizerConfig) -> tuple[list[Episode], list[Episode]]:
    """Load the dataset and split it by episode into (train, held-out)."""
    d = cfg.dataset
    episodes = load_episodes(d.repo_id, d.root, d.action_key, d.episodes, action_dim=cfg.tokenizer.action_dim)
    train_idx, val_idx = split_episodes([ep.index for ep in episodes], d.val_fraction, d.split_seed)
    by_index = {ep.index: ep for ep in episodes}
    train, val = [by_index[i] for i in train_idx], [by_index[i] for i in val_idx]
    logger.info("dataset %s: %d train / %d held-out episodes", d.repo_id, len(train), len(val))
    return train, val


def fit_tokenizer(tokenizer: ActionTokenizer, train: Sequence[Episode]) -> None:
    """Fit a fitted family's tokenizer (Bin, FAST) on every normalized chunk of the train episodes."""
    batch = collate_episodes(train, tokenizer.stats, tokenizer.config.chunk_size)
    logger.info("fitting %s on %d chunks", tokenizer.config.type, batch.num_chunks)
    tokenizer.fit(batch.chunks)


def train_objective(
    cfg: TrainTokenizerConfig,
    objective: TrainingObjective,
    train: list[Episode],
    val: list[Episode],
    tracker: TokenizerWandBLogger | None = None,
) -> dict[str, list[dict]]:
    """Optimise ``objective`` for ``cfg.steps`` steps with accelerate; checkpoints and returns the history.

    ``tracker`` (main process only) receives the train rows (with the step's lr) and the held-out rows.
    """
    from accelerate import Accelerator

    accelerator = Accelerator(cpu=accelerate_cpu())
    if min(cfg.batch_size, len(train)) < accelerator.num_processes:
        raise ValueError(
            f"each of the {accelerator.num_processes} processes needs an episode per step: got batch_size "
            f"{cfg.batch_size} and {len(train)} train episodes"
        )
    params = [p for p in objective.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    model, optimizer = accelerator.prepare(objective, optimizer)
    tokenizer = accelerator.unwrap_model(model).tokenizer
    start, history = 0, {"train": [], "val": []}
    if cfg.resume:
        start, history = load_checkpoint(cfg.output_dir, accelerator.unwrap_model(model), optimizer, cfg)
        logger.info("resumed from step %d", start)
    val_batch = collate_episodes(val, tokenizer.stats, tokenizer.config.chunk_size) if val else None
    rank, world = accelerator.process_index, accelerator.num_processes
    if world > 1 and accelerator.is_main_process:
        logger.info(
            "%d processes (%s, %s): %d episodes per step over all of them, a contiguous slice each",
            world, accelerator.distributed_type.value, accelerator.device.type, cfg.batch_size,
        )  # fmt: skip
    model.train()
    bar = tqdm(
        range(start, cfg.steps), initial=start, total=cfg.steps, disable=not accelerator.is_main_process
    )
    for step in bar:
        picked = process_slice(episode_batch_indices(len(train), cfg.batch_size, step, cfg.seed), rank, world)
        batch = collate_episodes([train[i] for i in picked], tokenizer.stats, tokenizer.config.chunk_size)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(cfg, step)
        loss, metrics = model(batch.to(accelerator.device))
        optimizer.zero_grad(set_to_none=True)
        accelerator.backward(loss)
        if cfg.grad_clip_norm > 0 and params:
            accelerator.clip_grad_norm_(params, cfg.grad_clip_norm)
        optimizer.step()
        done = step + 1
        if done % cfg.log_freq == 0 or done == cfg.steps:  # the same steps on every process (a collective)
            loss_value, metrics = global_metrics(float(loss.detach()), metrics, accelerator)
            if accelerator.is_main_process:
                bar.set_postfix(loss=f"{loss_value:.4f}")
                history["train"].append({"step": done, "loss": loss_value, **metrics})
                logger.info("step %d loss %.4f %s", done, loss_value, _short(metrics))
                if tracker is not None:
                    tracker.log_dict({"loss": loss_value, "lr": learning_rate(cfg, step), **metrics}, done)
        evaluate = val_batch is not None and (
            (cfg.eval_freq and done % cfg.eval_freq == 0) or done == cfg.steps
        )
        if evaluate and accelerator.is_main_process:
            scores = evaluate_reconstruction(tokenizer, val_batch)
            history["val"].append({"step": done, **scores})
            logger.info("step %d held-out %s", done, _short(scores))
            if tracker is not None:
                tracker.log_dict(scores, done, mode="eval")
            warn_on_collapse(scores, cfg.collapse_perplexity, "held-out")
        if (cfg.save_freq and done % cfg.save_freq == 0) or done == cfg.steps:
            accelerator.wait_for_everyone()
            if accelerator.is_main_process:
                save_checkpoint(
                    cfg.output_dir, done, accelerator.unwrap_model(model), optimizer, cfg, history
                )
    accelerator.wait_for_everyone()
    return history


def global_metrics(loss: float, metrics: dict[str, float], accelerator) -> tuple[float, dict[str, float]]:
    """The step's loss and metrics, each the mean over processes (unchanged in a single process).

    Each process's loss terms are its share of the global batch's mean, so their mean over processes is that
    global mean; every process must call this at the same step with the same metric names.
    """
    if accelerator.num_processes == 1:
        return loss, metrics
    values = torch.tensor([loss, *metrics.values()], dtype=torch.float64, device=accelerator.device)
    mean = accelerator.reduce(values, reduction="mean").tolist()
    return mean[0], dict(zip(metrics, mean[1:], strict=True))


def _short(metrics: dict[str, float]) -> str:
    keep = {k: v for k, v in metrics.items() if "/g" not in k}
    ppl = [v for k, v in metrics.items() if k.startswith("perplexity/g")]
    if ppl:
        keep["perplexity_min"] = min(ppl)
    return " ".join(f"{k}={v:.4g}" for k, v in keep.items())


def check_output_dir(cfg: TrainTokenizerConfig) -> None:
    """Refuse, before any work, a run that would overwrite an earlier run's results without being told to.

    Checkpoints need ``--resume=true`` (a trained type); a saved tokenizer or ``metrics.json`` alone (a fitted
    Bin / FAST run, or a finished run whose checkpoints were deleted) needs ``--overwrite=true``.
    """
    out_dir = Path(cfg.output_dir)
    kind = cfg.tokenizer.type
    if cfg.resume and cfg.overwrite:
        raise ValueError("--resume=true continues a run and --overwrite=true replaces one: pass only one")
    if cfg.resume and not cfg.tokenizer.is_trained():
        raise ValueError(
            f"--resume=true continues a trained tokenizer's checkpoints, but {kind!r} is fitted in one pass "
            f"(trained types: {trained_types()}); pass --overwrite=true to fit it again into {out_dir}"
        )
    ckpt = last_checkpoint(
        out_dir
    )  # a broken `last` link is reported here, the same with or without --resume
    if not cfg.resume and ckpt is not None:
        raise FileExistsError(
            f"{out_dir} already holds checkpoints (last: {ckpt.name}); pass --resume=true to continue them or a "
            "new --output_dir (--overwrite=true never replaces checkpoints)"
        )
    earlier = [n for n in (TOKENIZER_DIR, METRICS_FILE) if (out_dir / n).exists()]
    if earlier and not (cfg.resume or cfg.overwrite):
        saved = out_dir / TOKENIZER_DIR / CONFIG_NAME
        try:
            what = f"a {json.loads(saved.read_text())['type']!r} tokenizer"
        except (OSError, ValueError, KeyError, TypeError):
            what = "an earlier run's results"
        raise FileExistsError(
            f"{out_dir} already holds {what} ({', '.join(earlier)}); pass --overwrite=true to replace it or "
            "a new --output_dir"
        )


def run(cfg: TrainTokenizerConfig) -> dict[str, Any]:
    """Fit or train ``cfg.tokenizer``, save it under ``output_dir/tokenizer``, write metrics and plots.

    Returns:
        The metrics written to ``output_dir/metrics.json``.
    """
    from accelerate import PartialState
    from accelerate.utils import set_seed

    out_dir = Path(cfg.output_dir)
    state = PartialState(cpu=accelerate_cpu())  # the process group (one process: nothing to join)
    check_output_dir(cfg)
    set_seed(cfg.seed)
    train, val = prepare_data(cfg)  # before creating output_dir: a mistyped dataset leaves nothing behind
    state.wait_for_everyone()  # every process has checked output_dir before the main one writes to it
    out_dir.mkdir(parents=True, exist_ok=True)
    tracker = make_logger(cfg, _config_json(cfg)) if state.is_main_process else None
    try:
        final = _fit_or_train(cfg, train, val, tracker)
    except BaseException:
        if tracker is not None:
            tracker.finish(exit_code=1)
        raise
    if tracker is not None:
        tracker.finish()
    return final


def _fit_or_train(
    cfg: TrainTokenizerConfig, train: list[Episode], val: list[Episode], tracker: TokenizerWandBLogger | None
) -> dict[str, Any]:
    """:func:`run` once the data is loaded and ``output_dir`` exists."""
    from accelerate import PartialState

    out_dir = Path(cfg.output_dir)
    tokenizer = build_tokenizer(cfg, train)
    history: dict[str, list[dict]] = {"train": [], "val": []}
    kind = cfg.tokenizer.type
    objective = cfg.tokenizer.make_objective(tokenizer, train)
    if objective is not None:
        history = train_objective(cfg, objective, train, val, tracker)
        tokenizer = objective.tokenizer
    else:
        fit_tokenizer(tokenizer, train)
    if not PartialState().is_main_process:
        return {}
    tokenizer = tokenizer.cpu().eval()
    final: dict[str, Any] = {
        "tokenizer_type": kind,
        "vocab_size": tokenizer.vocab_size,
        "tokens_per_chunk": float(tokenizer.tokens_per_chunk),
        "bits_per_timestep": float(tokenizer.bits_per_timestep),
        "train_episodes": len(train),
        "heldout_episodes": len(val),
    }
    if val:
        final["heldout"] = evaluate_reconstruction(
            tokenizer, collate_episodes(val, tokenizer.stats, cfg.tokenizer.chunk_size)
        )
        warn_on_collapse(final["heldout"], cfg.collapse_perplexity, "final held-out")
    final["train_last"] = history["train"][-1] if history["train"] else {}
    final["history"] = history
    curves = out_dir / CURVES_FILE
    has_curves = bool(history["train"] or history["val"])
    train_config = _config_json(cfg)
    tokenizer.save_pretrained(
        out_dir / TOKENIZER_DIR, card=tokenizer.model_card(final, train_config, has_curves=has_curves)
    )
    atomic_write_json(out_dir / METRICS_FILE, final)
    if has_curves:
        plot_curves(history, curves)
    logger.info("saved %s; held-out %s", out_dir / TOKENIZER_DIR, _short(final.get("heldout", {})))
    if cfg.push_to_hub:
        final["hub_commit"] = push_run(cfg, tokenizer, final, train_config, curves if has_curves else None)
        logger.info("pushed to the Hub: %s", final["hub_commit"])
    if tracker is not None:
        tracker.log_final(final, out_dir / TOKENIZER_DIR)
    return final


def push_run(
    cfg: TrainTokenizerConfig,
    tokenizer: ActionTokenizer,
    metrics: dict[str, Any],
    train_config: dict[str, Any],
    curves: Path | None,
) -> str:
    """Upload the artifact with ``metrics.json``, the curves and ``train_config.json`` in one commit."""
    with tempfile.TemporaryDirectory() as tmp:
        extra = {METRICS_FILE: Path(tmp) / METRICS_FILE, TRAIN_CONFIG_FILE: Path(tmp) / TRAIN_CONFIG_FILE}
        extra[METRICS_FILE].write_text(json.dumps(metrics, indent=2))
        extra[TRAIN_CONFIG_FILE].write_text(json.dumps(train_config, indent=2))
        if curves is not None:
            extra[CURVES_FILE] = curves
        card = tokenizer.model_card(
            metrics, train_config, repo_id=cfg.hub_repo_id, has_curves=curves is not None
        )
        return tokenizer.push_to_hub(
            cfg.hub_repo_id,
            private=cfg.private,
            commit_message=cfg.hub_commit_message,
            revision=cfg.hub_revision,
            create_pr=cfg.hub_create_pr,
            extra_files=extra,
            card=card,
        )


def run_unless_done(cfg: TrainTokenizerConfig) -> tuple[dict[str, Any], bool]:
    """:func:`run`, unless ``output_dir`` already holds its ``metrics.json``; an interrupted run is resumed.

    Returns:
        ``(metrics, skipped)``: the metrics of the finished run (read back when skipped).
    """
    metrics_path = Path(cfg.output_dir) / METRICS_FILE
    if metrics_path.is_file():
        logger.info("%s exists, skipped", metrics_path)
        return json.loads(metrics_path.read_text()), True
    cfg.resume = (Path(cfg.output_dir) / CHECKPOINTS_DIR / LAST_LINK).exists()
    return run(cfg), False
