"""mink tasks and limits from data: a class name and its arguments (TOML tables, dicts).

One table makes one mink object. ``kind`` names a class of ``mink`` (``RelativeFrameTask``,
``DampingTask``, ``CollisionAvoidanceLimit``, ...), one added by :func:`register_task` /
:func:`register_limit`, or any importable ``mink.Task`` / ``mink.Limit`` subclass as
``"package.module:Class"`` (imported when a table names it); the other keys are its
constructor's arguments, with four conveniences:

* ``model`` is filled in (the robot's ``MjModel``);
* ``frame = "E1"`` stands for ``frame_name`` and ``frame_type`` (a treeik frame spec: a site,
  body or geom name, or ``kind:NAME``), ``root = "E3"`` for ``root_name`` and ``root_type``;
* ``target = [...]`` is passed to ``set_target`` after construction (7 numbers
  ``x, y, z, qw, qx, qy, qz`` or 3 numbers ``x, y, z`` for frame tasks' SE(3) targets; a
  keyframe name or qpos for ``PostureTask``; numbers otherwise); ``target = "start"`` aims the
  task at the start configuration (``set_target_from_configuration``); ``dt`` goes to
  ``set_dt``;
* ``hold = true`` on a task makes it a constraint (held exactly, as ``mink.solve_ik``'s
  ``constraints``) instead of an objective.

Every number is checked before mink sees it (mink takes NaN costs, damping, velocities and
distances as they are): finite, within :data:`~treeik.tomlio.MAX_MAGNITUDE`, and for the
arguments in :data:`BOUNDS` within their range (costs and damping at most
:data:`~treeik.tomlio.MAX_COST`, ``dt`` at least 1 µs so that ``1/dt²`` stays finite).

Example (a tasks file for ``treeik solve --tasks FILE`` or a scenario's ``[[tasks]]``)::

    [[tasks]]
    kind = "RelativeFrameTask"
    frame = "E2"
    root = "E3"
    position_cost = 1.0          # [cost]/[m]
    orientation_cost = 0.0       # [cost]/[rad]
    target = [0.0, 6.0, 0.0]     # E2 6 m from E3 along E3's y axis

    [[limits]]
    kind = "VelocityLimit"
    velocities = { J1 = 0.5 }    # [rad]/[s]
"""

from __future__ import annotations

import importlib
import inspect
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mink
import numpy as np
from mink.tasks import BaseTask

from treeik.errors import SolverError, TreeikError, closest_first
from treeik.model import RobotModel
from treeik.solvers.base import make_target
from treeik.tomlio import MAX_COST, MAX_MAGNITUDE, check_number, read_toml

_FRAME_KEYS = {"frame": ("frame_name", "frame_type"), "root": ("root_name", "root_type")}
_EXTRA_KEYS = ("kind", "frame", "root", "target", "dt", "hold")

#: (low, high, low excluded) of the numeric arguments of mink's tasks and limits, by name; a
#: list or table (per-axis costs, ``velocities``) is checked entry by entry.
BOUNDS: dict[str, tuple[float, float, bool]] = {
    "cost": (0.0, MAX_COST, False),  # [cost] per unit of the task's error
    "position_cost": (0.0, MAX_COST, False),  # [cost]/[m]
    "orientation_cost": (0.0, MAX_COST, False),  # [cost]/[rad]
    "lm_damping": (0.0, MAX_COST, False),
    "gain": (0.0, 1.0, False),  # mink refuses 0 where it must
    "dt": (1e-6, 1e3, False),  # [s]
    "velocities": (0.0, MAX_MAGNITUDE, True),  # [rad]/[s] or [m]/[s]
    "max_linear_velocity": (0.0, MAX_MAGNITUDE, True),  # [m]/[s]
    "max_angular_velocity": (0.0, MAX_MAGNITUDE, True),  # [rad]/[s]
    "minimum_distance_from_collisions": (0.0, MAX_MAGNITUDE, False),  # [m]
    "collision_detection_distance": (0.0, MAX_MAGNITUDE, True),  # [m]
    "min_distance_from_limits": (0.0, MAX_MAGNITUDE, False),  # [rad] or [m]
}


def _classes(base: type) -> dict[str, type]:
    return {
        name: obj
        for name in dir(mink)
        if isinstance(obj := getattr(mink, name), type)
        and issubclass(obj, base)
        and not inspect.isabstract(obj)
    }


#: The task and limit classes ``kind`` names: mink's, then those added by :func:`register_task`
#: and :func:`register_limit`.
TASK_KINDS: dict[str, type] = _classes(BaseTask)
LIMIT_KINDS: dict[str, type] = _classes(mink.Limit)


def _what(limit: bool) -> tuple[type, str]:
    return (mink.Limit, "mink.Limit") if limit else (BaseTask, "mink.Task")


