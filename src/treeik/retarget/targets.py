"""A clip's targets for the retargeting QP, built from the scaled and planted keypoints: the
rest pose they are measured against, the knee above a planted foot, level planted feet, and the
pose track of every frame (:class:`TargetStream`). Shared by :func:`~treeik.retarget.retarget`
and the streamed retarget's chunks (:mod:`treeik.retarget.stream`), which build the same
targets on a part of the clip."""

from __future__ import annotations

import math

import numpy as np

from treeik.model import RobotModel, rotation_to_wxyz, wxyz_to_rotation
from treeik.retarget.align import leg_reach, steady_bend
from treeik.retarget.contacts import ramp
from treeik.retarget.mapping import RetargetMap
from treeik.rotations import matrix_to_quat_each
from treeik.solvers.base import Target, pose_track, validate_target
from treeik.solvers.qp import QPSolver

__all__ = [
    "TargetStream",
    "bend_knee",
    "dof_speed_limits",
    "leg_lengths",
    "level_planted",
    "rest_q",
]


def rest_q(robot: RobotModel, m: RetargetMap) -> np.ndarray:
    """The map's rest pose within the joint ranges, its floating base turned so the map's
    ``up`` is +z (a model drawn y-up stands on the clip's floor like any other)."""
    q = robot.qpos0 if m.rest == "qpos0" else robot.keyframe(m.rest)
    lo, hi = robot.lower_upper()
    q = np.clip(q, lo, hi)
    up = np.asarray(m.up, float)
    free = [j for j in robot.joints if j.type == "free"]
    if free and up[2] < 1.0 - 1e-9:
        a = free[0].qpos_adr
        axis = np.cross(up, [0.0, 0.0, 1.0])
        sin, cos = float(np.linalg.norm(axis)), float(up[2])
        axis = axis / sin if sin > 1e-12 else np.array([1.0, 0.0, 0.0])
        half = 0.5 * math.atan2(sin, cos)
        R = wxyz_to_rotation(np.array([math.cos(half), *(math.sin(half) * axis)]))  # up -> z
        q[a : a + 3] = R @ q[a : a + 3]
        quat = rotation_to_wxyz(R @ wxyz_to_rotation(q[a + 3 : a + 7]))
        q[a + 3 : a + 7] = quat / np.linalg.norm(quat)
    return q


def leg_lengths(scaled: np.ndarray, parents: np.ndarray, c: int) -> tuple[float, float]:
    """The thigh and shin lengths :func:`bend_knee` uses: medians over the clip [m]."""
    k = parents[c]
    h = parents[k]
    L1 = float(np.median(np.linalg.norm(scaled[:, k] - scaled[:, h], axis=-1)))
    L2 = float(np.median(np.linalg.norm(scaled[:, c] - scaled[:, k], axis=-1)))
    return L1, L2


def bend_knee(
    positions: np.ndarray,
    scaled: np.ndarray,
    parents: np.ndarray,
    c: int,
    lengths: tuple[float, float] | None = None,
) -> None:
    """Re-place the middle keypoint of the chain hip → knee → ``c`` after ``c`` was planted.

    Planting moves the end of the leg away from where the scaled chain put it; the knee target
    then lies off every configuration the robot's leg can take, and the QP pays for it in the
    knee and again when the foot is released. The knee is put back on the circle of points at
    the robot's thigh and shin lengths from the hip and the planted end, on the side where the
    scaled knee bends (a two-bone solve), so the leg's targets stay consistent. ``lengths``:
    :func:`leg_lengths` of the whole clip, for a part of it (a streamed chunk).
    """
    k = parents[c]
    if k < 0 or parents[k] < 0:
        return
    h = parents[k]
    A, B0, C = positions[:, h], scaled[:, k], positions[:, c]
    L1, L2 = lengths if lengths is not None else leg_lengths(scaled, parents, c)
    AC = C - A
    d = leg_reach(np.linalg.norm(AC, axis=-1), L1, L2)
    u = AC / np.maximum(np.linalg.norm(AC, axis=-1), 1e-12)[:, None]
    a = (L1 * L1 - L2 * L2 + d * d) / (2 * d)
    r = np.sqrt(np.maximum(L1 * L1 - a * a, 0.0))
    toe = np.flatnonzero(parents == c)  # the foot's forward: where a straight leg bends
    w = steady_bend(B0 - A, u, L1, positions[:, toe[0]] - C if toe.size else None)
    n = np.linalg.norm(w, axis=-1)
    ok = n > 1e-9  # a straight scaled leg keeps its knee where it is
    w[ok] /= n[ok, None]
    knee = A + a[:, None] * u + r[:, None] * w
    positions[ok, k] = knee[ok]


