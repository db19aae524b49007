"""The package's one ``.npz`` writer: ``np.savez``'s file (stored, not compressed), each member
a whole array or a :class:`BlockArray` written block by block, so a file written whole and one
written chunk by chunk are the same bytes (but the zip entries' times).

Each member's ``.npy`` header has the version ``np.save`` picks for it: 1.0 when the header fits
its 64 KiB length field, 2.0 past that (a structured dtype of thousands of fields); unlike
``np.save``, without a warning. Field names that are not Latin-1 (``np.save``'s 3.0) are refused:
numpy has no public writer of that version, and no treeik array has such names. Data sizes have no
limit in any version (zip64 members).

A bottom-layer module: it imports only :mod:`treeik.atomic` and :mod:`treeik.errors`.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from treeik.atomic import atomic_path
from treeik.errors import TreeikError

__all__ = ["BlockArray", "save_npz", "write_npz"]

_fmt = np.lib.format


@dataclass(frozen=True)
class BlockArray:
    """An array written block by block (a streamed clip's chunks, a batch's result columns):
    its whole shape and dtype, and ``blocks()`` yielding its rows in order."""

    shape: tuple[int, ...]
    dtype: Any  # anything np.dtype accepts
    blocks: Callable[[], Iterable[np.ndarray]]


def _write_header(out: BinaryIO, header: dict[str, Any]) -> None:
    """The oldest ``.npy`` header version that holds ``header``, as ``np.save`` chooses."""
    try:
        _fmt.write_array_header_1_0(out, header)  # raises before writing when it does not fit
        return
    except ValueError:  # longer than 65,535 bytes, or not Latin-1 (UnicodeEncodeError)
        pass
    try:
        _fmt.write_array_header_2_0(out, header)
    except UnicodeEncodeError:  # UTF-8 field names need .npy 3.0: numpy has no public writer
        raise TreeikError(
            f"dtype {header['descr']!r}: field names must be Latin-1 (a .npy 3.0 header has no "
            "public numpy writer; treeik writes none of its own arrays so)"
        ) from None


def write_npz(fh: BinaryIO, members: Mapping[str, np.ndarray | BlockArray]) -> None:
    """The bytes of ``np.savez(fh, **members)`` (stored, zip64 members), each member an array
    or :class:`BlockArray`. Raises :class:`TreeikError` when a member's blocks do not fill its
    shape exactly."""
    with zipfile.ZipFile(fh, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in members.items():
            fortran = False
            if not isinstance(value, BlockArray):
                a = np.asarray(value)
                fortran = bool(a.flags.fnc)  # as np.save: Fortran order kept, data as stored
                value = BlockArray(a.shape, a.dtype, lambda a=a, f=fortran: [a.T if f else a])
            dtype = np.dtype(value.dtype)
            if dtype.hasobject:
                raise TreeikError(f"{name}.npy: object arrays are not written (pickles)")
            shape = tuple(int(n) for n in value.shape)  # repr of np.int64 would differ
            header = {"descr": _fmt.dtype_to_descr(dtype), "fortran_order": fortran,
                      "shape": shape}  # fmt: skip
            written = 0  # bytes, so a block of the wrong row shape is caught too
            with zf.open(f"{name}.npy", "w", force_zip64=True) as out:
                _write_header(out, header)
                for block in value.blocks():
                    b = np.ascontiguousarray(block, dtype=dtype)
                    out.write(b.reshape(-1).view(np.uint8))  # no copy into bytes
                    written += b.nbytes
            if written != int(np.prod(shape, dtype=object)) * dtype.itemsize:
                raise TreeikError(
                    f"{name}.npy: {written} bytes written for shape {shape} of {dtype}"
                )


def save_npz(path: str | os.PathLike[str], members: Mapping[str, np.ndarray | BlockArray]) -> Path:
    """:func:`write_npz` to ``path`` atomically (:mod:`treeik.atomic`): whole or absent."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        write_npz(fh, members)
    return path
