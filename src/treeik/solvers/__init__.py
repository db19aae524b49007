"""IK solvers behind one interface (:class:`~treeik.solvers.base.Solver`).

The names below are re-exported lazily (PEP 562), so that importing
:mod:`treeik.solvers.registry` (the command line's list of solver names) imports no MuJoCo.
"""

from __future__ import annotations

from treeik.lazy import lazy_exports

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


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
