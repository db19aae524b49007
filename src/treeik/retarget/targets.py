"""A clip's targets for the retargeting QP, built from the scaled and planted keypoints: the
rest pose they are measured against, the knee above a planted foot, level planted feet, and the
pose track of every frame (:class:`TargetStream`). Shared by :func:`~treeik.retarget.retarget`
and the streamed retarget's chunks (:mod:`treeik.retarget.stream`), which build the same
targets on a part of the clip."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from treeik.model import RobotModel, rotation_to_wxyz, wxyz_to_rotation
from treeik.retarget.align import AnkleChain, leg_reach, point_frames, steady_bend
from treeik.retarget.ankle_fit import ANKLE_CLEAR_SHARE, ANKLE_EASE_SHARE, reach_turn, rolls
from treeik.retarget.contacts import ramp
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.quality import LIMBS
from treeik.rotations import (
    axis_angle_to_matrix,
    matrix_to_quat_each,
    quat_to_matrix,
    slerp,
)
from treeik.solvers.base import Target, pose_track, validate_target
from treeik.solvers.qp import QPSolver
from treeik.solvers.terms.directions import DirectionsTerm

__all__ = [
    "TargetStream",
    "bend_knee",
    "dof_speed_limits",
    "eased_factors",
    "heading_only",
    "leg_lengths",
    "level_planted",
    "limb_direction_term",
    "planted_in_reach",
    "reachable_feet",
    "rest_q",
    "size_cost_factors",
    "swinging_feet",
]


#: Share of a foot's orientation cost while it swings (:func:`swinging_feet`).
SWING_ORIENTATION_SHARE = 0.4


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


def size_cost_factors(
    parents: np.ndarray, is_contact: np.ndarray, root_scale: float, exponents: tuple[float, float]
) -> np.ndarray:
    """``(K,)`` factors on the keypoints' position costs of a robot smaller than the actor:
    ``(1 / root_scale) ** e``, ``e = exponents[0]`` on the arms' points, ``exponents[1]`` on the
    legs' (1 elsewhere, and everywhere on a robot at least the actor's size).

    The QP weighs its damping (joint space) against position errors in metres: a small robot's
    errors are small for the same joint error, so it lags its targets; the factors give back part
    of the actor's scale. Legs are a contact keypoint and its mapped ancestors (the root apart);
    arms are the other chains of two or more points below the trunk (a branching keypoint: a
    chest; a lone leaf on it, a head, is neither).
    """
    K = parents.size
    leg = np.asarray(is_contact, bool).copy()
    for i in reversed(range(K)):  # keypoints come parents first
        if leg[i] and parents[i] >= 0:
            leg[parents[i]] = True
    leg &= parents >= 0
    kids = np.bincount(parents[parents >= 0], minlength=K)
    trunk = (parents < 0) | (kids >= 2)
    for i in reversed(range(K)):  # a branching point makes its ancestors trunk too
        if trunk[i] and parents[i] >= 0 and not leg[parents[i]]:
            trunk[parents[i]] = True
    free = ~leg & ~trunk
    child_free = np.zeros(K, dtype=bool)
    has = parents >= 0
    np.logical_or.at(child_free, parents[has], free[has])
    parent_free = np.where(has, free[np.maximum(parents, 0)], False)
    arm = free & (child_free | parent_free)
    out = np.ones(K)
    if root_scale < 1.0:
        out[arm] = root_scale ** -exponents[0]
        out[leg] = root_scale ** -exponents[1]
    return out


def eased_factors(factors: np.ndarray, start: int, n: int, blend: int) -> np.ndarray:
    """``(n, K)``: ``factors`` ``(K,)`` at frames ``start .. start + n - 1`` of a clip, 1 at its
    first frame and reached over ``blend`` frames: the first frame is settled with the costs it
    came to rest with before (a Unitree G1's hand pressed on its hip by the collision limit did
    not with its arms' costs 1.08 times as large: 750 first-frame ticks, not 130)."""
    t = np.arange(start, start + n, dtype=float)[:, None]
    return 1.0 + (factors - 1.0) * np.minimum(1.0, t / max(1, blend))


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
    ankles: tuple[AnkleChain, ...] = (),
) -> None:
    """Planted feet aim level, turned to the heading of their own points, within what the
    ankles can reach (``ankles``: :func:`reachable_feet`).

    A foot frame with two or more contact keypoints (heel and toe) is planted while all of them
    are in contact; its keypoints that carry an orientation cost then aim at the robot's rest
    orientation turned about z by the heading of the line through its points (targets against
    rest): from positions only, so no source rotation convention enters. The orientation cost
    fades in and out over ``blend`` frames around each planted phase.

    A ``heading`` keypoint's target first keeps only its turn about the vertical
    (:func:`heading_only`).
    """
    for i, k in enumerate(m.keypoints):
        if k.heading and wants[i]:
            rotations[:, i] = heading_only(rotations[:, i], rest_rotations[i])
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
    swinging_feet(ankles, positions, rest_rotations, rotations, oriented, wants, flags, blend)
    reachable_feet(ankles, positions, rotations, oriented)


