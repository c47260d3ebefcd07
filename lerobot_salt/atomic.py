"""Atomic writes of artifact directories and files: nothing half-written is ever left under the final name.

:func:`atomic_directory` saves an artifact (a tokenizer, a built LM) into a directory that may already exist.
It never deletes or overwrites a file it does not own. The caller says what is ours:

- ``owned``: the file names (``fnmatch`` patterns) an artifact of ours may hold, e.g. ``tokenizer_config.json``,
  ``model.safetensors``, ``README.md``;
- ``marker``: one of them, whose presence (checked by ``is_ours``) marks the directory as holding a previous
  artifact of ours. Without a valid marker no file in the directory is ours, whatever its name.

Then:

- ``target`` does not exist: the artifact is built in a sibling temp directory and renamed into place, whole;
- ``target`` is a directory (``save_pretrained(".")`` included): the artifact is built in a hidden temp
  directory inside it and its files are moved in beside whatever is there, as ``transformers``'
  ``save_pretrained`` writes. Foreign files are kept; the files of a previous artifact of ours are replaced
  (or removed when the new artifact lacks them). A foreign file with an owned name (a user's ``README.md`` in
  a folder that holds no artifact) is never overwritten: the save is refused before it starts, naming it.

A crash inside the ``with`` body leaves ``target`` untouched. A crash while committing leaves the old
artifact, the new one, or -- only during the few renames into an existing directory -- an incomplete new
artifact *without its marker* (the old marker is removed first, the new one moved in last), which loaders
refuse: never a mix of old and new files. (A later save into that directory is then refused, naming the
left-over files, until they are removed: without a marker nothing there is provably ours.)

File and directory modes follow the process umask, as a plain ``open()`` / ``mkdir()`` gives them, not the
0700 / 0600 of ``tempfile`` (and of safetensors' own temp file), so a shared machine's other users can read
the artifact as they can any Hugging Face one.
"""

from __future__ import annotations

