"""SALT vs VQ-VAE on the synthetic dataset, end to end: the SALT paper's Table 3 shape, on CPU.

Same architecture and capacity (7 groups x 256 codes, latent = LM width), data, steps and seeds for VQ-VAE and
SALT; SALT adds only ``lambda * L_align`` through a frozen instruction LM built offline. Every stage is a
real CLI run as a subprocess (the exact commands land in ``results.json`` and ``table.md``)::

    .venv/bin/python benchmarks/salt_vs_vqvae.py --out=outputs/salt_vs_vqvae

Stages, each skipped when its output already exists (an interrupted run resumes where it stopped):

1. dataset: ``lerobot-salt-make-dataset`` (``num_episodes`` episodes, 8x8 images: only actions matter);
2. LM: ``lerobot-salt-build-lm`` (Qwen2 of width ``latent_dim``, pretrained with contexts) + its oracle check;
3. tokenizers: ``lerobot-salt-train-tokenizer`` on the train half of the episodes (``val_fraction``, split
   seed 42): VQ-VAE at ``sweep_seed``, SALT at every ``lambdas`` at ``sweep_seed``; lambda is chosen as the
   best macro-F1 whose held-out L1 is within ``l1_tolerance`` of VQ-VAE's; then VQ-VAE and SALT(lambda) at
   every ``seeds`` (disjoint from ``sweep_seed``, so the reported numbers are not the ones lambda was picked on);
   rate-matched FAST (~7 tokens per chunk) and Bin (2 bins: 7 bits per step, VQ's rate);
4. probes: ``lerobot-salt-probe`` on the *held-out* episodes only (the tokenizers never saw their actions or
   instructions): every tokenizer, and the continuous reference;
5. ``table.md`` (mean ± std over seeds), ``results.json``, ``lambda_sweep.png``.

Runs ``jobs`` single-threaded processes at a time. Measured on 2 CPU cores (jobs=2, some contention): LM build
5.5 min, each VQ-VAE run 2.5 min, each SALT run 4 min, each 7-token probe 3.5-4.5 min, the continuous probe 6 min,
and the Bin probe far longer (56 tokens per chunk: attention over 8x longer sequences), over an hour.
"""

import json
import logging
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@dataclass
class SaltBenchConfig:
    # Output folder (logs/, runs/, probes/, table.md, results.json, lambda_sweep.png).
    out: Path = Path("outputs/salt_vs_vqvae")
    # Existing synthetic dataset to use; None generates one under out/dataset.
    dataset_root: Path | None = None
    # 5,000 episodes: with 1,000 training episodes L_align memorises the training instructions instead of
    # reading verbs from the motion (docs/salt.md, "What was tried").
    num_episodes: int = 5000
    dataset_seed: int = 0
    # Held-out fraction of episodes (tokenizers train on the rest; probes and L1 use the held-out ones).
    val_fraction: float = 0.2
    # Tokenizer: latent width = LM hidden size; 7 x 256 codes (VQVAEConfig defaults).
    latent_dim: int = 64
    steps: int = 1500
    batch_size: int = 32
    # The training recipe both VQ-VAE and SALT get (configs/tokenizer/vqvae.json, docs/tokenizers.md "Tuning").
    recipe: list[str] = field(
        default_factory=lambda: [
            "--tokenizer.encoder_hidden=[512,512]", "--tokenizer.commitment_weight=0.25", "--lr=0.003",
            "--warmup_steps=100", "--lr_decay_steps=1500", "--min_lr_ratio=0.1",
        ]
    )  # fmt: skip
    # SALT: lambda sweep (at sweep_seed), then the chosen lambda at every seed. A 0 in the sweep is the
    # ablation "same model and codebook mode as SALT, no alignment" (never chosen).
    lambdas: list[float] = field(default_factory=lambda: [0.01, 0.03, 0.1, 0.3])
    sweep_seed: int = 0
    # A lambda fixed in advance (e.g. 0.1, the README's): skips the sweep at sweep_seed and its plot.
    fixed_lambda: float | None = None
    # Train and probe the rate-matched FAST and Bin rows (the Bin probe alone is over an hour on one core).
    baselines: bool = True
    seeds: list[int] = field(default_factory=lambda: [1, 2, 3])
    # Extra SALT flags (e.g. ["--tokenizer.align.max_chunks=16"]).
    salt_args: list[str] = field(default_factory=list)
    # SALT's held-out L1 may exceed VQ-VAE's by at most this fraction.
    l1_tolerance: float = 0.15
    # An existing LM directory (from lerobot-salt-build-lm, holding oracle_check.json); None builds one.
    lm_path: Path | None = None
    # LM builder.
    lm_steps: int = 2000
    lm_args: list[str] = field(default_factory=list)
    # Probe preset (lerobot-salt-probe defaults to the paper's; the table in the README/docs is the fast one's).
    # Probes of the `fast` preset land in out/probes/, any other preset's in out/probes_<preset>/, so both
    # presets can be run on the same tokenizers (rerun with the other preset: only the probes run).
    probe_preset: str = "fast"
    # Extra probe flags.
    probe_args: list[str] = field(default_factory=list)
    # Parallel single-threaded processes.
    jobs: int = 2


