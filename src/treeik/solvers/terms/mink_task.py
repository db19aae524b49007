"""Any mink task as an objective term, through its public methods."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from treeik.solvers.terms.base import ObjectiveTerm, Tick

if TYPE_CHECKING:
    from mink.tasks import BaseTask


class MinkTask(ObjectiveTerm):
    """A ``mink`` task (``Task`` or ``BaseTask``) in the objective, with mink's numbers.

    A task with a residual (``compute_qp_residual``: weighted Jacobian W, weighted error we,
    μ) adds WᵀW and −weᵀW and asks for its μ; any other gives ``compute_qp_objective``'s
    (H, c). Its target and cost are the caller's to set between ticks.
    """

    def __init__(self, task: BaseTask):
        self.task = task

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        cfg = tick.configuration
        residual = self.task.compute_qp_residual(cfg)
        if residual is None:
            H_task, c_task = self.task.compute_qp_objective(cfg)
            H += H_task
            c += c_task
            return 0.0
        W, we, mu = residual
        H += W.T @ W
        c -= we @ W
        return float(mu)

    def __repr__(self) -> str:
        return f"MinkTask({self.task!r})"
