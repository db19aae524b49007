"""Scenario files: a TOML description of frames moving along trajectories, loaded into
frozen dataclasses.

The schema is documented in ``docs/scenarios.md``. In short::

    model = "planar_2r"          # bundled model name, or MJCF path relative to this file
    start = "home"               # keyframe name, or a list of nq joint values [rad | m]
    duration = 20.0              # [s]
    rate = 10.0                  # samples / control ticks per second [Hz]

    [solver]
    name = "poe"                 # qp | poe | poe-damped | poe-lm | poe-broyden
    mode = "auto"                # auto | newton | differential

    [tolerance]
    max_position = 1e-6          # [m]

    [frames.tool]
    position_only = true
    trajectory = { type = "circle", center = [2.5, 2.5, 0], radius = 0.7071, period = 20 }

``[frames.com]`` is the robot's centre of mass (the reserved frame name ``com``, see
:mod:`treeik.solvers.qp`): a position-only frame that only the ``qp`` solver tracks. A scenario
with it defaults to ``initial_solver = "same"``.

``[[obstacles]]`` (box, sphere or capsule with a pose) are added to the model at load through
``mujoco.MjSpec``; a ``collision`` solver setting avoids them (they join its ``environment``),
and the runner measures the distance of its pairs whether the setting is on or off.

Every error is a :class:`~treeik.errors.ScenarioError` whose message is one line,
``FILE: key.path: reason``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik import trajectories as tr
from treeik.errors import ScenarioError, TreeikError, closest_first, shown
from treeik.model import (
    COM_FRAME,
    RobotModel,
    com_body,
    com_position,
    is_com,
    load_model,
    wxyz_to_rotation,
)
from treeik.resources import scenario_path
from treeik.rotations import matrix_to_quat
from treeik.solvers.base import MAX_ITERATIONS
from treeik.solvers.collision import CollisionSettings, select_pairs
from treeik.solvers.registry import SOLVERS, solver_class, solver_names, solver_settings
from treeik.solvers.task_specs import build_task_set
from treeik.tomlio import MAX_COST, MAX_MAGNITUDE, read_toml

MODES = ("auto", "newton", "differential")
INITIAL = ("solve", "none")
TOLERANCE_KEYS = (
    "max_position",  # [m]
    "rms_position",  # [m]
    "max_rotation",  # [rad]
    "rms_rotation",  # [rad]
    "min_limit_margin",  # [rad | m]; may be negative to allow a known violation
    "min_collision_distance",  # [m]; smallest distance of the measured collision pairs
)
#: Most samples (duration × rate + 1) a run may make: its log holds about 1 kB per sample for a
#: humanoid, so this is about 1 GB, and at ~1 ms per QP tick some 20 minutes.
MAX_SAMPLES = 1_000_000
# MAX_MAGNITUDE (treeik.tomlio) bounds every length [m] and array entry of a scenario file.
# MAX_ITERATIONS (treeik.solvers.base) bounds ``solver.iterations`` and ``settings.max_iter``.


def check_sample_count(duration: float, rate: float) -> int:
    """The number of samples of a run, or a :class:`ScenarioError` reason past
    :data:`MAX_SAMPLES` (the caller adds where the numbers came from)."""
    n = tr.sample_count(duration, rate)
    if n > MAX_SAMPLES:
        raise ScenarioError(
            f"duration {duration:g} s at rate {rate:g} Hz makes {n:.3g} samples, over the limit "
            f"of {MAX_SAMPLES:,}; lower the duration or the rate"
        )
    return int(n)


@dataclass(frozen=True)
class Tolerance:
    """Bounds a run must meet; ``None`` means unchecked. Units: [m], [rad], [rad | m]."""

    max_position: float | None = None
    rms_position: float | None = None
    max_rotation: float | None = None
    rms_rotation: float | None = None
    min_limit_margin: float | None = None
    min_collision_distance: float | None = None

    def merged(self, other: Mapping[str, float]) -> Tolerance:
        return dataclasses.replace(self, **dict(other))

    def to_dict(self) -> dict[str, float]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class FrameSpec:
    """One moving frame: its trajectory (as validated TOML data), costs and flags.

    Attributes:
        frame: frame spec as in the model (site, body or geom name, or ``kind:NAME``).
        trajectory: the ``trajectory`` table, validated.
        position_only: track position only.
        position_cost: [cost]/[m].
        orientation_cost: [cost]/[rad].
        tolerance: per-frame tolerance overrides (keys of :data:`TOLERANCE_KEYS`).
    """

    frame: str
    trajectory: Mapping[str, Any]
    position_only: bool = False
    position_cost: float = 1.0
    orientation_cost: float = 1.0
    tolerance: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SolverSpec:
    """Solver name, run mode and settings passed to ``make_solver``.

    Attributes:
        name: registry name (``qp``, ``poe``, ...).
        mode: ``auto`` (newton for POE solvers, differential for qp), ``newton`` or
            ``differential``.
        iterations: Newton iterations per sample in newton mode (the report's ``ct``).
        settings: keyword settings for the solver (e.g. ``backend``).
        initial_solver: solver of the static solve to the first sample; ``same`` for the
            tracking solver. Default ``poe-lm``: damped, so it does not overshoot into the joint
            limits from a far start as the undamped Newton step can.
    """

    name: str = "qp"
    mode: str = "auto"
    iterations: int = 10
    settings: Mapping[str, Any] = field(default_factory=dict)
    initial_solver: str = "poe-lm"

    @property
    def resolved_mode(self) -> str:
        if self.mode != "auto":
            return self.mode
        return solver_class(self.name).default_mode


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario. Build its trajectories with :meth:`trajectories`.

    Attributes:
        path: the TOML file (``None`` if built from a dict).
        name: scenario name (default: file stem).
        description: free text.
        model: the loaded model.
        model_spec: the ``model`` value as written.
        q_start: start configuration (length nq).
        duration: [s].
        rate: samples or control ticks per second [Hz].
        initial: ``solve`` (static solve to the first sample first) or ``none``.
        solver: solver spec.
        tolerance: scenario-wide tolerance; ``tolerance_by_solver`` overrides it per solver.
        frames: moving frames in file order.
        tasks, limits: the ``[[tasks]]`` and ``[[limits]]`` tables (mink classes by name, see
            :mod:`treeik.solvers.task_specs`), checked at load; :meth:`task_settings` builds
            fresh mink objects from them for each solver.
        obstacles: names of the geoms ``[[obstacles]]`` added to the model.
        collision: the file's ``collision`` solver setting (obstacles in its ``environment``),
            kept when :meth:`with_overrides` turns avoidance off, so that a run measures the
            same pairs either way; None without one.
    """

    path: Path | None
    name: str
    description: str
    model: RobotModel = field(repr=False)
    model_spec: str
    q_start: np.ndarray = field(repr=False)
    duration: float
    rate: float
    initial: str
    solver: SolverSpec
    tolerance: Tolerance
    tolerance_by_solver: Mapping[str, Mapping[str, float]]
    frames: tuple[FrameSpec, ...]
    tasks: tuple[Mapping[str, Any], ...] = ()
    limits: tuple[Mapping[str, Any], ...] = ()
    obstacles: tuple[str, ...] = ()
    collision: Mapping[str, Any] | None = None

    def task_settings(self) -> dict[str, list[Any]]:
        """New mink objects for ``make_solver``'s ``tasks``, ``limits`` and ``constraints``."""
        if not self.tasks and not self.limits:
            return {}
        return build_task_set(self.model, self.tasks, self.limits, q_start=self.q_start).settings()

    @property
    def has_com(self) -> bool:
        """The scenario has a centre-of-mass frame (``com``)."""
        return any(is_com(f.frame) for f in self.frames)

    def tolerance_for(self, solver: str, frame: str | None = None) -> Tolerance:
        """Tolerance that applies to ``solver`` (and ``frame``, if given)."""
        tol = self.tolerance.merged(self.tolerance_by_solver.get(solver, {}))
        if frame is not None:
            spec = next(f for f in self.frames if f.frame == frame)
            tol = tol.merged(spec.tolerance)
        return tol

    def trajectories(self) -> dict[str, tr.Trajectory]:
        """Each frame's trajectory, anchored where needed at its pose at ``q_start``."""
        poses = frame_poses(self.model, self.q_start, [f.frame for f in self.frames])
        return {f.frame: build_trajectory(f.trajectory, poses[f.frame], self) for f in self.frames}

    def with_overrides(
        self,
        *,
        solver: str | None = None,
        backend: str | None = None,
        duration: float | None = None,
        rate: float | None = None,
        collision: bool | None = None,
    ) -> Scenario:
        """A copy with the solver, QP backend, duration [s] or rate [Hz] replaced, or
        collision avoidance turned on (the file's setting, else ``"self"`` with the obstacles)
        or off."""
        spec = self.solver
        if collision is not None:
            spec = self._collision_override(spec, collision)
        if solver is not None and solver != spec.name:
            _check_solver_name(solver, "--solver")
            if self.has_com and not solver_supports_com(solver):
                raise ScenarioError(
                    f"solver {solver!r} cannot track the centre of mass: scenario {self.name!r} "
                    f"has [frames.{COM_FRAME}], which only the qp solver tracks"
                )
            if (self.tasks or self.limits) and not solver_supports_tasks(solver):
                raise ScenarioError(
                    f"solver {solver!r} takes no mink tasks or limits: scenario {self.name!r} "
                    "has [[tasks]] or [[limits]], which only the qp solver honours"
                )
            # Settings belong to the file's solver; a different solver starts from its defaults.
            spec = SolverSpec(
                name=solver,
                mode="auto",
                iterations=spec.iterations,
                initial_solver=spec.initial_solver,
            )
        if backend is not None:
            spec = dataclasses.replace(spec, settings={**spec.settings, "backend": backend})
        out = dataclasses.replace(self, solver=spec)
        if duration is not None:
            if not (duration > 0 and math.isfinite(duration)):
                raise ScenarioError(f"--duration must be > 0 [s], got {duration}")
            out = dataclasses.replace(out, duration=float(duration))
        if rate is not None:
            if not (rate > 0 and math.isfinite(rate)):
                raise ScenarioError(f"--rate must be > 0 [Hz], got {rate}")
            out = dataclasses.replace(out, rate=float(rate))
        if duration is not None or rate is not None:
            try:
                check_sample_count(out.duration, out.rate)
            except ScenarioError as exc:
                flags = " and ".join(
                    f for f, v in (("--duration", duration), ("--rate", rate)) if v is not None
                )
                raise ScenarioError(f"{flags}: {exc}") from None
        return out

    def _collision_override(self, spec: SolverSpec, on: bool) -> SolverSpec:
        settings = {k: v for k, v in spec.settings.items() if k != "collision"}
        if on:
            if not solver_class(spec.name).supports_tasks:
                raise ScenarioError(f"solver {spec.name!r} has no collision avoidance; use qp")
            settings["collision"] = self.collision or {"environment": list(self.obstacles)}
        return dataclasses.replace(spec, settings=settings)

    def collision_settings(self) -> CollisionSettings | None:
        """The pairs a run measures: the file's ``collision`` setting, else ``"self"`` with
        the obstacles (None with neither)."""
        if self.collision is not None:
            return CollisionSettings.from_value(self.collision)
        if self.obstacles:
            return CollisionSettings(environment=tuple(self.obstacles))
        return None


def solver_supports_com(name: str) -> bool:
    """Whether the registered solver ``name`` accepts a ``com`` target (it declares
    ``supports_com``)."""
    return name in SOLVERS and solver_class(name).supports_com


def solver_supports_tasks(name: str) -> bool:
    """Whether the registered solver ``name`` takes mink tasks and limits (``supports_tasks``)."""
    return name in SOLVERS and solver_class(name).supports_tasks


def frame_poses(model: RobotModel, q: np.ndarray, frames: list[str]) -> dict[str, np.ndarray]:
    """World poses (4×4) of frames at ``q``; ``com`` gives the centre of mass [m] with the
    identity rotation."""
    poses = model.fk(q, [f for f in frames if not is_com(f)])
    if any(is_com(f) for f in frames):
        data = mujoco.MjData(model.mj)
        data.qpos[:] = model.check_q(q)
        mujoco.mj_kinematics(model.mj, data)
        T = np.eye(4)
        T[:3, 3] = com_position(model, data)
        poses[COM_FRAME] = T
    return poses


def _check_solver_name(name: str, where: str) -> None:
    if name not in solver_names():
        raise ScenarioError(
            f"{where}: unknown solver {name!r}; valid solvers: "
            f"{closest_first(name, solver_names())}"
        )


# ---------------------------------------------------------------------- typed TOML reading
class _Reader:
    """Reads one TOML table, tracking the key path for messages ``FILE: key.path: reason``."""

    def __init__(self, file: str, data: Mapping[str, Any], path: str = ""):
        self.file = file
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, key: str | None, reason: str) -> ScenarioError:
        where = key if key else (self.path or "(top level)")
        return ScenarioError(" ".join(f"{self.file}: {where}: {reason}".split()))

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ..., *, required: bool = False) -> Any:
        self.used.add(name)
        if name in self.data:
            return self.data[name]
        if required or default is ...:
            raise self.error(self.key(name), "missing required key")
        return default

    def number(
        self,
        name: str,
        default: Any = ...,
        *,
        positive: bool = False,
        nonneg: bool = False,
        nonzero: bool = False,
        unit: str = "",
        maximum: float | None = None,
    ) -> Any:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise self.error(self.key(name), f"expected a number{unit}, got {_tname(x)} {shown(x)}")
        x = float(x)
        if not math.isfinite(x):
            raise self.error(self.key(name), f"must be finite, got {x}")
        if maximum is None and unit == " [m]":
            maximum = MAX_MAGNITUDE
        if maximum is not None and abs(x) > maximum:
            raise self.error(self.key(name), f"must be at most {maximum:g}{unit}, got {x:g}")
        if positive and x <= 0:
            raise self.error(self.key(name), f"must be > 0{unit}, got {x:g}")
        if nonneg and x < 0:
            raise self.error(self.key(name), f"must be >= 0{unit}, got {x:g}")
        if nonzero and x == 0:
            raise self.error(self.key(name), f"must be non-zero{unit}")
        return x

    def integer(
        self, name: str, default: Any = ..., *, minimum: int = 1, maximum: int | None = None
    ) -> int:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        if isinstance(x, bool) or not isinstance(x, int):
            raise self.error(self.key(name), f"expected an integer, got {_tname(x)} {shown(x)}")
        if x < minimum:
            raise self.error(self.key(name), f"must be >= {minimum}, got {x}")
        if maximum is not None and x > maximum:
            raise self.error(self.key(name), f"{x:,} is over the limit of {maximum:,}")
        return x

    def boolean(self, name: str, default: bool) -> bool:
        x = self.raw(name, default)
        if not isinstance(x, bool):
            raise self.error(self.key(name), f"expected true or false, got {_tname(x)} {shown(x)}")
        return x

    def string(self, name: str, default: Any = ..., *, choices: tuple[str, ...] = ()) -> Any:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        if not isinstance(x, str):
            raise self.error(self.key(name), f"expected a string, got {_tname(x)} {shown(x)}")
        if choices and x not in choices:
            raise self.error(
                self.key(name), f"unknown value {shown(x)}; valid: {closest_first(x, choices)}"
            )
        return x

    def vector(self, name: str, n: int, default: Any = ..., *, unit: str = "") -> Any:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        return _vector(self, self.key(name), x, n, unit)

    def table(self, name: str, default: Any = ...) -> _Reader | None:
        x = self.raw(name, default)
        if x is None and default is None:  # optional table, absent
            return None
        if not isinstance(x, Mapping):
            raise self.error(self.key(name), f"expected a table, got {_tname(x)} {shown(x)}")
        return _Reader(self.file, x, self.key(name))

    def finish(self) -> None:
        """Reject keys nobody read (typos), naming the valid ones."""
        unknown = [k for k in self.data if k not in self.used]
        if unknown:
            k = unknown[0]
            raise self.error(
                self.key(k),
                f"unknown key; valid keys here: {closest_first(k, sorted(self.used)) or '(none)'}",
            )


