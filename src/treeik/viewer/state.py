"""The drag viewer's state: one object that the GUI reads and the IK loop and playback write.

:class:`DragState` holds every value the viewer's threads share: the robot's and the ghost's
configurations, each frame's target and task settings, the solvers, the loop's figures and the
playback position. Its methods are the only transitions (a drag, a cost change, a reset, one IK
tick's commit, a playback sample); they hold :attr:`DragState.lock` only to copy or assign, never
while a solver steps. The other modules own no shared data: :mod:`treeik.viewer.gui` turns the
state into widgets and user input into calls, :mod:`treeik.viewer.ik_loop` steps the solvers from
a :class:`TickInput` snapshot and commits, :mod:`treeik.viewer.playback` writes the runner's
samples.

The reserved frame name ``com`` is the robot's centre of mass: a position-only target whose
"pose" is the CoM position with the world's orientation.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from treeik.errors import TargetError, TreeikError, ViewerError
from treeik.model import Frame, RobotModel, wxyz_to_rotation
from treeik.solvers.base import (
    FrameError,
    Solver,
    Target,
    is_com,
    pose_distance,
    validate_target,
)
from treeik.viewer.scene import pose_of, resolve_frame

OK = "ok"  # a solver's ``last_status`` after a tick that worked


@dataclass
class FrameControl:
    """One end-effector's target and task settings (guarded by :attr:`DragState.lock`).

    ``frame`` is None for the centre of mass (``spec == "com"``), which is position-only.
    """

    spec: str
    frame: Frame | None
    T_world_target: np.ndarray
    enabled: bool = True
    position_cost: float = 1.0  # [cost]/[m]
    orientation_cost: float = 1.0  # [cost]/[rad]; 0 makes the task position-only
    dragging: bool = False

    @property
    def is_com(self) -> bool:
        return self.frame is None

    def target(self) -> Target:
        return validate_target(
            Target(
                self.spec,
                self.T_world_target.copy(),
                position_only=self.is_com or self.orientation_cost <= 0.0,
                position_cost=self.position_cost,
                orientation_cost=self.orientation_cost,
            )
        )


#: A frame's distance from its target: position [m], rotation angle [rad] (the solvers' type).
PoseError = FrameError


def default_orientation_cost(model: RobotModel, n_frames: int) -> float:
    """1 when the robot has the DOF for full poses of every frame (nv ≥ 6·frames), else 0.

    The report's tree has 9 joints for 3 end-effectors: positions (9 numbers) are reachable,
    full poses (18) are not, and weighting orientations would pull every position off target.
    """
    return 1.0 if model.nv >= 6 * n_frames else 0.0


#: Both parts of the distance between two poses (the read-outs show both, tracked or not).
pose_error = pose_distance


def pose_matrix(position: Iterable[float], wxyz: Iterable[float]) -> np.ndarray:
    T = np.eye(4)
    q = np.asarray(list(wxyz), dtype=float)
    T[:3, :3] = wxyz_to_rotation(q / np.linalg.norm(q))
    T[:3, 3] = np.asarray(list(position), dtype=float)
    return T


def client_pose(position: object, wxyz: object) -> np.ndarray:
    """A pose a client sent: 3 finite numbers and a finite, nonzero quaternion, else
    :class:`~treeik.errors.TargetError`."""
    try:
        p = np.asarray(list(position), dtype=float)  # type: ignore[call-overload]
        q = np.asarray(list(wxyz), dtype=float)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise TargetError(f"pose is not numbers: {position!r}, {wxyz!r}") from None
    if p.shape != (3,) or q.shape != (4,) or not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise TargetError(f"pose is not 3 + 4 finite numbers: {p.tolist()}, {q.tolist()}")
    if not np.linalg.norm(q) > 1e-9:
        raise TargetError("quaternion has zero norm")
    return pose_matrix(p, q)


@dataclass(frozen=True)
class TickInput:
    """A consistent copy of what one IK tick starts from."""

    generation: int
    q: np.ndarray
    q_ghost: np.ndarray
    targets: list[Target]
    ghost_targets: list[Target]  # without ``com``, which the POE ghost cannot track
    solver: Solver
    ghost: Solver | None  # None: the ghost is off
    playing: bool  # the scenario drives the robot; only the ghost steps


class DragState:
    """Everything the drag viewer's threads share, behind one lock.

    Args:
        model: the robot.
        frames: dragged frame specs (site, body or geom names, or ``com``).
        solver: the solver driving the robot, named ``solver_name`` (QP ``backend``).
        ghost_solver: the POE baseline shown as a ghost, or None.
        position_cost: initial position cost of every frame [cost]/[m].
        orientation_cost: initial orientation cost [cost]/[rad] (0 for ``com``).

    Plain attributes are read under :attr:`lock` and written only by the methods below.
    """

    def __init__(
        self,
        model: RobotModel,
        frames: Sequence[str],
        *,
        solver: Solver,
        solver_name: str,
        backend: str | None,
        ghost_solver: Solver | None,
        position_cost: float,
        orientation_cost: float,
    ):
        self.lock = threading.RLock()
        self.model = model
        self.frames = list(frames)
        self.home = model.home_q()
        self._data = mujoco.MjData(model.mj)  # one MjData for every thread's pose queries
        self.q = self.home.copy()
        self.q_ghost = self.home.copy()
        resolved = {f: resolve_frame(model, f) for f in self.frames}
        self.controls: dict[str, FrameControl] = {
            f: FrameControl(f, fr, np.eye(4), True, float(position_cost), float(orientation_cost))
            for f, fr in resolved.items()
        }
        for f, T in self.poses(self.home).items():
            c = self.controls[f]
            c.T_world_target = T
            if c.is_com:
                c.orientation_cost = 0.0
            c.target()  # validates the costs
        self.solver, self.solver_name, self.backend = solver, solver_name, backend
        self.ghost_solver = ghost_solver
        self.ghost_enabled = ghost_solver is not None
        self.generation = 0  # bumped by reset and playback so an in-flight tick is discarded
        # Written by the IK loop, shown by the GUI.
        self.status = "ok"  # the last event: a drag, a switch, a rejected input
        self.ticks = 0
        self.step_errors = 0  # ticks whose step raised
        self.failed_ticks = 0  # ticks whose solver reported a failure (last_status != "ok")
        self.last_failure = ""  # that report
        self.ignored_updates = 0  # gizmo updates from clients that were not finite poses
        self.loop_rate = 0.0  # measured [Hz]
        self.publishes = 0
        # Written by playback.
        self.playing = False
        self.tracing = False  # publish end-effector traces (while a scenario plays)
        self.play_time = 0.0  # sample time of the scenario being played [s]
        self.scenario_state = "idle"

    # ------------------------------------------------------------------ queries (copies)
    def poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Every dragged frame's world pose at ``q`` (the CoM: its position, world axes)."""
        with self.lock:
            data = self._data
            data.qpos[:] = q
            mujoco.mj_kinematics(self.model.mj, data)
            return {f: pose_of(self.model, data, c.frame) for f, c in self.controls.items()}

    def targets(self) -> dict[str, np.ndarray]:
        """``{frame: T_world_target}`` (copies)."""
        with self.lock:
            return {f: c.T_world_target.copy() for f, c in self.controls.items()}

    def ee_poses(self, ghost: bool = False) -> dict[str, np.ndarray]:
        with self.lock:
            return self.poses(self.q_ghost if ghost else self.q)

    def errors(self, ghost: bool = False) -> dict[str, PoseError]:
        """Per-frame distance of the robot (or ghost) from its target; the CoM's rotation 0."""
        with self.lock:
            poses = self.ee_poses(ghost)
            targets = self.targets()
        return {f: pose_error(poses[f], targets[f]) for f in self.frames}

    def status_text(self) -> str:
        """The status read-out: the last event, and the solver's failed ticks if any."""
        with self.lock:
            if not self.failed_ticks:
                return self.status
            return (
                f"{self.status}; solver failed on {self.failed_ticks} of {self.ticks} ticks, "
                f"last: {self.last_failure}"
            )

    def control(self, frame: str) -> FrameControl:
        if frame not in self.controls:
            raise ViewerError(f"{frame!r} is not a dragged frame; frames: {', '.join(self.frames)}")
        return self.controls[frame]

    # ------------------------------------------------------------------ user input
    def set_target(self, frame: str, T_world_target: np.ndarray) -> np.ndarray:
        """Validate and set one target; returns the pose stored (the gizmo's new pose)."""
        with self.lock:
            c = self.control(frame)
            T = validate_target(Target(frame, T_world_target)).T_world_target.copy()
            if c.is_com:
                T[:3, :3] = np.eye(3)
            c.T_world_target = T
            return T.copy()

    def drag(self, frame: str, T_world_target: np.ndarray, phase: str) -> None:
        """A gizmo update from a client (``phase``: ``start``, ``update`` or ``end``)."""
        with self.lock:
            c = self.controls[frame]
            if c.is_com:  # a point: the gizmo's rings (disabled anyway) mean nothing
                T_world_target = T_world_target.copy()
                T_world_target[:3, :3] = np.eye(3)
            c.T_world_target = T_world_target
            c.dragging = phase != "end"
            if phase != "update":
                self.status = f"dragging {frame}" if phase == "start" else "ok"

    def ignore_update(self, frame: str, reason: str) -> np.ndarray:
        """Count a rejected gizmo update; returns the target the gizmo goes back to."""
        with self.lock:
            self.ignored_updates += 1
            self.status = f"ignored a gizmo update for {frame}: {reason}"
            return self.controls[frame].T_world_target.copy()

    def set_costs(
        self,
        frame: str,
        position: float | None = None,
        orientation: float | None = None,
        enabled: bool | None = None,
    ) -> None:
        """Change one frame's task: costs [cost]/[m], [cost]/[rad], or whether it is active."""
        with self.lock:
            c = self.control(frame)
            new = FrameControl(
                c.spec,
                c.frame,
                c.T_world_target,
                c.enabled if enabled is None else bool(enabled),
                c.position_cost if position is None else float(position),
                c.orientation_cost if orientation is None else float(orientation),
            )
            new.target()  # raises TargetError on a negative or non-finite cost
            c.enabled, c.position_cost, c.orientation_cost = (
                new.enabled,
                new.position_cost,
                0.0 if c.is_com else new.orientation_cost,
            )

    def set_solver(self, solver: Solver, name: str, backend: str | None) -> None:
        with self.lock:
            self.solver, self.solver_name = solver, name
            if backend is not None:
                self.backend = backend

    def set_ghost(self, enabled: bool) -> None:
        """Ghost on or off; it restarts from the robot's configuration."""
        with self.lock:
            self.ghost_enabled = bool(enabled) and self.ghost_solver is not None
            self.q_ghost = self.q.copy()

    def set_status(self, text: str) -> None:
        with self.lock:
            self.status = text

    def reset_home(self) -> dict[str, np.ndarray]:
        """Robot and ghost to home, targets to the home poses; returns those poses."""
        home = self.poses(self.home)
        with self.lock:
            self.generation += 1
            self.q = self.home.copy()
            self.q_ghost = self.home.copy()
            for f, c in self.controls.items():
                c.T_world_target = home[f].copy()
            self.status = "reset to home"
        return home

    def snap_targets(self) -> dict[str, np.ndarray]:
        """Targets to the robot's current poses; returns them.

        A tick in flight was aimed at the old targets: it is discarded (its commit would move
        the robot one more tick toward them, away from the poses just snapped to).
        """
        with self.lock:
            self.generation += 1
            poses = self.ee_poses()
            for f, c in self.controls.items():
                c.T_world_target = poses[f].copy()
        return poses

    # ------------------------------------------------------------------ the IK loop
    def tick_input(self) -> TickInput | None:
        """A snapshot for one tick; None when no frame is enabled or a target is invalid."""
        with self.lock:
            try:
                targets = [c.target() for c in self.controls.values() if c.enabled]
            except TreeikError as exc:  # an uncaught error would end the loop thread
                self.step_errors += 1
                self.status = f"bad target: {exc}"
                return None
            if not targets:
                return None
            ghost = self.ghost_solver if self.ghost_enabled else None
            return TickInput(
                self.generation,
                self.q.copy(),
                self.q_ghost.copy(),
                targets,
                [t for t in targets if not is_com(t.frame)],
                self.solver,
                ghost,
                self.playing,
            )

    def commit(
        self, tick: TickInput, q_next: np.ndarray, q_ghost_next: np.ndarray, solver_status: str
    ) -> None:
        """Store one tick's result, unless a reset or playback superseded its input."""
        with self.lock:
            if solver_status != OK:  # the solver returned its input: say so, never silently
                self.failed_ticks += 1
                self.last_failure = solver_status
            if tick.generation != self.generation:
                return
            # A tick in flight while the ghost was switched off must not overwrite the
            # configuration the switch set.
            if tick.ghost is not None and self.ghost_enabled:
                self.q_ghost = q_ghost_next
            if not tick.playing and not self.playing:
                self.q = q_next

    def step_failed(self, exc: BaseException) -> None:
        with self.lock:
            self.step_errors += 1
            self.status = f"step failed: {type(exc).__name__}: {exc}"

    def count_tick(self) -> None:
        with self.lock:
            self.ticks += 1

    # ------------------------------------------------------------------ playback
    def begin_playback(self, name: str) -> None:
        with self.lock:
            self.playing = True
            self.tracing = False  # from the first sample on: no jump from the old pose
            self.play_time = 0.0
            self.scenario_state = f"playing {name}"

    def playback_sample(
        self, t: float, q: np.ndarray, targets: Sequence[Target]
    ) -> dict[str, np.ndarray]:
        """The runner's sample at time ``t`` [s]; returns the dragged frames' new targets."""
        with self.lock:
            self.q = np.array(q, dtype=float)
            self.tracing = True
            self.play_time = t
            moved = {}
            for tg in targets:
                if tg.frame in self.controls:
                    self.controls[tg.frame].T_world_target = tg.T_world_target.copy()
                    moved[tg.frame] = tg.T_world_target
            return moved

    def end_playback(self, scenario_state: str) -> None:
        with self.lock:
            self.playing = False
            self.tracing = False
            self.generation += 1
            self.scenario_state = scenario_state

    def set_scenario_state(self, text: str) -> None:
        with self.lock:
            self.scenario_state = text
