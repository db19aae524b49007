"""Row-streaming access to ``.npz`` files: read rows ``[a, b)`` of one array, write an array chunk
by chunk (the package's one writer, :mod:`treeik.npzio`). A targets file of 10^6 problems is
never loaded whole, and neither is the result.

``np.load`` reads a whole member at once; here each member's ``.npy`` header is parsed and rows
are read from one open reader per member, which moves forward only: reading the chunks in
order reads each member once (linear in its size). A zip member cannot seek (``ZipExtFile``
"seeks" by reading from its start, stored or compressed), so a read before the reader's
position reopens the member. A member that cannot be sliced this way (Fortran order, object
dtype, a newer header version) is loaded whole the first time it is read.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from treeik.errors import BatchError, TreeikError
from treeik.npzio import BlockArray, save_npz

_fmt = np.lib.format
#: What reading a damaged zip member raises (bad CRC, a corrupt deflate stream, a cut file).
_DAMAGED = (zipfile.BadZipFile, zlib.error, EOFError, OSError)


class NpzRows:
    """Lazy, row-sliceable view of the arrays of one ``.npz`` file (use as a context manager)."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        try:
            self._zip = zipfile.ZipFile(self.path)
        except (zipfile.BadZipFile, OSError) as exc:
            raise BatchError(f"{self.path}: not a readable .npz file ({exc})") from None
        self._members = {n[: -len(".npy")]: n for n in self._zip.namelist() if n.endswith(".npy")}
        self._headers: dict[str, tuple[tuple[int, ...], np.dtype, int | None]] = {}
        self._whole: dict[str, np.ndarray] = {}
        self._readers: dict[str, Any] = {}  # key -> the member's open reader, past its header
        self.bytes_read = 0  # member bytes read for rows (uncompressed): linear when in order

    def __enter__(self) -> NpzRows:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for f in self._readers.values():
            f.close()
        self._readers = {}
        self._zip.close()

    def names(self) -> list[str]:
        return list(self._members)

    def _header(self, key: str) -> tuple[tuple[int, ...], np.dtype, int | None]:
        """(shape, dtype, data offset or None when the member must be loaded whole)."""
        if key not in self._headers:
            member = self._members[key]
            try:
                with self._zip.open(member) as f:
                    version = _fmt.read_magic(f)
                    if version == (1, 0):
                        shape, fortran, dtype = _fmt.read_array_header_1_0(f)
                    elif version == (2, 0):
                        shape, fortran, dtype = _fmt.read_array_header_2_0(f)
                    else:  # a newer header: read it whole
                        whole = self._load(key)
                        shape, fortran, dtype = whole.shape, True, whole.dtype
                    data_start = f.tell()
            except ValueError as exc:
                raise BatchError(
                    f"{self.path}: array {key!r} is not a .npy array ({exc})"
                ) from None
            except _DAMAGED as exc:
                raise BatchError(f"{self.path}: array {key!r} is damaged ({exc})") from None
            claimed = int(np.prod(shape, dtype=object)) * dtype.itemsize  # exact, no overflow
            if not dtype.hasobject and claimed > self._zip.getinfo(member).file_size - data_start:
                raise BatchError(  # a lying header: refused before anything is allocated
                    f"{self.path}: array {key!r} is shorter than its header's shape {shape}"
                )
            offset = None if fortran or dtype.hasobject else data_start
            self._headers[key] = (tuple(shape), dtype, offset)
        return self._headers[key]

    def _load(self, key: str) -> np.ndarray:
        if key not in self._whole:
            try:
                with self._zip.open(self._members[key]) as f:
                    self._whole[key] = _fmt.read_array(f, allow_pickle=False)
            except (ValueError, MemoryError) as exc:
                raise BatchError(f"{self.path}: array {key!r}: {exc}") from None
            except _DAMAGED as exc:
                raise BatchError(f"{self.path}: array {key!r} is damaged ({exc})") from None
        return self._whole[key]

    def shape(self, key: str) -> tuple[int, ...]:
        return self._header(key)[0]

    def dtype(self, key: str) -> np.dtype:
        return self._header(key)[1]

    def rows(self, key: str, start: int, stop: int) -> np.ndarray:
        """Rows ``[start, stop)`` of array ``key`` (a fresh, writable array)."""
        shape, dtype, offset = self._header(key)
        stop = min(stop, shape[0])
        if offset is None:
            return np.array(self._load(key)[start:stop])
        row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        n = max(0, stop - start)
        f = self._reader(key, offset + start * row_bytes)
        data = self._read(f, n * row_bytes)
        if len(data) != n * row_bytes:
            raise BatchError(
                f"{self.path}: array {key!r} is shorter than its header's shape {shape}"
            )
        return np.frombuffer(data, dtype=dtype).reshape((n, *shape[1:])).copy()

    def _reader(self, key: str, position: int) -> Any:
        """The member's reader at byte ``position``: moved forward, or reopened to go back."""
        f = self._readers.get(key)
        if f is None or f.tell() > position:
            if f is not None:
                f.close()
            f = self._readers[key] = self._zip.open(self._members[key])
        gap = position - f.tell()
        while gap > 0:  # skipped bytes are read (a zip member has no other way forward)
            skipped = len(self._read(f, min(gap, 1 << 20)))
            if not skipped:  # past the member's end: the caller's read comes back short
                break
            gap -= skipped
        return f

    def _read(self, f: Any, size: int) -> bytes:
        try:
            data = f.read(size)
        except _DAMAGED as exc:
            raise BatchError(f"{self.path}: a damaged member ({exc})") from None
        self.bytes_read += len(data)
        return data


def write_npz_streamed(
    path: str | os.PathLike[str],
    arrays: Iterable[tuple[str, tuple[int, ...], np.dtype, Callable[[], Iterator[np.ndarray]]]],
) -> None:
    """Write an ``.npz`` atomically, each array from a generator of row chunks
    (:func:`treeik.npzio.save_npz`: ``np.savez``'s file).

    ``arrays`` yields ``(name, shape, dtype, chunks)``; ``chunks()`` yields arrays whose rows
    concatenate to ``shape``. Only one chunk is in memory at a time.
    """
    members = {name: BlockArray(shape, dtype, chunks) for name, shape, dtype, chunks in arrays}
    try:
        save_npz(path, members)
    except TreeikError as exc:
        raise BatchError(f"{path}: {exc}") from None
