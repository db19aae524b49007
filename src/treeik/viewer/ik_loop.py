"""The drag viewer's IK loop: a thread stepping the solvers at a fixed rate, publishing poses.

Each tick takes a :class:`~treeik.viewer.state.TickInput` snapshot of the state, runs one
``solver.step`` (and the ghost's) outside the lock, and commits the result with the solver's
``last_status``: a tick whose QP failed returns its input, and the state counts it. Between ticks
the loop publishes moved configurations to the scene (at most ``publish_rate``) and refreshes
the GUI's read-outs (``READOUT_RATE``). The loop runs on deadlines: after a slow tick it skips
rather than bursts.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from treeik.viewer.scene import ClosestPairs, RobotScene, Viewer
from treeik.viewer.state import OK, DragState

READOUT_RATE = 5.0  # GUI read-outs refreshed [Hz]
# Publishing is skipped when no joint moved more than this [rad or m]: a converged robot sends
# nothing, so the first pose update after a drag marks the robot's reaction.
_STILL = 1e-9


def step_once(state: DragState, dt: float) -> None:
    """One IK tick: snapshot, step the solvers outside the lock, commit."""
    tick = state.tick_input()
    if tick is None:
        return
    try:
        if tick.playing:
            q_next, status = tick.q, OK
        else:
            q_next = tick.solver.step(tick.q, tick.targets, dt)
            status = str(getattr(tick.solver, "last_status", OK))
        q_ghost_next = tick.q_ghost
        if tick.ghost is not None and tick.ghost_targets:
            q_ghost_next = tick.ghost.step(tick.q_ghost, tick.ghost_targets, dt)
    except Exception as exc:  # a failing step must not kill the loop; show it instead
        state.step_failed(exc)
        return
    state.commit(tick, q_next, q_ghost_next, status)


class Publisher:
    """Sends the robot's and the ghost's configurations to the scene when they moved."""

    def __init__(
        self,
        state: DragState,
        viewer: Viewer,
        ghost_scene: RobotScene | None,
        closest: ClosestPairs | None = None,
    ):
        self.state, self.viewer, self.ghost_scene = state, viewer, ghost_scene
        self.closest = closest
        self._q: np.ndarray | None = None
        self._q_ghost: np.ndarray | None = None

    def publish(self) -> None:
        s = self.state
        with s.lock:
            q, qg = s.q.copy(), s.q_ghost.copy()
            ghost_on, tracing = s.ghost_enabled, s.tracing
            pairs = getattr(s.solver, "collision_pairs", None)
        moved = self._q is None or np.max(np.abs(q - self._q)) > _STILL
        ghost_moved = ghost_on and (
            self._q_ghost is None or np.max(np.abs(qg - self._q_ghost)) > _STILL
        )
        if self.closest is not None and pairs is None and self.closest.shown:
            self.closest.clear()  # avoidance turned off: its lines go
        if not (moved or ghost_moved):
            return
        with self.viewer.server.atomic():
            if moved:
                self.viewer.show(q, force=True, trace=tracing)
                self._q = q
                if self.closest is not None and pairs is not None:
                    self.closest.update(q, pairs.pairs, pairs.names)
            if ghost_moved and self.ghost_scene is not None:
                self.ghost_scene.update_q(qg)
                self._q_ghost = qg
        with s.lock:
            s.publishes += 1


class IKLoop:
    """The loop thread: ticks at ``rate`` [Hz], publishes at ``publish_rate``, refreshes read-outs.

    Args:
        state: the shared state it steps and writes.
        rate: ticks per second; each tick is one ``solver.step`` of ``dt = 1/rate`` [s].
        publish_rate: pose publications per second at most.
        publish: sends moved configurations to the clients.
        refresh: updates the GUI's read-outs from the state.
    """

    def __init__(
        self,
        state: DragState,
        rate: float,
        publish_rate: float,
        publish: Callable[[], None],
        refresh: Callable[[], None],
    ):
        self.state = state
        self.rate, self.publish_rate = float(rate), float(publish_rate)
        self.publish, self.refresh = publish, refresh
        self.stopped = threading.Event()
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        self.stopped.clear()
        self.thread = threading.Thread(target=self._run, name="treeik-ik-loop", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.stopped.set()
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join(timeout=5)
        self.thread = None

    @property
    def running(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def _run(self) -> None:
        state = self.state
        period, dt = 1.0 / self.rate, 1.0 / self.rate
        publish_period = 1.0 / self.publish_rate
        readout_period = 1.0 / READOUT_RATE
        now = time.perf_counter()
        next_tick, next_publish, next_readout = now, now, now
        window_start, window_ticks = now, 0
        while not self.stopped.is_set():
            step_once(state, dt)
            state.count_tick()
            window_ticks += 1
            now = time.perf_counter()
            try:
                if now >= next_publish:
                    self.publish()
                    # Keep the phase: "now + period" would round every interval up to whole
                    # ticks (60 Hz on a 200 Hz loop would become 50 Hz).
                    next_publish = max(next_publish + publish_period, now - publish_period)
                if now - window_start >= 0.5:
                    with state.lock:
                        state.loop_rate = window_ticks / (now - window_start)
                    window_start, window_ticks = now, 0
                if now >= next_readout:
                    self.refresh()
                    next_readout = now + readout_period
            except Exception as exc:  # e.g. the server stopping under us
                if self.stopped.is_set():
                    break
                state.set_status(f"viewer update failed: {exc}")
            next_tick += period
            if next_tick < now - period:
                next_tick = now  # fell behind (a slow step): skip, don't burst to catch up
            self.stopped.wait(max(0.0, next_tick - time.perf_counter()))
