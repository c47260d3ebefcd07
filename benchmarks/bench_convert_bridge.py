"""Throughput (per core, in CPU time) and peak memory per worker of the BridgeV2 RLDS converter.

The shared sample's train shard (25 real episodes of 10 steps, four 64x64 JPEG views) is scaled to a release of
``shards`` shard files of 25 episodes, then converted once per entry of ``num_workers``::

    .venv/bin/python benchmarks/bench_convert_bridge.py --shards=4 --num_workers='[1,2]'
    # the full release's shape: 256x256 views, 37 steps (35 frames) per episode
    .venv/bin/python benchmarks/bench_convert_bridge.py --shards=2 --image_size=256 --steps=37 --num_workers='[1,2]'

``image_size=64 steps=10`` hard-links the sample's shard. Any other shape rewrites each record: every step
feature is played forward and backward over the sample episode's steps (0..9, 8..0, 1..9, ...) until
``steps`` steps, so the views move continuously as in a real episode, and each JPEG is upscaled (bicubic) and
re-encoded at quality 95 (a black view stays black); ``features.json`` declares the new view shape. BridgeV2's
release holds ~53k training episodes of ~35 frames (``bridge_orig``) with 256x256 views.

Prints one JSON line per worker count, then one ``projection`` line:

- ``frames_per_cpu_s``: frames written per CPU second of the whole run (this process and its workers,
  user + system time, from ``getrusage``), i.e. frames/s per core; ``cpu_s`` splits it into the shard
  conversion (workers, in parallel) and the merge (LeRobot's ``aggregate_datasets``, serial, in this process);
- ``peak_rss_worker_mb``: the largest peak RSS of a worker (``ru_maxrss`` of the reaped workers; with
  ``num_workers=0``, the converting process's; each worker count runs in a fresh forked process); ``peak_pss_tree_mb``: the peak PSS of the whole tree, sampled every second;
- ``wall_s``, ``speedup_vs_first`` (wall time of the first worker count over this one's), ``load_avg_1m``;
- ``projection``: the full release (``release_episodes`` x ``release_frames_per_episode`` frames) at the CPU
  cost per frame measured for each part, converting on N cores in parallel and merging serially:
  hours = frames * (convert_cpu_per_frame / N + merge_cpu_per_frame).
"""

import contextlib
import json
import os
import resource
import shutil
import struct
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import lerobot.datasets.aggregate as lerobot_aggregate
import numpy as np
import psutil
import simplejpeg
from PIL import Image

from lerobot_salt.data.bridge import BridgeConvertConfig, convert_rlds, decode_jpeg
from lerobot_salt.data.rlds import iter_tfrecord, masked_crc32c, parse_example

SAMPLE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bridge_rlds_sample" / "1.0.0"
SHARD = "bridge_dataset-train.tfrecord-00000-of-00001"


@dataclass
class BenchConfig:
    # Shard files of 25 episodes each.
    shards: int = 4
    # Worker counts to measure, one conversion each (0: in the main process).
    num_workers: list[int] = field(default_factory=lambda: [1, 2])
    # Views' side in pixels (64: the sample's own JPEGs; BridgeV2's release: 256).
    image_size: int = 64
    # RLDS steps per episode (10: the sample's; bridge_orig writes steps - 2 frames).
    steps: int = 10
    # "bridge_orig" or "raw".
    action_mode: str = "bridge_orig"
    # Store views as AV1 videos (the converter's default) or PNG frames in the parquet files.
    use_videos: bool = True
    # The release the projection is for: episodes and frames per episode (BridgeV2 train, bridge_orig).
    release_episodes: int = 53_192
    release_frames_per_episode: int = 35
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
            pss, rss = [], [0]
            for proc in [me, *me.children(recursive=True)]:
                with contextlib.suppress(psutil.Error):  # a worker may exit between listing and reading
                    info = proc.memory_full_info()
                    pss.append(info.pss)
                    rss.append(info.rss)
            self.peak_pss_total = max(self.peak_pss_total, sum(pss))
            self.peak_rss_single = max(self.peak_rss_single, *rss)
            self.stop.wait(self.interval)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        out.append((n & 0x7F) | (0x80 if n > 0x7F else 0))
        n >>= 7
        if not n:
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def encode_example(features: dict) -> bytes:
    """A ``tf.train.Example`` (the inverse of ``rlds.parse_example``: bytes lists, float32 and int64 arrays)."""
    entries = b""
    for key, values in features.items():
        if isinstance(values, list):
            kind, payload = 1, b"".join(_field(1, v) for v in values)
        elif values.dtype == np.float32:
            kind, payload = 2, _field(1, values.astype("<f4").tobytes())
        else:
            kind, payload = 3, _field(1, b"".join(_varint(int(v) & (1 << 64) - 1) for v in values))
        entries += _field(1, _field(1, key.encode()) + _field(2, _field(kind, payload)))
    return _field(1, entries)


