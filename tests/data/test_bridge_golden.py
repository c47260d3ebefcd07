"""The converted dataset, pinned: what a speed-up of the BridgeV2 converter must leave unchanged.

``GOLDEN`` holds, per file of a 2-episode conversion of the shared sample (``bridge_orig``, 4 views), a sha256
of its content as LeRobot reads it: every parquet column's values (images as their decoded pixels, the PNG
bytes separately), every decoded video frame with its timestamp, every JSON file parsed. The hashes were
computed with the converter before its throughput work (commit a31085c: one ``add_frame`` per frame, LeRobot's
PNG staging and per-episode encoding); a change to a single value, pixel, timestamp, statistic or metadata
field fails the test and names the file.

The video hashes assume the SVT-AV1 encoder of the PyAV wheel the lock file pins (``av``): another encoder
build may encode differently; then recompute ``GOLDEN`` with the converter of commit a31085c.
"""

import hashlib
import json
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lerobot_salt.data import bridge
from lerobot_salt.data.bridge import BridgeConvertConfig, convert_rlds
from tests.data.test_bridge import make_raw_dir, sample_records


def _sha(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else repr(p).encode())
    return h.hexdigest()


def _parquet(path: Path) -> dict[str, str]:
    """sha256 of each column's values; image columns as decoded pixels and, apart, as their PNG bytes."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    out = {}
    for name in table.column_names:
        values = table.column(name).to_pylist()
        if values and isinstance(values[0], dict) and "bytes" in values[0]:
            pixels = [np.asarray(Image.open(BytesIO(v["bytes"]))) for v in values]
            out[name] = _sha(*[(p.shape, p.tobytes()) for p in pixels], [v["path"] for v in values])
            out[name + "#png"] = _sha(*[v["bytes"] for v in values])
        else:
            out[name] = _sha(values)
    out["#schema"] = _sha(str(table.schema.remove_metadata()))
    return out


def _video(path: Path) -> dict[str, str]:
    """sha256 of the decoded RGB frames (as LeRobot's pyav backend reads them) and of their timestamps."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [(f.pts, f.to_ndarray(format="rgb24")) for f in container.decode(stream)]
        meta = (stream.codec_context.name, stream.codec_context.pix_fmt, stream.average_rate, len(frames))
    return {
        "frames": _sha(*[p.tobytes() for _, p in frames]),
        "pts": _sha([pts for pts, _ in frames]),
        "stream": _sha(meta),
    }


def fingerprint(root: Path) -> dict[str, dict[str, str] | str]:
    """Every file of a converted dataset (but the summary, which holds the wall time) -> content hashes."""
    out: dict[str, dict[str, str] | str] = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        name = str(path.relative_to(root))
        if name == bridge.SUMMARY_FILE:
            continue
        if path.suffix == ".parquet":
            out[name] = _parquet(path)
        elif path.suffix == ".mp4":
            out[name] = _video(path)
        elif path.suffix == ".json":  # stats.json's key order follows set iteration (the hash seed)
            out[name] = _sha(json.dumps(json.loads(path.read_text()), sort_keys=True))
        else:
            out[name] = _sha(path.read_bytes())
    return out


def file_hashes(root: Path) -> dict[str, str]:
    """:func:`fingerprint` folded to one 24-hex-digit hash per file (what ``GOLDEN`` stores)."""
    return {
        name: hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:24]
        for name, value in fingerprint(root).items()
    }


# file_hashes of the 2-episode conversion by the converter of commit a31085c (before the throughput work).
GOLDEN = {
    "png": {
        "data/chunk-000/file-000.parquet": "28e7c0f17dad2fa8d6235c5a",
        "meta/episodes/chunk-000/file-000.parquet": "042769183a63a46ce85056c9",
        "meta/info.json": "30ff3ba4dd96efca9ba28658",
        "meta/stats.json": "32d3608d212e1eca25248bb8",
        "meta/tasks.parquet": "adb1757dda2cf1da9c404035",
    },
    "video": {
        "data/chunk-000/file-000.parquet": "6ad59ee884522517d34bc40d",
        "meta/episodes/chunk-000/file-000.parquet": "79c753cdded70a5dce8aeb64",
        "meta/info.json": "36b306f60ed9540b182e68ce",
        "meta/stats.json": "32d3608d212e1eca25248bb8",
        "meta/tasks.parquet": "adb1757dda2cf1da9c404035",
        "videos/observation.images.image_0/chunk-000/file-000.mp4": "0e8ec1eb8c72c6b6b7845889",
        "videos/observation.images.image_1/chunk-000/file-000.mp4": "0be1dfa436c9795dc8150989",
        "videos/observation.images.image_2/chunk-000/file-000.mp4": "6b9831b7752af134d5156fca",
        "videos/observation.images.image_3/chunk-000/file-000.mp4": "472603ebe0840bf300bd04d8",
    },
}


@pytest.fixture(scope="module")
def raw_two(tmp_path_factory):
    return make_raw_dir(tmp_path_factory.mktemp("golden") / "raw", [sample_records()[:2]])


@pytest.mark.parametrize("use_videos", [False, True], ids=["png", "video"])
def test_two_episode_conversion_is_unchanged(raw_two, tmp_path, use_videos):
    summary = convert_rlds(
        BridgeConvertConfig(raw_dir=raw_two, output_dir=tmp_path / "out", use_videos=use_videos)
    )
    assert (summary.episodes, summary.frames) == (2, 16)
    got, want = file_hashes(tmp_path / "out"), GOLDEN["video" if use_videos else "png"]
    assert sorted(got) == sorted(want)
    for name in want:
        assert got[name] == want[name], name
