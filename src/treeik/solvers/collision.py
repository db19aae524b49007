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


class WatchedLimit(mink.CollisionAvoidanceLimit):
    """mink's ``CollisionAvoidanceLimit``, unchanged, keeping its last rows' bounds: the pairs
    within the detection distance at the QP's configuration (:class:`StepGuard` reads them)."""

    last_h: np.ndarray | None = None

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float):  # type: ignore[no-untyped-def]
        out = super().compute_qp_inequalities(configuration, dt)
        self.last_h = out.h
        return out


def collision_limit(
    model: RobotModel, settings: CollisionSettings, q: np.ndarray
) -> tuple[WatchedLimit, CollisionPairs]:
    """The limit on the chosen pairs (one geom per side, so mink keeps exactly these)."""
    chosen = select_pairs(model, settings, q)
    limit = WatchedLimit(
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
    ``minimum_distance`` (measured: 11.6 mm on the humanoid's fast sweep, 36 mm on the tree
    passing its post). A pair *violates* when its distance ends under ``minimum_distance −
    GUARD_TOLERANCE`` and under its distance at the start. The QP solver then splits the tick
    into two half ticks, each a QP linearised where it starts (up to ``GUARD_SPLITS`` times: 2,
    4, 8 sub-steps), which keeps the motion and shrinks the linearisation's error; a sub-step
    that still violates is scaled by ½, ¼, ... (:meth:`shorten`, ``GUARD_HALVINGS`` times,
    then 0). A scaled step stays inside the joint and velocity limits.

    Cheap when nothing comes close: only pairs that were within the detection distance at the
    start (the limit's rows with a bound) get an exact ``mj_geomDistance``, and pairs beyond it
    only if the step moved them by more than the gap between the detection distance and the
    threshold (bound: each geom's centre motion plus its bounding sphere's rotation chord,
    ``|Δc| + 2 sin(θ/2) r``).
    """

    def __init__(self, model: RobotModel, limit: WatchedLimit):
        mj = model.mj
        self.mj, self.limit = mj, limit
        self.threshold = limit.minimum_distance_from_collisions - GUARD_TOLERANCE
        self.reach = limit.collision_detection_distance - self.threshold
        pairs = np.array(limit.geom_id_pairs, dtype=int).reshape(-1, 2)
        self.g1, self.g2 = pairs[:, 0], pairs[:, 1]
        self.geoms = np.unique(pairs)
        self.rbound = mj.geom_rbound[self.geoms]
        slot = np.zeros(mj.ngeom, dtype=int)
        slot[self.geoms] = np.arange(self.geoms.size)
        self.slot1, self.slot2 = slot[self.g1], slot[self.g2]
        # A geom without a bounding sphere (a plane, a height field) is only static (world).
        self.static = mj.body_weldid[mj.geom_bodyid[self.geoms]] == 0
        is_plane = mj.geom_type == mujoco.mjtGeom.mjGEOM_PLANE
        self.plane1, self.plane2 = is_plane[self.g1], is_plane[self.g2]
        rb = mj.geom_rbound
        self.r1, self.r2 = rb[self.g1], rb[self.g2]
        # Pairs whose gap bounding spheres cannot bound (an unbounded geom that is no plane).
        self.unbounded = ((self.r1 <= 0) & ~self.plane1) | ((self.r2 <= 0) & ~self.plane2)
        self.data = mujoco.MjData(mj)
        self._fromto = np.zeros(6)

    def _moved(self, start: mujoco.MjData, end: mujoco.MjData) -> np.ndarray:
        """Bound on how far any point of each watched geom moved [m]."""
        g = self.geoms
        dc = np.linalg.norm(end.geom_xpos[g] - start.geom_xpos[g], axis=1)
        trace = np.einsum("ij,ij->i", start.geom_xmat[g], end.geom_xmat[g])  # 1 + 2 cos θ
        chord = np.sqrt(np.clip(3.0 - trace, 0.0, 4.0))  # 2 sin(θ/2)
        moved = dc + chord * self.rbound
        moved[self.static] = 0.0
        return moved

    def _distance(self, data: mujoco.MjData, k: int) -> float:
        return mujoco.mj_geomDistance(
            self.mj, data, int(self.g1[k]), int(self.g2[k]), _DISTMAX, self._fromto
        )

    def _lower_bounds(self, data: mujoco.MjData) -> np.ndarray:
        """A lower bound on each pair's distance [m]: bounding spheres, or a plane's gap."""
        x1, x2 = data.geom_xpos[self.g1], data.geom_xpos[self.g2]
        gap = np.linalg.norm(x1 - x2, axis=1) - self.r1 - self.r2
        if self.plane1.any():  # a plane's gap: the other geom's centre height minus its bound
            n = data.geom_xmat[self.g1, 2::3]
            gap = np.where(self.plane1, np.einsum("ij,ij->i", n, x2 - x1) - self.r2, gap)
        if self.plane2.any():
            n = data.geom_xmat[self.g2, 2::3]
            gap = np.where(self.plane2, np.einsum("ij,ij->i", n, x1 - x2) - self.r1, gap)
        return np.where(self.unbounded, -np.inf, gap)

    def overshoot(
        self, q: np.ndarray, step: np.ndarray, start: mujoco.MjData
    ) -> tuple[np.ndarray, float]:
        """``(q ⊕ step, worst violation [m])``; the violation is 0 when every pair keeps.

        ``start`` holds the kinematics at ``q`` and the limit's last rows were computed there
        (the QP's configuration data, right after the QP).
        """
        q_next = q.copy()
        mujoco.mj_integratePos(self.mj, q_next, step, 1.0)
        end = self.data
        end.qpos[:] = q_next
        mujoco.mj_kinematics(self.mj, end)
        h = self.limit.last_h
        watched = np.isfinite(h) if h is not None else np.ones(self.g1.size, dtype=bool)
        moved = self._moved(start, end)
        if moved.max(initial=0.0) * 2 >= self.reach:  # only then can a far pair come close
            approach = moved[self.slot1] + moved[self.slot2]
            watched |= self._lower_bounds(start) - approach < self.threshold
        worst = 0.0
        for k in np.flatnonzero(watched):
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
