"""Throughput and peak memory of the BridgeV2 RLDS converter on the shared sample scaled up.

The sample's train shard (25 real episodes of 10 steps, four 64x64 JPEG views) is repeated as ``shards``
shard files (hard links) under a scratch release folder, then converted with ``num_workers`` workers::

    .venv/bin/python benchmarks/bench_convert_bridge.py --shards=80 --num_workers=2

Prints one JSON line: episodes/s, frames/s, wall time, the CRC-32C throughput on one shard, the resident
memory after the imports (the baseline of any process importing lerobot_salt), and the peaks of the whole
process tree (PSS) and of its largest process (RSS), sampled every second. Real BridgeV2
episodes are ~4x longer with 256x256 views: expect roughly 1/10 of the episodes/s measured here.
"""

import contextlib
import json
import os
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import draccus
import psutil

from lerobot_salt.data.bridge import BridgeConvertConfig, convert_rlds, crc32c

SAMPLE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bridge_rlds_sample" / "1.0.0"


@dataclass
class BenchConfig:
    # Copies of the sample's 25-episode train shard (80 -> 2000 episodes).
    shards: int = 80
    # Converter worker processes (0: in the main process).
    num_workers: int = 2
    # "bridge_orig" or "raw".
    action_mode: str = "bridge_orig"
    # Store views as AV1 videos (the converter's default) or PNG frames (false: what the README's figures measured).
    use_videos: bool = False
    # Where the scratch folder is created (the system temp dir when None); only that folder is removed after.
    work_dir: Path | None = None


class PeakMemory(threading.Thread):
    """Samples this process and its workers every ``interval`` s: the peak PSS summed over the tree (pages a
    forked worker shares with its parent counted once) and the peak RSS of the largest single process."""

    def __init__(self, interval: float = 1.0):
        super().__init__(daemon=True)
        self.interval, self.stop, self.peak_pss_total, self.peak_rss_single = (
            interval,
            threading.Event(),
            0,
            0,
        )

    def run(self) -> None:
        me = psutil.Process()
        while not self.stop.is_set():
            pss, rss = [], []
            for proc in [me, *me.children(recursive=True)]:
                with contextlib.suppress(psutil.Error):  # a worker may exit between listing and reading
                    info = proc.memory_full_info()
                    pss.append(info.pss)
                    rss.append(info.rss)
            self.peak_pss_total = max(self.peak_pss_total, sum(pss))
            self.peak_rss_single = max(self.peak_rss_single, *rss)
            self.stop.wait(self.interval)


def scaled_release(root: Path, shards: int) -> Path:
    root.mkdir(parents=True)
    shutil.copy(SAMPLE / "features.json", root)
    info = json.loads((SAMPLE / "dataset_info.json").read_text())
    info["splits"] = [{"name": "train", "shardLengths": ["25"] * shards}]
    (root / "dataset_info.json").write_text(json.dumps(info))
    src = SAMPLE / "bridge_dataset-train.tfrecord-00000-of-00001"
    for i in range(shards):
        dst = root / f"bridge_dataset-train.tfrecord-{i:05d}-of-{shards:05d}"
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy(src, dst)
    return root


@draccus.wrap()
def main(cfg: BenchConfig) -> None:
    # A fresh directory of ours (inside --work_dir when given), the only thing the cleanup below removes.
    if cfg.work_dir is not None:
        Path(cfg.work_dir).mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench_bridge_", dir=cfg.work_dir))
    try:
        raw = scaled_release(work / "raw", cfg.shards)
        blob = (
            raw / "bridge_dataset-train.tfrecord-00000-of-00001".replace("00001", f"{cfg.shards:05d}")
        ).read_bytes()
        start = time.perf_counter()
        crc32c(blob)
        crc_mb_s = len(blob) / 1e6 / (time.perf_counter() - start)
        baseline = psutil.Process().memory_info().rss  # after importing lerobot_salt (torch, LeRobot, ...)
        monitor = PeakMemory()
        monitor.start()
        start = time.perf_counter()
        summary = convert_rlds(
            BridgeConvertConfig(
                raw_dir=raw,
                output_dir=work / "out",
                action_mode=cfg.action_mode,
                num_workers=cfg.num_workers,
                use_videos=cfg.use_videos,
            )
        )
        wall = time.perf_counter() - start
        monitor.stop.set()
        monitor.join()
        result = {
            "episodes": summary.episodes,
            "frames": summary.frames,
            "num_workers": cfg.num_workers,
            "action_mode": cfg.action_mode,
            "use_videos": cfg.use_videos,
            "wall_s": round(wall, 1),
            "episodes_per_s": round(summary.episodes / wall, 2),
            "frames_per_s": round(summary.frames / wall, 1),
            "crc32c_mb_per_s": round(crc_mb_s, 1),
            "baseline_rss_mb": round(baseline / 2**20),
            "peak_pss_tree_mb": round(monitor.peak_pss_total / 2**20),
            "peak_rss_largest_process_mb": round(monitor.peak_rss_single / 2**20),
            "cpu_count": os.cpu_count(),
            "load_avg_1m": round(os.getloadavg()[0], 1),
        }
        print(json.dumps(result))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
