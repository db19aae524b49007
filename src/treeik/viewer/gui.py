"""The drag viewer's controls: one transform gizmo per frame, and the GUI panel.

Both read :class:`~treeik.viewer.state.DragState` and never keep state of their own beyond the
viser handles. A gizmo update writes its frame's target into the state; a GUI input calls one of
the :class:`GuiActions` the app hands in (solver switch, costs, reset, snap, playback), so this
module knows nothing of the IK loop or the player. :meth:`DragGui.refresh` is the read-out
update the IK loop calls a few times a second.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from treeik.errors import TargetError, TreeikError
from treeik.model import rotation_to_wxyz
from treeik.solvers.registry import has_backends, installed_backends, solver_names
from treeik.viewer.state import DragState, client_pose


class Gizmos:
    """One transform gizmo per dragged frame, at its target (``/targets/<frame>``).

    The centre of mass gets a gizmo without rotation rings: it is a point.
    """

    def __init__(self, server: viser.ViserServer, state: DragState, scale: float):
        self.server, self.state = server, state
        self.handles: dict[str, viser.TransformControlsHandle] = {}
        # The synchronous halves of the gizmo callbacks, kept so tests can drive them directly.
        self.callbacks: dict[str, Callable[[viser.TransformControlsEvent], None]] = {}
        targets = state.targets()
        for f, c in state.controls.items():
            T = targets[f]
            h = server.scene.add_transform_controls(
                f"/targets/{f.replace('/', '_')}",
                scale=scale,
                position=T[:3, 3],
                wxyz=rotation_to_wxyz(T[:3, :3]),
                depth_test=False,
                line_width=3.0,
                disable_rotations=c.is_com,
            )
            self.handles[f] = h
            sync = self._callback(f)
            self.callbacks[f] = sync

            # async: viser runs it on its event loop, in message order, so "end" never
            # overtakes the last "update" as it could in the thread pool.
            async def on_update(event: viser.TransformControlsEvent, _cb=sync) -> None:
                _cb(event)

            h.on_update(on_update)

    def _callback(self, frame: str) -> Callable[[viser.TransformControlsEvent], None]:
        def callback(event: viser.TransformControlsEvent) -> None:
            try:
                T = client_pose(event.target.position, event.target.wxyz)
            except TargetError as exc:  # garbage from a client must not reach the IK loop
                self.move(frame, self.state.ignore_update(frame, str(exc)))
                return
            self.state.drag(frame, T, event.phase)

        return callback

    def move(self, frame: str, T: np.ndarray) -> None:
        """Put one gizmo at ``T`` (server side; sends no callback)."""
        h = self.handles.get(frame)
        if h is not None:
            _repair_pose_arrays(h)
            with self.server.atomic():
                h.position = T[:3, 3]
                h.wxyz = rotation_to_wxyz(T[:3, :3])

    def move_all(self, poses: dict[str, np.ndarray]) -> None:
        for f, T in poses.items():
            self.move(f, T)


def _repair_pose_arrays(h: viser.TransformControlsHandle) -> None:
    """Give a gizmo handle well-formed pose arrays again after a client sent garbage.

    viser stores a client's gizmo pose as sent (``np.array(message.position)``: any shape, any
    dtype) before the callback can reject it, and its setters then write *into* that array, so
    ``h.position = p`` fails forever after one bad update. viser has no public way to replace
    the arrays; NaN makes the next assignment differ from them, so it is always sent.
    """
    impl = h._impl
    for name, n in (("position", 3), ("wxyz", 4)):
        a = getattr(impl, name)
        if not (isinstance(a, np.ndarray) and a.shape == (n,) and a.dtype == np.float64):
            setattr(impl, name, np.full(n, np.nan))


@dataclass(frozen=True)
class GuiActions:
    """What the GUI's inputs do; the app supplies them."""

    set_solver: Callable[[str, str | None], None]
    set_costs: Callable[[str, float, float, bool], None]
    set_ghost: Callable[[bool], None]
    reset_home: Callable[[], None]
    snap_targets: Callable[[], None]
    play_or_pause: Callable[[str, float], None]
    stop_scenario: Callable[[], None]
    set_collision: Callable[[bool], None]


