"""A retargeted clip judged on the robot's own geometry, per frame, as shares of frames.

The field's yardsticks (PHUMA's per-frame shares, OmniRetarget's penetration and skating), from
MuJoCo's kinematics of the returned ``qpos`` and the shapes of the robot's geoms, not from the
keypoints: a foot point can sit on the floor while a corner of the foot's box is 3 cm below it.

**Which geoms.** The robot's collision geoms (``contype`` or ``conaffinity`` nonzero): what a
simulator tracking the motion touches the floor and itself with. A robot without any is judged
on all its geoms. Geoms on the world body and planes (the floor) are never the robot's. The
floor is z = 0 (retargeting puts the clip on it).

**Lowest point of a geom**, exact for every shape: spheres, capsules, cylinders and ellipsoids
analytically, a box's lowest corner, a mesh's lowest vertex (of its convex hull, which holds
the lowest vertex) transformed to the world; other shapes (height fields) their bounding box.

The figures (thresholds in the constants below), each a share or count of per-frame flags
(:func:`frame_faults`, :attr:`ClipPoses.self_frames`, :func:`chatter_flags`), the ones the
chatter repair counts on its windows too:

* ``nonpenetration_share``: frames whose lowest point over the judged geoms is ≥ −1 cm;
  ``lowest_geom_min_m`` the lowest such point over the clip. The same over every geom of the
  robot, visual ones too (what a viewer shows): ``nonpenetration_all_geoms_share`` and
  ``lowest_all_geoms_min_m``.
* ``nonfloating_share``: of the ``foot_down_frames`` (frames where the source has some foot
  down: the clip's detected contacts, any contact keypoint of that foot), those where every
  foot that is down has its lowest point ≤ 1 cm above the floor. A foot is the contact
  keypoints on one body or on a body and its descendants (an ankle point and a toe point),
  judged on the geoms of that body's subtree.
* ``nonskating_share``: of the ``foot_near_floor_frames`` (foot-frames whose lowest point is
  ≤ 2 cm above the floor), those where that point moves < 10 cm/s horizontally. The point is a
  material point: the foot's lowest point at this frame, carried rigidly by its geom from the
  previous frame (the next one at the first), so a foot rolling over its sole's edge is not
  skating while the lowest corner jumps from heel to toe.
* ``feasibility_share``: frames where every limited hinge is within 98 % of its range (not in
  the outer 1 % at either end); ``limit_near_share_each`` per hinge, the share of frames in
  those outer bands.
* ``pinned_share`` / ``forced_share`` and their ``_frames`` and ``_each``: frames where some
  limited hinge is on the solver's bound (the range narrowed by ``limit_margin``), and those
  where the source's limbs did not ask for that stop (:mod:`treeik.retarget.pinned`).
* self-penetration: ``self_penetration_frames`` / ``_share``: frames where some pair of
  non-adjacent judged geoms is deeper than 5 mm in each other (MuJoCo's collision,
  ``mj_collision``, without margins). Non-adjacent: the pairs the collision limit keeps apart,
  by its one rule (:func:`~treeik.solvers.collision_pairs.pair_exclusion`): not declared unable
  to collide by the file (contype/conaffinity, ``<exclude>``), not on one body or weld, not
  parent and child bodies, and not within 1 mm of each other at the rest pose (overlapping by
  design); ``self_penetration_excluded`` lists the pairs left out with their reason,
  ``self_penetration_pairs`` the frames each penetrating pair counts, ``self_penetration_max_m``
  the deepest.
* ``chatter_share``: frames inside a reversal: some hinge moving faster than 5 rad/s one way
  and faster than 5 rad/s the other way within 3 frames (frame steps s and s + k, k ≤ 3: frames
  s + 1 .. s + k); ``chatter_each`` counts the frames per hinge.
* limb directions (thigh, shin, upper arm, forearm of both sides): the angle between the
  robot's segment (robot points of the two keypoints, :data:`LIMBS`) and the source's (the same
  joints' world positions), ``limb_angle_mean_deg`` / ``limb_angle_p95_deg`` over every limb and
  frame, and ``limb_angle_mean_each_deg`` / ``limb_angle_p95_each_deg`` per limb.
"""

from __future__ import annotations

import math
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.retarget.floor import (
    FloorHeights,
    floor_heights,
    foot_columns,
    foot_groups,
    judged_geoms,
    lowest_points,
)
from treeik.retarget.pinned import hinges as _hinges
from treeik.retarget.pinned import pinned_figures
from treeik.retarget.self_penetration import self_pairs, self_penetrations
from treeik.solvers.collision_pairs import robot_geoms

