"""Automatic scaling and rest-pose alignment of a source skeleton to a robot.

**Scaling (limb lengths).** The mapped keypoints form a tree: each keypoint's parent is the
nearest mapped ancestor of its source joint. Every bone of that tree (parent → child) is scaled
to the robot's length between the two robot points in the robot's rest pose, keeping the
source's direction at every frame:

    p'_child(t) = p'_parent(t) + (L_robot / L_source) (p_child(t) − p_parent(t))

and a root keypoint moves by ``s_root`` = robot leg length / source leg length (the chains from
the root to the contact keypoints), so strides match the robot's legs. A source without a
hierarchy (a keypoint file without ``parents``) is scaled as a whole by the ratio of heights
(the vertical extent of the mapped points: the robot's rest pose against the first frame).

**Rest alignment (no per-dialect offsets).** A source joint's frame is the identity in the
source's rest pose, whatever that pose is (a T-pose, or LAFAN1's). For each keypoint we find
``Q_k``: the world orientation that joint's frame would have if the source stood in the robot's
rest pose, by turning its rest bone directions onto the robot's (a best-fit rotation over the
mapped children; with one child, the smallest swing on top of the parent's ``Q``, so the twist
follows the parent; a leaf keeps its parent's). An orientation target is then

    R*_frame(t) = R_source(t) · Q_kᵀ · R_frame,rest

which is the robot's rest orientation when the source is in the robot's rest pose, turned by
whatever the source turns.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from treeik.errors import MotionError
from treeik.model import RobotModel, frame_pose
from treeik.retarget.mapping import RetargetMap, point_site
from treeik.retarget.motion import Motion

__all__ = ["Alignment", "align", "keypoint_tree", "quat_to_matrices", "robot_points"]

_EPS = 1e-9  # [m]: bones shorter than this have no direction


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
    """

    positions: np.ndarray
    rotations: np.ndarray | None
    parents: np.ndarray
    bone_scale: np.ndarray
    root_scale: float
    rest_points: np.ndarray
    rest_rotations: np.ndarray
    q_rest: np.ndarray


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


def quat_to_matrices(wxyz: np.ndarray) -> np.ndarray:
    """``(..., 4)`` unit quaternions wxyz → ``(..., 3, 3)`` rotation matrices."""
    w, x, y, z = np.moveaxis(np.asarray(wxyz, dtype=float), -1, 0)
    R = np.empty((*w.shape, 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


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


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])  # a half turn about any axis normal to a
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K * ((1 - c) / (s * s))


def _best_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R minimising Σ‖R aᵢ − bᵢ‖² over rows of ``a`` and ``b`` (Kabsch)."""
    U, _, Vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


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
    rest_src = motion.rest_positions()[joints]  # (K, 3), joint frames = world axes at rest
    rest_pts, rest_rot = robot_points(robot, point_frames(m), q_rest)

    scale = np.ones(K)
    for i in range(K):
        p = parents[i]
        if p < 0:
            continue
        ls = float(np.linalg.norm(rest_src[i] - rest_src[p]))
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
        root_scale = _root_scale(m, parents, rest_src, rest_pts, scale)
    scale[parents < 0] = root_scale

    src = motion.positions[:, joints]  # (T, K, 3)
    out = np.empty_like(src)
    for i in range(K):  # parents first: keypoints follow the joints' hierarchy order
        p = parents[i]
        if p < 0:
            out[:, i] = root_scale * src[:, i]
        else:
            out[:, i] = out[:, p] + scale[i] * (src[:, i] - src[:, p])

    rotations = None
    if motion.rotations is not None:
        Q = _rest_alignment(parents, rest_src, rest_pts)
        R_src = quat_to_matrices(motion.rotations[:, joints])  # (T, K, 3, 3)
        offset = np.einsum("kji,kjl->kil", Q, rest_rot)  # Q_kᵀ R_frame,rest
        rotations = R_src @ offset[None]
    return Alignment(out, rotations, parents, scale, root_scale, rest_pts, rest_rot, q_rest)


def _root_scale(
    m: RetargetMap,
    parents: np.ndarray,
    rest_src: np.ndarray,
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
            source_len += float(np.linalg.norm(rest_src[j] - rest_src[p]))
            j = p
    if source_len > _EPS:
        return robot_len / source_len
    bones = scale[parents >= 0]
    return float(np.median(bones)) if bones.size else 1.0


def _rest_alignment(parents: np.ndarray, rest_src: np.ndarray, rest_pts: np.ndarray) -> np.ndarray:
    """``Q_k`` per keypoint: its joint frame's orientation with the source in the robot's rest."""
    K = len(parents)
    Q = np.tile(np.eye(3), (K, 1, 1))
    for i in range(K):  # parents before children
        kids = [c for c in range(K) if parents[c] == i]
        pairs = []
        for c in kids:
            a, b = _unit(rest_src[c] - rest_src[i]), _unit(rest_pts[c] - rest_pts[i])
            if a is not None and b is not None:
                pairs.append((a, b))
        base = Q[parents[i]] if parents[i] >= 0 else np.eye(3)
        if len(pairs) >= 2:
            a = np.array([p[0] for p in pairs])
            b = np.array([p[1] for p in pairs])
            if np.linalg.matrix_rank(a, tol=1e-3) >= 2:
                Q[i] = _best_rotation(a, b)
                continue
        if pairs:
            a, b = pairs[0]
            Q[i] = _swing(base @ a, b) @ base
        else:
            Q[i] = base
    return Q
