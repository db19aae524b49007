"""Solve an assembled :class:`~treeik.solvers.qp_problem.QP` with a qpsolvers backend.

daqp is called directly (box bounds and two-sided rows are native to it, equality rows are its
``sense`` 5) and warm-started: each solve starts from the active set of the previous solve of
the same shape (read from the signs of its multipliers), which is the right one or nearly so
from one control tick or static iteration to the next, so daqp's active-set iterations, most
of a humanoid tick's solve, drop to one or a few. The QP is strictly convex (the damping keeps
H positive definite), so the start changes the work, not the answer; a warm solve that fails is
retried cold. Every other backend gets the same feasible set through ``qpsolvers.Problem``:
bounded DoFs as ±I rows, two-sided rows both ways, equality rows as ``A Δq = b``.
"""

from __future__ import annotations

import contextlib
import sys
from typing import Any

import daqp
import numpy as np

from treeik.solvers import qp_jit
from treeik.solvers.qp_problem import INF, QP
from treeik.thread_stdout import routed

# osqp's defaults (eps 1e-3) put Δq up to 3e-2 rad away from daqp's; these bring it within
# 1e-6 (tests/test_solver_qp.py measures it), and polishing snaps the active set.
BACKEND_OPTIONS: dict[str, dict[str, Any]] = {
    # daqp's default primal tolerance (1e-6) stops it with a bound violated by up to 1e-6, so
    # its answer depended on where its active set started: a cold solve (stock mink) and a
    # warm one (this backend) differed by up to 9.3e-7 rad on gymnasium's humanoid (static
    # ticks of 1 s; the exact minimiser is the warm one). 1e-10 puts every start within
    # 1.5e-10 of the minimiser (tests/test_qp_one_answer.py).
    "daqp": {"primal_tol": 1e-10},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 20000},
    # Interior point: its defaults (1e-8) leave Δq ~6e-6 away from daqp's on active bounds.
    "clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12},
}
# daqp's sense flags: an equality row, and a constraint in the starting active set at its
# upper or at its lower bound.
_DAQP_EQUALITY = 5
_DAQP_ACTIVE_UPPER = 1
_DAQP_ACTIVE_LOWER = 3


