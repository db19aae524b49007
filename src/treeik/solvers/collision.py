"""Collision avoidance for the QP: which geom pairs mink's ``CollisionAvoidanceLimit`` watches.

mink's limit is the vocabulary (a velocity bound along each pair's contact normal, active
within the detection distance); :class:`WatchedLimit` assembles its rows batched and
:class:`StepGuard` checks each tick's end. treeik chooses the pairs:

* ``pairs = "self"``: every pair of the robot's geoms that can collide by contype/conaffinity,
  minus geoms of one body or weld, parent–child bodies, sibling bodies (children of one body,
  such as the two thighs at the pelvis), pairs out of reach (:class:`_Reach`: never within the
  detection distance in any configuration) and pairs that already touch in the home
  configuration (by design overlapping shapes), each reported in
  :attr:`CollisionPairs.dropped`;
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
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mink
import mujoco
import numpy as np

from treeik.errors import SolverError, closest_first
from treeik.model import RobotModel
from treeik.tomlio import MAX_MAGNITUDE, check_number

#: Pairs with at most this many limited hinges between them get :meth:`_Reach._sampled`.
_SAMPLED_DOFS = 3
#: Grid points per joint of :meth:`_Reach._sampled`, by the number of joints.
_SAMPLES = {1: 91, 2: 41, 3: 21}
#: Per model: (geom a, geom b) → (lower bound [m], the ``need`` it was computed to).
_BOUNDS: weakref.WeakKeyDictionary[mujoco.MjModel, dict[tuple[int, int], tuple[float, float]]] = (
    weakref.WeakKeyDictionary()
)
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
    return check_number(
        value, f"QP setting collision.{name}", SolverError, low=low, high=MAX_MAGNITUDE,
        strict=strict, unit=" [m]" if name.endswith("distance") else "",
    )  # fmt: skip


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


class _Reach:
    """A lower bound on a geom pair's distance over every configuration, from the kinematic
    tree alone (joint angles unbounded, slide joints within their range).

    Below the pair's lowest common weld C, each side hangs off the first joint of its path: that
    joint's anchor P is fixed in C's frame. Every point of the side's geom stays within R of P,
    R summed down the path: per jointed body, the distance from its last joint's anchor to the
    next body's first anchor (or to the geom's centre, plus its bounding radius), the distances
    between its own joints' anchors, and its slide joints' reach (each rotation keeps the
    distance to its anchor; the triangle inequality adds the rest). So the geoms are never closer
    than ``|P_A − P_B| − R_A − R_B``. A free joint on a path (or an unlimited slide) gives no
    bound. Distances are taken at ``qpos0``, between points of one rigid weld, which no
    configuration changes.
    """

    def __init__(self, mj: mujoco.MjModel):
        self.mj = mj
        self.data = mujoco.MjData(mj)
        mujoco.mj_kinematics(mj, self.data)

    def _path(self, body: int, top: int) -> list[int]:
        """Jointed bodies from just below weld ``top`` down to ``body`` (top first)."""
        mj, out = self.mj, []
        while body != top and body > 0:
            if mj.body_jntnum[body] > 0:
                out.append(body)
            body = int(mj.body_parentid[body])
        return out[::-1]

    def _side(self, g: int, top: int) -> tuple[np.ndarray, float]:
        """(P, R) of geom ``g`` below weld ``top``."""
        mj, d = self.mj, self.data
        path = self._path(int(mj.geom_bodyid[g]), top)
        if not path:
            return d.geom_xpos[g].copy(), float(mj.geom_rbound[g])
        radius = float(mj.geom_rbound[g])
        for i, body in enumerate(path):
            joints = range(mj.body_jntadr[body], mj.body_jntadr[body] + mj.body_jntnum[body])
            anchors = []
            for j in joints:
                kind = mj.jnt_type[j]
                if kind == mujoco.mjtJoint.mjJNT_FREE:
                    return d.geom_xpos[g].copy(), math.inf
                if kind == mujoco.mjtJoint.mjJNT_SLIDE:
                    if not mj.jnt_limited[j]:
                        return d.geom_xpos[g].copy(), math.inf
                    radius += float(np.max(np.abs(mj.jnt_range[j])))
                anchors.append(d.xanchor[j])
            for a0, a1 in itertools.pairwise(anchors):
                radius += float(np.linalg.norm(a1 - a0))
            last = i + 1 == len(path)
            nxt = d.geom_xpos[g] if last else d.xanchor[mj.body_jntadr[path[i + 1]]]
            radius += float(np.linalg.norm(nxt - anchors[-1]))
        return d.xanchor[mj.body_jntadr[path[0]]].copy(), radius

    def cached_bound(self, a: int, b: int, need: float) -> float:
        """:meth:`lower_bound`, kept per model (a solver per test or per run asks again)."""
        memo = _BOUNDS.setdefault(self.mj, {})
        seen = memo.get((a, b))
        if seen is not None and (seen[0] > seen[1] or need >= seen[1]):
            return seen[0]  # a bound above its need is exact; below, it is below any larger need
        bound = self.lower_bound(a, b, need)
        memo[(a, b)] = (bound, need)
        return bound

    def lower_bound(self, a: int, b: int, need: float | None = None) -> float:
        """Never closer than this [m] (−inf: no bound; the sampling gives up, −inf, once it
        cannot exceed ``need``): the larger of the reach bound and,
        for pairs with at most :data:`_SAMPLED_DOFS` limited hinges between them, the sampled
        one (:meth:`_sampled`)."""
        mj = self.mj
        wa, wb = mj.body_weldid[mj.geom_bodyid[a]], mj.body_weldid[mj.geom_bodyid[b]]
        top = wa
        while not _in_subtree(mj, int(wb), int(top)):  # lowest common weld
            top = mj.body_weldid[mj.body_parentid[top]]
        if mj.geom_type[a] == mujoco.mjtGeom.mjGEOM_PLANE or (
            mj.geom_type[b] == mujoco.mjtGeom.mjGEOM_PLANE
        ):
            return -math.inf  # a plane has no bounding sphere
        pa, ra = self._side(a, int(top))
        pb, rb = self._side(b, int(top))
        if math.isinf(ra) or math.isinf(rb):
            return -math.inf
        reach = float(np.linalg.norm(pa - pb)) - ra - rb
        if need is not None and reach > need:
            return reach
        return max(reach, self._sampled(a, b, int(top), need))

    def _sampled(self, a: int, b: int, top: int, need: float | None) -> float:
        """The pair's smallest distance on a grid over the joint ranges between the geoms, less
        how far a grid cell lets them move: a turn δ of hinge j moves a geom hanging off it by
        at most ``lever_j · δ`` (``lever_j``: :meth:`_side`'s radius from j's anchor), so no
        configuration is closer than ``grid minimum − Σ_j lever_j · h_j / 2`` (h_j: spacing)."""
        mj, d = self.mj, self.data
        paths = [(g, self._path(int(mj.geom_bodyid[g]), top)) for g in (a, b)]
        if sum(int(mj.body_jntnum[body]) for _, path in paths for body in path) > _SAMPLED_DOFS:
            return -math.inf
        levers: list[float] = []
        joints: list[int] = []
        for g, path in paths:
            for i, body in enumerate(path):
                for j in range(mj.body_jntadr[body], mj.body_jntadr[body] + mj.body_jntnum[body]):
                    if mj.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or not mj.jnt_limited[j]:
                        return -math.inf
                    joints.append(j)
                    # Radius from j's anchor: j's body taken as the first of its own path.
                    _, lever = self._side(g, int(mj.body_parentid[path[i]]))
                    lever += float(np.linalg.norm(d.xanchor[j] - d.xanchor[mj.body_jntadr[body]]))
                    levers.append(lever)
        if not joints:
            return -math.inf
        n = _SAMPLES[len(joints)]
        grids = [np.linspace(*mj.jnt_range[j], n) for j in joints]
        slack = sum(lv * (g[1] - g[0]) / 2 for lv, g in zip(levers, grids, strict=True))
        data = mujoco.MjData(mj)
        adr = [int(mj.jnt_qposadr[j]) for j in joints]
        fromto = np.zeros(6)
        best = math.inf
        for values in itertools.product(*grids):
            data.qpos[:] = mj.qpos0
            data.qpos[adr] = values
            mujoco.mj_kinematics(mj, data)
            best = min(best, mujoco.mj_geomDistance(mj, data, a, b, _DISTMAX, fromto))
            if need is not None and best - slack <= need:  # no bound above need
                return -math.inf
        return best - slack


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
    if isinstance(settings.environment, str) or not isinstance(settings.environment, Sequence):
        raise SolverError(
            f"collision.environment must be a list of geom or body names, got "
            f"{settings.environment!r}"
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
    reach = _Reach(mj)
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
            bound = reach.cached_bound(a, b, det)
            if bound > det:
                reason = f"out of reach: never closer than {bound * 1000:.0f} mm"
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


@dataclass
class PairMeasure:
    """The pairs within the detection distance at one configuration: their indices into
    ``geom_id_pairs``, signed distances [m] and nearest points (``fromto``, K×6, world)."""

    idx: np.ndarray
    dist: np.ndarray
    fromto: np.ndarray


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b of two K×3 arrays (``np.cross`` costs several times more on small ones)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


#: What :class:`WatchedLimit` reads of mink 1.3's ``CollisionAvoidanceLimit`` that is not its
#: public interface (its broad phase's pair index arrays and survivor test). pyproject.toml pins
#: mink below 1.4 for them, and tests/test_collision.py checks every one exists on the mink
#: installed; building the rows from public MuJoCo calls alone would lift the pin.
MINK_PRIVATE_MEMBERS = (
    "_broadphase_survivors",
    "_keep_idx",
    "_pg_idx",
    "_ss_g1",
    "_ss_g2",
    "_ss_idx",
    "_ss_rsum",
)


class WatchedLimit(mink.CollisionAvoidanceLimit):
    """mink's ``CollisionAvoidanceLimit`` (the same object, settings and pairs), its rows
    assembled by treeik: the same math as mink's ``compute_qp_inequalities``, batched.

    * Broad phase as mink's (bounding spheres, a plane's half space, with the detection
      distance as margin); ``mj_geomDistance`` only for the survivors.
    * A pair beyond the detection distance gives mink an inactive row (zero coefficients,
      bound +inf) that changes no QP solution: it adds no row here. The others' rows,
      ``∓ n·(J_p2 − J_p1)``, come from ``cdof`` for all pairs at once (``mj_jac``'s formula)
      instead of two ``mj_jac`` calls and a product per pair.
    * :class:`StepGuard` measures the end of every tick with :meth:`measure`; the next tick,
      when it starts there (a control loop), reuses those distances instead of measuring again.
    * A pair inside ``minimum_distance`` must not get closer (mink's bound 0), but with its
      nearest points coinciding (distance exactly 0) mink's normal is the arbitrary x axis; that
      row, which would block motion along x for no reason, is left out here (the guard still
      refuses any tick that brings the pair closer).

    ``last`` holds the pairs measured at the last QP's configuration (the guard reads them).
    """

    def __init__(self, model: mujoco.MjModel, geom_pairs: Any, **kwargs: Any):
        super().__init__(model, geom_pairs, **kwargs)
        pairs = np.array(self.geom_id_pairs, dtype=int).reshape(-1, 2)
        self.g1, self.g2 = pairs[:, 0].copy(), pairs[:, 1].copy()
        b1, b2 = model.geom_bodyid[self.g1], model.geom_bodyid[self.g2]
        self._b1, self._b2 = b1, b2
        self._root1, self._root2 = model.body_rootid[b1], model.body_rootid[b2]
        # moves[b, d]: DoF d moves body b (mj_jac's chain: the first body with DoFs upward).
        moves = np.zeros((model.nbody, model.nv))
        for b in range(1, model.nbody):
            top = b
            while top > 0 and model.body_dofnum[top] == 0:
                top = model.body_parentid[top]
            if top > 0:
                i = model.body_dofadr[top] + model.body_dofnum[top] - 1
                while i >= 0:
                    moves[b, i] = 1.0
                    i = model.dof_parentid[i]
        self._sides = np.stack([-moves[b1], moves[b2]], axis=1)  # (pair, side, DoF)
        self._roots = np.stack([self._root1, self._root2], axis=1)
        # The broad phase's sphere pairs with their squared reach (mink's test, precomputed).
        reach = self._ss_rsum + self.collision_detection_distance
        self._ss_reach2 = reach * reach
        self._other = np.sort(np.concatenate([self._pg_idx, self._keep_idx]))
        self._pair_list = [(int(a), int(b)) for a, b in pairs]
        self._reuse = model.nmocap == 0  # a mocap body moves without qpos: never reuse
        self._memo: list[tuple[bytes, PairMeasure]] = []  # keyed by qpos's bytes
        self.last: PairMeasure | None = None
        self._last_key = b""

    def survivors(self, data: mujoco.MjData) -> np.ndarray:
        """Indices of the pairs the broad phase keeps (mink's test, same margin)."""
        if self.max_num_contacts < self.broadphase_min_pairs or not self.broadphase:
            return np.arange(self.max_num_contacts)
        x = data.geom_xpos
        d = x[self._ss_g1] - x[self._ss_g2]
        near = self._ss_idx[np.einsum("ij,ij->i", d, d) <= self._ss_reach2]
        if self._other.size:  # plane pairs (and unbounded ones) through mink's own test
            every = self._broadphase_survivors(data)
            return np.sort(every)
        return near

    def measure(self, data: mujoco.MjData) -> PairMeasure:
        """The pairs within the detection distance at ``data``'s kinematics."""
        mj, distmax, pairs = self.model, self.collision_detection_distance, self._pair_list
        idx = self.survivors(data)
        fromto = np.empty((idx.size, 6))
        dist = np.empty(idx.size)
        for i, k in enumerate(idx.tolist()):
            a, b = pairs[k]
            dist[i] = mujoco.mj_geomDistance(mj, data, a, b, distmax, fromto[i])
        near = np.abs(dist - distmax) >= 1e-12  # mink's test for "beyond distmax"
        if near.all():
            return PairMeasure(idx, dist, fromto)
        return PairMeasure(idx[near], dist[near], fromto[near])

    def remember(self, q: np.ndarray, measured: PairMeasure) -> None:
        """Keep ``measured`` (taken at ``q``) for a QP that starts at ``q``; the last two
        configurations are kept (a control loop starts at the last end, a repeated call at
        the last start)."""
        if self._reuse:
            key = q.tobytes()
            older = [e for e in self._memo if e[0] != key]
            self._memo = [(key, measured), *older[:1]]

    def _recall(self, key: bytes) -> PairMeasure | None:
        for seen, m in self._memo:
            if seen == key:
                return m
        return None

    def _gradient(self, data: mujoco.MjData, k: int) -> np.ndarray:
        """Unit gradient of pair ``k``'s distance with respect to moving geom 2 [1] (central
        differences of ``mj_geomDistance``, which reads the geoms' world poses)."""
        mj, (a, b) = self.model, self._pair_list[k]
        eps, ft, grad = 1e-6, np.zeros(6), np.zeros(3)
        x = data.geom_xpos[b].copy()
        for axis in range(3):
            for step in (eps, -eps):
                data.geom_xpos[b] = x
                data.geom_xpos[b, axis] += step
                d = mujoco.mj_geomDistance(mj, data, a, b, self.collision_detection_distance, ft)
                grad[axis] += d if step > 0 else -d
        data.geom_xpos[b] = x
        norm = float(np.linalg.norm(grad))
        return grad / norm if norm > 0.0 else np.array([1.0, 0.0, 0.0])

    def measured(self, q: np.ndarray, data: mujoco.MjData) -> PairMeasure:
        """The measurement at ``q`` (``data`` holds its kinematics): the last QP's if it was
        there, else a kept one, else measured now."""
        key = q.tobytes()
        if self.last is not None and self._last_key == key:
            return self.last
        m = self._recall(key)
        return m if m is not None else self.measure(data)

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float):  # type: ignore[no-untyped-def]
        data = configuration.data
        key = data.qpos.tobytes()  # bytes compare faster than np.array_equal
        m = self._recall(key)
        if m is None:
            m = self.measure(data)
            self.remember(data.qpos, m)
        self.last, self._last_key = m, key
        if not m.idx.size:
            return mink.Constraint()
        ft = m.fromto
        n = ft[:, 3:] - ft[:, :3]
        norm = np.sqrt(np.einsum("ij,ij->i", n, n))
        k, dist = m.idx, m.dist
        # The sign of mink's row (+1 in penetration, where p2 − p1 points into geom 1)
        # folded into the normal.
        sign = np.where(dist >= 0.0, -1.0, 1.0)
        touching = norm < 1e-15  # mjMINVAL: the nearest points coincide, no normal
        if touching.any():
            # mink would take the x axis (mju_normalize3's fallback), a row that blocks motion
            # along x for no reason and lets the pair close in: the QP then heads into the
            # other geom, the guard refuses it, and the next tick does the same (frozen).
            # The distance's gradient gives the true normal.
            n = n.copy()
            for i in np.flatnonzero(touching):
                n[i] = self._gradient(data, int(k[i]))
                norm[i], sign[i] = 1.0, -1.0
        n *= (sign / norm)[:, None]
        cdof = data.cdof
        # Both nearest points of each pair, from their bodies' subtree CoM (mj_jac's origin).
        r = ft.reshape(-1, 3) - data.subtree_com[self._roots[k].ravel()]
        # n·(v + ω × r) = n·v + ω·(r × n) for each DoF's motion cdof = [ω; v]; geom 2's
        # point counts +, geom 1's − (the sides' DoF masks carry the sign).
        lin = n @ cdof[:, 3:].T
        ang = (_cross(r, np.repeat(n, 2, axis=0)) @ cdof[:, :3].T).reshape(k.size, 2, -1)
        G = np.einsum("kij,kij->kj", ang + lin[:, None, :], self._sides[k])
        gap = np.maximum(dist - self.minimum_distance_from_collisions, 0.0)
        h = gap * (self.gain / dt) + self.bound_relaxation
        return mink.Constraint(G=G, h=h)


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

    The measurement is the limit's own (:meth:`WatchedLimit.measure`: broad phase, then
    ``mj_geomDistance`` for the pairs within the detection distance), taken at the end of the
    step and handed to the limit, which reuses it when the next tick starts there: in a control
    loop each configuration is measured once. A pair's distance at the start is the limit's
    measurement there (a pair it did not keep was beyond the detection distance).
    """

    def __init__(self, model: RobotModel, limit: WatchedLimit):
        mj = model.mj
        self.mj, self.limit = mj, limit
        self.threshold = limit.minimum_distance_from_collisions - GUARD_TOLERANCE
        self.g1, self.g2 = limit.g1, limit.g2
        self.data = mujoco.MjData(mj)
        self._d0 = np.full(limit.max_num_contacts, np.inf)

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
        m1 = self.limit.measure(end)
        self.limit.remember(q_next, m1)
        close = m1.dist < self.threshold
        if not close.any():
            return q_next, 0.0
        m0 = self.limit.measured(q, start)
        d0 = self._d0
        d0.fill(np.inf)
        d0[m0.idx] = m0.dist
        k, d1 = m1.idx[close], m1.dist[close]
        before = d0[k]
        worse = d1 < before
        if not worse.any():
            return q_next, 0.0
        return q_next, float(np.max(np.minimum(self.threshold, before[worse]) - d1[worse]))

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
