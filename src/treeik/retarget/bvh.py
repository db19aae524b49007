"""BVH files: read them into a :class:`~treeik.retarget.motion.Motion`, and write one back.

A small reader of our own rather than ``pybvh``, ``bvhio`` or ``bvh``, all evaluated on real CMU
and LAFAN1 files (``scripts/bvh_readers.py``; figures in docs/motion-io.md). pybvh reads
them correctly (positions within 1e-13 of this reader) but accepts NaN and names no line for
most faults, so a validating parse would be needed anyway, and that parse is most of a reader;
bvhio computes in float32 (positions 1e-5 units off) and never returns on a truncated file;
bvh has no forward kinematics. Here the forward kinematics runs over all frames at once in numpy.

Its parts, one module each: :mod:`~treeik.retarget.bvh_hierarchy` (the HIERARCHY),
:mod:`~treeik.retarget.bvh_frames` (the MOTION rows), :mod:`~treeik.retarget.bvh_units` (units,
up axis), :mod:`~treeik.retarget.bvh_fk` (forward kinematics), :mod:`~treeik.retarget.bvh_stream`
(blocks of frames), :mod:`~treeik.retarget.bvh_write` (writing).

Conventions (the usual ones, as MotionBuilder and Blender read BVH):

* ``CHANNELS`` lists rotations in the order they compose: ``Zrotation Yrotation Xrotation``
  is ``R = Rz(a) @ Ry(b) @ Rx(c)`` (intrinsic ``"ZYX"``), angles in degrees.
* A joint's position channels replace its ``OFFSET`` (the root's ``OFFSET`` is its rest
  position, the frames carry its absolute position); components without a channel keep the
  offset's value.
* ``p_child = p_joint + R_world_joint @ offset_child``; an ``End Site`` becomes a joint named
  ``"<parent>_end"`` with its parent's orientation.
* The file is Y up (unless ``up="z"``): the proper rotation ``(x, y, z) -> (z, x, y)`` turns it
  Z up, so BVH's forward +Z becomes +X and its +X (a character's left) becomes +Y; rotations
  are conjugated by it, so the rest pose stays the identity.
* Units: ``scale`` [m per unit], else ``unit``, else :func:`detect_unit`.
"""

from __future__ import annotations

from pathlib import Path

from treeik.errors import MotionError
from treeik.retarget.bvh_fk import to_motion
from treeik.retarget.bvh_frames import parse_frames
from treeik.retarget.bvh_hierarchy import Lines, parse_hierarchy
from treeik.retarget.bvh_stream import BVHStream, open_bvh_stream
from treeik.retarget.bvh_units import (
    C_ZUP_YUP,
    HUMAN_SPAN_M,
    UNITS,
    checked_scale,
    detect_unit,
    up_frame,
)
from treeik.retarget.bvh_write import shortest_rotation, write_bvh
from treeik.retarget.motion import Motion, check_regular

__all__ = [
    "C_ZUP_YUP",
    "HUMAN_SPAN_M",
    "UNITS",
    "BVHStream",
    "detect_unit",
    "open_bvh_stream",
    "read_bvh",
    "shortest_rotation",
    "write_bvh",
]


def read_bvh(
    path: str | Path,
    *,
    scale: float | None = None,
    unit: str | None = None,
    up: str = "y",
) -> Motion:
    """Read a BVH file into a Z-up, metric :class:`Motion` (see the module docstring).

    Raises:
        MotionError: one line naming the file, the line and the reason.
    """
    path = Path(path)
    C = up_frame(up)
    check_regular(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")  # a BOM is dropped
    except OSError as exc:
        raise MotionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    lines = Lines(path, text)
    if not lines.items:
        raise MotionError(f"{path}: empty file")
    joints = parse_hierarchy(lines)
    n_channels = sum(len(j.channels) for j in joints)
    data, dt, row_lines = parse_frames(lines, n_channels)
    s = checked_scale(lines, joints, unit, scale)
    return to_motion(path, joints, data, dt, s, C, row_lines)
