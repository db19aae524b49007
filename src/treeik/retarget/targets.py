"""A clip's targets for the retargeting QP, built from the scaled and planted keypoints: the
rest pose they are measured against, the knee above a planted foot, level planted feet, and the
pose track of every frame (:class:`TargetStream`). Shared by :func:`~treeik.retarget.retarget`
and the streamed retarget's chunks (:mod:`treeik.retarget.stream`), which build the same
targets on a part of the clip."""

from __future__ import annotations

import math

import numpy as np

from treeik.model import RobotModel, rotation_to_wxyz, wxyz_to_rotation
from treeik.retarget.align import AnkleChain, leg_reach, point_frames, steady_bend
from treeik.retarget.ankle_fit import reach_turn
from treeik.retarget.contacts import ramp
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.planted_turn import knee_azimuth, toe_azimuth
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
    psi0, reach = toe_azimuth(c)
    psi, share, u, ahead = knee_azimuth(c, positions, toe)
    held = psi0 + (reach * np.tanh((psi - psi0) / reach) if reach > 0 else 0.0)
    turn = np.where(ahead, (held - psi) * share * up, 0.0)
    a = positions[:, c.ankle]
    d = positions[:, toe] - a
    positions[:, toe] = a + np.einsum("tij,tj->ti", axis_angle_to_matrix(u, turn), d)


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