__all__ = [
    "LIMBS",
    "ClipPoses",
    "FrameFaults",
    "chatter_flags",
    "clip_kinematics",
    "clip_poses",
    "compute_quality",
    "foot_faults",
    "frame_faults",
    "limb_angle_figures",
    "limb_angles",
    "limit_band_flags",
]

#: [m]: non-penetration holds while the lowest point is at least this high.
PENETRATION_M = -0.01
#: [m]: non-floating holds while a down foot's lowest point is at most this high.
FLOATING_M = 0.01
#: [m], [m]/[s]: a foot this close to the floor must move slower than SKATING_SPEED.
SKATING_HEIGHT_M = 0.02
SKATING_SPEED = 0.10
#: Share of a hinge's range at each end counted as at its limit (PHUMA: within 98 %).
LIMIT_BAND = 0.01
#: [m]: a pair of geoms deeper than this in each other is a self-penetration.
SELF_DEPTH_M = 0.005
#: [rad]/[s] and frames: a reversal faster than CHATTER_SPEED both ways within CHATTER_FRAMES.
CHATTER_SPEED = 5.0
CHATTER_FRAMES = 3
#: Limb name → (source joint at its start, source joint at its end), both dialects' names.
LIMBS: dict[str, tuple[str, str]] = {
    f"{side}_{limb}": (f"{Side}{a}", f"{Side}{b}")
    for side, Side in (("left", "Left"), ("right", "Right"))
    for limb, a, b in (
        ("thigh", "UpLeg", "Leg"),
        ("shin", "Leg", "Foot"),
        ("upper_arm", "Arm", "ForeArm"),
        ("forearm", "ForeArm", "Hand"),
    )
}


@dataclass(frozen=True)
class ClipPoses:
    """One pass of MuJoCo's kinematics over a clip (:func:`clip_poses`): every geom's, site's
    and body's world pose ``(T, n, 3)`` [m] (``geom_xmat`` ``(T, ngeom, 9)``), the judged geoms,
    and the self-penetrations met: frames ``(T,)`` (None: not looked for yet,
    :func:`clip_kinematics`), frames per pair, deepest [m], pairs left out.
    """

    geom_xpos: np.ndarray
    geom_xmat: np.ndarray
    site_xpos: np.ndarray
    body_xpos: np.ndarray
    geoms: np.ndarray
    geom_set: str
    self_frames: np.ndarray | None
    pair_frames: dict[str, int]
    deepest: float
    excluded: list[tuple[str, str, str]]
    joint_xanchor: np.ndarray | None = None  # (T, njnt, 3) [m]: for the pinned figures
    joint_xaxis: np.ndarray | None = None  # (T, njnt, 3)


def clip_kinematics(robot: RobotModel, qpos: np.ndarray) -> ClipPoses:
    """:class:`ClipPoses` of ``qpos`` ``(T, nq)`` without the self-penetrations (``self_frames``
    None): one ``mj_kinematics`` a frame for every figure, the metrics' points and pairs too."""
    mj = robot.mj
    T = qpos.shape[0]
    geoms, geom_set = judged_geoms(mj)
    data = mujoco.MjData(mj)
    # Whole arrays copied per frame, the ones wanted picked after the loop: the loop is the
    # figures' cost (27 ms of CPU for 1,201 frames, 15 ms of it Python per frame).
    all_xpos, site_xpos = np.empty((T, mj.ngeom, 3)), np.empty((T, mj.nsite, 3))
    all_xmat, body_xpos = np.empty((T, mj.ngeom, 9)), np.empty((T, mj.nbody, 3))
    anchor, axis = np.empty((2, T, mj.njnt, 3))
    q_data, x_data, m_data = data.qpos, data.geom_xpos, data.geom_xmat  # views, fetched once
    s_data, b_data, a_data, k_data = data.site_xpos, data.xpos, data.xanchor, data.xaxis
    kinematics = mujoco.mj_kinematics
    for t in range(T):
        q_data[:] = qpos[t]
        kinematics(mj, data)
        all_xpos[t], all_xmat[t], site_xpos[t], body_xpos[t] = x_data, m_data, s_data, b_data
        anchor[t], axis[t] = a_data, k_data
    return ClipPoses(all_xpos, all_xmat, site_xpos, body_xpos, geoms, geom_set, None, {}, 0.0, [],
                     anchor, axis)  # fmt: skip


