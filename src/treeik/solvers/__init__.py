"""IK solvers behind one interface (:class:`~treeik.solvers.base.Solver`).

The names below are re-exported lazily (PEP 562), so that importing
:mod:`treeik.solvers.registry` (the command line's list of solver names) imports no MuJoCo.
"""

from __future__ import annotations

import importlib

_LAZY = {
    **dict.fromkeys(
        (
            "DEFAULT_TOL_POS",
            "DEFAULT_TOL_ROT",
            "FrameError",
            "IKResult",
            "Solver",
            "Target",
            "check_targets",
            "make_target",
            "pose_errors",
        ),
        "treeik.solvers.base",
    ),
    **dict.fromkeys(
        ("check_backend", "installed_backends", "make_solver", "solver_names"),
        "treeik.solvers.registry",
    ),
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'treeik.solvers' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
