"""A mink task held exactly: equality rows, as ``mink.solve_ik``'s ``constraints``.

Rows that are linearly dependent cannot all be held by a hard-row QP (daqp: no solution), and
linearised, a closed linkage's rows are also slightly inconsistent: Menagerie's ToddlerBot 2xc
holds its neck's four pitch hinges by 4 ``connect`` equalities, 12 rows; with its 9 joint
couplings, 21 rows of singular values 1.41 ... 1.55e-2 (12 of them), then 6e-8, 2e-8, 1e-8
and six 0 at qpos0. Such rows are replaced by an independent set (:func:`independent_rows`);
full-rank rows are used as they are (the same QP, bit for bit).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from treeik.solvers.terms.base import Equality, EqualityTerm, Tick

if TYPE_CHECKING:
    import mink

#: Singular values of the rows below this fraction of their largest are dropped: a direction
#: that moves the constraint 10⁶ times less than the strongest one is numerical noise of an
#: over-constrained linkage (the 2xc's: 4e-8 of its largest; its weakest real one: 1.1e-2).
RANK_RTOL = 1e-6


def independent_rows(A: np.ndarray, b: np.ndarray, rtol: float = RANK_RTOL) -> Equality:
    """``A Δq = b`` as an independent set of rows with the same least-squares solutions.

    With the SVD ``A = U S Vᵀ`` and the r singular values above ``rtol`` times the largest,
    the rows ``S_r V_rᵀ Δq = U_rᵀ b``: every Δq that holds them minimises ``‖A Δq − b‖``
    within the kept directions, and ``U_⊥ᵀ b``, which no Δq can meet, is what stays of the
    residual. Rows of full rank are returned as they are (the same arrays), and so are rows
    whose only dependent ones are exactly 0 with b = 0 (a planar loop's out-of-plane row,
    which daqp holds as it is: tests/models/closed_chain.xml).
    """
    if not A.size:
        return Equality(A, b)
    # The rank from the rows' Gram matrix (its eigenvalues: the squared singular values, to
    # 1e-16 of the largest, under the 1e-12 compared): a fifth of an SVD's time.
    lam = np.linalg.eigvalsh(A @ A.T)
    r = int(np.count_nonzero(lam > rtol * rtol * lam.max(initial=0.0)))
    zero = ~A.any(axis=1)
    if r == A.shape[0] - int(np.count_nonzero(zero)) and not b[zero].any():
        return Equality(A, b)
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    r = int(np.count_nonzero(s > rtol * s.max(initial=0.0)))
    return Equality(s[:r, None] * Vt[:r], U[:, :r].T @ b)


class MinkConstraint(EqualityTerm):
    """J Δq = −α e of a ``mink.Task`` (``DofFreezingTask``, ``EqualityConstraintTask`` for the
    model's MJCF equality constraints, ...): its Jacobian J and error e at the tick's
    configuration, α its gain; dependent rows reduced by :func:`independent_rows`."""

    def __init__(self, task: mink.Task):
        self.task = task

    def equalities(self, tick: Tick) -> Equality:
        cfg = tick.configuration
        A = np.atleast_2d(self.task.compute_jacobian(cfg))
        b = -self.task.gain * np.atleast_1d(self.task.compute_error(cfg))
        return independent_rows(A, b)

    def __repr__(self) -> str:
        return f"MinkConstraint({self.task!r})"
