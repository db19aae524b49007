"""Numeric CSV rows written fast: the bytes of ``np.savetxt(fh, table, delimiter=",",
fmt="%.9g")`` (its optional header line included), from one ``%`` formatting per block of
rows instead of one per row (savetxt's loop: ~10 ms for a 10 s clip at 120 Hz, 4x this).

Not a format (its name starts with ``_``): the ``treeik`` and ``csv`` formats share it.
"""

from __future__ import annotations

from typing import BinaryIO

import numpy as np

#: Rows formatted per ``%`` call: large enough that Python's loop is negligible, small enough
#: that the argument tuple of a long clip stays a few MB.
BLOCK_ROWS = 4096


def write_rows(fh: BinaryIO, table: np.ndarray, header: str | None = None) -> None:
    """Write ``table`` ``(T, C)`` as savetxt's ``%.9g`` comma-separated lines (``header``, if
    given, first on its own line), encoded as savetxt encodes them (latin-1)."""
    table = np.asarray(table, dtype=float)
    if table.ndim == 1:  # savetxt writes a 1-d array one value a line
        table = table[:, None]
    if header is not None:
        fh.write((header + "\n").encode("latin1"))
    row = ",".join(["%.9g"] * table.shape[1]) + "\n"
    for a in range(0, table.shape[0], BLOCK_ROWS):
        block = table[a : a + BLOCK_ROWS]
        fh.write(((row * block.shape[0]) % tuple(block.ravel().tolist())).encode("latin1"))
