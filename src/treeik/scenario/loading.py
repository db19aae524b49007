"""Scenario files → :class:`~treeik.scenario.spec.Scenario`: the top-level keys, the solver,
tolerance, frames, tasks and limits tables, and the check that every trajectory builds."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from treeik.errors import ScenarioError, SolverError, TreeikError, closest_first, shown
from treeik.model import (
    COM_FRAME,
    RobotModel,
    com_body,
    is_com,
    load_model,
)
from treeik.resources import scenario_path
from treeik.scenario.obstacles import read_collision, read_obstacles
from treeik.scenario.reader import TableReader, read_vector, type_name
from treeik.scenario.shapes import build_trajectory, validate_trajectory
from treeik.scenario.spec import (
    INITIAL,
    MODES,
    TOLERANCE_KEYS,
    FrameSpec,
    Scenario,
    SolverSpec,
    Tolerance,
    check_sample_count,
    frame_poses,
    solver_supports_com,
    solver_supports_tasks,
)
from treeik.solvers.base import MAX_ITERATIONS
from treeik.solvers.registry import build_settings, solver_names, solver_settings
from treeik.solvers.task_specs import build_task_set
from treeik.tomlio import MAX_COST, read_toml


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
        raise ScenarioError(f"{file}: expected a table of scenario keys, got {type_name(data)}")
    r = TableReader(file, data)
    name = r.string("name", default_name)
    description = r.string("description", "")
    model_spec = r.string("model")
    model = _load_model(r, model_spec, base_dir)
    model, obstacles = read_obstacles(r, model)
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
    solver, collision = read_collision(r, model, solver, obstacles)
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


def _load_model(r: TableReader, spec: str, base_dir: Path | None) -> RobotModel:
    candidate = (base_dir / spec) if base_dir is not None else Path(spec)
    try:
        return load_model(candidate if candidate.is_file() else spec)
    except TreeikError as exc:
        raise r.error("model", str(exc)) from None


def _start(r: TableReader, model: RobotModel) -> np.ndarray:
    x = r.raw("start", "home")
    if isinstance(x, str):
        if x == "home":
            return model.home_q()
        try:
            return model.keyframe(x)
        except TreeikError as exc:
            raise r.error("start", str(exc)) from None
    if isinstance(x, list):
        q = read_vector(r, "start", x, len(x))
        try:
            return model.check_q(q, "start")
        except TreeikError as exc:
            raise r.error("start", str(exc)) from None
    raise r.error(
        "start", f"expected a keyframe name or an array of {model.nq} numbers, got {shown(x)}"
    )


def _solver(r: TableReader, has_com: bool = False) -> SolverSpec:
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
        _check_settings(settings, name, settings_dict)
    s.finish()
    return SolverSpec(name, mode, iterations, settings_dict, initial_solver)


def _check_settings(table: TableReader, name: str, settings: Mapping[str, Any]) -> None:
    """The solver's settings built by their own type (one validator, the Python API's): its
    error for the first bad setting, at that setting's key."""
    try:
        build_settings(name, settings)
    except SolverError as exc:
        field = getattr(exc, "field", None)
        raise table.error(table.key(field) if field in settings else None, str(exc)) from None


def _task_tables(
    r: TableReader, model: RobotModel, solver: str, q_start: np.ndarray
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


def _tolerance_values(t: TableReader) -> dict[str, float]:
    out = {}
    t.used.update(TOLERANCE_KEYS)
    for key in TOLERANCE_KEYS:
        if t.has(key):
            nonneg = key not in ("min_limit_margin", "min_collision_distance")
            out[key] = t.number(key, nonneg=nonneg)
    return out


def _tolerance(r: TableReader) -> tuple[Tolerance, dict[str, dict[str, float]]]:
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


def _frames(r: TableReader, model: RobotModel, duration: float) -> tuple[FrameSpec, ...]:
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


def _no_orientation(traj: TableReader) -> None:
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


def _check_buildable(r: TableReader, scenario: Scenario) -> None:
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
