"""BVH files: read them into a :class:`~treeik.retarget.motion.Motion`, and write one back.

A small reader of our own rather than ``pybvh``, ``bvhio`` or ``bvh``, all evaluated on real CMU
and LAFAN1 files (``scripts/bvh_readers.py``; figures in docs/motion-io.md). pybvh reads
them correctly (positions within 1e-13 of this reader) but accepts NaN and names no line for
most faults, so a validating parse would be needed anyway, and that parse is most of a reader;
bvhio computes in float32 (positions 1e-5 units off) and never returns on a truncated file;
bvh has no forward kinematics. Here the forward kinematics runs over all frames at once in numpy.

Conventions (the usual ones, as MotionBuilder and Blender read BVH):

* ``CHANNELS`` lists rotations in the order they compose: ``Zrotation Yrotation Xrotation``
  is ``R = Rz(a) @ Ry(b) @ Rx(c)`` (intrinsic ``"ZYX"``), angles in degrees.
* A joint's position channels replace its ``OFFSET`` (the root's ``OFFSET`` is its rest
  position, the frames carry its absolute position); components without a channel keep the
  offset's value.
* ``p_child = p_joint + R_world_joint @ offset_child``; an ``End Site`` becomes a joint named
  ``"<parent>_end"`` with its parent's orientation.
* The file is Y up (unless ``up="z"``): the proper rotation ``(x, y, z) -> (z, x, y)`` turns it
  Z up, so BVH's forward +Z becomes +X and its +X (a character's left) becomes +Y; rotations
  are conjugated by it, so the rest pose stays the identity.
* Units: ``scale`` [m per unit], else ``unit``, else :func:`detect_unit`.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.motion import (
    MAX_FPS,
    MAX_POSITION_M,
    MIN_FPS,
    Motion,
    check_regular,
    far_frame,
    matrices_to_quat,
    quat_to_matrices,
    write_atomic,
)
from treeik.rotations import matrix_to_euler

#: Metres per file unit of the length units BVH files come in.
UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    # The CMU database's ASF/AMC length unit (0.45 inch... inverted: 1/0.45 inch); its BVH
    # conversions keep it (hips about 17.9 units above the floor).
    "cmu": 0.0254 / 0.45,
}
#: A human's "span" (two longest root-to-leaf chains in different subtrees: foot to hand
#: through the hips) [m]; detect_unit picks the unit that brings a skeleton closest to it.
#: Measured: CMU 12_01 2.22 m, LAFAN1 2.36 m, pybvh's fixtures 2.5-2.7 m.
HUMAN_SPAN_M = 2.3

#: BVH's Y-up frame → MuJoCo's Z-up frame: (x, y, z) → (z, x, y), a proper rotation.
C_ZUP_YUP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_ROT = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str] = field(default_factory=list)
    end_site: bool = False
    line: int = 0  # of its OFFSET


class _Lines:
    """The file's non-blank lines with their numbers, consumed front to back."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.items = [(i + 1, s.strip()) for i, s in enumerate(text.splitlines()) if s.strip()]
        self.pos = 0
        self.last = 0

    def error(self, reason: str, line: int | None = None) -> MotionError:
        n = self.last if line is None else line
        return MotionError(f"{self.path}:{n}: {reason}" if n else f"{self.path}: {reason}")

    def next(self, what: str) -> tuple[int, str]:
        if self.pos >= len(self.items):
            raise self.error(f"file ends where {what} was expected")
        n, s = self.items[self.pos]
        self.pos += 1
        self.last = n
        return n, s


def _floats(lines: _Lines, tokens: Sequence[str], what: str) -> np.ndarray:
    try:
        values = np.array([_number(t) for t in tokens])
    except ValueError:
        raise lines.error(f"{what} is not a number: {' '.join(tokens)!r}") from None
    if not np.all(np.isfinite(values)):
        raise lines.error(f"{what} is not finite: {' '.join(tokens)!r}")
    return values


def _number(token: str) -> float:
    """``float(token)`` without the underscores Python allows (``1_0``), which no BVH writer
    emits: a file with them is damaged, not a number format."""
    if "_" in token:
        raise ValueError(token)
    return float(token)


