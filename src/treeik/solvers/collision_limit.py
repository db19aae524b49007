"""The collision rows: mink's ``CollisionAvoidanceLimit`` on treeik's pairs, assembled batched.

:class:`WatchedLimit` measures the watched pairs (a broad phase, then ``mj_geomDistance``)
and turns those within the detection distance into rows of Δq; :class:`PairMeasure` is one
measurement, which :class:`~treeik.solvers.collision_guard.StepGuard` shares.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mink
import mujoco
import numpy as np

from treeik.solvers.collision_broadphase import BroadPhase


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
      instead of two ``mj_jac`` calls and a product per pair.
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
        self._sides = np.stack([-moves[b1], moves[b2]], axis=1)  # (pair, side, DoF)
        self._roots = np.stack([self._root1, self._root2], axis=1)
        self._broad = BroadPhase(model, self.g1, self.g2)
        #: The distance each pair keeps [m]: ``minimum_distance_from_collisions``, or less for
        #: a pair resting inside it (``CollisionPairs.minimum``).
        self.pair_minimum = np.full(len(pairs), self.minimum_distance_from_collisions)
        self._pair_list = [(int(a), int(b)) for a, b in pairs]
        self._reuse = model.nmocap == 0  # a mocap body moves without qpos: never reuse
        self._memo: list[tuple[bytes, PairMeasure]] = []  # keyed by qpos's bytes
        self.last: PairMeasure | None = None
        self._last_key = b""

    def survivors(self, data: mujoco.MjData) -> np.ndarray:
        """Indices of the pairs the broad phase keeps: those that may be within the detection
        distance (every pair with ``broadphase=False``)."""
        if not self.broadphase:
            return np.arange(self.max_num_contacts)
        det = self.collision_detection_distance
        return np.flatnonzero(self._broad.lower_bounds(data, within=det) <= det)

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
        gap = np.maximum(dist - self.pair_minimum[k], 0.0)
        h = gap * (self.gain / dt) + self.bound_relaxation
        return mink.Constraint(G=G, h=h)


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
