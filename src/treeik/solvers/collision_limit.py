"""The collision rows: mink's ``CollisionAvoidanceLimit`` on treeik's pairs, assembled batched.

:class:`WatchedLimit` measures the watched pairs (a broad phase, then ``mj_geomDistance``)
and turns those within the detection distance into rows of Δq; :class:`PairMeasure` is one
measurement, which :class:`~treeik.solvers.collision_guard.StepGuard` shares.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import mink
import mujoco
import numpy as np

from treeik.solvers import _collision_kernels as ck
from treeik.solvers import collision_jit
from treeik.solvers.collision_broadphase import BroadPhase

#: [m]: the limit measures distances up to the detection distance plus this, so that a
#: pair just beyond it keeps a distance that proves it beyond for the next ticks
#: (:func:`~treeik.solvers._collision_kernels.to_measure`); a pair within the detection
#: distance gets the same distance and nearest points either way (``mj_geomDistance``'s cap
#: only ends its search early). Not for a pair with a mesh: measured to the end, its distance
#: beyond the cap costs more than the measurements it saves (a Unitree G1's hop clip, hulls
#: of 500-5,600 vertices: the solve's CPU time 0.81 -> 0.74 s, medians of 3 on 2 cores at
#: load ~7; an H1-2 0.82 -> 0.79 s, but an H1 0.72 -> 0.75 s (its hulls up to 1,020
#: vertices); the same configurations bit for bit on each). A cap on hulls over 1,200
#: vertices only lost the G1's gain. Still so with the relative bound of ``to_measure`` (the G1's
#: clip: 56 -> 30 pairs measured a tick, their CPU time 0.40 -> 0.42 s; 2026-12-24, load ~9).
REUSE_MARGIN = 0.025

#: [m]: the step guard's measurement of a tick's end (:meth:`WatchedLimit.measure` with
#: ``leave_out``) leaves out a pair proved farther than its minimum plus this but not beyond
#: the detection distance; the tick then checks that its step keeps that pair's row (the row
#: at any distance the bound allows: :func:`~treeik.solvers._collision_kernels.unsure`), and
#: adds the row and solves again where it cannot tell (:meth:`WatchedLimit.unsure_rows`), so
#: each tick's Δq is that of the QP with every row. ``inf``: nothing left out.
LEAVE_OUT_MARGIN = 0.015
#: [m] and [1]: a pair that moved little since its kept distance is left out closer than
#: :data:`LEAVE_OUT_MARGIN`: once proved farther than its minimum plus ``LEAVE_OUT_LOW`` plus
#: ``LEAVE_OUT_PER_MOTION`` times the bound on that change (a step's motion, which the check
#: bounds alike, is then small beside the row's slack).
LEAVE_OUT_LOW = 0.0005
LEAVE_OUT_PER_MOTION = 1.0
# Not done: the pairs the check measures again (``_add``) measured past the detection distance,
# meshes too. On an H1's hop clip most are far beyond it (median 110 mm) under a loose bound (31
# mm: the boxes of its torso's and hip links' meshes, bounding radii 0.34-0.44 m), so a distance
# kept at det's cap leaves them out again; up to det + 25 mm / + 150 mm: 1,246 -> 1,211 / 953
# re-measurements, the solve's CPU time -1.7 % / +1 % (G1 -1 % / -2 %; 2026-12-24 15:56 UTC,
# one process, A B B A, load 3-8): within the noise. A tighter bound on big meshes is the lead.

# Not done: leaving out a pair (its distance and row) whose row provably cannot bind within the
# QP's speed boxes |Δq_d| ≤ v_d·dt. Only the DoFs between the geoms change their distance, each
# by at most v_d·dt·(how far the geom reaches from its axis), but at 15 rad/s and 120 Hz
# (0.125 rad a tick) that bound exceeds 0.85·(d − minimum) on nearly every pair within the
# detection distance: it proved 1.1 of the G1's 23.6 rows a tick redundant with the exact
# distance, 0 of the H1's 13.3 and the T1's 7.1 (hop clip). The rows' own G (the nearest points,
# i.e. the distance itself) shows 48 % redundant on the G1, but dropping them after measuring
# left the loop as fast (1,160/1,170 -> 1,060/1,151 frames per CPU s, two runs each, load ~2.7;
# qpos within 2e-12): the narrow phase, not daqp, is the cost (2026-12-24).


@dataclass
class PairMeasure:
    """The pairs within the detection distance at one configuration: their indices into
    ``geom_id_pairs``, signed distances [m] and nearest points (``fromto``, K×6, world)."""

    idx: np.ndarray
    dist: np.ndarray
    fromto: np.ndarray
    #: Pairs not measured (``leave_out``) that may be within it, and a lower bound on each
    #: one's distance [m].
    left: np.ndarray = field(default_factory=lambda: _NO_PAIRS)
    left_lower: np.ndarray = field(default_factory=lambda: _NO_BOUNDS)


# A measurement's default ``left`` and ``left_lower``: one pair of empty arrays, read-only (the
# limit replaces a measurement's arrays, never writes into them), instead of two new ones each.
_NO_PAIRS, _NO_BOUNDS = np.zeros(0, dtype=np.int64), np.zeros(0)
_NO_PAIRS.flags.writeable = _NO_BOUNDS.flags.writeable = False
_NONE_LEFT = (_NO_PAIRS, _NO_BOUNDS)


#: mink's private members :class:`WatchedLimit` reads: none (its pairs, broad phase and rows
#: are built from public MuJoCo data; tests/test_collision.py checks the source reads none).
MINK_PRIVATE_MEMBERS: tuple[str, ...] = ()


class WatchedLimit(mink.CollisionAvoidanceLimit):
    """mink's ``CollisionAvoidanceLimit`` (the same object, settings and pairs), its rows
    assembled by treeik: the same math as mink's ``compute_qp_inequalities``, batched.

    * Pairs as given, each geom of side A with each of side B (treeik's pair selection has
      applied its rules: mink's would drop pairs the file's contype/conaffinity bits keep
      apart, which the self-penetration figure still judges).
    * Broad phase: :class:`~treeik.solvers.collision_broadphase.BroadPhase` (bounding spheres
      and oriented boxes, a plane's half space, with the detection distance as margin);
      ``mj_geomDistance`` only for the survivors.
    * A pair beyond the detection distance gives mink an inactive row (zero coefficients,
      bound +inf) that changes no QP solution: it adds no row here. The others' rows,
      ``∓ n·(J_p2 − J_p1)``, come from ``cdof`` for all pairs at once (``mj_jac``'s formula)
      instead of two ``mj_jac`` calls and a product per pair. Broad phase, reuse and rows are
      the loops of :mod:`~treeik.solvers._collision_kernels`, compiled or as plain Python.
    * :class:`StepGuard` measures the end of every tick with :meth:`measure`; the next tick,
      when it starts there (a control loop), reuses those distances instead of measuring again.
    * Each pair keeps its own minimum, :attr:`pair_minimum` (``minimum_distance``, or less for
      a pair resting inside it: mink's bound 0 would hold it there for good).
    * A pair inside ``minimum_distance`` must not get closer (mink's bound 0), but with its
      nearest points coinciding (distance exactly 0) mink's normal is the arbitrary x axis; that
      row, which would block motion along x for no reason, is left out here (the guard still
      refuses any tick that brings the pair closer).

    ``last`` holds the pairs measured at the last QP's configuration (the guard reads them).
    """

    def __init__(self, model: mujoco.MjModel, geom_pairs: Any, **kwargs: Any):
        super().__init__(model, [], **kwargs)  # the settings; the pairs are set here
        self.geom_id_pairs = _id_pairs(model, geom_pairs)
        self.max_num_contacts = len(self.geom_id_pairs)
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
        # The rows' loop reads each body's DoFs in increasing order: body b's are
        # chain[chain[b]:chain[b + 1]] (offsets, then the DoF ids body by body).
        starts = model.nbody + 1 + np.concatenate([[0], np.cumsum(moves.sum(axis=1))])
        self._chain = np.concatenate([starts, np.nonzero(moves)[1]]).astype(np.int64)
        self._roots = np.stack([self._root1, self._root2], axis=1)
        ends = np.stack([self._roots, np.stack([b1, b2], axis=1)], axis=2)
        self._ends = np.ascontiguousarray(ends, dtype=np.int64)  # (pair, side, root / body)
        self._broad = BroadPhase(model, self.g1, self.g2)
        mesh = model.geom_type == mujoco.mjtGeom.mjGEOM_MESH
        #: Pairs measured up to the detection distance only (a mesh: :data:`REUSE_MARGIN`).
        self._capped = mesh[self._broad.pair_g1] | mesh[self._broad.pair_g2]
        #: Compiled loops: None (auto, following the QP's assembly), True, or False (Python).
        self.jit: bool | None = None
        #: Reuse distances kept from earlier measurements (with the broad phase); turning it
        #: off changes no row.
        self.distance_reuse = True
        n = len(pairs)
        self._lower, self._todo = np.empty(n), np.empty(n, dtype=np.int64)
        # A measurement's scratch (names apart from mink's own ``_fromto``).
        self._scratch_dist, self._scratch_fromto = np.empty(n), np.empty((n, 6))
        # The pairs a measurement leaves out (their count in the last slot), their bounds [m]
        # (:func:`~treeik.solvers._collision_kernels.to_measure`) and the positions
        # :func:`~treeik.solvers._collision_kernels.unsure` returns.
        self._left, self._left_lower = np.zeros(n + 1, dtype=np.int64), np.empty(n)
        self._unsure = np.empty(n, dtype=np.int64)
        #: The configuration (qpos bytes) whose next QP may take a measurement with pairs left
        #: out (:meth:`arm`); b"": none.
        self._armed = b""
        self._checked: tuple[bytes, PairMeasure | None] = (b"", None)
        self._dt = 1.0
        self._fns: tuple[bool | None, tuple[Callable[..., Any], ...]] | None = None
        self._fallback_normal = np.full((n, 3), np.nan)  # the rows' fallback normals (NaN: none)
        #: ((detection distance, margin), each pair's distmax) [m] (:meth:`_caps`).
        self._distmax: tuple[tuple[float, float], np.ndarray] = ((np.nan, 0.0), np.empty(n))
        self._kept = np.full(n, -np.inf)  # a lower bound on each pair's distance [m] ...
        self._kept_x, self._kept_R = np.zeros((n, 2, 3)), np.zeros((n, 2, 9))  # ... at these
        self._rbound = model.geom_rbound.copy()
        self._coef = np.zeros(2)
        #: The distance each pair keeps [m]: ``minimum_distance_from_collisions``, or less for
        #: a pair resting inside it (``CollisionPairs.minimum``).
        self.pair_minimum = np.full(len(pairs), self.minimum_distance_from_collisions)
        self._pair_list = [(int(a), int(b)) for a, b in pairs]
        self._reuse = model.nmocap == 0  # a mocap body moves without qpos: never reuse
        self._memo: list[tuple[bytes, PairMeasure]] = []  # keyed by qpos's bytes
        self.last: PairMeasure | None = None
        self._last_key = b""
        self._view: dict[int, tuple[mujoco.MjData, tuple[Any, ...]]] = {}  # (:meth:`_views`)
        #: (MjData id, leave_out) -> (MjData, settings, arguments) (:meth:`_measure_args`).
        self._measured_at: dict[tuple[int, bool], tuple[Any, ...]] = {}

    def _loops(self) -> tuple[Callable[..., Any], ...]:
        """:func:`~treeik.solvers.collision_jit.loops` for :attr:`jit`, kept once compiled (a
        call of it costs ~1 µs, and a tick makes four)."""
        if self._fns is not None and self._fns[0] == self.jit:
            return self._fns[1]
        fns = collision_jit.loops(self.jit)
        if collision_jit.is_compiled(fns):
            self._fns = (self.jit, fns)
        return fns

    def survivors(self, data: mujoco.MjData) -> np.ndarray:
        """Indices of the pairs to measure: those the broad phase keeps (that may be within the
        detection distance; every pair with ``broadphase=False``), less those a distance kept
        from an earlier measurement still proves beyond it."""
        if not self.broadphase:
            return np.arange(self.max_num_contacts)
        det = self.collision_detection_distance
        fns = self._loops()
        lower = self._broad.lower_bounds(data, det, fns[0], self._lower)
        if not self.distance_reuse:
            return np.flatnonzero(lower <= det)
        b = self._broad
        n = fns[1](
            lower,
            det,
            data.geom_xpos,
            data.geom_xmat,
            b.pair_g1,
            b.pair_g2,
            b.kind,
            self._rbound,
            self._kept,
            self._kept_x,
            self._kept_R,
            self._todo,
            self.pair_minimum,
            math.inf,
            math.inf,
            0.0,
            self._left,
            self._left_lower,
        )
        return self._todo[:n].copy()

    def measure(self, data: mujoco.MjData, leave_out: bool = False) -> PairMeasure:
        """The pairs within the detection distance at ``data``'s kinematics: the broad phase,
        the reuse of kept distances, ``mj_geomDistance`` and the keeping in one call of
        :func:`~treeik.solvers._collision_kernels.measure` (step by step from Python only
        where MuJoCo's C function cannot be found). ``leave_out``: pairs proved farther than
        their minimum plus :data:`LEAVE_OUT_MARGIN` (or :data:`LEAVE_OUT_LOW` for a pair that
        moved little) are not measured (``PairMeasure.left``): for a QP whose step is then
        checked (:meth:`unsure_rows`)."""
        fns = self._loops()
        if not (self.broadphase and self.distance_reuse):
            self._kept.fill(-np.inf)  # nothing kept: every pair the broad phase keeps
        args = self._measure_args(data, leave_out)
        if args[15] is not None:  # MuJoCo's C function found
            n = fns[5](*args)
        else:  # no C library found: the same steps, each distance through ``mujoco``
            poses, kept, det, caps = args[:4], args[12:15], args[9], args[11]
            lower, idx, dist, fromto = args[18:22]
            if self.broadphase:
                self._broad.lower_bounds(data, det, fns[0], lower)
            else:
                lower.fill(-np.inf)
            m = fns[1](lower, det, *poses, args[4], self._rbound, *kept, idx, *args[22:])
            for i, k in enumerate(idx[:m].tolist()):
                a, b = self._pair_list[k]
                dist[i] = mujoco.mj_geomDistance(self.model, data, a, b, caps[k], fromto[i])
            fns[2](idx[:m], dist[:m], *poses, *kept)
            n = ck.near_first(idx[:m], dist[:m], fromto[:m], det)
        idx, dist, fromto = self._todo, self._scratch_dist, self._scratch_fromto
        n_left = int(self._left[-1])
        # (the defaults passed when none is left out: a dataclass's default factories cost a
        # call each)
        left_out = (
            (self._left[:n_left].copy(), self._left_lower[:n_left].copy()) if n_left else _NONE_LEFT
        )
        return PairMeasure(idx[:n].copy(), dist[:n].copy(), fromto[:n].copy(), *left_out)

    def _measure_args(self, data: mujoco.MjData, leave_out: bool) -> tuple[Any, ...]:
        """:func:`~treeik.solvers._collision_kernels.measure`'s 28 arguments at ``data``: the
        limit's and ``data``'s own buffers and settings, the same objects tick after tick, so
        kept per MjData and ``leave_out`` and built again only when a setting changes (building
        them cost ~3 µs of each measurement's ~8 µs outside the kernel; a Booster T1's tick
        measures once). ``[15]`` is MuJoCo's ``mj_geomDistance`` (None: not found)."""
        det = self.collision_detection_distance
        caps = self._caps(det)
        margin = low = math.inf
        finite = math.isfinite(LEAVE_OUT_MARGIN)  # inf: nothing left out (tests compare)
        if leave_out and self.broadphase and self.distance_reuse and finite:
            margin, low = LEAVE_OUT_MARGIN, LEAVE_OUT_LOW
        # The arrays by identity (the arguments hold them: no id is reused meanwhile).
        stamp = (det, id(caps), id(self.pair_minimum), margin, low, LEAVE_OUT_PER_MOTION,
                 self.broadphase)  # fmt: skip
        seen = self._measured_at.get((id(data), leave_out))
        if seen is not None and seen[0] is data and seen[1] == stamp:
            return seen[2]
        bp = self._broad
        xpos, xmat, address = self._views(data)[:3]
        args = (
            xpos, xmat, bp.pair_g1, bp.pair_g2, bp.kind, bp.rsum, bp.box_offset, bp.box_half,
            self.broadphase, det, self._rbound, caps, self._kept, self._kept_x, self._kept_R,
            collision_jit.geom_distance_c(), self.model._address, address, self._lower,
            self._todo, self._scratch_dist, self._scratch_fromto, self.pair_minimum, margin,
            low, LEAVE_OUT_PER_MOTION, self._left, self._left_lower,
        )  # fmt: skip
        if len(self._measured_at) > 7:  # a few MjData at most (:meth:`_views`), both ways
            self._measured_at.clear()
        self._measured_at[(id(data), leave_out)] = (data, stamp, args)
        return args

    def _views(self, data: mujoco.MjData) -> tuple[Any, ...]:
        """``data``'s ``geom_xpos``, ``geom_xmat``, struct address, ``cdof`` and
        ``subtree_com``, kept per MjData (each of MuJoCo's attribute reads makes a new view; a
        tick reads the QP's MjData and the step guard's several times each)."""
        seen = self._view.get(id(data))
        if seen is None or seen[0] is not data:
            views = (data.geom_xpos, data.geom_xmat, data._address, data.cdof, data.subtree_com)
            if len(self._view) > 3:  # a few MjData at most: the QP's, the guard's, a caller's
                self._view.clear()
            seen = self._view[id(data)] = (data, views)
        return seen[1]

    def _caps(self, det: float) -> np.ndarray:
        """Each pair's ``distmax`` [m]: ``det``, plus :data:`REUSE_MARGIN` for a pair without a
        mesh when distances are kept (that distance then proves it beyond for the next ticks)."""
        margin = REUSE_MARGIN if self.broadphase and self.distance_reuse else 0.0
        if self._distmax[0] != (det, margin):
            self._distmax = ((det, margin), np.where(self._capped, det, det + margin))
        return self._distmax[1]

    def remember(self, q: np.ndarray, measured: PairMeasure) -> None:
        """Keep ``measured`` (taken at ``q``) for a QP that starts at ``q``; the last two
        configurations are kept (a control loop starts at the last end, a repeated call at
        the last start)."""
        if self._reuse:
            key, memo = q.tobytes(), self._memo  # (its entries' keys differ)
            older = memo[:1] if memo and memo[0][0] != key else memo[1:2]
            self._memo = [(key, measured), *older]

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
        rows = self.qp_rows(configuration.data, dt)
        return mink.Constraint() if rows is None else mink.Constraint(G=rows[0], h=rows[1])

    def qp_rows(self, data: mujoco.MjData, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`compute_qp_inequalities`'s rows ``(G, h)`` at ``data``'s configuration
        (``mj_kinematics`` and ``mj_comPos`` done), None when no pair is within the detection
        distance: every row has a finite bound (a pair beyond it gives none)."""
        key = data.qpos.tobytes()  # bytes compare faster than np.array_equal
        armed, self._armed = key == self._armed, b""
        m = self._recall(key)
        if m is None:
            m = self.measure(data, leave_out=armed)
            self.remember(data.qpos, m)
        elif m.left.size and not armed:  # no check of the step follows: measure them now
            self._add(m, data, np.arange(m.left.size))
        self.last, self._last_key, self._dt = m, key, dt
        if armed:  # the measurement unsure_rows completes (self.last moves on with the guard's)
            self._checked = (key, m)
        if not m.idx.size:
            return None
        return self._rows(self._loops()[3], m, data, dt)

    def pair_rows(
        self, m: PairMeasure, data: mujoco.MjData, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The rows ``(G, h)`` of :meth:`qp_rows` of the pairs measured in ``m`` alone, at
        ``data``'s configuration (with ``cdof`` and ``subtree_com`` there), row i pair
        ``m.idx[i]``'s: each row reads its own pair only (the step guard's re-solve)."""
        return self._rows(self._loops()[3], m, data, dt)

    def arm(self, q: np.ndarray) -> None:
        """The next QP at ``q`` may leave pairs out (:meth:`measure`'s ``leave_out``): its step
        will be checked with :meth:`unsure_rows` (the QP solver's tick does)."""
        self._armed = q.tobytes()

    def unsure_rows(
        self, dq: np.ndarray, data: mujoco.MjData
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The rows ``(G, h)`` of the pairs the QP at ``data`` left out (with ``cdof`` and
        ``subtree_com`` there) that the step ``dq`` might break
        (:func:`~treeik.solvers._collision_kernels.unsure`), measured now; None when it keeps
        every row. Those pairs join that configuration's measurement: solved again with their
        rows, each tick's Δq is that of the QP with every row."""
        key, m = self._checked
        if m is None or not m.left.size or key != data.qpos.tobytes():
            return None
        fns = self._loops()
        self._coef[0], self._coef[1] = self.gain / self._dt, self.bound_relaxation
        xpos, _, _, cdof, com = self._views(data)
        n = fns[6](
            dq, cdof, com, xpos, self.g1, self.g2, self._ends,
            self._chain, self._rbound, m.left, m.left_lower, self.pair_minimum, self._coef,
            self.collision_detection_distance, self._unsure,
        )  # fmt: skip
        if n == 0:
            return None
        new = self._add(m, data, self._unsure[:n].copy())
        if not new.idx.size:
            return None
        return self._rows(fns[3], new, data, self._dt)

    def _add(self, m: PairMeasure, data: mujoco.MjData, at: np.ndarray) -> PairMeasure:
        """Measure the pairs ``m.left[at]`` at ``data`` and move them from ``m.left`` into
        ``m`` (those within the detection distance); returns the new ones' measurement."""
        k = m.left[at]
        keep = np.ones(m.left.size, dtype=bool)
        keep[at] = False
        m.left, m.left_lower = m.left[keep], m.left_lower[keep]
        det = self.collision_detection_distance
        caps, dist, fromto = self._caps(det), np.empty(k.size), np.empty((k.size, 6))
        fns = self._loops()
        poses = (data.geom_xpos, data.geom_xmat, self._broad.pair_g1, self._broad.pair_g2)
        c_distance = collision_jit.geom_distance_c()
        if c_distance is not None:
            fns[4](c_distance, self.model._address, data._address, *poses[2:], k, caps, dist,
                   fromto)  # fmt: skip
        else:
            for i, p in enumerate(k.tolist()):
                a, b = self._pair_list[p]
                dist[i] = mujoco.mj_geomDistance(self.model, data, a, b, caps[p], fromto[i])
        fns[2](k, dist, *poses, self._kept, self._kept_x, self._kept_R)
        n = ck.near_first(k, dist, fromto, det)
        new = PairMeasure(k[:n].copy(), dist[:n].copy(), fromto[:n].copy())
        m.idx = np.concatenate((m.idx, new.idx))
        m.dist = np.concatenate((m.dist, new.dist))
        m.fromto = np.concatenate((m.fromto, new.fromto))
        return new

    def _rows(
        self, fn: Callable[..., Any], m: PairMeasure, data: mujoco.MjData, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The rows of :meth:`compute_qp_inequalities` by the loop ``fn``
        (:func:`~treeik.solvers._collision_kernels.rows`, compiled or plain Python)."""
        k = m.idx
        normal = self._fallback_normal[: k.size]  # NaN but where a touching pair's row set it
        G, h = np.empty((k.size, self.model.nv)), np.empty(k.size)
        self._coef[0], self._coef[1] = self.gain / dt, self.bound_relaxation
        views = self._views(data)
        args = (views[3], views[4], self._ends, self._chain, self.pair_minimum)
        args += (self._coef, G, h)
        touched = False
        while (i := fn(k, m.dist, m.fromto, normal, *args)) >= 0:
            # Touching: the nearest points coincide, no normal. mink would take the x axis
            # (mju_normalize3's fallback), a row that blocks motion along x for no reason and
            # lets the pair close in: the QP then heads into the other geom, the guard refuses
            # it, and the next tick does the same (frozen). The distance's gradient gives the
            # true normal.
            normal[i], touched = self._gradient(data, int(k[i])), True
        if touched:
            normal.fill(np.nan)
        return G, h

    def reset(self) -> None:
        """Forget every measurement: the distances kept from earlier ones (the reuse's bounds),
        the last two configurations' and the last QP's, the armed and checked ones; the next
        QP measures as a new limit's first does (:meth:`QPSolver.reset
        <treeik.solvers.qp.QPSolver.reset>`). The pairs, their minimums, the broad phase and
        the compiled loops stay."""
        self._armed, self._checked, self._dt = b"", (b"", None), 1.0
        self._kept.fill(-np.inf)
        self._kept_x.fill(0.0)
        self._kept_R.fill(0.0)
        self._left.fill(0)
        self._fallback_normal.fill(np.nan)
        self._memo, self.last, self._last_key = [], None, b""


def _id_pairs(model: mujoco.MjModel, geom_pairs: Any) -> list[tuple[int, int]]:
    """``[(side A, side B), ...]`` (geom ids or names) as geom id pairs ``(a < b)``, each geom
    of A with each of B, in order and without repeats."""
    out: dict[tuple[int, int], None] = {}
    for side_a, side_b in geom_pairs:
        ids_a, ids_b = (
            [g if isinstance(g, int | np.integer) else model.geom(g).id for g in side]
            for side in (side_a, side_b)
        )
        for a in ids_a:
            for b in ids_b:
                if a != b:
                    out[(min(int(a), int(b)), max(int(a), int(b)))] = None
    return list(out)
