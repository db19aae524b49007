"""Planted feet turned within what the hips' yaws reach (:func:`reachable_headings`): the
heading of each foot's targets against the hips' line, held inside the range of the leg's
vertical hinges (:func:`leg_yaws`).

A human's hip turns the leg about 40° each way, an H1's hip yaw 24.6°: the CMU hop's actor
lands with a foot turned out about 28° from the hips' line and turns 80° on one planted foot,
which the plant holds still (its targets do not turn with the source's). On the H1-2 that
kept the planted leg's hip yaw on its stop for 212 stance frames of the 1,102. The robot's
stops are not positions to track: the planted foot's targets pivot about the ankle instead,
only when and as far as the hips' line leaves the leg's reach.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.retarget.align import Alignment, point_frames
from treeik.retarget.mapping import RetargetMap
from treeik.trajectories import smoothstep

__all__ = ["LegYaw", "leg_yaws", "reachable_headings"]

#: Share of a leg's yaw range a planted foot's heading keeps clear at each end (past the QP's
#: 1.2 % margin and the pinned figures' band: the targets do not ask for the stop).
YAW_CLEAR_SHARE = 0.05
#: A hinge within this angle of the vertical at the rest pose turns the foot's heading.
VERTICAL_DEG = 45.0
#: [deg]: a foot's heading is read where its ankle → toe line is within this of level.
FLAT_DEG = 30.0
#: A turned foot eases back over this many contact blends after its contact (0.3 s at the
#: default 0.1 s): unwound over one, a 20° turn jolted the knee target above it.
FADE_BLENDS = 3


@dataclass(frozen=True)
class LegYaw:
    """A leg's heading reach: keypoint indices (its foot's contact keypoints on the ankle's
    frame, ankle first and toe last; its hip and the other leg's hip), and the range [rad] of
    its vertical hinges' summed turn about +z from the rest pose; ``rest`` the foot's heading
    against the hips' line at rest."""

    foot: tuple[int, ...]
    hip: int
    other_hip: int
    low: float
    high: float
    rest: float


def _body(robot: RobotModel, spec: str) -> int:
    fr, mj = robot.frame(spec), robot.mj
    if fr.kind == "body":
        return int(fr.id)
    return int((mj.site_bodyid if fr.kind == "site" else mj.geom_bodyid)[fr.id])


def _path(mj: mujoco.MjModel, body: int) -> list[int]:
    out = [body]
    while body > 0:
        body = int(mj.body_parentid[body])
        out.append(body)
    return out


def _heading(v: np.ndarray) -> np.ndarray:
    return np.arctan2(v[..., 1], v[..., 0])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def leg_yaws(
    robot: RobotModel, m: RetargetMap, al: Alignment, q_rest: np.ndarray
) -> tuple[LegYaw, ...]:
    """Each leg's :class:`LegYaw`, for two legs with a hip keypoint above the knee and a toe
    keypoint on the foot: the hinges from the body the legs branch from down to the foot whose
    axis is within :data:`VERTICAL_DEG` of the vertical at ``q_rest``. A leg with an unlimited
    one, or none, turns its foot anywhere: left out."""
    chains = [c for c in al.ankles if len(c.foot) > 1 and al.parents[c.knee] >= 0]
    if len(chains) != 2:
        return ()
    mj = robot.mj
    frames = point_frames(m)
    data = mujoco.MjData(mj)
    data.qpos[:] = q_rest
    mujoco.mj_kinematics(mj, data)
    paths = [_path(mj, _body(robot, frames[c.ankle])) for c in chains]
    common = set(paths[0]) & set(paths[1])
    hips = [int(al.parents[c.knee]) for c in chains]
    cos = math.cos(math.radians(VERTICAL_DEG))
    out = []
    for n, (c, path) in enumerate(zip(chains, paths, strict=True)):
        low = high = 0.0
        for b in (b for b in path if b not in common):
            for j in range(mj.body_jntadr[b], mj.body_jntadr[b] + mj.body_jntnum[b]):
                z = float(data.xaxis[j, 2])
                if int(mj.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE) or abs(z) < cos:
                    continue
                if not mj.jnt_limited[j]:
                    low, high = -math.inf, math.inf
                    continue
                r = (mj.jnt_range[j] - q_rest[mj.jnt_qposadr[j]]) * math.copysign(1.0, z)
                low, high = low + float(r.min()), high + float(r.max())
        if not (high - low < 2 * math.pi):
            continue
        a, t, h, o = c.ankle, [i for i in c.foot if i != c.ankle][-1], hips[n], hips[1 - n]
        P = al.rest_points
        rest = float(_wrap(_heading(P[t] - P[a]) - _heading(P[h] - P[o])))
        foot = (c.ankle, *(i for i in c.foot if i != c.ankle))
        out.append(LegYaw(foot, h, o, low, high, rest))
    return tuple(out)


