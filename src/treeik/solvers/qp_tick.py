"""The QP solver's control tick: one QP, its guard against collisions, the final clip.

:class:`QPTick` is the part of :class:`~treeik.solvers.qp.QPSolver` that turns a
configuration and a frame set into the next configuration: the QP's Δq (fast path or stock
mink: ``mink.build_ik`` and its qpsolvers backend, as ``mink.solve_ik`` does), a failed tick
returning its input, the collision step guard that re-solves, splits or shortens a tick, and
the clip into the joint range.

A tick fails in one of three stages, which its status names: building the QP (``"QP build
failed: ..."``), solving it (``"no solution: ..."``, ``"backend daqp failed: ..."``, ``"backend
daqp returned a non-finite step"``) or the collision guard (``"collision guard failed: ..."``).
Only what each stage's numerics and backend raise fail a tick (:data:`NUMERICS`,
:func:`solve_errors`, a :class:`~treeik.errors.TreeikError` from a term); anything else is a
bug and propagates.
"""

from __future__ import annotations

import contextlib
import math
import sys
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik.errors import TreeikError
from treeik.solvers.base import (
    Target,
    check_targets,
)
from treeik.solvers.qp_problem import FrameSet

#: [rad] or [m]: a final clip that moves a coordinate by more than this counts in
#: :attr:`QPSolver.clipped_ticks` (below it is rounding: the QP keeps q + Δq in range).
CLIP_ROUNDING = 1e-9

#: What the numerics of any stage raise: a singular or non-finite matrix, MuJoCo's own errors.
NUMERICS: tuple[type[Exception], ...] = (np.linalg.LinAlgError, ArithmeticError, mujoco.FatalError)
#: What building the QP may fail with: the numerics, or a term's own error.
BUILD_ERRORS: tuple[type[Exception], ...] = (*NUMERICS, TreeikError)
_NO_ERRSTATE = contextlib.nullcontext()  # numpy's own error state (reusable)
_MAX = np.maximum.reduce  # ndarray.max without its Python wrapper (NaN propagates the same)


def solve_errors() -> tuple[type[Exception], ...]:
    """What a backend's solve may fail with: mink's ``NoSolutionFound`` (no solution),
    qpsolvers' errors, the numerics, and the ``ValueError`` or bare ``AssertionError`` of a
    backend's compiled code (daqp rejects a buffer with a ``ValueError``). mink and qpsolvers
    count only once imported: nothing of theirs is raised before."""
    errors: list[type[Exception]] = [*NUMERICS, ValueError, AssertionError]
    mink = sys.modules.get("mink")
    if mink is not None:
        errors.append(mink.NoSolutionFound)
    qpsolvers = sys.modules.get("qpsolvers")
    if qpsolvers is not None:
        errors.append(qpsolvers.QPError)
    return tuple(errors)


@dataclass(frozen=True)
class StockQP:
    """The stock path's QP: mink's qpsolvers ``Problem`` and the tick's ``dt`` [s] (mink's
    ``solve_ik`` returns Δq / dt, which the stock solve multiplies back)."""

    problem: Any
    dt: float

    def with_rows(self, G: np.ndarray, h: np.ndarray) -> StockQP:
        """This QP with the rows ``G Δq ≤ h`` added."""
        import qpsolvers

        p = self.problem
        G_all = G if p.G is None else np.vstack((p.G, G))
        h_all = h if p.h is None else np.concatenate((p.h, h))
        problem = qpsolvers.Problem(p.P, p.q, G_all, h_all, p.A, p.b, p.lb, p.ub)
        return StockQP(problem, self.dt)

    def with_box(self, lo: np.ndarray, hi: np.ndarray) -> StockQP:
        """This QP with ``lo ≤ Δq ≤ hi`` added, as 2 nv rows (mink's QP holds its limits as
        rows too)."""
        eye = np.eye(lo.size)
        return self.with_rows(np.vstack((eye, -eye)), np.concatenate((hi, -lo)))


