"""The salt_minivla training data path: data time vs update time per step, LeRobot's query vs the fast query.

For each image size it builds a synthetic dataset (``lerobot_salt.data.synthetic``: image features, PNG in
parquet, as our writers store them), the closed-loop recipe's small DINOv2 tower at that size, a tiny
instruction LM and a Bin tokenizer, then runs the step loop of ``lerobot-train`` (``lerobot_train.py``:
``data_s`` = ``next(dataloader)`` + the pre-processor, ``updt_s`` = forward + backward + optimizer step) with
the policy's real ``delta_timestamps`` and pre-processor pipeline, and a DataLoader configured like
``lerobot-train``'s (``--num_workers``, ``prefetch_factor``, ``persistent_workers`` and its ``spawn`` start
method; defaults read from ``TrainPipelineConfig``; ``--num_workers`` defaults to the 1 our closed-loop
scripts pass). Each size runs twice on the same objects: LeRobot's own ``DatasetReader._query_hf_dataset``
("stock"), then :func:`lerobot_salt.data.fast_query.enable_fast_action_query` ("fast")::

    nice -n 19 env OMP_NUM_THREADS=1 python benchmarks/bench_data_path.py --output_dir=outputs/bench_data_path

Columns: ``item CPU`` is the CPU time of one ``dataset[i]`` in this process; ``data CPU`` / ``update CPU``
the median process CPU time of the two phases per step (load-independent; with ``--num_workers=0`` the data
phase decodes in this process, with workers it only receives their batches), ``data wall`` / ``update wall``
the median wall seconds (what ``lerobot-train`` logs as ``data_s`` / ``updt_s``; other jobs on the machine
stretch them); ``data share`` is data / (data + update). ``load`` is the 1-minute load average when the mode started (``os.getloadavg``, what
``uptime`` prints). Writes ``<output_dir>/bench_data_path.md`` and ``.json``; prints the table.
"""

import dataclasses
import json
import logging
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import torch

logger = logging.getLogger("bench_data_path")
REPO_ID = "local/bench_data_path"


def _train_default(name: str):
    """A ``lerobot-train`` default (``TrainPipelineConfig``)."""
    from lerobot.configs.train import TrainPipelineConfig

    return TrainPipelineConfig.__dataclass_fields__[name].default


@dataclass
class BenchConfig:
    # Where the datasets, backbones, tokenizers and results go (reused across runs when present).
    output_dir: Path = Path("outputs/bench_data_path")
    # Image sides of the synthetic datasets (closed_loop_policy.sh: 64; simpler_policy.sh's demos: 128).
    image_sizes: list[int] = field(default_factory=lambda: [64, 128])
    # Synthetic episodes per dataset (20-60 frames each).
    num_episodes: int = 20
    # lerobot-train's --batch_size as the closed-loop scripts pass it.
    batch_size: int = 32
    # DataLoader workers (lerobot-train's default is 4; the closed-loop scripts pass --num_workers=1).
    num_workers: int = 1
    # lerobot-train's worker start method, prefetch and persistence (None: read from TrainPipelineConfig).
    multiprocessing_context: str | None = None
    prefetch_factor: int | None = None
    # Steps per mode: warm-up (worker start, first batches; not timed), then timed.
    warmup_steps: int = 3
    steps: int = 20
    # In-process dataset[i] calls timed per mode (CPU time).
    item_samples: int = 48
    # Tiny LM: width and depth.
    lm_hidden: int = 64
    lm_layers: int = 2
    seed: int = 0


def build_dataset(cfg: BenchConfig, image_size: int) -> Path:
    """The synthetic dataset at ``image_size`` px (reused if present)."""
    from lerobot_salt.data.synthetic import SyntheticConfig, make_dataset

    root = cfg.output_dir / f"dataset_{image_size}"
    if not (root / "meta" / "info.json").is_file():
        synth = SyntheticConfig(
            num_episodes=cfg.num_episodes,
            image_size=image_size,
            seed=cfg.seed,
            num_workers=0,
            min_episodes_per_verb=1,
        )
        make_dataset(synth, root, repo_id=REPO_ID)
    return root


def build_models(cfg: BenchConfig, image_size: int, dataset: Path) -> tuple[Path, Path, Path]:
    """(tower, LM, Bin tokenizer) directories, built offline (reused if present)."""
    from lerobot_salt.data.synthetic import instruction_corpus
    from lerobot_salt.lm.builder import build_untrained_lm
    from lerobot_salt.policies.salt_minivla.backbones import build_small_dino_tower
    from lerobot_salt.tokenizers.training import TrainTokenizerConfig, run

    tower = cfg.output_dir / f"tower_{image_size}"
    if not tower.is_dir():
        build_small_dino_tower(tower, image_size=image_size, seed=cfg.seed)
    lm = cfg.output_dir / f"lm_{cfg.lm_hidden}_{cfg.lm_layers}"
    if not lm.is_dir():
        torch.manual_seed(cfg.seed)
        build_untrained_lm(
            instruction_corpus(),
            lm,
            vocab_size=512,
            hidden_size=cfg.lm_hidden,
            num_hidden_layers=cfg.lm_layers,
        )
    tok_run = cfg.output_dir / f"tokenizer_{image_size}"
    if not (tok_run / "tokenizer" / "tokenizer_config.json").is_file():
        args = [
            f"--dataset.repo_id={REPO_ID}",
            f"--dataset.root={dataset}",
            "--tokenizer.type=bin",
            f"--output_dir={tok_run}",
            "--log_freq=1000",
            "--eval_freq=0",
            "--save_freq=0",
        ]
        run(draccus.parse(TrainTokenizerConfig, args=args))
    return tower, lm, tok_run / "tokenizer"