def _check_class(cls: object, limit: bool, where: str) -> type:
    """``cls`` if it is a concrete subclass of mink's task (or limit) base, else SolverError."""
    base, name = _what(limit)
    if not (isinstance(cls, type) and issubclass(cls, base)):
        got = cls.__name__ if isinstance(cls, type) else type(cls).__name__
        raise SolverError(f"{where}: {got} is not a {name} subclass")
    if inspect.isabstract(cls):
        raise SolverError(f"{where}: {cls.__name__} is abstract (a method is not written)")
    return cls


def _register(kinds: dict[str, type], name: str, cls: type, limit: bool) -> None:
    fn = "register_limit" if limit else "register_task"
    if not (isinstance(name, str) and name.isidentifier()):
        raise SolverError(f"{fn}: the name must be an identifier, got {name!r}")
    if name in kinds and kinds[name] is not cls:
        raise SolverError(f"{fn}: {name!r} names {kinds[name].__name__} already")
    kinds[name] = _check_class(cls, limit, f"{fn}({name!r})")


def register_task(name: str, cls: type) -> None:
    """Let tables name a task class of one's own: ``kind = "NAME"`` (in this process).

    Raises:
        SolverError: ``cls`` is not a concrete ``mink.Task`` subclass, or ``name`` is taken.
    """
    _register(TASK_KINDS, name, cls, limit=False)


def register_limit(name: str, cls: type) -> None:
    """Let tables name a limit class of one's own: ``kind = "NAME"`` (in this process).

    Raises:
        SolverError: ``cls`` is not a concrete ``mink.Limit`` subclass, or ``name`` is taken.
    """
    _register(LIMIT_KINDS, name, cls, limit=True)


def _import_kind(kind: str, limit: bool, where: str) -> type:
    """The class ``"package.module:Class"`` names, imported now (the file asked for it)."""
    module, _, qualname = kind.partition(":")
    if not module or not qualname:
        raise SolverError(f"{where}.kind: {kind!r}: give 'package.module:Class'")
    try:
        obj: Any = importlib.import_module(module)
    except Exception as exc:  # the user's module: any failure to import it is one line
        reason = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        raise SolverError(f"{where}.kind: cannot import {module!r} ({reason})") from None
    for part in qualname.split("."):
        if not hasattr(obj, part):
            raise SolverError(f"{where}.kind: module {module!r} has no {qualname!r}")
        obj = getattr(obj, part)
    return _check_class(obj, limit, f"{where}.kind: {kind!r}")


@dataclass
class TaskSet:
    """mink objects for :class:`~treeik.solvers.qp.QPSolver`'s ``tasks``, ``limits`` and
    ``constraints`` keywords."""

    tasks: list[BaseTask] = field(default_factory=list)
    limits: list[mink.Limit] = field(default_factory=list)
    constraints: list[mink.Task] = field(default_factory=list)

    def settings(self) -> dict[str, list[Any]]:
        """The solver keywords (only the non-empty ones)."""
        out = {"tasks": self.tasks, "limits": self.limits, "constraints": self.constraints}
        return {k: v for k, v in out.items() if v}


def _se3(where: str, value: Sequence[float]) -> mink.SE3:
    """3 numbers (x, y, z) or 7 (x, y, z, qw, qx, qy, qz) as an SE(3) pose, checked by
    :func:`~treeik.solvers.base.make_target` (the one check of target numbers)."""
    v = list(value) if isinstance(value, list | tuple) else None
    if v is None or len(v) not in (3, 7):
        raise SolverError(
            f"{where}.target: give 3 (x, y, z) or 7 (x, y, z, qw, qx, qy, qz) numbers"
        )
    try:
        t = make_target("target", v[:3], v[3:] if len(v) == 7 else None)
    except TreeikError as exc:
        raise SolverError(f"{where}.target: {exc}") from None
    return mink.SE3.from_matrix(np.array(t.T_world_target))


def _target(model: RobotModel, obj: Any, where: str, value: Any) -> Any:
    if isinstance(obj, mink.FrameTask | mink.RelativeFrameTask):
        return _se3(where, value)
    if isinstance(obj, mink.PostureTask):
        return model.keyframe(value) if isinstance(value, str) else model.check_q(value, where)
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise SolverError(f"{where}.target must be finite numbers, got {value!r}")
    return arr


def _check_numbers(spec: Mapping[str, Any], where: str) -> None:
    """Every number of a table finite and in range (:data:`BOUNDS`), ``hold`` a boolean."""
    for key, value in spec.items():
        if key == "hold":
            if not isinstance(value, bool):
                raise SolverError(f"{where}.hold must be true or false, got {value!r}")
            continue
        low, high, strict = BOUNDS.get(key, (-MAX_MAGNITUDE, MAX_MAGNITUDE, False))
        stack: list[tuple[str, Any]] = [(f"{where}.{key}", value)]
        while stack:
            name, x = stack.pop()
            if isinstance(x, Mapping):
                stack.extend((f"{name}[{k!r}]", v) for k, v in x.items())
            elif isinstance(x, list | tuple | np.ndarray):
                stack.extend((f"{name}[{i}]", v) for i, v in enumerate(x))
            elif key in BOUNDS or (not isinstance(x, str | bool) and x is not None):
                check_number(x, name + ":", SolverError, low=low, high=high, strict=strict)


