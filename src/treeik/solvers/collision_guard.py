"""The step guard: does a tick's step end a watched pair too close? (:class:`StepGuard`)."""

from __future__ import annotations

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.solvers.collision_limit import PairMeasure, WatchedLimit

#: [m]: a tick may end a watched pair at most this far under ``minimum_distance`` (and never
#: closer than it started, once under) before :class:`StepGuard` corrects it.
GUARD_TOLERANCE = 5e-4
#: [m]: what a tick may lose of a pair's distance under that limit (or under its start, once
#: under), down to GUARD_BAND under the limit: the linearisation's error while a link slides
#: along a mesh's facets at the margin, ~1 µm a tick on a Unitree G1's torso, which the guard
#: would otherwise halve away (measured: 15,058 refused ends on the hop clip, median 0.08 µm,
#: the loop at 45 frames/s).
GUARD_CREEP = 2e-5
#: [m]: how far under the limit creeping (GUARD_CREEP) may take a pair.
GUARD_BAND = 4e-4
#: Re-solves of a violating step, each with a row per violating pair (:meth:`StepGuard.rows`),
#: before the guard splits it (measured on a Booster T1's hop clip: 2 left 368 sub-steps
#: scaled, 3 left 53).
GUARD_RESOLVES = 3
#: [m]: how far above its floor a re-solve's row aims a violating pair: room for the error of a
#: row linearised at the step's end (measured on a disc hand tilting on a box trunk: 5 µm left
#: 577 of 1,000 ticks scaled, 20 µm none).
GUARD_RESOLVE_MARGIN = 2e-5
#: Times a violating tick is split in two (up to 2**GUARD_SPLITS sub-steps).
GUARD_SPLITS = 3
#: Halvings of a tick's step :class:`StepGuard` tries before it keeps the tick's start.
GUARD_HALVINGS = 10


#: No violating pair: (indices, end distances [m], floors [m], nearest points at the end).
_NONE = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), np.zeros((0, 6)))


