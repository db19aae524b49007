"""The one loop that stacks a tick's terms into a QP.

:meth:`Stack.build` zeroes the objective, lets every objective term add to it, adds the summed
Levenberg–Marquardt μ to the diagonal, opens the box and lets every box term narrow it, then
concatenates the inequality rows and, after them, the equality rows, each in the terms' order.
It is the only place rows are concatenated (one term's rows are used as they are, without a
copy). mink's ``build_ik`` does the same with its tasks and limits, which the tests check to
1e-9.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from treeik.errors import SolverError
from treeik.solvers._qp_kernels import INF
from treeik.solvers.terms.base import (
    KINDS,
    BoxTerm,
    Equality,
    EqualityTerm,
    InequalityTerm,
    ObjectiveTerm,
    Rows,
    Term,
    Tick,
)


@dataclass
class QP:
    """One assembled QP: objective (H, c), box lb ≤ Δq ≤ ub, rows lo ≤ G Δq ≤ hi.

    ``equality`` marks the rows with lo = hi (held exactly); they come after the others.
    """

    H: np.ndarray
    c: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    G: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    equality: np.ndarray

    def with_rows(self, G: np.ndarray, h: np.ndarray) -> QP:
        """This QP with the rows ``G Δq ≤ h`` after its inequality rows (before its
        equalities)."""
        n = int(np.count_nonzero(~self.equality))  # the equality rows come last
        return QP(
            self.H,
            self.c,
            self.lb,
            self.ub,
            np.vstack((self.G[:n], G, self.G[n:])),
            np.concatenate((self.lo[:n], np.full(h.shape, -INF), self.lo[n:])),
            np.concatenate((self.hi[:n], h, self.hi[n:])),
            np.concatenate((self.equality[:n], np.zeros(h.shape, dtype=bool), self.equality[n:])),
        )

    def with_box(self, lo: np.ndarray, hi: np.ndarray) -> QP | None:
        """This QP with its box narrowed to ``lo ≤ Δq ≤ hi`` as well, or None when the two
        boxes do not meet (no Δq in both). The bounds are daqp's own: the same as the rows
        ``±Δq ≤ ...`` (:meth:`StockQP.with_box <treeik.solvers.qp_tick.StockQP.with_box>`)
        at the price of a box, not of 2 nv rows more."""
        lb, ub = np.maximum(self.lb, lo), np.minimum(self.ub, hi)
        if not bool(np.all(lb <= ub)):
            return None
        return QP(self.H, self.c, lb, ub, self.G, self.lo, self.hi, self.equality)


class Stack:
    """A tick's terms in order, and the buffers of the QP they fill.

    Args:
        nv: the model's DoF count.
        terms: every term of the QP (:class:`~treeik.solvers.terms.base.Term` subclasses);
            each kind keeps its own order.
    """

    def __init__(self, nv: int, terms: Sequence[Term]):
        self.nv = nv
        self.terms = list(terms)
        for i, term in enumerate(self.terms):
            if not isinstance(term, KINDS):
                raise SolverError(
                    f"QP term {i} ({type(term).__name__}) is of no kind: subclass "
                    "ObjectiveTerm, BoxTerm, InequalityTerm or EqualityTerm"
                )
        self._objectives = [t for t in self.terms if isinstance(t, ObjectiveTerm)]
        self._boxes = [t for t in self.terms if isinstance(t, BoxTerm)]
        self._inequalities = [t for t in self.terms if isinstance(t, InequalityTerm)]
        self._equalities = [t for t in self.terms if isinstance(t, EqualityTerm)]
        # H and c in one buffer, lb and ub in another: one fill each per tick.
        self._objective = np.zeros(nv * nv + nv)
        self._H, self._c = self._objective[: nv * nv].reshape(nv, nv), self._objective[nv * nv :]
        # H's diagonal as a view: adding μ through it is a third of ``H.flat[:: nv + 1] += μ``
        # (a flat iterator, a gather and a scatter each tick: 1.0 µs on a humanoid, 0.4 µs).
        self._diagonal = self._objective[: nv * nv : nv + 1]
        self._box, self._open = np.empty((2, nv)), np.empty((2, nv))
        self._open[0], self._open[1] = -INF, INF
        self._lb, self._ub = self._box[0], self._box[1]
        self._flags: dict[tuple[int, int], np.ndarray] = {}  # equality flags per row counts
        self._none = Rows(np.zeros((0, nv)), np.zeros(0), np.zeros(0))
        self._blocks: list[Rows] = []  # a tick's inequality blocks (one list, cleared per build)
        # The stacked rows' buffers (:meth:`_stacked`): G, and lo and hi in one array.
        self._rows_G, self._rows_bounds = np.empty((0, nv)), np.empty((2, 0))

    def build(self, tick: Tick) -> QP:
        """The QP of ``tick``: every term's share, in the terms' order."""
        H, c, lb, ub = self._H, self._c, self._lb, self._ub
        self._objective.fill(0.0)
        mu = 0.0
        for term in self._objectives:
            mu += term.add_objective(tick, H, c)
        if mu:
            np.add(self._diagonal, mu, out=self._diagonal)
        np.copyto(self._box, self._open)
        for term in self._boxes:
            term.bound(tick, lb, ub)
        rows = self._blocks
        rows.clear()
        for t in self._inequalities:
            r = t.inequalities(tick)
            if r is not None:
                rows.append(r)
        if self._equalities:
            held = [t.equalities(tick) for t in self._equalities]
            G, lo, hi, eq = self._with_equalities(rows, held)
        elif len(rows) <= 1:  # one block as it is (no copy): most ticks without a free joint
            G, lo, hi = rows[0] if rows else self._none
            eq = self._flag(G.shape[0], 0)
        else:
            G, lo, hi = self._stacked(rows)
            eq = self._flag(G.shape[0], 0)
        return QP(H, c, lb, ub, G, lo, hi, eq)

    def _stacked(self, rows: list[Rows]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The blocks' rows one after another, copied into the stack's row buffers (kept
        between ticks and grown as needed, like H and c: a QP's arrays are valid until the next
        build). Half the time of ``np.vstack`` and two ``np.concatenate`` of new arrays (a
        floating base's three speed rows and the collision rows, every tick)."""
        n = 0
        for r in rows:
            n += len(r.hi)
        if n > self._rows_G.shape[0]:
            self._rows_G = np.empty((2 * n, self.nv))
            self._rows_bounds = np.empty((2, 2 * n))
        G, lo, hi = self._rows_G[:n], self._rows_bounds[0, :n], self._rows_bounds[1, :n]
        i = 0
        for r in rows:
            j = i + len(r.hi)
            G[i:j] = r.G
            lo[i:j] = r.lo
            hi[i:j] = r.hi
            i = j
        return G, lo, hi

    def _with_equalities(
        self, rows: list[Rows], held: list[Equality]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(G, lo, hi, equality flags): the inequality rows, then the equality rows."""
        Gs = [r.G for r in rows] + [np.atleast_2d(e.A) for e in held]
        los = [r.lo for r in rows] + [np.atleast_1d(e.b) for e in held]
        his = [r.hi for r in rows] + [np.atleast_1d(e.b) for e in held]
        n_ineq = sum(r.G.shape[0] for r in rows)
        G = np.vstack(Gs)
        return G, np.concatenate(los), np.concatenate(his), self._flag(n_ineq, G.shape[0] - n_ineq)

    def _flag(self, n_ineq: int, n_eq: int) -> np.ndarray:
        """The equality flags of ``n_ineq`` inequality rows then ``n_eq`` equality rows."""
        key = (n_ineq, n_eq)
        flags = self._flags.get(key)
        if flags is None:
            flags = self._flags[key] = np.zeros(n_ineq + n_eq, dtype=bool)
            flags[n_ineq:] = True
        return flags
