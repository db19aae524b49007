"""``treeik``: treeik's own ``motion.npz`` and ``motion.csv``, the clip's solved frames at its
own rate (``--fps`` and ``--joint-order`` do not apply).

* ``motion.npz`` (``np.savez``'s file, not compressed: :func:`write_npz`): ``qpos``
  ``(T, nq)`` (qpos order; the floating base as x, y, z [m] and a quaternion wxyz; hinges
  [rad], slides [m], balls wxyz),
  ``fps`` (scalar [Hz]), ``joint_names`` (the robot's joints in qpos order), ``qpos_names``
  (one name per qpos column), ``frame_names`` and ``source_names`` (the keypoints),
  ``keypoints`` ``(T, K, 3)`` (the scaled source keypoints the robot aimed at [m]),
  ``robot_points`` ``(T, K, 3)`` [m], ``contacts`` ``(T, K)`` bool.
* ``motion.csv``: a header line ``time,<qpos_names>``, then ``time`` [s] and the qpos columns,
  each ``%.9g`` (what ``np.savetxt(..., delimiter=",", fmt="%.9g")`` writes).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np

from treeik.errors import TreeikError
from treeik.retarget.formats import Format
from treeik.retarget.formats._text import write_rows
from treeik.retarget.robot_clip import RobotClip


def qpos_names(model: object) -> list[str]:
    """One name per qpos coordinate: ``root_x .. root_qz`` for a free joint, ``name`` for a
    hinge or slide, ``name_qw ..`` for a ball."""
    names: list[str] = []
    for j in model.joints:  # type: ignore[attr-defined]
        if j.type == "free":
            names += [f"{j.name}_{a}" for a in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        elif j.type == "ball":
            names += [f"{j.name}_{a}" for a in ("qw", "qx", "qy", "qz")]
        else:
            names.append(j.name)
    return names


#: motion.npz's members in file order; those of :data:`FRAME_MEMBERS` have a row per frame.
MEMBERS = ("qpos", "fps", "joint_names", "qpos_names", "frame_names", "source_names",
           "keypoints", "robot_points", "contacts")  # fmt: skip
FRAME_MEMBERS = ("qpos", "keypoints", "robot_points", "contacts")


@dataclass(frozen=True)
class Rows:
    """An array written block by block (a streamed clip's chunks): its whole shape and dtype,
    and ``blocks()`` yielding its rows in order."""

    shape: tuple[int, ...]
    dtype: str
    blocks: Callable[[], Iterable[np.ndarray]]


def write_npz(fh: BinaryIO, members: dict[str, np.ndarray | Rows]) -> None:
    """The bytes of ``np.savez(fh, **members)`` (stored, zip64 members, ``.npy`` header 1.0
    when it fits), each member an array or :class:`Rows`, so a clip written whole and one
    written chunk by chunk are the same file (but the zip entries' times)."""
    with zipfile.ZipFile(fh, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in members.items():
            if not isinstance(value, Rows):
                a = np.asarray(value)
                value = Rows(a.shape, a.dtype.str, lambda a=a: [a])
            dtype = np.dtype(value.dtype)
            shape = tuple(int(n) for n in value.shape)  # repr of np.int64 would differ
            header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                      "shape": shape}  # fmt: skip
            rows = 0
            with zf.open(f"{name}.npy", "w", force_zip64=True) as out:
                try:
                    np.lib.format.write_array_header_1_0(out, header)
                except ValueError:  # savez's fallback for a header past 64 kB
                    np.lib.format.write_array_header_2_0(out, header)
                for block in value.blocks():
                    b = np.ascontiguousarray(block, dtype=dtype)
                    out.write(b.reshape(-1).view(np.uint8))  # no copy into bytes
                    rows += b.shape[0] if b.ndim else 1
            if rows != (shape[0] if shape else 1):
                raise TreeikError(f"{name}.npy: {rows} rows written of {shape}")


def write_motion_npz(
    fh: BinaryIO,
    model: Any,
    fps: float,
    frame_names: list[str],
    source_names: list[str],
    frames: dict[str, np.ndarray | Rows],
) -> None:
    """``motion.npz`` of ``model``'s clip at ``fps`` [Hz]: ``frames`` holds the
    :data:`FRAME_MEMBERS` (arrays, or :class:`Rows` of a streamed clip)."""
    members = {
        **frames,
        "fps": np.float64(fps),
        "joint_names": np.array([j.name for j in model.joints]),
        "qpos_names": np.array(qpos_names(model)),
        "frame_names": np.array(frame_names),
        "source_names": np.array(source_names),
    }
    write_npz(fh, {k: members[k] for k in MEMBERS})


def write_motion_csv(fh: BinaryIO, model: Any, fps: float, qpos: Iterable[np.ndarray]) -> None:
    """``motion.csv`` of ``model``'s clip at ``fps`` [Hz], its qpos given in blocks of rows
    (one block: a whole clip; a streamed clip's chunks)."""
    header: str | None = ",".join(["time", *qpos_names(model)])
    a = 0
    for q in qpos:
        write_rows(fh, np.column_stack([(a + np.arange(q.shape[0])) / fps, q]), header)
        a, header = a + q.shape[0], None


def write(clip: RobotClip, file: str, fh: BinaryIO) -> None:
    r = clip.result
    if file == "motion.npz":  # uncompressed: deflating cost ~25 ms a 10 s clip, as its solve
        frames = {"qpos": r.qpos, "keypoints": r.keypoints, "robot_points": r.robot_points,
                  "contacts": r.contacts}  # fmt: skip
        write_motion_npz(fh, r.model, r.fps, r.frame_names, r.source_names, frames)
    else:
        write_motion_csv(fh, r.model, r.fps, [r.qpos])


FORMAT = Format(
    name="treeik",
    files=("motion.npz", "motion.csv"),
    doc="motion.npz + motion.csv: qpos (wxyz) at the clip's rate, keypoints, contacts",
    write=write,
    resamples=False,
)
