"""Atomic outputs and content hashes: what a batch writes is either whole or absent.

Every output goes to a temporary name in the same folder, is flushed to disk and then renamed
over its final name (``os.replace`` is atomic on one file system), so a run killed at any moment
leaves complete files or none, never a half-written one.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np


def sha256_bytes(*parts: bytes) -> str:
    """Hex SHA-256 of the concatenated ``parts``."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return h.hexdigest()


def sha256_file(path: str | os.PathLike[str], block: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in blocks (bounded memory)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed to ``path`` if the block ends without error."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's file is private; outputs are ordinary
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def savez_atomic(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> None:
    """``np.savez`` to ``path`` (which should end in ``.npz``), atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def write_dir_atomic(path: str | os.PathLike[str], files: Mapping[str, bytes]) -> None:
    """Write a folder of files (relative names → contents) and rename it to ``path``.

    An existing folder at ``path`` is replaced: moved aside first, removed after the rename.
    """
    path = Path(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        for name, data in files.items():
            target = (tmp / name).resolve()
            if tmp.resolve() not in target.parents:  # a worker's reply never writes elsewhere
                raise ValueError(f"output name {name!r} leaves its folder")
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        replace_dir(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def replace_dir(tmp: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """Rename the folder ``tmp`` to ``path`` (same file system). An existing folder at ``path``
    is moved aside first and removed after the rename."""
    path = Path(path)
    Path(tmp).chmod(0o777 & ~_umask())  # mkdtemp's folder is private; the outputs are ordinary
    old = None
    if path.exists():
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


#: What the writers above leave beside ``NAME`` when their process is killed mid-write: the
#: temporary file or folder (``tempfile``'s 8 random characters) and a folder moved aside.
_LEFTOVER = re.compile(r"\.(.+)\.(?:[a-z0-9_]{8}\.tmp|old-[0-9]+)")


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
