"""A BVH file's forward kinematics over all frames at once in numpy: channel rows → world
positions and orientations, then the Z-up, metric :class:`~treeik.retarget.motion.Motion`.

The work goes a depth of the tree at a time (a few NumPy calls over every joint of one depth
or one rotation order), with orientations as quaternions composed from the channels' half
angles: composing 3 x 3 matrices joint by joint and converting them afterwards (Shepperd's
method, four cases) cost a 10 s CMU clip at 120 Hz 17 ms of its 21 ms read. Each frame's
numbers are its own (no reduction across frames), so a block of frames gives the whole
file's frames to the bit (:mod:`~treeik.retarget.bvh_stream`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.bvh_hierarchy import POSITION_CHANNELS, ROTATION_CHANNELS, Joint
from treeik.retarget.motion import MAX_POSITION_M, Motion, far_frame
from treeik.rotations import quat_to_matrix

#: Axis name → its index in a quaternion's vector part.
_AXIS = {"X": 0, "Y": 1, "Z": 2}
#: Degrees → half the angle in radians in one product: ``np.radians(a) * 0.5`` bit for bit
#: (halving is exact, so it may come before the product's rounding).
_HALF_RADIAN = np.pi / 180.0 * 0.5


def forward_kinematics(joints: list[Joint], data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (T, J, 3) [file units] and orientations ``(4, T, J)`` (w, x, y, z
    components first), file frame: ``p_child = p_joint + R_world_joint @ t_child``."""
    T = data.shape[0]
    Q = _joint_quaternions(joints, data)  # (4, J, T)
    R = quat_to_matrix(Q.transpose(1, 2, 0))  # (J, T, 3, 3)
    t_local = np.empty((len(joints), T, 3))
    t_local[:] = np.array([j.offset for j in joints], dtype=float)[:, None]
    col = 0
    for j, joint in enumerate(joints):  # position channels replace their offset components
        for c in joint.channels:
            if c in POSITION_CHANNELS:
                t_local[j, :, POSITION_CHANNELS[c]] = data[:, col]
            col += 1
    pos = t_local.copy()  # the roots' positions; the others' filled depth by depth
    for idx, par in _depths(joints)[1:]:
        pos[idx] = pos[par] + np.einsum("ntab,ntb->nta", R[par], t_local[idx])
    return pos.transpose(1, 0, 2), Q.transpose(0, 2, 1)


def _depths(joints: list[Joint]) -> list[tuple[list[int], list[int]]]:
    """The joints at each depth of the tree, the roots first, with their parents."""
    depth: list[int] = []
    for joint in joints:  # a parent comes before its children
        depth.append(0 if joint.parent < 0 else depth[joint.parent] + 1)
    levels = [[j for j in range(len(joints)) if depth[j] == d] for d in range(max(depth) + 1)]
    return [(idx, [joints[j].parent for j in idx]) for idx in levels]


def world_quaternions(joints: list[Joint], data: np.ndarray) -> np.ndarray:
    """World orientations ``(4, T, J)`` (w, x, y, z components first), file frame: each
    joint's rotation channels composed in the listed order (``Zrotation Yrotation Xrotation``
    is ``Rz(a) Ry(b) Rx(c)``), then the parent's orientation before it."""
    return _joint_quaternions(joints, data).transpose(0, 2, 1)


def _joint_quaternions(joints: list[Joint], data: np.ndarray) -> np.ndarray:
    """:func:`world_quaternions` as ``(4, J, T)``: joints before frames, so that a depth's
    joints and their parents are whole rows to gather and store, not columns (the same
    numbers, bit for bit; the sines and cosines are most of what is left)."""
    T, J = data.shape[0], len(joints)
    local = np.zeros((4, J, T))
    local[0] = 1.0
    orders: dict[tuple[int, ...], tuple[list[int], list[list[int]]]] = {}
    col = 0
    for j, joint in enumerate(joints):
        axes, cols = [], []
        for c in joint.channels:
            if c in ROTATION_CHANNELS:
                axes.append(_AXIS[ROTATION_CHANNELS[c]])
                cols.append(col)
            col += 1
        if axes:  # joints with one rotation order are composed together
            members = orders.setdefault(tuple(axes), ([], []))
            members[0].append(j)
            members[1].append(cols)
    channels = np.ascontiguousarray(data.T)  # (C, T)
    for axes, (idx, cols) in orders.items():
        half = channels[np.array(cols)] * _HALF_RADIAN  # (n, channels, T)
        c, s = np.cos(half), np.sin(half)
        q = [c[:, 0], *np.zeros((3, len(idx), T))]
        q[1 + axes[0]] = s[:, 0]
        for i in range(1, len(axes)):
            q = _times_axis(q, axes[i], c[:, i], s[:, i])
        for k in range(4):  # component by component: no (4, n, T) stack of the list first
            local[k, idx] = q[k]
    world = local.copy()
    for idx, par in _depths(joints)[1:]:
        _times_into(world, idx, world[:, par], local[:, idx])
    return world