def heading_only(rotations: np.ndarray, rest_rotation: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)``: ``rest_rotation`` turned about z by the twist about z of each target's
    turn from rest (``rotations @ rest_rotation.T``), so the target's pitch and roll are the
    rest pose's: a trunk without a pitch joint is not pulled between the source's hips and
    upper spine, while its heading still follows the source's hips."""
    D = rotations @ rest_rotation.T
    # The twist about z of a rotation with quaternion (w, x, y, z) is 2·atan2(z, w):
    # atan2(R10 - R01, R00 + R11) = atan2(4wz, 2(w² - z²)).
    yaw = np.arctan2(D[:, 1, 0] - D[:, 0, 1], D[:, 0, 0] + D[:, 1, 1])
    return axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), yaw) @ rest_rotation


def reachable_feet(
    ankles: tuple[AnkleChain, ...],
    positions: np.ndarray,
    rotations: np.ndarray,
    oriented: np.ndarray,
) -> None:
    """Turn each foot's targets into what its ankle can reach given the leg's targets.

    The shin's direction (ankle → knee target) seen from the foot's target frame fixes the
    ankle's angles (a least-squares fit of the chain's hinges). Where a roll (a hinge about the
    foot's long axis) passes its range less :data:`ANKLE_CLEAR_SHARE` (eased, C¹), the foot's
    orientation target is turned by the difference. A level foot under a shin leaned past a
    G1's ±15° ankle roll (the CMU actor's lean, hips wider than the source's) held the ankle
    on its stop; the robot's stops are not positions to track.
    """
    for c in ankles:
        u = positions[:, c.knee] - positions[:, c.ankle]
        u /= np.maximum(np.linalg.norm(u, axis=-1), 1e-12)[:, None]
        t = np.flatnonzero(oriented[:, c.ankle] > 0)
        if not t.size:
            continue
        W = reach_turn(c, rotations[t, c.ankle], u[t], _swing_share(oriented[t, c.ankle]))
        for i in c.foot:
            on = oriented[t, i] > 0
            rotations[t[on], i] = W[on] @ rotations[t[on], i]