class QPTick:
    """One tick: ``q`` → ``q ⊕ Δq`` (a part of :class:`~treeik.solvers.qp.QPSolver`, reading
    the attributes its ``__init__`` sets)."""

    #: Violating ticks whose re-solve (:meth:`StepGuard.rows`) kept every pair above its floor.
    resolved_ticks: int = 0
    #: Ticks (or sub-steps) the step guard had to scale down: its last resort.
    scaled_ticks: int = 0
    #: The last target set that :meth:`_prepare` checked: (ids, checked targets, frame set).
    _checked_targets: tuple[tuple[int, ...], list[Target], FrameSet] | None = None
    #: The QP at ``q`` for ``(q, fs, dt, post_gain)``, and the Δq of a built QP: the one build
    #: and solve of every tick, of :meth:`_dq` and of the guard's re-solves (:meth:`_paths`,
    #: set by ``QPSolver.__init__``).
    _build: Callable[[np.ndarray, FrameSet, float, float], Any]
    _solve_qp: Callable[[Any], np.ndarray]
    #: True while :meth:`_quiet_ticks` holds NumPy's floating-point errors ignored.
    _errors_ignored: bool = False

    @contextlib.contextmanager
    def _quiet_ticks(self) -> Iterator[None]:
        """The ticks inside with NumPy's floating-point errors ignored once for all where each
        tick would ignore them (a QP with extra terms: an overflow shows as a non-finite step),
        instead of an error state entered per tick (2.4 µs of a 150-280 µs humanoid tick)."""
        if not self._extras or self._errors_ignored:
            yield
            return
        with np.errstate(all="ignore"):
            self._errors_ignored = True
            try:
                yield
            finally:
                self._errors_ignored = False

    def _stock_build(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> StockQP:
        """The stock path's QP at ``q``: mink's qpsolvers ``Problem`` (``mink.build_ik``, as
        ``mink.solve_ik`` builds it)."""
        import mink

        cfg = self.configuration
        cfg.update(q)
        self.posture_task.gain = post_gain
        tasks = self._assembly.stock_tasks(fs, self.posture_task, self.user_tasks)
        cfg.check_limits(safety_break=False)  # as mink.solve_ik does
        problem = mink.build_ik(cfg, tasks, dt, self.damping, self.limits, self.constraints or None)
        return StockQP(problem, dt)

    def _stock_solve(self, qp: StockQP) -> np.ndarray:
        """Δq of the stock path's QP by qpsolvers, as ``mink.solve_ik`` solves it. Raises mink's
        NoSolutionFound (or a backend's error)."""
        import qpsolvers
        from qpsolvers.warnings import SparseConversionWarning

        with warnings.catch_warnings():
            # mink builds dense matrices; qpsolvers warns each time it converts them.
            warnings.simplefilter("ignore", SparseConversionWarning)
            options = self.backend_options
            result = qpsolvers.solve_problem(qp.problem, solver=self.backend, **options)
        if not result.found or result.x is None:
            import mink

            raise mink.NoSolutionFound(self.backend)
        return (result.x / qp.dt) * qp.dt  # mink.solve_ik's velocity, times dt (the same bits)

    def _paths(self) -> tuple[Callable[..., Any], Callable[[Any], np.ndarray]]:
        """``(build, solve)`` of this solver's path, for :attr:`_build` and :attr:`_solve_qp`:
        the assembly's and the backend's (fast path) or mink's (stock path)."""
        if self.fast:
            return self._assembly.build, self._backend.solve
        return self._stock_build, self._stock_solve

    def _solve(
        self,
        qp: Any,
        rows: tuple[np.ndarray, np.ndarray] | None = None,
        box: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Δq of a built QP, with ``rows`` ``(G, h)``: ``G Δq ≤ h`` added, and ``box`` ``(lo,
        hi)``: ``lo ≤ Δq ≤ hi``. Raises mink's NoSolutionFound (or a backend's error)."""
        qp = qp if rows is None else qp.with_rows(*rows)
        if box is not None:
            qp = qp.with_box(*box)
            if qp is None:
                import mink

                raise mink.NoSolutionFound("the re-solve's box leaves no Δq")
        return self._solve_qp(qp)

    def _dq(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> np.ndarray:
        """The QP's Δq at ``q``. Raises mink.NoSolutionFound (or a backend's error)."""
        self._qp = self._build(q, fs, dt, post_gain)
        return self._solve_qp(self._qp)

    def _tick(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> np.ndarray:
        """``q ⊕ Δq`` (inside the joint range); ``q`` itself if the QP fails."""
        if self._guard is not None:
            self._guard.arm(q)  # its QP may leave pairs out: _guarded checks the step
        stage = "build"
        try:
            quiet = (fs.far or self._extras) and not self._errors_ignored
            with np.errstate(all="ignore") if quiet else _NO_ERRSTATE:
                # (an overflow shows as a non-finite step)
                self._qp = qp = self._build(q, fs, dt, post_gain)  # (_dq inline: a call less)
                stage = "solve"
                dq = self._solve_qp(qp)
        except Exception as exc:  # a backend's failure must not corrupt the configuration
            if not isinstance(exc, BUILD_ERRORS if stage == "build" else solve_errors()):
                raise  # a bug, not a failed tick
            return self._failed(q, self._failure(stage, exc))
        if self._guard is not None:
            if not math.isfinite(float(dq.sum())):  # the guard measures along a finite Δq
                return self._failed(q, self._non_finite)
            try:
                q_next, dq = self._guarded(q, dq, fs, dt, post_gain)
            except BUILD_ERRORS as exc:
                return self._failed(q, f"collision guard failed: {_described(exc)}")
        else:
            q_next = q.copy()
            mujoco.mj_integratePos(self.model.mj, q_next, dq, 1.0)
        # One pass for both checks: the most any coordinate is over its range, inf or NaN when
        # one is not finite (a NaN or ±inf in Δq makes q ⊕ Δq non-finite; NaN propagates).
        over, spare = self._over, self._spare
        np.subtract(q_next, self._check_upper, out=over)
        np.subtract(self._check_lower, q_next, out=spare)
        worst = float(_MAX(np.maximum(over, spare, out=over)))
        if not worst <= 0.0:
            if not math.isfinite(worst):
                return self._failed(q, self._non_finite)
            # Last guard against a backend's feasibility tolerance (~1e-9); counted, since the
            # QP's bounds alone should keep q ⊕ Δq in range.
            if worst > CLIP_ROUNDING:
                self.clipped_ticks += 1
            self._clip(q_next)
        self.last_status = "ok"
        self.last_dq = dq
        return q_next

    @property
    def _non_finite(self) -> str:
        """The status of a tick whose Δq (or q ⊕ Δq) is not finite."""
        return f"backend {self.backend} returned a non-finite step"

    def _failure(self, stage: str, exc: Exception) -> str:
        """The status of a tick that failed in ``stage`` (build or solve) with ``exc``."""
        if stage == "build":
            return f"QP build failed: {_described(exc)}"
        mink = sys.modules.get("mink")  # a mink exception means mink is imported
        if mink is not None and isinstance(exc, mink.NoSolutionFound):
            return f"no solution: {exc}"
        return f"backend {self.backend} failed: {_described(exc)}"

    def _failed(self, q: np.ndarray, status: str) -> np.ndarray:
        """A failed tick: counted, its status kept (logged when it turns bad), ``q`` returned."""
        if not self._quiet and self.last_status in ("ok", "not run"):
            import logging  # here: a failed tick is rare, logging's import is not free

            logging.getLogger("treeik").warning(
                "QP tick failed (input returned unchanged): %s", status
            )
        self.last_status = status
        self.last_dq = None
        self.failed_ticks += 1
        return q.copy()

    def _guarded(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        fs: FrameSet,
        dt: float,
        post_gain: float,
        splits: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(q ⊕ Δq, Δq)`` where no collision pair ends too close: a violating step is
        re-solved with a row per violating pair, then split into two half ticks, each its own
        QP (``splits`` more times), then shortened (see
        :class:`~treeik.solvers.collision.StepGuard`). The Δq returned is the whole motion.
        ``self._qp`` is the QP of ``dq`` (built at ``q``)."""
        guard = self._guard
        assert guard is not None
        start = self.configuration.data  # the kinematics at q, from the QP's assembly
        dq = self._with_unsure(dq, start)
        q_next, worst = guard.overshoot(q, dq, start)
        if worst == 0.0:
            return q_next, dq
        whole = splits is None  # the whole tick (not one of its halves)
        if whole:
            from treeik.solvers.collision import GUARD_SPLITS

            splits = GUARD_SPLITS
            self.guarded_ticks += 1
        found, dq = self._resolved(q, dq, dt, start)
        if found is not None:
            if whole:
                self.resolved_ticks += 1
            return found, dq
        if splits == 0:
            self.scaled_ticks += 1
            return guard.shorten(q, dq, start)
        q_mid = q
        for _ in range(2):
            try:
                with np.errstate(all="ignore"):
                    dq_half = self._dq(q_mid, fs, 0.5 * dt, post_gain)
            except (*BUILD_ERRORS, *solve_errors()):  # a sub-step's QP failed: keep the halves'
                break
            if not math.isfinite(float(dq_half.sum())):
                break
            q_mid, _ = self._guarded(q_mid, dq_half, fs, 0.5 * dt, post_gain, splits - 1)
        total = np.zeros(self.model.nv)
        mujoco.mj_differentiatePos(self.model.mj, total, 1.0, q, q_mid)
        if whole:
            return self._within_speed(q, q_mid, total, dt)
        return q_mid, total

    def _resolved(
        self, q: np.ndarray, dq: np.ndarray, dt: float, start: mujoco.MjData
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """``(q ⊕ Δq', Δq')``: the QP of ``dq`` re-solved with a row per violating pair
        (:meth:`StepGuard.rows`, the rows of earlier re-solves kept), up to
        ``GUARD_RESOLVES`` times, first with every DoF kept between 0 and its share of ``dq``,
        then without that box; ``(None, Δq')`` with the last Δq' tried when a pair still
        violates or a re-solve fails (its QP infeasible).

        The box first: a re-solve that only takes motion away. Without it a hand held on the
        chest swung the elbow at its speed limit, one tick each way, the end rows of one tick
        and the start rows of the next choosing opposite sides (tests/test_viewer_collision.py;
        a Booster T1's hop clip: 53 chatter frames, 18 with the box). Where the box leaves no
        step that keeps the pairs (a trunk that must turn the other way to free a pressed
        hand), the re-solve may add motion."""
        box = (np.minimum(dq, 0.0) - 1e-12, np.maximum(dq, 0.0) + 1e-12)
        # (Boxes that do not meet fail the first re-solve's build: :meth:`_solve` raises.)
        found, dq_new = self._resolved_within(q, dq, dt, start, box)
        if found is not None:
            return found, dq_new
        assert self._guard is not None
        self._guard.overshoot(q, dq, start)  # the first step's violating pairs, again
        return self._resolved_within(q, dq, dt, start)

    def _resolved_within(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        dt: float,
        start: mujoco.MjData,
        box: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """:meth:`_resolved`'s re-solves, each with the rows of the earlier ones and, if given,
        the ``box`` ``(lo, hi)``: ``lo ≤ Δq ≤ hi``."""
        from treeik.solvers.collision_guard import GUARD_RESOLVES

        guard = self._guard
        assert guard is not None
        G, h = np.zeros((0, self.model.nv)), np.zeros(0)
        for _ in range(GUARD_RESOLVES):
            G_new, h_new = guard.rows(dq, dt)
            G, h = np.vstack((G, G_new)), np.concatenate((h, h_new))
            try:
                with np.errstate(all="ignore"):
                    dq_new = self._solve(self._qp, (G, h), box)
            except solve_errors():
                return None, dq
            if not math.isfinite(float(dq_new.sum())):
                return None, dq
            dq = self._with_unsure(dq_new, start, (G, h), box)
            q_next, worst = guard.overshoot(q, dq, start)
            if worst == 0.0:
                return q_next, dq
        return None, dq

    def _with_unsure(
        self,
        dq: np.ndarray,
        start: mujoco.MjData,
        rows: tuple[np.ndarray, np.ndarray] | None = None,
        box: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """``dq`` solved again, ``rows`` and ``box`` added (:meth:`_solve`), with the rows of
        pairs the collision limit left out of ``self._qp`` that ``dq`` might break
        (:meth:`StepGuard.unsure_rows`), added to ``self._qp``, until it breaks none: the Δq
        of the QP with every row (the last Δq found if a solve fails). Rows ``dq`` already
        keeps join the QP without a solve: a constraint its minimiser meets changes no convex
        QP's minimiser."""
        assert self._guard is not None
        while (extra := self._guard.unsure_rows(dq, start)) is not None:
            self._qp = self._qp.with_rows(*extra)
            if bool(np.all(extra[0] @ dq <= extra[1])):
                break  # dq keeps them: still the minimiser with them (the others were checked)
            try:
                with np.errstate(all="ignore"):
                    dq_new = self._solve(self._qp, rows, box)
            except solve_errors():
                return dq
            if not math.isfinite(float(dq_new.sum())):
                return dq
            dq = dq_new
        return dq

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
            self.scaled_ticks += 1
            return self._guard.shorten(q, step, self.configuration.data)
        return q_next, step

    def _clip(self, q: np.ndarray) -> np.ndarray:
        """``q`` clipped into the joint range, in place."""
        np.maximum(q, self._lower, out=q)
        return np.minimum(q, self._upper, out=q)

    def _prepare(
        self, targets: Sequence[Target] | Mapping[str, Target], lead: float
    ) -> tuple[list[Target], FrameSet]:
        # The same validated targets as on the last call (the same objects, read-only, so the
        # same numbers) pass the same checks: a control loop that keeps its targets between
        # ticks checks them once. The cached list holds them, so their ids stay theirs.
        key = tuple(map(id, targets)) if type(targets) is list or type(targets) is tuple else ()
        cached = self._checked_targets
        if key and cached is not None and key == cached[0]:
            checked, fs = cached[1], cached[2]
        else:
            # With the user's tasks, an empty target set is allowed: they alone drive the tick.
            checked = check_targets(
                self.model, targets, com=True, allow_empty=bool(self.user_tasks)
            )
            fs = self._assembly.frame_set(checked)
            kept = key and all(c is t for c, t in zip(checked, targets, strict=True))
            self._checked_targets = (key, checked, fs) if kept else None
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
