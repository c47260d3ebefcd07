r"""The lerobot-salt quickstart, offline: a sequence of named, resumable stages (``make demo`` runs it).

The whole demo (about 7.5 min on 2 CPU cores)::

    lerobot-salt-demo --output_dir=outputs/demo

A tiny run, the earlier quick path (the tokenizers on the policy's dataset, no ``tokenizer_dataset``), or only
some stages (a stage whose output exists is skipped, so a rerun resumes)::

    lerobot-salt-demo --output_dir=outputs/demo_tiny --dataset.num_episodes=40 --dataset.image_size=32 \
        --dataset.verbs=[put,move,push,flip] --tokenizer_dataset.num_episodes=60 \
        --tokenizer_dataset.verbs=[put,move,push,flip] --tokenizers.steps=20 --probe.num_folds=2 --policy.steps=4
    lerobot-salt-demo --output_dir=outputs/demo_quick --tokenizers.dataset=dataset --tokenizers.steps=200
    lerobot-salt-demo --output_dir=outputs/demo --stages=[dataset,dataset_summary]
    rm -r outputs/demo/closed_loop   # its report holds 5 episodes per verb: another count is refused
    lerobot-salt-demo --output_dir=outputs/demo --stages=[closed_loop] --closed_loop.episodes_per_verb=10

Stages, in order (``STAGES``; each takes the config and returns ``(output path, skipped)``, ``skipped`` when
it found its output and did nothing). Each is a few lines here over the library call it exercises:

1. ``dataset``: the policy's synthetic BridgeV2-like LeRobotDataset, 500 episodes at 128 px
   (``lerobot_salt.data.synthetic.ensure_dataset``) in ``output_dir/dataset`` (``--dataset.*`` are the
   generator's options);
2. ``tokenizer_dataset``: the tokenizers' dataset, 3,000 episodes at 8 px with seed 1 (tokenizers read only
   actions and instructions; no policy episode among them) in ``output_dir/tokenizer_dataset``
   (``--tokenizer_dataset.*``; nothing with ``--tokenizers.dataset=dataset``, which trains them on ``dataset``);
3. ``dataset_summary``: episodes, lengths, verb counts and motion features per verb of ``dataset``, logged and
   written to ``output_dir/dataset_summary/`` (``summary.json`` + PNGs; ``lerobot_salt.analysis.dataset_summary``);
4. ``instruction_lm``: a small Qwen2 pretrained on the tokenizers' dataset's instructions with informative
   contexts, so that, frozen, it reads a soft prefix (:func:`lerobot_salt.lm.builder.ensure_instruction_lm`,
   the ``lerobot-salt-build-lm`` builder) in ``output_dir/backbones/lm`` (``--lm.*``);
5. ``tokenizers``: Bin, FAST (rate-matched to ~7 tokens per chunk), a residual VQ-VAE and SALT (the same
   VQ-VAE architecture, capacity, steps and seed, plus the alignment loss through the stage-4 LM; the recipe
   of ``benchmarks/salt_vs_vqvae.py``: 1,500 steps of 32 episodes, encoder [512, 512], latent 64, lambda 0.1),
   each on the train side of the tokenizers' dataset's 80/20 by-episode split (2,400 episodes) through the
   tokenizer CLI's :func:`lerobot_salt.tokenizers.training.run_unless_done` into
   ``output_dir/tokenizers/<name>/`` (``tokenizer/``, ``metrics.json``; ``--tokenizers.*``);
6. ``compare``: tokens per chunk, bits per timestep and held-out reconstruction L1 (from each
   ``metrics.json``) beside the verb probe's macro-F1, accuracy and MI on the token ids of the 600 held-out
   episodes only, which no tokenizer saw (:func:`lerobot_salt.analysis.compare.compare_tokenizers`;
   ``lerobot-salt-probe --dataset.split=heldout``'s protocol, ``fast`` preset as in the benchmark),
   logged as a table and written to ``output_dir/compare/compare.{json,md}`` (``--probe.*``);
7. ``policy``: builds tiny vision towers (:func:`build_tiny_vision_towers`) in ``output_dir/backbones``,
   trains a small ``salt_minivla`` on the train episodes of ``dataset`` with the SALT tokenizer and the
   stage-4 LM through LeRobot's own ``lerobot-train`` (a subprocess) in ``output_dir/policy/train``, then
   scores the held-out episodes (the tokenizer CLI's 90/10 split) with
   :func:`lerobot_salt.policies.salt_minivla.evaluation.evaluate_policy_on_dataset`: action-token accuracy
   and action L1 against the predict-the-mean baseline, in ``output_dir/policy/report.json``
   (``--policy.*``);
8. ``closed_loop``: runs that checkpoint in the env through LeRobot's own ``lerobot-eval --env.type=salt_synthetic``
   (a subprocess; docs/closed_loop.md) on ``--closed_loop.episodes_per_verb`` (5) evaluation episodes of every
   verb of the policy's dataset (ids 0..4 at the env's evaluation seed, which no dataset can use), with the
   dataset's image size and distractor setting, in ``output_dir/closed_loop/eval`` (``eval_info.json``,
   ``episodes.jsonl``, the report CLI's ``closed_loop_report.json`` + PNG, ``videos/<verb>_0/*.mp4``), then
   ``output_dir/closed_loop/report.json``: success k/n with its Wilson 95% interval, per verb, the failed
   checks, one rollout video (a successful episode's if any) (``--closed_loop.*``).

Each stage's wall time is logged and written to ``output_dir/timings.json`` (merged over reruns); the last
lines are one summary table (``output_dir/summary.md``): the comparison, SALT minus VQ-VAE, the policy, its
closed-loop success and video, the stage times. Measured with the default config from nothing (``nice -n 19 env OMP_NUM_THREADS=1
lerobot-salt-demo --output_dir=DIR`` on 2 CPU cores shared with other jobs, load 4-5): 380 s of stage time
(dataset 30, tokenizer_dataset 73, summary 2.5, LM 16, tokenizers 127 (Bin 1, FAST 10, VQ-VAE 39, SALT 77),
compare 97, policy 34). On the 600 held-out episodes (18 verbs) SALT's ids carry the verb far better than
VQ-VAE's: macro-F1 31.2 vs 14.4% (FAST 16.1), MI 1.307 vs 0.682 bits, at 2.7% more held-out L1 (0.1110 vs
0.1081); the README's ``make demo`` section has the table. A shorter probe schedule (12 epochs, patience 3)
on the same tokenizers gave only 17.9 vs 13.1; a 1,000-step LM gave SALT 33.4 at 8.9% more L1. The policy
after 200 steps is still at the mean's L1 (0.0768 vs 0.0772). Stage ``closed_loop`` (measured on its own, on a
4-step checkpoint of the same architecture at 128 px, load 7-9): 71 s for 90 episodes (lerobot-eval's start-up
15 s, rollouts 0.57 s per episode at batch 5, videos included).
"""