def _write_shard(path: Path, records: list[bytes]) -> None:
    with open(path, "wb") as f:
        for data in records:
            header = struct.pack("<Q", len(data))
            f.write(header + struct.pack("<I", masked_crc32c(header)))
            f.write(data + struct.pack("<I", masked_crc32c(data)))


def reshaped_record(data: bytes, steps: int, size: int) -> bytes:
    """One sample record with ``steps`` steps (the sample's played forward and backward) and size x size views."""
    example = parse_example(data)
    n = len(example["steps/is_first"])
    cycle = list(range(n)) + list(range(n - 2, 0, -1))  # 0..n-1, n-2..1: continuous motion
    order = [cycle[i % len(cycle)] for i in range(steps)]
    out = {}
    for key, values in example.items():
        if not key.startswith("steps/"):
            out[key] = values
            continue
        if isinstance(values, list):
            picked = [values[i] for i in order]
            if key.startswith("steps/observation/image_"):
                resized = {}
                for i in set(order):
                    image = Image.fromarray(decode_jpeg(values[i])).resize((size, size), Image.BICUBIC)
                    resized[i] = simplejpeg.encode_jpeg(np.asarray(image), quality=95, colorspace="RGB")
                picked = [resized[i] for i in order]
            out[key] = picked
        else:
            out[key] = values.reshape(n, -1)[order].reshape(-1)
    for flag, i in (("steps/is_first", 0), ("steps/is_last", steps - 1), ("steps/is_terminal", steps - 1)):
        out[flag] = np.zeros(steps, np.int64)
        out[flag][i] = 1
    return encode_example(out)


def scaled_release(root: Path, shards: int, steps: int, size: int) -> Path:
    """A release folder of ``shards`` train shards, each the sample's 25 episodes (reshaped unless 10 / 64)."""
    root.mkdir(parents=True)
    features = json.loads((SAMPLE / "features.json").read_text())

    def resize_views(node):  # every image feature's declared shape becomes size x size x 3
        if isinstance(node, dict):
            if "image" in node and "shape" in node["image"]:
                node["image"]["shape"]["dimensions"] = [str(size), str(size), "3"]
            for value in node.values():
                resize_views(value)

    resize_views(features)
    (root / "features.json").write_text(json.dumps(features))
    info = json.loads((SAMPLE / "dataset_info.json").read_text())
    info["splits"] = [{"name": "train", "shardLengths": ["25"] * shards}]
    (root / "dataset_info.json").write_text(json.dumps(info))
    src = SAMPLE / SHARD
    if (steps, size) != (10, 64):
        src = root / "reshaped.tfrecord"
        _write_shard(src, [reshaped_record(r.data, steps, size) for r in iter_tfrecord(SAMPLE / SHARD)])
    for i in range(shards):
        dst = root / f"bridge_dataset-train.tfrecord-{i:05d}-of-{shards:05d}"
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy(src, dst)
    return root


