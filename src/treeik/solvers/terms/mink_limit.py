"""Any mink limit as an inequality term, through its public ``compute_qp_inequalities``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from treeik.solvers._qp_kernels import INF
from treeik.solvers.terms.base import InequalityTerm, Rows, Tick

if TYPE_CHECKING:
    import mink


class MinkLimit(InequalityTerm):
    """A ``mink.Limit``'s rows G Δq ≤ h at the tick's configuration and dt.

    Rows without a bound (h = inf: a collision pair beyond its detection distance) add
    nothing and are left out.

    Args:
        limit: the mink limit.
        within: keep only the rows whose non-zero entries all lie in these DoFs (None: every
            row): e.g. a ``ConfigurationLimit``'s ball-joint rows, where the joint boxes hold
            its hinge and slide rows already.
    """

    def __init__(self, limit: mink.Limit, within: np.ndarray | None = None):
        self.limit = limit
        self.within = None if within is None else np.asarray(within, dtype=np.int64)
        self._outside: np.ndarray | None = None  # the other DoFs (built at the first rows)

    def inequalities(self, tick: Tick) -> Rows | None:
        ineq = self.limit.compute_qp_inequalities(tick.configuration, tick.dt)
        if ineq.inactive:
            return None
        G, h = np.atleast_2d(ineq.G), np.atleast_1d(ineq.h)
        keep = h < INF
        if self.within is not None:
            if self._outside is None:
                self._outside = np.ones(G.shape[1], dtype=bool)
                self._outside[self.within] = False
            keep &= ~np.any(G[:, self._outside] != 0.0, axis=1)
        if not keep.all():
            G, h = G[keep], h[keep]
        return Rows(G, np.full(h.shape, -INF), h)

    def __repr__(self) -> str:
        return f"MinkLimit({type(self.limit).__name__})"