class StepGuard:
    """Measures the end of a tick's step: does a watched pair end it too close?

    mink's limit is linear in Δq: a fast move, a pair first seen inside the detection distance
    or a link sliding along a curved surface can end a tick centimetres under
    ``minimum_distance`` (measured: 11.6 mm on the humanoid's fast sweep, 36 mm on the tree
    passing its post). A pair *violates* when its distance ends under ``minimum_distance −
    GUARD_TOLERANCE`` (its own minimum, for a pair resting inside it) and under its distance
    at the start, by more than ``GUARD_CREEP`` while within ``GUARD_BAND`` under (its
    *floor*).

    The QP solver then re-solves the tick's QP with one more row per violating pair
    (:meth:`rows`: the pair's distance linearised at the step's end, where the violation is,
    kept above its floor), up to ``GUARD_RESOLVES`` times, so that only the motion into the
    contact goes and the rest of the body still tracks: a pair's distance is not linear in Δq
    (a hand's cylinder tilting on a box's face switches the nearest feature: flat, then
    closing at once), so the start's row alone lets it close. If the step still violates,
    the tick is split into two half ticks, each a QP linearised where it starts (up to
    ``GUARD_SPLITS`` times: 2, 4, 8 sub-steps), each re-solved the same way; a sub-step that
    still violates is scaled by ½, ¼, ... (:meth:`shorten`, ``GUARD_HALVINGS`` times, then 0),
    the last resort (``QPSolver.scaled_ticks`` counts it). A re-solved or scaled step stays
    inside the joint and velocity limits.

    The measurement is the limit's own (:meth:`WatchedLimit.measure`: broad phase, then
    ``mj_geomDistance`` for the pairs within the detection distance), taken at the end of the
    step and handed to the limit, which reuses it when the next tick starts there: in a control
    loop each configuration is measured once. A pair's distance at the start is the limit's
    measurement there (a pair it did not keep was beyond the detection distance). That
    measurement leaves out the pairs proved farther than their minimum plus
    :data:`~treeik.solvers.collision_limit.LEAVE_OUT_MARGIN` (none can end the tick too
    close); the tick that starts there checks that its step keeps their rows
    (:meth:`unsure_rows`), else solves again with them.
    """

    def __init__(self, model: RobotModel, limit: WatchedLimit):
        mj = model.mj
        self.mj, self.limit = mj, limit
        self.threshold = limit.minimum_distance_from_collisions - GUARD_TOLERANCE
        self.g1, self.g2 = limit.g1, limit.g2
        self.data = mujoco.MjData(mj)
        self._qpos = self.data.qpos  # one view, kept (each ``data.qpos`` makes a new one)
        self._d0 = np.full(limit.max_num_contacts, np.inf)
        # Each pair's limit, its minimum less GUARD_TOLERANCE [m], for the pair minimums it
        # was computed from (:meth:`_limits`; the limit's ``pair_minimum`` may be replaced).
        self._limit_of: tuple[np.ndarray | None, np.ndarray] = (None, _NONE[1])
        # The last overshoot's violating pairs: their indices, end distances and floors [m].
        self._violating = _NONE

    def overshoot(
        self, q: np.ndarray, step: np.ndarray, start: mujoco.MjData
    ) -> tuple[np.ndarray, float]:
        """``(q ⊕ step, worst violation [m])``; the violation is 0 when every pair keeps.

        ``start`` holds the kinematics at ``q`` and the limit's last rows were computed there
        (the QP's configuration data, right after the QP).
        """
        q_next = q.copy()
        mj, end, watched = self.mj, self.data, self.limit
        mujoco.mj_integratePos(mj, q_next, step, 1.0)
        np.copyto(self._qpos, q_next)
        mujoco.mj_kinematics(mj, end)
        m1 = watched.measure(end, leave_out=True)  # the next tick checks what it leaves out
        watched.remember(q_next, m1)
        # Most ends keep every pair: one gather and one test then (``any``, not
        # ``count_nonzero``: 0.5 µs against 2.3 µs on a few pairs).
        if not m1.idx.size:  # no pair within the detection distance
            self._violating = _NONE
            return q_next, 0.0
        limit = self._limits()[m1.idx]  # per pair
        close = m1.dist < limit
        if not close.any():
            self._violating = _NONE
            return q_next, 0.0
        m0 = watched.measured(q, start)
        d0 = self._d0
        d0.fill(np.inf)
        d0[m0.idx] = m0.dist
        k, d1, ft = m1.idx[close], m1.dist[close], m1.fromto[close]
        lim, start = limit[close], d0[k]
        # GUARD_CREEP a tick under the limit (or the start), down to GUARD_BAND under the
        # limit; below that no closer than the start.
        floor = np.maximum(
            np.minimum(lim, start) - GUARD_CREEP, np.minimum(lim - GUARD_BAND, start)
        )
        over = floor - d1
        bad = over > 0.0
        self._violating = (k[bad], d1[bad], floor[bad], ft[bad])
        return q_next, max(float(np.max(over)), 0.0)

    def _limits(self) -> np.ndarray:
        """Each pair's limit [m]: its minimum (``WatchedLimit.pair_minimum``) less
        ``GUARD_TOLERANCE``, computed once per array of minimums."""
        minimum = self.limit.pair_minimum
        if self._limit_of[0] is not minimum:
            self._limit_of = (minimum, minimum - GUARD_TOLERANCE)
        return self._limit_of[1]

    def arm(self, q: np.ndarray) -> None:
        """The tick's QP at ``q`` may leave pairs out of its rows (:meth:`WatchedLimit.arm`):
        the tick then checks its steps with :meth:`unsure_rows`."""
        self.limit.arm(q)

    def unsure_rows(
        self, step: np.ndarray, start: mujoco.MjData
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Rows ``G Δq ≤ h`` the QP at ``start`` left out that ``step`` might break, or None
        (:meth:`WatchedLimit.unsure_rows`): the tick adds them to its QP and solves again."""
        return self.limit.unsure_rows(step, start)

    def rows(self, step: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``G Δq ≤ h`` that keep each pair the last :meth:`overshoot` (of ``step``) found
        violating ``GUARD_RESOLVE_MARGIN`` above its floor, linearised at that step's end.

        The limit's own rows at the end (``G = −∂d/∂Δq``, :meth:`WatchedLimit.
        compute_qp_inequalities`) with the bound ``d₁ + ∂d/∂Δq · (Δq − step) ≥ floor +
        margin``: ``h = d₁ − floor − margin + G · step``. Δq is in the tangent space at the
        tick's start, G at its end: the same for hinges and slides, a floating base's frame
        turned by one step (the next overshoot measures what that leaves).
        """
        k, d1, floor, fromto = self._violating
        end = self.data  # the kinematics at the end of ``step`` (the last overshoot's)
        mujoco.mj_comPos(self.mj, end)  # the rows read cdof and subtree_com
        # The violating pairs' rows alone (each row reads its own pair only): the rows of every
        # pair at the end, measuring the pairs the end's measurement left out, cost a T1's hop
        # clip a fifth of its re-solves' CPU time.
        G = self.limit.pair_rows(PairMeasure(k, d1, fromto), end, dt)[0]
        return G, d1 - floor - GUARD_RESOLVE_MARGIN + G @ step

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
