"""What a retargeted clip is judged by: keypoint errors, feet, limits, speeds, smoothness.

Every figure comes from the robot's own forward kinematics of the returned ``qpos`` (MuJoCo),
not from the solver's bookkeeping:

* ``keypoint_rms_m`` / ``keypoint_max_m``: distance of each robot point from the target it
  aimed at (the scaled source keypoint, with planted feet held), RMS and max over frames and
  the keypoints with a position target [m]; ``keypoint_rms_scaled_m`` against the scaled
  keypoints before planting; ``keypoint_rms_each_m`` per source joint.
* feet, over detected contacts: ``stance_slide_p95_m`` / ``stance_slide_max_m`` (horizontal
  motion of a robot contact point from one stance frame to the next), ``stance_drift_max_m``
  (farthest it strays from where it touched down, per contact), ``stance_height_max_m``
  (largest |height − planted height|: floating or sinking) and ``penetration_max_m`` (deepest
  below its planted height at any frame).
* ``limit_violations``: (frame, joint) pairs outside the joint range by more than 1e-9.
* speeds from consecutive frames (``mj_differentiatePos`` / dt; a floating base's linear
  speed in its own frame, as its limit is): ``speed_ratio_max`` (largest |speed| / limit over
  every DoF and frame), ``speed_violations`` (DoF-frames above their limit by more than 0.1%),
  ``joint_speed_max`` [rad]/[s] (hinges), ``first_frames_speed_max`` [rad]/[s] (the first
  five frame steps: no first-frame jump).
* smoothness: ``jerk_rms`` / ``jerk_max`` [rad]/[s³] of the hinge joints (third differences).
* on the robot's geometry (:mod:`treeik.retarget.quality`): ``nonpenetration_share``,
  ``nonfloating_share``, ``nonskating_share``, ``feasibility_share``,
  ``self_penetration_frames``, ``chatter_share``, ``limb_angle_mean_deg`` and the rest of
  :func:`~treeik.retarget.quality.compute_quality`'s figures.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.retarget.contacts import runs_of
from treeik.retarget.pair_bounds import PairBounds
from treeik.retarget.quality import ClipPoses, clip_kinematics, clip_poses, compute_quality
from treeik.rotations import quat_to_matrix
from treeik.solvers import collision_jit
from treeik.solvers._collision_kernels import BOUNDED
from treeik.solvers.collision import CollisionPairs, pair_distances
from treeik.solvers.collision_reach import DISTMAX

__all__ = ["MetricTargets", "OpenStance", "compute_metrics", "joint_speeds", "slide_figures",
           "stance_slides"]  # fmt: skip

LIMIT_TOL = 1e-9  # [rad] or [m]
SPEED_TOL = 1e-3  # relative
#: [m]: the compiled pair minimum measures a pair up to the minimum so far plus this (MuJoCo
#: stops early beyond), so a pair held apart a little above it is known to be so for frames.
NEAR_CAP_M = 0.02


def joint_speeds(model: RobotModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """``(T-1, nv)`` tangent velocity between consecutive frames [rad]/[s], [m]/[s].

    A free joint's linear part is given in its base frame at the earlier frame, as the QP's
    floating-base limit bounds it (MuJoCo's tangent has it in the world frame, where a turned
    base at its limit reads up to √3 times over).
    """
    v = np.zeros((max(0, qpos.shape[0] - 1), model.nv))
    for t in range(v.shape[0]):
        mujoco.mj_differentiatePos(model.mj, v[t], 1.0 / fps, qpos[t], qpos[t + 1])
    for j in model.joints:
        if j.type == "free" and v.shape[0]:  # every frame's base turn at once (1e-15 of one)
            qa, da = j.qpos_adr, j.dof_adr
            R = quat_to_matrix(qpos[:-1, qa + 3 : qa + 7])
            v[:, da : da + 3] = np.einsum("tji,tj->ti", R, v[:, da : da + 3])
    return v


def _hinge_dofs(model: RobotModel) -> np.ndarray:
    return np.array([j.dof_adr for j in model.joints if j.type in ("hinge", "slide")], dtype=int)


class _NearPairs(PairBounds):
    """The pairs' minimum over a clip (:meth:`minimum`): the exact distance
    (``mj_geomDistance``) only of the pair-frames whose bound
    (:class:`~treeik.retarget.pair_bounds.PairBounds`) is below the minimum so far: the same
    minimum, bit for bit, from a few pair-frames instead of all (99 pairs x 1,201 frames cost
    a 10 s clip's metrics 66 ms)."""

    # Meshes by their spheres: on a G1's hop clip their capsules left every frame to measure
    # (a pair held 9.5 mm apart bounds below the 6.7 mm minimum either way) and cost more
    # than the capped measurements they spared (the minimum 59 -> 74 ms).
    mesh_capsules = False

    def minimum(self, robot: RobotModel, qpos: np.ndarray, poses: ClipPoses) -> float:
        """The smallest signed distance [m] of any pair at any frame of ``qpos`` ``(T, nq)``
        (``poses``: its :func:`~treeik.retarget.quality.clip_poses`): the pair-frame of the
        smallest sphere bound measured first, its distance an upper bound of the minimum; then
        the pair-frames bounded closer than that (the broad phase's boxes, or the capsules, or
        both): compiled, frame after frame, each pair's distance kept from frame to frame
        (:func:`~treeik.solvers._collision_kernels.clip_minimum`: a pair held apart a few
        millimetres above the minimum, measured once, is not measured again while it moves
        less; a G1's hop clip: 22,054 pair-frames bounded below its 6.8 mm, each measured
        before); else from Python, frame by frame in the order of their frames' lowest bound,
        each frame's in one call, until the next frame's lowest bound is no lower than the
        minimum so far."""
        x, R = poses.geom_xpos, poses.geom_xmat
        if not self.a.size or not x.shape[0]:
            return math.inf
        mj = robot.mj
        spheres = self.lower(x, R, -math.inf)  # the spheres only
        data = mujoco.MjData(mj)

        ab = np.stack([self.a, self.b], axis=1).astype(np.int64)  # (P, 2): no tuples a frame

        def exact(t: int, p: np.ndarray, within: float = DISTMAX) -> np.ndarray:
            data.qpos[:] = qpos[t]
            mujoco.mj_kinematics(mj, data)
            return pair_distances(robot, data, ab[p], within)

        t0, p0 = np.unravel_index(int(np.argmin(spheres)), spheres.shape)
        best = float(exact(int(t0), np.array([p0]))[0])
        t, p, bound = self.refined(x, R, self.lower(x, R, best), best)
        fns, at = collision_jit.kernels(None), collision_jit.geom_distance_c()
        if fns is not None and at is not None:
            return self._posed(fns[8], at, data, (x, R), (t, p, bound), best)
        # Frames in the order of their lowest bound (np.nonzero gives t sorted).
        starts = np.flatnonzero(np.r_[True, t[1:] != t[:-1]])
        lowest = np.minimum.reduceat(bound, starts) if t.size else bound
        ends = np.r_[starts[1:], t.size]
        for f in np.argsort(lowest, kind="stable").tolist():
            if lowest[f] >= best:
                break
            sl = slice(starts[f], ends[f])
            near = p[sl][bound[sl] < best]
            # Capped at the minimum so far: a farther pair reads it, the minimum is unchanged.
            best = min(best, float(exact(int(t[starts[f]]), near, best).min()))
        return best

    def _posed(
        self,
        kernel: Callable[..., float],
        at: int,
        data: mujoco.MjData,
        poses: tuple[np.ndarray, np.ndarray],
        todo: tuple[np.ndarray, np.ndarray, np.ndarray],
        best: float,
    ) -> float:
        """:meth:`minimum`'s compiled pass over the pair-frames ``todo`` (frames ascending,
        pairs, bounds) from the minimum so far ``best`` [m]."""
        x, R = poses
        T, ngeom, P = x.shape[0], x.shape[1], self.a.size
        kept = (np.full(P, -np.inf), np.zeros((P, 2, 3)), np.zeros((P, 2, 9)))
        coherent = np.ascontiguousarray(self.broad.one.kind == BOUNDED)
        caps = np.array([best, NEAR_CAP_M])
        t, p, bound = (np.ascontiguousarray(v) for v in todo)
        return float(kernel(at, data.model._address, data._address, data.geom_xpos,
                            data.geom_xmat, x.reshape(T * ngeom, 3), R.reshape(T * ngeom, 9),
                            ngeom, t.astype(np.int64), p.astype(np.int64), bound.astype(float),
                            self.a.astype(np.int64), self.b.astype(np.int64), coherent,
                            data.model.geom_rbound.copy(), caps, *kept))  # fmt: skip


@dataclass
class OpenStance:
    """The contacts in stance at the last frame of a clip's piece, carried into the next piece
    (a streamed clip's chunks, :mod:`treeik.retarget.stream`): two points a keypoint, O(feet).

    Attributes:
        start: ``(K, 2)`` where each open stance touched down (xy) [m]; NaN: none open.
        last: ``(K, 2)`` its point at the piece's last frame (xy) [m]; NaN: none open.
    """

    start: np.ndarray
    last: np.ndarray


def stance_slides(
    points: np.ndarray, contacts: np.ndarray, is_contact: np.ndarray,
    carried: OpenStance | None = None,
) -> tuple[np.ndarray, float, OpenStance]:  # fmt: skip
    """The horizontal slides of the contact points ``points`` ``(T, K, 3)`` in each detected
    stance (``contacts`` ``(T, K)``, contact keypoints ``is_contact``): each stance frame's
    distance from the frame before in the same contact [m], the farthest a point strays from
    where it touched down [m], and the stances open at the last frame.

    ``carried``: the stances open at the frame before ``points`` (the previous piece's return);
    a stance running on into the first frame slides from that frame and drifts from that
    touchdown, so pieces give the whole clip's slides and drift (the same subtractions)."""
    K, T = points.shape[1], points.shape[0]
    start, last = np.full((K, 2), np.nan), np.full((K, 2), np.nan)
    slides: list[np.ndarray] = []
    drift = 0.0
    for c in np.flatnonzero(is_contact):
        # Every stance of the keypoint at once: the steps between two stance frames, and each
        # stance frame's distance from its stance's first (the same subtractions per frame).
        on = np.asarray(contacts[:, c], dtype=bool)
        runs = runs_of(on)
        if not runs:
            continue
        xy = points[:, c, :2]
        step = np.linalg.norm(np.diff(xy, axis=0), axis=-1)[on[1:] & on[:-1]]
        first = np.maximum.accumulate(np.where(np.diff(on, prepend=False), np.arange(T), 0))
        away = np.linalg.norm(xy[on] - xy[first[on]], axis=-1)
        a0, down = runs[0][0], xy[runs[-1][0]]
        if a0 == 0 and carried is not None and not np.isnan(carried.start[c, 0]):
            held = np.concatenate([carried.last[c][None], xy[: runs[0][1]]])  # the first stance
            step = np.concatenate([np.linalg.norm(held[1] - held[0], axis=-1)[None], step])
            tie = np.linalg.norm(held - carried.start[c], axis=-1)
            away = np.concatenate([tie, away[runs[0][1] :]])
            if len(runs) == 1:
                down = carried.start[c]
        slides.append(step)
        drift = max(drift, float(away.max()))
        if runs[-1][1] == T:
            start[c], last[c] = down, xy[-1]
    return (np.concatenate(slides) if slides else np.zeros(0)), drift, OpenStance(start, last)


def slide_figures(slides: np.ndarray, drift: float) -> dict[str, float]:
    """``stance_slide_p95_m``, ``stance_slide_max_m`` and ``stance_drift_max_m`` of a clip's
    slides and drift (:func:`stance_slides`; a streamed clip's chunks' together) [m]."""
    return {
        "stance_slide_p95_m": float(np.percentile(slides, 95)) if slides.size else 0.0,
        "stance_slide_max_m": float(slides.max()) if slides.size else 0.0,
        "stance_drift_max_m": float(drift),
    }


def _f(x: float) -> float:
    return float(x) if math.isfinite(x) else math.nan


@dataclass
class MetricTargets:
    """What a clip's robot points are judged against, per keypoint.

    Attributes:
        frames: robot frame of each keypoint.
        names: source joint of each keypoint.
        targeted: ``(K,)`` whether a keypoint has a position target.
        targets: ``(T, K, 3)`` the targets the robot points aimed at (planted feet held) [m].
        scaled: ``(T, K, 3)`` the scaled source keypoints before planting [m].
        contacts: ``(T, K)`` detected contacts.
        is_contact: ``(K,)`` which keypoints are contact points.
        heights: ``(K,)`` the contact keypoints' planted heights [m].
        source: ``(T, K, 3)`` the source joints' world positions, whose limb directions the
            robot's are compared with (None: ``scaled``, which keeps them except on bones the
            robot cannot bend).
    """

    frames: list[str]
    names: list[str]
    targeted: np.ndarray
    targets: np.ndarray
    scaled: np.ndarray
    contacts: np.ndarray
    is_contact: np.ndarray
    heights: np.ndarray
    source: np.ndarray | None = None


def compute_metrics(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    aims: MetricTargets,
    speed_limits: np.ndarray,
    collision_pairs: CollisionPairs | None = None,
    limit_margin: float = 0.0,
) -> dict[str, Any]:
    """The metrics of the module docstring for ``qpos`` ``(T, nq)`` at ``fps`` [Hz] against
    ``aims``; ``speed_limits`` ``(nv,)`` per DoF; ``limit_margin`` the share of each joint
    range the solver kept clear at both ends; ``_points`` holds the robot points
    ``(T, K, 3)``."""
    frames, names, targeted = aims.frames, aims.names, aims.targeted
    targets, scaled, contacts = aims.targets, aims.scaled, aims.contacts
    is_contact, heights, source = aims.is_contact, aims.heights, aims.source
    T, K = targets.shape[:2]
    poses = clip_kinematics(robot, qpos)  # one kinematics pass, shared with compute_quality
    where = {"site": poses.site_xpos, "body": poses.body_xpos, "geom": poses.geom_xpos}
    points = np.empty((T, K, 3))
    for i, f in enumerate(robot.frame(f) for f in frames):
        points[:, i] = where[f.kind][:, f.id]
    min_dist = math.inf
    apart: list[tuple[int, int]] = []
    if collision_pairs is not None:
        min_dist = _NearPairs.of(robot.mj, collision_pairs.pairs).minimum(robot, qpos, poses)
        if min_dist >= 0.0:  # measured: none of these pairs touches at any frame
            apart = [(min(a, b), max(a, b)) for a, b in collision_pairs.pairs]
    poses = clip_poses(robot, qpos, kinematics=poses, apart=apart)
    err = np.linalg.norm(points - targets, axis=-1)[:, targeted]
    err_scaled = np.linalg.norm(points - scaled, axis=-1)[:, targeted]
    aimed = [n for n, on in zip(names, targeted, strict=False) if on]
    out: dict[str, Any] = {
        "keypoint_rms_m": float(np.sqrt(np.mean(err**2))),
        "keypoint_max_m": float(err.max()),
        "keypoint_rms_scaled_m": float(np.sqrt(np.mean(err_scaled**2))),
        "keypoint_rms_each_m": {
            n: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, n in enumerate(aimed)
        },
    }

    slides, drift, _ = stance_slides(points, contacts, is_contact)
    height_dev = 0.0
    stance_frames = phases = 0
    for c in np.flatnonzero(is_contact):  # every stance frame of the keypoint at once
        on = np.asarray(contacts[:, c], dtype=bool)
        if on.any():
            stance_frames += int(on.sum())
            phases += len(runs_of(on))
            height_dev = max(height_dev, float(np.abs(points[on, c, 2] - heights[c]).max()))
    pen = 0.0
    if is_contact.any():
        ci = np.flatnonzero(is_contact)
        pen = max(0.0, float((heights[ci][None] - points[:, ci, 2]).max()))
    out.update(
        stance_frames=int(stance_frames),
        contact_phases=int(phases),
        **slide_figures(slides, drift),
        stance_height_max_m=height_dev,
        penetration_max_m=pen,
    )

    lo, hi = robot.lower_upper()
    over = np.maximum(qpos - hi[None], lo[None] - qpos)
    out["limit_violations"] = int((over > LIMIT_TOL).sum())
    out["limit_excess_max"] = float(max(0.0, over.max()))

    v = joint_speeds(robot, qpos, fps)
    hinge = _hinge_dofs(robot)
    if v.shape[0]:
        ratio = np.abs(v) / speed_limits[None]
        out["speed_ratio_max"] = float(ratio.max())
        out["speed_violations"] = int((ratio > 1.0 + SPEED_TOL).sum())
        out["joint_speed_max"] = float(np.abs(v[:, hinge]).max()) if hinge.size else 0.0
        out["first_frames_speed_max"] = float(np.abs(v[:5, hinge]).max()) if hinge.size else 0.0
    else:
        out.update(speed_ratio_max=0.0, speed_violations=0, joint_speed_max=0.0,
                   first_frames_speed_max=0.0)  # fmt: skip
    if v.shape[0] >= 3 and hinge.size:
        jerk = np.diff(v[:, hinge], n=2, axis=0) * fps * fps
        out["jerk_rms"] = float(np.sqrt(np.mean(jerk**2)))
        out["jerk_max"] = float(np.abs(jerk).max())
    else:
        out["jerk_rms"] = out["jerk_max"] = 0.0
    if collision_pairs is not None:
        out["collision_pairs"] = len(collision_pairs.pairs)
        out["collision_min_distance_m"] = _f(min_dist)
    out.update(
        compute_quality(
            robot, qpos, fps, frames=frames, names=names, is_contact=is_contact,
            contacts=contacts, points=points, source=scaled if source is None else source,
            poses=poses, limit_margin=limit_margin,
        )
    )  # fmt: skip
    out["_points"] = points
    return out
