"""``csv``: ``motion_unitree.csv``, the layout of Unitree's LAFAN1 retargeted dataset, which
BeyondMimic's and mjlab's ``csv_to_npz`` read with ``np.loadtxt(path, delimiter=",")``.

One row per frame, no header, comma-separated: columns 0-2 the floating base's position
x, y, z [m] (world, Z up), columns 3-6 its orientation as a quaternion **x, y, z, w** (the
readers reorder it to wxyz with ``[:, [3, 0, 1, 2]]``), then one column per joint angle [rad]
(or slide [m]) in the joint order (``--joint-order``; by default the model's qpos order). Frames
are ``1 / fps`` apart; the file does not hold its rate: 30 Hz by default, as in Unitree's data
and the readers' default ``input_fps``; ``--fps`` sets it. A ball joint has no place in this
layout (one column per joint): a robot with one is refused.
"""

from __future__ import annotations

from typing import BinaryIO

import numpy as np

from treeik.errors import MotionError
from treeik.model import RobotModel
from treeik.retarget.formats import Format
from treeik.retarget.formats._text import write_rows
from treeik.retarget.robot_clip import JointOrder, RobotClip, check_floating_base

FILE = "motion_unitree.csv"


def check(model: RobotModel, order: JointOrder) -> None:
    """A floating base and one column per joint: no ball joints."""
    check_floating_base(model, "csv")
    ball = next((n for n in order.names if model.joint(n).type == "ball"), None)
    if ball is not None:
        raise MotionError(
            f"format csv has one column per joint; {model.name}'s {ball!r} is a ball joint"
        )


def table(clip: RobotClip) -> np.ndarray:
    """``(T, 7 + joints)`` the rows of the file: qpos 0-2, qpos 4-6 and 3, the joints."""
    q = clip.qpos
    return np.column_stack([q[:, :3], q[:, [4, 5, 6, 3]], q[:, clip.order.qpos_cols]])


def write(clip: RobotClip, file: str, fh: BinaryIO) -> None:
    write_rows(fh, table(clip))


FORMAT = Format(
    name="csv",
    files=(FILE,),
    doc=f"{FILE}: Unitree/BeyondMimic rows: base xyz, base quat xyzw, joints; 30 Hz",
    write=write,
    fps=30.0,
    joint_order=True,
    check=check,
)
