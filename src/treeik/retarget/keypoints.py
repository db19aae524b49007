"""Keypoint files (``.npz``): motion from sources without a BVH skeleton.

SMPL-family fits, video pose estimators and marker sets give positions (and sometimes
orientations) of named points. The file holds, in metres, Z up, wxyz:

* ``NAME``: a ``(T, 3)`` world position array per keypoint, in the file's order;
* ``NAME_quat`` (optional): a ``(T, 4)`` world orientation, wxyz (all keypoints or none);
* ``fps``: a positive scalar [1/s] (required);
* ``parents`` (optional): ``(J,)`` integers, the index of each keypoint's parent in the file's
  order (-1 for a root; parents before children). Without it every keypoint is a root.
* ``offsets`` (optional): ``(J, 3)`` rest offsets [m] in the parent's frame (a root's: its rest
  position). Without it they are measured on the first frame (a keypoint's offset from its
  parent, in the parent's frame when orientations are given).
"""

from __future__ import annotations

import io
import math
import zipfile
import zlib
from pathlib import Path
from typing import IO

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.motion import (
    MAX_POSITION_M,
    Motion,
    check_fps,
    check_regular,
    far_frame,
    quat_to_matrices,
    write_atomic,
)

#: Keys of a keypoint file that are not keypoints.
RESERVED = ("fps", "parents", "offsets")
QUAT = "_quat"


def read_keypoints(path: str | Path) -> Motion:
    """Read a keypoint ``.npz`` (see the module docstring); MotionError names file, key, reason."""
    path = Path(path)
    arrays = _load(path)
    fps = _fps(path, arrays)
    names = [k for k in arrays if k not in RESERVED and not k.endswith(QUAT)]
    if not names:
        raise MotionError(f"{path}: no keypoints (only {', '.join(arrays) or 'nothing'})")
    P = _positions(path, arrays, names)
    rotations = _rotations(path, arrays, names, P.shape[0])
    parents = _parents(path, arrays, names)
    if "offsets" in arrays:
        offsets = _numeric(path, "offsets", arrays["offsets"])
        if offsets.shape != (len(names), 3):
            raise MotionError(
                f"{path}: key 'offsets' has shape {offsets.shape}, expected ({len(names)}, 3)"
            )
        _finite(path, "offsets", offsets)
        if far_frame(offsets[None]) is not None:
            raise MotionError(f"{path}: key 'offsets' has an offset beyond {MAX_POSITION_M:g} m")
    else:
        offsets = first_frame_offsets(parents, P[0], None if rotations is None else rotations[0])
    return Motion(
        joint_names=tuple(names),
        parents=parents,
        offsets=offsets,
        positions=P,
        rotations=rotations,
        fps=fps,
        source=str(path),
    )


#: Most bytes deflate can expand one compressed byte into (its format's limit is ~1032:1):
#: a member claiming more than this is lying, and is refused before anything is allocated.
_DEFLATE_RATIO = 1032
_MEMBER_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error,
                  NotImplementedError, RuntimeError)  # fmt: skip


def read_fps(path: str | Path) -> float:
    """A keypoint file's frame rate [Hz], reading only its ``fps`` key (checked as by
    :func:`read_keypoints`)."""
    path = Path(path)
    return _fps(path, _load(path, keys=("fps",)))


