"""The step guard: does a tick's step end a watched pair too close? (:class:`StepGuard`)."""

from __future__ import annotations

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.solvers.collision_limit import WatchedLimit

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
    GUARD_TOLERANCE`` (its own minimum, for a pair resting inside it) and under its distance
    at the start, by more than ``GUARD_CREEP`` while within ``GUARD_BAND`` under. The QP
    solver then splits the tick into two half ticks, each a QP linearised where it starts (up
    to ``GUARD_SPLITS`` times: 2,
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
        limit = self.limit.pair_minimum[m1.idx] - GUARD_TOLERANCE  # per pair
        close = m1.dist < limit
        if not close.any():
            return q_next, 0.0
        m0 = self.limit.measured(q, start)
        d0 = self._d0
        d0.fill(np.inf)
        d0[m0.idx] = m0.dist
        k, d1 = m1.idx[close], m1.dist[close]
        lim, start = limit[close], d0[k]
        # GUARD_CREEP a tick under the limit (or the start), down to GUARD_BAND under the
        # limit; below that no closer than the start.
        floor = np.maximum(
            np.minimum(lim, start) - GUARD_CREEP, np.minimum(lim - GUARD_BAND, start)
        )
        worst = float(np.max(floor - d1))
        return q_next, max(worst, 0.0)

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
