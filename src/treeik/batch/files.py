"""Atomic outputs and content hashes: what a batch writes is either whole or absent.

The atomic writers are :mod:`treeik.atomic`'s (the package's one implementation: a temporary
name in the same folder, fsync, rename), re-exported here with the batch's own helpers; a
batch's ``.npz`` files are :mod:`treeik.npzio`'s (:func:`~treeik.npzio.save_npz`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

from treeik.atomic import atomic_path, make_temp_dir, remove_leftovers, replace_dir

__all__ = [
    "atomic_path",
    "remove_leftovers",
    "replace_dir",
    "sha256_bytes",
    "sha256_file",
    "write_bytes_atomic",
    "write_dir_atomic",
]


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


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_dir_atomic(path: str | os.PathLike[str], files: Mapping[str, bytes]) -> None:
    """Write a folder of files (relative names → contents) and rename it to ``path``.

    An existing folder at ``path`` is replaced: moved aside first, removed after the rename.
    """
    path = Path(path)
    tmp = make_temp_dir(path)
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
