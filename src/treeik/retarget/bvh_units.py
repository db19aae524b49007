"""A BVH file's units and up axis: metres per file unit (given, or detected from the skeleton's
span, :func:`detect_unit`) and the rotation that turns a Y-up file Z up."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.bvh_hierarchy import Joint, Lines
from treeik.retarget.motion import MAX_POSITION_M, Motion

#: Metres per file unit of the length units BVH files come in.
UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    # The CMU database's ASF/AMC length unit (0.45 inch... inverted: 1/0.45 inch); its BVH
    # conversions keep it (hips about 17.9 units above the floor).
    "cmu": 0.0254 / 0.45,
}
#: A human's "span" (two longest root-to-leaf chains in different subtrees: foot to hand
#: through the hips) [m]; detect_unit picks the unit that brings a skeleton closest to it.
#: Measured: CMU 12_01 2.22 m, LAFAN1 2.36 m, pybvh's fixtures 2.5-2.7 m.
HUMAN_SPAN_M = 2.3

#: BVH's Y-up frame → MuJoCo's Z-up frame: (x, y, z) → (z, x, y), a proper rotation.
C_ZUP_YUP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def skeleton_span(joints: Sequence[Joint] | Motion) -> float:
    """Sum of the two longest root-to-leaf chain lengths in different subtrees of the root."""
    if isinstance(joints, Motion):
        parents, offsets = joints.parents, joints.offsets
    else:
        parents = tuple(j.parent for j in joints)
        offsets = np.array([j.offset for j in joints])
    J = len(parents)
    depth = np.zeros(J)
    branch = [-1] * J
    for j, p in enumerate(parents):
        if p >= 0:
            depth[j] = depth[p] + float(np.linalg.norm(offsets[j]))
            branch[j] = j if parents[p] < 0 else branch[p]
    best: dict[int, float] = {}
    for j in range(J):
        if branch[j] >= 0:
            best[branch[j]] = max(best.get(branch[j], 0.0), depth[j])
    top = sorted(best.values(), reverse=True)
    return float(sum(top[:2]))


def detect_unit(span_units: float) -> str:
    """The unit (a key of :data:`UNITS`) that makes a skeleton's span closest to a human's.

    The span is the sum of the two longest root-to-leaf chains in different subtrees of the
    root (foot to hand through the hips: 2.2-2.7 m for an adult), in file units; it does not
    depend on the rest pose. The units are 2.2× or more apart, so any span between 1.55 m
    and 3.4 m is read in the right unit.

    >>> detect_unit(39.4), detect_unit(236.0), detect_unit(2.2), detect_unit(98.0)
    ('cmu', 'cm', 'm', 'inch')
    """
    if not (math.isfinite(span_units) and span_units > 0.0):
        return "m"
    return min(UNITS, key=lambda u: abs(math.log(span_units * UNITS[u] / HUMAN_SPAN_M)))


def up_frame(up: str) -> np.ndarray:
    if up == "y":
        return C_ZUP_YUP
    if up == "z":
        return np.eye(3)
    raise MotionError(f"up axis must be 'y' or 'z', got {up!r}")


def file_scale(unit: str | None, scale: float | None, span: float, where: str) -> float:
    if scale is not None:
        if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
            raise MotionError(f"{where}: scale must be a positive number [m/unit], got {scale!r}")
        return float(scale)
    if unit is None:
        unit = detect_unit(span)
    if unit not in UNITS:
        raise MotionError(f"{where}: unknown unit {unit!r} (one of {', '.join(UNITS)})")
    return UNITS[unit]


def checked_scale(
    lines: Lines, joints: Sequence[Joint], unit: str | None, scale: float | None
) -> float:
    """The file's metres per unit (:func:`file_scale`), every OFFSET checked within
    MAX_POSITION_M at it (an error naming the OFFSET's line)."""
    with np.errstate(over="ignore", invalid="ignore"):  # absurd offsets: refused just below
        s = file_scale(unit, scale, skeleton_span(joints), str(lines.path))
    for j in joints:
        if not np.all(np.abs(j.offset) * s <= MAX_POSITION_M):
            raise lines.error(f"OFFSET beyond {MAX_POSITION_M:g} m (at {s:g} m per unit)", j.line)
    return s
