"""Every LeRobotDataset lerobot-salt opens or creates decodes with ``data.video.video_backend()``'s choice.

Without FFmpeg's shared libraries torchcodec is installed but fails to load; LeRobot's own default
(``get_safe_default_video_backend``) then logs the whole loading error as a WARNING before falling back to
pyav. ``torchcodec_unloadable`` reproduces that failure in-process, whatever this machine has installed.
"""

import ast
import importlib.abc
import importlib.util
import logging
import sys
from pathlib import Path

import pytest

import lerobot_salt

LOAD_ERROR = "Could not load libtorchcodec. libavutil.so.56: cannot open shared object file"


class _UnloadableTorchcodec(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``torchcodec`` (it is installed) and fails to load it, as its wheel does without FFmpeg."""

    def find_spec(self, name, path=None, target=None):
        return importlib.util.spec_from_loader(name, self) if name == "torchcodec" else None

    def create_module(self, spec):
        return None

    def exec_module(self, module):
        raise RuntimeError(LOAD_ERROR)


@pytest.fixture
def torchcodec_unloadable(monkeypatch):
    monkeypatch.delitem(sys.modules, "torchcodec", raising=False)
    monkeypatch.setattr(sys, "meta_path", [_UnloadableTorchcodec(), *sys.meta_path])


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_video_backend_falls_back_to_pyav_in_one_info_line(torchcodec_unloadable, caplog):
    from lerobot.utils.import_utils import get_safe_default_video_backend

    from lerobot_salt.data.video import video_backend

    with caplog.at_level(logging.INFO):
        assert get_safe_default_video_backend() == "pyav"
    assert any(LOAD_ERROR in w for w in _warnings(caplog))  # LeRobot's fallback: the loading error, logged
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert video_backend() == "pyav"
    assert _warnings(caplog) == []
    (line,) = [r.getMessage() for r in caplog.records if r.name == "lerobot_salt.data.video"]
    assert "decoding videos with pyav" in line and "\n" not in line


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    """One 3-frame episode of 7-D state and action (no images: the backend is chosen all the same)."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("video_backend") / "tiny"
    vector = {"dtype": "float32", "shape": (7,), "names": None}
    ds = LeRobotDataset.create(
        "local/tiny", fps=5, features={"observation.state": vector, "action": vector}, root=root,
        use_videos=False, video_backend="pyav",
    )  # fmt: skip
    for t in range(3):
        ds.add_frame({"observation.state": np.full(7, t, np.float32), "action": np.ones(7, np.float32),
                      "task": "pick up the cube"})  # fmt: skip
    ds.save_episode()
    ds.finalize()
    return root


def test_a_dataset_from_lerobots_cache_opens_with_pyav_and_no_warning(
    tiny_dataset, torchcodec_unloadable, tmp_path, monkeypatch, caplog
):
    """``dataset_root`` with no root: LeRobot opens the dataset from its cache (here a temp ``HF_LEROBOT_HOME``)."""
    import lerobot.datasets.dataset_metadata as dataset_metadata
    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    from lerobot_salt.data.reading import dataset_root

    cache = tmp_path / "lerobot_home"
    (cache / "local").mkdir(parents=True)
    (cache / "local" / "tiny").symlink_to(tiny_dataset, target_is_directory=True)
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", cache)
    opened = []

    class Recorded(lerobot_dataset.LeRobotDataset):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            opened.append(self)

    monkeypatch.setattr(lerobot_dataset, "LeRobotDataset", Recorded)
    with caplog.at_level(logging.INFO):
        root = dataset_root("local/tiny", None)
    assert root == cache / "local" / "tiny"
    (dataset,) = opened
    assert dataset._video_backend == "pyav" and dataset.num_frames == 3
    assert _warnings(caplog) == []


def _dataset_calls(path: Path) -> dict[str, bool]:
    """``LeRobotDataset(...)`` / ``LeRobotDataset.create(...)`` / ``.resume(...)`` calls: where, and whether
    they pass ``video_backend=``."""
    calls = {}
    text = path.read_text()
    if "LeRobotDataset" not in text:
        return {}
    for node in ast.walk(ast.parse(text, str(path))):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        opens = isinstance(f, ast.Name) and f.id == "LeRobotDataset"
        opens |= (
            isinstance(f, ast.Attribute)
            and f.attr in ("create", "resume")
            and isinstance(f.value, ast.Name)
            and f.value.id == "LeRobotDataset"
        )
        if opens:
            where = f"{path.relative_to(Path(lerobot_salt.__file__).parent.parent)}:{node.lineno}"
            calls[where] = any(k.arg == "video_backend" for k in node.keywords)
    return calls


def test_every_dataset_lerobot_salt_opens_or_creates_names_its_video_backend():
    """A call left to LeRobot's default would log the fallback traceback on a machine without FFmpeg."""
    calls = {}
    for path in sorted(Path(lerobot_salt.__file__).parent.rglob("*.py")):
        calls.update(_dataset_calls(path))
    sites = {where.split(":")[0] for where in calls}
    assert {  # the sweep sees the package's datasets: read, evaluated, converted, generated, collected
        "lerobot_salt/data/reading.py", "lerobot_salt/policies/salt_minivla/evaluation.py",
        "lerobot_salt/data/bridge.py", "lerobot_salt/scripts/convert_bridge.py",
        "lerobot_salt/data/synthetic_io.py", "lerobot_salt/scripts/collect_simpler.py",
    } <= sites  # fmt: skip
    assert [where for where, named in calls.items() if not named] == []