import difflib
import hashlib
import json
import logging
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_salt.analysis.compare import COMPARE_COLUMNS, PROBE_FIELDS, compare_tokenizers, format_comparison
from lerobot_salt.analysis.dataset_summary import update_summary
from lerobot_salt.analysis.probes import ProbeConfig
from lerobot_salt.atomic import atomic_write_json, atomic_write_text
from lerobot_salt.data.reading import episode_instructions, split_episodes
from lerobot_salt.data.synthetic import SyntheticConfig, ensure_dataset
from lerobot_salt.data.verbs import LABELS_FILE
from lerobot_salt.envs.synthetic.env import resolve_verbs
from lerobot_salt.lm.builder import BUILD_INFO_NAME, LMPretrainConfig, ensure_instruction_lm
from lerobot_salt.policies.salt_minivla.backbones import build_tiny_vision_towers
from lerobot_salt.scripts import run_cli
from lerobot_salt.threads import configure_threads
from lerobot_salt.tokenizers import BinConfig, FastConfig, VQVAEConfig
from lerobot_salt.tokenizers.salt import AlignConfig, SaltConfig
from lerobot_salt.tokenizers.training import (
    METRICS_FILE,
    TOKENIZER_DIR,
    TokenizerDatasetConfig,
    TrainTokenizerConfig,
    run_unless_done,
)

__all__ = ["COMPARE_COLUMNS", "PROBE_FIELDS", "STAGES", "DemoConfig", "format_comparison", "run_stages"]

logger = logging.getLogger(__name__)

# A stage returns (its output path, whether it found that output and did nothing).
StageResult = tuple[Path, bool]

TOKENIZERS = ("bin", "fast", "vqvae", "salt")


# The demo's defaults that differ from a library config's are a subclass's field defaults, not a default_factory
# instance: draccus builds a nested config from its class defaults as soon as one of its fields is given, so
# `--lm.steps=20` would otherwise also reset batch_size and warmup_steps to the builder's.
@dataclass
class DemoLMConfig(LMPretrainConfig):
    """The demo's instruction LM: the builder's 64-wide, 2-layer Qwen2 on a short schedule."""

    steps: int = 300
    batch_size: int = 32
    warmup_steps: int = 30


def _demo_probe() -> ProbeConfig:
    """The verb probe's ``fast`` preset (5 folds, seed 42, 40 epochs, patience 6; not the paper's), the benchmark's.

    A shorter schedule hides the effect: 12 epochs / patience 3 gave SALT 17.9 vs VQ-VAE 13.1 macro-F1 on the
    same held-out episodes and tokenizers where the preset's own schedule gives 31.2 vs 14.4 (module docstring).
    """
    return ProbeConfig(preset="fast")


# Where stage `tokenizers` reads its episodes: the `tokenizer_dataset` stage's own dataset, or the policy's.
TOKENIZER_DATA = ("tokenizer_dataset", "dataset")


@dataclass
class DemoTokenizerDatasetConfig(SyntheticConfig):
    """The tokenizers' dataset: 3,000 episodes (2,400 train / 600 held-out) at 8 px, another seed than the policy's.

    Tokenizers read only actions and instructions, so a tiny image makes generation fast; seed 1 keeps every
    episode of the policy's dataset (seed 0) out of the tokenizers' training data.
    """

    num_episodes: int = 3000
    seed: int = 1
    image_size: int = 8