def swinging_feet(
    ankles: tuple[AnkleChain, ...],
    positions: np.ndarray,
    rest_rotations: np.ndarray,
    rotations: np.ndarray,
    oriented: np.ndarray,
    wants: np.ndarray,
    flags: np.ndarray | None = None,
    blend: int = 1,
) -> None:
    """Feet off the floor aim along their toe targets with the ankle's roll at rest: the foot
    frame turned as the triad (ankle → toe, shin × toe) turns from the rest pose, at
    :data:`SWING_ORIENTATION_SHARE` of the orientation cost, eased (slerp) into the planted
    target as that fades in. The toe targets off the floor first keep within the ankle's
    reach (:func:`_toe_in_reach`; ``flags`` ``(T, K)`` the contacts, faded over ``blend``
    frames; None: every frame off the floor).

    Two points on the foot's long axis (ankle, toe) leave its roll free, and the QP spent it
    on the other targets' last millimetres: with the planted feet's targets in reach, most of
    the frames a G1's ankle rolls still spent at a stop on the hop clip were swing frames.
    """
    for c in ankles:
        toes = [i for i in c.foot if i != c.ankle]
        if not toes or np.linalg.norm(c.toe) < 1e-9:
            continue
        up = 1.0 - oriented[:, c.ankle]  # the planted target's fade
        if flags is not None:
            up = up * (1.0 - ramp(flags[:, list(c.foot)].any(axis=1), blend)[0])
        _toe_in_reach(c, positions, toes[-1], up)
        a = positions[:, c.ankle]
        now = _triads(positions[:, toes[-1]] - a, positions[:, c.knee] - a)
        rest = _triads((c.rest_rotation @ c.toe)[None], c.shin[None])[0]
        M = now @ rest.T
        for i in c.foot:
            if not wants[i]:
                continue
            w = oriented[:, i]
            swing = M @ rest_rotations[i]
            q = slerp(
                matrix_to_quat_each(swing.reshape(-1, 9)),
                matrix_to_quat_each(rotations[:, i].reshape(-1, 9)),
                w,
            )
            rotations[:, i] = quat_to_matrix(q)
            oriented[:, i] = SWING_ORIENTATION_SHARE + (1.0 - SWING_ORIENTATION_SHARE) * w


def _swing_share(oriented: np.ndarray) -> np.ndarray:
    """1 - the planted share of a foot's orientation cost ``oriented`` (:func:`swinging_feet`
    gives a swinging foot :data:`SWING_ORIENTATION_SHARE` of it; at 1.0 no frame tells
    swinging from planted: all are taken as planted, their pitches free)."""
    if SWING_ORIENTATION_SHARE >= 1.0:
        return np.zeros_like(oriented)
    planted = (oriented - SWING_ORIENTATION_SHARE) / (1.0 - SWING_ORIENTATION_SHARE)
    return 1.0 - np.clip(planted, 0.0, 1.0)


#: [rad]: a knee bent less than this (hip, knee and ankle targets) fixes its leg's plane only
#: in part (:func:`_toe_in_reach`): a straight leg turns about itself at the hip.
KNEE_PLANE_BEND = math.radians(15.0)


def _toe_in_reach(c: AnkleChain, positions: np.ndarray, toe: int, up: np.ndarray) -> None:
    """Turn the toe targets ``positions[:, toe]`` about the shin (ankle → knee target) into
    the azimuth off the leg's plane (hip, knee, ankle targets) that the ankle's rolls reach
    (eased, C¹), by the shares ``up`` ``(T,)`` (0: planted, left as they are).

    The knee's axis fixes the plane a bent leg's foot points in; only the ankle's rolls turn
    the toe out of it, on their lever below the roll axis. An actor's foot turns out of its
    knee's plane by 10-30° while it swings (the tibia's and the foot's own turns): an H1-2's
    ±15° rolls reach about 5°, and sat on their stops chasing the rest (the toe 28-30 mm off).
    """
    if c.hip < 0:
        return
    psi0, reach = _toe_azimuth(c)
    psi, share, u, ahead = _knee_azimuth(c, positions, toe)
    held = psi0 + (reach * np.tanh((psi - psi0) / reach) if reach > 0 else 0.0)
    turn = np.where(ahead, (held - psi) * share * up, 0.0)
    a = positions[:, c.ankle]
    d = positions[:, toe] - a
    positions[:, toe] = a + np.einsum("tij,tj->ti", axis_angle_to_matrix(u, turn), d)