def _parse_hierarchy(lines: _Lines) -> list[_Joint]:
    joints: list[_Joint] = []
    _, s = lines.next("HIERARCHY")
    if s.split()[0].upper() != "HIERARCHY":
        raise lines.error(f"expected HIERARCHY, got {s[:40]!r}")
    stack: list[int] = []  # open blocks: joint index
    pending: _Joint | None = None  # named, waiting for its '{'
    while True:
        if lines.pos >= len(lines.items):
            raise lines.error("no MOTION section (the file ends in the HIERARCHY)")
        _, s = lines.next("a joint")
        tok = s.split()
        key = tok[0].upper()
        if key == "MOTION":
            _check_closed(lines, stack, pending, joints)
            return joints
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not stack):
                raise lines.error(f"{tok[0]} {'inside' if stack else 'outside'} a joint block")
            if len(tok) < 2:
                raise lines.error(f"{tok[0]} without a name")
            name = " ".join(tok[1:])
            pending = _Joint(name, stack[-1] if stack else -1, np.zeros(3))
        elif key == "END":
            if not stack:
                raise lines.error("End Site outside a joint block")
            parent = joints[stack[-1]]
            pending = _Joint(f"{parent.name}_end", stack[-1], np.zeros(3), end_site=True)
        elif s.startswith("{"):
            if pending is None:
                raise lines.error("'{' without ROOT, JOINT or End Site before it")
            joints.append(pending)
            stack.append(len(joints) - 1)
            pending = None
        elif s.startswith("}"):
            if not stack:
                raise lines.error("'}' without an open block")
            stack.pop()
        elif key == "OFFSET":
            if not stack or pending is not None:
                raise lines.error("OFFSET outside a joint block")
            joints[stack[-1]].offset = _offset(lines, tok)
            joints[stack[-1]].line = lines.last
        elif key == "CHANNELS":
            if not stack or pending is not None:
                raise lines.error("CHANNELS outside a joint block")
            j = joints[stack[-1]]
            if j.end_site:
                raise lines.error("an End Site has no CHANNELS")
            j.channels = _channels(lines, tok)
        else:
            raise lines.error(f"unexpected {tok[0]!r} in the HIERARCHY")


def _check_closed(
    lines: _Lines, stack: list[int], pending: _Joint | None, joints: list[_Joint]
) -> None:
    """At MOTION: every joint block closed, and at least one joint."""
    if stack or pending:
        raise lines.error("MOTION inside an open joint block (a '}' is missing)")
    if not joints:
        raise lines.error("no ROOT before MOTION")


def _offset(lines: _Lines, tok: list[str]) -> np.ndarray:
    """The 3 numbers of an ``OFFSET x y z`` line."""
    if len(tok) != 4:
        raise lines.error(f"OFFSET needs 3 numbers, got {len(tok) - 1}")
    return _floats(lines, tok[1:], "OFFSET")


def _channels(lines: _Lines, tok: list[str]) -> list[str]:
    """The channel names of a ``CHANNELS n a b c`` line, checked."""
    try:
        count = int(tok[1])
    except (IndexError, ValueError):
        raise lines.error("CHANNELS needs a count") from None
    names = tok[2:]
    if len(names) != count:
        raise lines.error(f"CHANNELS {count} lists {len(names)} channels")
    for c in names:
        if c not in _ROT and c not in _POS:
            raise lines.error(
                f"unknown channel {c!r} (expected Xposition, Yposition, Zposition, "
                "Xrotation, Yrotation, Zrotation)"
            )
    if len(set(names)) != len(names):
        raise lines.error(f"CHANNELS repeats a channel: {' '.join(names)}")
    return names


