"""The settings of the POE Newton solvers as one checked type: :class:`NewtonSettings`.

One frozen dataclass that :class:`~treeik.solvers.newton.PoeSolver` takes (the keyword
arguments of ``PoeSolver(model, method, **settings)`` and of ``make_solver`` build it), one
validator (:meth:`NewtonSettings.check`, run on construction), one
:class:`NewtonSettingsError` per bad field, naming it.

>>> NewtonSettings(method="lm").iterations, NewtonSettings(method="damped").step
(200, 0.01)
>>> NewtonSettings(method="lm", mu0=-1.0)
Traceback (most recent call last):
...
treeik.solvers.newton_settings.NewtonSettingsError: mu0 must be a number > 0 and <= 1e+06, got -1.0
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from treeik.errors import SolverError
from treeik.solvers.policy import MAX_ITERATIONS, RestartPolicy
from treeik.tomlio import MAX_COST, check_number

METHODS = ("newton", "damped", "lm", "broyden")
CONVERGENCE = ("pose", "twist")

DEFAULT_STEP_SIZE = 0.01  # λ of ``damped``: the report's final setting [-]
DEFAULT_RCOND = 1e-10  # singular values below rcond·σ_max are dropped [-]
# Initial LM damping, relative to max diag(JᵀJ) [-]. 0.1 rather than 1e-3: poe-lm from home,
# 24-joint 3-frame tree (6 joints per branch for its pose), 1,000 targets: 999 -> 1,000 solved,
# median 61.5 -> 29.5 iterations (1.1 -> 0.5 ms); the cost is 10-35% more iterations where the
# first steps were already good (bundled humanoid 34 -> 45.5, seed tree 11 -> 12, G1 80.5 -> 100).
DEFAULT_MU0 = 0.1
DEFAULT_ITERATIONS_PER_STEP = 10  # the report's ct = 10 Newton updates per trajectory sample
_DEFAULT_MAX_ITER = {"newton": 100, "lm": 200, "broyden": 200}

#: The keywords that set the restart policy's fields one by one (they override ``policy``).
POLICY_KEYWORDS = ("restarts", "stall_window", "seed")


class NewtonSettingsError(SolverError):
    """A POE solver setting of the wrong type or out of range; :attr:`field` names it."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        #: The setting at fault (a :class:`NewtonSettings` field or a policy keyword).
        self.field = field


def default_max_iter(method: str, step_size: float) -> int:
    """The iteration limit of a static solve of ``method`` at step factor λ = ``step_size``."""
    if method == "damped":
        # e shrinks by (1 − λ) per update: 1e6 reduction needs ≈ 14/λ; margin for larger starts.
        return max(50, math.ceil(25.0 / step_size))
    return _DEFAULT_MAX_ITER[method]


def is_real(x: Any) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def check_max_iter(max_iter: int | None, default: int, name: str = "max_iter") -> int:
    """``max_iter`` as an int in [0, MAX_ITERATIONS]; ``default`` for None."""
    if max_iter is None:
        return default
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 0:
        raise NewtonSettingsError(name, f"{name} must be an int >= 0, got {max_iter!r}")
    if max_iter > MAX_ITERATIONS:
        raise NewtonSettingsError(
            name, f"{name} {max_iter:,} is over the limit of {MAX_ITERATIONS:,}"
        )
    return int(max_iter)


def check_tols(tol_pos: float, tol_rot: float) -> None:
    """A static solve's tolerances [m], [rad]: finite and > 0."""
    for name, val in (("tol_pos", tol_pos), ("tol_rot", tol_rot)):
        if not (is_real(val) and val > 0):
            raise NewtonSettingsError(name, f"{name} must be a finite number > 0, got {val!r}")