#: The typed reader a shape's check gets for its ``trajectory`` table.
TableReader = _Reader


def _tname(x: object) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(x), type(x).__name__)


def _vector(r: _Reader, key: str, x: Any, n: int, unit: str = "") -> np.ndarray:
    if not isinstance(x, list) or len(x) != n:
        raise r.error(key, f"expected an array of {n} numbers{unit}, got {_tname(x)} {shown(x)}")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in x):
        raise r.error(key, f"expected an array of {n} numbers{unit}, got {shown(x)}")
    a = np.array(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise r.error(key, f"values must be finite, got {shown(x)}")
    if np.max(np.abs(a), initial=0.0) > MAX_MAGNITUDE:
        raise r.error(
            key, f"values must be at most {MAX_MAGNITUDE:g}{unit} in size, got {shown(x)}"
        )
    return a


def _quaternion(r: _Reader, key: str, x: Any) -> np.ndarray:
    q = _vector(r, key, x, 4, " (w, x, y, z)")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise r.error(key, "quaternion has zero norm")
    return wxyz_to_rotation(q / norm)


# ---------------------------------------------------------------------- trajectories
# ---------------------------------------------------------------------- trajectory shapes
@dataclass(frozen=True)
class ShapeContext:
    """What a shape's builder gets beside its table: the frame's start and the scenario.

    Attributes:
        p0: default start position [m]: the frame's start position, or 0 when ``relative``.
        R: orientation to hold: the table's ``orientation``, else the frame's start one
            (identity when ``relative``: rotations apply on top of the start orientation).
        duration: the scenario's duration [s] (1 s outside a scenario).
        normal: the table's ``normal`` or +z.
    """

    p0: np.ndarray
    R: np.ndarray
    duration: float
    normal: np.ndarray


@dataclass(frozen=True)
class Shape:
    """One trajectory ``type`` of the scenario schema, in one place: the check of its keys
    (``check(table, duration, relative)``, raising the table's errors) and its builder
    (``build(data, ctx) -> Trajectory`` on the checked data)."""

    check: Callable[[TableReader, float, bool], None]
    build: Callable[[Mapping[str, Any], ShapeContext], tr.Trajectory]


#: The trajectory types by name (:func:`register_shape` adds one).
SHAPES: dict[str, Shape] = {}


def register_shape(
    name: str,
    check: Callable[[TableReader, float, bool], None],
    build: Callable[[Mapping[str, Any], ShapeContext], tr.Trajectory],
) -> None:
    """Add a trajectory ``type``: its table's checks and its builder (see docs/architecture.md).

    Every shape also takes ``relative`` and ``orientation``; the check reads its own keys
    with the table's typed readers (``number``, ``vector``, ``string``, ``boolean``, ``raw``),
    and any key it does not read is rejected as unknown.
    """
    if not isinstance(name, str) or not name or name in SHAPES:
        raise ScenarioError(f"register_shape: {name!r} is not a new trajectory type")
    SHAPES[name] = Shape(check, build)


def validate_trajectory(r: _Reader, duration: float) -> None:
    """Check a ``trajectory`` table's keys and values (raises :class:`ScenarioError`)."""
    kind = r.string("type", choices=tuple(SHAPES))
    r.boolean("relative", False)
    if r.has("orientation"):
        _quaternion(r, r.key("orientation"), r.raw("orientation"))
    SHAPES[kind].check(r, duration, bool(r.data.get("relative", False)))
    r.finish()


def build_trajectory(
    spec: Mapping[str, Any], T_world_start: np.ndarray, scenario: Scenario | None = None
) -> tr.Trajectory:
    """The trajectory of a validated ``trajectory`` table.

    Absolute trajectories (``relative = false``) give world positions; a missing orientation
    holds the frame's orientation at the start configuration. Relative ones give offsets in world
    axes from the frame's start position and rotations applied on top of its start orientation
    (see :class:`~treeik.trajectories.Anchored`). Omitted start points (``hold.position``,
    ``line.start``, a relative ``circle.center``) default to the frame's start pose.
    """
    relative = bool(spec.get("relative", False))
    if "orientation" in spec:
        R = _wxyz_rotation(spec["orientation"])
    else:
        R = np.eye(3) if relative else T_world_start[:3, :3]
    ctx = ShapeContext(
        p0=np.zeros(3) if relative else T_world_start[:3, 3].copy(),
        R=R,
        duration=scenario.duration if scenario is not None else 1.0,
        normal=_vec(spec, "normal", np.array([0.0, 0.0, 1.0])),
    )
    traj = SHAPES[spec["type"]].build(spec, ctx)
    return tr.Anchored(traj, T_world_start) if relative else traj


def _vec(data: Mapping[str, Any], key: str, default: Any = None) -> Any:
    return np.asarray(data[key], dtype=float) if key in data else default


def _check_hold(r: _Reader, duration: float, relative: bool) -> None:
    r.vector("position", 3, None, unit=" [m]")


def _check_periodic(r: _Reader, duration: float, relative: bool) -> None:
    circle = r.data.get("type") == "circle"
    r.vector("center", 3, None if relative else ..., unit=" [m]")
    r.number("radius" if circle else "size", positive=True, unit=" [m]")
    r.number("period", nonzero=True, unit=" [s]")
    n = r.vector("normal", 3, None)
    if n is not None and np.linalg.norm(n) < 1e-12:
        raise r.error(r.key("normal"), "must be a non-zero vector")
    r.number("phase", 0.0, unit=" [rad]")


def _build_circle(data: Mapping[str, Any], c: ShapeContext) -> tr.Trajectory:
    radius, phase = float(data["radius"]), float(data.get("phase", 0.0))
    center = _vec(data, "center")
    if center is None:  # relative circle through the start point
        u, v = tr.plane_axes(c.normal)
        center = -radius * (math.cos(phase) * u + math.sin(phase) * v)
    return tr.Circle(center, radius, float(data["period"]), c.normal, phase, c.R)


def _build_figure8(data: Mapping[str, Any], c: ShapeContext) -> tr.Trajectory:
    center = _vec(data, "center", np.zeros(3))
    size, period = float(data["size"]), float(data["period"])
    return tr.FigureEight(center, size, period, c.normal, data.get("phase", 0.0), c.R)


def _check_line(r: _Reader, duration: float, relative: bool) -> None:
    r.vector("start", 3, None, unit=" [m]")
    r.vector("end", 3, unit=" [m]")
    r.number("duration", None, positive=True, unit=" [s]")
    r.string("scaling", "quintic", choices=tr.TIME_SCALINGS)


def _build_line(data: Mapping[str, Any], c: ShapeContext) -> tr.Trajectory:
    end = _vec(data, "end")
    span = float(data.get("duration", c.duration))
    return tr.Line(_vec(data, "start", c.p0), end, span, data.get("scaling", "quintic"), c.R)


def _check_polyline(r: _Reader, duration: float, relative: bool) -> None:
    pts = r.raw("points", required=True)
    if not isinstance(pts, list) or len(pts) < 2:
        raise r.error(r.key("points"), "expected an array of at least 2 points [x, y, z]")
    for i, p in enumerate(pts):
        _vector(r, f"{r.key('points')}[{i}]", p, 3, " [m]")
    _times(r, "times", len(pts), duration)
    r.string("scaling", "linear", choices=tr.TIME_SCALINGS)


def _build_polyline(data: Mapping[str, Any], c: ShapeContext) -> tr.Trajectory:
    pts = [np.asarray(p, dtype=float) for p in data["points"]]
    times = data.get("times")
    if times is None:
        times = np.linspace(0.0, c.duration, len(pts))
    return tr.Polyline(pts, times, data.get("scaling", "linear"), c.R)


def _check_via(r: _Reader, duration: float, relative: bool) -> None:
    wps = r.raw("waypoints", required=True)
    if not isinstance(wps, list) or len(wps) < 2:
        raise r.error(r.key("waypoints"), "expected an array of at least 2 waypoint tables")
    last = -math.inf
    for i, w in enumerate(wps):
        key = f"{r.key('waypoints')}[{i}]"
        if not isinstance(w, Mapping):
            raise r.error(key, f"expected a table {{t, position, orientation}}, got {w!r}")
        wr = _Reader(r.file, w, key)
        t = wr.number("t", nonneg=True, unit=" [s]")
        if t <= last:
            raise wr.error(wr.key("t"), f"waypoint times must increase, got {t:g} after {last:g}")
        last = t
        wr.vector("position", 3, unit=" [m]")
        if wr.has("orientation"):
            _quaternion(wr, wr.key("orientation"), wr.raw("orientation"))
        wr.finish()
    r.boolean("stop_at_vias", False)


def _build_via(data: Mapping[str, Any], c: ShapeContext) -> tr.Trajectory:
    wps = data["waypoints"]
    rots = [_wxyz_rotation(w["orientation"]) if "orientation" in w else None for w in wps]
    return tr.ViaPoints(
        [w["position"] for w in wps],
        [float(w["t"]) for w in wps],
        rots,
        bool(data.get("stop_at_vias", False)),
        c.R,
    )


register_shape("hold", _check_hold, lambda d, c: tr.Hold(_vec(d, "position", c.p0), c.R))
register_shape("circle", _check_periodic, _build_circle)
register_shape("figure8", _check_periodic, _build_figure8)
register_shape("line", _check_line, _build_line)
register_shape("polyline", _check_polyline, _build_polyline)
register_shape("via", _check_via, _build_via)


def _times(r: _Reader, name: str, k: int, duration: float) -> None:
    x = r.raw(name, None)
    if x is None:
        return
    t = _vector(r, r.key(name), x, k, " [s]")
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        raise r.error(r.key(name), f"times must be >= 0 and strictly increasing, got {shown(x)}")


def _wxyz_rotation(wxyz: Any) -> np.ndarray:
    q = np.asarray(wxyz, dtype=float)
    return wxyz_to_rotation(q / np.linalg.norm(q))


# ---------------------------------------------------------------------- loading
def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Load and validate a scenario TOML file: a path, else a bundled scenario's name.

    Raises:
        ScenarioError: one line, ``FILE: key.path: reason``.
    """
    p = scenario_path(path)  # a path, else a bundled name; a regular file
    file = str(p)
    data = read_toml(p, ScenarioError)
    return scenario_from_dict(data, file=file, base_dir=p.parent, default_name=p.stem, path=p)


def scenario_from_dict(
    data: Mapping[str, Any],
    *,
    file: str = "<scenario>",
    base_dir: Path | None = None,
    default_name: str = "scenario",
    path: Path | None = None,
) -> Scenario:
    """Validate parsed TOML data into a :class:`Scenario` (see :func:`load_scenario`)."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{file}: expected a table of scenario keys, got {_tname(data)}")
    r = _Reader(file, data)
    name = r.string("name", default_name)
    description = r.string("description", "")
    model_spec = r.string("model")
    model = _load_model(r, model_spec, base_dir)
    model, obstacles = _obstacles(r, model)
    q_start = _start(r, model)
    duration = r.number("duration", positive=True, unit=" [s]")
    rate = r.number("rate", positive=True, unit=" [Hz]")
    try:
        check_sample_count(duration, rate)
    except ScenarioError as exc:
        raise r.error("duration, rate", str(exc)) from None
    initial = r.string("initial", "solve", choices=INITIAL)
    frames_data = data.get("frames")
    solver = _solver(r, isinstance(frames_data, Mapping) and COM_FRAME in frames_data)
    tolerance, by_solver = _tolerance(r)
    frames = _frames(r, model, duration)
    tasks, limits = _task_tables(r, model, solver.name, q_start)
    solver, collision = _collision(r, model, solver, obstacles)
    r.finish()
    scenario = Scenario(
        path=path,
        name=name,
        description=description,
        model=model,
        model_spec=model_spec,
        q_start=q_start,
        duration=duration,
        rate=rate,
        initial=initial,
        solver=solver,
        tolerance=tolerance,
        tolerance_by_solver=by_solver,
        frames=frames,
        tasks=tasks,
        limits=limits,
        obstacles=obstacles,
        collision=collision,
    )
    _check_buildable(r, scenario)
    return scenario