_FRAMES = re.compile(r"^frames\s*:?\s*(\S+)$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"^frame\s+time\s*:?\s*(\S+)$", re.IGNORECASE)


def _motion_header(lines: _Lines) -> tuple[int, float]:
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
        dt = _number(m.group(1))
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


def _parse_motion(lines: _Lines, n_channels: int) -> tuple[np.ndarray, float, list[int]]:
    """The frames ``(T, channels)``, the frame time [s] and each frame's line number."""
    n_frames, dt = _motion_header(lines)
    rows = lines.items[lines.pos :]
    if len(rows) < n_frames:
        end = rows[-1][0] if rows else lines.last  # the file's last line
        raise lines.error(f"{len(rows)} frames, fewer than the {n_frames} declared", end)
    if len(rows) > n_frames:
        raise lines.error(
            f"{len(rows) - n_frames} lines after the {n_frames} declared frames", rows[n_frames][0]
        )
    data = _fast_rows([r for _, r in rows], n_channels)
    if data is None:  # a fault, or a number only float() reads: the checks below name it
        data = _checked_rows(lines, rows, n_channels)
    bad = ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        raise lines.error("a value is not finite (NaN or inf)", rows[int(np.argmax(bad))][0])
    return data, dt, [n for n, _ in rows]


def _fast_rows(rows: Sequence[str], n_channels: int) -> np.ndarray | None:
    """The frame rows parsed by NumPy's C reader (``np.loadtxt``: 22 ms of CPU for a 10 s clip
    at 120 Hz against 28 ms for the split tokens' ``np.array``, the same doubles), or None when
    it refuses them or finds another shape.

    loadtxt converts each field as ``float()`` does but stricter (no underscores, no non-ASCII
    digits, whitespace only between fields), so a file it reads gives :func:`_checked_rows`'s
    numbers bit for bit; anything else goes to that slow path, which names the line.
    """
    if not rows:
        return None
    try:
        data = np.loadtxt(rows, dtype=float, comments=None, ndmin=2, encoding=None)
    except ValueError:
        return None
    return data if data.shape == (len(rows), n_channels) else None


def _checked_rows(lines: _Lines, rows: Sequence[tuple[int, str]], n_channels: int) -> np.ndarray:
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


def _floats_line(lines: _Lines, tok: Sequence[str], n: int) -> None:
    for t in tok:
        try:
            _number(t)
        except ValueError:
            raise lines.error(f"not a number: {t!r}", n) from None


def _axis_rotation(axis: str, deg: np.ndarray) -> list[list[Any]]:
    """The rotation by ``deg`` [°] about ``axis`` ("X", "Y" or "Z") as 3 x 3 entries: (T,)
    arrays, or the constants 0.0 and 1.0 (what :func:`_compose` skips)."""
    r = np.radians(deg)
    c, s = np.cos(r), np.sin(r)
    R: list[list[Any]] = [[0.0] * 3 for _ in range(3)]
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    k = 3 - i - j
    R[k][k] = 1.0
    R[i][i], R[i][j], R[j][i], R[j][j] = c, -s, s, c
    return R


def _compose(A: list[list[Any]], B: list[list[Any]]) -> list[list[Any]]:
    """``A @ B`` entry by entry, the terms with a constant 0 left out and a constant 1 not
    multiplied: two elementary rotations share an axis' zeros, so a joint's 3 channels compose
    in ~20 products of (T,) arrays, where two (T, 3, 3) matmuls cost 5x more."""
    out: list[list[Any]] = [[0.0] * 3 for _ in range(3)]
    for i in range(3):
        for k in range(3):
            acc: Any = 0.0
            for j in range(3):
                a, b = A[i][j], B[j][k]
                if _is(a, 0.0) or _is(b, 0.0):
                    continue
                term = b if _is(a, 1.0) else a if _is(b, 1.0) else a * b
                acc = term if _is(acc, 0.0) else acc + term
            out[i][k] = acc
    return out


def _is(x: Any, constant: float) -> bool:
    """Whether the entry ``x`` is the constant ``constant`` (not an array)."""
    return isinstance(x, float) and x == constant


def _fk(joints: list[_Joint], data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (T, J, 3) [file units] and rotation matrices (T, J, 3, 3), file frame."""
    T, J = data.shape[0], len(joints)
    pos = np.zeros((T, J, 3))
    rot = np.zeros((T, J, 3, 3))
    col = 0
    for j, joint in enumerate(joints):
        t_local = np.broadcast_to(joint.offset, (T, 3)).copy()
        E: list[list[Any]] | None = None
        for c in joint.channels:  # rotations compose in the listed order
            if c in _POS:
                t_local[:, _POS[c]] = data[:, col]
            else:
                A = _axis_rotation(_ROT[c], data[:, col])
                E = A if E is None else _compose(E, A)
            col += 1
        if E is None:
            R = np.broadcast_to(np.eye(3), (T, 3, 3))
        else:
            R = np.empty((T, 3, 3))
            for a in range(3):
                for b in range(3):
                    R[:, a, b] = E[a][b]
        p = joint.parent
        if p < 0:
            pos[:, j], rot[:, j] = t_local, R
        else:
            pos[:, j] = pos[:, p] + np.einsum("tab,tb->ta", rot[:, p], t_local)
            rot[:, j] = rot[:, p] @ R
    return pos, rot


def _span(joints: Sequence[_Joint] | Motion) -> float:
    """Sum of the two longest root-to-leaf chain lengths in different subtrees of the root."""
    if isinstance(joints, Motion):
        parents, offsets = joints.parents, joints.offsets
    else:
        parents = tuple(j.parent for j in joints)
        offsets = np.array([j.offset for j in joints])
    J = len(parents)
    depth = np.zeros(J)
    branch = [-1] * J
    for j, p in enumerate(parents):
        if p >= 0:
            depth[j] = depth[p] + float(np.linalg.norm(offsets[j]))
            branch[j] = j if parents[p] < 0 else branch[p]
    best: dict[int, float] = {}
    for j in range(J):
        if branch[j] >= 0:
            best[branch[j]] = max(best.get(branch[j], 0.0), depth[j])
    top = sorted(best.values(), reverse=True)
    return float(sum(top[:2]))


def detect_unit(span_units: float) -> str:
    """The unit (a key of :data:`UNITS`) that makes a skeleton's span closest to a human's.

    The span is the sum of the two longest root-to-leaf chains in different subtrees of the
    root (foot to hand through the hips: 2.2-2.7 m for an adult), in file units; it does not
    depend on the rest pose. The units are 2.2× or more apart, so any span between 1.55 m
    and 3.4 m is read in the right unit.

    >>> detect_unit(39.4), detect_unit(236.0), detect_unit(2.2), detect_unit(98.0)
    ('cmu', 'cm', 'm', 'inch')
    """
    if not (math.isfinite(span_units) and span_units > 0.0):
        return "m"
    return min(UNITS, key=lambda u: abs(math.log(span_units * UNITS[u] / HUMAN_SPAN_M)))


def _frame(up: str) -> np.ndarray:
    if up == "y":
        return C_ZUP_YUP
    if up == "z":
        return np.eye(3)
    raise MotionError(f"up axis must be 'y' or 'z', got {up!r}")


def _scale(unit: str | None, scale: float | None, span: float, where: str) -> float:
    if scale is not None:
        if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
            raise MotionError(f"{where}: scale must be a positive number [m/unit], got {scale!r}")
        return float(scale)
    if unit is None:
        unit = detect_unit(span)
    if unit not in UNITS:
        raise MotionError(f"{where}: unknown unit {unit!r} (one of {', '.join(UNITS)})")
    return UNITS[unit]


def _permutation(C: np.ndarray) -> np.ndarray:
    """The axis order ``perm`` with ``C @ v == v[perm]`` for a permutation matrix ``C``."""
    return np.argmax(C, axis=1)


def read_bvh(
    path: str | Path,
    *,
    scale: float | None = None,
    unit: str | None = None,
    up: str = "y",
) -> Motion:
    """Read a BVH file into a Z-up, metric :class:`Motion` (see the module docstring).

    Raises:
        MotionError: one line naming the file, the line and the reason.
    """
    path = Path(path)
    C = _frame(up)
    check_regular(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")  # a BOM is dropped
    except OSError as exc:
        raise MotionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    lines = _Lines(path, text)
    if not lines.items:
        raise MotionError(f"{path}: empty file")
    joints = _parse_hierarchy(lines)
    n_channels = sum(len(j.channels) for j in joints)
    data, dt, row_lines = _parse_motion(lines, n_channels)
    with np.errstate(over="ignore", invalid="ignore"):  # absurd offsets: refused just below
        s = _scale(unit, scale, _span(joints), str(path))
    for j in joints:
        if not np.all(np.abs(j.offset) * s <= MAX_POSITION_M):
            raise lines.error(f"OFFSET beyond {MAX_POSITION_M:g} m (at {s:g} m per unit)", j.line)
    return _motion(path, joints, data, dt, s, C, row_lines)


def _motion(
    path: Path,
    joints: list[_Joint],
    data: np.ndarray,
    dt: float,
    s: float,
    C: np.ndarray,
    row_lines: Sequence[int],
) -> Motion:
    """The :class:`Motion` of channel rows ``data`` (any run of a file's frames: each frame's
    forward kinematics is its own, so a block of frames reads as the same frames of the whole
    file, to the bit); ``row_lines`` are their line numbers, for the error."""
    with np.errstate(over="ignore", invalid="ignore"):  # absurd values: refused just below
        pos, R_world = _fk(joints, data)
        perm = _permutation(C)  # C @ v == v[perm]: a permutation of the axes, by indexing
        positions = s * pos[..., perm]
    t = far_frame(positions)
    if t is not None:
        raise MotionError(
            f"{path}:{row_lines[t]}: a joint is beyond {MAX_POSITION_M:g} m of the origin "
            f"(at {s:g} m per unit)"
        )
    rotations = matrices_to_quat(R_world[..., perm[:, None], perm])  # C R C^T: seen Z up
    offsets = s * np.array([j.offset for j in joints])[:, perm]
    return Motion(
        joint_names=tuple(j.name for j in joints),
        parents=tuple(j.parent for j in joints),
        offsets=offsets,
        positions=positions,
        rotations=rotations,
        fps=1.0 / dt,
        source=str(path),
    )


@dataclass
class BVHStream:
    """A BVH file read in blocks of frames (:func:`open_bvh_stream`): its hierarchy and rate
    from the header, its frames from :meth:`blocks`, never all in memory at once."""

    path: Path
    joints: list[_Joint]
    n_frames: int
    dt: float
    scale: float
    C: np.ndarray
    n_channels: int
    first_line: int  # the line number of the first frame's row is at least this
    _offset: int  # byte offset of the first frame row

    @property
    def fps(self) -> float:
        return 1.0 / self.dt

    def blocks(self, block_frames: int) -> Iterator[np.ndarray]:
        """The channel rows ``(n, channels)`` of consecutive frames, ``block_frames`` at a
        time, checked as :func:`read_bvh` checks them (one line naming the bad row)."""
        where = str(self.path)
        rows: list[list[str]] = []
        nums: list[int] = []
        seen = 0
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            n = self.first_line - 1
            for raw in fh:
                n += 1
                r = raw.decode("utf-8", errors="replace").strip()
                if not r:
                    continue
                if seen >= self.n_frames:
                    raise MotionError(
                        f"{where}:{n}: lines after the {self.n_frames} declared frames"
                    )
                tok = r.split()
                if len(tok) != self.n_channels:
                    raise MotionError(
                        f"{where}:{n}: {len(tok)} values, expected {self.n_channels} channels"
                    )
                if "_" in r:  # NumPy, like float(), would read 1_0 as 10
                    raise MotionError(f"{where}:{n}: not a number: {r[:40]!r}")
                rows.append(tok)
                nums.append(n)
                seen += 1
                if len(rows) == block_frames:
                    yield self._block(rows, nums)
                    rows, nums = [], []
            if seen < self.n_frames:
                raise MotionError(
                    f"{where}:{n}: {seen} frames, fewer than the {self.n_frames} declared"
                )
        if rows:
            yield self._block(rows, nums)

    def _block(self, rows: list[list[str]], nums: list[int]) -> np.ndarray:
        try:
            data = np.array(rows, dtype=float).reshape(len(rows), self.n_channels)
        except ValueError:
            for n, tok in zip(nums, rows, strict=True):
                for t in tok:
                    try:
                        _number(t)
                    except ValueError:
                        raise MotionError(f"{self.path}:{n}: not a number: {t!r}") from None
            raise  # pragma: no cover - the loop names the bad line
        bad = ~np.all(np.isfinite(data), axis=1)
        if bad.any():
            raise MotionError(
                f"{self.path}:{nums[int(np.argmax(bad))]}: a value is not finite (NaN or inf)"
            )
        return data

    def motion(self, data: np.ndarray, first_frame: int = 0) -> Motion:
        """The :class:`Motion` of channel rows ``data`` (frames from ``first_frame`` on):
        the same numbers as those frames of :func:`read_bvh`'s motion."""
        lines = [self.first_line + first_frame + i for i in range(len(data))]  # about
        return _motion(self.path, self.joints, data, self.dt, self.scale, self.C, lines)


def open_bvh_stream(
    path: str | Path, *, scale: float | None = None, unit: str | None = None, up: str = "y"
) -> BVHStream:
    """Read a BVH file's header (hierarchy, frame count, rate); its frames come in blocks
    from :meth:`BVHStream.blocks`: for clips too long to hold whole (an hour at 120 Hz).

    Raises:
        MotionError: one line naming the file, the line and the reason.
    """
    path = Path(path)
    C = _frame(up)
    check_regular(path)
    head: list[str] = []
    offset = 0
    try:
        with open(path, "rb") as fh:
            seen = 0  # of "MOTION", "Frames:", "Frame Time:"
            for raw in fh:
                offset += len(raw)
                line = raw.decode("utf-8-sig" if not head else "utf-8", errors="replace")
                head.append(line.rstrip("\r\n"))
                s = line.strip()
                if seen == 0 and s.upper() == "MOTION":
                    seen = 1
                elif seen and s:
                    seen += 1
                    if seen == 3:
                        break
    except OSError as exc:
        raise MotionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    lines = _Lines(path, "\n".join(head))
    if not lines.items:
        raise MotionError(f"{path}: empty file")
    joints = _parse_hierarchy(lines)
    n_frames, dt = _motion_header(lines)
    with np.errstate(over="ignore", invalid="ignore"):
        sc = _scale(unit, scale, _span(joints), str(path))
    for j in joints:
        if not np.all(np.abs(j.offset) * sc <= MAX_POSITION_M):
            raise lines.error(f"OFFSET beyond {MAX_POSITION_M:g} m (at {sc:g} m per unit)", j.line)
    return BVHStream(
        path, joints, n_frames, dt, sc, C, sum(len(j.channels) for j in joints),
        len(head) + 1, offset,
    )  # fmt: skip


# --------------------------------------------------------------------------- writing


def _rotations_from_positions(motion: Motion) -> np.ndarray:
    """World orientations (T, J, 4) wxyz that turn each joint's rest child offsets toward its
    children's positions (Kabsch over the children; one child: the shortest rotation)."""
    T, J = motion.n_frames, len(motion.joint_names)
    R = np.tile(np.eye(3), (T, J, 1, 1))
    P = motion.positions
    for j in range(J):
        kids = [k for k in motion.children(j) if np.linalg.norm(motion.offsets[k]) > 1e-9]
        if not kids:
            p = motion.parents[j]
            R[:, j] = R[:, p] if p >= 0 else np.eye(3)
            continue
        A = motion.offsets[kids]  # (K, 3) rest
        B = P[:, kids] - P[:, j : j + 1]  # (T, K, 3) now
        if len(kids) == 1:
            R[:, j] = shortest_rotation(A[0], B[:, 0])
        else:
            H = np.einsum("ka,tkb->tab", A, B)
            U, _, Vt = np.linalg.svd(H)
            d = np.sign(np.linalg.det(np.einsum("tab,tbc->tac", U, Vt)))
            D = np.tile(np.eye(3), (T, 1, 1))
            D[:, 2, 2] = d
            R[:, j] = np.einsum("tba,tbc,tdc->tad", Vt, D, U)
    return matrices_to_quat(R)


def shortest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations taking the direction of ``a`` (3,) to each direction of ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    v = np.cross(a, b)
    c = b @ a
    K = np.zeros((len(b), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    # Rodrigues with 1/(1+c); opposite directions (c = -1) turn half a turn about a normal.
    out = np.eye(3) + K + K @ K / np.maximum(1.0 + c, 1e-12)[:, None, None]
    flip = c < -1.0 + 1e-9
    if flip.any():
        n = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(n) < 1e-6:
            n = np.cross(a, [0.0, 1.0, 0.0])
        n /= np.linalg.norm(n)
        out[flip] = 2.0 * np.outer(n, n) - np.eye(3)
    return out


def write_bvh(
    motion: Motion,
    path: str | Path,
    *,
    order: str = "ZYX",
    unit: str = "m",
    scale: float | None = None,
    up: str = "y",
    digits: int = 10,
) -> Path:
    """Write ``motion`` as BVH (atomic: a temp file renamed into place).

    Joints named ``"<parent>_end"`` without children become End Sites; every other joint gets
    3 rotation channels in ``order`` (roots also 3 position channels). A motion without
    rotations (keypoints) is given the orientations that point each joint's rest offsets at its
    children (:func:`_rotations_from_positions`); its non-root positions are then those of a
    rigid skeleton with the motion's offsets.

    Args:
        order: rotation order of every joint: one of XYZ, XZY, YXZ, YZX, ZXY, ZYX.
        unit, scale: the file's length unit (``scale`` [m per unit] wins).
        up: the file's up axis (``"y"``, BVH's usual, or ``"z"``).
        digits: significant digits of every number.
    """
    path = Path(path)
    order = order.upper()
    if order not in _ORDERS:
        raise MotionError(f"{path}: rotation order must be one of {', '.join(_ORDERS)}")
    s = _scale(unit, scale, 1.0, str(path))
    C = _frame(up)
    T, J = motion.n_frames, len(motion.joint_names)
    names, parents = motion.joint_names, motion.parents
    children = [motion.children(j) for j in range(J)]
    end = [
        not children[j] and parents[j] >= 0 and names[j] == f"{names[parents[j]]}_end"
        for j in range(J)
    ]
    for name in names:
        if not name or any(ch.isspace() for ch in name) or "{" in name or "}" in name:
            raise MotionError(f"{path}: joint name {name!r} cannot be written to BVH")
    quat = motion.rotations if motion.rotations is not None else _rotations_from_positions(motion)
    Rw = C.T @ quat_to_matrices(quat) @ C  # world rotations in the file's frame
    offsets = motion.offsets @ C / s  # rows: C^T @ offset
    root_pos = motion.positions @ C / s
    columns: list[np.ndarray] = []
    fmt = f"{{:.{digits}g}}"
    rot_ch = " ".join(f"{a}rotation" for a in order)
    head: list[str] = ["HIERARCHY"]

    def block(j: int, depth: int) -> None:
        ind = "\t" * depth
        if end[j]:
            head.append(f"{ind}End Site")
        else:
            head.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        head.append(f"{ind}{{")
        head.append(f"{ind}\tOFFSET " + " ".join(fmt.format(v) for v in offsets[j]))
        if not end[j]:
            if parents[j] < 0:
                head.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot_ch}")
                columns.append(root_pos[:, j])
            else:
                head.append(f"{ind}\tCHANNELS 3 {rot_ch}")
            R_parent = Rw[:, parents[j]] if parents[j] >= 0 else np.eye(3)
            R_local = np.swapaxes(R_parent, -1, -2) @ Rw[:, j]
            with warnings.catch_warnings():  # gimbal lock: the angles still give the rotation
                warnings.simplefilter("ignore", UserWarning)
                columns.append(matrix_to_euler(R_local, order, degrees=True))
            kids = children[j]
            for k in kids:
                block(k, depth + 1)
            if not kids:  # BVH wants a leaf joint to end in an End Site
                head.append(f"{ind}\tEnd Site")
                head.append(f"{ind}\t{{")
                head.append(f"{ind}\t\tOFFSET 0 0 0")
                head.append(f"{ind}\t}}")
        head.append(f"{ind}}}")

    for r in (j for j in range(J) if parents[j] < 0):
        block(r, 0)
    data = np.concatenate(columns, axis=1)
    row = " ".join([f"%.{digits}g"] * data.shape[1])
    body = "\n".join(row % tuple(r) for r in data)
    text = "\n".join(
        [*head, "MOTION", f"Frames: {T}", f"Frame Time: {fmt.format(1.0 / motion.fps)}", body]
    )
    return write_atomic(path, text + "\n")