def _load() -> float:
    return os.getloadavg()[0]


def measure_mode(cfg: BenchConfig, ds, pre, policy, opt) -> dict:
    """Per-item CPU time in process, then the lerobot-train step loop's data and update times."""
    load = _load()
    n = len(ds)
    picks = [(i * 7919) % n for i in range(cfg.item_samples)]
    ds[picks[0]]  # warm
    start = time.process_time()
    for i in picks:
        ds[i]
    item_cpu = (time.process_time() - start) / len(picks)

    workers = cfg.num_workers
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=cfg.batch_size,
        shuffle=True,
        generator=torch.Generator().manual_seed(cfg.seed),
        num_workers=workers,
        prefetch_factor=(cfg.prefetch_factor or _train_default("prefetch_factor")) if workers else None,
        persistent_workers=_train_default("persistent_workers") and workers > 0,
        multiprocessing_context=(
            cfg.multiprocessing_context or _train_default("dataloader_multiprocessing_context")
        )
        if workers
        else None,
        drop_last=True,
    )
    it = iter(loader)
    wall: dict[str, list[float]] = {"data": [], "update": []}
    cpu: dict[str, list[float]] = {"data": [], "update": []}
    policy.train()
    for step in range(cfg.warmup_steps + cfg.steps):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        batch = pre(batch)
        t1, c1 = time.perf_counter(), time.process_time()
        loss, _ = policy.forward(batch)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        t2, c2 = time.perf_counter(), time.process_time()
        if step >= cfg.warmup_steps:
            wall["data"].append(t1 - t0)
            wall["update"].append(t2 - t1)
            cpu["data"].append(c1 - c0)
            cpu["update"].append(c2 - c1)
    del it, loader  # stops the workers
    row = {"item_cpu_ms": 1e3 * item_cpu, "load": load}
    for kind, times in (("wall", wall), ("cpu", cpu)):
        data, update = statistics.median(times["data"]), statistics.median(times["update"])
        row |= {
            f"data_{kind}_s": data,
            f"update_{kind}_s": update,
            f"data_share_{kind}": data / (data + update),
        }
    return row | {"load_end": _load()}


def bench_size(cfg: BenchConfig, image_size: int) -> list[dict]:
    """Both modes on one dataset / policy (the same objects; the fast query is enabled between them)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_salt.data import fast_query
    from lerobot_salt.policies.salt_minivla import SaltMinivlaConfig

    dataset = build_dataset(cfg, image_size)
    tower, lm, tokenizer = build_models(cfg, image_size, dataset)
    torch.manual_seed(cfg.seed)
    pcfg = SaltMinivlaConfig(
        action_tokenizer=str(tokenizer),
        vision_backbones=[str(tower)],
        lm_backbone=str(lm),
        prompt_template="In {instruction} Out",
        use_state=True,
        device="cpu",
        dtype="float32",
        push_to_hub=False,
    )
    meta = LeRobotDatasetMetadata(REPO_ID, root=dataset)
    policy = make_policy(pcfg, ds_meta=meta)
    pre, _ = make_pre_post_processors(pcfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(REPO_ID, root=dataset, delta_timestamps=resolve_delta_timestamps(pcfg, meta))
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    rows = []
    for mode in ("stock", "fast"):
        if mode == "fast" and not fast_query.enable_fast_action_query():
            raise RuntimeError("the fast query was refused (see the warning above)")
        logger.info("%d px, %s query", image_size, mode)
        rows.append(
            {
                "image_size": image_size,
                "query": mode,
                "frames": len(ds),
                **measure_mode(cfg, ds, pre, policy, opt),
            }
        )
    fast_query.disable_fast_action_query()
    return rows


def markdown(rows: list[dict], cfg: BenchConfig) -> str:
    """The results as a Markdown table."""
    cores = len(os.sched_getaffinity(0))
    ctx = cfg.multiprocessing_context or _train_default("dataloader_multiprocessing_context")
    loading = f"{cfg.num_workers} DataLoader worker(s) ({ctx})" if cfg.num_workers else "in-process loading"
    lines = [
        f"salt_minivla data path, batch {cfg.batch_size}, {loading}, "
        f"{cfg.steps} timed steps after {cfg.warmup_steps}; {cores} cores; medians per step",
        "",
        "| px | query | item CPU (ms) | data CPU (ms/step) | update CPU (ms/step) | data share, CPU | "
        "data wall (s/step) | update wall (s/step) | data share, wall | load (start-end) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['image_size']} | {r['query']} | {r['item_cpu_ms']:.1f} | {1e3 * r['data_cpu_s']:.0f} | "
            f"{1e3 * r['update_cpu_s']:.0f} | {100 * r['data_share_cpu']:.0f}% | {r['data_wall_s']:.3f} | "
            f"{r['update_wall_s']:.3f} | {100 * r['data_share_wall']:.0f}% | {r['load']:.1f}-{r['load_end']:.1f} |"
        )
    return "\n".join(lines) + "\n"


@draccus.wrap()
def main(cfg: BenchConfig) -> None:
    """Build, measure both queries at each size, write and print the table."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import lerobot_salt  # noqa: F401  (registers the policy and its steps)

    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    rows = [row for size in cfg.image_sizes for row in bench_size(cfg, size)]
    table = markdown(rows, cfg)
    (cfg.output_dir / "bench_data_path.md").write_text(table)
    (cfg.output_dir / "bench_data_path.json").write_text(
        json.dumps(
            {"config": json.loads(json.dumps(dataclasses.asdict(cfg), default=str)), "rows": rows}, indent=2
        )
    )
    print(table)


if __name__ == "__main__":
    main()
