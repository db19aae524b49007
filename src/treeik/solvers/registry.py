"""Solver names → solver classes, and the installed QP backends.

Names are resolved lazily so that importing treeik does not import every solver, and this
module imports neither MuJoCo nor a solver: the command line lists the names in its help.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from treeik.errors import ModelError, SolverError, TreeikError, closest_first, shown

if TYPE_CHECKING:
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


# Solvers registered as classes (register_solver with a class), by name.
_CLASSES: dict[str, type[Solver]] = {}


def register_solver(
    name: str,
    solver: str | type[Solver],
    cls: str | None = None,
    fixed: dict[str, Any] | None = None,
) -> None:
    """Add a solver: ``make_solver(name, model, **settings)`` then builds it with ``fixed``
    settings first.

    ``solver`` is a :class:`~treeik.solvers.base.Solver` subclass, or a module path with the
    class name in ``cls`` (imported on first use, as the built-in solvers are).
    """
    if not isinstance(name, str) or not name or name in SOLVERS:
        raise SolverError(f"register_solver: {name!r} is not a new solver name")
    from treeik.solvers.base import Solver

    if isinstance(solver, type):
        if not issubclass(solver, Solver):
            raise SolverError(f"register_solver: {solver.__name__} is not a treeik Solver")
        _CLASSES[name] = solver
        SOLVERS[name] = (solver.__module__, solver.__qualname__, dict(fixed or {}))
    elif isinstance(solver, str) and isinstance(cls, str):
        SOLVERS[name] = (solver, cls, dict(fixed or {}))
    else:
        raise SolverError("register_solver: give a Solver subclass, or a module and a class name")


def solver_class(name: str) -> type[Solver]:
    """The class behind solver ``name``, for what it declares (``supports_com``, ...)."""
    if name not in SOLVERS:
        raise SolverError(f"unknown solver {shown(name)}; valid solvers: {', '.join(SOLVERS)}")
    if name in _CLASSES:
        return _CLASSES[name]
    module, cls, _ = SOLVERS[name]
    try:
        klass = getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:
        raise SolverError(f"solver {name!r}: cannot load {module}.{cls}: {exc}") from None
    from treeik.solvers.base import Solver

    if not (isinstance(klass, type) and issubclass(klass, Solver)):
        raise SolverError(f"solver {name!r}: {module}.{cls} is not a treeik Solver")
    return klass


def installed_backends() -> list[str]:
    """qpsolvers backends installed here, known ones first."""
    import qpsolvers

    available = list(qpsolvers.available_solvers)
    return [b for b in KNOWN_BACKENDS if b in available] + sorted(
        b for b in available if b not in KNOWN_BACKENDS
    )


def check_backend(backend: str) -> str:
    """Return ``backend`` if qpsolvers has it installed, else raise :class:`SolverError`.

    daqp, which the QP solver calls directly, is checked without importing qpsolvers (and
    SciPy with it): a command's start does not pay for them.
    """
    if backend == "daqp" and importlib.util.find_spec("daqp") is not None:
        return backend
    backends = installed_backends()
    if backend not in backends:
        raise SolverError(
            f"unknown or uninstalled QP backend {backend!r}; installed backends: "
            f"{', '.join(backends) or '(none)'}"
        )
    return backend


def solver_settings(name: str) -> list[str]:
    """The keyword settings that :func:`make_solver` accepts for solver ``name``."""
    fixed = SOLVERS[name][2]
    klass = solver_class(name)
    params = list(inspect.signature(klass).parameters.values())[1:]  # after the model
    if any(p.kind is p.VAR_KEYWORD for p in params):  # a settings type's fields as keywords
        fields = [f.name for f in dataclasses.fields(klass.settings_type)]
        params = [p for p in params if p.kind is p.KEYWORD_ONLY]
        return [n for n in fields + [p.name for p in params] if n not in fixed]
    return [p.name for p in params if p.name not in fixed]


#: Keyword settings that are per solver, not fields of its settings type (mink objects, terms,
#: a settings object itself).
PER_SOLVER = ("tasks", "limits", "constraints", "terms", "settings")


def build_settings(name: str, settings: Mapping[str, Any]) -> Any:
    """Solver ``name``'s one checked settings object (``QPSettings``, ``NewtonSettings``) from
    keyword settings, as :func:`make_solver` builds it (the per-solver keywords left out).

    Raises:
        SolverError: the settings type's own error for the first bad setting; its ``field``
            names that setting.
    """
    klass = solver_class(name)
    own = {k: v for k, v in settings.items() if k not in PER_SOLVER}
    return klass.settings_type.build(**SOLVERS[name][2], **own)  # type: ignore[attr-defined]


def has_backends(name: str) -> bool:
    """Whether solver ``name`` has a choice of QP backends (it declares ``has_backends``)."""
    return name in SOLVERS and solver_class(name).has_backends


def make_solver(name: str, model: RobotModel, **settings: Any) -> Solver:
    """Create a solver by name (``qp``, ``poe``, ``poe-damped``, ``poe-lm``, ``poe-broyden``).

    Raises:
        SolverError: an unknown solver or setting (the valid ones listed), or a setting of the
            wrong type or value.
        ModelError: ``model`` is not a :class:`~treeik.model.RobotModel`.
    """
    if not isinstance(name, str) or name not in SOLVERS:
        raise SolverError(f"unknown solver {shown(name)}; valid solvers: {', '.join(SOLVERS)}")
    from treeik.model import RobotModel

    if not isinstance(model, RobotModel):
        raise ModelError(
            f"make_solver: model must be a RobotModel (from load_model), got {type(model).__name__}"
        )
    valid = solver_settings(name)
    unknown = [k for k in settings if k not in valid]
    if unknown:
        raise SolverError(
            f"solver {name!r}: unknown setting {unknown[0]!r}; valid settings: "
            f"{closest_first(unknown[0], valid, limit=len(valid))}"
        )
    fixed = SOLVERS[name][2]
    klass = solver_class(name)
    try:
        return klass(model, **fixed, **settings)
    except TreeikError:
        raise
    except (TypeError, ValueError) as exc:  # a setting of a type the solver's checks missed
        raise SolverError(f"solver {name!r}: invalid settings: {exc}") from None
