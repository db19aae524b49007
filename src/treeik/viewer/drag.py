"""Live multi-end-effector IK in the browser: one gizmo per end-effector, a fixed-rate IK loop.

:class:`DragApp` opens a viser server showing the robot, puts a transform gizmo at each
end-effector's pose, and runs ``solver.step`` at a fixed rate in its own thread toward the gizmos'
poses; the other targets hold where they are. A translucent ghost shows the POE baseline's
solution for the same targets. The GUI picks the solver and QP backend, weighs or disables each
frame's task, and shows per-frame errors and the loop rate.

Threads: viser runs ``def`` GUI callbacks in a thread pool and ``async def`` ones on its event
loop; the IK loop has its own thread. All shared state (configurations, targets, costs, solvers)
sits behind one lock, held only to copy or assign, never while a solver steps.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import viser

from treeik.errors import TargetError, TreeikError, ViewerError
from treeik.model import Frame, RobotModel, frame_pose, load_model, wxyz_to_rotation
from treeik.poe.core import log3
from treeik.solvers.base import Solver, Target, validate_target
from treeik.solvers.registry import installed_backends, make_solver, solver_names
from treeik.viewer.scene import (
    Pacer,
    PlaybackStoppedError,
    RobotScene,
    Viewer,
    network_warning,
    rotation_to_wxyz,
)

DEFAULT_RATE = 200.0  # IK loop [Hz]
DEFAULT_PUBLISH_RATE = 60.0  # pose updates sent [Hz]; viser clients draw at most ~60
READOUT_RATE = 5.0  # GUI read-outs refreshed [Hz]
GHOST_SOLVER = "poe"
GHOST_COLOR = (110, 190, 255)
GHOST_OPACITY = 0.3
# Publishing is skipped when no joint moved more than this [rad or m]: a converged robot sends
# nothing, so the first pose update after a drag marks the robot's reaction.
_STILL = 1e-9


@dataclass
class FrameControl:
    """One end-effector's target and task settings (guarded by :attr:`DragApp.lock`)."""

    spec: str
    frame: Frame
    T_world_target: np.ndarray
    enabled: bool = True
    position_cost: float = 1.0  # [cost]/[m]
    orientation_cost: float = 1.0  # [cost]/[rad]; 0 makes the task position-only
    dragging: bool = False

    def target(self) -> Target:
        return validate_target(
            Target(
                self.spec,
                self.T_world_target.copy(),
                position_only=self.orientation_cost <= 0.0,
                position_cost=self.position_cost,
                orientation_cost=self.orientation_cost,
            )
        )


@dataclass(frozen=True)
class PoseError:
    """A frame's distance from its target: position [m], rotation angle [rad]."""

    position: float
    rotation: float


def default_orientation_cost(model: RobotModel, n_frames: int) -> float:
    """1 when the robot has the DOF for full poses of every frame (nv ≥ 6·frames), else 0.

    The report's tree has 9 joints for 3 end-effectors: positions (9 numbers) are reachable,
    full poses (18) are not, and weighting orientations would pull every position off target.
    """
    return 1.0 if model.nv >= 6 * n_frames else 0.0


def pose_error(T_world_frame: np.ndarray, T_world_target: np.ndarray) -> PoseError:
    """Position and rotation distance between two poses."""
    dp = math.dist(T_world_frame[:3, 3].tolist(), T_world_target[:3, 3].tolist())  # no overflow
    dR = T_world_frame[:3, :3].T @ T_world_target[:3, :3]
    return PoseError(dp, float(np.linalg.norm(log3(dR))))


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


