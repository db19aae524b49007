"""Collision avoidance for the QP: which geom pairs mink's ``CollisionAvoidanceLimit`` watches.

mink does the math (a velocity bound along each pair's contact normal, active within the
detection distance). treeik chooses the pairs:

* ``pairs = "self"``: every pair of the robot's geoms that can collide by contype/conaffinity,
  minus geoms of one body or weld, parent–child bodies, sibling bodies (children of one body,
  such as the two thighs at the pelvis) and pairs that already touch in the home configuration
  (by design overlapping shapes), each of these reported in :attr:`CollisionPairs.dropped`;
* ``pairs = [(A, B), ...]``: each side a geom name, a body name (the geoms of its subtree, e.g.
  ``left_forearm``) or a list of names. A pair named this way that already penetrates in the
  start configuration is an error naming it: the limit can only stop it getting worse;
* ``environment``: geoms that are not part of the robot (the floor, obstacles), paired with
  every robot geom (``"self"``) or named in ``pairs``;
* ``exclude``: pairs (as in ``pairs``) left out.

Distances are signed [m] (negative: penetration), by MuJoCo's ``mj_geomDistance``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mink
import mujoco
import numpy as np

from treeik.errors import SolverError, closest_first
from treeik.model import RobotModel

#: [m]: mj_geomDistance reports distances up to this bound when asked for the closest pairs.
_DISTMAX = 10.0


@dataclass(frozen=True)
class CollisionSettings:
    """The ``collision`` setting of the QP solver.

    Attributes:
        pairs: ``"self"`` or a list of (side A, side B); a side is a geom name, a body name
            (its subtree's geoms) or a list of names.
        exclude: pairs (same form) to leave out.
        environment: names of geoms (or bodies) outside the robot to avoid: the floor,
            obstacles. With ``pairs = "self"`` each is paired with every robot geom.
        minimum_distance: distance to keep between the geoms of a pair [m] (>= 0).
        detection_distance: distance below which a pair is watched [m] (> minimum_distance).
        gain: share of the remaining gap a tick may close, in (0, 1] (mink's gain).
    """

    pairs: str | Sequence[Any] = "self"
    exclude: Sequence[Any] = ()
    environment: Sequence[str] = ()
    minimum_distance: float = 0.01
    detection_distance: float = 0.05
    gain: float = 0.85

    @classmethod
    def from_value(cls, value: object) -> CollisionSettings:
        """A setting given as ``CollisionSettings``, a mapping of its fields, or ``"self"``."""
        if isinstance(value, CollisionSettings):
            return value
        if value == "self":
            return cls()
        if not isinstance(value, Mapping):
            raise SolverError(
                "QP setting collision must be 'self' or a table with keys pairs, exclude, "
                f"environment, minimum_distance, detection_distance, gain; got {value!r}"
            )
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(value) - names)
        if unknown:
            raise SolverError(
                f"QP setting collision: unknown key {unknown[0]!r}; valid: {', '.join(names)}"
            )
        return cls(**value)


@dataclass
class CollisionPairs:
    """The geom pairs chosen for one model and setting, with the ones left out and why."""

    pairs: list[tuple[int, int]]
    names: list[tuple[str, str]]
    dropped: list[tuple[str, str, str]] = field(default_factory=list)  # (a, b, reason)


def _number(name: str, value: object, low: float, strict: bool) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < low or (strict and value == low):
        op = ">" if strict else ">="
        raise SolverError(f"QP setting collision.{name} must be a number {op} {low}, got {value!r}")
    return float(value)


def _geom_name(mj: mujoco.MjModel, g: int) -> str:
    return mj.geom(g).name or f"geom{g}"


def _robot_geoms(model: RobotModel) -> list[int]:
    """Geoms on bodies that some joint moves (the robot), in id order."""
    mj = model.mj
    moving = np.zeros(mj.nbody, dtype=bool)
    for b in range(1, mj.nbody):  # parent-first order
        moving[b] = mj.body_dofnum[b] > 0 or moving[mj.body_parentid[b]]
    return [g for g in range(mj.ngeom) if moving[mj.geom_bodyid[g]]]


def _side(model: RobotModel, side: object, where: str) -> list[int]:
    """Geom ids of one side of a pair: a geom name, a body name (its subtree) or a list."""
    mj = model.mj
    names = [side] if isinstance(side, str) else side
    if not isinstance(names, Sequence) or isinstance(names, str) or not names:
        raise SolverError(f"{where} must be a geom or body name or a list of them, got {side!r}")
    out: list[int] = []
    for name in names:
        if not isinstance(name, str):
            raise SolverError(f"{where}: expected a name, got {name!r}")
        g = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g >= 0:
            out.append(g)
            continue
        b = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, name)
        if b < 0:
            geoms = [mj.geom(i).name for i in range(mj.ngeom) if mj.geom(i).name]
            bodies = [mj.body(i).name for i in range(mj.nbody) if mj.body(i).name]
            raise SolverError(
                f"{where}: no geom or body named {name!r}; geoms and bodies: "
                f"{closest_first(name, geoms + bodies)}"
            )
        sub = [i for i in range(mj.nbody) if _in_subtree(mj, i, b)]
        out.extend(g for g in range(mj.ngeom) if mj.geom_bodyid[g] in sub)
    return sorted(set(out))


def _in_subtree(mj: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(mj.body_parentid[body])
    return root == 0


def _can_collide(mj: mujoco.MjModel, a: int, b: int) -> bool:
    return bool(mj.geom_contype[a] & mj.geom_conaffinity[b]) or bool(
        mj.geom_contype[b] & mj.geom_conaffinity[a]
    )


def _structural(mj: mujoco.MjModel, a: int, b: int) -> str | None:
    """Why mink (or treeik, for siblings) leaves a pair out by structure, or None."""
    wa, wb = mj.body_weldid[mj.geom_bodyid[a]], mj.body_weldid[mj.geom_bodyid[b]]
    if wa == wb:
        return "same body or weld"
    pa, pb = mj.body_weldid[mj.body_parentid[wa]], mj.body_weldid[mj.body_parentid[wb]]
    if wa == pb or wb == pa:
        return "parent and child bodies"
    if pa == pb and pa != 0:
        return "sibling bodies"
    return None


def select_pairs(model: RobotModel, settings: CollisionSettings, q: np.ndarray) -> CollisionPairs:
    """The geom pairs to watch at start configuration ``q`` (see the module docstring).

    Raises:
        SolverError: unknown names, distances out of order, an empty pair set, or a named
            pair already penetrating at ``q`` (named in the message).
    """
    mj = model.mj
    min_d = _number("minimum_distance", settings.minimum_distance, 0.0, strict=False)
    det = _number("detection_distance", settings.detection_distance, 0.0, strict=True)
    _number("gain", settings.gain, 0.0, strict=True)
    if settings.gain > 1:
        raise SolverError(f"QP setting collision.gain must be in (0, 1], got {settings.gain!r}")
    if det <= min_d:
        raise SolverError(
            f"QP setting collision.detection_distance ({det} m) must exceed minimum_distance "
            f"({min_d} m): a pair is watched from the first to keep the second"
        )
    env = (
        _side(model, list(settings.environment), "collision.environment")
        if settings.environment
        else []
    )
    named = settings.pairs != "self"
    if named:
        candidates = _expand(model, settings.pairs, "collision.pairs")
    else:
        robot = _robot_geoms(model)
        candidates = list(itertools.combinations(robot, 2)) + [
            (r, e) for r in robot for e in env if r != e
        ]
    excluded = (
        set(_expand(model, settings.exclude, "collision.exclude")) if settings.exclude else set()
    )
    data = mujoco.MjData(mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(mj, data)
    out = CollisionPairs([], [])
    fromto = np.zeros(6)
    for a, b in dict.fromkeys((min(p), max(p)) for p in candidates if p[0] != p[1]):
        na, nb = _geom_name(mj, a), _geom_name(mj, b)
        reason = None
        if (a, b) in excluded:
            reason = "excluded"
        elif not _can_collide(mj, a, b):
            reason = "contype/conaffinity: cannot collide"
        else:
            reason = _structural(mj, a, b)
        if reason is None:
            dist = mujoco.mj_geomDistance(mj, data, a, b, _DISTMAX, fromto)
            if dist < min_d:
                if named:
                    raise SolverError(
                        f"collision pair ({na}, {nb}) is {dist * 1000:.1f} mm apart at the start, "
                        f"inside minimum_distance {min_d * 1000:.1f} mm: the limit can only stop "
                        "it getting worse; move the start or exclude the pair"
                    )
                reason = f"closer than minimum_distance at home ({dist * 1000:.1f} mm)"
        if reason is None:
            out.pairs.append((a, b))
            out.names.append((na, nb))
        else:
            out.dropped.append((na, nb, reason))
    if not out.pairs:
        why = "; ".join(sorted({r for _, _, r in out.dropped})) or "no geoms"
        raise SolverError(f"collision: no geom pair left to watch ({why})")
    return out


def _expand(model: RobotModel, pairs: Sequence[Any], where: str) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    if not isinstance(pairs, Sequence) or isinstance(pairs, str):
        raise SolverError(f"{where} must be a list of pairs, got {pairs!r}")
    for i, pair in enumerate(pairs):
        if not isinstance(pair, Sequence) or isinstance(pair, str) or len(pair) != 2:
            raise SolverError(f"{where}[{i}] must be a pair (A, B), got {pair!r}")
        side_a = _side(model, pair[0], f"{where}[{i}][0]")
        side_b = _side(model, pair[1], f"{where}[{i}][1]")
        out.extend((a, b) for a in side_a for b in side_b if a != b)
    return out


def collision_limit(
    model: RobotModel, settings: CollisionSettings, q: np.ndarray
) -> tuple[mink.CollisionAvoidanceLimit, CollisionPairs]:
    """mink's limit on the chosen pairs (one geom per side, so mink keeps exactly these)."""
    chosen = select_pairs(model, settings, q)
    limit = mink.CollisionAvoidanceLimit(
        model.mj,
        [([a], [b]) for a, b in chosen.pairs],
        gain=settings.gain,
        minimum_distance_from_collisions=settings.minimum_distance,
        collision_detection_distance=settings.detection_distance,
    )
    return limit, chosen


def pair_distances(
    model: RobotModel, data: mujoco.MjData, pairs: Sequence[tuple[int, int]]
) -> np.ndarray:
    """Signed distance of each pair [m] at ``data``'s kinematics (up to 10 m)."""
    fromto = np.zeros(6)
    return np.array(
        [mujoco.mj_geomDistance(model.mj, data, a, b, _DISTMAX, fromto) for a, b in pairs]
    )


#: [m]: a tick may end a watched pair at most this far under ``minimum_distance`` (and never
#: closer than it started, once under) before :class:`StepGuard` corrects it.
GUARD_TOLERANCE = 5e-4
#: Times a violating tick is split in two (up to 2**GUARD_SPLITS sub-steps).
GUARD_SPLITS = 3
#: Halvings of a tick's step :class:`StepGuard` tries before it keeps the tick's start.
GUARD_HALVINGS = 10


class StepGuard:
    """Measures the end of a tick's step: does a watched pair end it too close?

    mink's limit is linear in Δq: a fast move, a pair first seen inside the detection distance
    or a link sliding along a curved surface can end a tick centimetres under
    ``minimum_distance`` (measured: 10 mm on a fast sweep, 36 mm on the tree passing its post).
    A pair *violates* when its distance ends under ``minimum_distance − GUARD_TOLERANCE`` and
    under its distance at the start. The QP
    solver then splits the tick into two half ticks, each a QP linearised where it starts (up
    to ``GUARD_SPLITS`` times: 2, 4, 8 sub-steps), which keeps the motion and shrinks the
    linearisation's error; a sub-step that still violates is scaled by ½, ¼, ...
    (:meth:`shorten`, ``GUARD_HALVINGS`` times, then 0). A scaled step stays inside the joint
    and velocity limits.

    The measurement is cheap when nothing is close: each geom's displacement over the step is
    bounded by its centre's motion plus its bounding sphere's rotation chord
    (``|Δc| + 2 sin(θ/2) r``), and only pairs whose bounding-sphere (or plane) gap minus both
    displacements could fall under the threshold get an exact ``mj_geomDistance``.
    """

    def __init__(self, model: RobotModel, pairs: Sequence[tuple[int, int]], minimum: float):
        mj = model.mj
        self.mj = mj
        self.threshold = minimum - GUARD_TOLERANCE
        pair_arr = np.array(pairs, dtype=int).reshape(-1, 2)
        is_plane = mj.geom_type == mujoco.mjtGeom.mjGEOM_PLANE
        # A plane first in each pair (its normal gives the gap); unbounded geoms always measured.
        swap = is_plane[pair_arr[:, 1]]
        pair_arr[swap] = pair_arr[swap][:, ::-1]
        self.g1, self.g2 = pair_arr[:, 0].copy(), pair_arr[:, 1].copy()
        self.plane = is_plane[self.g1]
        rb = mj.geom_rbound
        self.r1, self.r2 = rb[self.g1], rb[self.g2]
        self.unbounded = ((self.r1 <= 0) & ~self.plane) | (self.r2 <= 0)
        self.geoms = np.unique(pair_arr)
        self.rbound = rb[self.geoms]
        self._slot = np.zeros(mj.ngeom, dtype=int)
        self._slot[self.geoms] = np.arange(self.geoms.size)
        self.data = mujoco.MjData(mj)
        self._fromto = np.zeros(6)
        # Capsule and sphere pairs (most of a robot's) are measured exactly and all at once:
        # segment-to-segment distance minus both radii. The rest go through the bounds above.
        round_ = np.isin(
            mj.geom_type, [mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE]
        )
        both = round_[self.g1] & round_[self.g2]
        self._seg = np.flatnonzero(both)
        self._other = np.flatnonzero(~both)
        capsule = mj.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE
        self._half = np.where(capsule, mj.geom_size[:, 1], 0.0)
        self._seg_a, self._seg_b = self.g1[self._seg], self.g2[self._seg]
        self._half_a = self._half[self._seg_a, None]
        self._half_b = self._half[self._seg_b, None]
        self._radii = mj.geom_size[self._seg_a, 0] + mj.geom_size[self._seg_b, 0]

    def _lower_bounds(self, data: mujoco.MjData) -> np.ndarray:
        """A lower bound on each pair's distance from bounding spheres and planes [m]."""
        x1, x2 = data.geom_xpos[self.g1], data.geom_xpos[self.g2]
        centre = np.linalg.norm(x1 - x2, axis=1) - self.r1 - self.r2
        if self.plane.any():
            n = data.geom_xmat[self.g1][:, [2, 5, 8]]
            plane_gap = np.einsum("ij,ij->i", n, x2 - x1) - self.r2
            centre = np.where(self.plane, plane_gap, centre)
        return np.where(self.unbounded, -np.inf, centre)

    def _displacement(self, start: mujoco.MjData, end: mujoco.MjData) -> np.ndarray:
        """Bound on how far any point of each watched geom moved, summed per pair [m]."""
        g = self.geoms
        dc = np.linalg.norm(end.geom_xpos[g] - start.geom_xpos[g], axis=1)
        R0 = start.geom_xmat[g].reshape(-1, 3, 3)
        R1 = end.geom_xmat[g].reshape(-1, 3, 3)
        trace = np.einsum("nij,nij->n", R0, R1)  # tr(R0ᵀ R1) = 1 + 2 cos θ
        chord = np.sqrt(np.clip(3.0 - trace, 0.0, 4.0))  # 2 sin(θ/2)
        moved = dc + chord * self.rbound
        return moved[self._slot[self.g1]] + moved[self._slot[self.g2]]

    def _round_distances(self, data: mujoco.MjData) -> np.ndarray:
        """Signed distances of the capsule and sphere pairs [m], by their core segments."""
        ga, gb = self._seg_a, self._seg_b
        za = data.geom_xmat[ga, 2::3] * self._half_a  # the capsules' axes (xmat's 3rd column)
        zb = data.geom_xmat[gb, 2::3] * self._half_b
        pa, pb = data.geom_xpos[ga], data.geom_xpos[gb]
        return _segment_distances(pa - za, 2 * za, pb - zb, 2 * zb) - self._radii

    def _distance(self, data: mujoco.MjData, k: int) -> float:
        return mujoco.mj_geomDistance(
            self.mj, data, int(self.g1[k]), int(self.g2[k]), _DISTMAX, self._fromto
        )

    def overshoot(
        self, q: np.ndarray, step: np.ndarray, start: mujoco.MjData
    ) -> tuple[np.ndarray, float]:
        """``(q ⊕ step, worst violation [m])``; the violation is 0 when every pair keeps.

        ``start`` holds the kinematics at ``q`` (the QP's configuration data).
        """
        q_next = q.copy()
        mujoco.mj_integratePos(self.mj, q_next, step, 1.0)
        end = self.data
        end.qpos[:] = q_next
        mujoco.mj_kinematics(self.mj, end)
        worst = 0.0
        if self._seg.size:
            d1 = self._round_distances(end)
            low = d1 < self.threshold
            if low.any():
                d0 = self._round_distances(start)[low]
                lost = np.minimum(self.threshold, d0) - d1[low]
                worst = max(0.0, float(np.max(np.where(d1[low] < d0, lost, 0.0))))
        if not self._other.size:
            return q_next, worst
        lower0 = self._lower_bounds(start)
        near = np.flatnonzero(lower0 - self._displacement(start, end) < self.threshold)
        near = np.intersect1d(near, self._other, assume_unique=True)
        for k in near:
            d1 = self._distance(end, k)
            if d1 < self.threshold:
                d0 = self._distance(start, k)
                if d1 < d0:
                    worst = max(worst, min(self.threshold, d0) - d1)
        return q_next, worst

    def shorten(
        self, q: np.ndarray, dq: np.ndarray, start: mujoco.MjData
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(q ⊕ α Δq, α Δq)`` with the largest α in ½, ¼, ..., 0 that violates nothing."""
        alpha = 0.5
        for _ in range(GUARD_HALVINGS):
            step = dq * alpha
            q_next, worst = self.overshoot(q, step, start)
            if worst == 0.0:
                return q_next, step
            alpha *= 0.5
        return q.copy(), dq * 0.0


def _segment_distances(p: np.ndarray, u: np.ndarray, r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Distance between segments p + s u and r + t v (s, t in [0, 1]), row by row [m].

    The clamped closest-point solution (Ericson, *Real-Time Collision Detection*, 5.1.9), with
    s recomputed from the clamped t; a zero-length segment is a point, parallel segments take
    an end (the divisions by ``tiny`` then clamp).
    """
    w = p - r
    m = np.stack((u, v, w), axis=1)
    gram = m @ m.transpose(0, 2, 1)  # every dot product of u, v, w in one call
    a, b, d = gram[:, 0, 0], gram[:, 0, 1], gram[:, 0, 2]
    c, e = gram[:, 1, 1], gram[:, 1, 2]
    tiny = 1e-18
    s = _unit((b * e - c * d) / np.maximum(a * c - b * b, tiny))
    t = _unit((b * s + e) / np.maximum(c, tiny))
    s = _unit((b * t - d) / np.maximum(a, tiny))
    gap = w + s[:, None] * u - t[:, None] * v
    return np.sqrt((gap * gap).sum(axis=1))


def _unit(x: np.ndarray) -> np.ndarray:
    """``x`` clamped to [0, 1] (np.clip costs several times more on short arrays)."""
    return np.minimum(np.maximum(x, 0.0, out=x), 1.0, out=x)
