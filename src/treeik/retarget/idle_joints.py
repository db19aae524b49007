"""The joints no target moves (:func:`untargeted_joints`): the retarget's posture cost
holds them (``RetargetSettings.idle_posture_cost``), as nothing else does."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.retarget.align import point_frames, robot_points
from treeik.retarget.mapping import RetargetMap

__all__ = ["UNTARGETED_BELOW", "UNTARGETED_POSES", "untargeted_joints"]

#: [m]/[rad] and [rad]/[rad]: a joint that moves every targeted point by less (per radian, at
#: rest) and turns no oriented one by more carries no target (:func:`untargeted_joints`).
UNTARGETED_BELOW = 1e-6
#: Poses besides the rest pose :func:`untargeted_joints` asks.
UNTARGETED_POSES = 4


def untargeted_joints(robot: RobotModel, m: RetargetMap, q: np.ndarray) -> list[str]:
    """The hinges and slides that move no keypoint's target: at ``q`` (the rest pose) and at
    :data:`UNTARGETED_POSES` poses drawn within the joints' ranges (a seeded draw), their
    bodies carry no keypoint's point, or carry it on their axis (a wrist's point where its
    first axes meet), and orient none of them. The drawn poses keep a joint that only the
    rest pose aligns with its points (a shoulder's yaw over a straight arm) a targeted one.

    Nothing holds such a joint but the posture cost: the collision limit pushed an H1-2's
    idle wrist pitch onto its stop early in the hop clip, and a posture cost of 1e-2 against
    the damping (0.1) brought it back over ~700 frames (8.3 % of the clip on the stop).
    """
    mj = robot.mj
    frames = point_frames(m)
    data = mujoco.MjData(mj)
    lo, hi = robot.lower_upper()
    lo, hi = np.maximum(lo, -math.pi), np.minimum(hi, math.pi)  # an unlimited hinge: a turn
    scalar = np.zeros(robot.nq, dtype=bool)  # hinges and slides (a ball's quaternion kept)
    scalar[[j.qpos_adr for j in robot.joints if j.type in ("hinge", "slide")]] = True
    rng = np.random.default_rng(0)
    poses = [q] + [np.where(scalar, rng.uniform(lo, hi), q) for _ in range(UNTARGETED_POSES)]
    moved = np.zeros(mj.nv)
    jacp, jacr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
    for pose in poses:
        points, _ = robot_points(robot, frames, pose, data)
        mujoco.mj_comPos(mj, data)  # the Jacobians read the DoFs' motion axes (cdof)
        for k, f, p in zip(m.keypoints, frames, points, strict=True):
            mujoco.mj_jac(mj, data, jacp, jacr, p, robot.frame_body(f))
            if k.position_cost > 0:
                moved = np.maximum(moved, np.abs(jacp).max(axis=0))
            if k.orientation_cost > 0:
                moved = np.maximum(moved, np.abs(jacr).max(axis=0))
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    return [
        mj.joint(j).name
        for j in range(mj.njnt)
        if int(mj.jnt_type[j]) in kinds and mj.joint(j).name
        and moved[mj.jnt_dofadr[j]] < UNTARGETED_BELOW
    ]  # fmt: skip