def _knee_azimuth(
    c: AnkleChain, positions: np.ndarray, toe: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(T,)`` the toe target's azimuth about the shin (ankle → knee target) off the leg's
    plane (hip, knee, ankle targets) [rad], how far the knee's bend fixes that plane (0 to 1:
    its sine over :data:`KNEE_PLANE_BEND`'s), ``(T, 3)`` the shin's unit direction, and
    ``(T,)`` whether the toe is ahead of the shin (the azimuth means something)."""
    a, k, h = positions[:, c.ankle], positions[:, c.knee], positions[:, c.hip]
    shin, thigh = k - a, k - h
    ls, lt = np.linalg.norm(shin, axis=-1), np.linalg.norm(thigh, axis=-1)
    u = shin / np.maximum(ls, 1e-12)[:, None]
    n = np.cross(thigh, a - k)  # the knee's axis, |n| = |thigh| |shin| sin(bend)
    sin_bend = np.linalg.norm(n, axis=-1) / np.maximum(ls * lt, 1e-12)
    n /= np.maximum(np.linalg.norm(n, axis=-1), 1e-12)[:, None]
    e = np.cross(n, u)  # forward in the leg's plane (a knee bent forward)
    d = positions[:, toe] - a
    forward = np.einsum("ti,ti->t", d, e)
    psi = np.arctan2(np.einsum("ti,ti->t", d, n), forward)
    return psi, np.minimum(1.0, sin_bend / math.sin(KNEE_PLANE_BEND)), u, forward > 0


def planted_in_reach(
    ankles: Sequence[AnkleChain],
    positions: np.ndarray,
    flags: np.ndarray,
    blend: int,
    columns: Sequence[int] | None = None,
) -> None:
    """Turn each planted foot's points but the ankle about the vertical through the ankle's
    target where all are first down in the contact (the frames any is down, faded in and out
    over ``blend`` frames), by one angle per stretch its toes are down (:func:`_toe_turns`),
    so the toe target's median azimuth off the knee's plane (:func:`_knee_azimuth`), if out of
    what the ankle's rolls reach (:func:`_toe_azimuth`), comes onto it (:func:`_contact_turn`).

    ``positions`` ``(T, K, 3)``: the contact keypoints planted, the others scaled (before
    :func:`bend_knee`, which then bends the knees toward the turned toes): the whole clip's,
    so a streamed chunk's contacts are turned as the whole clip's are. ``columns``: the
    keypoints ``positions`` and ``flags`` ``(T, K)`` hold, in their order (None: all).

    The robot's foot lies in its knee's plane but for its rolls' small turn of the toe; the
    actor's planted foot turns out of it by 10-15° (median; an H1-2's ±15° rolls reach ~4°),
    and the planted toe held the rolls on their stops through most of each stance. A planted
    point stays still while down (non-skating): a toe down while its heel lifts too.
    """
    if columns is not None:
        at = {k: i for i, k in enumerate(columns)}
        ankles = [
            replace(c, ankle=at[c.ankle], knee=at[c.knee], hip=at[c.hip],
                    foot=tuple(at[i] for i in c.foot))
            for c in ankles if {c.ankle, c.knee, c.hip, *c.foot} <= at.keys()
        ]  # fmt: skip
    for c in ankles:
        toes = [i for i in c.foot if i != c.ankle]
        # A foot without a roll has its heading from the hip's yaw alone: the toe onto the
        # source's knee plane asked more of it (an H1's right hip yaw on its stop 23 -> 26 %).
        if c.hip < 0 or not toes or np.linalg.norm(c.toe) < 1e-9 or not rolls(c).any():
            continue
        down = flags[:, list(c.foot)].any(axis=1)
        weight, source = ramp(down, blend)
        _, share, _, ahead = _knee_azimuth(c, positions, toes[-1])
        all_down = flags[:, list(c.foot)].all(axis=1) & ahead & (share > 0)
        turn, anchor = np.zeros(positions.shape[0]), positions[:, c.ankle].copy()
        edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            ts = np.arange(a, b)[all_down[a:b]]
            anchor[a:b] = positions[ts[0] if ts.size else a, c.ankle]
            on = np.stack([all_down[a:b], flags[a:b, toes].any(axis=1)])
            turn[a:b] = _toe_turns(c, positions[a:b], toes[-1], share[a:b], on, blend, anchor[a:b])
        t = np.flatnonzero(weight > 0)
        turned = positions[t]
        _turn_about_z(turned, c, weight[t] * turn[source[t]], anchor[source[t]])
        positions[t] = turned


def _toe_turns(
    c: AnkleChain, p: np.ndarray, toe: int, share: np.ndarray, on: np.ndarray, least: int,
    anchor: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """``(n,)`` a contact's turns [rad] about ``anchor`` ``(n, 3)`` (:func:`_contact_turn`, by
    the knee's mean ``share`` of fixing the plane: a straight leg turns its foot with the
    hip's yaw; :func:`_foot_length_kept`): one per stretch its toes are down (``on[1]``) with
    ``least`` frames all down (``on[0]``), eased between while they are up (else one from all
    its frames all down). A toe landing again with its heel held lands where the actor's foot
    turned to (T1's left: 34° round); a few frames do not fix a heading (a T1's toe pivot, 6:
    its right hip yaw chattered 3 frames, hop clip)."""
    psi0, reach = _toe_azimuth(c)
    runs = np.flatnonzero(np.diff(np.concatenate([[0], on[1].astype(int), [0]])))
    ok = [(a, b) for a, b in zip(runs[::2], runs[1::2], strict=True) if on[0, a:b].sum() >= least]
    at: list[int] = []
    value: list[float] = []
    for a, b in ok or [(0, p.shape[0])]:
        ts = np.arange(a, b)[on[0, a:b]]
        x = 0.0
        if ts.size:
            x = _contact_turn(c, p[ts], toe, share[ts], psi0, reach) * share[ts].mean()
            x = _foot_length_kept(c, p[ts], toe, anchor[ts], x)
        at, value = [*at, a, b - 1], [*value, x, x]
    return np.interp(np.arange(p.shape[0]), at, value)


#: Iterations of :func:`_contact_turn`: a turn about the vertical turns the toe about the
#: leaned shin by not quite as much (the 30°-bent leg of the tests: 1.1° off after one).
CONTACT_TURN_STEPS = 3


def _contact_turn(
    c: AnkleChain, positions: np.ndarray, toe: int, share: np.ndarray, psi0: float, reach: float
) -> float:
    """The one turn about the vertical [rad] of frames ``positions`` ``(n, K, 3)``: 0 while
    the toe target's median azimuth off the knee's plane (weighed by ``share``) is within the
    rolls' ``reach`` of ``psi0``, else the turn that brings that median onto ``psi0``, where
    the rolls have their whole reach either side for the plane's sway over the stance (the
    edge of the reach instead left the H1-2's forced share 0.5 points higher and its
    non-skating 2.1 points lower on the hop clip)."""
    turn = 0.0
    for step in range(CONTACT_TURN_STEPS):
        p = positions.copy()
        _turn_about_z(p, c, np.full(p.shape[0], turn), p[:, c.ankle])
        off = _weighted_median(_knee_azimuth(c, p, toe)[0] - psi0, share)
        if step == 0 and abs(off) <= reach:
            return 0.0
        turn -= off
    return turn


#: [m]: a planted toe's turn changes its target's distance from the ankle's by at most this
#: on the frames its foot is all down (:func:`_foot_length_kept`).
PLANTED_STRETCH_M = 0.005


def _foot_length_kept(
    c: AnkleChain, p: np.ndarray, toe: int, anchor: np.ndarray, turn: float
) -> float:
    """``turn`` [rad] of the toe's target about the vertical through ``anchor`` ``(n, 3)``, or
    less, so its distance from the ankle's changes by at most :data:`PLANTED_STRETCH_M` on
    the frames ``p`` ``(n, K, 3)`` (a stretch's all down; scaled down, at most
    :data:`CONTACT_TURN_STEPS` times).
    The robot's foot does not stretch: where the heel moves while the toe is held (a pivot on
    the toe) a turn about one point changes that distance, and the QP split the difference by
    pressing the toe into the floor and sliding it (a Unitree G1's left foot, hop clip frames
    184-254: the heel 18 cm round, turned -10.9°, the toe 19 mm farther; 17.5 mm into the
    floor and 4.2 % skating after two sole passes, four passes; now -2.9°, two)."""
    length = np.linalg.norm(p[:, toe] - p[:, c.ankle], axis=1)
    for _ in range(CONTACT_TURN_STEPS):
        q = p.copy()
        _turn_about_z(q, c, np.full(p.shape[0], turn), anchor)
        most = np.abs(np.linalg.norm(q[:, toe] - q[:, c.ankle], axis=1) - length).max(initial=0)
        if most <= PLANTED_STRETCH_M:
            break
        turn *= PLANTED_STRETCH_M / most
    return turn


def _turn_about_z(
    positions: np.ndarray, c: AnkleChain, angle: np.ndarray, anchor: np.ndarray
) -> None:
    """Turn the foot's points but the ankle in ``positions`` ``(n, K, 3)`` about the vertical
    through ``anchor`` ``(n, 3)`` by ``angle`` ``(n,)`` [rad]."""
    R = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), angle)
    for i in c.foot:
        if i != c.ankle:
            positions[:, i] = anchor + np.einsum("tij,tj->ti", R, positions[:, i] - anchor)


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """The median of ``x`` ``(n,)`` with weights ``w`` ``(n,)`` (> 0)."""
    order = np.argsort(x)
    cum = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cum, 0.5 * cum[-1])])


def _toe_azimuth(c: AnkleChain) -> tuple[float, float]:
    """The rest toe's azimuth about the shin off the plane of the ankle's first hinge that is
    neither a roll nor a turn about the shin (a pitch: the knee's plane) [rad], and how far
    the rolls turn it from there (their range less the clearance and ease of
    :func:`~treeik.retarget.ankle_fit.reach_turn`, on the toe's lever below their axes) [rad]."""
    t = c.rest_rotation @ c.toe
    roll = rolls(c)
    pitch = c.unit_axes[~roll & (np.abs(c.unit_axes @ c.shin) < math.sqrt(0.5))]
    psi0 = 0.0
    if pitch.shape[0]:
        n = pitch[0]
        e = np.cross(n, c.shin)
        n, e = (n, e) if e @ t >= 0 else (-n, -e)
        psi0 = math.atan2(float(n @ t), float(e @ t))
    along = t - c.shin * float(c.shin @ t)
    reach = 0.0
    for axis, lo, hi in zip(c.axes[roll], c.low[roll], c.high[roll], strict=True):
        k = axis / np.linalg.norm(axis)
        span = hi - lo if np.isfinite(hi - lo) else 0.0
        keep = (ANKLE_CLEAR_SHARE + ANKLE_EASE_SHARE) * span
        turn = min(-lo, hi) - keep if span > 0 else 0.5 * math.pi
        lever = float(np.linalg.norm(t - k * float(k @ t)))
        side = lever * math.sin(min(max(turn, 0.0), 0.5 * math.pi))
        reach = max(reach, math.atan2(side, float(np.linalg.norm(along))))
    return psi0, reach


def _triads(v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` orthonormal frames with columns ``v``, ``u × v`` and their cross product
    (each normalised; ``v`` the foot's forward, ``u`` the shin)."""
    e1 = v / np.maximum(np.linalg.norm(v, axis=-1), 1e-12)[:, None]
    e2 = np.cross(u, e1)
    e2 /= np.maximum(np.linalg.norm(e2, axis=-1), 1e-12)[:, None]
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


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


def limb_direction_term(
    robot: RobotModel, m: RetargetMap, costs: tuple[float, float]
) -> DirectionsTerm | None:
    """The limbs' (:data:`~treeik.retarget.quality.LIMBS`) segments between their keypoints'
    robot points, each aimed at its targets' direction: the upper arms and forearms at
    ``costs[0]``, the thighs and shins at ``costs[1]`` [cost]/[rad] (None: both 0, or no limb
    mapped).

    The position costs [cost]/[m] weigh a small robot's short limbs' angles little against the
    damping, a direction cost does not. The arms' targets keep the source's directions
    exactly; the legs' do not (the planted feet and the sole passes move them).
    """
    if max(costs) <= 0:
        return None
    where = {k.source: i for i, k in reversed(list(enumerate(m.keypoints)))}
    frames = point_frames(m)
    segments, weights = [], []
    for limb, (a, b) in LIMBS.items():
        w = costs[0] if limb.endswith("arm") else costs[1]
        if w > 0 and a in where and b in where:
            segments.append((frames[where[a]], frames[where[b]]))
            weights.append(w)
    return DirectionsTerm(robot, segments, weights) if segments else None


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
