"""Automatic scaling and rest-pose alignment of a source skeleton to a robot.

**Scaling (limb lengths).** The mapped keypoints form a tree: each keypoint's parent is the
nearest mapped ancestor of its source joint. Every bone of that tree (parent → child) is scaled
by the robot's length between the two robot points in the robot's rest pose over the source's
length (its bones summed along the joint path, so no rest pose enters), keeping the source's
direction at every frame:

    p'_child(t) = p'_parent(t) + (L_robot / L_source) (p_child(t) − p_parent(t))

and a root keypoint moves by ``s_root`` = robot leg length / source leg length (the chains from
the root to the contact keypoints), so strides match the robot's legs. Where the robot has no
joint between the two points (pelvis → hip, chest → shoulder) the child follows the robot's own
bone instead, turned by the source's rotation of the parent joint (relative to the rest
alignment below): a robot cannot bend where it has no joint, so the target does not either.
A limb's root off a trunk keypoint whose orientation the rest alignment determines (a hip off
the pelvis, a shoulder off the chest, with joints between them) keeps the robot's own bone too,
swung as the source's bone swings in the parent's frame (:func:`_limb_root`). Knee targets
re-solved on the robot's leg reach at most a knee bent :data:`KNEE_MIN_FLEX`
(:func:`leg_reach`, :func:`steady_bend`).
A source without a hierarchy (a keypoint file without ``parents``) is scaled as a whole by the
ratio of heights (the vertical extent of the mapped points: the robot's rest pose against the
first frame).

**Rest alignment (no per-dialect offsets).** A source joint's frame is the identity in the
source's rest pose, whatever that pose is (a T-pose, or LAFAN1's). For each keypoint we find
``Q_k``: the world orientation that joint's frame would have if the source stood in the robot's
rest pose, by turning its rest bone directions onto the robot's (a best-fit rotation over the
mapped children; with one child, the smallest swing on top of the parent's ``Q``, so the twist
follows the parent, or for a bone turned right round, the half turn about the lateral axis; a
leaf keeps its parent's). An orientation target is then

    R*_frame(t) = R_source(t) · Q_kᵀ · R_frame,rest

which is the robot's rest orientation when the source is in the robot's rest pose, turned by
whatever the source turns.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from treeik.errors import MotionError
from treeik.model import RobotModel, frame_pose, placement_stamp
from treeik.retarget.mapping import RetargetMap, point_site
from treeik.retarget.motion import Motion, quat_to_matrices
from treeik.rotations import best_rotation, cross_matrix, shortest_rotation

__all__ = [
    "Alignment",
    "AnkleChain",
    "align",
    "keypoint_tree",
    "leg_reach",
    "quat_to_matrices",
    "robot_points",
    "steady_bend",
]

_EPS = 1e-9  # [m]: bones shorter than this have no direction
#: [rad]: a knee target is never straighter than this (:func:`leg_reach`); the reach is eased
#: toward it from KNEE_EASE_FLEX on.
KNEE_MIN_FLEX = np.radians(8.0)
KNEE_EASE_FLEX = np.radians(25.0)
#: Share of the thigh below which a knee's bend direction is held (:func:`steady_bend`).
BEND_HOLD_SHARE = 0.1
#: Second singular value of the robot's unit bones from one keypoint below which they lie on
#: one line (two bones within ~8° of it): the bone to its parent joins their fit
#: (:func:`_with_parent_bone`).
LINE_TOL = 0.1


@dataclass(frozen=True)
class Alignment:
    """Scaled keypoint trajectories and the rest alignment of one clip onto one robot.

    Attributes:
        positions: ``(T, K, 3)`` scaled keypoint positions [m] (before the ground shift).
        rotations: ``(T, K, 3, 3)`` target orientations of the robot frames, or None when
            the source has no rotations.
        parents: ``(K,)`` keypoint tree (-1: a root keypoint).
        bone_scale: ``(K,)`` robot/source length of each keypoint's bone (``s_root`` at roots).
        root_scale: ``s_root``.
        rest_points: ``(K, 3)`` robot points in the rest pose [m].
        rest_rotations: ``(K, 3, 3)`` robot frame orientations in the rest pose.
        q_rest: the robot's rest configuration.
        determined: ``(K,)`` whether the rest alignment fixes a keypoint's orientation whatever
            the source's rest conventions: a best fit over two or more bone directions (pelvis,
            chest). Along a chain of single bones (arm, leg) the twist about each bone, and at
            a leaf (head, hand) the whole frame, are conventions of the source's rest pose;
            those keypoints get no orientation target from the source.
        ankles: the chain of hinges between each leg's knee and foot keypoints
            (:func:`ankle_chains`), whose reach the foot's targets are kept within.
    """

    positions: np.ndarray
    rotations: np.ndarray | None
    parents: np.ndarray
    bone_scale: np.ndarray
    root_scale: float
    rest_points: np.ndarray
    rest_rotations: np.ndarray
    q_rest: np.ndarray
    determined: np.ndarray
    ankles: tuple[AnkleChain, ...] = ()


def point_frames(m: RetargetMap) -> list[str]:
    """The robot frame of each keypoint's point (its offset site, or its frame)."""
    return [point_site(k) or k.frame for k in m.keypoints]


