r"""Tokenizer benchmark: rate, held-out reconstruction and CPU throughput of Bin, FAST and the residual VQ-VAE.

Every tokenizer is fitted / trained on the same 90% of the episodes (by-episode split, seed 42) and scored
on the same held-out chunks: tokens per chunk, bits per timestep, held-out reconstruction L1 (normalized
units, encode -> decode through the real token path), and encode / decode throughput in chunks/s at batch
1024 on the CPU. The VQ-VAEs are trained with the real training loop (``lerobot_salt.tokenizers.training``).

    python benchmarks/bench_tokenizers.py --root=outputs/synthetic_bridge --repo_id=local/synthetic_bridge \\
        --vqvae_steps=1500 --latent_dims='[64,896]' --threads=1 --output=benchmarks/results/tokenizers.md

prints a markdown table (also written to ``--output``, with the raw numbers in a ``.json`` beside it).
"""

import json
import logging
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
import torch

from lerobot_salt.tokenizers import ActionTokenizer, BinConfig, FastConfig, VQVAEConfig
from lerobot_salt.tokenizers.chunking import collate_episodes, load_episodes, split_episodes
from lerobot_salt.tokenizers.normalization import compute_action_stats
from lerobot_salt.tokenizers.training import (
    TokenizerDatasetConfig,
    TrainTokenizerConfig,
    evaluate_reconstruction,
    run,
)

logger = logging.getLogger("bench_tokenizers")


@dataclass
class BenchConfig:
    # Dataset directory (a LeRobotDataset v3.0; default: the synthetic dataset of `lerobot-salt-make-dataset`).
    root: str = "outputs/synthetic_bridge"
    # Dataset repo id.
    repo_id: str = "local/synthetic_bridge"
    # Training steps of each VQ-VAE (episodes per step: vqvae_batch_size).
    vqvae_steps: int = 1500
    # Episodes per VQ-VAE training step.
    vqvae_batch_size: int = 32
    # VQ-VAE latent widths to benchmark (64: the demo's width; 512: miniVLA; 896: SALT's Qwen2.5-0.5B width).
    latent_dims: list[int] = field(default_factory=lambda: [64, 896])
    # Already trained VQ-VAE artifacts to score instead of (or besides) training (output_dir/tokenizer dirs).
    vqvae_paths: list[str] = field(default_factory=list)
    # FAST rate target, tokens per 8-step chunk (the SALT paper's rate match).
    fast_tokens_per_chunk: float = 7.0
    # Chunks per encode / decode call in the throughput measurement.
    batch: int = 1024
    # Minimum seconds of timed calls per measurement (at least 3 calls).
    min_time_s: float = 1.0
    # torch CPU threads of the throughput measurement (training runs on 1 thread: tiny matmuls only lose
    # to OpenMP synchronisation on a shared machine).
    threads: int = 2
    # Markdown output file (a .json with the raw numbers is written beside it); None: stdout only.
    output: str | None = None


def throughput(fn, n_chunks: int, min_time_s: float) -> float:
    """Chunks per second of ``fn()`` (median call time over >= 3 calls spanning >= ``min_time_s``)."""
    fn()  # warm-up
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < 3 or time.perf_counter() - start < min_time_s:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n_chunks / statistics.median(times)