import fnmatch
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def _umask() -> int:
    """The process umask, read without changing it where the OS allows (``/proc``), else set and restored."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def chmod_like_umask(path: str | os.PathLike) -> None:
    """Give ``path`` the mode a plain ``open()`` / ``mkdir()`` would: 0666 (files) or 0777 (dirs) minus umask."""
    base = 0o777 if Path(path).is_dir() else 0o666
    os.chmod(path, base & ~_umask())


def _matches(name: str, owned: Collection[str]) -> bool:
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in owned)


@contextmanager
def atomic_directory(
    target: str | os.PathLike,
    *,
    owned: Collection[str],
    marker: str,
    is_ours: Callable[[Path], bool] | None = None,
    kind: str = "lerobot-salt artifact",
) -> Iterator[Path]:
    """Yield an empty temp directory to write the artifact into; on success its files land in ``target``.

    Args:
        target: the artifact directory (``"."`` is fine); created with its parents when missing.
        owned: ``fnmatch`` patterns of every file name the artifact may hold; the body may write only those
            (flat: no sub-directories).
        marker: the owned file that marks a directory as holding a previous artifact of ours.
        is_ours: ``is_ours(directory)`` -> whether its marker really is ours (default: the marker is a file).
        kind: what the artifact is, for error messages ("lerobot-salt action tokenizer").

    Raises:
        FileExistsError: before the body runs, when ``target`` is a file, or a directory without a valid
            marker that already holds a file with an owned name (it is not ours to overwrite).
    """
    if not _matches(marker, owned):
        raise ValueError(f"marker {marker!r} must be one of the owned names {sorted(owned)}")
    target = Path(os.path.abspath(target))  # "." -> the working directory, which has a name
    check = is_ours or (lambda d: (d / marker).is_file())
    _refuse_foreign(target, owned, marker, check, kind)
    if target.is_dir():  # inside: same filesystem, and the parent of "." need not be writable
        tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=target))
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    try:
        yield tmp
        written = sorted(p.name for p in tmp.iterdir())
        stray = [n for n in written if not (tmp / n).is_file() or not _matches(n, owned)]
        if stray:
            raise ValueError(
                f"{kind} save wrote {stray}, which are not among its owned files {sorted(owned)}"
            )
        if marker not in written:
            raise ValueError(f"{kind} save did not write its marker file {marker!r}")
        for name in written:  # some writers (safetensors) go through a 0600 temp file of their own
            chmod_like_umask(tmp / name)
        if not target.exists():
            chmod_like_umask(tmp)
            tmp.rename(target)
            return
        _refuse_foreign(target, owned, marker, check, kind)  # again: the body may have run for a while
        ours, foreign = _ours_and_foreign(target, owned, check)
        for name in sorted(ours, key=lambda n: n != marker):  # the old marker first: no mix is ever loadable
            (target / name).unlink()
        for name in sorted(written, key=lambda n: n == marker):  # the new marker last
            os.replace(tmp / name, target / name)
        if foreign:
            logger.info("saved the %s into %s, beside %d entries not part of it", kind, target, len(foreign))
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def _ours_and_foreign(
    target: Path, owned: Collection[str], check: Callable[[Path], bool]
) -> tuple[list[str], list[str]]:
    """Names in ``target`` that belong to a previous artifact of ours, and every other name."""
    names = sorted(p.name for p in target.iterdir() if not p.name.startswith(".partial-"))
    if not check(target):
        return [], names
    ours = [
        n for n in names if _matches(n, owned) and (target / n).is_file() and not (target / n).is_symlink()
    ]
    return ours, [n for n in names if n not in ours]


def _refuse_foreign(
    target: Path, owned: Collection[str], marker: str, check: Callable[[Path], bool], kind: str
) -> None:
    if target.exists() and not target.is_dir():
        raise FileExistsError(f"{target} is a file, not a directory: choose another path for the {kind}")
    if not target.is_dir():
        return
    _, foreign = _ours_and_foreign(target, owned, check)
    clash = [n for n in foreign if _matches(n, owned)]
    if clash:
        why = "are not plain files" if check(target) else f"are not from a saved {kind} (no valid {marker})"
        raise FileExistsError(
            f"{target} has {clash}, which saving the {kind} would overwrite and which {why}: refusing to "
            "touch them; save into a new or empty directory, or move those files away"
        )


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any]) -> Path:
    """Create ``path`` whole or not at all: ``write(tmp)`` fills a sibling temp file, then ``os.replace``.

    The temp file keeps ``path``'s suffix (a writer that picks its format from the name, such as matplotlib's
    ``savefig``, sees the right one) and is removed when ``write`` fails. The file gets the mode a plain
    ``open(path, "w")`` would (0666 minus the umask), not ``mkstemp``'s 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        chmod_like_umask(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def atomic_write_json(path: str | os.PathLike, payload: Any, indent: int = 2) -> Path:
    """Write ``payload`` as JSON to ``path`` atomically (:func:`atomic_write_text`)."""
    return atomic_write_text(path, json.dumps(payload, indent=indent))


def atomic_save_figure(fig: Any, path: str | os.PathLike, **savefig_kwargs: Any) -> Path:
    """``fig.savefig(path, **savefig_kwargs)`` atomically (:func:`atomic_write`); the figure stays open."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, **savefig_kwargs))


# The marker file that makes ``<target>.tmp`` a staging folder of ours (``staged_directory(keep_on_failure=True)``).
STAGING_MARKER = ".lerobot-salt-staging.json"


def staging_holder(target: str | os.PathLike) -> Path:
    """The fixed staging folder ``<target>.tmp`` of ``staged_directory(target, keep_on_failure=True)``."""
    target = Path(target)
    return target.with_name(target.name + ".tmp")


def _staging_is_ours(holder: Path, target: Path) -> bool:
    """``holder`` is a plain folder holding our marker, written for ``target``'s name."""
    marker = holder / STAGING_MARKER
    if holder.is_symlink() or not holder.is_dir() or marker.is_symlink() or not marker.is_file():
        return False
    try:
        return json.loads(marker.read_text()).get("staging_for") == target.name
    except (OSError, ValueError, AttributeError):
        return False