def reachable_headings(
    legs: tuple[LegYaw, ...], positions: np.ndarray, flags: np.ndarray, blend: int
) -> None:
    """Pivot each planted foot's targets about its ankle target so that its heading against
    the hips' line stays within its leg's yaw (:class:`LegYaw`), as little and as late as the
    hips force it.

    ``positions`` ``(T, K, 3)`` the targets (planted), changed in place: the foot's contact
    keypoints after the ankle (:attr:`LegYaw.foot`). The heading is the line ankle → toe
    against the line from the other hip to this one; the range is the leg's less
    :data:`YAW_CLEAR_SHARE` at each end. Through each phase where some of the foot's points
    are planted (``flags`` ``(T, K)``) the foot turns only when a frame's heading leaves the
    range, and only as far as it does (the hop clip's actor turns 80° on one planted foot,
    which the plant held still). The ankle, the leg's end, never moves: a pivot about the toe
    moved it 4 cm, and the knee target placed from it jolted at push-off. After each phase
    the turn eases out over :data:`FADE_BLENDS` × ``blend`` frames, or into the next phase's
    across a shorter swing; a swinging foot otherwise keeps the source's heading (its leg's
    yaw is the knee targets').
    """
    T = positions.shape[0]
    for leg in legs:
        a, t = leg.foot[0], leg.foot[-1]
        foot = positions[:, t, :2] - positions[:, a, :2]
        hips = positions[:, leg.hip] - positions[:, leg.other_hip]
        rel = _wrap(_heading(foot) - _heading(hips) - leg.rest)
        span = leg.high - leg.low
        lo = leg.low + YAW_CLEAR_SHARE * span - rel  # the turns that bring a frame in range
        hi = leg.high - YAW_CLEAR_SHARE * span - rel
        # A steep foot's heading (heel off, toe down) says little: any turn there.
        length = np.linalg.norm(positions[:, t] - positions[:, a], axis=-1)
        steep = np.linalg.norm(foot, axis=-1) < math.cos(math.radians(FLAT_DEG)) * length
        lo[steep], hi[steep] = -np.inf, np.inf
        F = np.asarray(leg.foot)
        down = flags[:, F].any(axis=1)
        theta = np.zeros(T)  # the turn [rad] about the ankle target
        edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(np.int8), [0]])))
        for s, e in edges.reshape(-1, 2):
            x = 0.0  # lazily: changed only when a frame's range leaves it
            for k in range(s, e):
                x = theta[k] = min(max(x, lo[k]), hi[k])
        if not theta.any():
            continue
        w = np.zeros(T)  # how much of it applies: 1 in the phases, eased out and in between
        w[down] = 1.0
        _fade(theta, w, edges.reshape(-1, 2), FADE_BLENDS * blend)
        ankle = positions[:, a, :2]
        for i in F[1:]:  # a rigid turn about the ankle: the foot keeps its length
            positions[:, i, :2] = ankle + _rot_each(w * theta, positions[:, i, :2] - ankle)


def _fade(theta: np.ndarray, w: np.ndarray, runs: np.ndarray, n: int) -> None:
    """Ease the turns ``theta`` ``(T,)`` of the planted ``runs`` into the frames between them,
    in place, with their weights ``w``: out of a run and into the next over ``n`` frames each
    (a smoothstep), or, where two runs are closer than twice that, from the one's last turn to
    the other's first across the gap (fully applied: a swing shorter than both fades does not
    unwind and rewind the foot)."""
    T = theta.size
    ends = [(0, 0), *[(int(a), int(b)) for a, b in runs], (T, T)]
    ease = smoothstep(np.arange(1, n + 1) / (n + 1))  # 0 → 1
    for (_, b), (a, _) in itertools.pairwise(ends):
        gap = a - b
        if gap <= 0:
            continue
        if b > 0 and a < T and gap < 2 * n:  # between two runs: from one to the other
            x = smoothstep(np.arange(1, gap + 1) / (gap + 1))
            theta[b:a], w[b:a] = (1 - x) * theta[b - 1] + x * theta[a], 1.0
            continue
        k = min(n, gap)
        if b > 0:  # out of the run before
            theta[b : b + k], w[b : b + k] = theta[b - 1], ease[::-1][:k]
        if a < T:  # into the run after
            theta[a - k : a], w[a - k : a] = theta[a], ease[n - k :]


def _rot_each(angle: np.ndarray, v: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=-1)
