"""Trajectory shapes of the scenario schema (``trajectory = { type = ... }``): each type's
check and builder in one place, :func:`register_shape` to add one."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from treeik import trajectories as tr
from treeik.errors import ScenarioError, shown
from treeik.model import wxyz_to_rotation
from treeik.scenario.reader import TableReader, read_quaternion, read_vector

if TYPE_CHECKING:
    from treeik.scenario.spec import Scenario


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


def validate_trajectory(r: TableReader, duration: float) -> None:
    """Check a ``trajectory`` table's keys and values (raises :class:`ScenarioError`)."""
    kind = r.string("type", choices=tuple(SHAPES))
    r.boolean("relative", False)
    if r.has("orientation"):
        read_quaternion(r, r.key("orientation"), r.raw("orientation"))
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


def _check_hold(r: TableReader, duration: float, relative: bool) -> None:
    r.vector("position", 3, None, unit=" [m]")


def _check_periodic(r: TableReader, duration: float, relative: bool) -> None:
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


def _check_line(r: TableReader, duration: float, relative: bool) -> None:
    r.vector("start", 3, None, unit=" [m]")
    r.vector("end", 3, unit=" [m]")
    r.number("duration", None, positive=True, unit=" [s]")
    r.string("scaling", "quintic", choices=tr.TIME_SCALINGS)


def _build_line(data: Mapping[str, Any], c: ShapeContext) -> tr.Trajectory:
    end = _vec(data, "end")
    span = float(data.get("duration", c.duration))
    return tr.Line(_vec(data, "start", c.p0), end, span, data.get("scaling", "quintic"), c.R)


def _check_polyline(r: TableReader, duration: float, relative: bool) -> None:
    pts = r.raw("points", required=True)
    if not isinstance(pts, list) or len(pts) < 2:
        raise r.error(r.key("points"), "expected an array of at least 2 points [x, y, z]")
    for i, p in enumerate(pts):
        read_vector(r, f"{r.key('points')}[{i}]", p, 3, " [m]")
    _times(r, "times", len(pts), duration)
    r.string("scaling", "linear", choices=tr.TIME_SCALINGS)


def _build_polyline(data: Mapping[str, Any], c: ShapeContext) -> tr.Trajectory:
    pts = [np.asarray(p, dtype=float) for p in data["points"]]
    times = data.get("times")
    if times is None:
        times = np.linspace(0.0, c.duration, len(pts))
    return tr.Polyline(pts, times, data.get("scaling", "linear"), c.R)


def _check_via(r: TableReader, duration: float, relative: bool) -> None:
    wps = r.raw("waypoints", required=True)
    if not isinstance(wps, list) or len(wps) < 2:
        raise r.error(r.key("waypoints"), "expected an array of at least 2 waypoint tables")
    last = -math.inf
    for i, w in enumerate(wps):
        key = f"{r.key('waypoints')}[{i}]"
        if not isinstance(w, Mapping):
            raise r.error(key, f"expected a table {{t, position, orientation}}, got {w!r}")
        wr = TableReader(r.file, w, key)
        t = wr.number("t", nonneg=True, unit=" [s]")
        if t <= last:
            raise wr.error(wr.key("t"), f"waypoint times must increase, got {t:g} after {last:g}")
        last = t
        wr.vector("position", 3, unit=" [m]")
        if wr.has("orientation"):
            read_quaternion(wr, wr.key("orientation"), wr.raw("orientation"))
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


def _times(r: TableReader, name: str, k: int, duration: float) -> None:
    x = r.raw(name, None)
    if x is None:
        return
    t = read_vector(r, r.key(name), x, k, " [s]")
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        raise r.error(r.key(name), f"times must be >= 0 and strictly increasing, got {shown(x)}")


def _wxyz_rotation(wxyz: Any) -> np.ndarray:
    q = np.asarray(wxyz, dtype=float)
    return wxyz_to_rotation(q / np.linalg.norm(q))
