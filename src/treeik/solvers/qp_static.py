"""The QP solver's static solve: its descent, restarts and base placement for the search.

:class:`QPStatic` is the part of :class:`~treeik.solvers.qp.QPSolver` that a static
:meth:`~treeik.solvers.qp.QPSolver.solve` runs: the shared search
(:func:`~treeik.solvers.search.held_then_free`) around :class:`_QPDescent` (ticks of
``static_dt`` until the targets hold or the descent stalls), the restart draws (moved only
along the held constraints), the floating base a full-pose target places, and the result.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from treeik.model import RobotModel, frame_pose, is_com
from treeik.model import equality_residual as _equality_residual
from treeik.rotations import matrix_to_quat, quat_to_matrix
from treeik.solvers.base import (
    FrameError,
    IKResult,
    Target,
    pose_errors,
    within_tolerance,
)
from treeik.solvers.qp_problem import FrameSet
from treeik.solvers.search import Attempt, Found, Part, held_then_free

if TYPE_CHECKING:
    from treeik.solvers.qp import QPSolver


#: DoFs of a joint of each type (1 for hinges and slides).
_DOF_WIDTH = {"free": 6, "ball": 3}

#: [m], [rad]: a static solve that stalls with every error below this stops instead of
#: restarting. mink's matrix-to-quaternion conversion does not resolve rotations much below
#: ~1e-8 rad (a 1.4e-10 rad foot rotation reads as an exact match), so tolerances under this
#: floor may stall; a random restart would only trade the answer for a distant posture.
PRECISION_FLOOR = 1e-8


class QPStatic:
    """The static search around the QP's descent (a part of
    :class:`~treeik.solvers.qp.QPSolver`, reading the attributes its ``__init__`` sets)."""

    def constraint_residual(self, q: np.ndarray) -> float | None:
        """Largest |residual| of the held MJCF equality constraints at ``q`` (None if none)."""
        if not self._eq_ids:
            return None
        self._err_data.qpos[:] = q
        return _equality_residual(self.model, self._err_data, self._eq_ids)

    def _search(
        self,
        q: np.ndarray,
        targets: list[Target],
        fs: FrameSet,
        tols: tuple[float, float],
        budget: Budget,
        restarts: int,
    ) -> Found:
        """The shared static search (:func:`~treeik.solvers.search.held_then_free`) around
        this solver's descent, with a floating base that a full-pose target places held first
        (fast path only: the stock one has no held DoFs).

        Without the POE solvers' two levels on a tree (:class:`~treeik.solvers.search.
        TreeSearch`): a QP tick builds the QP of every DoF, so a branch's descent alone at a
        held trunk costs half a tick of the whole (420 against 850 µs on the 60 x 8 tree,
        loaded machine), not the POE's fraction, and the levels' searches spend the ticks
        the restarts need. Measured with them (each branch and the trunk as a descent with
        the rest held; the bench's first 60 problems of the 60 x 8 tree from home): 24 solved
        in the default 10,000 ticks, 47 in 40,000 (mean 7.5 s), 48 with the branches placed
        at partial restarts alone (mean 2.3 s), 49 without (mean 1.3 s)."""
        budget.beyond = self._reach.beyond(targets, tols[0])  # said in a failure's message
        # Cold, as a new solver would start: the last solve's warm start must not steer this one.
        self._backend.forget()
        whole = _QPDescent(self, targets, fs, tols, budget)
        held = _place_bases(self, targets, q) if restarts and self.fast else None
        parts = None
        if held is not None:
            q, base = held
            at = np.zeros(self.model.nq, dtype=bool)
            at[base] = True
            # One part, every group at once: a QP tick costs nearly as much for one group
            # as for all (the QP keeps every DoF), so the POE's one group at a time
            # (held_parts) took more ticks and no less time (bench problems from home, 100
            # each, interleaved: Unitree G1 median 75.5 -> 106.5 ticks, 24.1 -> 22.5 ms;
            # bundled humanoid 15.5 -> 26 ticks, 8.3 -> 10.1 ms).
            parts = [
                Part(np.arange(self.model.nq), _QPDescent(self, targets, fs, tols, budget, at))
            ]

        history: list[np.ndarray] | None = [] if budget.record_history else None
        return held_then_free(whole, q, parts, whole.evaluate, restarts, self.policy, history)

    def _result(
        self, found: Found, targets: list[Target], budget: Budget, elapsed: float
    ) -> IKResult:
        best = found.best
        errors = pose_errors(self.model, best.x, targets, self._err_data)
        residual = self.constraint_residual(best.x)
        n = found.restarts
        extra = f" after {n} restart{'s' if n != 1 else ''}" if n else ""
        if best.converged:
            message = f"converged in {found.iterations} iterations{extra}"
        else:
            worst_p = max((e.position for e in errors.values()), default=0.0)
            worst_r = max((e.rotation for e in errors.values()), default=0.0)
            message = (
                f"not converged: {budget.reason}{extra}; best errors {worst_p:.3g} m, "
                f"{worst_r:.3g} rad"
            )
            if residual is not None:
                message += f", constraint residual {residual:.3g}"
            if budget.beyond is not None:
                message += f"; {budget.beyond}"
        history = found.history
        return IKResult(
            solver=self.name,
            q=best.x.copy(),
            converged=best.converged,
            iterations=found.iterations,
            time_s=elapsed,
            errors=errors,
            message=message,
            history=np.array(history) if history is not None else None,
            constraint_residual=residual,
            restarts=n,
        )

    def _random_q(self, rng: np.random.Generator, q: np.ndarray) -> np.ndarray:
        """A restart: limited hinge/slide joints uniform in range (with margin), others kept.

        A range narrower than twice the margin gives its midpoint.
        """
        out = q.copy()
        lo, hi = self._cfg_lo, self._cfg_hi
        mid = 0.5 * (self._lower[self._cfg_qadr] + self._upper[self._cfg_qadr])
        crossed = lo > hi
        out[self._cfg_qadr] = rng.uniform(np.where(crossed, mid, lo), np.where(crossed, mid, hi))
        for j in self.model.joints:
            if j.type == "hinge" and j.range is None:
                out[j.qpos_adr] = rng.uniform(-math.pi, math.pi)
        if self.constraints:
            out = self._along_constraints(q, out)
        return out

    def _along_constraints(self, q: np.ndarray, drawn: np.ndarray) -> np.ndarray:
        """``q`` moved toward ``drawn`` only along the held constraints (the user's and the
        MJCF equalities): the step projected onto the null space of their Jacobians at ``q``.

        A frozen DoF (``DofFreezingTask``, whose error is always 0) thus keeps its value
        exactly and a linear coupling stays satisfied; a nonlinear constraint is left with
        a second-order residual, which the next tick's equality rows correct.
        """
        mj, cfg = self.model.mj, self.configuration
        step = np.zeros(self.model.nv)
        mujoco.mj_differentiatePos(mj, step, 1.0, q, drawn)
        cfg.update(q)
        A = np.vstack([np.atleast_2d(task.compute_jacobian(cfg)) for task in self.constraints])
        _, sv, vt = np.linalg.svd(A, full_matrices=False)
        rows = vt[sv > sv.max(initial=0.0) * max(A.shape) * np.finfo(float).eps]
        step -= rows.T @ (rows @ step)
        out = q.copy()
        mujoco.mj_integratePos(mj, out, step, 1.0)
        return self._clip(out)


class Budget:
    """What the descents of one static solve share: the QP's tick budget, why the last
    descent stopped and whether to record iterates."""

    def __init__(self, max_iter: int, record_history: bool):
        self.max_iter, self.spent = max_iter, 0
        self.reason = ""
        self.record_history = record_history
        self.beyond: str | None = None  # why a target is out of reach (treeik.solvers.reach)


class _QPDescent:
    """One static descent of the QP for the shared search (:mod:`treeik.solvers.search`): ticks
    of ``static_dt`` from a start until every target holds, the descent stalls (or a tick
    fails), or the solve's tick budget is spent; the ``fixed`` qpos coordinates (a placed
    floating base; their DoFs bounded to Δq = 0) do not move, nor do restarts draw them.
    Coordinates are qpos."""

    def __init__(
        self,
        solver: QPSolver,
        targets: list[Target],
        fs: FrameSet,
        tols: tuple[float, float],
        budget: Budget,
        fixed: np.ndarray | None = None,
    ):
        self.solver, self.targets, self.fs = solver, targets, fs
        self.tol_pos, self.tol_rot = tols
        self.budget, self.fixed = budget, fixed
        self.held = None if fixed is None else _dofs_of(solver.model, fixed)
        self.chained = _chained(solver.model, targets)
        if fixed is not None:
            self.chained &= ~fixed  # restarts draw only what the descent moves
        self.moves = self.chained.any(axis=0)

    def _errors(self, q: np.ndarray) -> dict[str, FrameError]:
        return pose_errors(self.solver.model, q, self.targets, self.solver._err_data)

    def _holds(self, errors: Mapping[str, FrameError], q: np.ndarray) -> bool:
        if not within_tolerance(errors, self.tol_pos, self.tol_rot):
            return False
        residual = self.solver.constraint_residual(q)
        return residual is None or residual <= self.tol_pos

    def evaluate(self, q: np.ndarray) -> Attempt:
        """A descent of no tick: ``q`` judged as it is."""
        errors = self._errors(q)
        cost = _weighted(errors, self.targets)
        ok = self._holds(errors, q)
        return Attempt(q, cost, _errs(errors, self.targets), 0, ok, True)

    def descend(self, x0: np.ndarray) -> Attempt:
        s, budget = self.solver, self.budget
        s._held_dofs.dofs = self.held
        try:
            return self._descend(x0, s, budget)
        finally:
            s._held_dofs.dofs = None

    def _descend(self, q: np.ndarray, s: QPSolver, budget: Budget) -> Attempt:
        history = [q.copy()] if budget.record_history else None
        posture_on = s._assembly.posture_active
        stall = s.policy.detector()
        best: tuple[np.ndarray, float, dict[str, FrameError]] | None = None
        ticks = 0
        while True:
            errors = self._errors(q)
            cost = _weighted(errors, self.targets)
            if best is None or cost < best[1]:  # the first even at an infinite cost
                best = (q, cost, errors)
            if self._holds(errors, q):
                return Attempt(q, cost, _errs(errors, self.targets), ticks, True, True, history)
            if budget.spent >= budget.max_iter:
                budget.reason = f"iteration limit {budget.max_iter} reached"
                return self._stop(best, ticks, True, history)
            worst = max((max(e.position, e.rotation) for e in errors.values()), default=0.0)
            if posture_on and worst < s.polish_below:
                posture_on = False
                stall.reset()
            stalled = stall.update(cost)
            q_next = s._tick(q, self.fs, s.static_dt, s.gain if posture_on else 0.0)
            ticks += 1
            budget.spent += 1
            failed = s.last_status != "ok"
            if stalled or failed or np.array_equal(q_next, q):
                stall.reset()
                if posture_on and not failed:
                    posture_on = False  # its bias may be what holds the descent back
                elif not failed and worst <= PRECISION_FLOOR:
                    # Below mink's resolution a restart cannot do better, only elsewhere.
                    budget.reason = (
                        f"stalled at the QP's numerical resolution (worst error {worst:.3g} "
                        f"<= {PRECISION_FLOOR:g})"
                    )
                    return self._stop(best, ticks, True, history)
                else:
                    budget.reason = (
                        f"stalled ({s.last_status})"
                        if failed
                        else f"{s.policy.stall_message()} (targets unreachable, conflicting "
                        "or blocked by joint limits)"
                    )
                    return self._stop(best, ticks, False, history)
            q = q_next
            if history is not None:
                history.append(q.copy())

    def _stop(
        self,
        best: tuple[np.ndarray, float, dict[str, FrameError]] | None,
        ticks: int,
        ended: bool,
        history: list[np.ndarray] | None,
    ) -> Attempt:
        """The descent's best iterate as its outcome."""
        assert best is not None
        q, cost, errors = best
        return Attempt(q, cost, _errs(errors, self.targets), ticks, False, ended, history)

    def draw(self, rng: np.random.Generator, around: np.ndarray) -> np.ndarray:
        x = self.solver._random_q(rng, around)
        if self.fixed is not None:  # held coordinates stay where they are
            x[self.fixed] = around[self.fixed]
        return x

    def settle(self, stalled: np.ndarray, x: np.ndarray) -> np.ndarray:
        # A restart moves only along the held constraints: from the stall toward the draw.
        return self.solver._along_constraints(stalled, x) if self.solver.constraints else x


def _errs(errors: Mapping[str, FrameError], targets: Sequence[Target]) -> np.ndarray:
    """Per target: position [m], rotation [rad] (the search's ``Attempt.errs``)."""
    return np.array([[errors[t.frame].position, errors[t.frame].rotation] for t in targets])


def _chained(model: RobotModel, targets: Sequence[Target]) -> np.ndarray:
    """(targets, nq) bool: target g's frame moves with qpos coordinate i (every joint on its
    body's path to the world; every joint for the centre of mass)."""
    mj = model.mj
    widths = {"free": 7, "ball": 4}  # qpos coordinates
    out = np.zeros((len(targets), model.nq), dtype=bool)
    for g, t in enumerate(targets):
        if is_com(t.frame):
            out[g] = True
            continue
        b = model.frame_body(t.frame)
        while b > 0:
            for j in range(mj.body_jntadr[b], mj.body_jntadr[b] + mj.body_jntnum[b]):
                info = model.joints[j]
                out[g, info.qpos_adr : info.qpos_adr + widths.get(info.type, 1)] = True
            b = int(mj.body_parentid[b])
    return out


def _place_bases(
    solver: QPSolver, targets: Sequence[Target], q: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """``q`` with every floating base that carries a full-pose target (no joint between) put
    where the target puts it, and those bases' qpos indices; None when no target fixes one."""
    model, mj, data = solver.model, solver.model.mj, solver._err_data
    q = q.copy()
    coords: list[int] = []
    for j in solver._free:
        base = int(mj.jnt_bodyid[j.id])
        for t in targets:
            if t.position_only or t.position_cost == 0.0 or t.orientation_cost == 0.0:
                continue
            if is_com(t.frame):
                continue
            b = model.frame_body(t.frame)
            while b != base and b > 0 and mj.body_jntnum[b] == 0:
                b = int(mj.body_parentid[b])
            if b != base:
                continue
            data.qpos[:] = q
            mujoco.mj_kinematics(mj, data)
            T_world_base = np.eye(4)
            T_world_base[:3, :3] = quat_to_matrix(q[j.qpos_adr + 3 : j.qpos_adr + 7])
            T_world_base[:3, 3] = q[j.qpos_adr : j.qpos_adr + 3]
            T_frame_base = np.linalg.solve(frame_pose(data, model.frame(t.frame)), T_world_base)
            placed = t.T_world_target @ T_frame_base
            q[j.qpos_adr : j.qpos_adr + 3] = placed[:3, 3]
            q[j.qpos_adr + 3 : j.qpos_adr + 7] = matrix_to_quat(placed[:3, :3])
            coords += range(j.qpos_adr, j.qpos_adr + 7)
            break
    return (q, np.array(coords, dtype=np.int64)) if coords else None


def _dofs_of(model: RobotModel, fixed: np.ndarray) -> np.ndarray:
    """The DoF indices of the joints with a ``fixed`` qpos coordinate."""
    dofs = [
        d
        for j in model.joints
        if fixed[j.qpos_adr]
        for d in range(j.dof_adr, j.dof_adr + _DOF_WIDTH.get(j.type, 1))
    ]
    return np.array(dofs, dtype=np.int64)


def _weighted(errors: Mapping[str, FrameError], targets: Sequence[Target]) -> float:
    """Σ (c_p · position error)² + (c_o · rotation error)², [cost]²."""
    total = 0.0
    for t in targets:
        e = errors[t.frame]
        p = t.position_cost * e.position
        o = t.effective_orientation_cost * e.rotation
        total += p * p + o * o  # x * x gives inf past float range where x ** 2 raises
    return total