def _load_model(r: _Reader, spec: str, base_dir: Path | None) -> RobotModel:
    candidate = (base_dir / spec) if base_dir is not None else Path(spec)
    try:
        return load_model(candidate if candidate.is_file() else spec)
    except TreeikError as exc:
        raise r.error("model", str(exc)) from None


#: Obstacle shapes and the length of their ``size`` [m]: sphere (radius), capsule (radius,
#: half length along its z axis), box (half sizes along x, y, z).
OBSTACLE_SIZES = {"sphere": 1, "capsule": 2, "box": 3}
#: contype/conaffinity of obstacles: every bit, so they meet any geom that collides at all.
OBSTACLE_BITS = 0x7FFFFFFF


def add_obstacles(
    model: RobotModel, obstacles: Sequence[Mapping[str, Any]], source: str = "--obstacle"
) -> tuple[RobotModel, tuple[str, ...]]:
    """``model`` with obstacles added to its worldbody, each a table as in ``[[obstacles]]``
    (name, type, size, position, orientation, rgba); bad ones raise :class:`ScenarioError`
    naming ``source``. Returns the new model and the obstacles' geom names."""
    return _obstacles(_Reader(source, {"obstacles": list(obstacles)}), model)


def _obstacles(r: _Reader, model: RobotModel) -> tuple[RobotModel, tuple[str, ...]]:
    """The model with the ``[[obstacles]]`` geoms added to its worldbody (``mujoco.MjSpec``)."""
    items = r.raw("obstacles", [])
    if not isinstance(items, list) or not all(isinstance(x, Mapping) for x in items):
        raise r.error("obstacles", f"expected an array of tables ([[obstacles]]), got {items!r}")
    if not items:
        return model, ()
    if model.path is None:
        raise r.error("obstacles", "obstacles need a model loaded from an MJCF file")
    spec = mujoco.MjSpec.from_file(str(model.path))
    names: list[str] = []
    for i, item in enumerate(items):
        o = _Reader(r.file, item, f"obstacles[{i}]")
        name = o.string("name")
        taken = name in names or mujoco.mj_name2id(model.mj, mujoco.mjtObj.mjOBJ_GEOM, name) >= 0
        if not name or taken:
            raise o.error(o.key("name"), f"geom name {name!r} is empty or already taken")
        kind = o.string("type", choices=tuple(OBSTACLE_SIZES))
        size = o.vector("size", OBSTACLE_SIZES[kind], unit=" [m]")
        if np.any(size <= 0):
            raise o.error(o.key("size"), f"sizes must be > 0 [m], got {size.tolist()}")
        pos = o.vector("position", 3, unit=" [m]")
        wxyz = o.raw("orientation", [1.0, 0.0, 0.0, 0.0])
        rot = _quaternion(o, o.key("orientation"), wxyz)
        rgba = o.vector("rgba", 4, [0.8, 0.3, 0.3, 0.6])
        o.finish()
        quat = matrix_to_quat(rot, canonical=False)
        full = np.zeros(3)
        full[: size.size] = size
        spec.worldbody.add_geom(
            name=name,
            type=getattr(mujoco.mjtGeom, f"mjGEOM_{kind.upper()}"),
            size=full,
            pos=pos,
            quat=quat,
            rgba=np.asarray(rgba, dtype=float),
            contype=OBSTACLE_BITS,
            conaffinity=OBSTACLE_BITS,
        )
        names.append(name)
    try:
        mj = spec.compile()
    except Exception as exc:  # MuJoCo's compiler message, on one line
        raise r.error("obstacles", " ".join(str(exc).split())) from None
    return RobotModel(mj, name=model.name, path=model.path), tuple(names)


