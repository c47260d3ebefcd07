"""atomic_directory and atomic_write_json: a failed write leaves the old artifact untouched, no temp behind."""

import json

import pytest

from lerobot_salt.atomic import atomic_directory, atomic_write_json


def test_atomic_directory_replaces_on_success_and_keeps_old_on_failure(tmp_path):
    target = tmp_path / "artifact"
    with atomic_directory(target) as tmp:
        (tmp / "weights").write_text("v1")
    assert (target / "weights").read_text() == "v1"

    with pytest.raises(RuntimeError, match="disk full"), atomic_directory(target) as tmp:
        (tmp / "weights").write_text("half")
        raise RuntimeError("disk full")
    assert (target / "weights").read_text() == "v1"  # the old artifact, intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["artifact"]  # no partial/old dirs left

    with atomic_directory(target) as tmp:
        (tmp / "weights").write_text("v2")
    assert (target / "weights").read_text() == "v2" and sorted(p.name for p in target.iterdir()) == [
        "weights"
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["artifact"]


def test_atomic_write_json_replaces_whole_files_only(tmp_path):
    path = tmp_path / "meta" / "info.json"
    assert atomic_write_json(path, {"a": 1}, indent=1) == path
    assert json.loads(path.read_text()) == {"a": 1} and path.read_text() == '{\n "a": 1\n}'
    with pytest.raises(TypeError):
        atomic_write_json(path, {"a": object()})  # not serializable: the old file stays
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["info.json"]  # no temp file left