def clip_poses(
    robot: RobotModel,
    qpos: np.ndarray,
    q_rest: np.ndarray | None = None,
    *,
    kinematics: ClipPoses | None = None,
    apart: Collection[tuple[int, int]] = (),
) -> ClipPoses:
    """:class:`ClipPoses` of ``qpos`` ``(T, nq)``, ``q_rest`` as in :func:`compute_quality`, from
    its :func:`clip_kinematics` (made if not given). ``apart``: geom pairs ``(a, b)``, ``a < b``,
    known to be at least 0 m apart at every frame (their exact distances measured), which
    the collision pass then need not look at
    (:func:`~treeik.retarget.self_penetration.self_penetrations`)."""
    p = clip_kinematics(robot, qpos) if kinematics is None else kinematics
    lo, hi = robot.lower_upper()
    rest = np.clip(robot.home_q() if q_rest is None else q_rest, lo, hi)
    allowed, excluded = self_pairs(robot.mj, p.geoms, rest)
    poses = (p.geom_xpos, p.geom_xmat)
    found = self_penetrations(robot.mj, qpos, p.geoms, allowed, poses, SELF_DEPTH_M, apart)
    return replace(p, self_frames=found[0], pair_frames=found[1], deepest=found[2],
                   excluded=excluded)  # fmt: skip


def compute_quality(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    *,
    frames: Sequence[str],
    names: Sequence[str],
    is_contact: np.ndarray,
    contacts: np.ndarray,
    points: np.ndarray,
    source: np.ndarray,
    q_rest: np.ndarray | None = None,
    poses: ClipPoses | None = None,
    limit_margin: float = 0.0,
) -> dict[str, Any]:
    """The figures of the module docstring.

    Args:
        robot: the robot (its MuJoCo model).
        qpos: ``(T, nq)`` the retargeted configurations.
        fps: frames per second.
        frames: ``(K,)`` robot frame of each keypoint; ``names``: its source joint.
        is_contact: ``(K,)`` contact (foot) keypoints.
        contacts: ``(T, K)`` the clip's detected contacts (the source's feet down).
        points: ``(T, K, 3)`` the robot points of the keypoints [m].
        source: ``(T, K, 3)`` the source joints' world positions [m] (any offset and scale:
            only directions are read).
        q_rest: the rest pose where touching pairs are found (default: the robot's home pose,
            where the collision limit chooses its pairs).
        poses: the clip's :func:`clip_poses` with that ``q_rest``, if already made.
        limit_margin: share of each hinge's range the solver kept clear at both ends (the
            pinned figures' bounds).
    """
    t0 = time.perf_counter()
    mj = robot.mj
    T = qpos.shape[0]
    p = poses if poses is not None else clip_poses(robot, qpos, q_rest)
    if p.self_frames is None:
        p = clip_poses(robot, qpos, q_rest, kinematics=p)
    geoms, self_frames = p.geoms, p.self_frames
    every = robot_geoms(mj)  # the judged geoms and the visual ones
    col = np.searchsorted(every, geoms)
    xpos, xmat = p.geom_xpos[:, every], p.geom_xmat[:, every].reshape(T, every.size, 3, 3)
    feet = foot_columns(mj, geoms, foot_groups(robot, frames, is_contact))
    groups = [np.arange(every.size), col, *[col[f] for f in feet]]
    low = lowest_points(mj, every, xpos, xmat, groups)
    lowest_all = low[..., 2].min(axis=1)
    fh = floor_heights(robot, qpos, fps, frames, is_contact, poses=(xpos[:, col], xmat[:, col]),
                       low=low[:, col])  # fmt: skip
    faults = frame_faults(robot, qpos, fh, contacts)
    out: dict[str, Any] = {
        "geometry_geoms": int(geoms.size),
        "geometry_geom_set": p.geom_set,
        "nonpenetration_share": _share(~faults.penetrating),
        "lowest_geom_min_m": float(fh.lowest.min()) if T else math.nan,
        "nonpenetration_all_geoms_share": _share(lowest_all >= PENETRATION_M),
        "lowest_all_geoms_min_m": float(lowest_all.min()) if T else math.nan,
    }
    any_down = faults.down.any(axis=1)
    out["foot_down_frames"] = int(any_down.sum())
    out["nonfloating_share"] = _share(~faults.floating.any(axis=1)[any_down])
    out["foot_near_floor_frames"] = int(faults.near.sum())
    out["nonskating_share"] = _share(~faults.skating[faults.near])
    out.update(_feasibility(robot, faults.limit_band))
    limbs = list(_limb_keypoints(names).values())
    joints = None if p.joint_xanchor is None else (p.joint_xanchor, p.joint_xaxis)
    out.update(pinned_figures(robot, qpos, limit_margin, frames, limbs, points, source, q_rest,
                              joints))  # fmt: skip
    out.update(
        self_penetration_frames=int(self_frames.sum()),
        self_penetration_share=_share(self_frames),
        self_penetration_max_m=p.deepest,
        self_penetration_pairs=dict(sorted(p.pair_frames.items(), key=lambda kv: -kv[1])),
        self_penetration_excluded=[list(e) for e in p.excluded],
    )
    out.update(_chatter(robot, qpos, fps))
    out.update(_limb_angles(names, points, source))
    out["quality_s"] = time.perf_counter() - t0
    return out