# ------------------------------------------------------------------------------------------------ running
def run(cmd: list[str], log: Path, done: Path) -> list[str]:
    """Run ``cmd`` (logging to ``log``) unless ``done`` exists; returns the command."""
    if done.exists():
        return cmd
    log.parent.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "HF_HUB_OFFLINE": "1",
        "TQDM_DISABLE": "1",
    }
    t0 = time.time()
    with open(log, "w") as f:
        f.write("$ " + shlex.join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT, check=False)
    if proc.returncode:
        raise RuntimeError(
            f"failed ({proc.returncode}) after {time.time() - t0:.0f}s: {shlex.join(cmd)}; see {log}"
        )
    logging.info("done in %4.0fs: %s", time.time() - t0, log.name)
    return cmd


def parallel(jobs: int, tasks: list[tuple[list[str], Path, Path]], commands: dict[str, list[str]]) -> None:
    """Run ``tasks`` ``jobs`` at a time; record each command under its log's name."""
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        for (_, log, _), cmd in zip(tasks, pool.map(lambda t: run(*t), tasks), strict=True):
            commands[log.stem] = cmd


class Plan:
    """Builds the commands of every stage for one config."""

    def __init__(self, cfg: SaltBenchConfig):
        self.cfg = cfg
        self.out = cfg.out.resolve()
        self.data = (cfg.dataset_root or self.out / "dataset").resolve()
        self.lm = (cfg.lm_path or self.out / "lm").resolve()
        self.logs = self.out / "logs"

    def dataset(self):
        c = self.cfg
        cmd = [
            str(BIN / "lerobot-salt-make-dataset"), f"--output_dir={self.data}", "--repo_id=local/synthetic_bridge",
            f"--num_episodes={c.num_episodes}", f"--seed={c.dataset_seed}", "--image_size=8", "--num_workers=0",
        ]  # fmt: skip
        return cmd, self.logs / "dataset.log", self.data / "meta" / "verb_labels.json"

    def build_lm(self):
        c = self.cfg
        cmd = [
            str(BIN / "lerobot-salt-build-lm"), f"--root={self.data}", f"--output_dir={self.lm}",
            f"--lm.hidden_size={c.latent_dim}", f"--lm.steps={c.lm_steps}", *c.lm_args,
        ]  # fmt: skip
        return cmd, self.logs / "lm.log", self.lm / "oracle_check.json"

    def tokenizer(self, name: str, args: list[str], seed: int | None = None):
        c = self.cfg
        out = self.out / "runs" / name
        cmd = [
            str(BIN / "lerobot-salt-train-tokenizer"), "--dataset.repo_id=local/synthetic_bridge",
            f"--dataset.root={self.data}", f"--dataset.val_fraction={c.val_fraction}", *args,
            f"--output_dir={out}",
        ]  # fmt: skip
        if seed is not None:
            cmd += [f"--seed={seed}", f"--steps={c.steps}", f"--batch_size={c.batch_size}", *c.recipe,
                    "--log_freq=100", "--eval_freq=500", f"--save_freq={c.steps}"]  # fmt: skip
        return cmd, self.logs / f"train_{name}.log", out / "metrics.json"

    def vqvae(self, seed: int):
        args = ["--tokenizer.type=vqvae", f"--tokenizer.latent_dim={self.cfg.latent_dim}"]
        return self.tokenizer(f"vqvae_s{seed}", args, seed)

    def salt(self, lam: float, seed: int):
        args = [
            "--tokenizer.type=salt", f"--tokenizer.latent_dim={self.cfg.latent_dim}",
            f"--tokenizer.align.lm={self.lm}", f"--tokenizer.align.weight={lam}", *self.cfg.salt_args,
        ]  # fmt: skip
        return self.tokenizer(f"salt_l{lam:g}_s{seed}", args, seed)

    def fixed(self):
        return [
            self.tokenizer("fast", ["--tokenizer.type=fast", "--tokenizer.target_tokens_per_chunk=7"]),
            self.tokenizer("bin", ["--tokenizer.type=bin", "--tokenizer.n_bins=2"]),
        ]

    @property
    def probes(self) -> Path:
        preset = self.cfg.probe_preset
        return self.out / ("probes" if preset == "fast" else f"probes_{preset}")

    def probe(self, name: str):
        c = self.cfg
        out = self.probes / name
        cmd = [
            str(BIN / "lerobot-salt-probe"), "--dataset.repo_id=local/synthetic_bridge", f"--dataset.root={self.data}",
            "--dataset.split=heldout", f"--dataset.val_fraction={c.val_fraction}", f"--output_dir={out}",
            f"--probe.preset={c.probe_preset}", *c.probe_args,
        ]  # fmt: skip
        if name == "continuous":
            cmd.append("--mode=continuous")
        else:
            cmd.append(f"--tokenizer={self.out / 'runs' / name / 'tokenizer'}")
        log = f"probe_{name}.log" if c.probe_preset == "fast" else f"probe_{c.probe_preset}_{name}.log"
        return cmd, self.logs / log, out / "probe.json"


