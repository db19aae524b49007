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
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel, wxyz_to_rotation
from treeik.retarget.quality import compute_quality
from treeik.solvers.collision import CollisionPairs, pair_distances

__all__ = ["MetricTargets", "compute_metrics", "joint_speeds"]

LIMIT_TOL = 1e-9  # [rad] or [m]
SPEED_TOL = 1e-3  # relative


def joint_speeds(model: RobotModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """``(T-1, nv)`` tangent velocity between consecutive frames [rad]/[s], [m]/[s].

    A free joint's linear part is given in its base frame at the earlier frame, as the QP's
    floating-base limit bounds it (MuJoCo's tangent has it in the world frame, where a turned
    base at its limit reads up to √3 times over).
    """
    v = np.zeros((max(0, qpos.shape[0] - 1), model.nv))
    free = [(j.qpos_adr, j.dof_adr) for j in model.joints if j.type == "free"]
    for t in range(v.shape[0]):
        mujoco.mj_differentiatePos(model.mj, v[t], 1.0 / fps, qpos[t], qpos[t + 1])
        for qa, da in free:
            v[t, da : da + 3] = wxyz_to_rotation(qpos[t, qa + 3 : qa + 7]).T @ v[t, da : da + 3]
    return v


def _hinge_dofs(model: RobotModel) -> np.ndarray:
    return np.array([j.dof_adr for j in model.joints if j.type in ("hinge", "slide")], dtype=int)


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=False))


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
) -> dict[str, Any]:
    """The metrics of the module docstring for ``qpos`` ``(T, nq)`` at ``fps`` [Hz] against
    ``aims``; ``speed_limits`` ``(nv,)`` per DoF; ``_points`` holds the robot points
    ``(T, K, 3)``."""
    frames, names, targeted = aims.frames, aims.names, aims.targeted
    targets, scaled, contacts = aims.targets, aims.scaled, aims.contacts
    is_contact, heights, source = aims.is_contact, aims.heights, aims.source
    mj = robot.mj
    data = mujoco.MjData(mj)
    T, K = targets.shape[:2]
    fr = [robot.frame(f) for f in frames]
    points = np.empty((T, K, 3))
    min_dist = math.inf
    # The keypoints by kind (one array copy per kind and frame, not one lookup per keypoint).
    xpos = {"site": "site_xpos", "body": "xpos", "geom": "geom_xpos"}
    groups = [
        (np.array([i for i, f in enumerate(fr) if f.kind == kind]),
         np.array([f.id for f in fr if f.kind == kind]), attr)
        for kind, attr in xpos.items() if any(f.kind == kind for f in fr)
    ]  # fmt: skip
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(mj, data)
        for cols, ids, attr in groups:
            points[t, cols] = getattr(data, attr)[ids]
        if collision_pairs is not None:
            min_dist = min(
                min_dist, float(pair_distances(robot, data, collision_pairs.pairs).min())
            )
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

    slides: list[float] = []
    drift = height_dev = 0.0
    stance_frames = 0
    for c in np.flatnonzero(is_contact):
        for a, b in _runs(contacts[:, c]):
            xy = points[a:b, c, :2]
            stance_frames += b - a
            if b - a > 1:
                slides.extend(np.linalg.norm(np.diff(xy, axis=0), axis=-1).tolist())
            drift = max(drift, float(np.linalg.norm(xy - xy[0], axis=-1).max()))
            height_dev = max(height_dev, float(np.abs(points[a:b, c, 2] - heights[c]).max()))
    pen = 0.0
    if is_contact.any():
        ci = np.flatnonzero(is_contact)
        pen = max(0.0, float((heights[ci][None] - points[:, ci, 2]).max()))
    out.update(
        stance_frames=int(stance_frames),
        contact_phases=int(sum(len(_runs(contacts[:, c])) for c in np.flatnonzero(is_contact))),
        stance_slide_p95_m=float(np.percentile(slides, 95)) if slides else 0.0,
        stance_slide_max_m=float(max(slides)) if slides else 0.0,
        stance_drift_max_m=drift,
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
        )
    )  # fmt: skip
    out["_points"] = points
    return out
