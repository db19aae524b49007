"""What a loaded scenario is: :class:`Scenario` and its parts (frames, solver, tolerance),
the schema's constants and the checks a scenario and its overrides share."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik import trajectories as tr
from treeik.errors import ScenarioError, closest_first
from treeik.model import (
    COM_FRAME,
    RobotModel,
    com_position,
    is_com,
)
from treeik.scenario.shapes import build_trajectory
from treeik.solvers.collision import CollisionSettings
from treeik.solvers.registry import SOLVERS, solver_class, solver_names
from treeik.solvers.task_specs import build_task_set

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
            check_solver_name(solver, "--solver")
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


def check_solver_name(name: str, where: str) -> None:
    if name not in solver_names():
        raise ScenarioError(
            f"{where}: unknown solver {name!r}; valid solvers: "
            f"{closest_first(name, solver_names())}"
        )
