"""A BVH file's forward kinematics over all frames at once in numpy: channel rows → world
positions and rotations, then the Z-up, metric :class:`~treeik.retarget.motion.Motion`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.bvh_hierarchy import POSITION_CHANNELS, ROTATION_CHANNELS, Joint
from treeik.retarget.motion import MAX_POSITION_M, Motion, far_frame, matrices_to_quat


def axis_rotation(axis: str, deg: np.ndarray) -> list[list[Any]]:
    """The rotation by ``deg`` [°] about ``axis`` ("X", "Y" or "Z") as 3 x 3 entries: (T,)
    arrays, or the constants 0.0 and 1.0 (what :func:`compose` skips)."""
    r = np.radians(deg)
    c, s = np.cos(r), np.sin(r)
    R: list[list[Any]] = [[0.0] * 3 for _ in range(3)]
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    k = 3 - i - j
    R[k][k] = 1.0
    R[i][i], R[i][j], R[j][i], R[j][j] = c, -s, s, c
    return R


def compose(A: list[list[Any]], B: list[list[Any]]) -> list[list[Any]]:
    """``A @ B`` entry by entry, the terms with a constant 0 left out and a constant 1 not
    multiplied: two elementary rotations share an axis' zeros, so a joint's 3 channels compose
    in ~20 products of (T,) arrays, where two (T, 3, 3) matmuls cost 5x more."""
    out: list[list[Any]] = [[0.0] * 3 for _ in range(3)]
    for i in range(3):
        for k in range(3):
            acc: Any = 0.0
            for j in range(3):
                a, b = A[i][j], B[j][k]
                if _is(a, 0.0) or _is(b, 0.0):
                    continue
                term = b if _is(a, 1.0) else a if _is(b, 1.0) else a * b
                acc = term if _is(acc, 0.0) else acc + term
            out[i][k] = acc
    return out


def _is(x: Any, constant: float) -> bool:
    """Whether the entry ``x`` is the constant ``constant`` (not an array)."""
    return isinstance(x, float) and x == constant


def forward_kinematics(joints: list[Joint], data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (T, J, 3) [file units] and rotation matrices (T, J, 3, 3), file frame."""
    T, J = data.shape[0], len(joints)
    pos = np.zeros((T, J, 3))
    rot = np.zeros((T, J, 3, 3))
    col = 0
    for j, joint in enumerate(joints):
        t_local = np.broadcast_to(joint.offset, (T, 3)).copy()
        E: list[list[Any]] | None = None
        for c in joint.channels:  # rotations compose in the listed order
            if c in POSITION_CHANNELS:
                t_local[:, POSITION_CHANNELS[c]] = data[:, col]
            else:
                A = axis_rotation(ROTATION_CHANNELS[c], data[:, col])
                E = A if E is None else compose(E, A)
            col += 1
        if E is None:
            R = np.broadcast_to(np.eye(3), (T, 3, 3))
        else:
            R = np.empty((T, 3, 3))
            for a in range(3):
                for b in range(3):
                    R[:, a, b] = E[a][b]
        p = joint.parent
        if p < 0:
            pos[:, j], rot[:, j] = t_local, R
        else:
            pos[:, j] = pos[:, p] + np.einsum("tab,tb->ta", rot[:, p], t_local)
            rot[:, j] = rot[:, p] @ R
    return pos, rot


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
        pos, R_world = forward_kinematics(joints, data)
        perm = permutation(C)  # C @ v == v[perm]: a permutation of the axes, by indexing
        positions = s * pos[..., perm]
    t = far_frame(positions)
    if t is not None:
        raise MotionError(
            f"{path}:{row_lines[t]}: a joint is beyond {MAX_POSITION_M:g} m of the origin "
            f"(at {s:g} m per unit)"
        )
    rotations = matrices_to_quat(R_world[..., perm[:, None], perm])  # C R C^T: seen Z up
    offsets = s * np.array([j.offset for j in joints])[:, perm]
    return Motion(
        joint_names=tuple(j.name for j in joints),
        parents=tuple(j.parent for j in joints),
        offsets=offsets,
        positions=positions,
        rotations=rotations,
        fps=1.0 / dt,
        source=str(path),
    )
