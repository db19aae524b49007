"""The QP solver's control tick: one QP, its guard against collisions, the final clip.

:class:`QPTick` is the part of :class:`~treeik.solvers.qp.QPSolver` that turns a
configuration and a frame set into the next configuration: the QP's Δq (fast path or stock
``mink.solve_ik``), a failed tick returning its input, the collision step guard that splits or
shortens a tick, and the clip into the joint range.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from treeik.solvers.base import (
    Target,
    check_targets,
)
from treeik.solvers.qp_problem import FrameSet

#: [rad] or [m]: a final clip that moves a coordinate by more than this counts in
#: :attr:`QPSolver.clipped_ticks` (below it is rounding: the QP keeps q + Δq in range).
CLIP_ROUNDING = 1e-9


class QPTick:
    """One tick: ``q`` → ``q ⊕ Δq`` (a part of :class:`~treeik.solvers.qp.QPSolver`, reading
    the attributes its ``__init__`` sets)."""

    def _dq(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> np.ndarray:
        """The QP's Δq at ``q``. Raises mink.NoSolutionFound (or a backend's error)."""
        if self.fast:
            return self._backend.solve(self._assembly.build(q, fs, dt, post_gain))
        import mink
        from qpsolvers.warnings import SparseConversionWarning

        cfg = self.configuration
        cfg.update(q)
        self.posture_task.gain = post_gain
        tasks = self._assembly.stock_tasks(fs, self.posture_task, self.user_tasks)
        with warnings.catch_warnings():
            # mink builds dense matrices; qpsolvers warns each time it converts them.
            warnings.simplefilter("ignore", SparseConversionWarning)
            v = mink.solve_ik(
                cfg,
                tasks,
                dt,
                self.backend,
                damping=self.damping,
                limits=self.limits,
                constraints=self.constraints or None,
                **self.backend_options,
            )
        return v * dt

    def _tick(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> np.ndarray:
        """``q ⊕ Δq`` (inside the joint range); ``q`` itself if the QP fails."""
        try:
            if fs.far or self._extras:
                with np.errstate(all="ignore"):  # an overflow shows as a non-finite step
                    dq = self._dq(q, fs, dt, post_gain)
            else:
                dq = self._dq(q, fs, dt, post_gain)
            status = "ok" if math.isfinite(float(dq.sum())) else "non-finite step"
        except Exception as exc:  # a backend crash must not corrupt the configuration
            mink = sys.modules.get("mink")  # a mink exception means mink is imported
            if mink is not None and isinstance(exc, mink.NoSolutionFound):
                status = f"no solution: {exc}"
            else:
                status = f"backend {self.backend} failed: {_described(exc)}"
        if status != "ok":
            if status == "non-finite step":
                status = f"backend {self.backend} returned a non-finite step"
            if not self._quiet and self.last_status in ("ok", "not run"):
                import logging  # here: a failed tick is rare, logging's import is not free

                logging.getLogger("treeik").warning(
                    "QP tick failed (input returned unchanged): %s", status
                )
            self.last_status = status
            self.last_dq = None
            self.failed_ticks += 1
            return q.copy()
        if self._guard is not None:
            q_next, dq = self._guarded(q, dq, fs, dt, post_gain)
        else:
            q_next = q.copy()
            mujoco.mj_integratePos(self.model.mj, q_next, dq, 1.0)
        self.last_status = "ok"
        self.last_dq = dq
        # Last guard against a backend's feasibility tolerance (~1e-9); counted, since the
        # QP's bounds alone should keep q ⊕ Δq in range.
        over = np.maximum(q_next - self._upper, self._lower - q_next, out=self._over)
        if over.max() > 0.0:
            if over.max() > CLIP_ROUNDING:
                self.clipped_ticks += 1
            self._clip(q_next)
        return q_next

    def _guarded(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        fs: FrameSet,
        dt: float,
        post_gain: float,
        splits: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(q ⊕ Δq, Δq)`` where no collision pair ends too close: a violating tick is split
        into two half ticks, each its own QP (``splits`` more times), then shortened (see
        :class:`~treeik.solvers.collision.StepGuard`). The Δq returned is the whole motion."""
        guard = self._guard
        assert guard is not None
        start = self.configuration.data  # the kinematics at q, from the QP's assembly
        q_next, worst = guard.overshoot(q, dq, start)
        if worst == 0.0:
            return q_next, dq
        whole = splits is None  # the whole tick (not one of its halves)
        if whole:
            from treeik.solvers.collision import GUARD_SPLITS

            splits = GUARD_SPLITS
            self.guarded_ticks += 1
        if splits == 0:
            return guard.shorten(q, dq, start)
        q_mid = q
        for _ in range(2):
            try:
                with np.errstate(all="ignore"):
                    dq_half = self._dq(q_mid, fs, 0.5 * dt, post_gain)
            except Exception:  # a sub-step's QP failed: keep what the halves reached
                break
            if not math.isfinite(float(dq_half.sum())):
                break
            q_mid, _ = self._guarded(q_mid, dq_half, fs, 0.5 * dt, post_gain, splits - 1)
        total = np.zeros(self.model.nv)
        mujoco.mj_differentiatePos(self.model.mj, total, 1.0, q, q_mid)
        if whole:
            return self._within_speed(q, q_mid, total, dt)
        return q_mid, total

    def _within_speed(
        self, q: np.ndarray, q_end: np.ndarray, total: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(q_end, total)``, or ``q ⊕ α·total`` with the largest α ≤ 1 inside the tick's
        velocity limits. Each sub-step of a split tick keeps its own share of them, but a
        floating base's limits are in its own frame, which turns between sub-steps: the
        sub-steps' rotations and body-frame translations do not add up to the whole tick's
        (measured: 7 % over the angular limit). Hinge and slide sub-steps add up exactly."""
        box = self._dof_velocity * dt
        limited = box > 0.0
        over = np.abs(total[limited]) / box[limited]
        ratio = float(over.max(initial=0.0))
        mj = self.model.mj
        data = self._err_data
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        for body, adr in self._free_dofs:  # linear: a box in the base frame at the tick's start
            lin = data.xmat[body].reshape(3, 3).T @ total[adr : adr + 3]
            ratio = max(ratio, float(np.abs(lin).max()) / (self.free_linear_velocity * dt))
        if ratio <= 1.0 + 1e-9:
            return q_end, total
        step = total / ratio
        assert self._guard is not None
        self.configuration.update(q)  # the guard measures from the tick's start
        self._guard.limit.compute_qp_inequalities(self.configuration, dt)
        q_next, worst = self._guard.overshoot(q, step, self.configuration.data)
        if worst > 0.0:
            return self._guard.shorten(q, step, self.configuration.data)
        return q_next, step

    def _clip(self, q: np.ndarray) -> np.ndarray:
        """``q`` clipped into the joint range, in place."""
        np.maximum(q, self._lower, out=q)
        return np.minimum(q, self._upper, out=q)

    def _prepare(
        self, targets: Sequence[Target] | Mapping[str, Target], lead: float
    ) -> tuple[list[Target], FrameSet]:
        # With the user's tasks, an empty target set is allowed: they alone drive the tick.
        checked = check_targets(self.model, targets, com=True, allow_empty=bool(self.user_tasks))
        fs = self._assembly.frame_set(checked)
        self._assembly.aim(fs, checked, lead=lead, stock=not self.fast)
        return checked, fs


def _described(exc: BaseException) -> str:
    """``Type: message``, and where it was raised when the message is empty (a bare ``assert``
    in a library said nothing else: ``AssertionError: `` hid which one fired)."""
    text = f"{type(exc).__name__}: {exc}"
    if str(exc) or exc.__traceback__ is None:
        return text
    import traceback  # here: only a failed tick pays for it

    frame = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{text}(raised at {Path(frame.filename).name}:{frame.lineno} in {frame.name})"
