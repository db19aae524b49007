"""Writing a :class:`~treeik.retarget.motion.Motion` as BVH (:func:`write_bvh`); a motion of
positions only gets the orientations that point each joint's rest offsets at its children."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.bvh_units import file_scale, up_frame
from treeik.retarget.motion import Motion, matrices_to_quat, quat_to_matrices, write_atomic
from treeik.rotations import best_rotation, matrix_to_euler, shortest_rotation

#: The rotation orders write_bvh writes.
ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def _rotations_from_positions(motion: Motion) -> np.ndarray:
    """World orientations (T, J, 4) wxyz that turn each joint's rest child offsets toward its
    children's positions (Kabsch over the children; one child: the shortest rotation)."""
    T, J = motion.n_frames, len(motion.joint_names)
    R = np.tile(np.eye(3), (T, J, 1, 1))
    P = motion.positions
    for j in range(J):
        kids = [k for k in motion.children(j) if np.linalg.norm(motion.offsets[k]) > 1e-9]
        if not kids:
            p = motion.parents[j]
            R[:, j] = R[:, p] if p >= 0 else np.eye(3)
            continue
        A = motion.offsets[kids]  # (K, 3) rest
        B = P[:, kids] - P[:, j : j + 1]  # (T, K, 3) now
        if len(kids) == 1:
            R[:, j] = shortest_rotation(A[0], B[:, 0])
        else:
            R[:, j] = best_rotation(A, B)
    return matrices_to_quat(R)


def write_bvh(
    motion: Motion,
    path: str | Path,
    *,
    order: str = "ZYX",
    unit: str = "m",
    scale: float | None = None,
    up: str = "y",
    digits: int = 10,
) -> Path:
    """Write ``motion`` as BVH (atomic: a temp file renamed into place).

    Joints named ``"<parent>_end"`` without children become End Sites; every other joint gets
    3 rotation channels in ``order`` (roots also 3 position channels). A motion without
    rotations (keypoints) is given the orientations that point each joint's rest offsets at its
    children (:func:`_rotations_from_positions`); its non-root positions are then those of a
    rigid skeleton with the motion's offsets.

    Args:
        order: rotation order of every joint: one of XYZ, XZY, YXZ, YZX, ZXY, ZYX.
        unit, scale: the file's length unit (``scale`` [m per unit] wins).
        up: the file's up axis (``"y"``, BVH's usual, or ``"z"``).
        digits: significant digits of every number.
    """
    path = Path(path)
    order = order.upper()
    if order not in ORDERS:
        raise MotionError(f"{path}: rotation order must be one of {', '.join(ORDERS)}")
    s = file_scale(unit, scale, 1.0, str(path))
    C = up_frame(up)
    T, J = motion.n_frames, len(motion.joint_names)
    names, parents = motion.joint_names, motion.parents
    children = [motion.children(j) for j in range(J)]
    end = [
        not children[j] and parents[j] >= 0 and names[j] == f"{names[parents[j]]}_end"
        for j in range(J)
    ]
    for name in names:
        if not name or any(ch.isspace() for ch in name) or "{" in name or "}" in name:
            raise MotionError(f"{path}: joint name {name!r} cannot be written to BVH")
    quat = motion.rotations if motion.rotations is not None else _rotations_from_positions(motion)
    Rw = C.T @ quat_to_matrices(quat) @ C  # world rotations in the file's frame
    offsets = motion.offsets @ C / s  # rows: C^T @ offset
    root_pos = motion.positions @ C / s
    columns: list[np.ndarray] = []
    fmt = f"{{:.{digits}g}}"
    rot_ch = " ".join(f"{a}rotation" for a in order)
    head: list[str] = ["HIERARCHY"]

    def block(j: int, depth: int) -> None:
        ind = "\t" * depth
        if end[j]:
            head.append(f"{ind}End Site")
        else:
            head.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        head.append(f"{ind}{{")
        head.append(f"{ind}\tOFFSET " + " ".join(fmt.format(v) for v in offsets[j]))
        if not end[j]:
            if parents[j] < 0:
                head.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot_ch}")
                columns.append(root_pos[:, j])
            else:
                head.append(f"{ind}\tCHANNELS 3 {rot_ch}")
            R_parent = Rw[:, parents[j]] if parents[j] >= 0 else np.eye(3)
            R_local = np.swapaxes(R_parent, -1, -2) @ Rw[:, j]
            with warnings.catch_warnings():  # gimbal lock: the angles still give the rotation
                warnings.simplefilter("ignore", UserWarning)
                columns.append(matrix_to_euler(R_local, order, degrees=True))
            kids = children[j]
            for k in kids:
                block(k, depth + 1)
            if not kids:  # BVH wants a leaf joint to end in an End Site
                head.append(f"{ind}\tEnd Site")
                head.append(f"{ind}\t{{")
                head.append(f"{ind}\t\tOFFSET 0 0 0")
                head.append(f"{ind}\t}}")
        head.append(f"{ind}}}")

    for r in (j for j in range(J) if parents[j] < 0):
        block(r, 0)
    data = np.concatenate(columns, axis=1)
    row = " ".join([f"%.{digits}g"] * data.shape[1])
    body = "\n".join(row % tuple(r) for r in data)
    text = "\n".join(
        [*head, "MOTION", f"Frames: {T}", f"Frame Time: {fmt.format(1.0 / motion.fps)}", body]
    )
    return write_atomic(path, text + "\n")
