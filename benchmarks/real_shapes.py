"""The default architectures once, with random weights: parameter counts, peak memory and step times.

Nothing at the default sizes had ever run before this script. It builds miniVLA's backbones from their configs
(``benchmarks/shapes.py``: DINOv2-L/14 with 4 registers + SigLIP So400m/14 at 224 px, Qwen2.5-0.5B's Qwen2
config with its 151,936-row vocabulary; random weights, no download), then, on the same code paths as
``bench_policy.py`` and ``bench_salt.py``:

1. per tokenizer family (Bin, FAST, VQ-VAE; fitted / trained on a small synthetic dataset by the tokenizer
   CLI), a ``salt_minivla`` built through LeRobot's factories, one AdamW training step
   (``bench_policy.bench_one``: forward + backward + step) and one constrained chunk decode after a warm-up
   call (``predict_action_chunk``; the action rows, e.g. 7 x 256 for the VQ-VAE, are appended after the LM's
   151,936 rows);
2. SALT tokenizer steps aligned through a frozen random LM of Qwen2.5-0.5B's shape at latent 896, next to the
   plain VQ-VAE step (``bench_salt.py``, each mode in its own process).

Towers are frozen by default (``--freeze_vision_backbone``) so that training fits a 24 GiB machine: the policy
holds 1.25 B parameters, and fine-tuning all of them with AdamW needs ~20 GB for weights, gradients and
moments alone. The real-shape run (CPU, ~15 GB peak, several minutes; run it once, alone)::

    nice -n 19 /usr/bin/time -v .venv/bin/python benchmarks/real_shapes.py --threads=2 \\
        --output_dir=outputs/real_shapes

and the same code at test size (seconds; ``tests/benchmarks/test_real_shapes.py`` runs it)::

    .venv/bin/python benchmarks/real_shapes.py --shapes=tiny --output_dir=outputs/real_shapes_tiny

CPU times are process CPU time on ``--threads`` threads (``bench_policy``'s convention); ``peak_rss_mb`` is the
process's peak resident memory after each stage (cumulative: the maximum so far). Writes
``<output_dir>/real_shapes.json`` and ``.md``.
"""

import json
import logging
import os
import resource
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling benchmarks, also when imported

import bench_policy  # noqa: E402
import shapes as shapes_lib  # noqa: E402

logger = logging.getLogger("real_shapes")
BENCH_SALT = Path(__file__).resolve().parent / "bench_salt.py"


@dataclass
class RealShapesConfig:
    # Where the backbones, the dataset, the tokenizers and the results go (reused across runs when present).
    output_dir: Path = Path("outputs/real_shapes")
    # Backbone shapes: "real" (miniVLA's) or "tiny" (the same architectures, test size).
    shapes: str = "real"
    # Tokenizer families of the policy stage.
    tokenizers: list[str] = field(default_factory=lambda: ["bin", "fast", "vqvae"])
    # Policy stage: samples per training step; frozen vision towers (to fit 24 GiB); training steps timed
    # (after warmup_steps untimed ones); decode calls timed after one warm-up call.
    batch_size: int = 2
    freeze_vision_backbone: bool = True
    warmup_steps: int = 0
    train_steps: int = 1
    latency_calls: int = 1
    # Synthetic dataset the tokenizers are fitted on and the batches come from (frames at the towers' size).
    num_episodes: int = 40
    # VQ-VAE training steps of its tokenizer artifact (its quality is not what is measured).
    vqvae_steps: int = 20
    # SALT stage: timed steps (after one warm-up step), episodes per step, episodes to draw from.
    salt_steps: int = 3
    salt_batch_size: int = 8
    salt_episodes: int = 64
    # Device and compute dtype ("float32" on a CPU; "bfloat16" for a GPU).
    device: str = "cpu"
    dtype: str = "float32"
    # CPU threads for torch.
    threads: int = 2
    seed: int = 0


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench_config(cfg: RealShapesConfig, towers: list[str], lm: str) -> bench_policy.BenchConfig:
    """The ``bench_policy`` settings of the policy stage (dataset frames at the towers' input size)."""
    shapes = shapes_lib.get_shapes(cfg.shapes)
    return bench_policy.BenchConfig(
        output_dir=cfg.output_dir,
        tokenizers=list(cfg.tokenizers),
        num_episodes=cfg.num_episodes,
        dataset_image_size=shapes.image_size,
        vision_backbones=towers,
        lm_backbone=lm,
        batch_size=cfg.batch_size,
        warmup_steps=cfg.warmup_steps,
        train_steps=cfg.train_steps,
        lr=2e-5,  # the policy's preset (OpenVLA / miniVLA)
        latency_calls=cfg.latency_calls,
        vqvae_steps=cfg.vqvae_steps,
        freeze_vision_backbone=cfg.freeze_vision_backbone,
        device=cfg.device,
        dtype=cfg.dtype,
        threads=cfg.threads,
        seed=cfg.seed,
    )


def policy_stage(cfg: RealShapesConfig, towers: list[str], lm: str) -> list[dict]:
    """``bench_policy.bench_one`` per tokenizer family, with wall time and peak memory after each."""
    bcfg = bench_config(cfg, towers, lm)
    dataset = bench_policy.build_dataset(bcfg)
    tokenizers = bench_policy.build_tokenizers(bcfg, dataset)
    rows = []
    for kind in cfg.tokenizers:
        logger.info("policy stage: %s", kind)
        start = time.perf_counter()
        row = bench_policy.bench_one(bcfg, kind, tokenizers[kind], dataset, towers, lm)
        row["wall_s"] = time.perf_counter() - start
        row["peak_rss_mb"] = peak_rss_mb()
        logger.info("%s", row)
        rows.append(row)
    return rows