@dataclass
class DemoTokenizersConfig:
    """Stage ``tokenizers``: the four tokenizers; VQ-VAE and SALT on ``benchmarks/salt_vs_vqvae.py``'s recipe."""

    # Dataset they train on: `tokenizer_dataset` (stage tokenizer_dataset, `--tokenizer_dataset.*`) or `dataset`
    # (the policy's, the quicker path of the earlier demo; the verb effect needs more episodes than it has).
    dataset: str = "tokenizer_dataset"
    # Held-out fraction of that dataset's by-episode split (split seed: `split_seed`); the verb probe and the
    # held-out L1 use only these episodes, which the tokenizers never saw (the benchmark's 80/20).
    val_fraction: float = 0.2
    # Optimizer steps of VQ-VAE and SALT (identical for both).
    steps: int = 1500
    # Episodes per step.
    batch_size: int = 32
    # Peak learning rate, warmup and cosine-decay horizon (to 0.1 x lr; configs/tokenizer/vqvae.json's).
    lr: float = 3e-3
    warmup_steps: int = 100
    # Residual groups (tokens per chunk) and codes per group of VQ-VAE and SALT.
    num_quantizers: int = 7
    codebook_size: int = 256
    # Encoder MLP widths of VQ-VAE and SALT. Their latent width is the instruction LM's hidden size (SALT
    # ties them), so both have the same capacity.
    encoder_hidden: list[int] = field(default_factory=lambda: [512, 512])
    # Commitment weight of VQ-VAE and SALT (configs/tokenizer/vqvae.json's tuned value).
    commitment_weight: float = 0.25
    # SALT's alignment weight lambda (the benchmark's choice).
    align_weight: float = 0.1
    # Bin: bins per dimension.
    n_bins: int = 256
    # FAST: BPE vocabulary, and the mean tokens per chunk its DCT scale is matched to (the VQ rate).
    fast_vocab_size: int = 1024
    fast_target_tokens_per_chunk: float = 7.0
    # Seed of VQ-VAE and SALT (same for both).
    seed: int = 1000
    # Normalization bounds of all four: per-dim quantile q and 1 - q (0.01: q01 / q99, the paper's; 0: min / max).
    stats_quantile: float = 0.01

    def __post_init__(self) -> None:
        if self.dataset not in TOKENIZER_DATA:
            raise ValueError(
                f"--tokenizers.dataset must be one of {list(TOKENIZER_DATA)}, got {self.dataset!r}"
            )


@dataclass
class DemoPolicyConfig:
    """Stage ``policy``: a small salt_minivla on tiny vision towers and the stage-3 LM."""

    # lerobot-train optimizer steps and frames per step.
    steps: int = 200
    batch_size: int = 8
    # Peak AdamW learning rate (tiny, randomly initialised towers want more than miniVLA's 2e-5).
    lr: float = 1e-3
    # Instruction prompt of the policy (the tiny LM has no chat template).
    prompt_template: str = "In {instruction} Out"
    # Held-out frames scored (evenly spaced over the held-out episodes; None: all).
    eval_max_frames: int | None = 256
    # Frames per evaluation forward pass.
    eval_batch_size: int = 16
    seed: int = 0
    # lerobot-train's DataLoader workers (1: frames load beside the training step, not inside it).
    num_workers: int = 1


@dataclass
class DemoClosedLoopConfig:
    """Stage ``closed_loop``: the demo policy in the env, through ``lerobot-eval --env.type=salt_synthetic``."""

    # Evaluation episodes per verb (lerobot-eval's --eval.n_episodes; one lerobot-eval task per verb): episode
    # ids 0..n-1 of the env's evaluation seed, which no dataset can use. 5 x 18 verbs = 90 episodes took 71 s
    # (15 s of start-up) on the 2 shared cores at load 7-9.
    episodes_per_verb: int = 5
    # Verbs evaluated (empty: the policy dataset's --dataset.verbs, all it was trained on).
    verbs: list[str] = field(default_factory=list)
    # Envs stepped together, one policy batch (lerobot-eval's --eval.batch_size, synchronous envs); at most
    # episodes_per_verb.
    batch_size: int = 5
    # Side of the rollout videos (lerobot-eval renders the first 10 episodes of every verb).
    render_size: int = 256

    def __post_init__(self) -> None:
        if self.episodes_per_verb < 1 or self.batch_size < 1:
            raise ValueError(
                f"--closed_loop.episodes_per_verb and --closed_loop.batch_size must be >= 1, got "
                f"{self.episodes_per_verb} and {self.batch_size}"
            )
        if self.verbs:  # the env's names ("pick_up" = "pick up"); an unknown one gets the closest
            try:
                self.verbs = resolve_verbs(self.verbs)
            except ValueError as err:
                raise ValueError(str(err).replace("--env.verbs", "--closed_loop.verbs")) from None


