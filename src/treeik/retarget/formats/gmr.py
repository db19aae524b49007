"""``gmr``: ``motion_gmr.pkl``, the robot-motion pickle of GMR (General Motion Retargeting),
as its ``scripts/*_to_robot*.py`` write it and ``general_motion_retargeting.load_robot_motion``
reads it (``pickle.load``; then ``root_rot[:, [3, 0, 1, 2]]`` to wxyz).

A dict of:

* ``fps``: float, frames per second [Hz] (the clip's own by default; ``--fps`` resamples);
* ``root_pos``: ``(T, 3)`` float64, the floating base's position in the world [m];
* ``root_rot``: ``(T, 4)`` float64, its orientation, quaternion **x, y, z, w**;
* ``dof_pos``: ``(T, nq - 7)`` float64, the rest of qpos in the model's qpos order (GMR puts it
  into ``qpos[7:]``, so ``--joint-order`` does not apply);
* ``local_body_pos``: ``(T, B, 3)`` float64, each body's frame origin with the base at the
  origin and unrotated [m] (GMR's forward kinematics at an identity root), i.e.
  ``R_base^T (x_body - x_base)``;
* ``link_body_list``: ``list[str]``, the B bodies in MJCF order (the base's tree, the world body
  left out), GMR's ``KinematicsModel.body_names``.
"""

from __future__ import annotations

import pickle
from typing import BinaryIO

import numpy as np

from treeik.retarget.formats import Format
from treeik.retarget.motion import quat_to_matrices
from treeik.retarget.robot_clip import RobotClip, check_floating_base

FILE = "motion_gmr.pkl"


def motion_data(clip: RobotClip) -> dict[str, object]:
    """The pickled dict."""
    q = clip.qpos  # the floating base in qpos 0-6 (checked)
    R = quat_to_matrices(q[:, 3:7])  # (T, 3, 3) world from base
    local = np.einsum("tji,tbj->tbi", R, clip.body_states.pos - q[:, None, :3])
    return {
        "fps": float(clip.fps),
        "root_pos": q[:, :3].copy(),
        "root_rot": q[:, [4, 5, 6, 3]].copy(),
        "dof_pos": q[:, 7:].copy(),
        "local_body_pos": local,
        "link_body_list": clip.body_names,
    }


def write(clip: RobotClip, file: str, fh: BinaryIO) -> None:
    pickle.dump(motion_data(clip), fh, protocol=4)  # protocol 4: Python 3.4 and later


FORMAT = Format(
    name="gmr",
    files=(FILE,),
    doc=f"{FILE}: GMR's dict: fps, root_pos, root_rot xyzw, dof_pos, local_body_pos",
    write=write,
    check=lambda model, order: check_floating_base(model, "gmr"),
)
