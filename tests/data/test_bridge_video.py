"""BridgeV2 conversion with video storage (the default), torchcodec decoding, and ``--push_to_hub``.

The oracle for the pixels is the PNG path (``use_videos=False``), which test_bridge.py checks bit for bit
against TFDS. The Hub upload runs LeRobot's ``LeRobotDataset.push_to_hub`` and huggingface_hub unchanged,
against the in-memory Hub of ``tests/fixtures/hub.py`` behind ``httpx.MockTransport`` (extended here to dataset
repos and tags).
"""

import json
import logging
import re
import shutil
import sys

import httpx
import numpy as np
import pytest
from huggingface_hub import constants

from lerobot_salt.data.bridge import BridgeConvertConfig, convert_rlds
from tests.data.test_bridge import make_raw_dir, sample_records, stored_frames
from tests.fixtures.hub import FakeHub

VIEWS = ("image_0", "image_1", "image_2", "image_3")  # the sample has no 4th view: image_3 is all zeros


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """Two sample episodes converted twice: with the default (AV1 video) and as PNG frames."""
    tmp = tmp_path_factory.mktemp("bridge_video")
    raw = make_raw_dir(tmp / "raw", [sample_records()[:2]])
    video = convert_rlds(BridgeConvertConfig(raw_dir=raw, output_dir=tmp / "video", action_mode="raw"))
    png = convert_rlds(
        BridgeConvertConfig(raw_dir=raw, output_dir=tmp / "png", action_mode="raw", use_videos=False)
    )
    assert (video.episodes, video.frames) == (png.episodes, png.frames) == (2, 20)
    return tmp / "video", tmp / "png"


def test_video_is_the_default_and_decodes_to_the_png_frames_within_codec_tolerance(converted):
    """Tolerance: per frame, mean |error| <= 8 / 255 and PSNR >= 27 dB; each frame closer to its own PNG.

    LeRobot's default RGB encoder is SVT-AV1 at CRF 30 in yuv420p: lossy, and 4:2:0 chroma halves colour
    resolution, so single pixels at colour edges of these 64 x 64 views are off by up to ~126 levels. A
    per-pixel bound would be meaningless; the per-frame mean and PSNR are what the codec controls (measured:
    mean |error| 4.0-4.6 / 255 per view, worst frame 5.95; PSNR >= 30.0 dB). Consecutive frames differ by as
    little as ~3.5 / 255 (the robot at rest), so the bound alone cannot tell a frame from its neighbour: the
    decoded episode must also match its PNG episode in order better than shifted by one frame either way
    (an off-by-one timestamp), per view.
    """
    from lerobot.datasets import LeRobotDataset

    video, png = converted
    info = json.loads((video / "meta" / "info.json").read_text())
    for v in VIEWS:
        feature = info["features"][f"observation.images.{v}"]
        assert feature["dtype"] == "video" and feature["info"]["video.codec"] == "av1", v
    assert list((video / "videos").glob("observation.images.image_0/*/*.mp4"))
    assert json.loads((png / "meta" / "info.json").read_text())["features"]["observation.images.image_0"][
        "dtype"
    ] == ("image")

    ref = stored_frames(png)  # (episode, frame, view) -> uint8 (64, 64, 3)
    ds, ds_png = LeRobotDataset("local/bridge", root=video), LeRobotDataset("local/bridge", root=png)
    assert len(ds) == len(ds_png) == 20
    decoded = {}  # (episode, frame, view) -> float (64, 64, 3)
    for i in range(len(ds)):
        item, item_png = ds[i], ds_png[i]
        e, t = int(item["episode_index"]), int(item["frame_index"])
        assert np.array_equal(item["action"].numpy(), item_png["action"].numpy())
        assert item["task"] == item_png["task"]
        for v in VIEWS:
            got = item[f"observation.images.{v}"].permute(1, 2, 0).numpy() * 255  # (64, 64, 3) float
            decoded[(e, t, v)] = got
            want = ref[(e, t, v)].astype(np.float64)
            if v == "image_3":
                assert not got.any()  # a black view stays exactly black
                continue
            err = np.abs(got - want)
            psnr = 10 * np.log10(255**2 / (err**2).mean())
            assert err.mean() <= 8 and psnr >= 27, (e, t, v, err.mean(), psnr)
    for e in range(2):
        for v in VIEWS[:3]:
            by_shift = {
                k: np.mean([np.abs(decoded[(e, t, v)] - ref[(e, t + k, v)]).mean() for t in range(1, 9)])
                for k in (-1, 0, 1)
            }
            assert by_shift[0] < min(by_shift[-1], by_shift[1]), (e, v, by_shift)