@dataclass(frozen=True, kw_only=True)
class NewtonSettings:
    """Settings of a POE Newton solver (see :class:`~treeik.solvers.newton.PoeSolver`).

    Args:
        method: ``newton`` (λ = 1), ``damped`` (λ = ``step_size``), ``lm`` or ``broyden``.
        step_size: λ of ``damped`` [-], in (0, 2]; None: 0.01. Refused for other methods.
        max_iter: default iteration limit of a static solve; None: per method (:attr:`iterations`).
        rcond: relative singular-value cut-off of the least-squares step [-], in (0, 0.5].
        mu0: initial LM damping relative to max diag(JᵀJ) [-], > 0.
        iterations_per_step: updates per ``step`` call [-], 1 to MAX_ITERATIONS.
        convergence: ``pose`` (position [m] and angle [rad] per frame) or ``twist`` (Modern
            Robotics' ‖ω‖, ‖v‖ of the error twist).
        policy: restarts, stall test and seed of a static solve.
        jit: True compiled loop, False plain Python, None auto.
        hold_base: hold free joints at their pose in ``q0``.
    """

    method: str = "newton"
    step_size: float | None = None
    max_iter: int | None = None
    rcond: float = DEFAULT_RCOND
    mu0: float = DEFAULT_MU0
    iterations_per_step: int = DEFAULT_ITERATIONS_PER_STEP
    convergence: str = "pose"
    policy: RestartPolicy = field(default_factory=RestartPolicy)
    jit: bool | None = None
    hold_base: bool = False

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """The one validator: raises :class:`NewtonSettingsError` naming the first bad field."""
        method = self.method
        if method not in METHODS:
            raise NewtonSettingsError(
                "method", f"unknown POE method {method!r}; valid methods: {', '.join(METHODS)}"
            )
        if self.convergence not in CONVERGENCE:
            raise NewtonSettingsError(
                "convergence",
                f"convergence must be one of {', '.join(CONVERGENCE)}, got {self.convergence!r}",
            )
        if self.step_size is not None and method != "damped":
            raise NewtonSettingsError(
                "step_size", f"step_size applies to method 'damped' only (method {method!r})"
            )
        if method == "damped" and not (is_real(self.step) and 0.0 < self.step <= 2.0):
            raise NewtonSettingsError(
                "step_size", f"step_size must be a number in (0, 2], got {self.step_size!r}"
            )
        # rcond is relative to the largest singular value: 1 or more discards every direction;
        # mu0 is a damping [cost]² the LM update grows from, bounded as the QP's damping is.
        for name, high in (("rcond", 0.5), ("mu0", MAX_COST)):
            try:
                check_number(
                    getattr(self, name), name, SolverError, low=0.0, high=high, strict=True
                )
            except SolverError as exc:
                raise NewtonSettingsError(name, str(exc)) from None
        ips = self.iterations_per_step
        if isinstance(ips, bool) or not isinstance(ips, int) or not 1 <= ips <= MAX_ITERATIONS:
            raise NewtonSettingsError(
                "iterations_per_step",
                f"iterations_per_step must be an int from 1 to {MAX_ITERATIONS:,}, got {ips!r}",
            )
        check_max_iter(self.max_iter, 0)
        if not isinstance(self.policy, RestartPolicy):
            raise NewtonSettingsError(
                "policy", f"policy must be a RestartPolicy, got {self.policy!r}"
            )
        if self.jit is not None and not isinstance(self.jit, bool):
            raise NewtonSettingsError("jit", f"jit must be True, False or None, got {self.jit!r}")
        if not isinstance(self.hold_base, bool):
            raise NewtonSettingsError(
                "hold_base", f"hold_base must be True or False, got {self.hold_base!r}"
            )

    @property
    def step(self) -> float:
        """The step factor λ [-]: ``step_size`` (default 0.01) for ``damped``, else 1."""
        if self.method != "damped":
            return 1.0
        return DEFAULT_STEP_SIZE if self.step_size is None else self.step_size

    @property
    def iterations(self) -> int:
        """The iteration limit of a static solve: ``max_iter``, or the method's default."""
        return check_max_iter(self.max_iter, default_max_iter(self.method, float(self.step)))

    @classmethod
    def build(cls, base: NewtonSettings | None = None, **keywords: Any) -> NewtonSettings:
        """``base`` (default: the defaults) with the given fields replaced; ``restarts``,
        ``stall_window`` and ``seed`` replace those of its ``policy``. None leaves a field as
        it is (``step_size=None`` and ``max_iter=None`` included, as the keywords always did).
        """
        if base is not None and not isinstance(base, NewtonSettings):
            raise NewtonSettingsError(
                "settings", f"settings must be a NewtonSettings, got {base!r}"
            )
        base = base or cls()
        names = {f.name for f in dataclasses.fields(cls)}
        for key in keywords:
            if key not in names and key not in POLICY_KEYWORDS:
                valid = ", ".join([*sorted(names), *POLICY_KEYWORDS])
                raise NewtonSettingsError(key, f"unknown POE setting {key!r}; valid: {valid}")
        own = {k: v for k, v in keywords.items() if k in names and v is not None}
        policy = own.get("policy", base.policy)
        if not isinstance(policy, RestartPolicy):
            raise NewtonSettingsError("policy", f"policy must be a RestartPolicy, got {policy!r}")
        for key in POLICY_KEYWORDS:
            value = keywords.get(key)
            if value is not None:
                try:
                    policy = dataclasses.replace(policy, **{key: value})
                except SolverError as exc:
                    raise NewtonSettingsError(key, str(exc)) from None
        own["policy"] = policy
        return dataclasses.replace(base, **own)
