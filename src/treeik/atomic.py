"""Atomic writes, the one implementation for the package: a file or folder is whole or absent.

Everything goes to a temporary name in the destination's folder (``.NAME.XXXXXXXX.tmp``), is
flushed to disk (``fsync``) and renamed over its final name (``os.replace`` is atomic on one
file system), so a process killed at any moment leaves complete outputs or none, never a
half-written one. ``mkstemp`` / ``mkdtemp`` make their entries private (0600 / 0700); what is
renamed into place gets ordinary permissions instead (0666 / 0777 less the umask), like any
file the user writes. What a killed writer left is removed by :func:`remove_leftovers`.

A bottom-layer module: it imports nothing of treeik.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "atomic_path",
    "make_temp_dir",
    "remove_leftovers",
    "replace_dir",
    "stage_file",
    "write_atomic",
]


def umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_file(path: str | os.PathLike[str]) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def _fsync_dir(folder: str | os.PathLike[str]) -> None:
    """Make a rename in ``folder`` durable (where the platform lets a folder be opened)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _temp_file(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(tmp)


def _ordinary_file(tmp: Path, sync: bool = True) -> None:
    """fsync ``tmp`` (with ``sync``) and give it ordinary permissions (mkstemp's are 0600)."""
    if sync:
        _fsync_file(tmp)
    os.chmod(tmp, 0o666 & ~umask())


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; renamed to ``path`` (fsynced, ordinary
    permissions) if the block ends without error, removed otherwise."""
    path = Path(path)
    tmp = _temp_file(path)
    try:
        yield tmp
        _ordinary_file(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> Path:
    """Write ``data`` (str: UTF-8) to ``path`` atomically, creating its folder; returns it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return path


def stage_file(
    path: str | os.PathLike[str], write: Callable[[BinaryIO], object], *, sync: bool = True
) -> Path:
    """``write(fh)`` into a temporary file beside ``path``, fsynced, with ordinary permissions;
    returns the temporary path for the caller to ``os.replace`` (several files committed
    together after all were written). Nothing is left when ``write`` fails.

    ``sync=False``: not fsynced, for a file inside a folder that :func:`replace_dir` renames
    into place (it fsyncs every file first: a second fsync cost a clip's three files ~20 ms)."""
    path = Path(path)
    tmp = _temp_file(path)
    try:
        with open(tmp, "wb") as fh:
            write(fh)
        _ordinary_file(tmp, sync)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def make_temp_dir(path: str | os.PathLike[str]) -> Path:
    """An empty folder beside ``path`` (``.NAME.XXXXXXXX.tmp``, ordinary permissions) to fill
    and then rename to ``path`` with :func:`replace_dir`."""
    path = Path(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    tmp.chmod(0o777 & ~umask())  # mkdtemp's folder is private; the outputs are ordinary
    return tmp


def replace_dir(
    tmp: str | os.PathLike[str],
    path: str | os.PathLike[str],
    guard: Callable[[], object] | None = None,
) -> None:
    """Rename the folder ``tmp`` to ``path`` (same file system), its files fsynced first. An
    existing folder at ``path`` is moved aside first and removed after the rename.

    ``guard()`` runs last before anything moves; what it raises stops the rename."""
    tmp, path = Path(tmp), Path(path)
    tmp.chmod(0o777 & ~umask())
    for f in tmp.rglob("*"):
        if f.is_file() and not f.is_symlink():
            _fsync_file(f)
    if guard is not None:
        guard()
    old = None
    if path.exists():
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        os.replace(path, old)
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def merge_dir(tmp: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """Put the files of the folder ``tmp`` at ``path``: rename ``tmp`` to it, or, if the folder
    exists, rename each file over its namesake there (a file of ``path`` that ``tmp`` lacks
    stays: a single-clip run writes into a folder the user may keep other files in)."""
    tmp, path = Path(tmp), Path(path)
    if path.exists():
        for f in tmp.iterdir():
            f.replace(path / f.name)
        tmp.rmdir()
    else:
        tmp.rename(path)


#: What the writers above leave beside ``NAME`` when their process is killed mid-write: the
#: temporary file or folder (``tempfile``'s 8 random characters) and a folder moved aside.
_LEFTOVER = re.compile(r"\.(.+)\.(?:[a-z0-9_]{8}\.tmp|old-[0-9]+)")


def intended_path(path: str | os.PathLike[str]) -> Path:
    """The path a temporary name of the writers above stands for (``DIR/.NAME.XXXXXXXX.tmp``
    -> ``DIR/NAME``), for an error message; any other path as it is."""
    path = Path(path)
    m = _LEFTOVER.fullmatch(path.name)
    return path.with_name(m.group(1)) if m else path


def remove_leftovers(paths: Iterable[str | os.PathLike[str]]) -> int:
    """Remove what killed writers of ``paths`` left beside them (``.NAME.XXXXXXXX.tmp``,
    ``.NAME.old-PID``); nothing else in their folders is touched. Returns how many entries.

    Only while no other process writes these paths: a batch calls it before its workers
    start, and for one task after the worker that held it died. One listing per folder.
    """
    names: dict[Path, set[str]] = {}
    for p in paths:
        p = Path(p)
        names.setdefault(p.parent, set()).add(p.name)
    removed = 0
    for folder, mine in names.items():
        if not folder.is_dir():
            continue
        for entry in folder.iterdir():
            m = _LEFTOVER.fullmatch(entry.name)
            if m is None or m.group(1) not in mine:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
            removed += 1
    return removed
