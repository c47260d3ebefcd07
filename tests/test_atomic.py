"""atomic_directory: a failed write leaves the old artifact untouched and no temp directory behind."""

import pytest

from lerobot_salt.atomic import atomic_directory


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