def score(name: str, tok: ActionTokenizer, held, cfg: BenchConfig) -> dict:
    """Rate, held-out L1 and throughput of one tokenizer."""
    tok = tok.cpu().eval()
    scores = evaluate_reconstruction(tok, held)
    reps = -(-cfg.batch // held.num_chunks)
    x = held.chunks.repeat(reps, 1, 1)[: cfg.batch]  # (batch, T, D) real held-out chunks
    enc = tok.encode(x)
    torch.set_num_threads(cfg.threads)
    with torch.inference_mode():
        enc_rate = throughput(lambda: tok.encode(x), cfg.batch, cfg.min_time_s)
        dec_rate = throughput(lambda: tok.decode(enc.ids, enc.mask), cfg.batch, cfg.min_time_s)
    row = {
        "tokenizer": name,
        "vocab": tok.vocab_size,
        "tokens_per_chunk": scores["tokens_per_chunk"],
        "bits_per_timestep": scores["bits_per_timestep"],
        "heldout_l1": scores["l1"],
        "valid_fraction": scores["valid_fraction"],
        "encode_chunks_per_s": enc_rate,
        "decode_chunks_per_s": dec_rate,
    }
    logger.info("%s", row)
    return row


def train_vqvae(cfg: BenchConfig, latent_dim: int, work: Path) -> ActionTokenizer:
    """Train a default (miniVLA-shaped) VQ-VAE of the given width with the real training loop."""
    out = work / f"vqvae_{latent_dim}"
    train_cfg = TrainTokenizerConfig(
        dataset=TokenizerDatasetConfig(repo_id=cfg.repo_id, root=cfg.root),
        tokenizer=VQVAEConfig(latent_dim=latent_dim),
        output_dir=out,
        steps=cfg.vqvae_steps,
        batch_size=cfg.vqvae_batch_size,
        log_freq=max(cfg.vqvae_steps // 5, 1),
        eval_freq=0,
        save_freq=0,
    )
    torch.set_num_threads(1)
    run(train_cfg)
    return ActionTokenizer.from_pretrained(out / "tokenizer")


def markdown(rows: list[dict], cfg: BenchConfig, n_chunks: int) -> str:
    lines = [
        f"Held-out: {n_chunks} chunks of `{cfg.repo_id}`; throughput at batch {cfg.batch}, CPU, "
        f"{cfg.threads} threads.",
        "",
        "| tokenizer | vocab | tokens/chunk | bits/timestep | held-out L1 | encode chunks/s | decode chunks/s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['tokenizer']} | {r['vocab']} | {r['tokens_per_chunk']:.2f} | {r['bits_per_timestep']:.2f} | "
            f"{r['heldout_l1']:.4f} | {r['encode_chunks_per_s']:,.0f} | {r['decode_chunks_per_s']:,.0f} |"
        )
    return "\n".join(lines)


@draccus.wrap()
def main(cfg: BenchConfig) -> list[dict]:
    # force: an imported library may already have installed a WARNING-level root handler.
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", force=True
    )
    episodes = load_episodes(cfg.repo_id, cfg.root)
    train_idx, val_idx = split_episodes([e.index for e in episodes], 0.1, 42)
    by_index = {e.index: e for e in episodes}
    train = [by_index[i] for i in train_idx]
    val = [by_index[i] for i in val_idx]
    stats = compute_action_stats(np.concatenate([e.actions for e in train]))
    train_chunks = collate_episodes(train, stats, 8).chunks
    held = collate_episodes(val, stats, 8)
    logger.info("%d train / %d held-out episodes, %d held-out chunks", len(train), len(val), held.num_chunks)

    rows = [score("bin (256 bins)", BinConfig().build(stats).fit(train_chunks), held, cfg)]
    fast = FastConfig(target_tokens_per_chunk=cfg.fast_tokens_per_chunk).build(stats).fit(train_chunks)
    rows.append(score(f"fast (rate-matched ~{cfg.fast_tokens_per_chunk:g} tokens)", fast, held, cfg))
    with tempfile.TemporaryDirectory(prefix="bench_vqvae_") as work:
        for d in cfg.latent_dims:
            rows.append(
                score(
                    f"vqvae latent {d} ({cfg.vqvae_steps} steps)", train_vqvae(cfg, d, Path(work)), held, cfg
                )
            )
    for path in cfg.vqvae_paths:
        tok = ActionTokenizer.from_pretrained(path)
        rows.append(score(f"{tok.config.type} {path}", tok, held, cfg))
    table = markdown(rows, cfg, held.num_chunks)
    print(table)
    if cfg.output:
        out = Path(cfg.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(table + "\n")
        out.with_suffix(".json").write_text(
            json.dumps({"config": draccus.encode(cfg), "rows": rows}, indent=2)
        )
    return rows


if __name__ == "__main__":
    main()