# ------------------------------------------------------------------------------------------------ results
def read_run(plan: Plan, name: str) -> dict:
    metrics = json.loads((plan.out / "runs" / name / "metrics.json").read_text())
    probe = json.loads((plan.probes / name / "probe.json").read_text())
    last = metrics.get("train_last", {})
    return {
        "name": name,
        "l1": metrics["heldout"]["l1"],
        "bits_per_timestep": metrics["bits_per_timestep"],
        "tokens_per_chunk": metrics["tokens_per_chunk"],
        "macro_f1": probe["macro_f1"],
        "accuracy": probe["accuracy"],
        "per_class_accuracy": probe["per_class_accuracy"],
        "mi_bits": probe["mutual_information_bits"],
        "align_loss": last.get("align_loss"),
    }


# The per-run figures summarize() averages over seeds (each with its sample std).
SUMMARY_KEYS = (
    "l1",
    "macro_f1",
    "accuracy",
    "per_class_accuracy",
    "mi_bits",
    "bits_per_timestep",
    "tokens_per_chunk",
)


def summarize(rows: list[dict]) -> dict:
    out = {"n": len(rows), "runs": [r["name"] for r in rows]}
    for k in SUMMARY_KEYS:
        v = np.array([r[k] for r in rows], dtype=float)
        out[k], out[f"{k}_std"] = float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0
    return out


def choose_lambda(sweep: list[dict], vq: dict, tolerance: float) -> tuple[float, str]:
    sweep = [r for r in sweep if r["lambda"] > 0]
    ok = [r for r in sweep if r["l1"] <= (1 + tolerance) * vq["l1"]]
    if ok:
        best = max(ok, key=lambda r: r["macro_f1"])
        return best["lambda"], f"best macro-F1 among lambdas with L1 <= {1 + tolerance:.2f} x VQ-VAE's"
    best = min(sweep, key=lambda r: r["lambda"])
    return best["lambda"], "no lambda kept L1 within tolerance: the smallest one"


def fmt(s: dict, key: str, scale: float = 1.0, digits: int = 1) -> str:
    if s.get("n", 1) > 1:
        return f"{s[key] * scale:.{digits}f} ± {s[f'{key}_std'] * scale:.{digits}f}"
    return f"{s[key] * scale:.{digits}f}"


