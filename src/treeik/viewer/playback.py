"""Scenario playback inside the drag viewer: the runner drives the robot, paced to wall time.

:class:`ScenarioPlayer` runs :func:`treeik.runner.run` in a thread with the state's solver; each
sample, held back by a :class:`~treeik.viewer.scene.Pacer` to ``speed`` × real time, is written
into the :class:`~treeik.viewer.state.DragState` (the robot's configuration and the targets),
and the gizmos follow at the browser's drag rate. While it plays the IK loop steps only the
ghost. At the end the targets snap to the final poses and live dragging resumes.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from treeik.errors import ViewerError
from treeik.model import RobotModel
from treeik.solvers.base import Target
from treeik.solvers.registry import has_backends
from treeik.viewer.scene import Pacer, PlaybackStoppedError, Viewer
from treeik.viewer.state import DragState

GIZMO_PERIOD = 0.05  # [s] the browser sends drags at 20 Hz; move gizmos no faster


def same_model(a: RobotModel, b: RobotModel) -> bool:
    """Same kinematics as far as the viewer cares: joints and frames by name and size."""
    if a.path is not None and a.path == b.path:
        return True
    return (
        a.nq == b.nq
        and a.joint_names() == b.joint_names()
        and a.names("body") == b.names("body")
        and a.site_names() == b.site_names()
    )


def check_scenario_model(sc: Any, model: RobotModel) -> None:
    """:class:`ViewerError` unless scenario ``sc`` is for ``model``."""
    if not same_model(sc.model, model):
        raise ViewerError(
            f"scenario {sc.name!r} is for model {sc.model.name!r}; this viewer shows "
            f"{model.name!r} (start treeik drag with that model)"
        )


class ScenarioPlayer:
    """Plays, pauses and stops one scenario at a time.

    Args:
        state: where samples go.
        viewer: draws the desired paths and the traces.
        move_gizmos: puts gizmos at ``{frame: T_world_target}``.
        snap_targets: called when a run ends (targets to the robot's final poses).
    """

    def __init__(
        self,
        state: DragState,
        viewer: Viewer,
        move_gizmos: Callable[[dict[str, np.ndarray]], None],
        snap_targets: Callable[[], None],
    ):
        self.state, self.viewer = state, viewer
        self.move_gizmos, self.snap_targets = move_gizmos, snap_targets
        self.paused = threading.Event()
        self.stopped = threading.Event()
        self.thread: threading.Thread | None = None

    @property
    def playing(self) -> bool:
        with self.state.lock:
            return self.state.playing

    def play(self, scenario: Any, speed: float = 1.0) -> None:
        """Start a scenario (path or loaded :class:`~treeik.scenario.Scenario`) in a thread.

        Raises:
            ScenarioError: the file is malformed. ViewerError: it is for another model, or a
            scenario is already playing.
        """
        from treeik.scenario import load_scenario

        if self.playing:
            raise ViewerError("a scenario is already playing; stop it first")
        sc = load_scenario(scenario) if isinstance(scenario, str | Path) else scenario
        check_scenario_model(sc, self.state.model)
        pacer = Pacer(speed, self.paused, self.stopped)
        self.paused.clear()
        self.stopped.clear()
        self.viewer.clear_traces()
        self.viewer.draw_scenario(sc)
        self.state.begin_playback(sc.name)
        self.thread = threading.Thread(
            target=self._run, args=(sc, pacer), name="treeik-scenario", daemon=True
        )
        self.thread.start()

    def pause(self, paused: bool | None = None) -> None:
        """Pause (``True``), resume (``False``) or toggle (``None``) the playing scenario."""
        if not self.playing:
            return
        paused = not self.paused.is_set() if paused is None else paused
        if paused:
            self.paused.set()
            with self.state.lock:
                t = self.state.play_time
            self.state.set_scenario_state(f"paused at t = {t:.2f} s")
        else:
            self.paused.clear()
            self.state.set_scenario_state("playing")

    def stop(self, wait: bool = True) -> None:
        self.stopped.set()
        thread = self.thread
        if wait and thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5)

    def _run(self, sc: Any, pacer: Pacer) -> None:
        from treeik import runner

        last_gizmo = -math.inf

        def on_tick(t: float, q: np.ndarray, targets: Sequence[Target]) -> None:
            nonlocal last_gizmo
            pacer.wait_until(t)
            moved = self.state.playback_sample(t, q, targets)
            now = time.perf_counter()
            if now - last_gizmo >= GIZMO_PERIOD or t >= sc.duration - 1e-9:
                last_gizmo = now
                self.move_gizmos(moved)

        with self.state.lock:
            name, backend = self.state.solver_name, self.state.backend
        final = "failed"
        try:
            result = runner.run(
                sc, solver=name, backend=backend if has_backends(name) else None, on_tick=on_tick
            )
            verdict = "tolerance met" if result.passed else "tolerance NOT met"
            final = f"done {sc.name} ({name}): {verdict}"
        except PlaybackStoppedError:
            with self.state.lock:
                final = f"stopped at t = {self.state.play_time:.2f} s"
        except Exception as exc:  # shown in the GUI; the viewer keeps running
            final = f"failed: {type(exc).__name__}: {exc}"
        finally:
            self.state.end_playback(final)
            self.snap_targets()