def _collision(
    r: _Reader, model: RobotModel, solver: SolverSpec, obstacles: tuple[str, ...]
) -> tuple[SolverSpec, Mapping[str, Any] | None]:
    """The ``collision`` setting with the obstacles in its environment, checked at load."""
    if "collision" not in solver.settings:
        return solver, None
    key = "solver.settings.collision"
    value = solver.settings["collision"]
    try:
        settings = CollisionSettings.from_value(value)
        env = list(settings.environment) + [o for o in obstacles if o not in settings.environment]
        settings = dataclasses.replace(settings, environment=tuple(env))
        select_pairs(model, settings, model.home_q())
    except TreeikError as exc:
        raise r.error(key, str(exc)) from None
    table = {k: getattr(settings, k) for k in CollisionSettings.__dataclass_fields__}
    merged = dataclasses.replace(solver, settings={**solver.settings, "collision": table})
    return merged, table


def _start(r: _Reader, model: RobotModel) -> np.ndarray:
    x = r.raw("start", "home")
    if isinstance(x, str):
        if x == "home":
            return model.home_q()
        try:
            return model.keyframe(x)
        except TreeikError as exc:
            raise r.error("start", str(exc)) from None
    if isinstance(x, list):
        q = _vector(r, "start", x, len(x))
        try:
            return model.check_q(q, "start")
        except TreeikError as exc:
            raise r.error("start", str(exc)) from None
    raise r.error(
        "start", f"expected a keyframe name or an array of {model.nq} numbers, got {shown(x)}"
    )


