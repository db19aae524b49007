"""``mjlab``: ``motion_mjlab.npz``, the motion file of mjlab's (and BeyondMimic's) tracking
task, as their ``csv_to_npz`` writes it and their ``MotionLoader`` reads it (``np.load``).

| key | shape, dtype | |
| --- | --- | --- |
| ``fps`` | ``(1,)`` float | frames per second [Hz]: 50 by default (their ``output_fps``) |
| ``joint_pos`` | ``(T, nq - 7)`` float32 | joint positions [rad] or [m] (balls wxyz), joint order |
| ``joint_vel`` | ``(T, nv - 6)`` float32 | joint velocities [rad/s] / [m/s], same order |
| ``body_pos_w`` | ``(T, B, 3)`` float32 | each body's frame origin in the world [m] |
| ``body_quat_w`` | ``(T, B, 4)`` float32 | each body's orientation in the world, wxyz |
| ``body_lin_vel_w`` | ``(T, B, 3)`` float32 | velocity of the body's origin, world axes [m/s] |
| ``body_ang_vel_w`` | ``(T, B, 3)`` float32 | angular velocity, world axes [rad/s] |
| ``joint_names`` | ``(J,)`` str | the joints, in column order (treeik's addition) |
| ``body_names`` | ``(B,)`` str | the bodies (treeik's addition) |

Bodies are the robot's (the floating base's tree, the world body left out) in MJCF order, as
mjlab's ``Entity.body_names``; body 0 is the floating base, so ``body_pos_w[:, 0]`` is the base
position. The joint order is the model's qpos order by default, as mjlab's
``Entity.data.joint_pos``; ``--joint-order`` changes it (for a pipeline that indexes joints
otherwise). Poses come from ``mj_kinematics``; velocities are central differences of the poses
through ``mj_comVel`` (:mod:`treeik.retarget.robot_clip`).
"""

from __future__ import annotations

from typing import BinaryIO

import numpy as np

from treeik.npzio import write_npz
from treeik.retarget.formats import Format
from treeik.retarget.robot_clip import RobotClip, check_floating_base

FILE = "motion_mjlab.npz"


def arrays(clip: RobotClip) -> dict[str, np.ndarray]:
    """The file's members."""
    s = clip.body_states
    f32 = np.float32
    cols = clip.order
    return {
        "fps": np.array([clip.fps]),
        "joint_pos": clip.qpos[:, cols.qpos_cols].astype(f32),
        "joint_vel": clip.qvel[:, cols.qvel_cols].astype(f32),
        "body_pos_w": s.pos.astype(f32),
        "body_quat_w": s.quat.astype(f32),
        "body_lin_vel_w": s.lin_vel.astype(f32),
        "body_ang_vel_w": s.ang_vel.astype(f32),
        "joint_names": np.array(cols.names),
        "body_names": np.array(clip.body_names),
    }


def write(clip: RobotClip, file: str, fh: BinaryIO) -> None:
    write_npz(fh, arrays(clip))  # np.savez's bytes: uncompressed, as mjlab's own files


FORMAT = Format(
    name="mjlab",
    files=(FILE,),
    doc=f"{FILE}: mjlab/BeyondMimic joint_pos/vel, body_pos/quat/lin_vel/ang_vel_w; 50 Hz",
    write=write,
    fps=50.0,
    joint_order=True,
    check=lambda model, order: check_floating_base(model, "mjlab"),
)
