"""atomic_directory and atomic_write_json: a failed write leaves the old artifact untouched, no temp behind; a
save never deletes or overwrites a file that is not from a previous save; modes follow the umask."""

import json
import os
import stat

import pytest

from lerobot_salt.atomic import atomic_directory, atomic_write_json

OWNED = ("config.json", "weights", "card.md", "shard-*.bin")


def toy(target, **kw):
    return atomic_directory(target, owned=OWNED, marker="config.json", kind="toy artifact", **kw)


def save(target, weights="v1", extra=()):
    """An artifact of the toy kind: config.json (the marker), weights, and any ``extra`` owned names."""
    with toy(target) as tmp:
        (tmp / "config.json").write_text(json.dumps({"kind": "toy"}))
        (tmp / "weights").write_text(weights)
        for name in extra:
            (tmp / name).write_text(name)
    return target


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_directory_replaces_on_success_and_keeps_old_on_failure(tmp_path):
    target = tmp_path / "artifact"
    save(target, "v1")
    assert (target / "weights").read_text() == "v1"

    with pytest.raises(RuntimeError, match="disk full"), toy(target) as tmp:
        (tmp / "weights").write_text("half")
        raise RuntimeError("disk full")
    assert (target / "weights").read_text() == "v1"  # the old artifact, intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["artifact"]  # no partial/old dirs left
    assert sorted(p.name for p in target.iterdir()) == ["config.json", "weights"]

    save(target, "v2")
    assert (target / "weights").read_text() == "v2"
    assert sorted(p.name for p in target.iterdir()) == ["config.json", "weights"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["artifact"]


def test_a_previous_artifacts_files_are_replaced_or_removed_and_foreign_files_kept(tmp_path):
    target = save(tmp_path / "artifact", "v1", extra=["card.md", "shard-0.bin"])
    (target / "notes.txt").write_text("mine")  # a user's file beside the artifact
    (target / "data").mkdir()
    (target / "data" / "x.parquet").write_text("rows")
    save(target, "v2")  # no card, no shard this time: the stale ones are ours and go
    assert sorted(p.name for p in target.iterdir()) == ["config.json", "data", "notes.txt", "weights"]
    assert (target / "weights").read_text() == "v2" and (target / "notes.txt").read_text() == "mine"
    assert (target / "data" / "x.parquet").read_text() == "rows"


def test_a_folder_that_holds_no_artifact_keeps_all_its_files(tmp_path):
    dataset = tmp_path / "dataset"  # e.g. a dataset folder, or the user's working directory
    (dataset / "meta").mkdir(parents=True)
    (dataset / "meta" / "info.json").write_text("{}")
    (dataset / "train.py").write_text("print(1)")
    save(dataset, "v1")
    assert sorted(p.name for p in dataset.iterdir()) == ["config.json", "meta", "train.py", "weights"]
    assert (dataset / "meta" / "info.json").read_text() == "{}"
    assert (dataset / "train.py").read_text() == "print(1)"


def test_a_foreign_file_with_an_owned_name_is_refused_before_the_body_runs(tmp_path):
    folder = tmp_path / "project"
    folder.mkdir()
    (folder / "weights").write_text("the user's")
    ran = []
    with (
        pytest.raises(FileExistsError, match=r"project has \['weights'\].*not from a saved toy artifact"),
        toy(folder),
    ):
        ran.append(True)
    assert not ran and (folder / "weights").read_text() == "the user's"
    assert sorted(p.name for p in folder.iterdir()) == ["weights"]
    # A marker that is_ours rejects (here: the wrong content) does not make the files ours either.
    (folder / "config.json").write_text('{"kind": "other"}')
    kind_is_toy = lambda d: json.loads((d / "config.json").read_text()).get("kind") == "toy"  # noqa: E731
    with pytest.raises(FileExistsError, match="config.json"), toy(folder, is_ours=kind_is_toy):
        pass
    assert (folder / "config.json").read_text() == '{"kind": "other"}'
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError, match="is a file, not a directory"):
        save(tmp_path / "file")


def test_save_into_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "script.py").write_text("keep me")
    save(".", "v1")
    save(".", "v2")
    assert os.getcwd() == str(tmp_path)  # the working directory was never moved away
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json", "script.py", "weights"]
    assert (tmp_path / "weights").read_text() == "v2" and (tmp_path / "script.py").read_text() == "keep me"


def test_only_owned_files_may_be_written(tmp_path):
    with pytest.raises(ValueError, match=r"wrote \['other'\]"), toy(tmp_path / "a") as tmp:
        (tmp / "config.json").write_text("{}")
        (tmp / "other").write_text("?")
    with pytest.raises(ValueError, match="did not write its marker"), toy(tmp_path / "a") as tmp:
        (tmp / "weights").write_text("?")
    assert list(tmp_path.iterdir()) == []


def test_a_crash_between_the_renames_never_leaves_a_loadable_mix(tmp_path, monkeypatch):
    target = save(tmp_path / "artifact", "v1")
    (target / "foreign.txt").write_text("keep")  # an existing, shared folder: files are moved in one by one
    real_replace = os.replace

    def crash_on_marker(src, dst):
        if str(dst).endswith("config.json"):
            raise OSError("killed")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_marker)
    with pytest.raises(OSError, match="killed"):
        save(target, "v2")
    # The new weights are in, the old marker is gone and the new one never landed: nothing claims to be whole.
    assert sorted(p.name for p in target.iterdir()) == ["foreign.txt", "weights"]


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_modes_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        target = save(tmp_path / "artifact")
        path = atomic_write_json(tmp_path / "meta" / "info.json", {"a": 1})
    finally:
        os.umask(old)
    assert mode(target) == 0o777 & ~umask  # not tempfile.mkdtemp's 0700
    assert mode(target / "config.json") == mode(target / "weights") == 0o666 & ~umask
    assert mode(path) == 0o666 & ~umask  # not tempfile.mkstemp's 0600