def _solver(r: _Reader, has_com: bool = False) -> SolverSpec:
    """The ``[solver]`` table; with a ``com`` frame both solvers must support it."""
    default_initial = "same" if has_com else "poe-lm"
    s = r.table("solver", None)
    if s is None:
        return SolverSpec(initial_solver=default_initial)
    name = s.string("name", "qp")
    if name not in solver_names():
        raise s.error(
            s.key("name"),
            f"unknown solver {name!r}; valid solvers: {closest_first(name, solver_names())}",
        )
    if has_com and not solver_supports_com(name):
        raise s.error(
            s.key("name"),
            f"solver {name!r} cannot track the centre of mass ([frames.{COM_FRAME}]); use qp",
        )
    mode = s.string("mode", "auto", choices=MODES)
    iterations = s.integer("iterations", 10, maximum=MAX_ITERATIONS)
    initial_solver = s.string("initial_solver", default_initial)
    if initial_solver != "same" and initial_solver not in solver_names():
        raise s.error(
            s.key("initial_solver"),
            f"unknown solver {initial_solver!r}; valid: same, "
            f"{closest_first(initial_solver, solver_names())}",
        )
    if has_com and initial_solver != "same" and not solver_supports_com(initial_solver):
        raise s.error(
            s.key("initial_solver"),
            f"solver {initial_solver!r} cannot solve for the centre of mass "
            f"([frames.{COM_FRAME}]); use same or qp",
        )
    settings = s.table("settings", None)
    settings_dict: dict[str, Any] = {}
    if settings is not None:
        settings_dict = dict(settings.data)
        valid = solver_settings(name)
        for k in settings_dict:
            if k in ("tasks", "limits", "constraints"):
                raise settings.error(
                    settings.key(k),
                    "mink objects come from the top-level [[tasks]] and [[limits]] arrays "
                    "(hold = true makes a task a constraint)",
                )
            if k not in valid:
                raise settings.error(
                    settings.key(k),
                    f"unknown setting of solver {name!r}; valid: {closest_first(k, valid, 30)}",
                )
        settings.used.update(settings_dict)
        if "max_iter" in settings_dict:  # bounded as solver.iterations is
            settings.integer("max_iter", minimum=0, maximum=MAX_ITERATIONS)
        if "backend" in settings_dict:
            settings.string("backend")
    s.finish()
    return SolverSpec(name, mode, iterations, settings_dict, initial_solver)