def _times_axis(q: list[np.ndarray], k: int, c: np.ndarray, s: np.ndarray) -> list[np.ndarray]:
    """``q ⊗ (c, s e_k)``: ``q`` turned further about its own axis ``k`` (c, s: the cosine and
    sine of half the angle)."""
    w, v = q[0], q[1:]
    a, b = (k + 1) % 3, (k + 2) % 3
    out = [w * c - v[k] * s, *v]
    out[1 + k] = v[k] * c + w * s
    out[1 + a] = v[a] * c + v[b] * s
    out[1 + b] = v[b] * c - v[a] * s
    return out


def _times_into(out: np.ndarray, idx: list[int], p: np.ndarray, q: np.ndarray) -> None:
    """``out[:, idx] = p ⊗ q``, the Hamilton product of ``(4, ...)`` component stacks, each
    component stored as it is made (no stack of the four, then a copy of it)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    out[0, idx] = pw * qw - px * qx - py * qy - pz * qz
    out[1, idx] = pw * qx + px * qw + py * qz - pz * qy
    out[2, idx] = pw * qy - px * qz + py * qw + pz * qx
    out[3, idx] = pw * qz + px * qy - py * qx + pz * qw


def permutation(C: np.ndarray) -> np.ndarray:
    """The axis order ``perm`` with ``C @ v == v[perm]`` for a permutation matrix ``C``."""
    return np.argmax(C, axis=1)


def to_motion(
    path: Path,
    joints: list[Joint],
    data: np.ndarray,
    dt: float,
    s: float,
    C: np.ndarray,
    row_lines: Sequence[int],
) -> Motion:
    """The :class:`Motion` of channel rows ``data`` (any run of a file's frames: each frame's
    forward kinematics is its own, so a block of frames reads as the same frames of the whole
    file, to the bit); ``row_lines`` are their line numbers, for the error."""
    with np.errstate(over="ignore", invalid="ignore"):  # absurd values: refused just below
        pos, quaternions = forward_kinematics(joints, data)
        perm = permutation(C)  # C @ v == v[perm]: a permutation of the axes, by indexing
        # Stored (T, J, 3) C-contiguous, an axis at a time (FK's (J, T) layout read once).
        positions = np.empty(pos.shape)
        for k in range(3):
            np.multiply(pos[..., perm[k]], s, out=positions[..., k])
    t = far_frame(positions)
    if t is not None:
        raise MotionError(
            f"{path}:{row_lines[t]}: a joint is beyond {MAX_POSITION_M:g} m of the origin "
            f"(at {s:g} m per unit)"
        )
    # C R C^T, seen Z up: the vector part's axes permuted (C is a proper rotation); w >= 0;
    # (T, J, 4) C-contiguous, a component at a time
    rotations = np.empty((*positions.shape[:2], 4))
    for k, axis in enumerate((0, *(1 + perm))):
        rotations[..., k] = quaternions[axis]
    np.negative(rotations, out=rotations, where=rotations[..., :1] < 0.0)
    offsets = s * np.array([j.offset for j in joints])[:, perm]
    # Checked here (the positions' bound just above; data the frame parse found finite gives
    # finite unit quaternions): the Motion owns these fresh C-contiguous arrays without copying
    # or checking them again (the same layout and bits as the copies Motion(...) makes).
    return Motion.of_checked(
        joint_names=tuple(j.name for j in joints),
        parents=tuple(j.parent for j in joints),
        offsets=offsets,
        positions=positions,
        rotations=rotations,
        fps=1.0 / dt,
        source=str(path),
    )
