"""A retargeted clip in the browser: source skeleton and robot, a timeline, and edits.

:class:`MotionApp` shows a :class:`~treeik.retarget.edits.Clip` (``motion.npz``): the robot
plays the clip's configurations, the scaled source keypoints it aimed at are drawn beside it
(spheres and bones, shifted along y, or overlaid with a checkbox), and a "Motion" panel holds
the timeline: play / pause, a frame slider to scrub, speed (0.25×–4×), loop.

Editing reuses the drag viewer (:class:`~treeik.viewer.drag.DragApp`, one gizmo per mapped
frame): while the clip is shown the robot is held at the current frame (the drag loop's
playback mode), a gizmo's drag start hands the robot to the live IK loop, which pulls it, and
the release re-solves the clip around the current time with
:class:`~treeik.retarget.edits.EditSolver` (blend window, the retargeting QP). "Save" writes
``motion_edited.npz`` and ``motion_edited.json`` beside the clip
(:func:`~treeik.retarget.edits.save_edited`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser

from treeik.errors import TreeikError, ViewerError
from treeik.model import RobotModel
from treeik.retarget.edits import (
    DEFAULT_WINDOW_S,
    Clip,
    Edit,
    EditSolver,
    save_edited,
)
from treeik.solvers.base import Target
from treeik.viewer.drag import DragApp

__all__ = ["NO_GIZMO", "SPEEDS", "MotionApp", "skeleton_parents", "summary_lines"]

SPEEDS = (0.25, 4.0)  # playback speed range [× real time]
SHOW_RATE = 30.0  # timeline frames shown per second at most while playing [Hz]
SOURCE_COLOR = (255, 140, 40)
NO_GIZMO = "(none)"
MOTION_PHASE = "motion"  # the drag state's playback name while the clip holds the robot


def skeleton_parents(model: RobotModel, frames: list[str]) -> np.ndarray:
    """Parent keypoint of each keypoint for drawing bones (-1: none), from the robot's body
    tree: the first keypoint on the nearest mapped ancestor body; a second keypoint on one
    body (heel and toe) hangs from the first."""
    mj = model.mj
    bodies = [model.frame_body(f) for f in frames]
    first: dict[int, int] = {}
    for k, b in enumerate(bodies):
        first.setdefault(b, k)
    parents = np.full(len(frames), -1, dtype=int)
    for k, b in enumerate(bodies):
        if first[b] != k:
            parents[k] = first[b]
            continue
        p = int(mj.body_parentid[b])
        while p > 0 and p not in first:
            p = int(mj.body_parentid[p])
        parents[k] = first.get(p, -1) if p > 0 else -1
    return parents


class MotionApp:
    """The viewer behind ``treeik retarget --viz`` and ``treeik drag --motion``.

    Args:
        model: the robot the clip was retargeted onto.
        clip: the clip; checked against ``model``.
        out_dir: where "Save" writes (default: the clip's folder, else the working folder).
        host, port: where the server listens (loopback by default; port 0: any free one).
        side_offset: y shift of the source skeleton [m] (default from the clip's extent).
        window_s: initial half-width of an edit's blend window [s].
        rate: the live drag loop's rate [Hz].
        gizmo_scale: size of the gizmos [m].
        gizmo: the mapped frame whose gizmo shows first (default: a hand if one is mapped;
            ``NO_GIZMO``: none); the panel's "gizmo on" picks another.
        allow_origins, any_origin: web pages besides the viewer's own that may connect (see
            :class:`~treeik.viewer.drag.DragApp`).

    Use ``start()`` / ``stop()`` or ``with``; :meth:`wait` blocks until :meth:`stop`.
    """

    def __init__(
        self,
        model: RobotModel,
        clip: Clip,
        *,
        out_dir: str | Path | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        side_offset: float | None = None,
        window_s: float = DEFAULT_WINDOW_S,
        rate: float = 200.0,
        gizmo_scale: float = 0.2,
        gizmo: str | None = None,
        allow_origins: Sequence[str] = (),
        any_origin: bool = False,
    ):
        clip.check_model(model)
        self.model, self.clip = model, clip
        self.out_dir = Path(out_dir) if out_dir else (clip.path.parent if clip.path else Path())
        self.app = DragApp(
            model,
            clip.mapped_frames,
            solver="qp",
            host=host,
            port=port,
            rate=rate,
            ghost=False,
            orientation_cost=0.0,
            gizmo_scale=gizmo_scale,
            allow_origins=allow_origins,
            any_origin=any_origin,
            # The first screen: the Motion and IK folders; a scenario has no place here.
            scenario_panel=False,
            expand_frames=False,
        )
        self.editor = EditSolver(model, clip.fps, clip.mapped_frames)
        self.parents = skeleton_parents(model, clip.frame_names)
        if side_offset is None:  # clear of the robot: the clip's widest lateral spread, ≥ 0.8 m
            spread = np.ptp(clip.keypoints[..., 1], axis=1).max() if clip.keypoints.size else 0.0
            side_offset = max(0.8, 2.0 * float(spread))
        self.side_offset = float(side_offset)
        hands = [f for f in clip.mapped_frames if "hand" in f.lower()]
        self.gizmo_frame = gizmo or (hands[0] if hands else clip.mapped_frames[0])
        self.lock = threading.RLock()
        self.qpos = clip.qpos.copy()
        self.edits: list[Edit] = []
        self.frame = 0
        self.playing = False
        self.speed = 1.0
        self.loop = True
        self.overlay = False
        self.window_s = float(window_s)
        self.edit_orientation = False
        self.status = "ok"
        self.editing = 0  # edits in progress (re-solves running)
        self.saved: tuple[Path, Path] | None = None
        self.gui: dict[str, Any] = {}
        self._points: viser.PointCloudHandle | None = None
        self._bones: viser.LineSegmentsHandle | None = None
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None
        self._edit_threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ read
    @property
    def url(self) -> str:
        return self.app.url

    @property
    def server(self) -> viser.ViserServer:
        return self.app.server

    @property
    def q(self) -> np.ndarray:
        """The robot's configuration as the viewer holds it (the drag state's)."""
        return self.app.q

    @property
    def n_frames(self) -> int:
        return self.clip.n_frames

    def source_points(self) -> np.ndarray:
        """The source keypoints drawn at the current frame [m] (shifted unless overlaid)."""
        with self.lock:
            shift = 0.0 if self.overlay else self.side_offset
            return self.clip.keypoints[self.frame] + np.array([0.0, shift, 0.0])

    # ------------------------------------------------------------------ timeline
    def seek(self, frame: int) -> None:
        """Show clip frame ``frame`` (clamped into the clip)."""
        i = min(max(int(frame), 0), self.n_frames - 1)
        state = self.app.state
        with self.lock:
            self.frame = i
            q = self.qpos[i].copy()
        poses = state.poses(q)
        with state.lock:
            if not state.playing:
                state.begin_playback(MOTION_PHASE)
            moved = state.playback_sample(
                i / self.clip.fps, q, [Target(f, T) for f, T in poses.items()]
            )
        gizmos = self.app._gizmos
        if gizmos is not None:
            gizmos.move_all(moved)
        self._draw_source()
        self._refresh()

    def play(self, playing: bool | None = None) -> None:
        """Play (``True``), pause (``False``) or toggle (``None``)."""
        with self.lock:
            self.playing = (not self.playing) if playing is None else bool(playing)
            if self.playing and not self.loop and self.frame >= self.n_frames - 1:
                self.frame = 0  # play from the start again after the end
        self._refresh()

    def set_speed(self, speed: float) -> None:
        if not (math.isfinite(speed) and SPEEDS[0] <= speed <= SPEEDS[1]):
            raise ViewerError(f"speed must be {SPEEDS[0]}-{SPEEDS[1]}×, got {speed}")
        with self.lock:
            self.speed = float(speed)

    def set_overlay(self, overlay: bool) -> None:
        with self.lock:
            self.overlay = bool(overlay)
        self._draw_source()

    def _run(self) -> None:
        """The playback thread: advance by wall time × speed while playing."""
        period = 1.0 / SHOW_RATE
        position = float(self.frame)  # fractional clip frame
        last = time.perf_counter()
        while not self._stopped.wait(period):
            now = time.perf_counter()
            elapsed, last = now - last, now
            with self.lock:
                playing, speed, loop = self.playing, self.speed, self.loop
                if abs(position - self.frame) >= 1.0:  # scrubbed meanwhile
                    position = float(self.frame)
            if not playing or self.editing:
                position = float(self.frame)
                continue
            position += elapsed * speed * self.clip.fps
            if position > self.n_frames - 1:
                if loop:
                    position %= self.n_frames
                else:
                    position = self.n_frames - 1.0
                    with self.lock:
                        self.playing = False
            try:
                self.seek(int(position))
            except Exception as exc:  # e.g. the server stopping under us
                if self._stopped.is_set():
                    break
                self._set_status(f"viewer update failed: {exc}")

    # ------------------------------------------------------------------ edits
    def edit(self, frame: str, T_world_target: np.ndarray) -> Edit:
        """Pull ``frame`` to ``T_world_target`` at the current frame; the clip is re-solved
        over the blend window and the robot shows the result.

        Raises:
            TreeikError: an unknown frame or a bad pose (the clip is unchanged).
        """
        with self.lock:
            e = Edit(frame, self.frame, np.array(T_world_target, dtype=float), self.window_s,
                     self.edit_orientation)  # fmt: skip
            qpos = self.qpos.copy()
            self.editing += 1
        try:
            t0 = time.perf_counter()
            res = self.editor.apply(qpos, e)
            with self.lock:
                if np.array_equal(self.qpos, qpos):
                    self.qpos = res.qpos
                else:  # another edit landed meanwhile: merge this window into it
                    self.qpos[res.lo : res.hi] = res.qpos[res.lo : res.hi]
                self.edits.append(e)
            self._set_status(
                f"edit {len(self.edits)}: {frame} at t = {e.index / self.clip.fps:.2f} s, frames "
                f"{res.lo}-{res.hi - 1} re-solved in {time.perf_counter() - t0:.2f} s, "
                f"{res.position_error * 1000:.1f} mm from the pull"
            )
        finally:
            with self.lock:
                self.editing -= 1
            self.seek(e.index)
        return e

    def _on_gizmo(self, frame: str, phase: str) -> None:
        state = self.app.state
        if phase == "start":
            with self.lock:
                self.playing = False
            with state.lock:
                if state.playing:
                    state.end_playback("editing")  # the live IK loop pulls the robot
            self._refresh()
        elif phase == "end":
            T = self.app.targets[frame]

            def run() -> None:
                try:
                    self.edit(frame, T)
                except TreeikError as exc:
                    self._set_status(f"edit refused: {exc}")
                    self.seek(self.frame)

            th = threading.Thread(target=run, name="treeik-edit", daemon=True)
            self._edit_threads.append(th)
            th.start()

    def wait_edits(self, timeout: float = 60.0) -> bool:
        """Wait for the re-solves started by gizmo releases; True when none is left."""
        deadline = time.perf_counter() + timeout
        for th in list(self._edit_threads):
            th.join(max(0.0, deadline - time.perf_counter()))
        self._edit_threads = [t for t in self._edit_threads if t.is_alive()]
        return not self._edit_threads

    def save(self) -> tuple[Path, Path]:
        """Write ``motion_edited.npz`` and ``motion_edited.json`` into :attr:`out_dir`."""
        with self.lock:
            qpos, edits = self.qpos.copy(), list(self.edits)
        points = self.editor.move_points(self.clip, qpos)
        self.saved = save_edited(self.clip, qpos, edits, self.out_dir, robot_points=points)
        self._set_status(f"saved {self.saved[0]} and {self.saved[1].name} ({len(edits)} edits)")
        return self.saved

    # ------------------------------------------------------------------ scene and GUI
    def _segments(self, points: np.ndarray) -> np.ndarray:
        kids = np.flatnonzero(self.parents >= 0)
        return np.stack([points[self.parents[kids]], points[kids]], axis=1)

    def _draw_source(self) -> None:
        if self._points is None or self._bones is None:
            return
        p = self.source_points()
        with self.server.atomic():
            self._points.points = p.astype(np.float32)
            if self._bones is not None and (self.parents >= 0).any():
                self._bones.points = self._segments(p).astype(np.float32)

    def _frame_camera(self) -> None:
        """New clients look at the first frame's robot and skeleton from the robot's +x side
        (the whole clip of a long walk would make them tiny; the view can follow by hand)."""
        k = self.clip.keypoints[0]
        shifted = k + np.array([0.0, self.side_offset, 0.0])
        pts = np.concatenate([k, shifted]) if k.size else np.zeros((1, 3))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        center = (lo + hi) / 2
        radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.5)
        back = np.array([1.0, 0.15, 0.35])
        back /= np.linalg.norm(back)
        distance = 1.1 * radius / math.sin(math.radians(75.0) / 2)  # viser's vertical fov
        cam = self.server.initial_camera
        cam.look_at = tuple(center)
        cam.position = tuple(center + distance * back)
        cam.up = (0.0, 0.0, 1.0)

    def _build(self) -> None:
        server = self.server
        self._frame_camera()
        p = self.source_points()
        self._points = server.scene.add_point_cloud(
            "/source/keypoints", p.astype(np.float32), SOURCE_COLOR, point_size=0.035,
            point_shape="circle", precision="float32",
        )  # fmt: skip
        self._bones = server.scene.add_line_segments(
            "/source/bones", self._segments(p).astype(np.float32), SOURCE_COLOR, thickness=0.015
        )
        gui, g = server.gui, self.gui
        with gui.add_folder("Motion", order=-1):
            g["play"] = gui.add_button("Play / pause")
            g["gizmo"] = gui.add_dropdown(
                "gizmo on", [NO_GIZMO, *self.clip.mapped_frames], initial_value=self.gizmo_frame
            )
            g["frame"] = gui.add_slider(
                "frame", min=0, max=max(self.n_frames - 1, 1), step=1, initial_value=0
            )
            g["time"] = gui.add_text("time", "", disabled=True)
            g["speed"] = gui.add_slider("speed [×]", min=SPEEDS[0], max=SPEEDS[1], step=0.25,
                                        initial_value=self.speed)  # fmt: skip
            g["loop"] = gui.add_checkbox("loop", self.loop)
            g["overlay"] = gui.add_checkbox("overlay source on robot", self.overlay)
            g["window"] = gui.add_number("edit window ± [s]", self.window_s, min=0.02, max=5.0,
                                         step=0.01)  # fmt: skip
            g["orientation"] = gui.add_checkbox("edit orientation too", self.edit_orientation)
            g["edits"] = gui.add_text("edits", "", disabled=True)
            g["save"] = gui.add_button("Save edited motion")

        g["play"].on_click(lambda _: self.play())
        g["save"].on_click(lambda _: self._gui_save())

        @g["frame"].on_update
        def _(_: Any) -> None:
            i = round(float(g["frame"].value))
            if i != self.frame:
                self.seek(i)

        @g["gizmo"].on_update
        def _(_: Any) -> None:
            self.show_gizmo(str(g["gizmo"].value))

        @g["speed"].on_update
        def _(_: Any) -> None:
            try:
                self.set_speed(float(g["speed"].value))
            except ViewerError as exc:
                self._set_status(str(exc))

        @g["loop"].on_update
        def _(_: Any) -> None:
            with self.lock:
                self.loop = bool(g["loop"].value)

        @g["overlay"].on_update
        def _(_: Any) -> None:
            self.set_overlay(bool(g["overlay"].value))

        @g["window"].on_update
        def _(_: Any) -> None:
            w = float(g["window"].value)
            if math.isfinite(w) and w > 0:
                with self.lock:
                    self.window_s = w

        @g["orientation"].on_update
        def _(_: Any) -> None:
            self.set_edit_orientation(bool(g["orientation"].value))

        for f, h in self.app.gizmos.items():
            # async, as the drag viewer's own gizmo callback: in message order, after it.
            async def on_update(event: viser.TransformControlsEvent, _f: str = f) -> None:
                self._on_gizmo(_f, event.phase)

            h.on_update(on_update)
        self.show_gizmo(self.gizmo_frame)

    def show_gizmo(self, frame: str) -> None:
        """Show the gizmo of one mapped frame (``NO_GIZMO``: none); the others are hidden
        (fifteen gizmos on a humanoid hide it, and each costs the browser drawing time)."""
        if frame != NO_GIZMO and frame not in self.clip.mapped_frames:
            raise ViewerError(
                f"{frame!r} is not a mapped frame: {', '.join(self.clip.mapped_frames)}"
            )
        with self.lock:
            self.gizmo_frame = frame
        self._sync_gizmos()

    def set_edit_orientation(self, on: bool) -> None:
        """Edits move the position only (the gizmo's rings off) or the full pose."""
        with self.lock:
            self.edit_orientation = bool(on)
        self._sync_gizmos()

    def _sync_gizmos(self) -> None:
        with self.lock:
            frame, rings = self.gizmo_frame, self.edit_orientation
        for f, h in self.app.gizmos.items():
            h.visible = f == frame
            # A position-only edit ignores a turn: no rings to grab by mistake.
            h.disable_rotations = not rings

    def _gui_save(self) -> None:
        try:
            self.save()
        except (TreeikError, OSError) as exc:
            self._set_status(f"save failed: {exc}")

    def _set_status(self, text: str) -> None:
        with self.lock:
            self.status = text
        self.app.state.set_status(text)
        self._refresh()

    def _refresh(self) -> None:
        g = self.gui
        if not g:
            return
        with self.lock:
            i, n, playing = self.frame, len(self.edits), self.playing
        g["frame"].value = i
        g["time"].value = (
            f"{i / self.clip.fps:.2f} / {(self.n_frames - 1) / self.clip.fps:.2f} s"
            + (" (playing)" if playing else "")
        )
        g["edits"].value = f"{n} edit{'s' * (n != 1)}" + (
            f", saved {self.saved[0].name}" if self.saved else ""
        )

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> str:
        """Open the server, build scene, GUI and gizmos, show frame 0; returns the URL."""
        url = self.app.start()
        try:
            self._build()
            self.seek(0)
        except BaseException:
            self.app.stop()
            raise
        self._stopped.clear()
        self._thread = threading.Thread(target=self._run, name="treeik-motion", daemon=True)
        self._thread.start()
        return url

    def stop(self) -> None:
        self._stopped.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._thread = None
        self.wait_edits(5.0)
        self.app.stop()

    def wait(self, timeout: float | None = None) -> bool:
        return self.app.wait(timeout)

    def __enter__(self) -> MotionApp:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def warning(self) -> str | None:
        return self.app.warning


def keypoint_count_text(clip: Clip) -> str:
    """The clip's counts, each named: its keypoints (motion.npz's ``source_names``, every
    source joint the map lists, the scaling-only ones too) and the robot frames they sit on
    (one gizmo each; a frame may carry two keypoints, e.g. a foot's ankle and ball).

    ``treeik retarget`` prints a third number, the keypoints with a position cost (the map's
    tracked ones); motion.npz does not store the costs, so it is not repeated here.
    """
    frames = clip.mapped_frames
    shared = [f for f in frames if clip.frame_names.count(f) > 1]
    both = (
        f" ({' and '.join(shared) if len(shared) <= 3 else f'{len(shared)} of them'} "
        f"carry 2 or more)"
        if shared
        else ""
    )
    return (
        f"{len(clip.frame_names)} keypoints from the source on {len(frames)} robot frames, "
        f"one gizmo each{both}"
    )


def summary_lines(app: MotionApp, command: str) -> list[str]:
    """What the command prints once the viewer is up."""
    c = app.clip
    return [
        f"{command}: {app.model.name}, {c.n_frames} frames at {c.fps:g} Hz "
        f"({(c.n_frames - 1) / c.fps:.2f} s); {keypoint_count_text(c)}",
        f"{command}: drag a gizmo to edit; Save writes {app.out_dir / 'motion_edited.npz'}",
        f"{command}: open {app.url} in a browser (Ctrl-C to stop)",
    ]