def _load(path: Path, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """The members of the ``.npz`` (all, or those of ``keys``), each checked before it is read:
    a ``.npy`` array whose header's shape fits in the bytes the member holds (a lying header
    would otherwise allocate what it claims), its CRC verified; MotionError naming file, key."""
    check_regular(path)
    try:
        zf = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise MotionError(f"{path}: no such file") from None
    except _MEMBER_ERRORS as exc:
        raise MotionError(f"{path}: not a readable .npz file ({_reason(exc)})") from None
    with zf:
        size = path.stat().st_size
        arrays = {}
        for info in zf.infolist():
            if info.is_dir():
                continue
            key = info.filename[: -len(".npy")] if info.filename.endswith(".npy") else None
            if not key:
                raise MotionError(f"{path}: member {info.filename!r} is not a .npy array")
            if keys is not None and key not in keys:
                continue
            try:
                arrays[key] = _member(zf, info, size)
            except MotionError as exc:
                raise MotionError(f"{path}: key {key!r}: {exc}") from None
            except _MEMBER_ERRORS as exc:
                raise MotionError(f"{path}: key {key!r} is not readable ({_reason(exc)})") from None
    return arrays


def _member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, file_size: int) -> np.ndarray:
    """One ``.npy`` member, its claimed sizes checked against the file's before reading."""
    ratio = {zipfile.ZIP_STORED: 1, zipfile.ZIP_DEFLATED: _DEFLATE_RATIO}.get(info.compress_type)
    if ratio is None:
        raise MotionError(f"compression method {info.compress_type} (use np.savez)")
    if info.compress_size > file_size or info.file_size > ratio * info.compress_size + 1024:
        raise MotionError(
            f"the zip claims {info.file_size:,} bytes in {info.compress_size:,} stored, more "
            f"than the {file_size:,}-byte file can hold"
        )
    with zf.open(info) as f:
        shape, fortran, dtype = _header(f, info)
        need = math.prod(shape) * dtype.itemsize
        data = f.read()  # to the end, so the CRC is checked (at most file_size bytes)
    if len(data) < need:
        raise MotionError(f"truncated: {len(data):,} of {need:,} bytes")
    order = "F" if fortran else "C"
    return np.frombuffer(data, dtype=dtype, count=math.prod(shape)).reshape(shape, order=order)


def _header(f: IO[bytes], info: zipfile.ZipInfo) -> tuple[tuple[int, ...], bool, np.dtype]:
    """A member's ``.npy`` header (shape, Fortran order, dtype), refused when it claims more
    bytes than the member holds; ``f`` is left at the first data byte."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
    else:
        raise MotionError(f".npy format version {version[0]}.{version[1]} (use np.savez)")
    if dtype.hasobject:
        raise MotionError("holds Python objects (pickles are not read)")
    need = math.prod(shape) * dtype.itemsize
    held = info.file_size - f.tell()
    if need > held:
        raise MotionError(
            f"its header claims shape {shape} ({need:,} bytes) but it holds {held:,} bytes"
        )
    return shape, fortran, dtype


def header_seconds(path: str | Path) -> float:
    """A keypoint file's length [s]: the rows of its ``(T, 3)`` / ``(T, 4)`` members, from
    their headers (no frame is read), over its ``fps``; MotionError (or the zip's own error)
    when the file cannot tell."""
    path = Path(path)
    check_regular(path)
    frames = 0
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            key = info.filename.removesuffix(".npy")
            if key in RESERVED or key == info.filename:
                continue
            with zf.open(info) as f:
                shape = _header(f, info)[0]
            if len(shape) == 2:
                frames = max(frames, shape[0])
    return frames / read_fps(path)


def _reason(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:120] or type(exc).__name__


def _fps(path: Path, arrays: dict[str, np.ndarray]) -> float:
    if "fps" not in arrays:
        raise MotionError(f"{path}: missing key 'fps' (frames per second)")
    fps_a = arrays["fps"]
    if fps_a.size != 1 or not np.issubdtype(fps_a.dtype, np.number):
        raise MotionError(f"{path}: key 'fps' must be one number, got shape {fps_a.shape}")
    fps = float(fps_a.reshape(()))
    if not (math.isfinite(fps) and fps > 0.0):
        raise MotionError(f"{path}: key 'fps' must be positive and finite, got {fps!r}")
    return check_fps(fps, f"{path}: key 'fps'")


def _positions(path: Path, arrays: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """``(T, J, 3)``: every keypoint's ``(T, 3)`` array, all with the same T > 0."""
    T: int | None = None
    positions = []
    for k in names:
        a = _numeric(path, k, arrays[k])
        if a.ndim != 2 or a.shape[1] != 3:
            raise MotionError(f"{path}: key {k!r} has shape {a.shape}, expected (T, 3)")
        if T is None:
            T = a.shape[0]
        elif a.shape[0] != T:
            raise MotionError(f"{path}: key {k!r} has {a.shape[0]} frames, {names[0]!r} has {T}")
        _finite(path, k, a)
        t = far_frame(a)
        if t is not None:
            raise MotionError(f"{path}: key {k!r} frame {t} is beyond {MAX_POSITION_M:g} m")
        positions.append(a)
    if T == 0:
        raise MotionError(f"{path}: empty clip (0 frames)")
    return np.stack(positions, axis=1)


def _rotations(
    path: Path, arrays: dict[str, np.ndarray], names: list[str], T: int
) -> np.ndarray | None:
    """``(T, J, 4)`` unit wxyz from the ``<name>_quat`` keys: for every keypoint or none."""
    quats = {k[: -len(QUAT)]: k for k in arrays if k.endswith(QUAT)}
    for base, k in quats.items():
        if base not in names:
            raise MotionError(f"{path}: key {k!r} has no keypoint {base!r}")
    if not quats:
        return None
    missing = [n for n in names if n not in quats]
    if missing:
        raise MotionError(
            f"{path}: orientations for some keypoints but not for: {', '.join(missing)}"
        )
    rot = []
    for n in names:
        k = quats[n]
        q = _numeric(path, k, arrays[k])
        if q.shape != (T, 4):
            raise MotionError(f"{path}: key {k!r} has shape {q.shape}, expected ({T}, 4)")
        _finite(path, k, q)
        norm = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norm - 1.0) > 1e-3):
            t = int(np.argmax(np.abs(norm - 1.0)))
            raise MotionError(
                f"{path}: key {k!r} frame {t} is not a unit quaternion (norm {norm[t]:.4g})"
            )
        rot.append(q / norm[:, None])
    return np.stack(rot, axis=1)