class QPBackend:
    """One backend with its options; :meth:`solve` returns Δq or raises NoSolutionFound."""

    def __init__(self, name: str, options: dict[str, Any] | None = None, jit: bool | None = None):
        self.name = name
        self.jit = jit
        self.options = dict(BACKEND_OPTIONS.get(name, {}))
        if options:
            self.options.update(options)
        self._sense: dict[tuple[int, int, bytes], np.ndarray] = {}
        # Per shape: the sense flags of the last solve's active set (daqp's warm start).
        self._warm: dict[tuple[int, int, bytes], np.ndarray] = {}
        # Per shape: the held-bounds problem's buffer and the free DoFs' indices.
        self._held: dict[tuple[int, int, bytes], tuple[np.ndarray, np.ndarray]] = {}
        # Per shape and free DoF count: daqp's arguments of the held-bounds problem, views of
        # that buffer made once (the six cost 1.2 µs a tick, a humanoid's at its bounds).
        self._sub: dict[tuple[tuple[int, int, bytes], int], tuple[np.ndarray, ...]] = {}
        # Per shape: the full problem's upper and lower bounds (:meth:`_bounds`).
        self._full: dict[tuple[int, int, bytes], tuple[np.ndarray, np.ndarray]] = {}
        # Per DoF count: every DoF's index and no bound held (:meth:`_active_flags`).
        self._every: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def forget(self) -> None:
        """Drop the warm starts: the next solve of every shape starts cold. daqp's answer
        depends on its start by up to its tolerance (1.5e-10), which a static solve's
        restarts can amplify into another answer: a solve then depends on what ran before."""
        self._warm.clear()

    def solve(self, qp: QP) -> np.ndarray:
        if self.name == "daqp":
            return self._daqp(qp)
        return self._qpsolvers(qp)

    def _daqp(self, qp: QP) -> np.ndarray:
        nv, m = qp.lb.size, qp.G.shape[0]
        key = (nv, m, qp.equality.tobytes()) if qp.equality.size else (nv, m, b"")
        sense = self._sense.get(key)
        if sense is None:
            sense = np.zeros(nv + m, dtype=np.intc)
            sense[nv:][qp.equality] = _DAQP_EQUALITY
            self._sense[key] = sense
        warm = self._warm.get(key)
        try:
            return self._daqp_from(qp, key, sense, warm)
        except Exception:
            # A start that raised must not start the next solve of this shape too: kept, it
            # made every later tick fail the same way (a static solve: 200 restarts, each
            # failed at its first tick). The next solve starts cold.
            self._warm.pop(key, None)
            raise

    def _daqp_from(
        self, qp: QP, key: tuple[int, int, bytes], sense: np.ndarray, warm: np.ndarray | None
    ) -> np.ndarray:
        """Δq by daqp, warm-started from ``warm`` (None: cold)."""
        nv, m = qp.lb.size, qp.G.shape[0]
        # A start that holds no bound leaves no smaller problem (:meth:`_reduced` would say so
        # after a kernel call): most collision-on ticks, whose active set is rows (a Booster
        # T1's hop clip: 3,363 of 4,566 solves).
        if warm is not None and warm[:nv].any():
            x = self._reduced(qp, warm, sense, key)
            if x is not None:
                return x
        if m:
            bu, bl = self._bounds(key, nv + m)
            np.concatenate((qp.ub, qp.hi), out=bu)
            np.concatenate((qp.lb, qp.lo), out=bl)
        else:
            bu, bl = qp.ub, qp.lb
        if warm is not None:
            x, _, exitflag, info = daqp.solve(qp.H, qp.c, qp.G, bu, bl, warm, **self.options)
            if exitflag <= 0:  # a start that misleads it: solve from scratch
                warm = None
        if warm is None:
            x, _, exitflag, info = daqp.solve(qp.H, qp.c, qp.G, bu, bl, sense, **self.options)
        if exitflag <= 0:
            self._warm.pop(key, None)
            raise _no_solution(f"daqp (exit flag {exitflag})")
        x = np.asarray(x)
        self._warm[key] = self._active_flags(qp, x, info["lam"], sense)
        return x

    def _bounds(self, key: tuple[int, int, bytes], size: int) -> tuple[np.ndarray, np.ndarray]:
        """daqp's upper and lower bounds of a QP of this shape (its box, then its rows):
        buffers kept per shape, filled by each solve (two new arrays a solve before)."""
        buffers = self._full.get(key)
        if buffers is None:
            buffers = self._full[key] = (np.empty(size), np.empty(size))
        return buffers

    def _active_flags(
        self, qp: QP, x: np.ndarray, lam: np.ndarray, sense: np.ndarray
    ) -> np.ndarray:
        """daqp's sense flags with the constraints active at ``lam`` marked (equalities kept):
        :func:`~treeik.solvers._qp_kernels.held_bounds_optimal` with no bound held and every
        DoF free, which writes them in one pass (eight NumPy operations before, ~4 µs)."""
        nv = qp.lb.size
        free = self._every.get(nv)
        if free is None:
            free = self._every[nv] = (np.arange(nv, dtype=np.int64), np.zeros(nv, dtype=np.intc))
        flags = np.empty_like(sense)
        _, optimal = qp_jit.box_holders(self.jit)
        # (x its own free part: the helper's copy of x_free into x changes nothing)
        optimal(qp.H, qp.c, qp.G, x, lam, free[0], sense, free[1], flags, x)
        return flags

    def _reduced(
        self, qp: QP, warm: np.ndarray, sense: np.ndarray, key: tuple[int, int, bytes]
    ) -> np.ndarray | None:
        """Δq with the last solve's active bounds held: the QP over the other DoFs, then the
        KKT test of the held ones; None when a held bound's multiplier has the wrong sign.

        With the DoFs B at their bounds x_B, the rest solve min ½ x_Fᵀ H_FF x_F + (c_F +
        H_FB x_B)ᵀ x_F within their own bounds and the rows shifted by G_B x_B. The result is
        the full QP's optimum exactly when every held bound pushes the right way: r = (H x + c
        + Gᵀ μ)_B ≤ 0 at an upper bound, ≥ 0 at a lower one (μ: the rows' multipliers). On a
        humanoid moving fast most DoFs sit at their velocity bounds, and daqp would otherwise
        rebuild its factorisation with every one of them (most of a tick's solve).
        """
        nv, m = qp.lb.size, qp.G.shape[0]
        hold, optimal = qp_jit.box_holders(self.jit)
        box = warm[:nv]
        buffers = self._held.get(key)
        if buffers is None:
            size = nv * nv + nv + m * nv + 2 * (nv + m)
            buffers = self._held[key] = (np.empty(size), np.empty(nv, dtype=np.int64))
        out, free_all = buffers
        x = np.empty(nv)  # Δq itself: a new array, the caller keeps it
        n = hold(qp.H, qp.c, qp.G, qp.lb, qp.ub, qp.lo, qp.hi, box, out, x, free_all)
        if n == nv:  # nothing held
            return None
        sub = self._sub.get((key, n))
        if sub is None:
            sub = self._sub[(key, n)] = _reduced_views(out, n, m, sense[nv:])
        x_free, _, exitflag, info = daqp.solve(*sub, **self.options)
        if exitflag <= 0:
            return None
        flags = np.empty_like(sense)
        if not optimal(qp.H, qp.c, qp.G, x, info["lam"], free_all[:n], sense, box, flags, x_free):
            return None
        self._warm[key] = flags
        return x

    def _qpsolvers(self, qp: QP) -> np.ndarray:
        import qpsolvers  # imported here: daqp alone needs neither it nor SciPy
        import scipy.sparse

        nv = qp.lb.size
        bounded_hi, bounded_lo = qp.ub < INF, qp.lb > -INF
        ineq = ~qp.equality
        G_in, lo_in, hi_in = qp.G[ineq], qp.lo[ineq], qp.hi[ineq]
        has_hi, has_lo = hi_in < INF, lo_in > -INF
        eye = np.eye(nv)
        G = np.vstack((eye[bounded_hi], -eye[bounded_lo], G_in[has_hi], -G_in[has_lo]))
        h = np.concatenate((qp.ub[bounded_hi], -qp.lb[bounded_lo], hi_in[has_hi], -lo_in[has_lo]))
        A = qp.G[qp.equality] if qp.equality.any() else None
        b = qp.hi[qp.equality] if A is not None else None
        H = qp.H
        if self.name not in qpsolvers.dense_solvers:
            H = scipy.sparse.csc_matrix(H)
            G = scipy.sparse.csc_matrix(G)
            A = scipy.sparse.csc_matrix(A) if A is not None else None
        problem = qpsolvers.Problem(H, qp.c, G if h.size else None, h if h.size else None, A, b)
        with _stdout_to_stderr() if self.name == "osqp" else _NO_REDIRECT:
            result = qpsolvers.solve_problem(problem, solver=self.name, **self.options)
        if not result.found or result.x is None:
            raise _no_solution(self.name)
        return np.asarray(result.x)


