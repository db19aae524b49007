"""IK solvers behind one interface (:class:`~treeik.solvers.base.Solver`)."""

from treeik.solvers.base import (
    DEFAULT_TOL_POS,
    DEFAULT_TOL_ROT,
    FrameError,
    IKResult,
    Solver,
    Target,
    check_targets,
    make_target,
    pose_errors,
)

__all__ = [
    "DEFAULT_TOL_POS",
    "DEFAULT_TOL_ROT",
    "FrameError",
    "IKResult",
    "Solver",
    "Target",
    "check_targets",
    "make_target",
    "pose_errors",
]

from treeik.solvers.registry import (
    check_backend,
    installed_backends,
    make_solver,
    solver_names,
)

__all__ += ["check_backend", "installed_backends", "make_solver", "solver_names"]