def check_staging(target: str | os.PathLike) -> None:
    """Refuse a ``<target>.tmp`` that is not a staging folder of ours (run it before any work starts).

    Ours: a plain folder holding ``STAGING_MARKER`` written for ``target``'s name, or an empty folder (a run
    of ours interrupted before it wrote the marker: nothing to lose).

    Raises:
        FileExistsError: naming the folder, which is left as it is.
    """
    target = Path(target)
    holder = staging_holder(target)
    if not (holder.exists() or holder.is_symlink()) or _staging_is_ours(holder, target):
        return
    if holder.is_dir() and not holder.is_symlink() and not any(holder.iterdir()):
        return  # empty: an interrupted run of ours that had not written its marker yet; nothing to lose
    raise FileExistsError(
        f"{holder} exists and is not a staging folder of lerobot-salt (no {STAGING_MARKER} for "
        f"{target.name}): refusing to delete it; move it away or choose another output_dir"
    )


def _marked_holder(target: Path) -> Path:
    """Make ``<target>.tmp`` afresh (a folder of ours left by an interrupted run is removed) and mark it ours."""
    holder = staging_holder(target)
    check_staging(target)
    if holder.is_dir():
        logger.info("removing %s, left by an interrupted run", holder)
        shutil.rmtree(holder)
    holder.mkdir(parents=True)
    atomic_write_json(holder / STAGING_MARKER, {"staging_for": target.name}, indent=1)
    return holder


@contextmanager
def staged_directory(
    target: str | os.PathLike,
    check: Callable[[Path], None] | None = None,
    *,
    keep_on_failure: bool = False,
) -> Iterator[Path]:
    """Yield a path (not yet created) beside ``target``; on success it becomes ``target``, whole.

    The caller builds a directory at the yielded path (a dataset writer creates it). On success ``check``
    (when given) runs again on ``target`` (it may have changed while the body ran), an empty ``target``
    folder is removed, and the build is renamed into place. A ``target`` that still exists then (one the
    caller's check allowed to be replaced) is swapped out first and removed afterwards; if the swap fails it
    is put back. Nothing half-built is ever left under the final name.

    The build's holder (beside ``target``, so the rename stays on one filesystem) is, by default, a fresh
    hidden ``.<name>.partial-*`` folder, removed on error and on success alike (with a replaced ``target``).
    With ``keep_on_failure`` it is the fixed folder ``<target>.tmp`` (:func:`staging_holder`), marked ours by
    ``STAGING_MARKER``: on error it is left for inspection, and the next run removes it before building; a
    ``<target>.tmp`` we did not write is refused (:func:`check_staging`), never deleted. The build may write
    siblings of its own into the holder (LeRobot's v2.1 converter does); they go with it.

    Args:
        target: the final directory; its parent is created when missing.
        check: ``check(target)`` raises when ``target`` may not be replaced (e.g. ``FileExistsError``).
        keep_on_failure: build in the marked ``<target>.tmp`` and leave it there when the body or the commit
            fails.

    Raises:
        FileExistsError: before the body runs, with ``keep_on_failure``, for a ``<target>.tmp`` not ours.
    """
    target = Path(target)
    if keep_on_failure:
        holder = _marked_holder(target)
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        holder = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    build = holder / target.name
    done = False
    try:
        yield build
        if check is not None:
            check(target)
        if target.is_dir() and not target.is_symlink() and not any(target.iterdir()):
            target.rmdir()
        if target.exists():  # a replace the check allowed: swap, then the old copy goes with the holder
            os.replace(target, holder / "replaced")
            try:
                os.replace(build, target)
            except OSError:
                os.replace(holder / "replaced", target)  # put the old directory back before cleaning up
                raise
        else:
            os.rename(build, target)
        chmod_like_umask(target)
        done = True
    finally:
        if done or not keep_on_failure:
            shutil.rmtree(holder, ignore_errors=True)