def test_atomic_write_json_replaces_whole_files_only(tmp_path):
    path = tmp_path / "meta" / "info.json"
    assert atomic_write_json(path, {"a": 1}, indent=1) == path
    assert json.loads(path.read_text()) == {"a": 1} and path.read_text() == '{\n "a": 1\n}'
    with pytest.raises(TypeError):
        atomic_write_json(path, {"a": object()})  # not serializable: the old file stays
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["info.json"]  # no temp file left


def test_atomic_save_figure_writes_a_whole_png_or_leaves_the_old_one(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lerobot_salt.atomic import atomic_save_figure

    path = tmp_path / "plots" / "curve.png"
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    old = os.umask(0o027)
    try:
        assert atomic_save_figure(fig, path, dpi=50) == path
    finally:
        os.umask(old)
    first = path.read_bytes()
    assert first.startswith(b"\x89PNG") and mode(path) == 0o640  # the umask's mode, not mkstemp's 0600
    with pytest.raises(ValueError):
        atomic_save_figure(fig, path, format="no-such-format")
    plt.close(fig)
    assert path.read_bytes() == first  # the failed save left the old figure
    assert sorted(p.name for p in path.parent.iterdir()) == ["curve.png"]  # and no temp file


def test_staged_directory_renames_whole_swaps_when_allowed_and_keeps_target_on_error(tmp_path):
    from lerobot_salt.atomic import staged_directory

    target = tmp_path / "dataset"
    with staged_directory(target) as build:
        assert not build.exists() and build.parent.parent == tmp_path
        build.mkdir()
        (build / "a.txt").write_text("1")
    assert (target / "a.txt").read_text() == "1"

    def refuse(t):
        raise FileExistsError(f"{t} is taken")

    with pytest.raises(FileExistsError, match="is taken"), staged_directory(target, check=refuse) as build:
        build.mkdir()
        (build / "a.txt").write_text("2")
    assert (target / "a.txt").read_text() == "1"  # refused at commit: the old directory is untouched
    with pytest.raises(RuntimeError), staged_directory(target) as build:
        build.mkdir()
        raise RuntimeError("writer crashed")
    with staged_directory(target, check=lambda t: None) as build:  # a replace the check allows: swapped
        build.mkdir()
        (build / "b.txt").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dataset"]  # no holder or replaced copy left
    empty = tmp_path / "empty"
    empty.mkdir()
    with staged_directory(empty) as build:  # an empty folder is simply replaced
        build.mkdir()
        (build / "c.txt").write_text("4")
    assert (empty / "c.txt").read_text() == "4"


def test_staged_directory_keep_on_failure_leaves_a_marked_holder_and_never_deletes_a_foreign_one(tmp_path):
    from lerobot_salt.atomic import STAGING_MARKER, check_staging, staged_directory

    target, holder = tmp_path / "out", tmp_path / "out.tmp"
    with pytest.raises(RuntimeError), staged_directory(target, keep_on_failure=True) as build:
        assert build == holder / "out"
        build.mkdir()
        (build / "half.txt").write_text("half")
        raise RuntimeError("writer crashed")
    assert not target.exists()  # left for inspection, marked for this target
    assert (holder / "out" / "half.txt").read_text() == "half"
    assert json.loads((holder / STAGING_MARKER).read_text()) == {"staging_for": "out"}

    def taken(t):  # a target that appeared while the body ran is not replaced; an empty folder is
        if t.exists() and any(t.iterdir()):
            raise FileExistsError(f"{t} is taken")

    target.mkdir()
    (target / "theirs.txt").write_text("theirs")
    with (
        pytest.raises(FileExistsError, match="is taken"),
        staged_directory(target, check=taken, keep_on_failure=True) as build,
    ):
        assert [p.name for p in holder.iterdir()] == [STAGING_MARKER]  # the crashed run's build was removed
        build.mkdir()
        (build / "a.txt").write_text("1")
    assert sorted(p.name for p in target.iterdir()) == ["theirs.txt"]  # refused at commit: untouched
    assert (holder / "out" / "a.txt").read_text() == "1"  # and the build kept
    (target / "theirs.txt").unlink()
    with staged_directory(target, check=taken, keep_on_failure=True) as build:  # an empty folder is replaced
        build.mkdir()
        (build / "a.txt").write_text("2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and (target / "a.txt").read_text() == "2"

    for marker in (None, {"staging_for": "another"}):  # unmarked, or marked for another target: not ours
        other = tmp_path / "other.tmp"
        other.mkdir(exist_ok=True)
        (other / "keep.txt").write_text("theirs")
        if marker is not None:
            (other / STAGING_MARKER).write_text(json.dumps(marker))
        before = sorted(p.name for p in other.iterdir())
        with pytest.raises(FileExistsError, match=r"other\.tmp exists and is not a staging folder.*refusing"):
            check_staging(tmp_path / "other")
        with (
            pytest.raises(FileExistsError, match=r"other\.tmp exists and is not a staging folder"),
            staged_directory(tmp_path / "other", keep_on_failure=True),
        ):
            raise AssertionError("the body must not run")
        assert sorted(p.name for p in other.iterdir()) == before
        assert (other / "keep.txt").read_text() == "theirs"
    assert not (tmp_path / "other").exists()
