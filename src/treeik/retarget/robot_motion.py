"""A robot's motion as a skeleton :class:`~treeik.retarget.motion.Motion`, to export as BVH.

Each body below the world is a joint of the skeleton, placed at the anchor of its first MJCF
joint (its origin if it has none, as a welded body): a hinge's or ball's anchor is fixed both in
the body and in its parent, so the bones are rigid and the skeleton's forward kinematics
reproduces MuJoCo's. Orientations are the bodies' world orientations relative to the rest
configuration (the model's ``home`` keyframe by default), so the rest pose has identity
rotations, as :class:`Motion` requires.

>>> from treeik import load_model
>>> model = load_model("humanoid")
>>> m = robot_motion(model, np.tile(model.home_q(), (3, 1)), fps=30.0)
>>> m.n_frames, m.parents[:3]
(3, (-1, 0, 1))
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from treeik.errors import MotionError
from treeik.model import RobotModel
from treeik.retarget.motion import Motion, matrices_to_quat


def _points(model: RobotModel, data: mujoco.MjData, q: np.ndarray) -> tuple[np.ndarray, ...]:
    mj = model.mj
    data.qpos[:] = q
    mujoco.mj_kinematics(mj, data)
    bodies = range(1, mj.nbody)
    p = np.array(
        [data.xanchor[mj.body_jntadr[b]] if mj.body_jntnum[b] else data.xpos[b] for b in bodies]
    )
    return p, data.xmat[1:].reshape(-1, 3, 3).copy()


def robot_motion(
    model: RobotModel,
    qpos: np.ndarray,
    fps: float,
    *,
    rest_q: np.ndarray | None = None,
    source: str | None = None,
) -> Motion:
    """The bodies of ``model`` moving through ``qpos`` ``(T, nq)`` at ``fps`` [1/s].

    Joint names are the body names (``body<i>`` for unnamed ones), parents the MJCF tree's.
    """
    q = np.asarray(qpos, dtype=float)
    where = source or f"{model.name} motion"
    if q.ndim != 2 or q.shape[1] != model.nq:
        raise MotionError(f"{where}: qpos has shape {q.shape}, expected (T, {model.nq})")
    if not np.all(np.isfinite(q)):
        raise MotionError(f"{where}: qpos has non-finite values")
    if not (math.isfinite(fps) and fps > 0):
        raise MotionError(f"{where}: fps must be positive, got {fps!r}")
    mj = model.mj
    data = mujoco.MjData(mj)
    rest = model.home_q() if rest_q is None else model.check_q(rest_q, "rest_q")
    p0, R0 = _points(model, data, rest)
    frames = [_points(model, data, qt) for qt in q]
    P = np.array([f[0] for f in frames]).reshape(len(q), -1, 3)
    R = np.array([f[1] for f in frames]).reshape(len(q), -1, 3, 3) @ np.swapaxes(R0, -1, -2)
    parents = tuple(int(mj.body_parentid[b]) - 1 for b in range(1, mj.nbody))
    offsets = np.array([p0[j] - (p0[p] if p >= 0 else 0.0) for j, p in enumerate(parents)])
    names = tuple(mj.body(b).name or f"body{b}" for b in range(1, mj.nbody))
    return Motion(names, parents, offsets, P, matrices_to_quat(R), fps, where)
