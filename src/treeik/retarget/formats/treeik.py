"""``treeik``: treeik's own ``motion.npz`` and ``motion.csv``, the clip's solved frames at its
own rate (``--fps`` and ``--joint-order`` do not apply).

* ``motion.npz`` (``np.savez``, not compressed): ``qpos`` ``(T, nq)`` (qpos order; the
  floating base as x, y, z [m] and a quaternion wxyz; hinges [rad], slides [m], balls wxyz),
  ``fps`` (scalar [Hz]), ``joint_names`` (the robot's joints in qpos order), ``qpos_names``
  (one name per qpos column), ``frame_names`` and ``source_names`` (the keypoints),
  ``keypoints`` ``(T, K, 3)`` (the scaled source keypoints the robot aimed at [m]),
  ``robot_points`` ``(T, K, 3)`` [m], ``contacts`` ``(T, K)`` bool.
* ``motion.csv``: a header line ``time,<qpos_names>``, then ``time`` [s] and the qpos columns,
  each ``%.9g`` (what ``np.savetxt(..., delimiter=",", fmt="%.9g")`` writes).
"""

from __future__ import annotations

from typing import BinaryIO

import numpy as np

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


def write(clip: RobotClip, file: str, fh: BinaryIO) -> None:
    r = clip.result
    names = qpos_names(r.model)
    if file == "motion.npz":
        np.savez(  # uncompressed: deflating cost ~25 ms a 10 s clip, as much as its solve
            fh,
            qpos=r.qpos,
            fps=np.float64(r.fps),
            joint_names=np.array(r.joint_names),
            qpos_names=np.array(names),
            frame_names=np.array(r.frame_names),
            source_names=np.array(r.source_names),
            keypoints=r.keypoints,
            robot_points=r.robot_points,
            contacts=r.contacts,
        )
    else:
        table = np.column_stack([np.arange(r.qpos.shape[0]) / r.fps, r.qpos])
        write_rows(fh, table, ",".join(["time", *names]))


FORMAT = Format(
    name="treeik",
    files=("motion.npz", "motion.csv"),
    doc="motion.npz + motion.csv: qpos (wxyz) at the clip's rate, keypoints, contacts",
    write=write,
    resamples=False,
)
