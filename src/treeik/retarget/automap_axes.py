"""Joint centres from joint axes (:mod:`treeik.retarget.automap`): the point nearest a run of
axes, the runs that share one, the knee or elbow across a limb. Axes locate a joint whatever
body carries it."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from treeik.retarget.automap_rest import BALL, HINGE, RestPose

__all__ = [
    "CLUSTER_TOL_FRACTION",
    "CLUSTER_TOL_M",
    "SWING_MIN_ANGLE",
    "SWING_TIE_FRACTION",
    "cluster",
    "is_twist",
    "line_distance",
    "nearest_point",
    "on_axis_nearest",
    "swing_joint",
]

#: [rad]: a knee or elbow axis is at least this far (60°) from the limb's segments.
SWING_MIN_ANGLE = np.pi / 3
#: A later hinge is the knee or elbow only when this share farther from both ends than an
#: earlier one: a ToddlerBot 2xc's 9 cm hand on its 9 cm forearm put the wrist pitch 89.6 mm
#: from both ends against its elbow's 88.1 mm, and the wrist was taken for the elbow.
SWING_TIE_FRACTION = 0.1
#: A joint joins a cluster (hip, ankle, ...) while every axis of the run stays within
#: max(CLUSTER_TOL_M, CLUSTER_TOL_FRACTION x the cluster's distance to the knee/elbow) of
#: the run's common point [m].
CLUSTER_TOL_M = 0.03
CLUSTER_TOL_FRACTION = 0.1


def nearest_point(rest: RestPose, joints: Sequence[int]) -> tuple[np.ndarray, float]:
    """The point nearest (least squares) to the joints' axes (a ball joint: its centre), and
    the largest distance from it to one of them [m]."""
    A = np.zeros((3, 3))
    rhs = np.zeros(3)
    anchors = np.array([rest.anchor(j) for j in joints])
    for j, a in zip(joints, anchors, strict=True):
        if int(rest.mj.jnt_type[j]) == HINGE:
            u = rest.axis(j)
            P = np.eye(3) - np.outer(u, u)
        else:
            P = np.eye(3)
        A += P
        rhs += P @ a
    eps = 1e-6  # directions no axis fixes (one axis alone) take the anchors' mean
    p = np.linalg.solve(A + eps * np.eye(3), rhs + eps * anchors.mean(axis=0))
    return p, max(line_distance(rest, j, p) for j in joints)


def line_distance(rest: RestPose, j: int, p: np.ndarray) -> float:
    r = p - rest.anchor(j)
    if int(rest.mj.jnt_type[j]) == HINGE:
        u = rest.axis(j)
        r = r - u * (u @ r)
    return float(np.linalg.norm(r))


def cluster(rest: RestPose, joints: Sequence[int], pivot: np.ndarray) -> list[int]:
    """The longest run of ``joints`` (in the given order) whose axes share one point within
    tolerance; the tolerance grows with the run's distance to ``pivot`` (the knee or elbow)."""
    run: list[int] = []
    for j in joints:
        if int(rest.mj.jnt_type[j]) not in (HINGE, BALL):
            continue
        p, spread = nearest_point(rest, [*run, j])
        tol = max(CLUSTER_TOL_M, CLUSTER_TOL_FRACTION * float(np.linalg.norm(p - pivot)))
        if run and (spread > tol or parallel_apart(rest, run, j)):
            break
        run.append(j)
    return run


def is_twist(rest: RestPose, j: int, near: np.ndarray) -> bool:
    """Whether hinge ``j``'s axis runs along the segment from ``near`` to its anchor (within
    30°): it turns the limb about itself."""
    d = rest.anchor(j) - near
    n = float(np.linalg.norm(d))
    return int(rest.mj.jnt_type[j]) == HINGE and n > 1e-6 and abs(rest.axis(j) @ d) / n > 0.87


def parallel_apart(rest: RestPose, run: Sequence[int], j: int) -> bool:
    """Whether hinge ``j`` is parallel to one of ``run`` but not on its line: two such axes
    never meet, so they are two joints (an ankle and a toe), not one joint centre."""
    if int(rest.mj.jnt_type[j]) != HINGE:
        return False
    u = rest.axis(j)
    for i in run:
        parallel = int(rest.mj.jnt_type[i]) == HINGE and abs(rest.axis(i) @ u) > 0.95
        if parallel and line_distance(rest, i, rest.anchor(j)) > CLUSTER_TOL_M / 2:
            return True
    return False


def swing_joint(
    rest: RestPose, joints: Sequence[int], end: np.ndarray, *, below: bool = False
) -> int:
    """The hinge across the limb farthest from both of its ends (knee, elbow), or -1; of two
    within :data:`SWING_TIE_FRACTION` of each other, the nearer the limb's root.

    The limb's near end, seen from a candidate, is the point nearest all joint axes before
    it (the hip or shoulder even when those joints' bodies are spread out, as on a G1); the
    far end is ``end``, or with ``below`` (a leg, ``end`` its sole) the point at ``end``'s
    height straight under the candidate: the outer toe corner of a ToddlerBot 2xc's left foot
    (9.8 cm from its ankle pitch, the knee 9.2 cm from the hip) made the ankle pitch its knee."""
    best, best_d = -1, 0.0
    cos_max = np.cos(SWING_MIN_ANGLE)
    for i, j in enumerate(joints):
        if int(rest.mj.jnt_type[j]) != HINGE or i == 0:
            continue
        start, _ = nearest_point(rest, joints[:i])
        p, u = rest.anchor(j), rest.axis(j)
        far = np.array([p[0], p[1], end[2]]) if below else end
        d_in, d_out = p - start, far - p
        n_in, n_out = np.linalg.norm(d_in), np.linalg.norm(d_out)
        if n_in < 1e-6 or n_out < 1e-6:
            continue
        if abs(u @ d_in) / n_in > cos_max or abs(u @ d_out) / n_out > cos_max:
            continue  # a twist joint (yaw along the limb), not a knee
        d = min(n_in, n_out)
        if d > best_d * (1.0 + SWING_TIE_FRACTION):
            best, best_d = j, d
    return best


def on_axis_nearest(rest: RestPose, j: int, q: np.ndarray) -> np.ndarray:
    """The point of hinge ``j``'s axis nearest to ``q`` (a knee above its ankle)."""
    p, u = rest.anchor(j), rest.axis(j)
    return p + u * (u @ (q - p))
