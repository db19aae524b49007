"""``treeik``: treeik's own ``motion.npz`` and ``motion.csv``, the clip's solved frames at its
own rate (``--fps`` and ``--joint-order`` do not apply).

* ``motion.npz`` (``np.savez``'s file, not compressed: :func:`treeik.npzio.write_npz`): ``qpos``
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

from collections.abc import Iterable
from typing import Any, BinaryIO

import numpy as np

from treeik.npzio import BlockArray, write_npz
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


def write_motion_npz(
    fh: BinaryIO,
    model: Any,
    fps: float,
    frame_names: list[str],
    source_names: list[str],
    frames: dict[str, np.ndarray | BlockArray],
) -> None:
    """``motion.npz`` of ``model``'s clip at ``fps`` [Hz]: ``frames`` holds the
    :data:`FRAME_MEMBERS` (arrays, or :class:`BlockArray` of a streamed clip)."""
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
