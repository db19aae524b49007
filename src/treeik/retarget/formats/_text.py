"""Numeric CSV rows written fast: the bytes of ``np.savetxt(fh, table, delimiter=",",
fmt="%.9g")`` (its optional header line included), from one ``%`` formatting per block of
rows instead of one per row (savetxt's loop: ~10 ms for a 10 s clip at 120 Hz, 4x this), or,
where Numba is loaded already (a batch worker, whose set-up compiles it: :func:`warm_up`), by
a compiled kernel that prints the digits itself (~1 ms against ~10 ms of ``%``).

The kernel's digits are exact: for ``1e-14 <= |x| < 1e9`` the product ``|x| * 10**k`` that
puts 9 significant digits before the point (``10**k`` an exact double, k <= 22) is held
exactly as the sum of two doubles (Dekker's product, no fused multiply-add), so it is rounded
to an integer as ``%.9g`` rounds the exact value (to nearest, ties to even); the other values
(zeros aside: NaN, infinities, the tiniest and largest) are formatted by ``%`` and copied in.
``%g``'s layout is then C's: fixed notation for decimal exponents -4 to 8, else ``d.ddde±XX``,
trailing zeros and a bare point dropped (``tests/test_clip_fast_paths.py``: savetxt's bytes).

Not a format (its name starts with ``_``): the ``treeik`` and ``csv`` formats share it.
"""

from __future__ import annotations

import math
import sys
from typing import BinaryIO

import numpy as np

from treeik.solvers.jit import LazyKernel, available

#: Rows formatted per ``%`` call: large enough that Python's loop is negligible, small enough
#: that the argument tuple of a long clip stays a few MB.
BLOCK_ROWS = 4096
_FORMAT = "%.9g"  # savetxt's
#: 10**0 .. 10**22: every one an exact double.
_POW10 = np.array([10.0**k for k in range(23)])
#: The magnitudes the kernel prints itself (the others: ``%``).
_FAST_LO, _FAST_HI = 1e-14, 1e9
#: Bytes a value the kernel prints can take: ``-1.23456789e-14``.
_MAX_FAST = 15
_SPLIT = 134217729.0  # 2**27 + 1: Dekker's splitter of a double into two 26-bit halves


