"""The QP solver's settings as one checked, frozen type.

:class:`QPSettings` holds every setting of :class:`~treeik.solvers.qp.QPSolver` that does not
depend on a call: costs, gains, limits, the tick lengths, the static search, the backend. Its
one validator (run on construction) checks each field and raises one
:class:`QPSettingsError` naming the first bad field; numbers go through
:func:`treeik.tomlio.check_number`. What a model decides (a keyframe or joint name in
``posture``, ``posture_joint_costs``, ``velocity_limits``) is checked by the solver against
its model. The Python API (``QPSolver(model, settings)`` or keyword arguments), scenario TOML
and the CLI all build one.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from treeik.errors import SolverError
from treeik.solvers.base import MAX_ITERATIONS
from treeik.solvers.jit import available as jit_available
from treeik.solvers.jit import unavailable_reason as jit_unavailable_reason
from treeik.solvers.policy import DEFAULT_RESTARTS, DEFAULT_STALL_WINDOW
from treeik.solvers.registry import check_backend
from treeik.tomlio import MAX_COST, MAX_MAGNITUDE, check_number

DEFAULT_HINGE_VELOCITY = math.pi  # [rad]/[s], hinge and ball joints without a setting
DEFAULT_SLIDE_VELOCITY = 1.0  # [m]/[s], slide joints without a setting


class QPSettingsError(SolverError):
    """A QP setting of the wrong type or out of range; the message and :attr:`field` name it."""

    #: The setting at fault (a :class:`QPSettings` field), set by :meth:`QPSettings._checked`.
    field: str | None = None


def check_positive(
    name: str, value: object, *, allow_zero: bool = False, high: float = MAX_MAGNITUDE
) -> float:
    """A setting > 0 (>= 0 with ``allow_zero``) and <= ``high``: costs, damping and rates
    beyond ~1e6 overflow when the QP squares them (every tick failed, the robot unmoved)."""
    return check_number(
        value, f"QP setting {name}", QPSettingsError, low=0.0, high=high, strict=not allow_zero
    )


def check_integer(name: str, value: object, low: int, high: int | None = None) -> int:
    """An integer setting (not a bool) >= ``low`` and <= ``high``."""
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise QPSettingsError(f"QP setting {name} must be an integer >= {low}, got {value!r}")
    if high is not None and value > high:
        raise QPSettingsError(f"QP setting {name} {value:,} is over the limit of {high:,}")
    return value


def _fraction(name: str, value: object) -> float:
    """A gain in (0, 1]."""
    out = check_positive(name, value)
    if out > 1.0:
        raise QPSettingsError(f"QP setting {name} must be in (0, 1], got {value!r}")
    return out


def _flag(name: str, value: object) -> bool:
    if not isinstance(value, bool):
        raise QPSettingsError(f"QP setting {name} must be True or False, got {value!r}")
    return value


@dataclass(frozen=True)
class QPSettings:
    """Every setting of the QP solver (units and meaning: :class:`~treeik.solvers.qp.QPSolver`).

    Built directly, from keyword arguments (``QPSolver(model, dt=0.02)``) or from a scenario's
    ``[solver.settings]``; checked once, on construction. :meth:`replace` gives a copy with
    some fields changed, checked again.
    """

    backend: str = "daqp"
    fast: bool = True
    dt: float = 0.01  # [s]
    static_dt: float = 1.0  # [s]
    posture_cost: float = 1e-3  # [cost]/[rad]
    posture: str | Sequence[float] | None = None  # keyframe name, qpos, or None (home)
    posture_joint_costs: Mapping[str, float] | None = None  # joint → [cost]/[rad]
    damping: float = 1e-12  # [cost]²
    lm_damping: float = 0.0
    gain: float = 1.0
    velocity_limits: float | Mapping[str, float] | None = None  # [rad]/[s] or [m]/[s]
    hinge_velocity: float = DEFAULT_HINGE_VELOCITY  # [rad]/[s]
    slide_velocity: float = DEFAULT_SLIDE_VELOCITY  # [m]/[s]
    free_linear_velocity: float = 1.0  # [m]/[s]
    free_angular_velocity: float = math.pi  # [rad]/[s]
    min_distance_from_limits: float = 1e-6  # [rad] or [m]
    limit_gain: float = 0.95
    max_iter: int = 10_000  # QP ticks of a static solve, restarts included
    restarts: int = DEFAULT_RESTARTS
    polish_below: float = 1e-3  # [m] and [rad]
    stall_window: int = DEFAULT_STALL_WINDOW
    seed: int = 0
    backend_options: Mapping[str, Any] | None = None
    equality_constraints: bool = True
    collision: Any = None  # CollisionSettings, a mapping of its fields, "self" or None
    jit: bool | None = None

    def __post_init__(self) -> None:
        for name, value in self._checked().items():
            object.__setattr__(self, name, value)

    def _field(self, name: str, check: Any) -> Any:
        """``check()``, its error tagged with the field ``name`` it is about."""
        try:
            return check()
        except SolverError as exc:
            error = exc if isinstance(exc, QPSettingsError) else QPSettingsError(str(exc))
            error.field = name
            raise error from None

    def _checked(self) -> dict[str, Any]:
        """Every field checked in order (the first bad one raises, :attr:`QPSettingsError.field`
        naming it), normalised: numbers as floats."""
        checks: dict[str, Callable[[], Any]] = {
            "jit": self._jit,
            "backend": self._backend,
            "fast": lambda: _flag("fast", self.fast),
            "equality_constraints": lambda: _flag(
                "equality_constraints", self.equality_constraints
            ),
        }
        for name in ("dt", "static_dt", "hinge_velocity", "slide_velocity"):
            checks[name] = partial(check_positive, name, getattr(self, name))
        for name in ("posture_cost", "damping", "lm_damping"):
            checks[name] = partial(
                check_positive, name, getattr(self, name), allow_zero=True, high=MAX_COST
            )
        for name in ("gain", "limit_gain"):
            checks[name] = partial(_fraction, name, getattr(self, name))
        for name in ("free_linear_velocity", "free_angular_velocity", "min_distance_from_limits"):
            checks[name] = partial(check_positive, name, getattr(self, name))
        checks["polish_below"] = partial(
            check_positive, "polish_below", self.polish_below, allow_zero=True
        )
        checks["max_iter"] = partial(check_integer, "max_iter", self.max_iter, 1, MAX_ITERATIONS)
        checks["restarts"] = partial(check_integer, "restarts", self.restarts, 0)
        checks["stall_window"] = partial(check_integer, "stall_window", self.stall_window, 2)
        checks["seed"] = partial(check_integer, "seed", self.seed, 0)
        checks["posture"] = self._posture
        checks["posture_joint_costs"] = self._joint_costs
        checks["velocity_limits"] = self._velocity_limits
        checks["backend_options"] = self._backend_options
        checks["collision"] = self._collision
        return {name: self._field(name, check) for name, check in checks.items()}

    def _jit(self) -> bool | None:
        if self.jit is not None and not isinstance(self.jit, bool):
            raise QPSettingsError(f"QP setting jit must be True, False or None, got {self.jit!r}")
        if self.jit and not jit_available():
            raise QPSettingsError(f"QP setting jit=True, but {jit_unavailable_reason()}")
        return self.jit

    def _backend(self) -> str:
        if not isinstance(self.backend, str):
            raise QPSettingsError(f"QP setting backend must be a name, got {self.backend!r}")
        try:
            return check_backend(self.backend)
        except SolverError as exc:
            raise QPSettingsError(f"QP setting backend: {exc}") from None

    def _collision(self) -> Any:
        if self.collision is None:
            return None
        from treeik.solvers.collision import CollisionSettings

        return CollisionSettings.from_value(self.collision)

    def _posture(self) -> str | tuple[float, ...] | None:
        p = self.posture
        if p is None or isinstance(p, str):
            return p
        try:
            values = [float(v) for v in p]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise QPSettingsError(
                f"QP setting posture must be a keyframe name or a qpos vector, got {p!r}"
            ) from None
        return tuple(values)  # its length and values are checked against the model

    def _joint_costs(self) -> dict[str, float] | None:
        costs = self.posture_joint_costs
        if costs is None:
            return None
        if not isinstance(costs, Mapping):
            raise QPSettingsError(
                f"QP setting posture_joint_costs must map joint names to costs, got {costs!r}"
            )
        return {
            name: check_positive(
                f"posture_joint_costs[{name!r}]", v, allow_zero=True, high=MAX_COST
            )
            for name, v in costs.items()
        }

    def _velocity_limits(self) -> float | dict[str, float] | None:
        v = self.velocity_limits
        if v is None:
            return None
        if isinstance(v, Mapping):
            return {name: check_positive(f"velocity_limits[{name!r}]", x) for name, x in v.items()}
        return check_positive("velocity_limits", v)

    def _backend_options(self) -> dict[str, Any] | None:
        options = self.backend_options
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise QPSettingsError(f"QP setting backend_options must be a mapping, got {options!r}")
        for key, value in options.items():  # tolerances, iteration limits
            if isinstance(value, numbers.Number) and not isinstance(value, bool):
                check_number(value, f"QP setting backend_options[{key!r}]", QPSettingsError)
        return dict(options)

    @classmethod
    def names(cls) -> list[str]:
        """The fields' names, in order."""
        return [f.name for f in dataclasses.fields(cls)]

    def replace(self, **changes: Any) -> QPSettings:
        """A copy with ``changes`` (field → value), checked; an unknown name is one error."""
        unknown = [k for k in changes if k not in self.names()]
        if unknown:
            error = QPSettingsError(
                f"QP: unknown setting {unknown[0]!r}; valid settings: {', '.join(self.names())}"
            )
            error.field = unknown[0]
            raise error
        return dataclasses.replace(self, **changes)

    @classmethod
    def build(cls, base: QPSettings | None = None, **changes: Any) -> QPSettings:
        """``base`` (default: the defaults) with ``changes``, checked (as
        :meth:`NewtonSettings.build <treeik.solvers.newton_settings.NewtonSettings.build>`)."""
        return (cls() if base is None else base).replace(**changes)
