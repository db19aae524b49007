"""The joint boxes: position and velocity limits per DoF, the floating base's speed rows, and
the DoFs a static descent holds.

mink's ``ConfigurationLimit`` (hinge and slide joints) and ``VelocityLimit`` as box bounds,
the same feasible set as mink's ±I rows (compiled:
:func:`treeik.solvers._qp_kernels.joint_boxes`); mink's ``FreeJointVelocityLimit`` as the
angular part in the box and the linear part as rows Rᵀ (the base frame's axes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from treeik.solvers import qp_jit
from treeik.solvers._qp_kernels import INF
from treeik.solvers.terms.base import BoxTerm, InequalityTerm, Rows, Tick


class JointBoxes(BoxTerm):
    """|Δq_d| ≤ v_d dt, and a limited hinge or slide joint's share of its distance left.

    Args:
        dof_velocity: velocity limit per DoF [rad]/[s] or [m]/[s] (0: none).
        dof_qadr: qpos address of each DoF with a position limit (-1: none).
        lower, upper: the position limit per DoF, margin applied (±inf: none).
        limit_gain: ConfigurationLimit's gain, the share of the distance left one tick may use.
        jit: as :class:`~treeik.solvers.terms.frames.FramesTerm`'s.
    """

    def __init__(
        self,
        dof_velocity: np.ndarray,
        dof_qadr: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        limit_gain: float,
        jit: bool | None = None,
    ):
        self.dof_velocity = dof_velocity
        self.dof_qadr = np.asarray(dof_qadr, dtype=np.int64)
        self.lower, self.upper = lower, upper
        self.limit_gain, self.jit = limit_gain, jit
        self._dt = math.nan  # dt of the cached velocity step
        self._vstep = np.full(dof_velocity.shape, INF)

    def bound(self, tick: Tick, lb: np.ndarray, ub: np.ndarray) -> None:
        if tick.dt != self._dt:
            self._vstep = np.where(self.dof_velocity > 0, tick.dt * self.dof_velocity, INF)
            self._dt = tick.dt
        qp_jit.boxer(self.jit)(
            tick.q, self._vstep, self.lower, self.upper, self.dof_qadr, self.limit_gain, lb, ub
        )

    def __repr__(self) -> str:
        return f"JointBoxes(nv={self.dof_velocity.size}, limit_gain={self.limit_gain})"


class FreeJointRows(InequalityTerm):
    """Each floating base's linear speed within ``v dt`` along its own axes: rows Rᵀ.

    Args:
        nv: the model's DoF count.
        free_joints: (body id, first DoF address) of every free joint.
        linear_velocity: the limit [m]/[s].
    """

    def __init__(self, nv: int, free_joints: Sequence[tuple[int, int]], linear_velocity: float):
        self.free_joints = list(free_joints)
        self.linear_velocity = linear_velocity
        self._G = np.zeros((3 * len(self.free_joints), nv))
        self._dt = math.nan
        self._rows = Rows(self._G, np.zeros(0), np.zeros(0))  # G filled each tick, bounds per dt
        # (row block of G, Rᵀ of the body) views, made for the first MjData seen: a copy
        # between views is a third of a microsecond, indexing each tick three times that.
        self._views: list[tuple[np.ndarray, np.ndarray]] = []
        self._data: object = None

    def inequalities(self, tick: Tick) -> Rows | None:
        if not self.free_joints:
            return None
        data = tick.configuration.data
        if data is not self._data:
            self._views = [
                (self._G[3 * j : 3 * j + 3, adr : adr + 3], data.xmat[body].reshape(3, 3).T)
                for j, (body, adr) in enumerate(self.free_joints)
            ]
            self._data = data
        for rows, R_T in self._views:
            np.copyto(rows, R_T)
        if tick.dt != self._dt:
            hi = np.full(self._G.shape[0], tick.dt * self.linear_velocity)
            self._rows = Rows(self._G, -hi, hi)
            self._dt = tick.dt
        return self._rows

    def __repr__(self) -> str:
        return f"FreeJointRows(joints={len(self.free_joints)}, v={self.linear_velocity})"


class HeldDofs(BoxTerm):
    """DoFs held still: their bounds set to Δq = 0 (a static descent's placed floating base,
    which has no position limit). ``dofs`` is set and cleared by the descent; None holds
    nothing."""

    def __init__(self) -> None:
        self.dofs: np.ndarray | None = None

    def reset(self) -> None:
        """Hold nothing (a descent that raised may have left its DoFs)."""
        self.dofs = None

    def bound(self, tick: Tick, lb: np.ndarray, ub: np.ndarray) -> None:
        if self.dofs is not None:
            lb[self.dofs] = 0.0
            ub[self.dofs] = 0.0

    def __repr__(self) -> str:
        return f"HeldDofs({self.dofs!r})"