def salt_stage(cfg: RealShapesConfig, lm: str) -> dict:
    """``bench_salt.py`` (VQ-VAE vs SALT steps, each mode in its own process) on the LM of ``lm``."""
    width = shapes_lib.get_shapes(cfg.shapes).lm["hidden_size"]  # SALT's latent is the LM width (896)
    cmd = [
        sys.executable, str(BENCH_SALT), f"--lm={lm}", f"--latent_dim={width}", f"--steps={cfg.salt_steps}",
        "--warmup=1", f"--batch_size={cfg.salt_batch_size}", f"--episodes={cfg.salt_episodes}",
        f"--device={cfg.device}", f"--threads={cfg.threads}",
    ]  # fmt: skip
    logger.info("SALT stage: %s", " ".join(cmd))
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env={**os.environ})
    if proc.returncode:
        sys.stderr.write(proc.stderr[-4000:])
        raise SystemExit(f"bench_salt.py failed with exit code {proc.returncode}")
    out = json.loads(proc.stdout[proc.stdout.index("{") :])
    out["wall_s"] = time.perf_counter() - start
    salt = out["salt"]
    salt["lm_tokens_per_s"] = salt["lm_tokens_per_step"] / salt["seconds_per_step"]
    return out


def markdown(result: dict) -> str:
    """The results as Markdown: parameter counts, the policy table, the SALT line."""
    c = result["config"]
    counts = result["backbone_params"]
    cuda = c["device"].startswith("cuda")
    clock = "wall time" if cuda else f"CPU time on {c['threads']} thread(s)"
    memory = result["policy"][0]["memory_kind"] if result["policy"] else ""
    lines = [
        f"Shapes `{c['shapes']}` on {c['device']} ({c['dtype']}; {clock}); backbones: "
        + ", ".join(f"{k} {v / 1e6:.1f} M" for k, v in counts.items())
        + f"; built in {result['build_s']:.0f} s. Policy batch {c['batch_size']}, towers "
        + ("frozen" if c["freeze_vision_backbone"] else "trained")
        + ".",
        "",
        "| tokenizer | action rows (LM ids) | policy params (M) | trainable (M) | prompt tokens | LM steps/chunk "
        f"| train step (s) | decode/chunk (s) | {memory} (MB) | peak RSS so far (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["policy"]:
        rows = r["lm_rows"]
        lines.append(
            f"| {r['tokenizer']} | {rows['end'] - rows['start']} ({rows['start']}..{rows['end'] - 1}) | "
            f"{r['params_m']:.1f} | {r['trainable_params_m']:.1f} | {r['prompt_tokens']} | "
            f"{r['lm_steps_per_chunk']:.0f} | {r['train_step_ms'] / 1e3:.2f} | {r['latency_ms'] / 1e3:.2f} | "
            f"{r['memory_mb']:.0f} | {r['peak_rss_mb']:.0f} |"
        )
    s = result.get("salt")
    if s:
        v, a = s["vqvae"], s["salt"]
        kind = "peak CUDA memory" if cuda else "peak RSS"
        lines += [
            "",
            f"SALT (latent {c['salt_latent']}, batch {c['salt_batch_size']} episodes, wall time): "
            f"{a['seconds_per_step']:.3f} s/step vs VQ-VAE {v['seconds_per_step']:.4f} s/step "
            f"({s['salt_over_vqvae_time']:.0f}x), {a['lm_tokens_per_step']:.0f} LM tokens/step "
            f"({a['lm_tokens_per_s']:.3g}/s), {kind} {a['peak_memory_mb']:.0f} MB (VQ-VAE "
            f"{v['peak_memory_mb']:.0f} MB).",
        ]
    return "\n".join(lines) + "\n"


def start_result(cfg: RealShapesConfig) -> tuple[dict, shapes_lib.Shapes]:
    """Set the threads, make ``output_dir``; the result's first entries (the config, the torch version)."""
    import lerobot_salt  # noqa: F401  (registers the policy, the steps and the tokenizers)

    shapes = shapes_lib.get_shapes(cfg.shapes)
    torch.set_num_threads(cfg.threads)
    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    result: dict = {"config": {**asdict(cfg), "output_dir": str(cfg.output_dir)}, "torch": torch.__version__}
    result["config"]["salt_latent"] = shapes.lm["hidden_size"]
    return result, shapes


def build_backbones(cfg: RealShapesConfig, shapes: shapes_lib.Shapes, result: dict) -> tuple[list[str], str]:
    """The random-weight towers and LM (reused when saved); their parameter counts and build time go in result."""
    result["backbone_params"] = shapes_lib.parameter_counts(shapes)
    start = time.perf_counter()
    towers, lm = shapes_lib.build_backbones(shapes, cfg.output_dir / f"backbones_{shapes.name}", cfg.seed)
    result["build_s"] = time.perf_counter() - start
    return towers, lm


def run(cfg: RealShapesConfig) -> dict:
    """Build the backbones, run both stages, write ``real_shapes.json`` / ``.md`` and return the results."""
    result, shapes = start_result(cfg)
    towers, lm = build_backbones(cfg, shapes, result)
    result["policy"] = policy_stage(cfg, towers, lm) if cfg.tokenizers else []
    result["salt"] = salt_stage(cfg, lm) if cfg.salt_steps > 0 else None
    result["peak_rss_mb"] = peak_rss_mb()
    (cfg.output_dir / "real_shapes.json").write_text(json.dumps(result, indent=1))
    (cfg.output_dir / "real_shapes.md").write_text(markdown(result))
    return result


@draccus.wrap()
def main(cfg: RealShapesConfig) -> None:
    """Run and print the Markdown summary."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    print(markdown(run(cfg)))


if __name__ == "__main__":
    main()