class DragApp:
    """The interactive viewer behind ``treeik drag``.

    Args:
        model: the robot, or a model spec (path or bundled name).
        frames: end-effector frame specs; default every site.
        solver: solver name driving the robot (``qp``, ``poe``, ...).
        backend: QP backend for ``qp`` (default: the solver's own choice).
        host: address to listen on; anything but loopback exposes the page to the network.
        port: TCP port; ``0`` picks a free one.
        rate: IK loop rate [Hz]; each tick is one ``solver.step`` of ``dt = 1/rate`` [s].
        ghost: show the POE baseline's solution as a translucent robot.
        position_cost: initial position cost of every frame [cost]/[m].
        orientation_cost: initial orientation cost [cost]/[rad]; default
            :func:`default_orientation_cost`.
        publish_rate: pose updates sent to clients per second at most.
        gizmo_scale: gizmo size [m]; default from the robot's extent.
        scenario: a scenario file to offer in the GUI's play / pause control.

    Use ``start()`` / ``stop()`` or ``with DragApp(...) as app:``; nothing blocks except
    :meth:`wait`, which :meth:`stop` ends.
    """

    def __init__(
        self,
        model: RobotModel | str | Path,
        frames: Sequence[str] | None = None,
        *,
        solver: str = "qp",
        backend: str | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate: float = DEFAULT_RATE,
        ghost: bool = True,
        position_cost: float = 1.0,
        orientation_cost: float | None = None,
        publish_rate: float = DEFAULT_PUBLISH_RATE,
        gizmo_scale: float | None = None,
        scenario: str | Path | None = None,
    ):
        self.model = model if isinstance(model, RobotModel) else load_model(model)
        self.frames = list(frames) if frames else self.model.default_frames()
        if not self.frames:
            raise ViewerError(
                f"model {self.model.name!r} has no sites; pass --frames with body or geom names"
            )
        if len(set(self.frames)) != len(self.frames):
            raise ViewerError(f"--frames names a frame twice: {', '.join(self.frames)}")
        if not (math.isfinite(rate) and 1.0 <= rate <= 5000.0):
            raise ViewerError(f"rate must be between 1 and 5000 Hz, got {rate}")
        resolved = [self.model.frame(f) for f in self.frames]
        self.host, self.port = host, port
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self.publish_rate = float(publish_rate)
        self.gizmo_scale = gizmo_scale
        self.solver_name = solver
        self.backend = backend
        # Solvers are built up front so a bad name or backend fails before the server starts.
        self._solver = self._make(solver, backend)
        self._ghost_solver = make_solver(GHOST_SOLVER, self.model) if ghost else None
        self.ghost_enabled = ghost

        self.lock = threading.RLock()
        self._home = self.model.home_q()
        self._q = self._home.copy()
        self._q_ghost = self._home.copy()
        self._data = mujoco.MjData(self.model.mj)
        self._data.qpos[:] = self._home
        mujoco.mj_kinematics(self.model.mj, self._data)
        home_poses = {
            f: frame_pose(self._data, fr) for f, fr in zip(self.frames, resolved, strict=True)
        }
        oc = (
            default_orientation_cost(self.model, len(self.frames))
            if orientation_cost is None
            else float(orientation_cost)
        )
        self.controls: dict[str, FrameControl] = {
            f: FrameControl(f, fr, home_poses[f].copy(), True, float(position_cost), oc)
            for f, fr in zip(self.frames, resolved, strict=True)
        }
        for c in self.controls.values():
            c.target()  # validates the costs
        self._generation = 0  # bumped by reset so an in-flight step is discarded
        self.status = "ok"
        self.ticks = 0
        self.step_errors = 0
        self.ignored_updates = 0  # gizmo updates from clients that were not finite poses
        self.loop_rate = 0.0  # measured [Hz]
        self.publishes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.viewer: Viewer | None = None
        self.ghost_scene: RobotScene | None = None
        self.gizmos: dict[str, viser.TransformControlsHandle] = {}
        # The synchronous halves of the gizmo callbacks, kept so tests can drive them directly.
        self.gizmo_callbacks: dict[str, Callable[[viser.TransformControlsEvent], None]] = {}
        self.gui: dict[str, Any] = {}
        self.scenario_path = "" if scenario is None else str(scenario)
        if scenario is not None:  # a bad file fails now (file, key, reason), not at play time
            from treeik.scenario import load_scenario

            self._check_scenario_model(load_scenario(scenario))
        self.scenario_state = "idle"
        self.play_time = 0.0  # sample time of the scenario being played [s]
        self._playing = False
        self._tracing = False  # publish end-effector traces (while a scenario plays)
        self._play_paused = threading.Event()
        self._play_stop = threading.Event()
        self._play_thread: threading.Thread | None = None
        self._published_q: np.ndarray | None = None
        self._published_ghost: np.ndarray | None = None

    # ------------------------------------------------------------------ solvers
    def _make(self, name: str, backend: str | None) -> Solver:
        settings = {"backend": backend} if name == "qp" and backend is not None else {}
        try:
            return make_solver(name, self.model, **settings)
        except TreeikError:
            raise
        except Exception as exc:  # a solver that cannot handle this model: say so in one line
            raise ViewerError(
                f"solver {name!r} cannot be built for model {self.model.name!r}: "
                f"{type(exc).__name__}: {exc} (try --solver poe-lm)"
            ) from exc

    def set_solver(self, name: str, backend: str | None = None) -> None:
        """Switch the solver driving the robot (the ghost stays POE)."""
        backend = backend if backend is not None else self.backend
        solver = self._make(name, backend if name == "qp" else None)
        with self.lock:
            self._solver, self.solver_name = solver, name
            if name == "qp":
                self.backend = backend

    # ------------------------------------------------------------------ state
    def _poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        with self.lock:  # one MjData shared by every thread that asks for poses
            data = self._data
            data.qpos[:] = q
            mujoco.mj_kinematics(self.model.mj, data)
            return {f: frame_pose(data, c.frame) for f, c in self.controls.items()}

    @property
    def q(self) -> np.ndarray:
        with self.lock:
            return self._q.copy()

    @property
    def q_ghost(self) -> np.ndarray:
        with self.lock:
            return self._q_ghost.copy()

    @property
    def targets(self) -> dict[str, np.ndarray]:
        """``{frame: T_world_target}`` (copies)."""
        with self.lock:
            return {f: c.T_world_target.copy() for f, c in self.controls.items()}

    def ee_poses(self, ghost: bool = False) -> dict[str, np.ndarray]:
        """End-effector poses at the robot's (or the ghost's) current configuration."""
        q = self.q_ghost if ghost else self.q
        with self.lock:
            return self._poses(q)

    def errors(self, ghost: bool = False) -> dict[str, PoseError]:
        """Per-frame distance of the robot (or ghost) from its target."""
        poses = self.ee_poses(ghost)
        targets = self.targets
        return {f: pose_error(poses[f], targets[f]) for f in self.frames}

    def set_target(
        self, frame: str, position: Iterable[float], wxyz: Iterable[float] | None = None
    ) -> None:
        """Move one frame's target (and its gizmo); ``wxyz`` None keeps the orientation."""
        with self.lock:
            c = self._control(frame)
            T = c.T_world_target.copy()
            T[:3, 3] = np.asarray(list(position), dtype=float)
            if wxyz is not None:
                T[:3, :3] = pose_matrix(T[:3, 3], wxyz)[:3, :3]
            c.T_world_target = validate_target(Target(frame, T)).T_world_target
        self._move_gizmo(frame, T)

    def set_costs(
        self,
        frame: str,
        position: float | None = None,
        orientation: float | None = None,
        enabled: bool | None = None,
    ) -> None:
        """Change one frame's task: costs [cost]/[m], [cost]/[rad], or whether it is active."""
        with self.lock:
            c = self._control(frame)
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
                new.orientation_cost,
            )
        self._sync_gui(frame)

    def _control(self, frame: str) -> FrameControl:
        if frame not in self.controls:
            raise ViewerError(f"{frame!r} is not a dragged frame; frames: {', '.join(self.frames)}")
        return self.controls[frame]

    def reset_home(self) -> None:
        """Robot and ghost to the home configuration, targets to the home poses."""
        home = self._poses(self._home)
        with self.lock:
            self._generation += 1
            self._q = self._home.copy()
            self._q_ghost = self._home.copy()
            for f, c in self.controls.items():
                c.T_world_target = home[f].copy()
        for f in self.frames:
            self._move_gizmo(f, home[f])
        self.status = "reset to home"
        self._set_status()

    def snap_targets(self) -> None:
        """Targets (and gizmos) to the end-effectors' current poses: the robot stops pulling."""
        poses = self.ee_poses()
        with self.lock:
            for f, c in self.controls.items():
                c.T_world_target = poses[f].copy()
        for f in self.frames:
            self._move_gizmo(f, poses[f])

    def wait_converged(
        self,
        tol_pos: float = 1e-3,
        timeout: float = 10.0,
        frames: Sequence[str] | None = None,
        ghost: bool = False,
    ) -> bool:
        """Poll until every (enabled, or listed) frame is within ``tol_pos`` [m] of its target."""
        deadline = time.perf_counter() + timeout
        while True:
            with self.lock:
                names = list(frames or [f for f, c in self.controls.items() if c.enabled])
            errs = self.errors(ghost)
            if all(errs[f].position <= tol_pos for f in names):
                return True
            if time.perf_counter() > deadline or self._stop.is_set():
                return False
            time.sleep(0.01)

    # ------------------------------------------------------------------ scenario playback
    @property
    def playing(self) -> bool:
        return self._playing

    def play_scenario(self, scenario: Any, speed: float = 1.0) -> None:
        """Play a scenario (file path or loaded :class:`~treeik.scenario.Scenario`) live.

        The runner tracks it with the GUI's solver in a thread, paced to ``speed`` × real time;
        the robot shows the runner's configurations, the gizmos its targets, and the POE ghost
        tracks the same targets. Afterwards the targets snap to the final poses.

        Raises:
            ScenarioError: the file is malformed. ViewerError: it is for another model, or a
            scenario is already playing.
        """
        from treeik.scenario import load_scenario

        if self.viewer is None:
            raise ViewerError("start the viewer before playing a scenario")
        if self._playing:
            raise ViewerError("a scenario is already playing; stop it first")
        sc = load_scenario(scenario) if isinstance(scenario, str | Path) else scenario
        self._check_scenario_model(sc)
        pacer = Pacer(speed, self._play_paused, self._play_stop)
        self._play_paused.clear()
        self._play_stop.clear()
        self.viewer.clear_traces()
        self.viewer.draw_scenario(sc)
        with self.lock:
            self._playing = True
            self._tracing = False  # from the first sample on: no jump from the old pose
            self.play_time = 0.0
        self.scenario_state = f"playing {sc.name}"
        self._play_thread = threading.Thread(
            target=self._play, args=(sc, pacer), name="treeik-scenario", daemon=True
        )
        self._play_thread.start()

    def _check_scenario_model(self, sc: Any) -> None:
        if not _same_model(sc.model, self.model):
            raise ViewerError(
                f"scenario {sc.name!r} is for model {sc.model.name!r}; this viewer shows "
                f"{self.model.name!r} (start treeik drag with that model)"
            )

    def pause_scenario(self, paused: bool | None = None) -> None:
        """Pause (``True``), resume (``False``) or toggle (``None``) the playing scenario."""
        if not self._playing:
            return
        paused = not self._play_paused.is_set() if paused is None else paused
        if paused:
            self._play_paused.set()
            self.scenario_state = f"paused at t = {self.play_time:.2f} s"
        else:
            self._play_paused.clear()
            self.scenario_state = "playing"

    def stop_scenario(self, wait: bool = True) -> None:
        self._play_stop.set()
        thread = self._play_thread
        if wait and thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5)

    def _play(self, sc: Any, pacer: Pacer) -> None:
        from treeik import runner

        gizmo_period = 0.05  # the browser sends drags at 20 Hz; move gizmos no faster
        last_gizmo = -math.inf

        def on_tick(t: float, q: np.ndarray, targets: Sequence[Target]) -> None:
            nonlocal last_gizmo
            pacer.wait_until(t)
            with self.lock:
                self._q = np.array(q, dtype=float)
                self._tracing = True
                self.play_time = t
                moved = {}
                for tg in targets:
                    if tg.frame in self.controls:
                        self.controls[tg.frame].T_world_target = tg.T_world_target.copy()
                        moved[tg.frame] = tg.T_world_target
            now = time.perf_counter()
            if now - last_gizmo >= gizmo_period or t >= sc.duration - 1e-9:
                last_gizmo = now
                for f, T in moved.items():
                    self._move_gizmo(f, T)

        with self.lock:
            name, backend = self.solver_name, self.backend
        try:
            result = runner.run(
                sc, solver=name, backend=backend if name == "qp" else None, on_tick=on_tick
            )
            verdict = "tolerance met" if result.passed else "tolerance NOT met"
            self.scenario_state = f"done {sc.name} ({name}): {verdict}"
        except PlaybackStoppedError:
            self.scenario_state = f"stopped at t = {self.play_time:.2f} s"
        except Exception as exc:  # shown in the GUI; the viewer keeps running
            self.scenario_state = f"failed: {type(exc).__name__}: {exc}"
        finally:
            with self.lock:
                self._playing = False
                self._tracing = False
                self._generation += 1
            if self.viewer is not None:
                self.snap_targets()

    # ------------------------------------------------------------------ lifecycle
    @property
    def server(self) -> viser.ViserServer:
        if self.viewer is None:
            raise ViewerError("the viewer is not started")
        return self.viewer.server

    @property
    def url(self) -> str:
        if self.viewer is None:
            raise ViewerError("the viewer is not started")
        return self.viewer.url

    def start(self) -> str:
        """Open the server, build the scene and GUI, start the IK loop; returns the URL."""
        if self.viewer is not None:
            return self.url
        self.viewer = Viewer(
            self.model,
            self.frames,
            host=self.host,
            port=self.port,
            traces=False,
            publish_rate=self.publish_rate,
        )
        try:
            self._build_scene()
            self._build_gui()
            self._stop.clear()
            self._thread = threading.Thread(target=self._loop, name="treeik-ik-loop", daemon=True)
            self._thread.start()
        except BaseException:
            self.viewer.close()
            self.viewer = None
            raise
        return self.url

    def stop(self) -> None:
        """Stop the IK loop and the server; safe to call twice or from a callback."""
        self._stop.set()
        self._play_stop.set()
        if self._play_thread is not None and self._play_thread is not threading.current_thread():
            self._play_thread.join(timeout=5)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._thread = None
        if self.viewer is not None:
            self.viewer.close()
            self.viewer = None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`stop` (or ``timeout`` [s]); True if stopped."""
        return self._stop.wait(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> DragApp:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def warning(self) -> str | None:
        return network_warning(self.host)

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        assert self.viewer is not None
        server = self.viewer.server
        scale = self.gizmo_scale or max(0.16 * self.viewer.radius, 0.05)
        if self._ghost_solver is not None:
            self.ghost_scene = RobotScene(
                server,
                self.model,
                root="/ghost",
                opacity=GHOST_OPACITY,
                tint=GHOST_COLOR,
                static=False,
            )
            self.ghost_scene.update_q(self._q_ghost)
            self.ghost_scene.set_visible(self.ghost_enabled)
        for f, c in self.controls.items():
            T = c.T_world_target
            h = server.scene.add_transform_controls(
                f"/targets/{f.replace('/', '_')}",
                scale=scale,
                position=T[:3, 3],
                wxyz=rotation_to_wxyz(T[:3, :3]),
                depth_test=False,
                line_width=3.0,
            )
            self.gizmos[f] = h
            sync = self._gizmo_callback(f)
            self.gizmo_callbacks[f] = sync

            # async: viser runs it on its event loop, in message order, so "end" never
            # overtakes the last "update" as it could in the thread pool.
            async def on_update(event: viser.TransformControlsEvent, _cb=sync) -> None:
                _cb(event)

            h.on_update(on_update)

    def _gizmo_callback(self, frame: str) -> Callable[[viser.TransformControlsEvent], None]:
        def callback(event: viser.TransformControlsEvent) -> None:
            try:
                T = client_pose(event.target.position, event.target.wxyz)
            except TargetError as exc:  # garbage from a client must not reach the IK loop
                self.ignored_updates += 1
                self.status = f"ignored a gizmo update for {frame}: {exc}"
                with self.lock:
                    current = self.controls[frame].T_world_target.copy()
                self._move_gizmo(frame, current)  # the client's gizmo back to the target
                return
            with self.lock:
                c = self.controls[frame]
                c.T_world_target = T
                c.dragging = event.phase != "end"
            if event.phase != "update":
                self.status = f"dragging {frame}" if event.phase == "start" else "ok"

        return callback

    def _move_gizmo(self, frame: str, T: np.ndarray) -> None:
        h = self.gizmos.get(frame)
        if h is not None:
            with self.server.atomic():
                h.position = T[:3, 3]
                h.wxyz = rotation_to_wxyz(T[:3, :3])

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        g = self.gui
        with gui.add_folder("IK"):
            g["solver"] = gui.add_dropdown(
                "solver", solver_names(), initial_value=self.solver_name, hint="drives the robot"
            )
            backends = installed_backends()
            initial_backend = self.backend or getattr(self._solver, "backend", None)
            if initial_backend not in backends and backends:
                initial_backend = backends[0]
            g["backend"] = gui.add_dropdown(
                "QP backend",
                backends or ["(none)"],
                initial_value=initial_backend or "(none)",
                disabled=self.solver_name != "qp" or not backends,
            )
            g["rate"] = gui.add_number("IK loop [Hz]", 0.0, disabled=True, step=0.1)
            g["status"] = gui.add_text("status", self.status, disabled=True)
            g["ghost"] = gui.add_checkbox(
                "POE ghost",
                self.ghost_enabled,
                disabled=self._ghost_solver is None,
                hint="translucent robot: the POE Newton baseline on the same targets",
            )
            g["reset"] = gui.add_button("Reset to home")
            g["snap"] = gui.add_button("Snap targets to end-effectors")

        with gui.add_folder("scenario", expand_by_default=bool(self.scenario_path)):
            g["scenario"] = gui.add_text("scenario file", self.scenario_path)
            g["speed"] = gui.add_slider(
                "speed", min=0.1, max=5.0, step=0.1, initial_value=1.0, hint="× real time"
            )
            g["play"] = gui.add_button("Play / pause scenario")
            g["stop_play"] = gui.add_button("Stop scenario")
            g["scenario_state"] = gui.add_text(
                "scenario status", self.scenario_state, disabled=True
            )

        def on_play(_: Any) -> None:
            try:
                if self._playing:
                    self.pause_scenario()
                else:
                    self.play_scenario(g["scenario"].value.strip(), float(g["speed"].value))
            except TreeikError as exc:
                self.scenario_state = str(exc)
            except OSError as exc:
                self.scenario_state = f"cannot read scenario: {exc}"
            g["scenario_state"].value = self.scenario_state

        g["play"].on_click(on_play)
        g["stop_play"].on_click(lambda _: self.stop_scenario(wait=False))

        def on_solver(_: Any) -> None:
            name = g["solver"].value
            try:
                self.set_solver(name, g["backend"].value if name == "qp" else None)
                self.status = f"solver {name}"
            except TreeikError as exc:
                self.status = str(exc)
            g["backend"].disabled = name != "qp"
            self._set_status()

        g["solver"].on_update(on_solver)
        g["backend"].on_update(on_solver)

        def on_ghost(_: Any) -> None:
            with self.lock:
                self.ghost_enabled = bool(g["ghost"].value) and self._ghost_solver is not None
                self._q_ghost = self._q.copy()
            if self.ghost_scene is not None:
                self.ghost_scene.set_visible(self.ghost_enabled)

        g["ghost"].on_update(on_ghost)
        g["reset"].on_click(lambda _: self.reset_home())
        g["snap"].on_click(lambda _: self.snap_targets())

        for f, c in self.controls.items():
            with gui.add_folder(f"frame {f}"):
                g[f"{f}.enabled"] = gui.add_checkbox(f"{f} enabled", c.enabled)
                g[f"{f}.position_cost"] = gui.add_slider(
                    f"{f} position cost",
                    min=0.0,
                    max=10.0,
                    step=0.05,
                    initial_value=c.position_cost,
                    hint="[cost]/[m]",
                )
                g[f"{f}.orientation_cost"] = gui.add_slider(
                    f"{f} orientation cost",
                    min=0.0,
                    max=10.0,
                    step=0.05,
                    initial_value=c.orientation_cost,
                    hint="[cost]/[rad]; 0 = position only",
                )
                g[f"{f}.error"] = gui.add_text(f"{f} error", "", disabled=True)
                g[f"{f}.ghost_error"] = gui.add_text(f"{f} POE error", "", disabled=True)

            def on_task(_: Any, frame: str = f) -> None:
                try:
                    self.set_costs(
                        frame,
                        float(g[f"{frame}.position_cost"].value),
                        float(g[f"{frame}.orientation_cost"].value),
                        bool(g[f"{frame}.enabled"].value),
                    )
                except TreeikError as exc:
                    self.status = str(exc)
                    self._set_status()

            for key in ("enabled", "position_cost", "orientation_cost"):
                g[f"{f}.{key}"].on_update(on_task)

    def _sync_gui(self, frame: str) -> None:
        """Show API-made task changes in the GUI (no-op for unchanged values)."""
        g = self.gui
        if f"{frame}.enabled" not in g:
            return
        with self.lock:
            c = self.controls[frame]
            values = (c.enabled, c.position_cost, c.orientation_cost)
        g[f"{frame}.enabled"].value = values[0]
        g[f"{frame}.position_cost"].value = values[1]
        g[f"{frame}.orientation_cost"].value = values[2]

    def _set_status(self) -> None:
        if "status" in self.gui:
            self.gui["status"].value = self.status

    def _update_readouts(self) -> None:
        g = self.gui
        if not g:
            return
        errs = self.errors()
        gerrs = self.errors(ghost=True) if self.ghost_enabled else {}
        with self.server.atomic():
            g["rate"].value = round(self.loop_rate, 1)
            g["scenario_state"].value = self.scenario_state
            for f in self.frames:
                e = errs[f]
                g[f"{f}.error"].value = f"{e.position:.2e} m, {e.rotation:.2e} rad"
                if f in gerrs:
                    ge = gerrs[f]
                    g[f"{f}.ghost_error"].value = f"{ge.position:.2e} m, {ge.rotation:.2e} rad"
                else:
                    g[f"{f}.ghost_error"].value = "(ghost off)"

    # ------------------------------------------------------------------ IK loop
    def _targets(self) -> list[Target]:
        return [c.target() for c in self.controls.values() if c.enabled]

    def _tick(self) -> None:
        with self.lock:
            generation = self._generation
            q, qg = self._q.copy(), self._q_ghost.copy()
            try:
                targets = self._targets()
            except TreeikError as exc:  # an uncaught error here would end the loop thread
                self.step_errors += 1
                self.status = f"bad target: {exc}"
                return
            solver = self._solver
            ghost = self._ghost_solver if self.ghost_enabled else None
            playing = self._playing  # the scenario drives the robot; only the ghost steps
        if not targets:
            return
        try:
            q_next = q if playing else solver.step(q, targets, self.dt)
            qg_next = ghost.step(qg, targets, self.dt) if ghost is not None else qg
        except Exception as exc:  # a failing step must not kill the loop; show it instead
            self.step_errors += 1
            self.status = f"step failed: {type(exc).__name__}: {exc}"
            return
        with self.lock:
            if generation == self._generation:
                # A tick in flight while the ghost was switched off must not overwrite the
                # configuration the switch set.
                if ghost is not None and self.ghost_enabled:
                    self._q_ghost = qg_next
                if not playing and not self._playing:
                    self._q = q_next

    def _publish(self) -> None:
        assert self.viewer is not None
        with self.lock:
            q, qg = self._q.copy(), self._q_ghost.copy()
            ghost_on = self.ghost_enabled
            tracing = self._tracing
        moved = self._published_q is None or np.max(np.abs(q - self._published_q)) > _STILL
        ghost_moved = ghost_on and (
            self._published_ghost is None or np.max(np.abs(qg - self._published_ghost)) > _STILL
        )
        if not (moved or ghost_moved):
            return
        with self.server.atomic():
            if moved:
                self.viewer.show(q, force=True, trace=tracing)
                self._published_q = q
            if ghost_moved and self.ghost_scene is not None:
                self.ghost_scene.update_q(qg)
                self._published_ghost = qg
        self.publishes += 1

    def _loop(self) -> None:
        period = 1.0 / self.rate
        publish_period = 1.0 / self.publish_rate
        readout_period = 1.0 / READOUT_RATE
        now = time.perf_counter()
        next_tick, next_publish, next_readout = now, now, now
        window_start, window_ticks = now, 0
        last_status = self.status
        while not self._stop.is_set():
            self._tick()
            self.ticks += 1
            window_ticks += 1
            now = time.perf_counter()
            try:
                if now >= next_publish:
                    self._publish()
                    # Keep the phase: "now + period" would round every interval up to whole
                    # ticks (60 Hz on a 200 Hz loop would become 50 Hz).
                    next_publish = max(next_publish + publish_period, now - publish_period)
                if now - window_start >= 0.5:
                    self.loop_rate = window_ticks / (now - window_start)
                    window_start, window_ticks = now, 0
                if now >= next_readout:
                    self._update_readouts()
                    if self.status != last_status:
                        self._set_status()
                        last_status = self.status
                    next_readout = now + readout_period
            except Exception as exc:  # e.g. the server stopping under us
                if self._stop.is_set():
                    break
                self.status = f"viewer update failed: {exc}"
            next_tick += period
            if next_tick < now - period:
                next_tick = now  # fell behind (a slow step): skip, don't burst to catch up
            self._stop.wait(max(0.0, next_tick - time.perf_counter()))


def _same_model(a: RobotModel, b: RobotModel) -> bool:
    """Same kinematics as far as the viewer cares: joints and frames by name and size."""
    if a.path is not None and a.path == b.path:
        return True
    return (
        a.nq == b.nq
        and a.joint_names() == b.joint_names()
        and a.names("body") == b.names("body")
        and a.site_names() == b.site_names()
    )


def summary_lines(app: DragApp) -> list[str]:
    """What ``treeik drag`` prints once the server is up."""
    with app.lock:
        oc = {c.orientation_cost for c in app.controls.values()}
    lines = [
        f"treeik drag: {app.model.name}, frames {', '.join(app.frames)}, solver {app.solver_name}, "
        f"IK loop {app.rate:g} Hz"
        + (", POE ghost" if app.ghost_enabled else "")
        + (", position-only targets (orientation cost 0)" if oc == {0.0} else ""),
        f"treeik drag: open {app.url} in a browser (Ctrl-C to stop)",
    ]
    return lines