def _product(a: float, b: float) -> tuple[float, float]:
    """``a * b`` exactly as ``hi + lo`` (Dekker's two-product, no overflow here)."""
    p = a * b
    c = _SPLIT * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLIT * b
    bh = c - (c - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _digits9(a: float, k: int, pow10: np.ndarray) -> int:
    """``a * 10**k`` (``0 <= k <= 22``) rounded to an integer, to nearest, ties to even."""
    hi, lo = _product(a, pow10[k])
    n = math.floor(hi)
    f = hi - n  # exact: hi < 2**31, n its integer part
    if f < 0.25:  # the exact fraction f + lo is below a half (|lo| <= ulp(hi) / 2 < 2**-22)
        return int(n)
    h = f - 0.5  # exact (Sterbenz)
    if h > -lo:
        return int(n) + 1
    if h < -lo:
        return int(n)
    return int(n) + (int(n) & 1)  # a tie: to even


def _put_digits(out: np.ndarray, i: int, dig: np.ndarray, a: int, b: int) -> int:
    """Copy the ASCII digits ``dig[a:b]`` to ``out`` at ``i``; the end."""
    for j in range(a, b):
        out[i] = dig[j]
        i += 1
    return i


def _put_g(out: np.ndarray, i: int, x: float, pow10: np.ndarray, dig: np.ndarray) -> int:
    """Write ``'%.9g' % x`` at ``i`` for a finite ``x`` that is 0 or within the fast range
    (``dig``: 9 bytes of scratch); the end."""
    if x == 0.0:
        if math.copysign(1.0, x) < 0.0:
            out[i] = 45
            i += 1
        out[i] = 48
        return i + 1
    if x < 0.0:
        out[i] = 45
        i += 1
        x = -x
    e = math.floor(math.log10(x))  # the decimal exponent, perhaps one off
    d = _digits9(x, min(8 - e, 22), pow10)
    if d < 100_000_000 and 8 - e < 22:  # e one too high
        e -= 1
        d = _digits9(x, 8 - e, pow10)
    if d >= 1_000_000_000:  # e one too low, or rounded up to 10**9
        if 8 - e - 1 >= 0:
            e += 1
            d = _digits9(x, 8 - e, pow10)
        if d >= 1_000_000_000:
            d //= 10
            e += 1
    for j in range(8, -1, -1):
        dig[j] = 48 + d % 10
        d //= 10
    keep = 9
    while keep > 1 and dig[keep - 1] == 48:  # %g drops the trailing zeros
        keep -= 1
    if -4 <= e < 9:
        if e < 0:
            out[i] = 48
            out[i + 1] = 46
            i += 2
            for _ in range(-e - 1):
                out[i] = 48
                i += 1
            return _put_digits(out, i, dig, 0, keep)
        if keep <= e + 1:  # an integer: its digits, no point
            return _put_digits(out, i, dig, 0, e + 1)
        i = _put_digits(out, i, dig, 0, e + 1)
        out[i] = 46
        return _put_digits(out, i + 1, dig, e + 1, keep)
    i = _put_digits(out, i, dig, 0, 1)
    if keep > 1:
        out[i] = 46
        i = _put_digits(out, i + 1, dig, 1, keep)
    out[i] = 101  # e
    out[i + 1] = 45 if e < 0 else 43
    a = abs(e)
    if a >= 100:
        out[i + 2] = 48 + a // 100
        i += 1
    out[i + 2] = 48 + a // 10 % 10
    out[i + 3] = 48 + a % 10
    return i + 4


def format_rows(
    table: np.ndarray,
    slow: np.ndarray,
    texts: np.ndarray,
    starts: np.ndarray,
    out: np.ndarray,
    pow10: np.ndarray,
) -> int:
    """``table`` ``(T, C)`` as ``%.9g`` comma-separated lines into ``out``; the flat indices
    ``slow`` (ascending) are copied from ``texts[starts[j]:starts[j + 1] - 1]`` instead (each
    text followed by one separator byte). The end."""
    T, C = table.shape
    dig = np.empty(9, dtype=np.uint8)
    i = 0
    j = 0
    for t in range(T):
        for c in range(C):
            if c:
                out[i] = 44
                i += 1
            if j < slow.size and slow[j] == t * C + c:
                for b in range(starts[j], starts[j + 1] - 1):
                    out[i] = texts[b]
                    i += 1
                j += 1
            else:
                i = _put_g(out, i, table[t, c], pow10, dig)
        out[i] = 10
        i += 1
    return i


KERNEL = LazyKernel(
    entries=[format_rows],
    jitable=[_product, _digits9, _put_digits, _put_g],
    sources=[sys.modules[__name__]],
)


def write_rows(fh: BinaryIO, table: np.ndarray, header: str | None = None) -> None:
    """Write ``table`` ``(T, C)`` as savetxt's ``%.9g`` comma-separated lines (``header``, if
    given, first on its own line), encoded as savetxt encodes them (latin-1)."""
    table = np.asarray(table, dtype=float)
    if table.ndim == 1:  # savetxt writes a 1-d array one value a line
        table = table[:, None]
    if header is not None:
        fh.write((header + "\n").encode("latin1"))
    if table.size and available() and "numba" in sys.modules:
        fh.write(compiled_rows(table))
        return
    row = ",".join([_FORMAT] * table.shape[1]) + "\n"
    for a in range(0, table.shape[0], BLOCK_ROWS):
        block = table[a : a + BLOCK_ROWS]
        fh.write(((row * block.shape[0]) % tuple(block.ravel().tolist())).encode("latin1"))


def compiled_rows(table: np.ndarray) -> bytes:
    """The lines of :func:`write_rows` for ``table`` ``(T, C)`` (floats) by the compiled kernel
    (Numba must be importable)."""
    table = np.ascontiguousarray(table, dtype=float)
    a = np.abs(table)
    slow = np.flatnonzero(~((a >= _FAST_LO) & (a < _FAST_HI) | (table == 0.0)))
    # The values left to ``%`` (a still joint's 1e-18 rad: 5,500 of a 10 s walk's 43,000),
    # formatted in one call, each followed by a comma.
    text = ((_FORMAT + ",") * slow.size % tuple(table.flat[slow].tolist())).encode("latin1")
    texts = np.frombuffer(text, dtype=np.uint8)
    starts = np.zeros(slow.size + 1, dtype=np.int64)
    starts[1:] = np.flatnonzero(texts == 44) + 1
    out = np.empty(table.size * (_MAX_FAST + 1) + texts.size, dtype=np.uint8)
    n = KERNEL.compile()[0](table, slow.astype(np.int64), texts, starts, out, _POW10)
    return out[:n].tobytes()


def warm_up() -> None:
    """Compile the kernel (or load it from the disk cache) now: a batch worker's set-up."""
    compiled_rows(np.array([[1.5, -2.5e-30]]))
