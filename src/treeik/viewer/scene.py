"""Any MJCF model in a viser scene: geoms, body poses, frame axes, paths and traces.

One viser frame per body that has visible geoms, named ``<root>/<body>`` and posed in the world
from ``data.xpos`` / ``data.xquat``; the body's geoms are its children at ``geom_pos`` /
``geom_quat``. :meth:`RobotScene.update` sends one tick's poses in one ``server.atomic()`` block,
so a client never draws half a tick. :class:`Viewer` bundles a server, the robot, end-effector and
target axes, desired paths and actual traces: the API the scenario runner streams through.

Units: metres, radians; quaternions (w, x, y, z).

The parts live in :mod:`~treeik.viewer.server` (the server), :mod:`~treeik.viewer.meshes`
(geoms, :class:`RobotScene`) and :mod:`~treeik.viewer.overlays` (axes, paths, traces, closest
pairs); their names are re-exported here, where they have always been imported from.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import mujoco
import numpy as np
import viser

from treeik.errors import ViewerError
from treeik.model import RobotModel
from treeik.viewer.meshes import (
    DEFAULT_GROUPS,
    GT,
    RobotScene,
    capsule_mesh,
    geom_rgba,
    hfield_mesh,
    mesh_arrays,
    pose_of,
    resolve_frame,
    robot_bounds,
    safe_name,
    set_initial_camera,
)
from treeik.viewer.overlays import (
    PATH_COLOR,
    TARGET_COLOR,
    TRACE_COLOR,
    ClosestPairs,
    Trace,
    add_axes,
    add_path,
    set_pose,
)
from treeik.viewer.server import (
    LOOPBACK_HOSTS,
    network_warning,
    open_server,
    print_start,
    server_url,
    stop_server,
)

__all__ = [
    "DEFAULT_GROUPS",
    "GT",
    "LOOPBACK_HOSTS",
    "PATH_COLOR",
    "TARGET_COLOR",
    "TRACE_COLOR",
    "ClosestPairs",
    "Pacer",
    "PlaybackStoppedError",
    "RobotScene",
    "Trace",
    "Viewer",
    "add_axes",
    "add_path",
    "capsule_mesh",
    "geom_rgba",
    "hfield_mesh",
    "mesh_arrays",
    "network_warning",
    "open_server",
    "pose_of",
    "print_start",
    "resolve_frame",
    "robot_bounds",
    "safe_name",
    "server_url",
    "set_initial_camera",
    "set_pose",
    "stop_server",
]


# ---------------------------------------------------------------------------- playback
class PlaybackStoppedError(Exception):
    """Raised from a tick callback to end a run early (the user pressed stop)."""


class Pacer:
    """Holds a scenario's samples back to wall-clock time, with pause and stop.

    Args:
        speed: playback speed, 1 = real time.
        paused: while set, :meth:`wait_until` blocks and the pause does not count as run time.
        stopped: once set, :meth:`wait_until` raises :class:`PlaybackStoppedError`.
    """

    def __init__(
        self,
        speed: float = 1.0,
        paused: threading.Event | None = None,
        stopped: threading.Event | None = None,
    ):
        if not (math.isfinite(speed) and speed > 0):
            raise ViewerError(f"speed must be a finite number > 0, got {speed}")
        self.speed = float(speed)
        self.paused = paused or threading.Event()
        self.stopped = stopped or threading.Event()
        self._t0: float | None = None  # wall time of sample time 0

    def wait_until(self, t: float) -> None:
        """Return when sample time ``t`` [s] is due."""
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = now - t / self.speed
        while True:
            if self.stopped.is_set():
                raise PlaybackStoppedError
            if self.paused.is_set():
                start = time.perf_counter()
                while self.paused.is_set() and not self.stopped.is_set():
                    self.stopped.wait(0.05)
                self._t0 += time.perf_counter() - start
                continue
            delay = self._t0 + t / self.speed - time.perf_counter()
            if delay <= 0:
                return
            # Short sleeps so pause and stop take effect within 50 ms.
            self.stopped.wait(min(delay, 0.05))


# ---------------------------------------------------------------------------- viewer
class Viewer:
    """A viser server showing one robot, its end-effector frames, targets, paths and traces.

    The scenario runner's per-tick callback calls :meth:`show`; :meth:`set_path` draws a desired
    path once. Thread-safe: :meth:`show` may run in any thread.

    Args:
        model: the robot.
        frames: end-effector frame specs (default: every site).
        host: address to listen on; ``127.0.0.1`` keeps the page local.
        port: TCP port, ``0`` for any free one.
        traces: draw each end-effector's actual path (toggle later with ``tracing``).
        server: reuse a running server instead of opening one (it is then not stopped by
            :meth:`close`).
        allow_origins: web origins (``scheme://host[:port]``) accepted besides the viewer's own
            page; ``any_origin`` accepts every one (see :mod:`treeik.viewer.guard`).
    """

    def __init__(
        self,
        model: RobotModel,
        frames: Sequence[str] | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        traces: bool = True,
        server: viser.ViserServer | None = None,
        publish_rate: float = 60.0,
        allow_origins: Sequence[str] = (),
        any_origin: bool = False,
    ):
        self.model = model
        self.frames = list(frames) if frames is not None else model.default_frames()
        self._resolved = [resolve_frame(model, f) for f in self.frames]
        self._own_server = server is None
        self.server = (
            open_server(host, port, allow_origins=allow_origins, any_origin=any_origin)
            if server is None
            else server
        )
        self._lock = threading.Lock()
        self.publish_rate = publish_rate
        self._last_publish = -math.inf
        try:
            self.radius = set_initial_camera(self.server, model)
            self.marker = max(0.08 * self.radius, 0.02)
            self.robot = RobotScene(self.server, model)
            data = self.robot.update_q(model.home_q())
            self.ee_axes = {
                f: add_axes(self.server, f"/ee/{safe_name(f)}", T, self.marker)
                for f, T in self.ee_poses(data).items()
            }
            self.target_axes: dict[str, viser.FrameHandle] = {}
            self.paths: dict[str, viser.LineSegmentsHandle] = {}
            self.tracing = traces
            self.traces: dict[str, Trace] = {}
        except Exception:
            if self._own_server:
                stop_server(self.server)
            raise

    @property
    def url(self) -> str:
        return server_url(self.server)

    def ee_poses(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            f: pose_of(self.model, data, fr)
            for f, fr in zip(self.frames, self._resolved, strict=True)
        }

    def show(
        self,
        q: np.ndarray,
        targets: Mapping[str, np.ndarray] | None = None,
        *,
        force: bool = False,
        trace: bool | None = None,
    ) -> bool:
        """Show configuration ``q`` and target poses ``{frame: T_world_target}``.

        Sends at most ``publish_rate`` updates per second (clients cannot draw more); returns
        whether this call sent one. ``force`` sends regardless. ``trace`` overrides
        :attr:`tracing` for this call.
        """
        now = time.perf_counter()
        with self._lock:
            if not force and now - self._last_publish < 1.0 / self.publish_rate:
                return False
            self._last_publish = now
            data = self.robot.data
            data.qpos[:] = q
            mujoco.mj_kinematics(self.model.mj, data)
            poses = self.ee_poses(data)
            with self.server.atomic():
                self.robot.update(data)
                for f, T in poses.items():
                    set_pose(self.ee_axes[f], T)
                for f, T in (targets or {}).items():
                    if f not in self.target_axes:
                        self.target_axes[f] = add_axes(
                            self.server, f"/targets_axes/{safe_name(f)}", T, 0.6 * self.marker
                        )
                    set_pose(self.target_axes[f], T)
            if self.tracing if trace is None else trace:
                for f, T in poses.items():
                    if f not in self.traces:
                        self.traces[f] = Trace(self.server, f"/traces/{safe_name(f)}")
                    self.traces[f].add(T[:3, 3])
                    if force:
                        self.traces[f].draw(force=True)
            return True

    def set_path(
        self, frame: str, points: np.ndarray, color: tuple[int, int, int] = PATH_COLOR
    ) -> None:
        """Draw ``frame``'s desired path, a polyline through ``points`` (N×3) [m]."""
        with self._lock:
            if frame in self.paths:
                self.paths[frame].remove()
            self.paths[frame] = add_path(self.server, f"/paths/{safe_name(frame)}", points, color)

    def draw_scenario(self, scenario: Any, samples: int = 400) -> None:
        """Draw each moving frame's desired path of a :class:`~treeik.scenario.Scenario`."""
        times = np.linspace(0.0, float(scenario.duration), samples)
        for f, traj in scenario.trajectories().items():
            pts = np.array([traj.sample(float(t)).T_world_target[:3, 3] for t in times])
            if float(np.max(np.ptp(pts, axis=0))) > 1e-9:  # a held frame has no path to draw
                self.set_path(f, pts)

    def tick_callback(
        self,
        speed: float = 1.0,
        duration: float | None = None,
        pacer: Pacer | None = None,
    ) -> Callable[[float, np.ndarray, Sequence[Any]], None]:
        """A runner ``on_tick`` that shows each sample at its time (``speed`` × real time).

        ``duration`` [s]: the sample at that time is always sent, so the last pose is shown.
        """
        pacer = pacer or Pacer(speed)

        def on_tick(t: float, q: np.ndarray, targets: Sequence[Any]) -> None:
            pacer.wait_until(t)
            last = duration is not None and t >= duration - 1e-9
            self.show(q, {tg.frame: tg.T_world_target for tg in targets}, force=last)

        return on_tick

    def wait_for_client(self, timeout: float | None = None, poll: float = 0.05) -> bool:
        """Block until a client is connected (registered), or ``timeout`` [s]; True if one is.

        viser registers a client once it has sent its first camera message, which a browser
        does as soon as it has loaded the page.
        """
        deadline = None if timeout is None else time.perf_counter() + timeout
        while not self.server.get_clients():
            if deadline is not None and time.perf_counter() >= deadline:
                return False
            time.sleep(poll)
        return True

    def clear_traces(self) -> None:
        with self._lock:
            for t in self.traces.values():
                t.clear()

    def close(self) -> None:
        """Stop the server if this viewer opened it."""
        if self._own_server:
            stop_server(self.server)

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
