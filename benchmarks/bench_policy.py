"""Benchmark salt_minivla across tokenizers: latency per chunk, LM decode steps, training step time, memory.

One run, one backbone, one dataset; only the action tokenizer changes. VQ-VAE / SALT decode 7 LM steps per
8-step chunk, Bin 56 (one per scalar), FAST a data-dependent number (its stop rule ends a chunk when the ids
spell T * D coefficients). Offline by default: a synthetic dataset and small, randomly initialised
DINOv2 + SigLIP towers and a Qwen2 LM are built locally (same architectures as miniVLA, smaller widths);
pass hub ids or directories to measure the real backbones (e.g. on a GPU)::

    python benchmarks/bench_policy.py --output_dir=outputs/bench_policy
    python benchmarks/bench_policy.py --device=cuda --dtype=bfloat16 \\
        "--vision_backbones=[facebook/dinov2-with-registers-large,google/siglip-so400m-patch14-224]" \\
        --lm_backbone=Qwen/Qwen2.5-0.5B

Columns: ``tokens/chunk`` is the tokenizer's mean on its fitting data; ``LM steps/chunk`` the decode steps the
policy took (mean over the timed calls; for FAST it depends on what the policy emits, so a barely trained
policy may differ from the data's mean); ``latency`` the median time of ``predict_action_chunk`` for one
observation; ``train step`` the median forward + backward + AdamW step. On a GPU times are wall-clock (with
synchronization); on a CPU they are the process's CPU time on ``threads`` threads, which a busy shared machine
distorts far less than wall time. ``memory`` is the CUDA allocator's peak
on a GPU, and on a CPU the bytes autograd saved for the backward pass of one step (activations), a
deterministic stand-in. Writes ``<output_dir>/bench_policy.md`` and ``.json``; prints the table.
"""

import json
import logging
import shutil
import statistics
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import torch

logger = logging.getLogger("bench_policy")


@dataclass
class BenchConfig:
    # Where the dataset, tokenizers, backbones and results go (reused across runs when present).
    output_dir: Path = Path("outputs/bench_policy")
    # Tokenizer families to compare (each fitted / trained on the same dataset).
    tokenizers: list[str] = field(default_factory=lambda: ["vqvae", "bin", "fast"])
    # Synthetic dataset: episodes and image side.
    num_episodes: int = 40
    dataset_image_size: int = 64
    # Vision towers (hub ids / directories); None builds small local DINOv2 + SigLIP towers.
    vision_backbones: list[str] | None = None
    # LM (hub id / directory); None builds a small local Qwen2 LM with a tokenizer trained on the instructions.
    lm_backbone: str | None = None
    # Prompt; None: the policy's default (miniVLA's Qwen chat prompt) with a hub LM, and the bare OpenVLA
    # question with the local LM, whose instruction-trained BPE spells Qwen's chat markup byte by byte.
    prompt_template: str | None = None
    # Local towers: input size (miniVLA: 224 = 16 x 16 patches of 14 px; 112 = 8 x 8 here), width, depth.
    tower_image_size: int = 112
    vision_hidden: int = 128
    vision_layers: int = 3
    # Local LM: width and depth (Qwen2.5-0.5B: 896 and 24).
    lm_hidden: int = 256
    lm_layers: int = 4
    # Training step measurement: batch size, warm-up steps, timed steps.
    batch_size: int = 4
    warmup_steps: int = 1
    train_steps: int = 40
    # AdamW learning rate of those steps: high, so that the policy emits data-like FAST sequences (whose
    # length sets FAST's decode steps) before latency is measured.
    lr: float = 1e-3
    # Inference: timed predict_action_chunk calls (batch of one observation each).
    latency_calls: int = 6
    # VQ-VAE training steps for its tokenizer artifact.
    vqvae_steps: int = 200
    # Keep the vision towers frozen (the policy's freeze_vision_backbone; miniVLA fine-tunes them: False).
    freeze_vision_backbone: bool = False
    # Device and compute dtype of the policy.
    device: str = "cpu"
    dtype: str = "float32"
    # CPU threads for torch (CPU times are process CPU time, summed over threads).
    threads: int = 1
    seed: int = 0