def _share(flags: np.ndarray) -> float:
    """Share of True in ``flags`` (NaN when there is nothing to count: ``null`` in JSON)."""
    return float(np.mean(flags)) if flags.size else math.nan


@dataclass(frozen=True)
class FrameFaults:
    """Per frame, the faults the floor and limit figures count (module docstring): ``T``
    frames, ``F`` feet (in :class:`~treeik.retarget.floor.FloorHeights`' order), ``L`` limited
    hinges (:func:`limit_band_flags`). The figures are shares of these flags and the chatter
    repair counts them on its windows (:mod:`treeik.retarget.chatter_repair`): one definition.
    The other per-frame flags are :class:`ClipPoses`' ``self_frames`` (self-penetration) and
    :func:`chatter_flags`.

    Attributes:
        penetrating: ``(T,)`` the judged geoms' lowest point below :data:`PENETRATION_M`.
        down: ``(T, F)`` the source has the foot down (a contact keypoint of the foot).
        floating: ``(T, F)`` down, and its lowest point above :data:`FLOATING_M` (a foot
            without geoms: never).
        near: ``(T, F)`` its lowest point at most :data:`SKATING_HEIGHT_M` above the floor.
        skating: ``(T, F)`` near, and that point moving :data:`SKATING_SPEED` or faster.
        limit_band: ``(T, L)`` the hinge in the outer :data:`LIMIT_BAND` of its range.
    """

    penetrating: np.ndarray
    down: np.ndarray
    floating: np.ndarray
    near: np.ndarray
    skating: np.ndarray
    limit_band: np.ndarray


def frame_faults(
    robot: RobotModel,
    qpos: np.ndarray,
    fh: FloorHeights,
    contacts: np.ndarray,
    limit_band: np.ndarray | None = None,
) -> FrameFaults:
    """The :class:`FrameFaults` of ``qpos`` ``(T, nq)`` from its
    :func:`~treeik.retarget.floor.floor_heights` ``fh`` and the clip's detected contacts
    ``(T, K)`` of those frames; ``limit_band``: its :func:`limit_band_flags`, if already made."""
    down, floating, near, skating = foot_faults(fh, contacts)
    return FrameFaults(
        penetrating=fh.lowest < PENETRATION_M,
        down=down,
        floating=floating,
        near=near,
        skating=skating,
        limit_band=limit_band_flags(robot, qpos) if limit_band is None else limit_band,
    )


