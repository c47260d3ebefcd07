"""GPU readiness: the default-shape measurements a CUDA machine should give, in one command (< 10 minutes).

Three stages, on the code paths of the other benchmarks and on the random-weight backbones of
``benchmarks/shapes.py`` (DINOv2-L/14-reg4 + SigLIP So400m/14 at 224 px, Qwen2.5-0.5B's shape; no download):

1. ``salt``: SALT tokenizer steps through a frozen random LM of Qwen2.5-0.5B's shape (bf16 on the GPU) next to
   the plain VQ-VAE step (``bench_salt.py``): seconds per step of each and their ratio, LM tokens/s, model
   TFLOP/s and MFU of the LM, peak CUDA memory;
2. ``policy``: ``salt_minivla`` training steps (towers fine-tuned, as miniVLA; bf16 autocast) and per-chunk
   decode latency for Bin, FAST and VQ-VAE (``bench_policy.bench_one`` via ``real_shapes.policy_stage``),
   with the CUDA allocator's peak;
3. ``simpler``: one SimplerEnv episode rendered on the GPU (``bench_simpler.time_task``; the physics stays on
   ManiSkill's CPU backend, which is what ``lerobot_salt.envs.simpler`` builds).

On a GPU machine::

    .venv/bin/python benchmarks/gpu_suite.py --output_dir=outputs/gpu_suite \\
        --asset_dir=../shared/assets/maniskill

The same code runs at test size on a CPU (``tests/benchmarks/test_real_shapes.py`` runs it)::

    .venv/bin/python benchmarks/gpu_suite.py --shapes=tiny --device=cpu --dtype=float32 --stages=[salt,policy]

Writes ``<output_dir>/gpu_suite.json`` and ``.md`` (the policy and SALT parts in ``real_shapes.py``'s table),
with each stage's wall time; it warns when the whole suite passed 10 minutes. No GPU figure has been measured
yet (no GPU was available to the project when this was written).
"""

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import real_shapes  # a sibling: benchmarks/ is sys.path[0] when this runs as a script
import torch

logger = logging.getLogger("gpu_suite")
STAGES = ("salt", "policy", "simpler")
BUDGET_S = 600.0  # the suite's target wall time on a GPU machine


@dataclass
class GpuSuiteConfig(real_shapes.RealShapesConfig):
    # Stages to run, in order: salt, policy, simpler.
    stages: list[str] = field(default_factory=lambda: list(STAGES))
    output_dir: Path = Path("outputs/gpu_suite")
    device: str = "cuda"
    dtype: str = "bfloat16"
    # Policy stage on a GPU: the towers are fine-tuned (miniVLA), a larger batch, more timed steps and calls.
    freeze_vision_backbone: bool = False
    batch_size: int = 8
    warmup_steps: int = 2
    train_steps: int = 10
    latency_calls: int = 5
    vqvae_steps: int = 200
    # SALT stage (bench_salt.py's GPU recipe).
    salt_steps: int = 20
    salt_batch_size: int = 64
    salt_episodes: int = 256
    # CPU threads of the CPU-side work (dataset, tokenizer fitting; the whole run on a CPU).
    threads: int = 4
    # SimplerEnv stage: task, episodes, render backend (gpu | cpu | auto) and ManiSkill assets.
    simpler_task: str = "carrot"
    simpler_episodes: int = 1
    render_backend: str = "gpu"
    asset_dir: str | None = None

    def __post_init__(self) -> None:
        unknown = [s for s in self.stages if s not in STAGES]
        if unknown:
            raise ValueError(f"unknown stages {unknown}; choose from {list(STAGES)}")


def simpler_stage(cfg: GpuSuiteConfig) -> dict:
    """``bench_simpler.time_task`` on one task: env build, reset and steps/s with the chosen renderer."""
    import bench_simpler
    import numpy as np

    bcfg = bench_simpler.BenchConfig(
        task=cfg.simpler_task,
        episodes=cfg.simpler_episodes,
        render_backend=cfg.render_backend,
        asset_dir=cfg.asset_dir,
    )
    return bench_simpler.time_task(cfg.simpler_task, bcfg, np.random.default_rng(cfg.seed))


def markdown(result: dict) -> str:
    """The policy / SALT table of ``real_shapes.markdown`` plus the GPU figures and the stage times."""
    lines = [real_shapes.markdown(result).rstrip("\n"), ""]
    salt = (result.get("salt") or {}).get("salt")
    if salt and "mfu" in salt:
        mfu = f"{100 * salt['mfu']:.1f}%" if salt["mfu"] is not None else "n/a (GPU not in PEAK_BF16_TFLOPS)"
        lines.append(f"SALT LM: {salt['model_tflops_per_s']:.1f} model TFLOP/s on {salt['gpu']}, MFU {mfu}.")
    sim = result.get("simpler")
    if sim:
        lines.append(
            f"SimplerEnv {sim['task']} ({result['config']['render_backend']} render): build {sim['build_s']:.1f} s, "
            f"{sim['steps_per_s']:.1f} steps/s, {sim['episode_s']:.1f} s/episode."
        )
    lines.append(
        "Stage wall times: " + ", ".join(f"{k} {v:.0f} s" for k, v in result["stage_wall_s"].items())
        + f"; total {result['total_wall_s']:.0f} s."
    )  # fmt: skip
    return "\n".join(lines) + "\n"


def run(cfg: GpuSuiteConfig) -> dict:
    """Run the chosen stages; write ``gpu_suite.json`` / ``.md`` and return the results."""
    result, shapes = real_shapes.start_result(cfg)
    total = time.perf_counter()
    result["device_name"] = torch.cuda.get_device_name() if cfg.device.startswith("cuda") else "cpu"
    towers, lm = real_shapes.build_backbones(cfg, shapes, result)
    result["stage_wall_s"] = {"build": result["build_s"]}
    result["policy"], result["salt"], result["simpler"] = [], None, None
    for stage in cfg.stages:
        start = time.perf_counter()
        if stage == "salt":
            result["salt"] = real_shapes.salt_stage(cfg, lm)
        elif stage == "policy":
            result["policy"] = real_shapes.policy_stage(cfg, towers, lm)
        else:
            result["simpler"] = simpler_stage(cfg)
        result["stage_wall_s"][stage] = time.perf_counter() - start
    result["total_wall_s"] = time.perf_counter() - total
    if result["total_wall_s"] > BUDGET_S:
        logger.warning("the suite took %.0f s, over its %.0f s budget", result["total_wall_s"], BUDGET_S)
    (cfg.output_dir / "gpu_suite.json").write_text(json.dumps(result, indent=1))
    (cfg.output_dir / "gpu_suite.md").write_text(markdown(result))
    return result


@draccus.wrap()
def main(cfg: GpuSuiteConfig) -> None:
    """Run and print the Markdown summary."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    print(markdown(run(cfg)))


if __name__ == "__main__":
    main()
