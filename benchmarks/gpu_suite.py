"""GPU readiness: the default-shape measurements a CUDA machine should give, in one command (< 10 minutes).

Three stages, on the code paths of the other benchmarks and on the random-weight backbones of
``benchmarks/shapes.py`` (DINOv2-L/14-reg4 + SigLIP So400m/14 at 224 px, Qwen2.5-0.5B's shape; no download):

1. ``salt``: SALT tokenizer steps through a frozen random LM of Qwen2.5-0.5B's shape (bf16 on the GPU) next to
   the plain VQ-VAE step (``bench_salt.py``): seconds per step of each and their ratio, LM tokens/s, model
   TFLOP/s and MFU of the LM, peak CUDA memory;
2. ``policy``: ``salt_minivla`` training steps (towers fine-tuned, as miniVLA; bf16 autocast) and per-chunk
   decode latency for Bin, FAST and VQ-VAE (``bench_policy.bench_one`` via ``real_shapes.policy_stage``),
   with the CUDA allocator's peak;
3. ``simpler``: SimplerEnv on one task: ``simpler_episodes`` episodes of the default env (ManiSkill's CPU
   physics, rendered with ``render_backend``; ``bench_simpler.time_task``), and with ManiSkill's GPU physics
   (``--simpler_sim_backend``: ``auto``, the default, is ``gpu`` when torch sees CUDA) ``simpler_episodes``
   batches of ``simpler_num_envs`` episodes in one batched ManiSkill env, the env ``lerobot-eval
   --env.sim_backend=gpu --eval.batch_size=N`` steps (``SimplerWidowXBatchedEnv``): build, reset, batch and
   env steps/s, each episode's final-step success, and the ratio of env steps/s to the CPU-physics env's.

On a GPU machine::

    .venv/bin/python benchmarks/gpu_suite.py --output_dir=outputs/gpu_suite \\
        --asset_dir=../shared/assets/maniskill

The same code runs at test size on a CPU (``tests/benchmarks/test_real_shapes.py`` runs it)::

    .venv/bin/python benchmarks/gpu_suite.py --shapes=tiny --device=cpu --dtype=float32 --stages=[salt,policy]

and its ``simpler`` stage runs on a CPU against a stand-in batched ManiSkill env in
``tests/envs/test_simpler_gpu.py`` (the GPU sim itself needs CUDA).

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
    # GPU physics of the SimplerEnv stage, beside the CPU-physics episodes: "auto" (GPU when torch sees CUDA),
    # "cpu" (none), "gpu" / "physx_cuda" (needs CUDA): simpler_episodes batches of simpler_num_envs episodes.
    simpler_sim_backend: str = "auto"
    simpler_num_envs: int = 8

    def __post_init__(self) -> None:
        unknown = [s for s in self.stages if s not in STAGES]
        if unknown:
            raise ValueError(f"unknown stages {unknown}; choose from {list(STAGES)}")
        from lerobot_salt.envs.simpler import check_sim_backend

        if self.simpler_sim_backend != "auto":  # before the backbones are built: a GPU backend needs CUDA
            check_sim_backend(
                self.simpler_sim_backend, need_cuda="simpler" in self.stages, flag="--simpler_sim_backend"
            )
        if self.simpler_num_envs < 1:
            raise ValueError(f"simpler_num_envs must be >= 1, got {self.simpler_num_envs}")


def gpu_sim_backend(cfg: GpuSuiteConfig) -> str | None:
    """The GPU physics backend the SimplerEnv stage runs, or None (``auto`` without CUDA, or ``cpu``)."""
    if cfg.simpler_sim_backend == "auto":
        return "gpu" if torch.cuda.is_available() else None
    return None if cfg.simpler_sim_backend == "cpu" else cfg.simpler_sim_backend


def batched_episodes(cfg: GpuSuiteConfig, sim_backend: str) -> dict:
    """``simpler_episodes`` batches of ``simpler_num_envs`` zero-motion episodes in one batched ManiSkill env.

    The env is lerobot-eval's with ``--env.sim_backend=<sim_backend> --eval.batch_size=<num_envs>``;
    batch ``b`` is seeded ``seed + b * num_envs + i`` per sub-env, as lerobot-eval seeds it, and plays the
    schedule's episode ids. Times: the build with the first reset, then per batch the reset and the steps.
    """
    import numpy as np

    from lerobot_salt.envs.simpler import SimplerWidowXBatchedEnv

    n = cfg.simpler_num_envs
    env = SimplerWidowXBatchedEnv(
        cfg.simpler_task, num_envs=n, sim_backend=sim_backend,
        render_backend=cfg.render_backend, asset_dir=cfg.asset_dir,
    )  # fmt: skip
    start = time.perf_counter()
    env.reset(options={"episode_id": 0})  # the ManiSkill build (+ GPU PhysX and renderer start-up)
    build_s = time.perf_counter() - start
    action = np.tile(np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32), (n, 1))  # still, gripper open
    reset_s = step_s = 0.0
    steps, episode_ids, final = 0, [], []
    for batch in range(cfg.simpler_episodes):
        start = time.perf_counter()
        _, info = env.reset(seed=cfg.seed + batch * n)
        reset_s += time.perf_counter() - start
        episode_ids += info["episode_id"].tolist()
        truncated = np.zeros(n, dtype=bool)
        start = time.perf_counter()
        while not truncated.all():
            _, _, _, truncated, info = env.step(action)
            steps += 1
        step_s += time.perf_counter() - start
        final += info["final_step_success"].tolist()
    env.close()
    return {
        "task": cfg.simpler_task, "sim_backend": sim_backend, "num_envs": n,
        "episodes": n * cfg.simpler_episodes, "episode_ids": episode_ids, "final_step_success": final,
        "build_s": build_s, "reset_s": reset_s / cfg.simpler_episodes, "batch_steps_per_s": steps / step_s,
        "env_steps_per_s": n * steps / step_s, "batch_s": (reset_s + step_s) / cfg.simpler_episodes,
    }  # fmt: skip


def simpler_stage(cfg: GpuSuiteConfig) -> dict:
    """``bench_simpler.time_task`` on the default CPU-physics env, plus ``gpu_sim`` (:func:`batched_episodes`).

    The CPU-physics figures (env build, reset, steps/s with the chosen renderer) are the result's top level;
    ``gpu_sim`` is None unless a GPU backend runs (:func:`gpu_sim_backend`), and ``gpu_vs_cpu_env_steps`` is
    then the ratio of the two env-step rates.
    """
    import bench_simpler
    import numpy as np

    bcfg = bench_simpler.BenchConfig(
        task=cfg.simpler_task,
        episodes=cfg.simpler_episodes,
        render_backend=cfg.render_backend,
        asset_dir=cfg.asset_dir,
    )
    # The CPU-physics env first: ManiSkill's GPU env turns PhysX's GPU mode on for the rest of the process.
    out = bench_simpler.time_task(cfg.simpler_task, bcfg, np.random.default_rng(cfg.seed))
    backend = gpu_sim_backend(cfg)
    out["gpu_sim"] = batched_episodes(cfg, backend) if backend else None
    if out["gpu_sim"]:
        out["gpu_vs_cpu_env_steps"] = out["gpu_sim"]["env_steps_per_s"] / out["steps_per_s"]
    return out


def simpler_lines(sim: dict | None, render: str) -> list[str]:
    """The SimplerEnv stage's Markdown lines (none when the stage did not run)."""
    if not sim:
        return []
    lines = [
        f"SimplerEnv {sim['task']} on cpu physics ({render} render), one env: build {sim['build_s']:.1f} s, "
        f"{sim['steps_per_s']:.1f} steps/s, {sim['episode_s']:.1f} s/episode."
    ]
    gpu = sim.get("gpu_sim")
    if gpu:
        lines.append(
            f"SimplerEnv {gpu['task']} on {gpu['sim_backend']} physics ({render} render), {gpu['num_envs']} "
            f"episodes in one env: build {gpu['build_s']:.1f} s, reset {gpu['reset_s']:.2f} s, "
            f"{gpu['batch_steps_per_s']:.1f} batch steps/s = {gpu['env_steps_per_s']:.1f} env steps/s, "
            f"{gpu['batch_s']:.1f} s per batch; final-step successes {sum(gpu['final_step_success'])}/"
            f"{gpu['episodes']} (zero motion)."
        )
        lines.append(f"GPU vs CPU physics: {sim['gpu_vs_cpu_env_steps']:.1f}x the env steps/s.")
    return lines


def markdown(result: dict) -> str:
    """The policy / SALT table of ``real_shapes.markdown`` plus the GPU figures and the stage times."""
    lines = [real_shapes.markdown(result).rstrip("\n"), ""]
    salt = (result.get("salt") or {}).get("salt")
    if salt and "mfu" in salt:
        mfu = f"{100 * salt['mfu']:.1f}%" if salt["mfu"] is not None else "n/a (GPU not in PEAK_BF16_TFLOPS)"
        lines.append(f"SALT LM: {salt['model_tflops_per_s']:.1f} model TFLOP/s on {salt['gpu']}, MFU {mfu}.")
    lines += simpler_lines(result.get("simpler"), result["config"]["render_backend"])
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
