"""A BVH file's MOTION section: the ``Frames:`` and ``Frame Time:`` header, then the frame rows,
through the compiled parse (:mod:`~treeik.retarget.bvh_parse`) or NumPy's C reader when they
take them (:func:`fast_rows`) and token by token otherwise (:func:`checked_rows`, which names the
first bad line)."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from treeik.retarget.bvh_hierarchy import Lines, number
from treeik.retarget.bvh_parse import compiled_rows
from treeik.retarget.motion import MAX_FPS, MIN_FPS

_FRAMES = re.compile(r"^frames\s*:?\s*(\S+)$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"^frame\s+time\s*:?\s*(\S+)$", re.IGNORECASE)


def motion_header(lines: Lines) -> tuple[int, float]:
    """``Frames: N`` and ``Frame Time: dt`` after MOTION: the frame count and the frame time [s],
    checked (a whole positive count; a frame rate within MIN_FPS to MAX_FPS)."""
    _, s = lines.next("Frames: N")
    m = _FRAMES.match(s)
    if not m:
        raise lines.error(f"expected 'Frames: N', got {s[:40]!r}")
    try:
        n_frames = int(m.group(1).replace("_", "x"))  # int() would read 1_0 as 10
    except ValueError:
        raise lines.error(f"Frames is not a whole number: {m.group(1)!r}") from None
    if n_frames <= 0:
        raise lines.error(f"empty clip (Frames: {n_frames})")
    if lines.pos >= len(lines.items):
        raise lines.error("missing 'Frame Time: dt'")
    _, s = lines.next("Frame Time: dt")
    m = _FRAME_TIME.match(s)
    if not m:
        raise lines.error(f"missing 'Frame Time: dt' (got {s[:40]!r})")
    try:
        dt = number(m.group(1))
    except ValueError:
        raise lines.error(f"Frame Time is not a number: {m.group(1)!r}") from None
    if not (math.isfinite(dt) and dt > 0.0):
        raise lines.error(f"Frame Time must be positive, got {m.group(1)}")
    if not MIN_FPS <= 1.0 / dt <= MAX_FPS:
        raise lines.error(
            f"Frame Time {m.group(1)} s is {1.0 / dt:.4g} frames per second, outside "
            f"{MIN_FPS:g} to {MAX_FPS:,g} Hz"
        )
    return n_frames, dt


def parse_frames(lines: Lines, n_channels: int) -> tuple[np.ndarray, float, list[int]]:
    """The frames ``(T, channels)``, the frame time [s] and each frame's line number."""
    n_frames, dt = motion_header(lines)
    rows = lines.items[lines.pos :]
    if len(rows) < n_frames:
        end = rows[-1][0] if rows else lines.last  # the file's last line
        raise lines.error(f"{len(rows)} frames, fewer than the {n_frames} declared", end)
    if len(rows) > n_frames:
        raise lines.error(
            f"{len(rows) - n_frames} lines after the {n_frames} declared frames", rows[n_frames][0]
        )
    return frame_rows(lines, rows, n_channels), dt, [n for n, _ in rows]


def frame_rows(lines: Lines, rows: Sequence[tuple[int, str]], n_channels: int) -> np.ndarray:
    """The frame rows ``(line number, stripped text)`` parsed (:func:`fast_rows`, else
    :func:`checked_rows`) and checked finite: ``(len(rows), n_channels)``; one error naming the
    first bad line (the whole-file reader's and the block reader's,
    :meth:`~treeik.retarget.bvh_stream.BVHStream.blocks`)."""
    data = fast_rows([r for _, r in rows], n_channels)
    if data is None:  # a fault, or a number only float() reads: the checks below name it
        data = checked_rows(lines, rows, n_channels)
    bad = ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        raise lines.error("a value is not finite (NaN or inf)", rows[int(np.argmax(bad))][0])
    return data


def fast_rows(rows: Sequence[str], n_channels: int) -> np.ndarray | None:
    """The frame rows parsed by the compiled kernel where Numba is loaded and it takes them
    (:func:`~treeik.retarget.bvh_parse.compiled_rows`, the same doubles), else by NumPy's C
    reader (``np.loadtxt``: 22 ms of CPU for a 10 s clip at 120 Hz against 28 ms for the split
    tokens' ``np.array``, the same doubles), or None when it refuses them or finds another shape.

    loadtxt converts each field as ``float()`` does but stricter (no underscores, no non-ASCII
    digits, whitespace only between fields), so a file it reads gives :func:`checked_rows`'s
    numbers bit for bit; anything else goes to that slow path, which names the line.
    """
    if not rows:
        return None
    data = compiled_rows(rows, n_channels)
    if data is not None:
        return data
    try:
        data = np.loadtxt(rows, dtype=float, comments=None, ndmin=2, encoding=None)
    except ValueError:
        return None
    return data if data.shape == (len(rows), n_channels) else None


def checked_rows(lines: Lines, rows: Sequence[tuple[int, str]], n_channels: int) -> np.ndarray:
    """The frame rows token by token, each line checked (one error naming the first bad one)."""
    n_frames = len(rows)
    split = [r.split() for _, r in rows]
    for (n, r), tok in zip(rows, split, strict=True):
        if len(tok) != n_channels:
            raise lines.error(f"{len(tok)} values, expected {n_channels} channels", n)
        if "_" in r:  # NumPy, like float(), would read 1_0 as 10
            _floats_line(lines, tok, n)
    try:
        data = np.array(split, dtype=float).reshape(n_frames, n_channels)
    except ValueError:
        for (n, _), tok in zip(rows, split, strict=True):
            _floats_line(lines, tok, n)
        raise  # pragma: no cover - the loop names the bad line
    return data


def _floats_line(lines: Lines, tok: Sequence[str], n: int) -> None:
    for t in tok:
        try:
            number(t)
        except ValueError:
            raise lines.error(f"not a number: {t!r}", n) from None