def _task_tables(
    r: _Reader, model: RobotModel, solver: str, q_start: np.ndarray
) -> tuple[tuple[Mapping[str, Any], ...], tuple[Mapping[str, Any], ...]]:
    """The ``[[tasks]]`` and ``[[limits]]`` arrays, built once here to check them."""
    tasks, limits = r.raw("tasks", []), r.raw("limits", [])
    if not tasks and not limits:
        return (), ()
    if not solver_supports_tasks(solver):
        raise r.error(
            "tasks" if tasks else "limits",
            f"solver {solver!r} takes no mink tasks or limits; use qp",
        )
    try:
        build_task_set(model, tasks, limits, q_start=q_start)
    except TreeikError as exc:
        raise ScenarioError(f"{r.file}: {exc}") from None
    return tuple(tasks), tuple(limits)


def _tolerance_values(t: _Reader) -> dict[str, float]:
    out = {}
    t.used.update(TOLERANCE_KEYS)
    for key in TOLERANCE_KEYS:
        if t.has(key):
            nonneg = key not in ("min_limit_margin", "min_collision_distance")
            out[key] = t.number(key, nonneg=nonneg)
    return out


def _tolerance(r: _Reader) -> tuple[Tolerance, dict[str, dict[str, float]]]:
    t = r.table("tolerance", None)
    if t is None:
        return Tolerance(), {}
    values = _tolerance_values(t)
    by_solver: dict[str, dict[str, float]] = {}
    for key in list(t.data):
        if key in TOLERANCE_KEYS:
            continue
        if key in solver_names() and isinstance(t.data[key], Mapping):
            sub = t.table(key)
            assert sub is not None
            by_solver[key] = _tolerance_values(sub)
            sub.finish()
    t.finish()
    return Tolerance(**values), by_solver


