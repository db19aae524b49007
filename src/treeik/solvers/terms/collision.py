"""Collision rows: the pairs a :class:`~treeik.solvers.collision.WatchedLimit` watches."""

from __future__ import annotations

from typing import TYPE_CHECKING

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

    def __repr__(self) -> str:
        pairs = len(getattr(self.limit, "geom_id_pairs", ()))
        return f"CollisionRows(pairs={pairs})"