def write_table(path: Path, table: dict, commands: dict, lam: float, why: str, check: dict) -> None:
    head = (
        "| tokenizer | bits/step | tokens/chunk | held-out L1 | macro-F1 (%) | accuracy (%) | per-class acc (%) "
        "| MI (bits) |\n|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for name, s in table.items():
        if name == "continuous":
            lines.append(
                f"| continuous (reference) | - | - | - | {fmt(s, 'macro_f1', 100)} | {fmt(s, 'accuracy', 100)} "
                f"| {fmt(s, 'per_class_accuracy', 100)} | {fmt(s, 'mi_bits', 1, 3)} |"
            )
            continue
        lines.append(
            f"| {name} | {s['bits_per_timestep']:.2f} | {s['tokens_per_chunk']:.2f} | {fmt(s, 'l1', 1, 4)} "
            f"| {fmt(s, 'macro_f1', 100)} | {fmt(s, 'accuracy', 100)} | {fmt(s, 'per_class_accuracy', 100)} "
            f"| {fmt(s, 'mi_bits', 1, 3)} |"
        )
    text = (
        f"# SALT vs VQ-VAE on the synthetic dataset\n\nlambda = {lam:g} ({why}); mean ± std over seeds "
        f"{table['VQ-VAE']['runs']} / {table[f'SALT (lambda={lam:g})']['runs']}.\n"
        f"LM oracle check: {json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in check.items()})}\n\n"
        + head + "\n".join(lines) + "\n\n## Commands\n\n```\n"
        + "\n".join(shlex.join(c) for c in commands.values()) + "\n```\n"
    )  # fmt: skip
    path.write_text(text)


@draccus.wrap()
def main(cfg: SaltBenchConfig) -> dict:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    from lerobot_salt.analysis.plots import plot_lambda_sweep

    plan = Plan(cfg)
    plan.out.mkdir(parents=True, exist_ok=True)
    commands: dict[str, list[str]] = {}
    if cfg.dataset_root is None:
        parallel(1, [plan.dataset()], commands)
    if cfg.lm_path is None:
        parallel(1, [plan.build_lm()], commands)
    check = json.loads((plan.lm / "oracle_check.json").read_text())

    # Sweep at sweep_seed (VQ-VAE reference + SALT at every lambda) unless lambda is fixed; FAST / Bin;
    # the continuous probe.
    sweep_lambdas = [] if cfg.fixed_lambda is not None else cfg.lambdas
    sweep_tasks = [plan.vqvae(cfg.sweep_seed)] if sweep_lambdas else []
    sweep_tasks += [plan.salt(lam, cfg.sweep_seed) for lam in sweep_lambdas]
    sweep_tasks += plan.fixed() if cfg.baselines else []
    parallel(cfg.jobs, sweep_tasks, commands)
    names = [f"vqvae_s{cfg.sweep_seed}"] if sweep_lambdas else []
    names += [f"salt_l{lam:g}_s{cfg.sweep_seed}" for lam in sweep_lambdas]
    names += ["fast", "bin"] if cfg.baselines else []
    parallel(cfg.jobs, [plan.probe(n) for n in [*names, "continuous"]], commands)
    if sweep_lambdas:
        vq_sweep = read_run(plan, f"vqvae_s{cfg.sweep_seed}")
        sweep = [
            {"lambda": lam, **read_run(plan, f"salt_l{lam:g}_s{cfg.sweep_seed}")} for lam in sweep_lambdas
        ]
        lam, why = choose_lambda(sweep, vq_sweep, cfg.l1_tolerance)
    else:
        vq_sweep, sweep = None, []
        lam, why = cfg.fixed_lambda, "fixed in advance (--fixed_lambda)"
    logging.info("lambda %g: %s", lam, why)

    # The reported runs: both methods at every seed.
    final_tasks = [t for s in cfg.seeds for t in (plan.vqvae(s), plan.salt(lam, s))]
    parallel(cfg.jobs, final_tasks, commands)
    final_names = [n for s in cfg.seeds for n in (f"vqvae_s{s}", f"salt_l{lam:g}_s{s}")]
    parallel(cfg.jobs, [plan.probe(n) for n in final_names], commands)

    cont = json.loads((plan.probes / "continuous" / "probe.json").read_text())
    table = {
        "VQ-VAE": summarize([read_run(plan, f"vqvae_s{s}") for s in cfg.seeds]),
        f"SALT (lambda={lam:g})": summarize([read_run(plan, f"salt_l{lam:g}_s{s}") for s in cfg.seeds]),
        **({"FAST (rate-matched)": summarize([read_run(plan, "fast")]),
            "Bin (2 bins, rate-matched)": summarize([read_run(plan, "bin")])} if cfg.baselines else {}),
        "continuous": {
            "n": 1, "macro_f1": cont["macro_f1"], "accuracy": cont["accuracy"],
            "per_class_accuracy": cont["per_class_accuracy"], "mi_bits": cont["mutual_information_bits"],
        },
    }  # fmt: skip
    vq, salt = table["VQ-VAE"], table[f"SALT (lambda={lam:g})"]
    verdict = {
        "salt_macro_f1_gain": salt["macro_f1"] - vq["macro_f1"],
        "salt_l1_ratio": salt["l1"] / vq["l1"],
        "passes": bool(salt["macro_f1"] > vq["macro_f1"] and salt["l1"] <= (1 + cfg.l1_tolerance) * vq["l1"]),
    }
    if sweep:
        sweep_rows = [{"lambda": r["lambda"], "macro_f1": r["macro_f1"], "l1": r["l1"]} for r in sweep]
        plot_lambda_sweep(sweep_rows, plan.out / "lambda_sweep.png", baseline={"macro_f1": vq_sweep["macro_f1"], "l1": vq_sweep["l1"]},
                          title=f"SALT lambda sweep (seed {cfg.sweep_seed}), synthetic dataset")  # fmt: skip
    results = {
        "config": json.loads(json.dumps(asdict(cfg), default=str)), "lm_oracle_check": check, "lambda": lam,
        "lambda_rule": why, "sweep": sweep, "sweep_vqvae": vq_sweep, "table": table, "verdict": verdict,
        "commands": {k: shlex.join(v) for k, v in commands.items()},
    }  # fmt: skip
    suffix = "" if cfg.probe_preset == "fast" else f"_{cfg.probe_preset}"
    (plan.out / f"results{suffix}.json").write_text(json.dumps(results, indent=2))
    write_table(plan.out / f"table{suffix}.md", table, commands, lam, why, check)
    logging.info("verdict: %s\n%s", verdict, (plan.out / f"table{suffix}.md").read_text())
    return results


if __name__ == "__main__":
    main()
