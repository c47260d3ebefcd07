"""Convert BridgeData V2 into a LeRobotDataset v3.0 (schema and options: ``lerobot_salt.data.bridge``).

The RLDS release, read without TensorFlow, 8 worker processes, ``bridge_orig`` actions (the default)::

    lerobot-salt-convert-bridge --raw_dir=/data/bridge_dataset/1.0.0 --output_dir=/data/bridge_lerobot \
        --split=train --num_workers=8

The shared 25-episode sample with the release's raw actions (about 30 s on 2 shared cores; timings below)::

    lerobot-salt-convert-bridge --config_path=configs/bridge/sample_raw.json --output_dir=outputs/bridge_sample

A LeRobot v2.1 conversion from the Hub, upgraded by LeRobot's own v2.1 -> v3.0 converter::

    hf download IPEC-COMMUNITY/bridge_orig_lerobot --repo-type=dataset --local-dir=/data/bridge_orig_v21
    lerobot-salt-convert-bridge --config_path=configs/bridge/ipec_bridge_orig_lerobot.json \
        --raw_dir=/data/bridge_orig_v21 --output_dir=/data/bridge_orig_lerobot

Camera views are decoded into the pixels TFDS gives (``--jpeg_decoder=tfds``, the default: libjpeg's
INTEGER_FAST IDCT through ``simplejpeg``); ``--jpeg_decoder=pil`` decodes with Pillow's accurate IDCT instead
(up to 17 levels away). The ``bridge_orig`` conversion of the shared sample (25 episodes) with PNG frames took
28.5 to 30.2 s wall, imports included, on 2 cores at load average ~6 (``OMP_NUM_THREADS=1
lerobot-salt-convert-bridge --raw_dir=../shared/data/bridge_rlds_sample/1.0.0 --output_dir=OUT
--use_videos=false``); at load average ~15 under ``nice -n 19``, 45.3 s with the video default, 54.5 s with PNG. Throughput at
BridgeV2's own shape (frames/s per core, memory per worker, the full release's projected hours, where the
CPU time goes): ``benchmarks/bench_convert_bridge.py`` and docs/bridge.md, "Throughput and memory".

An interrupted RLDS conversion resumes when rerun with the same options: finished shards are kept in
``<output_dir>.parts/``, and are converted again when their source shard changed (size or mtime). The summary (episodes, frames, instructions, skipped records and why) is logged and
saved as ``<output_dir>/meta/bridge_conversion.json``.

Camera views are stored as AV1 videos by default (``LeRobotDataset.create``'s default; lossy, see
docs/bridge.md); ``--use_videos=false`` stores lossless PNG frames. ``--push_to_hub=true
--repo_id=<user>/<name>`` uploads the finished dataset with ``LeRobotDataset.push_to_hub`` (``--private``,
``--tags``)::

    lerobot-salt-convert-bridge --raw_dir=/data/bridge_dataset/1.0.0 --output_dir=/data/bridge_lerobot \
        --repo_id=me/bridge_lerobot --push_to_hub=true
"""

import logging
import os

import av
import draccus
from lerobot.utils.utils import init_logging

from lerobot_salt.data.bridge import BridgeConvertConfig, convert_lerobot_v21, convert_rlds
from lerobot_salt.scripts import run_cli

logger = logging.getLogger(__name__)


def check_can_push(cfg: BridgeConvertConfig) -> None:
    """Refuse ``--push_to_hub`` in offline mode before converting (the upload would fail after the work)."""
    from huggingface_hub import constants

    if cfg.push_to_hub and constants.HF_HUB_OFFLINE:
        raise ValueError(
            "--push_to_hub needs the Hub, but HF_HUB_OFFLINE is set: unset it, or convert without it"
        )


def push_dataset(cfg: BridgeConvertConfig) -> None:
    """Upload the converted dataset with LeRobot's ``LeRobotDataset.push_to_hub`` (data, videos, card, tag)."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_salt.data.video import video_backend

    dataset = LeRobotDataset(cfg.repo_id, root=cfg.output_dir, video_backend=video_backend())
    dataset.push_to_hub(private=cfg.private, tags=cfg.tags)
    logger.info("pushed %s to https://huggingface.co/datasets/%s", cfg.output_dir, cfg.repo_id)


@draccus.wrap()
def convert_bridge(cfg: BridgeConvertConfig) -> None:
    """Run the conversion the config's ``source`` names, then the upload when ``--push_to_hub``."""
    init_logging()
    # Video encoding is quiet: SVT-AV1 (LeRobot's encoder) prints ~15 "Svt[info]" lines per video file unless
    # told otherwise, and FFmpeg one "[mp4 @ ...] Starting second pass" line at INFO level (LeRobot hands
    # FFmpeg's logging back to its default printer after each file, so its level is set there).
    os.environ.setdefault("SVT_LOG", "1")
    av.logging.set_libav_level(av.logging.WARNING)
    check_can_push(cfg)
    if cfg.source == "rlds":
        convert_rlds(cfg)
    else:
        convert_lerobot_v21(cfg)
    if cfg.push_to_hub:
        push_dataset(cfg)


def main() -> None:
    """Console entry point ``lerobot-salt-convert-bridge``."""
    run_cli(convert_bridge)


if __name__ == "__main__":
    main()
