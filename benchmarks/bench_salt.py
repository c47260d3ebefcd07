"""SALT training throughput and peak memory next to VQ-VAE-only training of the same tokenizer, same batches.

Each mode runs in its own fresh process (so peak memory is that mode's alone) over the same batches of
synthetic episodes (``lerobot_salt.data.synthetic.generate_episode``, 20-60 frames, real instructions): a full
training step each time (collate + forward + backward + AdamW step), after warm-up steps. CPU, the small LM
(a random Qwen2 of width ``--latent_dim`` unless ``--lm`` names one)::

    .venv/bin/python benchmarks/bench_salt.py --latent_dim=64 --steps=40 --batch_size=32

GPU, the frozen LM with Qwen2.5-0.5B's shape (896 wide, 24 layers, vocab 151,936; randomly initialised, bf16,
no download), reporting model FLOPs utilisation as well::

    .venv/bin/python benchmarks/bench_salt.py --qwen05b-shape --device=cuda --steps=30 --batch_size=64

Prints one JSON object: per mode episodes/s, chunks/s, seconds per step, peak memory (CUDA: max allocated;
CPU: peak RSS of the process) and, for SALT, LM tokens per step, model FLOPs per step and MFU on a known GPU.
FLOPs count the frozen LM's forward (2 N per token) plus the backward to its *inputs* only (another 2 N per
token: no weight gradients are formed), attention (4 S^2 H per layer forward, the same backward) and the LM head
on target tokens only; the tokenizer's FLOPs are negligible and left out.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from shapes import QWEN25_05B  # a sibling: benchmarks/ is sys.path[0] when this runs as a script

# Dense bf16 peak (TFLOP/s) of GPUs we quote MFU for.
PEAK_BF16_TFLOPS = {"H100": 989.0, "H200": 989.0, "A100": 312.0}
# Qwen2.5-0.5B's shape (benchmarks/shapes.py holds the whole config), in tiny_qwen2_config's arguments.
QWEN05B = {
    k: QWEN25_05B[k]
    for k in ("hidden_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
              "intermediate_size", "vocab_size", "max_position_embeddings")
}  # fmt: skip


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--lm", default=None, help="LM directory or hub id (default: a random Qwen2 of latent width)"
    )
    p.add_argument("--qwen05b-shape", action="store_true", help="random LM of Qwen2.5-0.5B's shape, bf16")
    p.add_argument("--latent_dim", type=int, default=64, help="tokenizer latent = LM hidden size")
    p.add_argument("--lm_layers", type=int, default=2, help="layers of the default random small LM")
    p.add_argument("--episodes", type=int, default=256, help="synthetic episodes to draw batches from")
    p.add_argument("--batch_size", type=int, default=32, help="episodes per step")
    p.add_argument("--steps", type=int, default=40, help="timed steps")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--only", choices=["vqvae", "salt"], default=None, help=argparse.SUPPRESS)
    p.add_argument("--lm_dir", default=None, help=argparse.SUPPRESS)
    return p.parse_args()


def make_episodes(n: int):
    from lerobot_salt.data.synthetic import SyntheticConfig, episode_rng, episode_verbs, generate_episode
    from lerobot_salt.tokenizers.chunking import Episode

    cfg = SyntheticConfig(num_episodes=max(n, 90))
    verbs = episode_verbs(cfg)[:n]
    out = []
    for i, v in enumerate(verbs):
        ep = generate_episode(episode_rng(0, i), v, cfg, render=False)
        out.append(Episode(index=i, actions=ep["action"], task=ep["task"]))
    return out


def build_lm_dir(args, texts: list[str], out: Path) -> Path:
    """A randomly initialised Qwen2 (the small one, or Qwen2.5-0.5B's shape) saved as an HF directory."""
    from transformers import Qwen2ForCausalLM

    from lerobot_salt.lm.builder import tiny_qwen2_config, train_text_tokenizer

    tok = train_text_tokenizer(texts, vocab_size=512)
    if args.qwen05b_shape:  # the real embedding / head size; the BPE ids used are a subset
        shape = {k: v for k, v in QWEN05B.items() if k != "vocab_size"}
        cfg = tiny_qwen2_config(QWEN05B["vocab_size"], eos_token_id=tok.eos_token_id, **shape)
    else:
        cfg = tiny_qwen2_config(
            len(tok), hidden_size=args.latent_dim, num_hidden_layers=args.lm_layers, intermediate_size=4 * args.latent_dim,
            eos_token_id=tok.eos_token_id,
        )  # fmt: skip
    torch.manual_seed(0)
    Qwen2ForCausalLM(cfg).save_pretrained(out)
    tok.save_pretrained(out)
    return out


def lm_flops(lm, inputs, n_targets: int) -> float:
    """Model FLOPs of one frozen-LM forward + input-only backward over a padded batch (module docstring)."""
    c = lm.config
    e, s, h = inputs.inputs_embeds.shape
    body = sum(p.numel() for n, p in lm.named_parameters() if "embed_tokens" not in n and "lm_head" not in n)
    matmul = 2 * body * e * s
    attention = 4 * c.num_hidden_layers * e * s * s * h
    head = 2 * h * c.vocab_size * n_targets
    return 2.0 * (matmul + attention + head)  # forward + backward to the inputs (same cost, no dW)


def run_mode(args) -> dict:
    from lerobot_salt.lm.soft_prefix import build_prefixed_inputs, load_frozen_lm
    from lerobot_salt.tokenizers import compute_action_stats
    from lerobot_salt.tokenizers.chunking import collate_episodes
    from lerobot_salt.tokenizers.salt import AlignConfig, SaltConfig, SaltObjective

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    episodes = make_episodes(args.episodes)
    stats = compute_action_stats(np.concatenate([ep.actions for ep in episodes]))
    hidden = QWEN05B["hidden_size"] if args.qwen05b_shape else args.latent_dim
    cfg = SaltConfig(
        latent_dim=hidden,
        align=AlignConfig(lm=args.lm_dir, dtype="bfloat16" if args.qwen05b_shape else "auto"),
    )
    torch.manual_seed(0)
    tok = cfg.vqvae_config().build(stats)
    if args.only == "salt":
        dtype = "bfloat16" if args.qwen05b_shape else "auto"
        lm, text_tok = load_frozen_lm(args.lm_dir, dtype, device)
        objective = SaltObjective(tok, cfg.align, lm, text_tok)
    else:
        objective = cfg.vqvae_config().make_objective(tok, episodes)  # the VQ-VAE's own objective
    objective.to(device).train()
    params = [p for p in objective.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-3)
    rng = np.random.default_rng(0)
    batches = [
        collate_episodes(
            [episodes[i] for i in rng.choice(len(episodes), args.batch_size, replace=False)], stats, 8
        )
        for _ in range(args.warmup + args.steps)
    ]
    cuda = device.type == "cuda"

    def step(batch):
        loss, _ = objective(batch.to(device))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for b in batches[: args.warmup]:
        step(b)
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    for b in batches[args.warmup :]:
        step(b)
    if cuda:
        torch.cuda.synchronize()
    seconds = time.perf_counter() - t0
    timed = batches[args.warmup :]
    n_chunks = sum(b.num_chunks for b in timed)
    out = {
        "mode": args.only,
        "seconds_per_step": seconds / args.steps,
        "episodes_per_s": args.steps * args.batch_size / seconds,
        "chunks_per_s": n_chunks / seconds,
        "peak_memory_mb": (
            torch.cuda.max_memory_allocated() / 2**20
            if cuda
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        ),
    }
    if args.only == "salt":
        flops, tokens = 0.0, 0
        with torch.no_grad():
            for b in timed:
                b = b.to(device)
                from lerobot_salt.tokenizers.salt import prefix_slots

                index, mask, _ = prefix_slots(b, cfg.align.max_chunks)
                tgt = objective.frozen.targets(b.tasks)
                prefix = torch.zeros(*index.shape, hidden, device=device)
                inputs = build_prefixed_inputs(
                    objective.frozen.lm.get_input_embeddings(), prefix, mask, objective.frozen.prompt_ids,
                    tgt.ids, tgt.mask,
                )  # fmt: skip
                flops += lm_flops(objective.frozen.lm, inputs, int(tgt.mask.sum()))
                tokens += int(inputs.attention_mask.sum())
        out["lm_tokens_per_step"] = tokens / args.steps
        out["model_tflops_per_step"] = flops / args.steps / 1e12
        out["model_tflops_per_s"] = flops / seconds / 1e12
        if cuda:
            name = torch.cuda.get_device_name()
            peak = next((v for k, v in PEAK_BF16_TFLOPS.items() if k in name), None)
            out["gpu"] = name
            out["mfu"] = out["model_tflops_per_s"] / peak if peak else None
    return out


def main() -> None:
    args = parse()
    if args.only is not None:
        print(json.dumps(run_mode(args)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        lm_dir = args.lm
        if lm_dir is None:
            texts = [ep.task for ep in make_episodes(min(args.episodes, 200))]
            lm_dir = str(build_lm_dir(args, texts, Path(tmp) / "lm"))
        results = {}
        for mode in ("vqvae", "salt"):
            cmd = [sys.executable, __file__, *sys.argv[1:], f"--only={mode}", f"--lm_dir={lm_dir}"]
            env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "TQDM_DISABLE": "1"}
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
            if proc.returncode:
                sys.stderr.write(proc.stderr[-4000:])
                raise SystemExit(f"{mode} run failed with exit code {proc.returncode}")
            results[mode] = json.loads(proc.stdout.strip().splitlines()[-1])
    results["salt_over_vqvae_time"] = (
        results["salt"]["seconds_per_step"] / results["vqvae"]["seconds_per_step"]
    )
    results["config"] = {k: v for k, v in vars(args).items() if k not in ("only", "lm_dir")}
    results["torch"] = torch.__version__
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
