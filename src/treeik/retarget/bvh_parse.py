"""A BVH file's frame rows parsed by a compiled kernel (Numba): the same doubles as NumPy's
``loadtxt`` and ``float()``, 4-6x faster (a 10 s clip at 120 Hz, 115,000 numbers: 3-6 ms of
CPU against ~21 ms).

Each token is read as ``[+-]digits[.digits][(e|E)[+-]digits]``. Up to 15 significant digits
and a decimal exponent within ±22, ``m * 10**e`` (or ``m / 10**-e``) is one correctly rounded
operation on two exact doubles (Clinger's fast path), so it is the nearest double, as
``float()`` gives; the tokens of that grammar outside it (``7.29e-15``, 16 or more digits)
are copied out to one line that ``loadtxt`` converts (as ``float()`` does). Anything else
(``nan``, ``1_0``, a character not ASCII, a row of another length) makes
:func:`compiled_rows` return None and NumPy's reader decide
(:func:`treeik.retarget.bvh_frames.fast_rows`), so a file the kernel takes gives what
``loadtxt`` gives, bit for bit (``tests/test_bvh_parse.py``).

The kernel runs where Numba is loaded already (a batch worker, whose set-up compiles it:
:func:`warm_up`); a one-off read does not load Numba for it (0.2-0.3 s against ~20 ms).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from treeik.solvers.jit import LazyKernel, available

#: 10**0 .. 10**22: every one an exact double (10**22 < 2**53 * 2**22, and 5**22 < 2**53).
_POW10 = np.array([10.0**k for k in range(23)])
_FAST, _SLOW, _BAD = 0, 1, 2  # a token's kind
_MAX_DIGITS = 15  # significant digits whose integer is exact in a double (< 2**53)
_MAX_EXP_DIGITS = 4


def _digits(buf: np.ndarray, i: int, n: int, m: int, sig: int) -> tuple[int, int, int, int]:
    """The run of ASCII digits at ``i``: (its end, ``m`` with the run's first significant
    digits appended while there are at most 15, the run's length, the significant digits)."""
    d = 0
    while i < n:
        b = buf[i]
        if b < 48 or b > 57:
            break
        if m > 0 or b != 48:
            sig += 1
        if sig <= _MAX_DIGITS:
            m = m * 10 + (b - 48)
        d += 1
        i += 1
    return i, m, d, sig


def _exponent(buf: np.ndarray, i: int, n: int) -> tuple[int, int, int]:
    """The signed exponent after an ``e`` at ``i``: (its end, its value, its kind)."""
    neg = False
    if i < n and (buf[i] == 45 or buf[i] == 43):  # - +
        neg = buf[i] == 45
        i += 1
    x = 0
    d = 0
    while i < n and 48 <= buf[i] <= 57:
        if d < _MAX_EXP_DIGITS:
            x = x * 10 + (buf[i] - 48)
        d += 1
        i += 1
    if d == 0:
        return i, 0, _BAD
    return i, -x if neg else x, _SLOW if d > _MAX_EXP_DIGITS else _FAST


def _token(buf: np.ndarray, i: int, n: int) -> tuple[int, float, int]:
    """The number at ``i``: (its end, its value when its kind is fast, its kind)."""
    neg = False
    if i < n and (buf[i] == 45 or buf[i] == 43):
        neg = buf[i] == 45
        i += 1
    i, m, d, sig = _digits(buf, i, n, 0, 0)
    e = 0
    if i < n and buf[i] == 46:  # .
        i, m, f, sig = _digits(buf, i + 1, n, m, sig)
        d += f
        e = -f
    if d == 0:
        return i, 0.0, _BAD
    kind = _FAST if sig <= _MAX_DIGITS else _SLOW
    if i < n and (buf[i] | 32) == 101:  # e E
        i, x, kx = _exponent(buf, i + 1, n)
        if kx == _BAD:
            return i, 0.0, _BAD
        kind = max(kind, kx)
        e += x
    if i < n and buf[i] != 32 and buf[i] != 9 and buf[i] != 10:  # not a separator next
        return i, 0.0, _BAD
    if kind == _SLOW or e > 22 or (e < -22 and m > 0):
        return i, 0.0, _SLOW
    v = 0.0 if m == 0 else (m * _POW10[e] if e >= 0 else m / _POW10[-e])
    return i, -v if neg else v, _FAST


def _blanks(buf: np.ndarray, i: int, n: int) -> int:
    while i < n and (buf[i] == 32 or buf[i] == 9):
        i += 1
    return i


def parse_rows(
    buf: np.ndarray, out: np.ndarray, slow: np.ndarray, spill: np.ndarray
) -> tuple[int, int]:
    """Fill ``out`` ``(rows, columns)`` from ``buf`` (ASCII bytes, rows separated by ``\\n``):
    (the tokens outside the fast path, their length in ``spill``), those tokens' flat indices
    in ``slow`` and their bytes in ``spill``, one space after each; (-1, 0) when ``buf`` is
    not rows of exactly that many numbers of the grammar."""
    n = buf.shape[0]
    i = 0
    n_slow = 0
    n_spill = 0
    rows, cols = out.shape
    for r in range(rows):
        for c in range(cols):
            i = _blanks(buf, i, n)
            start = i
            i, v, kind = _token(buf, i, n)
            if kind == _BAD:
                return -1, 0
            if kind == _SLOW:
                slow[n_slow] = r * cols + c
                n_slow += 1
                for j in range(start, i):
                    spill[n_spill] = buf[j]
                    n_spill += 1
                spill[n_spill] = 32
                n_spill += 1
            out[r, c] = v
        i = _blanks(buf, i, n)
        if i < n and buf[i] != 10:  # more numbers on the row
            return -1, 0
        i += 1
    return (n_slow, n_spill) if i >= n else (-1, 0)


KERNEL = LazyKernel(
    entries=[parse_rows],
    jitable=[_digits, _exponent, _token, _blanks],
    sources=[sys.modules[__name__]],
)


def compiled_rows(
    rows: Sequence[str], n_channels: int, jit: bool | None = None
) -> np.ndarray | None:
    """The rows ``(len(rows), n_channels)`` through the compiled kernel, or None where it does
    not run (``jit=False``; ``jit=None`` and Numba not loaded in this process; no Numba) or does
    not take them (NumPy's reader then decides)."""
    if jit is False or not rows or not available():
        return None
    if jit is None and "numba" not in sys.modules:
        return None
    text = "\n".join(rows)
    if not text.isascii():
        return None
    raw = text.encode("ascii")
    buf = np.frombuffer(raw, dtype=np.uint8)
    out = np.empty((len(rows), n_channels))
    slow = np.empty(out.size, dtype=np.int64)
    spill = np.empty(buf.size + 1, dtype=np.uint8)
    n_slow, n_spill = KERNEL.compile()[0](buf, out, slow, spill)
    if n_slow < 0:
        return None
    if n_slow:  # the grammar's tokens: loadtxt reads each as float() does (~5x faster here)
        line = spill[:n_spill].tobytes().decode("ascii")
        values = np.loadtxt([line], dtype=float, comments=None, ndmin=2, encoding=None)
        out.reshape(-1)[slow[:n_slow]] = values[0]
    return out


def warm_up() -> None:
    """Compile the kernel (or load it from the disk cache) now: a batch worker's set-up."""
    compiled_rows(["1 -2.5e-30"], 2, jit=True)
