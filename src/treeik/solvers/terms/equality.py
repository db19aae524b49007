"""A mink task held exactly: equality rows, as ``mink.solve_ik``'s ``constraints``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from treeik.solvers.terms.base import Equality, EqualityTerm, Tick

if TYPE_CHECKING:
    import mink


class MinkConstraint(EqualityTerm):
    """J Δq = −α e of a ``mink.Task`` (``DofFreezingTask``, ``EqualityConstraintTask`` for the
    model's MJCF equality constraints, ...): its Jacobian J and error e at the tick's
    configuration, α its gain."""

    def __init__(self, task: mink.Task):
        self.task = task

    def equalities(self, tick: Tick) -> Equality:
        cfg = tick.configuration
        A = np.atleast_2d(self.task.compute_jacobian(cfg))
        b = -self.task.gain * np.atleast_1d(self.task.compute_error(cfg))
        return Equality(A, b)

    def __repr__(self) -> str:
        return f"MinkConstraint({self.task!r})"