def _frames(r: _Reader, model: RobotModel, duration: float) -> tuple[FrameSpec, ...]:
    frames = r.table("frames")
    assert frames is not None
    if not frames.data:
        raise frames.error("frames", "no frames: add at least one [frames.NAME] table")
    out = []
    for name in frames.data:
        key = frames.key(_quote(name))
        try:
            com_body(model) if is_com(name) else model.frame(name)
        except TreeikError as exc:
            raise frames.error(key, str(exc)) from None
        fr = frames.table(name)
        assert fr is not None
        fr.path = key
        position_only = fr.boolean("position_only", is_com(name))
        if is_com(name) and not position_only:
            raise fr.error(fr.key("position_only"), "the centre of mass is a point: position only")
        # The QP squares costs: 1e308 failed every tick (treeik.tomlio.MAX_COST).
        position_cost = fr.number("position_cost", 1.0, nonneg=True, unit=" [cost]/[m]",
                                  maximum=MAX_COST)  # fmt: skip
        orientation_cost = fr.number("orientation_cost", 1.0, nonneg=True, unit=" [cost]/[rad]",
                                     maximum=MAX_COST)  # fmt: skip
        tol = fr.table("tolerance", None)
        tol_values = {}
        if tol is not None:
            tol_values = _tolerance_values(tol)
            tol.finish()
        traj = fr.table("trajectory")
        assert traj is not None
        validate_trajectory(traj, duration)
        if is_com(name):
            _no_orientation(traj)
        fr.finish()
        out.append(
            FrameSpec(
                frame=name,
                trajectory=dict(traj.data),
                position_only=position_only,
                position_cost=position_cost,
                orientation_cost=orientation_cost,
                tolerance=tol_values,
            )
        )
    return tuple(out)


