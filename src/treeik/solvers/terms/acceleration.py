"""A penalty on the change of the joint step from one tick to the next (an acceleration term).

The tick's posture task and Levenberg–Marquardt damping penalise the step Δq itself; nothing
else in the QP sees how it differs from the last tick's. This term adds

    w ‖Δq − Δq_prev‖²   (in the QP's ½ Δqᵀ H Δq + cᵀ Δq: H += w I, c −= w Δq_prev)

over the hinge, slide and ball DoFs (not a floating base's, as mink's ``PostureTask``), with
``Δq_prev`` the motion of the previous tick, read from the configurations the ticks start at
(so it is the motion the robot made: after the collision guard and the final clip). It is
mink's ``PostureTask`` with cost √w aimed at ``q ⊕ Δq_prev`` with gain 1, which the tests
check to 1e-9. A joint a target makes bang between its speed cap one tick and rest the next
(velocities alternating 0 / v_max) pays w (v_max dt)² for each switch.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from treeik.errors import SolverError
from treeik.model import RobotModel
from treeik.solvers.terms.base import ObjectiveTerm, Tick


class AccelerationTerm(ObjectiveTerm):
    """w ‖Δq − Δq_prev‖² on the non-free DoFs, while started (module docstring).

    Off until :meth:`start`: a static solve or the first frame's settling ticks are no motion
    whose steps should agree. Once started, a build of the term's tick ``dt`` is a new tick:
    its ``Δq_prev`` is the motion from the last tick's start to this one's. A shorter build
    is a sub-step of the current tick (the collision guard's halves) and aims at its share
    ``Δq_prev · tick.dt / dt``; a longer one (a static iteration) gets nothing from the term.

    Args:
        model: the robot.
        weight: w [cost]² per [rad]² (per [m]² on slide DoFs) of change in the step, > 0.
        dt: the ticks' length [s].
    """

    def __init__(self, model: RobotModel, weight: float, dt: float):
        if not (isinstance(weight, (int, float)) and math.isfinite(weight) and weight > 0):
            raise SolverError(f"AccelerationTerm: weight must be a number > 0, got {weight!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise SolverError(f"AccelerationTerm: dt must be a number > 0 [s], got {dt!r}")
        self.mj, self.weight, self.dt = model.mj, float(weight), float(dt)
        free = [j.dof_adr + k for j in model.joints if j.type == "free" for k in range(6)]
        dofs = np.setdiff1d(np.arange(model.nv), free)  # the DoFs penalised
        self._dofs: slice | np.ndarray = dofs
        self._diag: slice | np.ndarray = dofs * (model.nv + 1)  # their entries of flat H
        if dofs.size and np.array_equal(dofs, np.arange(dofs[0], model.nv)):
            # one run of DoFs (a humanoid: all after its free joint): slices, no gathers
            self._dofs = slice(int(dofs[0]), model.nv)
            self._diag = slice(int(dofs[0]) * (model.nv + 1), None, model.nv + 1)
        self._previous = np.zeros(model.nv)  # Δq_prev [rad] or [m] per DoF
        self._last_q = np.zeros(model.nq)  # where the last tick started
        self._started = self._has_last = False

    @property
    def active(self) -> bool:
        """Whether the term is in the objective (between :meth:`start` and :meth:`stop`)."""
        return self._started

    @property
    def previous(self) -> np.ndarray:
        """Δq_prev: the step the next sub-step aims at (a copy, [rad] or [m] per DoF)."""
        return self._previous.copy()

    def start(self, previous: np.ndarray | None = None) -> None:
        """Put the term in the objective; the first tick's Δq_prev is ``previous`` ``(nv,)``
        (None: zero, a motion from rest)."""
        self._previous[:] = 0.0 if previous is None else previous
        self._started, self._has_last = True, False

    def stop(self) -> None:
        """Take the term out of the objective until the next :meth:`start`."""
        self._started = False

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        if not self._started or tick.dt > self.dt:
            return 0.0
        if tick.dt == self.dt:  # a new tick: the last one's motion is where this one starts
            if self._has_last:
                mujoco.mj_differentiatePos(self.mj, self._previous, 1.0, self._last_q, tick.q)
            self._last_q[:] = tick.q
            self._has_last = True
            share = 1.0
        else:
            share = tick.dt / self.dt
        d = self._dofs
        H.reshape(-1)[self._diag] += self.weight  # (a view: H is contiguous)
        c[d] -= (self.weight * share) * self._previous[d]
        return 0.0

    def __repr__(self) -> str:
        return f"AccelerationTerm(weight={self.weight}, dt={self.dt})"