def build_dataset(cfg: BenchConfig) -> Path:
    """The synthetic Bridge-like dataset (reused if present)."""
    from lerobot_salt.data.synthetic import SyntheticConfig, make_dataset

    root = cfg.output_dir / "dataset"
    if not (root / "meta" / "info.json").is_file():
        synth = SyntheticConfig(
            num_episodes=cfg.num_episodes,
            image_size=cfg.dataset_image_size,
            seed=cfg.seed,
            num_workers=0,
            min_episodes_per_verb=1,
        )
        make_dataset(synth, root, repo_id="local/bench_policy")
    return root


def build_tokenizers(cfg: BenchConfig, dataset: Path) -> dict[str, Path]:
    """Fit / train each tokenizer with the tokenizer CLI's ``run`` (reused if present)."""
    from lerobot_salt.tokenizers import training
    from lerobot_salt.tokenizers.training import TrainTokenizerConfig, run

    # What the tokenizer CLI writes into its run directory.
    run_files = {
        training.CHECKPOINTS_DIR,
        training.TOKENIZER_DIR,
        training.METRICS_FILE,
        training.CURVES_FILE,
    }

    extra = {"vqvae": [f"--steps={cfg.vqvae_steps}", "--batch_size=16"], "fast": [], "bin": []}
    dirs = {}
    for kind in cfg.tokenizers:
        out = cfg.output_dir / "tokenizers" / kind
        if not (out / "tokenizer" / "tokenizer_config.json").is_file():
            if out.exists():  # an unfinished run of ours starts over; anything else is never deleted
                foreign = sorted(p.name for p in out.iterdir() if p.name not in run_files)
                if foreign:
                    raise FileExistsError(
                        f"{out} holds {foreign}, not a tokenizer run: choose another --output_dir"
                    )
                shutil.rmtree(out)
            args = [
                "--dataset.repo_id=local/bench_policy",
                f"--dataset.root={dataset}",
                f"--tokenizer.type={kind}",
                f"--output_dir={out}",
                "--log_freq=1000",
                "--eval_freq=0",
                "--save_freq=0",
                *extra.get(kind, []),
            ]
            run(draccus.parse(TrainTokenizerConfig, args=args))
        dirs[kind] = out / "tokenizer"
    return dirs


