"""Solver names → solver classes, and the installed QP backends.

Names are resolved lazily so that importing treeik does not import every solver.
"""

from __future__ import annotations

import importlib
from typing import Any

from treeik.errors import SolverError
from treeik.model import RobotModel
from treeik.solvers.base import Solver

# name: (module, class, fixed settings)
SOLVERS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "qp": ("treeik.solvers.qp", "QPSolver", {}),
    "poe": ("treeik.solvers.newton", "PoeSolver", {"method": "newton"}),
    "poe-damped": ("treeik.solvers.newton", "PoeSolver", {"method": "damped"}),
    "poe-lm": ("treeik.solvers.newton", "PoeSolver", {"method": "lm"}),
    "poe-broyden": ("treeik.solvers.newton", "PoeSolver", {"method": "broyden"}),
}

# Backends treeik knows how to configure, in order of preference.
KNOWN_BACKENDS = ("daqp", "quadprog", "osqp", "clarabel")


def solver_names() -> list[str]:
    return list(SOLVERS)


def installed_backends() -> list[str]:
    """qpsolvers backends installed here, known ones first."""
    import qpsolvers

    available = list(qpsolvers.available_solvers)
    return [b for b in KNOWN_BACKENDS if b in available] + sorted(
        b for b in available if b not in KNOWN_BACKENDS
    )


def check_backend(backend: str) -> str:
    """Return ``backend`` if qpsolvers has it installed, else raise :class:`SolverError`."""
    backends = installed_backends()
    if backend not in backends:
        raise SolverError(
            f"unknown or uninstalled QP backend {backend!r}; installed backends: "
            f"{', '.join(backends) or '(none)'}"
        )
    return backend


def make_solver(name: str, model: RobotModel, **settings: Any) -> Solver:
    """Create a solver by name (``qp``, ``poe``, ``poe-damped``, ``poe-lm``, ``poe-broyden``)."""
    if name not in SOLVERS:
        raise SolverError(f"unknown solver {name!r}; valid solvers: {', '.join(SOLVERS)}")
    module, cls, fixed = SOLVERS[name]
    klass = getattr(importlib.import_module(module), cls)
    return klass(model, **fixed, **settings)