_NO_REDIRECT = contextlib.nullcontext()
#: What osqp 1.x prints at every polished solve without an active set, verbose off or not
#: (osqp/osqp#785: ``c_print`` in ``polish()``, not gated by any setting).
OSQP_POLISH_NOTICE = "Polishing not needed - no active set detected at optimal point\n"


def _osqp_text(text: str) -> None:
    """A solving thread's stdout text: to stderr, osqp's polish notice dropped."""
    if text != OSQP_POLISH_NOTICE:
        sys.stderr.write(text)


def _stdout_to_stderr() -> contextlib.AbstractContextManager[None]:
    """osqp's own output kept off stdout while this thread solves, without touching file
    descriptors. osqp's extension prints through Python's ``sys.stdout``
    (``PySys_WriteStdout``, checked in osqp 1.1.3), so ``--json``'s one object on stdout
    broke; sending descriptor 1 to 2 (``os.dup2``, as before) also sent every other
    thread's stdout (a viewer's log, a progress bar) to stderr meanwhile, and still printed
    the notice there. None of osqp's settings silences it (``verbose`` is off already)."""
    return routed(_osqp_text)


def _reduced_views(
    out: np.ndarray, n: int, m: int, row_sense: np.ndarray
) -> tuple[np.ndarray, ...]:
    """daqp's ``(H, f, A, bupper, blower, sense)`` of the held-bounds problem over ``n`` free
    DoFs and ``m`` rows: views of ``out`` as :func:`~treeik.solvers._qp_kernels.hold_bounds`
    lays it out, and the rows' sense flags after the free DoFs' (reused: daqp leaves its
    ``sense`` as it was, as the cold start's cached flags rely on; measured on 200 random QPs,
    failed solves among them)."""
    o_g = n * n + n
    o_bu = o_g + m * n
    sense = np.zeros(n + m, dtype=np.intc)
    sense[n:] = row_sense
    return (
        out[: n * n].reshape(n, n),
        out[n * n : o_g],
        out[o_g:o_bu].reshape(m, n),
        out[o_bu : o_bu + n + m],
        out[o_bu + n + m : o_bu + 2 * (n + m)],
        sense,
    )


def _no_solution(message: str) -> Exception:
    """mink's ``NoSolutionFound`` (what ``mink.solve_ik`` raises), imported on a failure only."""
    import mink

    return mink.NoSolutionFound(message)