def test_torchcodec_loads_without_the_fallback_traceback(caplog):
    """With FFmpeg's shared libraries installed (tools/install_system_deps.sh), LeRobot picks torchcodec quietly."""
    if shutil.which("ffmpeg") is None:
        pytest.skip("FFmpeg is not installed (tools/install_system_deps.sh installs it as root)")
    from lerobot.utils.import_utils import get_safe_default_video_backend

    from lerobot_salt.data.video import video_backend

    with caplog.at_level(logging.DEBUG):
        assert get_safe_default_video_backend() == "torchcodec"
        assert video_backend() == "torchcodec"
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


class FakeDatasetHub(FakeHub):
    """The shared FakeHub, serving dataset repos too (``/api/datasets/...``) and their tags."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: dict[str, set[str]] = {}
        self.repo_types: dict[str, str] = {}

    def __call__(self, request: httpx.Request) -> httpx.Response:
        path = request.url.path
        if request.method == "POST" and path == "/api/repos/create":
            body = json.loads(request.content)
            name = f"{body['organization']}/{body['name']}" if body.get("organization") else body["name"]
            self.repo_types[name] = body.get("type", "model")
        m = re.fullmatch(r"/api/datasets/([^/]+/[^/]+)/tag/(.+)", path)
        if m:
            self.requests.append((request.method, path))
            repo, tag = m.groups()
            if request.method == "DELETE":
                if tag not in self.tags.get(repo, set()):
                    return httpx.Response(404, headers={"X-Error-Code": "RevisionNotFound"}, json={})
                self.tags[repo].discard(tag)
                return httpx.Response(200, json={})
            self.tags.setdefault(repo, set()).add(json.loads(request.content)["tag"])
            return httpx.Response(200, json={})
        if path.startswith("/api/datasets/"):  # the same routes as a model repo's
            request = httpx.Request(
                request.method,
                request.url.copy_with(path="/api/models/" + path.removeprefix("/api/datasets/")),
                headers=request.headers,
                content=request.content,
            )
        return super().__call__(request)


@pytest.fixture
def fake_hub_class():
    """``fake_hub`` (tests/fixtures/hub.py) serves this module's :class:`FakeDatasetHub`."""
    return FakeDatasetHub


def test_push_to_hub_uploads_the_converted_dataset(fake_hub, tmp_path, monkeypatch):
    from lerobot.datasets import CODEBASE_VERSION

    from lerobot_salt.scripts import convert_bridge

    raw = make_raw_dir(tmp_path / "raw", [sample_records()[:1]])
    out = tmp_path / "out"
    argv = [
        "lerobot-salt-convert-bridge", f"--raw_dir={raw}", f"--output_dir={out}", "--cameras=[image_0]",
        "--repo_id=someone/bridge_sample", "--push_to_hub=true", "--private=true", "--tags=[bridge]",
    ]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    convert_bridge.main()
    repo = "someone/bridge_sample"
    assert fake_hub.repo_types[repo] == "dataset" and fake_hub.private[repo] is True
    files = fake_hub.files(repo)
    local = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert set(local) <= set(files)  # every file of the dataset, byte for byte, plus the card
    for name, data in local.items():
        assert files[name] == data, name
    assert any(name.startswith("videos/observation.images.image_0/") for name in files)
    card = files["README.md"].decode()
    assert "bridge" in card and "LeRobot" in card and "license: apache-2.0" in card
    assert fake_hub.tags[repo] == {CODEBASE_VERSION}


def test_push_to_hub_is_refused_before_any_work(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=r"push_to_hub needs --repo_id=<user or org>/<name>.*'local/bridge'"):
        BridgeConvertConfig(push_to_hub=True)
    from lerobot_salt.scripts import convert_bridge

    raw = make_raw_dir(tmp_path / "raw", [sample_records()[:1]])
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    cfg = BridgeConvertConfig(
        raw_dir=raw, output_dir=tmp_path / "out", repo_id="someone/b", push_to_hub=True, cameras=[]
    )
    with pytest.raises(ValueError, match="HF_HUB_OFFLINE is set"):
        convert_bridge.check_can_push(cfg)
    monkeypatch.setattr(sys, "argv", ["x", f"--raw_dir={raw}", f"--output_dir={tmp_path / 'out'}",
                                      "--repo_id=someone/b", "--push_to_hub=true"])  # fmt: skip
    with pytest.raises(ValueError, match="HF_HUB_OFFLINE is set"):
        convert_bridge.main()
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.parts").exists()