def build_backbones(cfg: BenchConfig) -> tuple[list[str], str]:
    """Hub ids / directories of the towers and the LM (small local ones unless given)."""
    from transformers import (
        BitImageProcessor,
        Dinov2WithRegistersConfig,
        Dinov2WithRegistersModel,
        SiglipImageProcessor,
        SiglipVisionConfig,
        SiglipVisionModel,
    )

    from lerobot_salt.data.synthetic import instruction_corpus
    from lerobot_salt.lm.builder import build_untrained_lm

    root = cfg.output_dir / "backbones"
    towers = cfg.vision_backbones
    if towers is None:
        s, h, n = cfg.tower_image_size, cfg.vision_hidden, cfg.vision_layers
        dino, siglip = root / f"dino_{s}_{h}_{n}", root / f"siglip_{s}_{h}_{n}"
        if not dino.is_dir():
            torch.manual_seed(cfg.seed)
            common = {"hidden_size": h, "num_hidden_layers": n, "num_attention_heads": max(1, h // 64)}
            Dinov2WithRegistersModel(
                Dinov2WithRegistersConfig(**common, patch_size=14, image_size=s)
            ).save_pretrained(dino)
            BitImageProcessor(size={"shortest_edge": s}, crop_size={"height": s, "width": s}).save_pretrained(
                dino
            )
            SiglipVisionModel(
                SiglipVisionConfig(**common, intermediate_size=4 * h, patch_size=14, image_size=s)
            ).save_pretrained(siglip)
            SiglipImageProcessor(size={"height": s, "width": s}).save_pretrained(siglip)
        towers = [str(dino), str(siglip)]
    lm = cfg.lm_backbone
    if lm is None:
        lm_dir = root / f"lm_{cfg.lm_hidden}_{cfg.lm_layers}"
        if not lm_dir.is_dir():
            build_untrained_lm(
                instruction_corpus(),
                lm_dir,
                vocab_size=2048,
                hidden_size=cfg.lm_hidden,
                num_hidden_layers=cfg.lm_layers,
                num_attention_heads=max(1, cfg.lm_hidden // 64),
                num_key_value_heads=max(1, cfg.lm_hidden // 128),
                intermediate_size=4 * cfg.lm_hidden,
                max_position_embeddings=1024,
            )
        lm = str(lm_dir)
    return towers, lm


class _SavedBytes:
    """Sum of the bytes autograd saves for backward while active (activation memory of one step)."""

    def __init__(self) -> None:
        self.total = 0

    def pack(self, t: torch.Tensor) -> torch.Tensor:
        self.total += t.numel() * t.element_size()
        return t

    @staticmethod
    def unpack(t: torch.Tensor) -> torch.Tensor:
        return t


def bench_one(
    cfg: BenchConfig, kind: str, tokenizer: Path, dataset: Path, towers: list[str], lm: str
) -> dict:
    """Train-step and inference measurements of one tokenizer's policy."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_salt.policies.salt_minivla import SaltMinivlaConfig

    torch.manual_seed(cfg.seed)
    prompt = cfg.prompt_template or (
        None if cfg.lm_backbone else "What action should the robot take to {instruction}?"
    )
    pcfg = SaltMinivlaConfig(
        action_tokenizer=str(tokenizer),
        vision_backbones=towers,
        lm_backbone=lm,
        device=cfg.device,
        dtype=cfg.dtype,
        freeze_vision_backbone=cfg.freeze_vision_backbone,
        **({"prompt_template": prompt} if prompt else {}),
    )
    meta = LeRobotDatasetMetadata("local/bench_policy", root=dataset)
    policy = make_policy(pcfg, ds_meta=meta)
    pre, _ = make_pre_post_processors(pcfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(
        "local/bench_policy", root=dataset, delta_timestamps=resolve_delta_timestamps(pcfg, meta)
    )
    loader = torch.utils.data.DataLoader(
        ds, batch_size=cfg.batch_size, shuffle=True, generator=torch.Generator().manual_seed(cfg.seed)
    )
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=cfg.lr)
    autocast = torch.autocast(
        device_type=torch.device(cfg.device).type, dtype=torch.bfloat16, enabled=pcfg.dtype == "bfloat16"
    )
    cuda = torch.device(cfg.device).type == "cuda"
    clock = time.perf_counter if cuda else time.process_time
    step_times, saved = [], _SavedBytes()
    policy.train()
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    for i, batch in zip(range(cfg.warmup_steps + cfg.train_steps), loader, strict=False):
        batch = pre(batch)
        if cuda:
            torch.cuda.synchronize()
        start = clock()
        hooks = (
            torch.autograd.graph.saved_tensors_hooks(saved.pack, saved.unpack) if i == 0 else nullcontext()
        )
        with hooks, autocast:
            loss, _ = policy.forward(batch)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        if cuda:
            torch.cuda.synchronize()
        if i >= cfg.warmup_steps:
            step_times.append(clock() - start)
    policy.eval()
    latencies, steps = [], []
    frames = torch.linspace(0, len(ds) - 1, cfg.latency_calls + 1).long().tolist()
    for j, idx in enumerate(frames):
        batch = pre(torch.utils.data.default_collate([ds[idx]]))
        policy.reset()
        if cuda:
            torch.cuda.synchronize()
        start = clock()
        policy.predict_action_chunk(batch)
        if cuda:
            torch.cuda.synchronize()
        if j > 0:  # the first call warms up
            latencies.append(clock() - start)
            steps.append(policy.last_decode_steps)
    tok = policy.action_tokenizer
    return {
        "tokenizer": kind,
        "vocab": tok.vocab_size,
        "tokens_per_chunk": float(tok.tokens_per_chunk),
        # The tokenizer's declared stop rule, not its family name: a variable number of ids per chunk (FAST).
        "variable_length": tok.stop_rule is not None,
        "lm_steps_per_chunk": statistics.mean(steps),
        "latency_ms": 1e3 * statistics.median(latencies),
        "train_step_ms": 1e3 * statistics.median(step_times),
        "memory_mb": (torch.cuda.max_memory_allocated() if cuda else saved.total) / 2**20,
        "memory_kind": "cuda peak" if cuda else "saved activations",
        "params_m": sum(p.numel() for p in policy.parameters()) / 1e6,
        "trainable_params_m": sum(p.numel() for p in policy.get_optim_params()) / 1e6,
        "params_by_part": {
            name: sum(p.numel() for p in part.parameters())
            for name, part in [*policy.model.named_children(), ("action_tokenizer", tok)]
        },
        "lm_rows": {"start": policy.model.action_vocab.start, "end": policy.model.action_vocab.end},
        "prompt_tokens": int(batch["observation.language.attention_mask"].sum(dim=1).max()),  # last call's
    }


def markdown(rows: list[dict], cfg: BenchConfig) -> str:
    """The results as a Markdown table."""
    mem = rows[0]["memory_kind"] if rows else ""
    timing = (
        "wall time" if torch.device(cfg.device).type == "cuda" else f"CPU time on {cfg.threads} thread(s)"
    )
    lines = [
        f"salt_minivla on {cfg.device} ({cfg.dtype}; {timing}), batch {cfg.batch_size} for training, 1 for "
        f"latency; {rows[0]['params_m']:.1f} M parameters with the first tokenizer"
        if rows
        else "",
        "",
        f"| tokenizer | vocab | tokens/chunk | LM steps/chunk | latency/chunk (ms) | train step (ms) | memory, {mem} (MB) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['tokenizer']} | {r['vocab']} | {r['tokens_per_chunk']:.1f} | {r['lm_steps_per_chunk']:.1f} | "
            f"{r['latency_ms']:.1f} | {r['train_step_ms']:.1f} | {r['memory_mb']:.1f} |"
        )
    fit = per_step_cost(rows)
    if fit is not None:
        prefix, step = fit
        lines += [
            "",
            f"Fit over the fixed-length rows: latency = {prefix:.1f} ms (patches + prompt) + {step:.2f} ms per LM step.",
        ]
        for r in rows:
            if r["variable_length"]:
                lines.append(
                    f"FAST at its data rate ({r['tokens_per_chunk']:.1f} tokens/chunk) would take "
                    f"{prefix + step * r['tokens_per_chunk']:.1f} ms; the policy measured here emitted "
                    f"{r['lm_steps_per_chunk']:.1f} tokens/chunk after {cfg.warmup_steps + cfg.train_steps} training steps."
                )
    return "\n".join(lines) + "\n"


def per_step_cost(rows: list[dict]) -> tuple[float, float] | None:
    """Least-squares ``latency = prefix + step * LM steps`` over the fixed-length tokenizers (Bin, VQ-VAE)."""
    pts = [(r["lm_steps_per_chunk"], r["latency_ms"]) for r in rows if not r["variable_length"]]
    if len({x for x, _ in pts}) < 2:
        return None
    mx, my = statistics.mean(x for x, _ in pts), statistics.mean(y for _, y in pts)
    step = sum((x - mx) * (y - my) for x, y in pts) / sum((x - mx) ** 2 for x, _ in pts)
    return my - step * mx, step


@draccus.wrap()
def main(cfg: BenchConfig) -> None:
    """Build everything, measure each tokenizer, write and print the table."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import lerobot_salt  # noqa: F401  (registers the policy, the steps and the tokenizers)

    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    dataset = build_dataset(cfg)
    tokenizers = build_tokenizers(cfg, dataset)
    towers, lm = build_backbones(cfg)
    rows = []
    for kind in cfg.tokenizers:
        logger.info("benchmarking %s", kind)
        rows.append(bench_one(cfg, kind, tokenizers[kind], dataset, towers, lm))
    table = markdown(rows, cfg)
    (cfg.output_dir / "bench_policy.md").write_text(table)
    (cfg.output_dir / "bench_policy.json").write_text(json.dumps(rows, indent=2))
    print(table)


if __name__ == "__main__":
    main()