class DragGui:
    """The GUI panel: solver and backend, status, ghost, reset, snap, playback, per-frame tasks.

    ``elements`` maps keys (``solver``, ``status``, ``rate``, ``<frame>.error``, ...) to viser
    handles.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        state: DragState,
        actions: GuiActions,
        scenario_path: str = "",
        *,
        scenario_panel: bool = True,
        expand_frames: bool = True,
    ):
        self.server, self.state, self.actions = server, state, actions
        self.elements: dict[str, Any] = {}
        self._build_ik(scenario_path, scenario_panel)
        if expand_frames:
            for f in state.frames:
                self._build_frame(f)
        else:  # many frames: one closed folder of closed folders, not a screen of them
            with server.gui.add_folder(
                f"frame tasks ({len(state.frames)})", expand_by_default=False
            ):
                for f in state.frames:
                    self._build_frame(f, expand=False)

    def _build_ik(self, scenario_path: str, scenario_panel: bool) -> None:
        gui, g, s = self.server.gui, self.elements, self.state
        with s.lock:
            solver_name, backend = s.solver_name, s.backend or getattr(s.solver, "backend", None)
            ghost_on, has_ghost = s.ghost_enabled, s.ghost_solver is not None
            collision_on = getattr(s.solver, "collision_pairs", None) is not None
        with gui.add_folder("IK"):
            g["solver"] = gui.add_dropdown(
                "solver", solver_names(), initial_value=solver_name, hint="drives the robot"
            )
            backends = installed_backends()
            if backend not in backends and backends:
                backend = backends[0]
            g["backend"] = gui.add_dropdown(
                "QP backend",
                backends or ["(none)"],
                initial_value=backend or "(none)",
                disabled=not has_backends(solver_name) or not backends,
            )
            g["rate"] = gui.add_number("IK loop [Hz]", 0.0, disabled=True, step=0.1)
            g["status"] = gui.add_text("status", s.status_text(), disabled=True)
            g["ghost"] = gui.add_checkbox(
                "POE ghost",
                ghost_on,
                disabled=not has_ghost,
                hint="translucent robot: the POE Newton baseline on the same targets",
            )
            g["collision"] = gui.add_checkbox(
                "collision avoidance",
                collision_on,
                hint="qp: keep geom pairs apart (closest pairs drawn in red, with distances)",
            )
            g["reset"] = gui.add_button("Reset to home")
            g["snap"] = gui.add_button("Snap targets to end-effectors")

        with gui.add_folder(
            "scenario", expand_by_default=bool(scenario_path), visible=scenario_panel
        ):
            g["scenario"] = gui.add_text("scenario file", scenario_path)
            g["speed"] = gui.add_slider(
                "speed", min=0.1, max=5.0, step=0.1, initial_value=1.0, hint="× real time"
            )
            g["play"] = gui.add_button("Play / pause scenario")
            g["stop_play"] = gui.add_button("Stop scenario")
            g["scenario_state"] = gui.add_text("scenario status", s.scenario_state, disabled=True)

        a = self.actions

        def on_play(_: Any) -> None:
            a.play_or_pause(g["scenario"].value.strip(), float(g["speed"].value))
            g["scenario_state"].value = s.scenario_state

        def on_solver(_: Any) -> None:
            name = g["solver"].value
            a.set_solver(name, g["backend"].value if has_backends(name) else None)
            g["backend"].disabled = not has_backends(name)
            self.show_status()

        g["play"].on_click(on_play)
        g["stop_play"].on_click(lambda _: a.stop_scenario())
        g["solver"].on_update(on_solver)
        g["backend"].on_update(on_solver)
        g["ghost"].on_update(lambda _: a.set_ghost(bool(g["ghost"].value)))
        g["collision"].on_update(lambda _: a.set_collision(bool(g["collision"].value)))
        g["reset"].on_click(lambda _: a.reset_home())
        g["snap"].on_click(lambda _: a.snap_targets())

    def _build_frame(self, f: str, expand: bool = True) -> None:
        gui, g = self.server.gui, self.elements
        with self.state.lock:
            c = self.state.controls[f]
            enabled, pc, oc, com = c.enabled, c.position_cost, c.orientation_cost, c.is_com
        with gui.add_folder(f"frame {f}", expand_by_default=expand):
            g[f"{f}.enabled"] = gui.add_checkbox(f"{f} enabled", enabled)
            g[f"{f}.position_cost"] = gui.add_slider(
                f"{f} position cost",
                min=0.0,
                max=10.0,
                step=0.05,
                initial_value=pc,
                hint="[cost]/[m]",
            )
            g[f"{f}.orientation_cost"] = gui.add_slider(
                f"{f} orientation cost",
                min=0.0,
                max=10.0,
                step=0.05,
                initial_value=oc,
                hint="the centre of mass is a point" if com else "[cost]/[rad]; 0 = position only",
                disabled=com,
            )
            g[f"{f}.error"] = gui.add_text(f"{f} error", "", disabled=True)
            g[f"{f}.ghost_error"] = gui.add_text(f"{f} POE error", "", disabled=True)

        def on_task(_: Any) -> None:
            try:
                self.actions.set_costs(
                    f,
                    float(g[f"{f}.position_cost"].value),
                    float(g[f"{f}.orientation_cost"].value),
                    bool(g[f"{f}.enabled"].value),
                )
            except TreeikError as exc:
                self.state.set_status(str(exc))
                self.show_status()

        for key in ("enabled", "position_cost", "orientation_cost"):
            g[f"{f}.{key}"].on_update(on_task)

    def sync_frame(self, frame: str) -> None:
        """Show API-made task changes in the GUI (no-op for unchanged values)."""
        g = self.elements
        with self.state.lock:
            c = self.state.controls[frame]
            values = (c.enabled, c.position_cost, c.orientation_cost)
        g[f"{frame}.enabled"].value = values[0]
        g[f"{frame}.position_cost"].value = values[1]
        g[f"{frame}.orientation_cost"].value = values[2]

    def show_status(self) -> None:
        self.elements["status"].value = self.state.status_text()

    def refresh(self) -> None:
        """The read-outs: loop rate, status, scenario state, per-frame errors."""
        g, s = self.elements, self.state
        errs = s.errors()
        with s.lock:
            ghost_on, rate, scenario_state = s.ghost_enabled, s.loop_rate, s.scenario_state
            coms = {f for f, c in s.controls.items() if c.is_com}
            costs = {f: (c.position_cost, c.orientation_cost) for f, c in s.controls.items()}
        gerrs = s.errors(ghost=True) if ghost_on else {}
        with self.server.atomic():
            g["rate"].value = round(rate, 1)
            g["scenario_state"].value = scenario_state
            g["status"].value = s.status_text()
            for f in s.frames:
                g[f"{f}.error"].value = _error_text(errs[f], f in coms, costs[f])
                if f in coms and ghost_on:
                    g[f"{f}.ghost_error"].value = "(the POE ghost has no CoM task)"
                elif f in gerrs:
                    g[f"{f}.ghost_error"].value = _error_text(gerrs[f], f in coms, costs[f])
                else:
                    g[f"{f}.ghost_error"].value = "(ghost off)"


def _error_text(e: Any, point: bool, costs: tuple[float, float] = (1.0, 1.0)) -> str:
    """A frame's error read-out; a component whose cost is 0 is no goal, so no error is shown
    for it (a distance there would read as a miss the solver never tried to close)."""
    position = f"{e.position:.2e} m" if costs[0] > 0 else "position free (cost 0)"
    if point:
        return position
    rotation = f"{e.rotation:.2e} rad" if costs[1] > 0 else "rotation free (cost 0)"
    return f"{position}, {rotation}"