def _parents(path: Path, arrays: dict[str, np.ndarray], names: list[str]) -> tuple[int, ...]:
    """The ``parents`` key (each -1 or an earlier keypoint), or every keypoint a root."""
    J = len(names)
    if "parents" not in arrays:
        return (-1,) * J
    p = arrays["parents"]
    if p.shape != (J,) or not np.issubdtype(p.dtype, np.integer):
        raise MotionError(
            f"{path}: key 'parents' must be {J} integers (one per keypoint), got "
            f"{p.dtype} {p.shape}"
        )
    parents = tuple(int(v) for v in p)
    for j, v in enumerate(parents):
        if not -1 <= v < j:
            raise MotionError(
                f"{path}: key 'parents': keypoint {names[j]!r} has parent {v} (must be -1 "
                "or an earlier keypoint)"
            )
    return parents


def first_frame_offsets(
    parents: tuple[int, ...], p0: np.ndarray, q0: np.ndarray | None
) -> np.ndarray:
    """``(J, 3)`` offsets from one frame: ``R_parent^T (p_j - p_parent)``, roots their position."""
    off = np.array(p0, float)
    R0 = None if q0 is None else quat_to_matrices(q0)
    for j, p in enumerate(parents):
        if p >= 0:
            d = p0[j] - p0[p]
            off[j] = d if R0 is None else R0[p].T @ d
    return off


def _numeric(path: Path, key: str, a: np.ndarray) -> np.ndarray:
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise MotionError(f"{path}: key {key!r} is not numeric ({a.dtype})")
    return a.astype(float)


def _finite(path: Path, key: str, a: np.ndarray) -> None:
    bad = ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        raise MotionError(f"{path}: key {key!r} frame {int(np.argmax(bad))} is not finite (NaN)")


def write_keypoints(motion: Motion, path: str | Path) -> Path:
    """Write ``motion`` as a keypoint ``.npz`` (positions, orientations if any, fps, parents,
    offsets).

    Atomic: written to a temp file in the same folder, then renamed.
    """
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for j, n in enumerate(motion.joint_names):
        if n in RESERVED or n.endswith(QUAT) or not n:
            raise MotionError(f"{path}: joint name {n!r} cannot be a keypoint key")
        arrays[n] = np.asarray(motion.positions[:, j])
        if motion.rotations is not None:
            arrays[n + QUAT] = np.asarray(motion.rotations[:, j])
    arrays["fps"] = np.array(motion.fps)
    arrays["parents"] = np.array(motion.parents, dtype=np.int64)
    arrays["offsets"] = np.asarray(motion.offsets)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return write_atomic(path, buf.getvalue())