def foot_faults(
    fh: FloorHeights, contacts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:class:`FrameFaults`' foot flags ``down``, ``floating``, ``near``, ``skating``, each
    ``(T, F)``, from the floor heights alone (the sole passes' settle check reads them too,
    :func:`treeik.retarget.feet.settle_counts`)."""
    down = np.zeros((fh.foot_lowest.shape[0], len(fh.feet)), dtype=bool)
    for f, kp in enumerate(fh.foot_keypoints):
        down[:, f] = contacts[:, kp].any(axis=1)
    height = fh.foot_lowest[..., 2]  # a foot without geoms: NaN, never floating nor near
    near = height <= SKATING_HEIGHT_M
    return down, down & (height > FLOATING_M), near, near & (fh.foot_speed >= SKATING_SPEED)


def limit_band_flags(robot: RobotModel, qpos: np.ndarray) -> np.ndarray:
    """``(T, L)``: each limited hinge (in joint order) of ``qpos`` ``(T, nq)`` in the outer
    :data:`LIMIT_BAND` of its range at either end."""
    mj = robot.mj
    j = np.flatnonzero((mj.jnt_type == mujoco.mjtJoint.mjJNT_HINGE) & (mj.jnt_limited != 0))
    lo, hi = mj.jnt_range[j].T
    band = LIMIT_BAND * (hi - lo)
    q = qpos[:, mj.jnt_qposadr[j]]
    return (q < lo + band) | (q > hi - band)


def _feasibility(robot: RobotModel, band: np.ndarray) -> dict[str, Any]:
    """The feasibility figures of :func:`limit_band_flags`' ``band``."""
    mj = robot.mj
    names = [name for name, _, j in _hinges(robot) if mj.jnt_limited[j]]
    each = {name: _share(band[:, i]) for i, name in enumerate(names)}
    return {"feasibility_share": _share(~band.any(axis=1)), "limit_near_share_each": each}


def _chatter(robot: RobotModel, qpos: np.ndarray, fps: float) -> dict[str, Any]:
    hinges = _hinges(robot)
    T = qpos.shape[0]
    if T < 3 or not hinges:
        return {"chatter_share": 0.0 if T else math.nan, "chatter_frames": 0, "chatter_each": {}}
    per_joint = chatter_flags(qpos[:, [h[1] for h in hinges]], fps)
    flagged, counts = per_joint.any(axis=1), per_joint.sum(axis=0)
    return {
        "chatter_share": _share(flagged),
        "chatter_frames": int(flagged.sum()),
        "chatter_each": {h[0]: int(c) for h, c in zip(hinges, counts, strict=True) if c},
    }


def chatter_flags(angles: np.ndarray, fps: float) -> np.ndarray:
    """``(T, H)``: each hinge's frames in a reversal (chatter) of ``angles`` [rad] at ``fps``."""
    v = np.diff(angles, axis=0) * fps  # (T-1, H) [rad]/[s]
    fast = np.abs(v) > CHATTER_SPEED
    per_joint = np.zeros(angles.shape, dtype=bool)
    for k in range(1, CHATTER_FRAMES + 1):
        if k >= v.shape[0]:
            break
        rev = fast[:-k] & fast[k:] & (np.sign(v[:-k]) != np.sign(v[k:]))  # (T-1-k, H)
        for d in range(1, k + 1):  # steps s and s + k: frames s + 1 .. s + k
            per_joint[d : d + rev.shape[0]] |= rev
    return per_joint


def _limb_keypoints(names: Sequence[str]) -> dict[str, tuple[int, int]]:
    """Limb → the indices of its start and end keypoints, the limbs the keypoints have."""
    where: dict[str, int] = {}
    for i, n in enumerate(names):
        where.setdefault(n, i)
    return {
        limb: (where[a], where[b]) for limb, (a, b) in LIMBS.items() if a in where and b in where
    }


def _limb_angles(names: Sequence[str], points: np.ndarray, source: np.ndarray) -> dict[str, Any]:
    return limb_angle_figures(limb_angles(names, points, source))


def limb_angles(
    names: Sequence[str], points: np.ndarray, source: np.ndarray
) -> dict[str, np.ndarray]:
    """Limb → its angles [deg] against the source's, at the frames where both have a length
    (apart from :func:`limb_angle_figures` so a streamed clip's chunks combine exactly)."""
    out: dict[str, np.ndarray] = {}
    for limb, (i, j) in _limb_keypoints(names).items():
        u = points[:, j] - points[:, i]
        s = source[:, j] - source[:, i]
        nu, ns = np.linalg.norm(u, axis=-1), np.linalg.norm(s, axis=-1)
        ok = (nu > 1e-9) & (ns > 1e-9)
        cos = np.einsum("ti,ti->t", u[ok], s[ok]) / (nu[ok] * ns[ok])
        out[limb] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def limb_angle_figures(angles: dict[str, np.ndarray]) -> dict[str, Any]:
    """The limb figures (module docstring) of :func:`limb_angles`' angles."""
    mean_each: dict[str, float] = {}
    p95_each: dict[str, float] = {}
    every = []
    for limb, ang in angles.items():
        if ang.size:
            mean_each[limb] = float(ang.mean())
            p95_each[limb] = float(np.percentile(ang, 95))
            every.append(ang)
    pooled = np.concatenate(every) if every else np.zeros(0)
    return {
        "limb_angle_mean_deg": float(pooled.mean()) if pooled.size else math.nan,
        "limb_angle_p95_deg": float(np.percentile(pooled, 95)) if pooled.size else math.nan,
        "limb_angle_mean_each_deg": mean_each,
        "limb_angle_p95_each_deg": p95_each,
    }
