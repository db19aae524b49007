"""Live multi-end-effector IK in the browser: one gizmo per end-effector, a fixed-rate IK loop.

:class:`DragApp` opens a viser server showing the robot, puts a transform gizmo at each
end-effector's target, and runs ``solver.step`` at a fixed rate in its own thread toward the
gizmos' poses; the other targets hold where they are. A translucent ghost shows the POE
baseline's solution for the same targets. The GUI picks the solver and QP backend, weighs or
disables each frame's task, and shows per-frame errors, the loop rate and failed solver ticks.

The app only wires parts together around one state object:

* :mod:`treeik.viewer.state` — :class:`~treeik.viewer.state.DragState`, everything the threads
  share, behind one lock (held only to copy or assign, never while a solver steps);
* :mod:`treeik.viewer.gui` — the gizmos and the GUI panel: read the state, turn input into calls;
* :mod:`treeik.viewer.ik_loop` — the loop thread: snapshot, step, commit, publish;
* :mod:`treeik.viewer.playback` — scenario files played through the runner.

Threads: viser runs ``def`` GUI callbacks in a thread pool and ``async def`` ones on its event
loop; the IK loop and a playing scenario have their own threads.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from treeik.errors import TreeikError, ViewerError
from treeik.model import RobotModel, load_model
from treeik.solvers.base import Solver, is_com
from treeik.solvers.registry import has_backends, make_solver, solver_class
from treeik.viewer.guard import check_origins
from treeik.viewer.gui import DragGui, Gizmos, GuiActions
from treeik.viewer.ik_loop import READOUT_RATE, IKLoop, Publisher
from treeik.viewer.playback import ScenarioPlayer, check_scenario_model, same_model
from treeik.viewer.scene import ClosestPairs, RobotScene, Viewer, network_warning
from treeik.viewer.state import (
    DragState,
    FrameControl,
    PoseError,
    client_pose,
    default_orientation_cost,
    pose_error,
    pose_matrix,
)

__all__ = [
    "READOUT_RATE",
    "DragApp",
    "DragOptions",
    "FrameControl",
    "PoseError",
    "client_pose",
    "default_orientation_cost",
    "pose_error",
    "pose_matrix",
    "summary_lines",
]

DEFAULT_RATE = 200.0  # IK loop [Hz]
DEFAULT_PUBLISH_RATE = 60.0  # pose updates sent [Hz]; viser clients draw at most ~60
GHOST_SOLVER = "poe"
GHOST_COLOR = (110, 190, 255)
GHOST_OPACITY = 0.3
_same_model = same_model  # the name the tests and older callers use


def _figure(name: str, doc: str) -> property:
    """A read-only :class:`DragApp` attribute that reads ``state.<name>`` under the lock."""

    def get(app: DragApp) -> Any:
        with app.state.lock:
            return getattr(app.state, name)

    return property(get, doc=doc)


@dataclass(frozen=True)
class DragOptions:
    """Every :class:`DragApp` argument but the model and frames (documented there), as one
    value; ``DragApp(model, frames, **keywords)`` builds it from its keywords."""

    solver: str = "qp"
    backend: str | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    rate: float = DEFAULT_RATE
    ghost: bool = True
    position_cost: float = 1.0
    orientation_cost: float | None = None
    publish_rate: float = DEFAULT_PUBLISH_RATE
    gizmo_scale: float | None = None
    scenario: str | Path | None = None
    collision: Any = None
    allow_origins: Sequence[str] = ()
    any_origin: bool = False
    scenario_panel: bool = True
    expand_frames: bool | None = None

    @classmethod
    def build(cls, base: DragOptions | None = None, **keywords: Any) -> DragOptions:
        """``base`` (default: the defaults) with the keywords replaced; an unknown one is a
        :class:`~treeik.errors.ViewerError` naming it."""
        if base is not None and not isinstance(base, DragOptions):
            raise ViewerError(f"options must be a DragOptions, got {base!r}")
        names = [f.name for f in dataclasses.fields(cls)]
        for key in keywords:
            if key not in names:
                raise ViewerError(f"unknown DragApp option {key!r}; valid: {', '.join(names)}")
        return dataclasses.replace(base or cls(), **keywords)


class DragApp:
    """The interactive viewer behind ``treeik drag``.

    Args:
        model: the robot, or a model spec (path or bundled name).
        frames: end-effector frame specs, or ``com`` for the centre of mass (QP only);
            default every site.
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
        scenario: a scenario file or bundled name to offer in the GUI's play / pause control.
        collision: the QP's ``collision`` setting (``"self"``, a mapping, or
            :class:`~treeik.solvers.collision.CollisionSettings`) to start with avoidance on;
            None starts it off. The GUI's toggle turns it on and off (on with ``"self"`` when
            none was given); the closest pairs are drawn with their distances while it is on.
        allow_origins: web origins (``scheme://host[:port]``) whose pages may connect besides
            the viewer's own; ``any_origin`` lets every page connect. By default a websocket
            handshake from another site's page is refused (:mod:`treeik.viewer.guard`).
        scenario_panel: show the scenario play / pause panel.
        expand_frames: open each frame's folder in the GUI; False puts them, closed, in one
            closed folder (default: open with up to 5 frames).
        options: all of the above but ``model`` and ``frames`` as one :class:`DragOptions`;
            the keywords given override its fields.

    Use ``start()`` / ``stop()`` or ``with DragApp(...) as app:``; nothing blocks except
    :meth:`wait`, which :meth:`stop` ends. The shared state is :attr:`state`.
    """

    def __init__(
        self,
        model: RobotModel | str | Path,
        frames: Sequence[str] | None = None,
        *,
        options: DragOptions | None = None,
        **keywords: Any,
    ):
        o = DragOptions.build(options, **keywords)
        solver, backend, host, port, rate = o.solver, o.backend, o.host, o.port, o.rate
        ghost, position_cost, orientation_cost = o.ghost, o.position_cost, o.orientation_cost
        publish_rate, gizmo_scale, scenario, collision = (
            o.publish_rate, o.gizmo_scale, o.scenario, o.collision
        )  # fmt: skip
        allow_origins, any_origin = o.allow_origins, o.any_origin
        scenario_panel, expand_frames = o.scenario_panel, o.expand_frames
        self.model = model if isinstance(model, RobotModel) else load_model(model)
        #: The collision setting the toggle uses, and whether avoidance is on.
        self.collision_setting = "self" if collision is None else collision
        self.collision_on = collision is not None
        self.frames = list(frames) if frames else self.model.default_frames()
        if not self.frames:
            raise ViewerError(
                f"model {self.model.name!r} has no sites; pass --frames with body or geom names"
            )
        if len(set(self.frames)) != len(self.frames):
            raise ViewerError(f"--frames names a frame twice: {', '.join(self.frames)}")
        if not (math.isfinite(rate) and 1.0 <= rate <= 5000.0):
            raise ViewerError(f"rate must be between 1 and 5000 Hz, got {rate}")
        self.host, self.port = host, port
        self.allow_origins = check_origins(allow_origins)  # a bad one fails before the server
        self.any_origin = bool(any_origin)
        self.scenario_panel = scenario_panel
        self.expand_frames = len(self.frames) <= 5 if expand_frames is None else expand_frames
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self.publish_rate = float(publish_rate)
        self.gizmo_scale = gizmo_scale
        # Solvers are built up front so a bad name or backend fails before the server starts.
        driver = self._make(solver, backend)
        n_points = sum(map(is_com, self.frames))
        oc = (
            default_orientation_cost(self.model, len(self.frames) - n_points)
            if orientation_cost is None
            else float(orientation_cost)
        )
        self.state = DragState(
            self.model,
            self.frames,
            solver=driver,
            solver_name=solver,
            backend=backend,
            ghost_solver=self._ghost_solver_for(self.model) if ghost else None,
            position_cost=float(position_cost),
            orientation_cost=oc,
        )
        self.scenario_path = "" if scenario is None else str(scenario)
        if scenario is not None:  # a bad file fails now (file, key, reason), not at play time
            from treeik.scenario import load_scenario

            check_scenario_model(load_scenario(scenario), self.model)
        self.viewer: Viewer | None = None
        self.ghost_scene: RobotScene | None = None
        self._gizmos: Gizmos | None = None
        self._gui: DragGui | None = None
        self._loop: IKLoop | None = None
        self._player: ScenarioPlayer | None = None
        self._closest: ClosestPairs | None = None

    # ------------------------------------------------------------------ solvers
    @staticmethod
    def _ghost_solver_for(model: RobotModel) -> Solver | None:
        """The POE ghost's solver, or None where the POE model cannot run (it refuses models
        with equality constraints or without hinge/slide joints): the ghost is then off."""
        try:
            return make_solver(GHOST_SOLVER, model)
        except TreeikError:
            return None

    def _make(self, name: str, backend: str | None) -> Solver:
        settings: dict[str, Any] = {}
        if has_backends(name) and backend is not None:
            settings["backend"] = backend
        if self.collision_on and solver_class(name).supports_tasks:
            settings["collision"] = self.collision_setting
        try:
            solver = make_solver(name, self.model, **settings)
        except TreeikError:
            raise
        except Exception as exc:  # a solver that cannot handle this model: say so in one line
            raise ViewerError(
                f"solver {name!r} cannot be built for model {self.model.name!r}: "
                f"{type(exc).__name__}: {exc} (try --solver poe-lm)"
            ) from exc
        if any(map(is_com, self.frames)) and not solver.supports_com:
            raise ViewerError(
                f"solver {name!r} cannot track the centre of mass (com); use --solver qp"
            )
        return solver

    def set_solver(self, name: str, backend: str | None = None) -> None:
        """Switch the solver driving the robot (the ghost stays POE)."""
        backend = backend if backend is not None else self.backend
        backend = backend if has_backends(name) else None
        solver = self._make(name, backend)
        self.state.set_solver(solver, name, backend)

    def set_collision(self, on: bool) -> None:
        """Collision avoidance on or off: the driving solver is rebuilt with or without it.

        Raises:
            SolverError: the setting does not fit the model (e.g. no pair can collide); the
                avoidance then stays as it was.
        """
        before = self.collision_on
        self.collision_on = bool(on)
        try:
            self.set_solver(self.solver_name)
        except TreeikError:
            self.collision_on = before
            raise

    # ------------------------------------------------------------------ state, read
    @property
    def lock(self) -> Any:
        return self.state.lock

    @property
    def controls(self) -> dict[str, FrameControl]:
        return self.state.controls

    @property
    def q(self) -> np.ndarray:
        with self.state.lock:
            return self.state.q.copy()

    @property
    def q_ghost(self) -> np.ndarray:
        with self.state.lock:
            return self.state.q_ghost.copy()

    @property
    def targets(self) -> dict[str, np.ndarray]:
        """``{frame: T_world_target}`` (copies)."""
        return self.state.targets()

    def ee_poses(self, ghost: bool = False) -> dict[str, np.ndarray]:
        """End-effector poses at the robot's (or the ghost's) current configuration."""
        return self.state.ee_poses(ghost)

    def errors(self, ghost: bool = False) -> dict[str, PoseError]:
        """Per-frame distance of the robot (or ghost) from its target."""
        return self.state.errors(ghost)

    status = _figure("status", "The last event (a drag, a switch, a rejected input).")
    ticks = _figure("ticks", "IK loop ticks so far.")
    step_errors = _figure("step_errors", "Ticks whose solver step raised.")
    failed_ticks = _figure("failed_ticks", "Ticks whose solver reported a failed step.")
    ignored_updates = _figure("ignored_updates", "Gizmo updates that were not finite poses.")
    loop_rate = _figure("loop_rate", "Measured IK loop rate [Hz] (over 0.5 s).")
    publishes = _figure("publishes", "Pose publications sent.")
    solver_name = _figure("solver_name", "The solver driving the robot.")
    backend = _figure("backend", "The QP backend asked for (None: the solver's choice).")
    ghost_enabled = _figure("ghost_enabled", "Whether the POE ghost steps and shows.")
    play_time = _figure("play_time", "Sample time of the scenario being played [s].")
    scenario_state = _figure("scenario_state", "The playback read-out.")
    playing = _figure("playing", "Whether a scenario is playing.")
    _ghost_solver = _figure("ghost_solver", "The POE ghost's solver, or None.")

    @property
    def status_text(self) -> str:
        """The status read-out: the last event and the solver's failed ticks."""
        return self.state.status_text()

    @property
    def gizmos(self) -> dict[str, viser.TransformControlsHandle]:
        return self._gizmos.handles if self._gizmos is not None else {}

    @property
    def gizmo_callbacks(self) -> dict[str, Callable[[viser.TransformControlsEvent], None]]:
        """The synchronous halves of the gizmo callbacks (tests drive them directly)."""
        return self._gizmos.callbacks if self._gizmos is not None else {}

    @property
    def gui(self) -> dict[str, Any]:
        """The GUI's viser handles by key (``solver``, ``status``, ``<frame>.error``, ...)."""
        return self._gui.elements if self._gui is not None else {}

    # ------------------------------------------------------------------ state, write
    def set_target(
        self, frame: str, position: Iterable[float], wxyz: Iterable[float] | None = None
    ) -> None:
        """Move one frame's target (and its gizmo); ``wxyz`` None keeps the orientation."""
        self.state.control(frame)  # ViewerError for a frame that is not dragged
        T = self.state.targets()[frame]
        T[:3, 3] = np.asarray(list(position), dtype=float)
        if wxyz is not None:
            T[:3, :3] = pose_matrix(T[:3, 3], wxyz)[:3, :3]
        self._move_gizmo(frame, self.state.set_target(frame, T))

    def set_costs(
        self,
        frame: str,
        position: float | None = None,
        orientation: float | None = None,
        enabled: bool | None = None,
    ) -> None:
        """Change one frame's task: costs [cost]/[m], [cost]/[rad], or whether it is active."""
        self.state.set_costs(frame, position, orientation, enabled)
        if self._gui is not None:
            self._gui.sync_frame(frame)

    def reset_home(self) -> None:
        """Robot and ghost to the home configuration, targets to the home poses."""
        home = self.state.reset_home()
        if self._gizmos is not None:
            self._gizmos.move_all(home)
        self._show_status()

    def snap_targets(self) -> None:
        """Targets (and gizmos) to the end-effectors' current poses: the robot stops pulling."""
        poses = self.state.snap_targets()
        if self._gizmos is not None and self.viewer is not None:
            self._gizmos.move_all(poses)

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
            with self.state.lock:
                names = list(frames or [f for f, c in self.controls.items() if c.enabled])
            errs = self.errors(ghost)
            if all(errs[f].position <= tol_pos for f in names):
                return True
            if time.perf_counter() > deadline or not self.running:
                return False
            time.sleep(0.01)

    def _move_gizmo(self, frame: str, T: np.ndarray) -> None:
        if self._gizmos is not None:
            self._gizmos.move(frame, T)

    def _show_status(self) -> None:
        if self._gui is not None:
            self._gui.show_status()

    # ------------------------------------------------------------------ scenario playback
    def play_scenario(self, scenario: Any, speed: float = 1.0) -> None:
        """Play a scenario live: a file path, a bundled name or a loaded
        :class:`~treeik.scenario.Scenario`.

        The runner tracks it with the GUI's solver in a thread, paced to ``speed`` × real time;
        the robot shows the runner's configurations, the gizmos its targets, and the POE ghost
        tracks the same targets. Afterwards the targets snap to the final poses.

        Raises:
            ScenarioError: the file is malformed. ViewerError: it is for another model, or a
            scenario is already playing.
        """
        if self._player is None:
            raise ViewerError("start the viewer before playing a scenario")
        self._player.play(scenario, speed)

    def pause_scenario(self, paused: bool | None = None) -> None:
        """Pause (``True``), resume (``False``) or toggle (``None``) the playing scenario."""
        if self._player is not None:
            self._player.pause(paused)

    def stop_scenario(self, wait: bool = True) -> None:
        if self._player is not None:
            self._player.stop(wait)

    def _play_or_pause(self, path: str, speed: float) -> None:
        """The GUI's Play / pause button: errors go to the scenario read-out."""
        try:
            if self.playing:
                self.pause_scenario()
            else:
                self.play_scenario(path, speed)
        except TreeikError as exc:
            self.state.set_scenario_state(str(exc))
        except OSError as exc:
            self.state.set_scenario_state(f"cannot read scenario: {exc}")
        except Exception as exc:  # anything a typed path can do (a RecursionError): one line
            text = " ".join(f"{type(exc).__name__}: {exc}".split())
            self.state.set_scenario_state(f"cannot load scenario {path!r:.80}: {text:.160}")

    # ------------------------------------------------------------------ GUI actions
    def _gui_set_solver(self, name: str, backend: str | None) -> None:
        try:
            self.set_solver(name, backend)
            self.state.set_status(f"solver {name}")
        except TreeikError as exc:
            self.state.set_status(str(exc))

    def _gui_set_costs(self, frame: str, position: float, orientation: float, on: bool) -> None:
        self.state.set_costs(frame, position, orientation, on)

    def _gui_set_collision(self, on: bool) -> None:
        try:
            self.set_collision(on)
            self.state.set_status(f"collision avoidance {'on' if self.collision_on else 'off'}")
        except TreeikError as exc:
            self.state.set_status(str(exc))
        if self._gui is not None:
            self._gui.elements["collision"].value = self.collision_on

    @property
    def closest_pairs(self) -> list[tuple[str, str, float]]:
        """The pairs drawn as closest: (geom a, geom b, distance [m]), closest first."""
        return list(self._closest.shown) if self._closest is not None else []

    def _gui_set_ghost(self, enabled: bool) -> None:
        self.state.set_ghost(enabled)
        if self.ghost_scene is not None:
            self.ghost_scene.set_visible(self.ghost_enabled)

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
            allow_origins=self.allow_origins,
            any_origin=self.any_origin,
        )
        try:
            self._build()
        except BaseException:
            self.viewer.close()
            self.viewer = None
            raise
        return self.url

    def _build(self) -> None:
        assert self.viewer is not None
        server, state = self.viewer.server, self.state
        if state.ghost_solver is not None:
            self.ghost_scene = RobotScene(
                server,
                self.model,
                root="/ghost",
                opacity=GHOST_OPACITY,
                tint=GHOST_COLOR,
                static=False,
            )
            self.ghost_scene.update_q(self.q_ghost)
            self.ghost_scene.set_visible(self.ghost_enabled)
        scale = self.gizmo_scale or max(0.16 * self.viewer.radius, 0.05)
        self._gizmos = Gizmos(server, state, scale)
        actions = GuiActions(
            set_solver=self._gui_set_solver,
            set_costs=self._gui_set_costs,
            set_ghost=self._gui_set_ghost,
            reset_home=self.reset_home,
            snap_targets=self.snap_targets,
            play_or_pause=self._play_or_pause,
            stop_scenario=lambda: self.stop_scenario(wait=False),
            set_collision=self._gui_set_collision,
        )
        self._gui = DragGui(
            server,
            state,
            actions,
            self.scenario_path,
            scenario_panel=self.scenario_panel,
            expand_frames=self.expand_frames,
        )
        self._player = ScenarioPlayer(state, self.viewer, self._gizmos.move_all, self.snap_targets)
        self._closest = ClosestPairs(server, self.model)
        publisher = Publisher(state, self.viewer, self.ghost_scene, self._closest)
        self._loop = IKLoop(
            state, self.rate, self.publish_rate, publisher.publish, self._gui.refresh
        )
        self._loop.start()

    def stop(self) -> None:
        """Stop the IK loop and the server; safe to call twice or from a callback."""
        if self._player is not None:
            self._player.stop()
        if self._loop is not None:
            self._loop.stop()
        if self.viewer is not None:
            self.viewer.close()
            self.viewer = None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`stop` (or ``timeout`` [s]); True if stopped."""
        if self._loop is None:
            return True
        return self._loop.stopped.wait(timeout)

    @property
    def running(self) -> bool:
        return self._loop is not None and self._loop.running

    @property
    def _thread(self) -> Any:
        """The IK loop's thread (None when stopped)."""
        return self._loop.thread if self._loop is not None else None

    def __enter__(self) -> DragApp:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def warning(self) -> str | None:
        return network_warning(self.host)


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