def _no_orientation(traj: _Reader) -> None:
    """The centre of mass has no orientation: reject orientations in its trajectory."""
    if "orientation" in traj.data:
        raise traj.error(traj.key("orientation"), "the centre of mass has no orientation")
    for i, w in enumerate(traj.data.get("waypoints", [])):
        if "orientation" in w:
            key = f"{traj.key('waypoints')}[{i}].orientation"
            raise traj.error(key, "the centre of mass has no orientation")


def _quote(name: str) -> str:
    return name if name.replace("_", "").replace("-", "").isalnum() else f'"{name}"'


#: Instants per trajectory sampled at load time to catch values that overflow in between.
_PROBE_SAMPLES = 101


def _check_buildable(r: _Reader, scenario: Scenario) -> None:
    """Build every trajectory and sample it along the run, so that inconsistent values or
    values that overflow fail at load time (one error, no RuntimeWarning)."""
    poses = frame_poses(scenario.model, scenario.q_start, [f.frame for f in scenario.frames])
    times = np.linspace(0.0, scenario.duration, _PROBE_SAMPLES).tolist()
    for f in scenario.frames:
        key = f"frames.{_quote(f.frame)}.trajectory"
        with np.errstate(all="raise"):  # an overflow raises here instead of warning
            try:
                traj = build_trajectory(f.trajectory, poses[f.frame], scenario)
            except FloatingPointError as exc:
                raise r.error(key, f"its numbers overflow ({exc}); use smaller values") from None
            except ValueError as exc:
                raise r.error(key, str(exc)) from None
            for t in times:
                try:
                    s = traj.sample(t)
                    parts = (s.T_world_target, s.linear_velocity, s.angular_velocity)
                    finite = all(np.all(np.isfinite(x)) for x in parts)
                except FloatingPointError:
                    finite = False
                if not finite:
                    raise r.error(
                        key, f"its numbers overflow: not finite at t = {t:g} s; use smaller values"
                    )