def robot_points(
    model: RobotModel, frames: list[str], q: np.ndarray, data: mujoco.MjData | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World positions ``(K, 3)`` [m] and orientations ``(K, 3, 3)`` of frames at ``q``."""
    data = data if data is not None else mujoco.MjData(model.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, data)
    T = np.array([frame_pose(data, model.frame(f)) for f in frames])
    return T[:, :3, 3].copy(), T[:, :3, :3].copy()


def keypoint_tree(motion: Motion, joints: list[int]) -> np.ndarray:
    """Parent keypoint of each keypoint: the nearest mapped ancestor of its joint (-1: none)."""
    where = {j: i for i, j in enumerate(joints)}
    parents = np.full(len(joints), -1, dtype=int)
    for i, j in enumerate(joints):
        p = motion.parents[j]
        while p >= 0 and p not in where:
            p = motion.parents[p]
        parents[i] = where.get(p, -1)
    return parents


def _bone_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A rotation taking unit ``a`` onto unit ``b``: the smallest one, unless they are nearly
    opposite (a rest pose with the legs along the spine, as LAFAN1's), where the smallest is
    ill-defined: then the half turn keeps the robot's lateral axis (y) lateral (a flexion, as
    a leg or an arm turns at the hip or shoulder), or the forward axis (x) for a bone along y.
    """
    if float(np.dot(a, b)) > -0.5:
        return shortest_rotation(a, b)
    ref = np.array([0.0, 1.0, 0.0])
    if max(abs(float(a @ ref)), abs(float(b @ ref))) > 0.7:
        ref = np.array([1.0, 0.0, 0.0])

    def triad(u: np.ndarray) -> np.ndarray:
        v = ref - (ref @ u) * u
        v /= np.linalg.norm(v)
        return np.column_stack([u, v, np.cross(u, v)])

    return triad(b) @ triad(a).T


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > _EPS else None


def align(motion: Motion, m: RetargetMap, robot: RobotModel, q_rest: np.ndarray) -> Alignment:
    """Scale ``motion``'s mapped joints to ``robot`` and align the rest poses (module docstring).

    Raises:
        MotionError: a mapped bone has zero length in the source's rest pose.
    """
    joints = [motion.index(k.source) for k in m.keypoints]
    parents = keypoint_tree(motion, joints)
    K = len(joints)
    # Source bone lengths: summed along the joint path (the same whatever the rest pose).
    src_len = np.array([_path_length(motion, joints[p], joints[i]) if p >= 0 else 0.0
                        for i, p in enumerate(parents)])  # fmt: skip
    rest_pts, rest_rot, rigid, ankles = _rest_work(robot, m, parents, q_rest)

    scale = np.ones(K)
    for i in range(K):
        p = parents[i]
        if p < 0:
            continue
        ls = src_len[i]
        if ls < _EPS:
            raise MotionError(
                f"{motion.source}: joints {m.keypoints[p].source!r} and "
                f"{m.keypoints[i].source!r} coincide in the rest pose: the bone between them "
                "cannot be scaled (map one of them only)"
            )
        scale[i] = float(np.linalg.norm(rest_pts[i] - rest_pts[p])) / ls
    if K > 1 and (parents < 0).all():
        # No hierarchy (a keypoint file without parents): one scale, the ratio of heights.
        extent = float(np.ptp(motion.positions[0, joints, 2]))
        root_scale = float(np.ptp(rest_pts[:, 2])) / extent if extent > _EPS else 1.0
    else:
        root_scale = _root_scale(m, parents, src_len, rest_pts, scale)
    scale[parents < 0] = root_scale

    rotations = None
    determined = np.zeros(K, dtype=bool)
    R_src = None
    if motion.rotations is not None:
        leaving = np.array([_leaving_bone(motion, joints[p], joints[i]) if p >= 0 else np.zeros(3)
                            for i, p in enumerate(parents)])  # fmt: skip
        Q, determined = _rest_alignment(parents, leaving, rest_pts)
        R_src = quat_to_matrices(motion.rotations[:, joints])  # (T, K, 3, 3)
        offset = np.einsum("kji,kjl->kil", Q, rest_rot)  # Q_kᵀ R_frame,rest
        rotations = R_src @ offset[None]

    src = motion.positions[:, joints]  # (T, K, 3)
    out = np.empty_like(src)
    has_child = np.isin(np.arange(K), parents)
    for i in range(K):  # parents first: keypoints follow the joints' hierarchy order
        p = parents[i]
        if p < 0:
            out[:, i] = root_scale * src[:, i]
        elif R_src is not None and (rigid[i] or _limb_root(i, p, determined, has_child)):
            # The robot's own bone, carried by the source's rotation of the parent: both robot
            # points on one rigid body (pelvis → hip, chest → shoulder); or a limb's root off
            # the trunk, swung as the source's bone swings in the parent's frame (a shrug).
            v = Q[p].T @ (rest_pts[i] - rest_pts[p])
            if rigid[i]:
                out[:, i] = out[:, p] + R_src[:, p] @ v
            else:
                rest_dir = _path_vector(motion, joints[p], joints[i])
                now = np.einsum("tji,tj->ti", R_src[:, p], src[:, i] - src[:, p])
                out[:, i] = out[:, p] + np.einsum(
                    "tij,tjk,k->ti", R_src[:, p], shortest_rotation(rest_dir, now), v
                )
        else:
            out[:, i] = out[:, p] + scale[i] * (src[:, i] - src[:, p])

    return Alignment(
        out, rotations, parents, scale, root_scale, rest_pts, rest_rot, q_rest, determined, ankles
    )


#: Per robot: (the map's points, keypoint tree and rest pose, the robot's
#: :func:`~treeik.model.placement_stamp` and :data:`_POINT_FIELDS`) → :func:`_rest_work`'s answer.
_REST: weakref.WeakKeyDictionary[RobotModel, dict[tuple[Any, ...], tuple[Any, ...]]] = (
    weakref.WeakKeyDictionary()
)


#: What else places the points and the hinges' axes (a site moved in place: made afresh).
_POINT_FIELDS = ("site_pos", "site_quat", "jnt_pos", "jnt_axis", "jnt_type", "body_parentid")


def _rest_work(
    robot: RobotModel, m: RetargetMap, parents: np.ndarray, q_rest: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[AnkleChain, ...]]:
    """The robot points' rest positions and orientations, :func:`_rigid_pairs` and
    :func:`ankle_chains`: the robot's and the map's alone, made once per robot and map (a batch
    worker's clips share them: 1.7 ms a clip on the bundled humanoid); read-only, the points
    copied."""
    frames = point_frames(m)
    mj = robot.mj
    key = (tuple(frames), tuple((k.frame, k.contact) for k in m.keypoints), parents.tobytes(),
           np.asarray(q_rest, float).tobytes(), placement_stamp(mj),
           *(getattr(mj, f).tobytes() for f in _POINT_FIELDS))  # fmt: skip
    memo = _REST.setdefault(robot, {})
    if key not in memo:
        pts, rots = robot_points(robot, frames, q_rest)
        rigid = _rigid_pairs(robot, frames, parents, q_rest)
        ankles = ankle_chains(robot, m, parents, q_rest)
        for a in (pts, rots, rigid, *(x for c in ankles for x in _arrays(c))):
            a.setflags(write=False)
        memo[key] = pts, rots, rigid, ankles
    pts, rots, rigid, ankles = memo[key]
    return pts.copy(), rots.copy(), rigid, ankles


def _arrays(chain: AnkleChain) -> tuple[np.ndarray, ...]:
    return (chain.axes, chain.low, chain.high, chain.shin, chain.rest_rotation, chain.toe,
            chain.unit_axes, chain.cross)  # fmt: skip


@dataclass(frozen=True)
class AnkleChain:
    """The hinges between a leg's knee keypoint and its foot, as the foot's targets see them.

    Attributes:
        ankle: the foot's first contact keypoint (its parent is the knee).
        knee: the knee keypoint.
        foot: every contact keypoint on the ankle's robot frame (heel, toe).
        axes: ``(n, 3)`` the hinges' world axes in the rest pose, knee side first.
        low, high: ``(n,)`` their ranges relative to the rest pose [rad] (±inf: unlimited).
        shin: the rest direction ankle → knee (unit), ``rest_rotation`` the foot frame's.
        toe: the rest vector ankle → the foot's last contact keypoint, in the foot's frame [m]
            (zero without one).
        hip: the knee keypoint's parent keypoint (-1: none).
        unit_axes, cross: ``(n, 3)`` the axes normalised and ``(n, 3, 3)`` the matrices of
            their cross products, made once with the chain (the ankle fit turns the shin about
            them and takes its derivatives with them every iteration).
    """

    ankle: int
    knee: int
    foot: tuple[int, ...]
    axes: np.ndarray
    low: np.ndarray
    high: np.ndarray
    shin: np.ndarray
    rest_rotation: np.ndarray
    toe: np.ndarray
    hip: int = -1
    unit_axes: np.ndarray = field(init=False, repr=False, compare=False)
    cross: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        units = self.axes / np.linalg.norm(self.axes, axis=-1, keepdims=True)
        object.__setattr__(self, "unit_axes", units)  # frozen: set once, here
        object.__setattr__(self, "cross", cross_matrix(units))


def ankle_chains(
    robot: RobotModel, m: RetargetMap, parents: np.ndarray, q_rest: np.ndarray
) -> tuple[AnkleChain, ...]:
    """Each leg's :class:`AnkleChain`: the hinges on the bodies below the knee keypoint's body
    down to the ankle keypoint's (a G1's ankle pitch and roll, an H1's single pitch). Legs
    without one (no knee keypoint, a foot welded to the shin) have none."""
    mj = robot.mj
    frames = point_frames(m)
    contact = np.array([k.contact for k in m.keypoints])
    data = mujoco.MjData(mj)
    pts, rots = robot_points(robot, frames, q_rest, data)  # kinematics at rest, kept in data
    out = []
    for a in np.flatnonzero(contact):
        k = int(parents[a])
        if k < 0 or contact[k]:
            continue
        top, body = robot.frame_body(frames[k]), robot.frame_body(frames[a])
        hinges = []
        while body not in (top, 0):
            for j in range(mj.body_jntadr[body], mj.body_jntadr[body] + mj.body_jntnum[body]):
                if int(mj.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE):
                    hinges.append(j)
            body = int(mj.body_parentid[body])
        shin = _unit(pts[k] - pts[a])
        if body != top or not hinges or shin is None:
            continue
        hinges.reverse()  # knee side first: the order the rotations compose in
        adr = mj.jnt_qposadr[hinges]
        lim = mj.jnt_limited[hinges].astype(bool)
        low = np.where(lim, mj.jnt_range[hinges, 0] - q_rest[adr], -np.inf)
        high = np.where(lim, mj.jnt_range[hinges, 1] - q_rest[adr], np.inf)
        same = [i for i in np.flatnonzero(contact) if m.keypoints[i].frame == m.keypoints[a].frame]
        foot = tuple(int(i) for i in same)
        toe = rots[a].T @ (pts[foot[-1]] - pts[a])
        out.append(AnkleChain(int(a), k, foot, data.xaxis[hinges].copy(), low, high, shin,
                              rots[a].copy(), toe, int(parents[k])))  # fmt: skip
    return tuple(out)


def _limb_root(i: int, p: int, determined: np.ndarray, has_child: np.ndarray) -> bool:
    """Whether keypoint ``i`` starts a limb off the trunk: a hip or shoulder, whose parent's
    orientation the rest alignment determines (pelvis, chest) and which has a limb below it.

    The source's bone to it runs between other landmarks than the robot's (CMU's ``Spine1`` is
    mid-chest, the automatic map's chest the shoulder line's centre; a human's hips are
    narrower than most robots'): the source's direction at the robot's length put a G1's
    shoulder targets 6 cm above its shoulders and its hips inside its own, and every limb below
    them hung off a point the robot's trunk cannot reach: its thighs, upper arms and forearms
    12-16 degrees off the source's, its ankles rolled onto their stops.
    """
    return bool(determined[p] and not determined[i] and has_child[i])


def _path_vector(motion: Motion, j: int, c: int) -> np.ndarray:
    """The source's rest vector from joint ``j`` to its descendant ``c``, in ``j``'s frame
    (every joint frame is the identity in the rest pose: the offsets summed)."""
    total = np.zeros(3)
    while c != j:
        total += motion.offsets[c]
        c = motion.parents[c]
    return total


def _rigid_pairs(
    robot: RobotModel, frames: list[str], parents: np.ndarray, q_rest: np.ndarray
) -> np.ndarray:
    """Whether each keypoint's robot point is fixed in its parent's frame (no joint moves it
    relative to the parent point): tried at a few random in-limit configurations."""
    rng = np.random.default_rng(0)
    lo, hi = robot.lower_upper()
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    data = mujoco.MjData(robot.mj)
    rel = []
    for trial in range(4):
        q = q_rest.copy() if trial == 0 else rng.uniform(lo, hi)
        for j in robot.joints:  # quaternions of free and ball joints stay valid
            if j.type in ("free", "ball"):
                a = j.qpos_adr + (3 if j.type == "free" else 0)
                q[a : a + 4] = q_rest[a : a + 4]
        pts, rots = robot_points(robot, frames, q, data)
        rel.append([rots[p].T @ (pts[i] - pts[p]) if p >= 0 else np.zeros(3)
                    for i, p in enumerate(parents)])  # fmt: skip
    rel = np.array(rel)  # (trials, K, 3)
    return (np.ptp(rel, axis=0).max(axis=-1) < 1e-9) & (parents >= 0)


def _root_scale(
    m: RetargetMap,
    parents: np.ndarray,
    src_len: np.ndarray,
    rest_pts: np.ndarray,
    scale: np.ndarray,
) -> float:
    """Robot/source length of the chains from a root to each contact keypoint (legs)."""
    robot_len = source_len = 0.0
    for i, k in enumerate(m.keypoints):
        if not k.contact:
            continue
        j = i
        while parents[j] >= 0:
            p = parents[j]
            robot_len += float(np.linalg.norm(rest_pts[j] - rest_pts[p]))
            source_len += float(src_len[j])
            j = p
    if source_len > _EPS:
        return robot_len / source_len
    bones = scale[parents >= 0]
    return float(np.median(bones)) if bones.size else 1.0


def _path_length(motion: Motion, j: int, c: int) -> float:
    """Sum of the bone lengths from joint ``j`` down to its descendant ``c`` [m]."""
    total = 0.0
    while c != j:
        total += float(np.linalg.norm(motion.offsets[c]))
        c = motion.parents[c]
    return total


def _leaving_bone(motion: Motion, j: int, c: int) -> np.ndarray:
    """The first bone of the path from joint ``j`` down to its descendant ``c``, in ``j``'s frame.

    Only this bone's direction is fixed in ``j``'s frame whatever the rest conventions of the
    joints in between (a zero-length joint such as CMU's ``LHipJoint`` is skipped).
    """
    path = []
    while c != j:
        path.append(c)
        c = motion.parents[c]
    for a in reversed(path):
        if np.linalg.norm(motion.offsets[a]) > _EPS:
            return np.asarray(motion.offsets[a], dtype=float)
    return np.zeros(3)


def _rest_alignment(
    parents: np.ndarray, leaving: np.ndarray, rest_pts: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``Q_k`` per keypoint: its joint frame's orientation with the source in the robot's rest.

    ``leaving[c]`` is the source bone leaving keypoint ``c``'s parent toward ``c`` (in the
    parent's frame); the robot's is the direction between the two robot points. Returns ``Q``
    ``(K, 3, 3)`` and which of them are determined (see :class:`Alignment`).
    """
    K = len(parents)
    Q = np.tile(np.eye(3), (K, 1, 1))
    determined = np.zeros(K, dtype=bool)
    for i in range(K):  # parents before children
        kids = [c for c in range(K) if parents[c] == i]
        pairs = []
        for c in kids:
            a, b = _unit(leaving[c]), _unit(rest_pts[c] - rest_pts[i])
            if a is not None and b is not None:
                pairs.append((a, b))
        base = Q[parents[i]] if parents[i] >= 0 else np.eye(3)
        if len(pairs) >= 2:
            a = np.array([p[0] for p in pairs])
            b = np.array([p[1] for p in pairs])
            if np.linalg.matrix_rank(a, tol=1e-3) >= 2:
                if np.linalg.svd(b, compute_uv=False)[1] < LINE_TOL and parents[i] >= 0:
                    a, b = _with_parent_bone(a, b, leaving[i], rest_pts[parents[i]] - rest_pts[i])
                Q[i] = best_rotation(a, b)
                determined[i] = True
                continue
        if pairs:
            a, b = pairs[0]
            Q[i] = _bone_rotation(base @ a, b) @ base
        else:
            Q[i] = base
    return Q, determined


def _with_parent_bone(
    a: np.ndarray, b: np.ndarray, leaving: np.ndarray, to_parent: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The bones ``a`` (source) and ``b`` (robot) of a keypoint whose robot bones lie on one
    line, with the bone back to its parent added (the source's ``-leaving``: its joint frames
    are the identity at rest, so the parent's frame and its own agree there).

    The fit of bones along one line turns its frame about that line as the robot's bones'
    few-micrometre offsets from it happen to lie: a chest with no head mapped has only its
    shoulders, its point on their line (:mod:`~treeik.retarget.automap`), and the fit turned
    an Adam Lite's chest frame 175 degrees (its orientation target pitched its waist onto its
    stop in every frame: hips and chest 121 and 112 mm off their targets, limb angle 9.9°).
    """
    up_a, up_b = _unit(-leaving), _unit(to_parent)
    if up_a is None or up_b is None:
        return a, b
    return np.vstack([a, up_a]), np.vstack([b, up_b])


def _reach_at(flex: float, L1: float, L2: float) -> float:
    """Hip-to-ankle distance of a leg of thigh ``L1`` and shin ``L2`` [m] bent by ``flex``."""
    return float(np.sqrt(L1 * L1 + L2 * L2 + 2 * L1 * L2 * np.cos(flex)))


def leg_reach(d: np.ndarray, L1: float, L2: float) -> np.ndarray:
    """The hip-to-ankle distances ``d`` [m] a knee target is solved for: within the leg's
    reach, and eased (C¹, tanh) toward the reach at :data:`KNEE_MIN_FLEX` instead of clipped
    at the straight leg.

    An ankle target past the leg's reach (planted, or lifted by a sole pass, farther from the
    hip than the leg is long) put the knee on the hip-ankle line, and near it the knee's
    offset grows as the square root of the reach left: the bundled humanoid's knee targets
    jumped at 380-510 m/s² on the hop clip (a hip's 24) and the hips' yaw, the knees and the
    ankles' roll reversed above 5 rad/s there. A straight knee is also on its stop.
    """
    near, far = _reach_at(KNEE_EASE_FLEX, L1, L2), _reach_at(KNEE_MIN_FLEX, L1, L2)
    d = np.maximum(np.asarray(d, float), abs(L1 - L2) + 1e-9)
    eased = near + (far - near) * np.tanh((d - near) / (far - near))
    return np.where(d > near, eased, d)


def steady_bend(w: np.ndarray, u: np.ndarray, L1: float, forward: np.ndarray | None) -> np.ndarray:
    """Bend directions ``(T, 3)`` of a knee: ``w``, the scaled knee's offset from the hip, made
    normal to the unit hip-ankle lines ``u``; where that is shorter than BEND_HOLD_SHARE of the
    thigh ``L1`` [m] (a straight source leg: its direction is noise), made up to that length
    along ``forward`` ``(T, 3)`` (the foot's, ankle to toe: a knee bends over the toes), normal
    to ``u`` too. Frame by frame, so a chunk of a clip gets the clip's directions.

    A knee that :func:`leg_reach` bends where the source's leg is straight otherwise swung
    sideways with the noise (knee targets at 1,300 m/s², turning the hip's yaw).
    """
    w = np.asarray(w, float) - np.sum(w * u, axis=-1)[:, None] * u
    if forward is None:
        return w
    f = forward - np.sum(forward * u, axis=-1)[:, None] * u
    f /= np.maximum(np.linalg.norm(f, axis=-1), 1e-12)[:, None]
    short = np.maximum(BEND_HOLD_SHARE * L1 - np.linalg.norm(w, axis=-1), 0.0)
    return w + short[:, None] * f