def _cpu_s() -> float:
    """User + system CPU seconds of this process and its reaped children so far."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def measure(cfg: BenchConfig, raw: Path, out: Path, num_workers: int) -> dict:
    merge_cpu = [0.0]
    aggregate = lerobot_aggregate.aggregate_datasets

    def timed_aggregate(*args, **kwargs):  # the merge runs in this process: its CPU time is ours alone
        start = time.process_time()
        try:
            return aggregate(*args, **kwargs)
        finally:
            merge_cpu[0] += time.process_time() - start

    monitor = PeakMemory()
    monitor.start()
    lerobot_aggregate.aggregate_datasets = timed_aggregate
    cpu0, wall0 = _cpu_s(), time.perf_counter()
    try:
        summary = convert_rlds(
            BridgeConvertConfig(
                raw_dir=raw, output_dir=out, action_mode=cfg.action_mode, num_workers=num_workers,
                use_videos=cfg.use_videos,
            )
        )  # fmt: skip
    finally:
        lerobot_aggregate.aggregate_datasets = aggregate
        monitor.stop.set()
        monitor.join()
    cpu, wall = _cpu_s() - cpu0, time.perf_counter() - wall0
    worker_rss = resource.getrusage(
        resource.RUSAGE_CHILDREN if num_workers else resource.RUSAGE_SELF
    ).ru_maxrss  # KiB on Linux
    return {
        "num_workers": num_workers,
        "episodes": summary.episodes,
        "frames": summary.frames,
        "frames_per_episode": round(summary.frames / summary.episodes, 1),
        "image_size": cfg.image_size,
        "use_videos": cfg.use_videos,
        "cpu_s": {
            "total": round(cpu, 1),
            "convert": round(cpu - merge_cpu[0], 1),
            "merge": round(merge_cpu[0], 1),
        },
        "frames_per_cpu_s": round(summary.frames / cpu, 1),
        "convert_frames_per_cpu_s": round(summary.frames / (cpu - merge_cpu[0]), 1),
        "wall_s": round(wall, 1),
        "frames_per_wall_s": round(summary.frames / wall, 1),
        "peak_rss_worker_mb": round(worker_rss / 1024),
        "peak_rss_sampled_mb": round(monitor.peak_rss_single / 2**20),
        "peak_pss_tree_mb": round(monitor.peak_pss_total / 2**20),
        "load_avg_1m": round(os.getloadavg()[0], 1),
    }


def in_fresh_process(fn) -> dict:
    """``fn()`` (a JSON-able dict) in a forked child, so that its ``getrusage`` counts that run alone."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        code = 1
        try:
            with os.fdopen(write, "w") as pipe:
                pipe.write(json.dumps(fn()))
            code = 0
        except BaseException:
            traceback.print_exc()
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read) as pipe:
        text = pipe.read()
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0 or not text:
        raise RuntimeError(
            f"the measurement process failed (exit status {os.waitstatus_to_exitcode(status)})"
        )
    return json.loads(text)


def projection(cfg: BenchConfig, result: dict) -> dict:
    frames = cfg.release_episodes * cfg.release_frames_per_episode
    convert, merge = (result["cpu_s"][k] / result["frames"] for k in ("convert", "merge"))
    return {
        "projection": f"{cfg.release_episodes} episodes x {cfg.release_frames_per_episode} frames",
        "measured_at": {"image_size": cfg.image_size, "frames_per_episode": result["frames_per_episode"]},
        "convert_cpu_ms_per_frame": round(1000 * convert, 2),
        "merge_cpu_ms_per_frame": round(1000 * merge, 2),
        "hours_by_cores": {n: round(frames * (convert / n + merge) / 3600, 1) for n in (1, 2, 8, 16, 32, 64)},
    }


@draccus.wrap()
def main(cfg: BenchConfig) -> None:
    # A fresh directory of ours (inside --work_dir when given), the only thing the cleanup below removes.
    if cfg.work_dir is not None:
        Path(cfg.work_dir).mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench_bridge_", dir=cfg.work_dir))
    try:
        raw = scaled_release(work / "raw", cfg.shards, cfg.steps, cfg.image_size)
        results = []
        for i, n in enumerate(cfg.num_workers):
            result = in_fresh_process(lambda n=n, i=i: measure(cfg, raw, work / f"out{i}", n))
            result["speedup_vs_first"] = round(results[0]["wall_s"] / result["wall_s"], 2) if results else 1.0
            results.append(result)
            print(json.dumps(result), flush=True)
            shutil.rmtree(work / f"out{i}")
        print(json.dumps(projection(cfg, results[0])))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
