"""Collision rows: the pairs a :class:`~treeik.solvers.collision.WatchedLimit` watches."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from treeik.solvers._qp_kernels import INF
from treeik.solvers.terms.base import Rows, Tick
from treeik.solvers.terms.mink_limit import MinkLimit

if TYPE_CHECKING:
    from treeik.solvers.collision import WatchedLimit


class CollisionRows(MinkLimit):
    """One row per watched pair within its detection distance (mink's
    ``CollisionAvoidanceLimit`` rows, measured by treeik's ``WatchedLimit``: pair selection,
    its broad phase, each pair's own minimum, the per-configuration cache); pairs beyond it
    give no row. The step guard
    (:class:`~treeik.solvers.collision.StepGuard`) reads the same limit."""

    def __init__(self, limit: WatchedLimit):
        super().__init__(limit)
        self._lo = np.full(0, -INF)  # the rows' lower bounds (all -INF), grown as needed

    def inequalities(self, tick: Tick) -> Rows | None:
        # The limit's rows as they are (:meth:`WatchedLimit.qp_rows`): each has a finite bound,
        # so MinkLimit's filter of unbounded rows and its copies have nothing to do.
        rows = self.limit.qp_rows(tick.configuration.data, tick.dt)
        if rows is None:
            return None
        G, h = rows
        if h.size > self._lo.size:
            self._lo = np.full(2 * h.size, -INF)
        return Rows(G, self._lo[: h.size], h)

    def __repr__(self) -> str:
        pairs = len(getattr(self.limit, "geom_id_pairs", ()))
        return f"CollisionRows(pairs={pairs})"