def level_planted(
    m: RetargetMap,
    positions: np.ndarray,
    rest_points: np.ndarray,
    rest_rotations: np.ndarray,
    rotations: np.ndarray,
    oriented: np.ndarray,
    flags: np.ndarray,
    wants: np.ndarray,
    blend: int,
) -> None:
    """Planted feet aim level, turned to the heading of their own points.

    A foot frame with two or more contact keypoints (heel and toe) is planted while all of them
    are in contact; its keypoints that carry an orientation cost then aim at the robot's rest
    orientation turned about z by the heading of the line through its points (targets against
    rest): from positions only, so no source rotation convention enters. The orientation cost
    fades in and out over ``blend`` frames around each planted phase.
    """
    by_frame: dict[str, list[int]] = {}
    for i, k in enumerate(m.keypoints):
        if k.contact:
            by_frame.setdefault(k.frame, []).append(i)
    for idx in by_frame.values():
        if len(idx) < 2 or not wants[idx].any():
            continue
        a, b = idx[0], idx[-1]
        rest = rest_points[b, :2] - rest_points[a, :2]
        rest_heading = math.atan2(rest[1], rest[0])
        weight, source = ramp(flags[:, idx].all(axis=1), blend)
        ts = np.flatnonzero(weight > 0)  # every weighted frame at once (a loop cost ~10 ms)
        d = positions[source[ts], b, :2] - positions[source[ts], a, :2]
        turn = np.arctan2(d[:, 1], d[:, 0]) - rest_heading
        Rz = np.zeros((ts.size, 3, 3))
        Rz[:, 0, 0] = Rz[:, 1, 1] = np.cos(turn)
        Rz[:, 1, 0] = np.sin(turn)
        Rz[:, 0, 1] = -Rz[:, 1, 0]
        Rz[:, 2, 2] = 1.0
        for i in idx:
            if wants[i]:
                up = weight[ts] > oriented[ts, i]
                rotations[ts[up], i] = Rz[up] @ rest_rotations[i]
                oriented[ts[up], i] = weight[ts[up]]


class TargetStream:
    """The clip's targets: a :class:`~treeik.solvers.base.PoseTrack` of every frame, built and
    checked in one pass, and the first frame's as :class:`Target` objects (its static solve).

    ``oriented[t, k]`` weighs keypoint ``k``'s orientation cost at frame ``t`` (0: position
    only) and ``boost[t, k]`` its position cost (the stance factor, faded in and out). A
    keypoint whose costs are both 0 at a frame (an orientation-only keypoint without its
    orientation) stays in the track with zero weights: it adds nothing to the QP.
    """

    def __init__(
        self,
        robot: RobotModel,
        m: RetargetMap,
        frames: list[str],
        positions: np.ndarray,
        rotations: np.ndarray,
        oriented: np.ndarray,
        boost: np.ndarray,
        ever_oriented: np.ndarray | None = None,
    ):
        # ever_oriented (K,): whether the whole clip orients each keypoint (a streamed chunk).
        ever = oriented.any(axis=0) if ever_oriented is None else ever_oriented
        self.rows = []  # (keypoint index, frame, position cost, orientation cost)
        for i, (k, f) in enumerate(zip(m.keypoints, frames, strict=True)):
            if k.position_cost > 0 or (k.orientation_cost > 0 and ever[i]):
                self.rows.append((i, f, k.position_cost, k.orientation_cost))
        self.count = len(self.rows)
        idx = np.array([r[0] for r in self.rows], dtype=int)
        pc = np.array([r[2] for r in self.rows])
        oc = np.array([r[3] for r in self.rows])
        self.positions, self.rotations = positions[:, idx], rotations[:, idx]
        self.position_cost = pc * boost[:, idx]
        self.orientation_cost = np.where(oc > 0, oc * oriented[:, idx], 0.0)
        poses = np.zeros((*self.position_cost.shape, 7))
        poses[..., 0] = 1.0  # position-only targets: their quaternion is not read
        poses[..., 4:] = self.positions
        # MuJoCo's conversion, as the solver's Target path uses: the same q to the last bit.
        flat = self.rotations.reshape(*self.rotations.shape[:2], 9)
        t, j = np.nonzero(self.orientation_cost > 0)
        poses[t, j, :4] = matrix_to_quat_each(flat[t, j])
        self.track = pose_track(
            robot, [r[1] for r in self.rows], poses, self.position_cost, self.orientation_cost
        )

    def first(self) -> list[Target]:
        """The first frame's targets (those with a cost)."""
        out = []
        for j, (_, f, _, _) in enumerate(self.rows):
            pc, oc = float(self.position_cost[0, j]), float(self.orientation_cost[0, j])
            if pc == 0.0 and oc == 0.0:
                continue
            H = np.eye(4)
            H[:3, :3], H[:3, 3] = self.rotations[0, j], self.positions[0, j]
            out.append(
                validate_target(
                    Target(f, H, position_only=oc == 0.0, position_cost=pc, orientation_cost=oc)
                )
            )
        return out


def dof_speed_limits(solver: QPSolver, robot: RobotModel) -> np.ndarray:
    """Speed limit per DoF [rad]/[s] or [m]/[s] (free joints: linear, then angular)."""
    lim = np.zeros(robot.nv)
    for j in robot.joints:
        if j.type == "free":
            lim[j.dof_adr : j.dof_adr + 3] = solver.free_linear_velocity
            lim[j.dof_adr + 3 : j.dof_adr + 6] = solver.free_angular_velocity
        else:
            v = solver.velocity[j.name]
            lim[j.dof_adr : j.dof_adr + v.size] = v
    return lim