@dataclass
class DemoConfig:
    """Where the demo writes, and the settings of each stage."""

    # Root of every stage's output (each stage writes one sub-directory).
    output_dir: Path = Path("outputs/demo")
    # Stages to run, in pipeline order (empty: all of STAGES).
    stages: list[str] = field(default_factory=list)
    # The synthetic dataset of the policy (stage `dataset`).
    dataset: SyntheticConfig = field(default_factory=SyntheticConfig)
    # The synthetic dataset of the tokenizers, the instruction LM and the verb probe (stage `tokenizer_dataset`;
    # not generated with --tokenizers.dataset=dataset).
    tokenizer_dataset: DemoTokenizerDatasetConfig = field(default_factory=DemoTokenizerDatasetConfig)
    # repo_id recorded in the dataset.
    repo_id: str = "local/synthetic_bridge"
    # The instruction LM (stage `instruction_lm`): size and pretraining schedule.
    lm: DemoLMConfig = field(default_factory=DemoLMConfig)
    # The four tokenizers (stage `tokenizers`).
    tokenizers: DemoTokenizersConfig = field(default_factory=DemoTokenizersConfig)
    # The verb probe (stage `compare`; lerobot-salt-probe's protocol, `fast` preset as in the benchmark) on the
    # held-out episodes of the tokenizers' dataset; classes with fewer than num_folds of them are dropped.
    probe: ProbeConfig = field(default_factory=_demo_probe)
    # Tokenizers the probe reads (the others get rate and L1 only). Bin's 56 tokens per chunk (8x longer
    # sequences than the 7-token ones) make its probe much slower: add `bin` to include it.
    probe_tokenizers: list[str] = field(default_factory=lambda: ["fast", "vqvae", "salt"])
    # The policy (stage `policy`).
    policy: DemoPolicyConfig = field(default_factory=DemoPolicyConfig)
    # The policy's closed-loop evaluation in the env (stage `closed_loop`).
    closed_loop: DemoClosedLoopConfig = field(default_factory=DemoClosedLoopConfig)
    # Held-out fraction of the policy dataset's by-episode split (the tokenizer CLI's 90/10), and the seed of
    # both datasets' splits (42).
    val_fraction: float = 0.1
    split_seed: int = 42
    # Torch CPU threads of every stage and of lerobot-train (null or 0: auto, set once,
    # lerobot_salt.threads.configure_threads; OMP_NUM_THREADS wins).
    num_threads: int | None = None

    def __post_init__(self) -> None:
        for name in self.probe_tokenizers:
            if name not in TOKENIZERS:
                raise ValueError(f"Unknown tokenizer {name!r} in probe_tokenizers; valid: {list(TOKENIZERS)}")
        for name in self.stages:
            if name not in STAGES:
                close = difflib.get_close_matches(name, list(STAGES), n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise ValueError(f"Unknown demo stage {name!r}; valid: {list(STAGES)}.{hint}")


def dataset_dir(cfg: DemoConfig) -> Path:
    """Where stage ``dataset`` writes the LeRobotDataset."""
    return cfg.output_dir / "dataset"


def stage_dataset(cfg: DemoConfig) -> StageResult:
    """Generate the synthetic dataset, unless one made with the same generator config is there."""
    return ensure_dataset(cfg.dataset, dataset_dir(cfg), cfg.repo_id)


def tokenizer_data_dir(cfg: DemoConfig) -> Path:
    """The dataset of the tokenizers, the instruction LM and the verb probe (``--tokenizers.dataset``)."""
    if cfg.tokenizers.dataset == "dataset":
        return dataset_dir(cfg)
    return cfg.output_dir / "tokenizer_dataset"


def _tokenizer_data_stage(cfg: DemoConfig) -> str:
    """The stage that writes :func:`tokenizer_data_dir`."""
    return cfg.tokenizers.dataset


def stage_tokenizer_dataset(cfg: DemoConfig) -> StageResult:
    """Generate the tokenizers' dataset (``--tokenizer_dataset.*``), unless the tokenizers use the policy's."""
    if cfg.tokenizers.dataset == "dataset":
        logger.info("--tokenizers.dataset=dataset: the tokenizers use %s, stage skipped", dataset_dir(cfg))
        return dataset_dir(cfg), True
    return ensure_dataset(cfg.tokenizer_dataset, tokenizer_data_dir(cfg), cfg.repo_id)


def stage_dataset_summary(cfg: DemoConfig) -> StageResult:
    """Log and plot the dataset summary into ``output_dir/dataset_summary``."""
    _need(dataset_dir(cfg) / "meta" / "info.json", "dataset")
    return update_summary(dataset_dir(cfg), cfg.output_dir / "dataset_summary")


def _need(path: Path, stage: str) -> Path:
    """``path``, or a FileNotFoundError naming the stage that writes it."""
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run stage `{stage}` first (--stages=[{stage},...])")
    return path


def lm_dir(cfg: DemoConfig) -> Path:
    """Where stage ``instruction_lm`` writes the LM (a Hugging Face model directory)."""
    return cfg.output_dir / "backbones" / "lm"


def tokenizer_run_dir(cfg: DemoConfig, name: str) -> Path:
    """Run directory of one tokenizer of stage ``tokenizers`` (``tokenizer/`` + ``metrics.json``)."""
    return cfg.output_dir / "tokenizers" / name


def heldout_split(cfg: DemoConfig) -> tuple[list[int], list[int]]:
    """``(train, held-out)`` episode indices: the tokenizer CLI's by-episode split of the dataset."""
    episodes = sorted(episode_instructions(_need(dataset_dir(cfg) / "meta", "dataset").parent))
    return split_episodes(episodes, cfg.val_fraction, cfg.split_seed)


def _check_made_from(path: Path, wanted: dict[str, Any]) -> None:
    """FileExistsError when the JSON record ``path`` of an earlier stage run holds other values than ``wanted``.

    A stage skips when its output exists; this keeps it from reusing one made from other data (e.g. an
    ``output_dir`` of an earlier demo version, whose tokenizers trained on the 500-episode dataset).
    """
    if not path.is_file():
        return
    found = json.loads(path.read_text())
    changed = [f"{k} {found.get(k)} (now {v})" for k, v in wanted.items() if found.get(k) != v]
    if changed:
        raise FileExistsError(
            f"{path.parent} was made from other data ({', '.join(changed)}); choose another --output_dir, "
            f"or delete {path.parent} to redo it"
        )


# ------------------------------------------------------------------------------------------------ instruction LM
def stage_instruction_lm(cfg: DemoConfig) -> StageResult:
    """Pretrain the small instruction LM on the tokenizers' dataset's task strings (``lerobot-salt-build-lm``'s builder)."""
    root = _need(tokenizer_data_dir(cfg) / "meta", _tokenizer_data_stage(cfg)).parent
    _check_made_from(lm_dir(cfg) / BUILD_INFO_NAME, {"n_instructions": len(episode_instructions(root))})
    return ensure_instruction_lm(root, lm_dir(cfg), cfg.lm)


# ------------------------------------------------------------------------------------------------ tokenizers
def tokenizer_configs(cfg: DemoConfig) -> dict[str, TrainTokenizerConfig]:
    """The four ``lerobot-salt-train-tokenizer`` configs of stage ``tokenizers``.

    VQ-VAE and SALT share architecture (latent width = the LM's hidden size), codebooks, schedule and seed;
    SALT only adds the alignment loss through the stage-3 LM. All four train on the train side of the
    tokenizers' dataset's by-episode split (``--tokenizers.val_fraction``).
    """
    t = cfg.tokenizers
    data = TokenizerDatasetConfig(
        repo_id=cfg.repo_id,
        root=str(tokenizer_data_dir(cfg)),
        val_fraction=t.val_fraction,
        split_seed=cfg.split_seed,
    )
    vq = {
        "num_quantizers": t.num_quantizers,
        "codebook_size": t.codebook_size,
        "latent_dim": cfg.lm.hidden_size,
        "encoder_hidden": list(t.encoder_hidden),
        "commitment_weight": t.commitment_weight,
    }
    schedule = {
        "steps": t.steps, "batch_size": t.batch_size, "lr": t.lr, "warmup_steps": min(t.warmup_steps, t.steps),
        "lr_decay_steps": t.steps, "seed": t.seed, "log_freq": max(1, t.steps // 5), "eval_freq": 0,
        "save_freq": 0,
    }  # fmt: skip
    bounds = {"stats_quantile": t.stats_quantile}
    tokenizers = {
        "bin": BinConfig(n_bins=t.n_bins, **bounds),
        "fast": FastConfig(
            vocab_size=t.fast_vocab_size, target_tokens_per_chunk=t.fast_target_tokens_per_chunk, **bounds
        ),
        "vqvae": VQVAEConfig(**vq, **bounds),
        "salt": SaltConfig(
            **vq,
            **bounds,
            align=AlignConfig(lm=str(lm_dir(cfg)), weight=t.align_weight, prompt=cfg.lm.prompt),
        ),
    }
    return {
        name: TrainTokenizerConfig(
            dataset=data, tokenizer=tok, output_dir=tokenizer_run_dir(cfg, name), **schedule
        )
        for name, tok in tokenizers.items()
    }


def stage_tokenizers(cfg: DemoConfig) -> StageResult:
    """Fit Bin and FAST, train VQ-VAE and SALT, with the tokenizer CLI's ``run`` (a finished one is skipped)."""
    _need(tokenizer_data_dir(cfg) / "meta" / "info.json", _tokenizer_data_stage(cfg))
    _need(lm_dir(cfg) / BUILD_INFO_NAME, "instruction_lm")
    episodes = sorted(episode_instructions(tokenizer_data_dir(cfg)))
    train, heldout = split_episodes(episodes, cfg.tokenizers.val_fraction, cfg.split_seed)
    split = {"train_episodes": len(train), "heldout_episodes": len(heldout)}
    skipped = []
    for name, train_cfg in tokenizer_configs(cfg).items():
        _check_made_from(train_cfg.output_dir / METRICS_FILE, split)
        start = time.perf_counter()
        metrics, done = run_unless_done(train_cfg)
        skipped.append(done)
        if not done:
            logger.info(
                "tokenizer %s: %.2f tokens/chunk, held-out L1 %.4f (%.1f s)",
                name, metrics["tokens_per_chunk"], metrics["heldout"]["l1"], time.perf_counter() - start,
            )  # fmt: skip
    return cfg.output_dir / "tokenizers", all(skipped)


# ------------------------------------------------------------------------------------------------ compare
def stage_compare(cfg: DemoConfig) -> StageResult:
    """Rate, held-out reconstruction and the verb probe of every tokenizer -> ``compare.json`` + ``compare.md``.

    The probe reads only the held-out episodes of the tokenizers' dataset: none of their actions or
    instructions was seen by a tokenizer (or by SALT's alignment loss).
    """
    runs = {name: tokenizer_run_dir(cfg, name) for name in TOKENIZERS}
    for run_dir in runs.values():
        _need(run_dir / METRICS_FILE, "tokenizers")
    root = tokenizer_data_dir(cfg)
    _need(root / LABELS_FILE, _tokenizer_data_stage(cfg))
    return compare_tokenizers(
        runs, cfg.repo_id, root, cfg.probe, cfg.probe_tokenizers, cfg.output_dir / "compare",
        split="heldout", val_fraction=cfg.tokenizers.val_fraction, split_seed=cfg.split_seed,
    )  # fmt: skip


# ------------------------------------------------------------------------------------------------ policy


def _lerobot_cli(name: str) -> str:
    """Path of one of LeRobot's CLIs (``lerobot-train``, ``lerobot-eval``): beside this interpreter, else on PATH."""
    beside = Path(sys.executable).parent / name
    found = str(beside) if beside.is_file() else shutil.which(name)
    if not found:
        raise FileNotFoundError(f"{name} not found beside this Python nor on PATH: is lerobot installed?")
    return found


def policy_train_args(cfg: DemoConfig, towers: list[Path], train_episodes: list[int]) -> list[str]:
    """``lerobot-train`` arguments of stage ``policy`` (train episodes only; one checkpoint at the end)."""
    p = cfg.policy
    return [
        "--policy.type=salt_minivla",
        f"--policy.action_tokenizer={tokenizer_run_dir(cfg, 'salt') / TOKENIZER_DIR}",
        f"--policy.vision_backbones=[{','.join(str(t) for t in towers)}]",
        f"--policy.lm_backbone={lm_dir(cfg)}",
        f"--policy.prompt_template={p.prompt_template}",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--policy.dtype=float32",
        f"--policy.optimizer_lr={p.lr}",
        f"--dataset.repo_id={cfg.repo_id}",
        f"--dataset.root={dataset_dir(cfg)}",
        f"--dataset.episodes=[{','.join(str(e) for e in train_episodes)}]",
        f"--steps={p.steps}",
        f"--batch_size={p.batch_size}",
        f"--num_workers={p.num_workers}",
        f"--save_freq={p.steps}",
        f"--log_freq={max(1, p.steps // 10)}",
        f"--seed={p.seed}",
        "--wandb.enable=false",
        f"--output_dir={cfg.output_dir / 'policy' / 'train'}",
    ]


# The first line of every log the demo writes for a LeRobot CLI: what marks a folder beside it as the demo's.
LOG_HEADER = "# lerobot-salt-demo ran: "


def _run_lerobot(name: str, args: list[str], log: Path) -> None:
    """Run LeRobot's CLI ``name`` offline in a subprocess, its output to ``log``; raises with the log's tail.

    ``log`` starts with :data:`LOG_HEADER` and the command. Its torch threads are this process's
    (``OMP_NUM_THREADS``), as ``configure_threads`` chose them.
    """
    threads = str(torch.get_num_threads())
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": threads}
    cmd = [_lerobot_cli(name), *args]
    with log.open("w") as f:
        f.write(LOG_HEADER + " ".join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(cmd, env=env, stdout=f, stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        tail = log.read_text()[-4000:]
        raise RuntimeError(f"{name} failed ({proc.returncode}); log {log}:\n{tail}")


def evaluate_checkpoint(cfg: DemoConfig, checkpoint: Path, episodes: list[int]) -> dict[str, Any]:
    """Held-out scores of a saved salt_minivla (``evaluate_policy_on_dataset`` on the full dataset)."""
    from lerobot_salt.policies.salt_minivla.evaluation import evaluate_checkpoint_on_dataset

    return evaluate_checkpoint_on_dataset(
        checkpoint,
        cfg.repo_id,
        dataset_dir(cfg),
        episodes,
        batch_size=cfg.policy.eval_batch_size,
        max_frames=cfg.policy.eval_max_frames,
    )


def stage_policy(cfg: DemoConfig) -> StageResult:
    """Train a small salt_minivla with ``lerobot-train`` on the SALT tokenizer, then score held-out episodes."""
    out = cfg.output_dir / "policy"
    report_path = out / "report.json"
    if report_path.is_file():
        logger.info("%s exists, skipped\n%s", report_path, report_path.read_text())
        return out, True
    _need(tokenizer_run_dir(cfg, "salt") / TOKENIZER_DIR, "tokenizers")
    _need(lm_dir(cfg) / BUILD_INFO_NAME, "instruction_lm")
    train_eps, heldout = heldout_split(cfg)
    towers_root = cfg.output_dir / "backbones"
    towers = [towers_root / "dino", towers_root / "siglip"]
    if not all((t / "config.json").is_file() for t in towers):
        towers = build_tiny_vision_towers(towers_root)
    run_dir = out / "train"
    last = policy_checkpoint(cfg)
    out.mkdir(parents=True, exist_ok=True)
    if not last.is_dir():
        if run_dir.exists():  # an earlier attempt died before its only checkpoint: nothing to resume
            if not (out / "train.log").is_file():  # not a run of ours: never delete it
                raise FileExistsError(
                    f"{run_dir} exists but no demo run wrote it (no {out / 'train.log'}); choose another "
                    "--output_dir or remove it yourself"
                )
            logger.warning("stage policy: removing the unfinished run %s", run_dir)
            shutil.rmtree(run_dir)
        start = time.perf_counter()
        _run_lerobot("lerobot-train", policy_train_args(cfg, towers, train_eps), out / "train.log")
        logger.info("lerobot-train: %d steps in %.1f s", cfg.policy.steps, time.perf_counter() - start)
    scores = evaluate_checkpoint(cfg, last, heldout)
    report = {
        "checkpoint": str(last),
        "steps": cfg.policy.steps,
        "train_episodes": len(train_eps),
        "tokenizer": str(tokenizer_run_dir(cfg, "salt") / TOKENIZER_DIR),
        **scores,
    }
    atomic_write_json(report_path, report)
    logger.info(
        "policy on %d held-out frames (%d episodes): token accuracy %.3f, action L1 %.4f vs predict-the-mean %.4f",
        scores["frames"], len(heldout), scores["token_accuracy"], scores["action_l1"], scores["baseline_l1"],
    )  # fmt: skip
    return out, False


# ------------------------------------------------------------------------------------------------ closed loop
# Generator fields the env (--env.type=salt_synthetic) takes from the policy's dataset; it draws every other
# one (noise, paraphrase and distractor probabilities, episode lengths) at SyntheticConfig's defaults.
ENV_FROM_DATASET = ("image_size", "distractors")


def policy_checkpoint(cfg: DemoConfig) -> Path:
    """The checkpoint stage ``policy`` trains (lerobot-train's last one)."""
    return cfg.output_dir / "policy" / "train" / "checkpoints" / "last" / "pretrained_model"


def closed_loop_dir(cfg: DemoConfig) -> Path:
    """Where stage ``closed_loop`` writes: ``report.json``, ``eval.log`` and lerobot-eval's ``eval/``."""
    return cfg.output_dir / "closed_loop"


def _policy_dataset(cfg: DemoConfig) -> dict[str, Any]:
    """The generator config the policy's dataset was made with (its ``meta/synthetic.json``).

    The env must show the policy what it trained on; this is what the dataset on disk holds, whatever the
    flags of this call say.
    """
    made = json.loads(_need(dataset_dir(cfg) / "meta" / "synthetic.json", "dataset").read_text())["config"]
    defaults = SyntheticConfig()
    differ = [f"{k} {made[k]} (env: {getattr(defaults, k)})" for k in
              ("noise", "paraphrase_prob", "distractor_prob", "min_length", "max_length")
              if k in made and made[k] != getattr(defaults, k)]  # fmt: skip
    if differ:
        logger.warning(
            "stage closed_loop: the policy's dataset was made with %s; the env draws its episodes with the "
            "generator's defaults", ", ".join(differ),
        )  # fmt: skip
    return made


def closed_loop_plan(cfg: DemoConfig) -> dict[str, Any]:
    """What stage ``closed_loop`` evaluates: the checkpoint (its SHA-256), the verbs, episodes, env settings.

    Written into its ``report.json``; a later run with another plan refuses that report instead of reusing it.
    """
    c = cfg.closed_loop
    made = _policy_dataset(cfg)
    weights = _need(policy_checkpoint(cfg) / "model.safetensors", "policy")
    _need(cfg.output_dir / "policy" / "report.json", "policy")
    unseen = [v for v in c.verbs if v not in made["verbs"]]
    if unseen:
        logger.warning("stage closed_loop: the policy's dataset has no episode of %s", unseen)
    return {
        "checkpoint": str(weights.parent),
        "checkpoint_sha256": hashlib.sha256(weights.read_bytes()).hexdigest()[:16],
        "verbs": list(c.verbs or made["verbs"]),
        "episodes_per_verb": c.episodes_per_verb,
        **{k: made[k] for k in ENV_FROM_DATASET},
    }


def closed_loop_eval_args(cfg: DemoConfig, plan: dict[str, Any], eval_dir: Path) -> list[str]:
    """``lerobot-eval`` arguments of stage ``closed_loop``: the env shows what the policy's dataset showed."""
    c = cfg.closed_loop
    return [
        f"--policy.path={plan['checkpoint']}",
        "--policy.device=cpu",
        "--env.type=salt_synthetic",
        f"--env.verbs=[{','.join(v.replace(' ', '_') for v in plan['verbs'])}]",
        f"--env.image_size={plan['image_size']}",
        f"--env.distractors={str(plan['distractors']).lower()}",
        f"--env.render_size={c.render_size}",
        f"--eval.n_episodes={plan['episodes_per_verb']}",
        f"--eval.batch_size={min(c.batch_size, plan['episodes_per_verb'])}",
        "--eval.use_async_envs=false",
        f"--output_dir={eval_dir}",
    ]


def _demo_wrote(log: Path) -> bool:
    """Whether ``log`` is a log :func:`_run_lerobot` wrote (its first line is :data:`LOG_HEADER` ...)."""
    if not log.is_file():
        return False
    with log.open() as f:
        return f.readline().startswith(LOG_HEADER)


def stage_closed_loop(cfg: DemoConfig) -> StageResult:
    """Run the policy checkpoint in the env with ``lerobot-eval`` -> success k/n (Wilson 95%) and rollout videos.

    Episodes: ids ``0..episodes_per_verb-1`` of every verb at the env's evaluation seed, which
    ``SyntheticConfig`` refuses, so no training episode is among them. The env gets the policy's dataset's
    image size and distractor setting (one camera, ``image_0``, as in the dataset). Per-verb rates and failure
    flags: ``lerobot-salt-closed-loop-report`` (:func:`closed_loop_report`) in ``eval/``; the summary:
    ``report.json``. An unfinished ``eval/`` is removed only when ``eval.log`` shows that the demo ran it.
    """
    from lerobot_salt.envs.synthetic.report import ClosedLoopReportConfig, closed_loop_report

    out = closed_loop_dir(cfg)
    report_path = out / "report.json"
    plan = closed_loop_plan(cfg)
    _check_made_from(report_path, plan)
    if report_path.is_file():
        logger.info("%s exists, skipped", report_path)
        return out, True
    eval_dir, log = out / "eval", out / "eval.log"
    if eval_dir.exists():  # an earlier attempt died before its report (the env refuses a used episode log)
        if not _demo_wrote(log):  # not a run of ours: never delete it
            raise FileExistsError(
                f"{eval_dir} exists but no demo run wrote it (no {log} of the demo's); choose another "
                "--output_dir or remove it yourself"
            )
        logger.warning("stage closed_loop: removing the unfinished evaluation %s", eval_dir)
        shutil.rmtree(eval_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    _run_lerobot("lerobot-eval", closed_loop_eval_args(cfg, plan, eval_dir), log)
    wall = time.perf_counter() - start
    result = closed_loop_report(ClosedLoopReportConfig(eval_dir=eval_dir))
    info = json.loads((eval_dir / "eval_info.json").read_text())
    videos = {e["task_group"]: e["metrics"]["video_paths"] for e in info["per_task"]}
    records = {(r["verb"], r["rollout"]): r for r in result["episodes"]}
    # Video k of a verb is its rollout k; lerobot-eval also renders the surplus rollouts of a last batch, which
    # it does not count: those videos are left out.
    shown = [(v, k, Path(p)) for v, paths in videos.items() for k, p in enumerate(paths) if (v, k) in records]
    if not shown or not all(p.is_file() and p.stat().st_size > 0 for _, _, p in shown):
        raise RuntimeError(f"lerobot-eval wrote no rollout video under {eval_dir / 'videos'}; log {log}")
    # The video the summary names: the first successful episode's, else the first episode's.
    verb, k, video = next(((v, k, p) for v, k, p in shown if records[(v, k)]["success"]), shown[0])
    rec = records[(verb, k)]
    overall = result["overall"]
    report = {
        **plan,
        "eval_dir": str(eval_dir),
        "episodes": overall["episodes"],
        "success": overall["success"],
        "outcome": overall["outcome"],
        "manner": overall["manner"],
        "failed_checks": overall["failed_checks"],
        "per_verb": {v: [r["success"]["successes"], r["episodes"]] for v, r in result["verbs"].items()},
        "video": str(video),
        "video_episode": {
            "verb": verb,
            "rollout": k,
            **{f: rec[f] for f in ("episode_id", "instruction", "success", "failed")},
        },
        "videos": len(shown),
        "eval_s": info["overall"]["eval_s"],
        "wall_s": round(wall, 2),
    }
    atomic_write_json(report_path, report)
    s = overall["success"]
    logger.info(
        "closed loop: %d/%d successes, %.1f%% [%.1f, %.1f] (Wilson 95%%); video %s",
        s["successes"], s["episodes"], 100 * s["rate"], 100 * s["ci_low"], 100 * s["ci_high"], video,
    )  # fmt: skip
    return out, False


# ------------------------------------------------------------------------------------------------ summary
def summary_text(cfg: DemoConfig) -> str | None:
    """The demo's final table from the outputs there are: tokenizers, policy, closed-loop success, timings.

    None when no stage output it reads exists yet.
    """
    compare_path = cfg.output_dir / "compare" / "compare.json"
    report_path = cfg.output_dir / "policy" / "report.json"
    closed_path = closed_loop_dir(cfg) / "report.json"
    timings_path = cfg.output_dir / "timings.json"
    parts = []
    if compare_path.is_file():
        cmp = json.loads(compare_path.read_text())
        probe = cmp["probe"]
        rows = {r["tokenizer"]: r for r in cmp["tokenizers"]}
        parts.append(
            f"Tokenizers (held-out L1, verb probe on {probe['episodes']} {probe.get('split', 'all')} episodes "
            f"of {cmp['dataset']}, {len(probe['classes'])} verbs):\n{format_comparison(cmp['tokenizers'])}"
        )
        vq, salt = rows.get("vqvae"), rows.get("salt")
        if vq and salt and vq["probe_macro_f1"] is not None and salt["probe_macro_f1"] is not None:
            parts.append(
                f"SALT - VQ-VAE: macro-F1 {100 * (salt['probe_macro_f1'] - vq['probe_macro_f1']):+.1f} points, "
                f"MI {salt['probe_mi_bits'] - vq['probe_mi_bits']:+.3f} bits, held-out L1 x"
                f"{salt['heldout_l1'] / vq['heldout_l1']:.3f}"
            )
    if report_path.is_file():
        r = json.loads(report_path.read_text())
        parts.append(
            f"Policy (salt_minivla, {r['steps']} steps) on {r['frames']} held-out frames "
            f"({len(r['episodes'])} episodes): token accuracy {r['token_accuracy']:.3f}, action L1 "
            f"{r['action_l1']:.4f} vs predict-the-mean {r['baseline_l1']:.4f}"
        )
    if closed_path.is_file():
        c = json.loads(closed_path.read_text())
        s, n_verbs = c["success"], len(c["verbs"])
        ep = c["video_episode"]
        outcome = "succeeded" if ep["success"] else "failed: " + ", ".join(ep["failed"])
        parts.append(
            f"Closed loop (the policy in lerobot-eval --env.type=salt_synthetic, {c['episodes']} held-out "
            f"evaluation episodes: {c['episodes_per_verb']} per verb x {n_verbs} verbs): success "
            f"{s['successes']}/{s['episodes']} = {100 * s['rate']:.1f}% [{100 * s['ci_low']:.1f}, "
            f"{100 * s['ci_high']:.1f}] (Wilson 95%); outcome ok {c['outcome']['successes']}, manner ok "
            f"{c['manner']['successes']}\nRollout video: {c['video']} ({ep['verb']} episode {ep['episode_id']}, "
            f"{outcome}; {c['videos']} videos in {Path(c['video']).parent.parent})"
        )
    if not parts:
        return None
    if timings_path.is_file():
        timings = json.loads(timings_path.read_text())
        parts.append("Stage times (s): " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    return "\n\n".join(parts)


# Pipeline order. A stage is skipped when its output exists, so an interrupted demo resumes.
STAGES: dict[str, Callable[[DemoConfig], StageResult]] = {
    "dataset": stage_dataset,
    "tokenizer_dataset": stage_tokenizer_dataset,
    "dataset_summary": stage_dataset_summary,
    "instruction_lm": stage_instruction_lm,
    "tokenizers": stage_tokenizers,
    "compare": stage_compare,
    "policy": stage_policy,
    "closed_loop": stage_closed_loop,
}


def run_stages(cfg: DemoConfig) -> dict[str, Path]:
    """Run the selected stages in pipeline order; returns each stage's output path.

    Each stage's wall time is logged and merged into ``output_dir/timings.json`` (seconds per stage, plus
    ``total`` of the stages recorded there). A stage that finds its output and skips keeps the time recorded
    when it ran, so ``timings.json`` always says what each stage costs.
    """
    selected = [name for name in STAGES if not cfg.stages or name in cfg.stages]
    timings_path = cfg.output_dir / "timings.json"
    outputs = {}
    for name in selected:
        start = time.perf_counter()
        logger.info("=== stage %s ===", name)
        outputs[name], skipped = STAGES[name](cfg)
        seconds = time.perf_counter() - start
        logger.info("stage %s: %s (%.1f s)", name, outputs[name], seconds)
        timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
        if skipped and name in timings:
            continue
        timings.pop("total", None)
        timings[name] = round(seconds, 2)
        timings = {k: timings[k] for k in STAGES if k in timings}
        timings["total"] = round(math.fsum(timings.values()), 2)
        atomic_write_json(timings_path, timings)
    if selected:
        timings = json.loads(timings_path.read_text())
        logger.info("Stage timings (s)\n%s", "\n".join(f"  {k:<17} {v:8.1f}" for k, v in timings.items()))
    summary = summary_text(cfg)
    if summary is not None:
        atomic_write_text(cfg.output_dir / "summary.md", summary + "\n")
        logger.info("Demo summary (%s)\n%s", cfg.output_dir / "summary.md", summary)
    return outputs


@parser.wrap()
def demo(cfg: DemoConfig) -> dict[str, Path]:
    """Run the demo stages described by ``cfg``."""
    configure_threads(cfg.num_threads, "small")
    return run_stages(cfg)


def main() -> None:
    """Console entry point ``lerobot-salt-demo``."""
    init_logging()
    run_cli(demo)


if __name__ == "__main__":
    main()
