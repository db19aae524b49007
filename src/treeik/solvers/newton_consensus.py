"""Consensus starts for a tree's static search: trunks that every branch can reach from.

On a tree whose branches hang from one trunk end (the 60-joint, 8-frame bench tree), a branch
alone with a free trunk end reaches its target from a whole cloud of trunk-end poses: the
target composed with the inverse of each of its own poses. A trunk pose inside every branch's
cloud is one from which each branch can reach; a random trunk lets 0-4 of the 8 do so. So:
sample the joint box once per problem (MuJoCo FK: the trunk end's world pose, and each
frame's pose in the trunk end's frame), and at a solve rank the sampled trunks by how near
each target, seen from that trunk end, lies to a sampled pose of its branch (a k-d tree per
branch); a start is the best trunks' joints with every branch at its nearest sample's joints.
:func:`treeik.solvers.search.search` uses them, once ordinary restarts have failed for a
while, in place of a full random draw before :func:`~treeik.solvers.search.trunk_outer`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import mujoco
import numpy as np

from treeik.model import frame_pose
from treeik.poe.tree import PoeTree
from treeik.rotations import matrix_to_quat
from treeik.solvers.base import Target

if TYPE_CHECKING:  # SciPy loads at the first hard solve only: it costs a new process 0.5 s
    from scipy.spatial import cKDTree

#: Joint-box samples a problem's clouds are drawn from [-].
SAMPLES = 4000
#: The length [m] a radian of rotation weighs against in the pose distance (a link's length).
ROT_SCALE = 0.3
#: Starts ranked per solve (the best trunks) [-].
STARTS = 24
#: Trunks ranked by the targets' positions alone before their poses are (a 3-D k-d tree's
#: queries take a fraction of the pose's) [-].
SHORTLIST = 400


class Clouds(NamedTuple):
    """A problem's samples: joint vectors (K, n), the trunk end's world pose (K, 4, 4), per
    goal its branch's own coordinates (bool, n) and a k-d tree of its pose in the trunk end's
    frame (position, then ``ROT_SCALE`` × the rotation's 9 entries; position only for a
    position-only goal)."""

    theta: np.ndarray
    end: np.ndarray
    own: list[np.ndarray]
    trees: list[cKDTree]
    points: list[cKDTree]
    pos_only: list[bool]


def _embed(R: np.ndarray, p: np.ndarray, pos_only: bool, both: bool = False) -> np.ndarray:
    """Poses (K, 3, 3), (K, 3) as points of the k-d trees' space: the position, then the unit
    quaternion times 2 ``ROT_SCALE`` (‖Δq‖ ≈ half the angle), with its negative too if ``both``
    (a cloud: q and -q are one rotation). 7-D, not the matrix's 12: a k-d tree's queries
    slow down with the dimension (4,000 points: 0.08 s against 0.38 s)."""
    if pos_only:
        return p
    q = 2.0 * ROT_SCALE * matrix_to_quat(R)
    if both:
        return np.concatenate([np.hstack([p, q]), np.hstack([p, -q])])
    return np.hstack([p, q])


def trunk_end(chained: np.ndarray, prev: np.ndarray, trunk: np.ndarray) -> int | None:
    """The trunk coordinate every goal's own chain starts from, if there is one."""
    at = np.zeros(chained.shape[1], dtype=bool)
    at[trunk] = True
    ends = {int(prev[np.flatnonzero(c & ~at)[0]]) for c in chained}
    if len(ends) != 1:
        return None
    end = ends.pop()
    return end if end in trunk.tolist() else None


def clouds(
    tree: PoeTree,
    targets: list[Target],
    chained: np.ndarray,
    trunk: np.ndarray,
    end: int,
    draw: Callable[[np.random.Generator], np.ndarray],
) -> Clouds | None:
    """The :class:`Clouds` of ``targets``' frames on ``tree`` (``end``: the trunk end's
    coordinate, :func:`trunk_end`), drawn by ``draw`` from a fixed seed (a solve repeats);
    None when the trunk end is a floating base's coordinate."""
    from scipy.spatial import cKDTree

    mj = tree.model.mj
    joint = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, tree.joint_names[end])
    if joint < 0:
        return None
    body = int(mj.jnt_bodyid[joint])
    frames = [tree.model.frame(t.frame) for t in targets]
    rng = np.random.default_rng(0)
    data = mujoco.MjData(mj)
    theta = np.array([draw(rng) for _ in range(SAMPLES)])
    E = np.empty((SAMPLES, 4, 4))
    F = np.empty((len(frames), SAMPLES, 4, 4))
    for k, th in enumerate(theta):
        data.qpos[:] = tree.qpos(th)
        mujoco.mj_kinematics(mj, data)
        E[k] = np.eye(4)
        E[k, :3, :3] = data.xmat[body].reshape(3, 3)
        E[k, :3, 3] = data.xpos[body]
        for g, f in enumerate(frames):
            F[g, k] = frame_pose(data, f)
    Rt = E[:, :3, :3].transpose(0, 2, 1)
    at = np.zeros(chained.shape[1], dtype=bool)
    at[trunk] = True
    trees, points, pos_only = [], [], [t.position_only for t in targets]
    for g in range(len(frames)):
        R = Rt @ F[g, :, :3, :3]
        p = np.einsum("kij,kj->ki", Rt, F[g, :, :3, 3] - E[:, :3, 3])
        trees.append(cKDTree(_embed(R, p, pos_only[g], both=True)))
        points.append(cKDTree(p))
    return Clouds(theta, E, [c & ~at for c in chained], trees, points, pos_only)


def starts(c: Clouds, Rd: np.ndarray, pd: np.ndarray) -> list[np.ndarray]:
    """Up to :data:`STARTS` starts for targets (Rd, pd), best first: a sampled trunk whose end
    lets every target lie nearest a sample of its branch (the sum of squared distances; of
    the :data:`SHORTLIST` best by position alone), each branch at its nearest sample's
    joints."""
    Rt = c.end[:, :3, :3].transpose(0, 2, 1)
    seen = [np.einsum("kij,kj->ki", Rt, pd[g] - c.end[:, :3, 3]) for g in range(len(pd))]
    near = np.zeros(len(c.theta))
    for g, kd in enumerate(c.points):
        near += kd.query(seen[g])[0] ** 2
    short = np.argsort(near)[:SHORTLIST]
    score = np.zeros(len(short))
    nearest = []
    for g, kd in enumerate(c.trees):
        d, i = kd.query(_embed(Rt[short] @ Rd[g], seen[g][short], c.pos_only[g]))
        score += d * d
        nearest.append(i % len(c.theta))  # a cloud's second half: the same samples, -q
    out = []
    for k in np.argsort(score)[:STARTS]:
        x = c.theta[short[k]].copy()
        for g, own in enumerate(c.own):
            x[own] = c.theta[nearest[g][k], own]
        out.append(x)
    return out