def build(
    model: RobotModel,
    spec: Mapping[str, Any],
    where: str,
    limit: bool,
    q_start: np.ndarray | None = None,
) -> Any:
    """One mink task (``limit=False``) or limit from a table; errors name ``where``.

    ``q_start`` is the configuration ``target = "start"`` refers to (default: home).
    """
    kinds = LIMIT_KINDS if limit else TASK_KINDS
    if not isinstance(spec, Mapping):
        raise SolverError(f"{where}: expected a table, got {spec!r}")
    kind = spec.get("kind")
    if isinstance(kind, str) and ":" in kind:
        cls = _import_kind(kind, limit, where)
    elif kind in kinds:
        cls = kinds[kind]
    else:
        raise SolverError(
            f"{where}.kind: unknown mink {'limit' if limit else 'task'} {kind!r}; valid: "
            f"{closest_first(str(kind), sorted(kinds), limit=20)}, or 'package.module:Class'"
        )
    params = inspect.signature(cls.__init__).parameters
    # A class of one's own may take **kwargs: then any key but treeik's own is an argument.
    takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
    kwargs: dict[str, Any] = {}
    for key, value in spec.items():
        if key in _FRAME_KEYS and _FRAME_KEYS[key][0] in params:
            try:
                fr = model.frame(value)
            except TreeikError as exc:
                raise SolverError(f"{where}.{key}: {exc}") from None
            kwargs[_FRAME_KEYS[key][0]], kwargs[_FRAME_KEYS[key][1]] = fr.name, fr.kind
        elif (key in params or (takes_any and key not in _EXTRA_KEYS)) and key not in (
            "self",
            "model",
        ):
            kwargs[key] = value
        elif key not in _EXTRA_KEYS or key in _FRAME_KEYS:
            valid = [p for p in params if p not in ("self", "model")] + list(_EXTRA_KEYS[1:])
            raise SolverError(f"{where}: {kind} has no argument {key!r}; valid: {', '.join(valid)}")
    _check_numbers(spec, where)
    if "model" in params:
        kwargs["model"] = model.mj
    try:
        obj = cls(**kwargs)
        if spec.get("target") == "start" and not isinstance(obj, mink.PostureTask):
            if not hasattr(obj, "set_target_from_configuration"):
                raise SolverError(f"{where}.target: {kind} has no target to take from the start")
            q = model.home_q() if q_start is None else q_start
            obj.set_target_from_configuration(mink.Configuration(model.mj, q))
        elif "target" in spec:
            obj.set_target(_target(model, obj, where, spec["target"]))
        if "dt" in spec:
            obj.set_dt(spec["dt"])
    except TreeikError as exc:
        raise SolverError(f"{where}: {exc}") from None
    except (
        TypeError,
        ValueError,
        KeyError,
        IndexError,
        AttributeError,
        AssertionError,
        mink.MinkError,
    ) as exc:
        raise SolverError(f"{where}: {kind}: {type(exc).__name__}: {exc}") from None
    return obj


def build_task_set(
    model: RobotModel,
    tasks: Sequence[Mapping[str, Any]] = (),
    limits: Sequence[Mapping[str, Any]] = (),
    where: str = "",
    q_start: np.ndarray | None = None,
) -> TaskSet:
    """mink objects from ``[[tasks]]`` and ``[[limits]]`` tables (``hold = true``: constraint).

    ``q_start``: the configuration that ``target = "start"`` refers to (default: home).
    """
    out = TaskSet()
    prefix = f"{where}: " if where else ""
    for name, specs in (("tasks", tasks), ("limits", limits)):
        if not isinstance(specs, Sequence) or isinstance(specs, str):
            raise SolverError(f"{prefix}{name} must be an array of tables ([[{name}]])")
        for i, spec in enumerate(specs):
            if name == "limits" and isinstance(spec, Mapping) and "hold" in spec:
                raise SolverError(f"{prefix}limits[{i}].hold: a limit is always held (hold is "
                                  "for tasks)")  # fmt: skip
            obj = build(model, spec, f"{prefix}{name}[{i}]", name == "limits", q_start)
            if name == "limits":
                out.limits.append(obj)
            elif isinstance(spec, Mapping) and spec.get("hold", False) is True:
                out.constraints.append(obj)
            else:
                out.tasks.append(obj)
    return out


def load_task_file(model: RobotModel, path: str | os.PathLike[str]) -> TaskSet:
    """A TOML file of ``[[tasks]]`` and ``[[limits]]`` tables (see the module docstring)."""
    p = Path(path)
    data = read_toml(p, SolverError)
    unknown = sorted(set(data) - {"tasks", "limits"})
    if unknown:
        raise SolverError(f"{p}: unknown key {unknown[0]!r}; valid: tasks, limits")
    return build_task_set(model, data.get("tasks", []), data.get("limits", []), where=str(p))
