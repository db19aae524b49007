"""What the viewers draw over the robot: frame axes, desired paths, actual traces and the
closest collision pairs."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence

import mujoco
import numpy as np
import viser

from treeik.errors import ViewerError
from treeik.model import RobotModel, rotation_to_wxyz

# Colours of frame markers and lines, RGB 0-255.
TARGET_COLOR = (255, 140, 0)
TRACE_COLOR = (220, 30, 30)
PATH_COLOR = (40, 90, 230)


def add_axes(
    server: viser.ViserServer, name: str, T: np.ndarray, length: float, radius: float | None = None
) -> viser.FrameHandle:
    """A frame drawn as RGB (xyz) axes at ``T_world_frame``."""
    return server.scene.add_frame(
        name,
        axes_length=length,
        axes_radius=radius if radius is not None else length / 18,
        position=T[:3, 3],
        wxyz=rotation_to_wxyz(T[:3, :3]),
    )


def set_pose(handle: viser.SceneNodeHandle, T: np.ndarray) -> None:
    handle.position = T[:3, 3]
    handle.wxyz = rotation_to_wxyz(T[:3, :3])


def _segments(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def add_path(
    server: viser.ViserServer,
    name: str,
    points: np.ndarray,
    color: tuple[int, int, int] = PATH_COLOR,
    thickness: float = 2.0,
) -> viser.LineSegmentsHandle:
    """A polyline through ``points`` (N×3, N ≥ 2) [m]; ``thickness`` in screen pixels."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) < 2:
        raise ViewerError(f"path {name!r} needs at least 2 points, got {len(pts)}")
    return server.scene.add_line_segments(
        name, _segments(pts), colors=color, thickness=thickness, thickness_units="screen"
    )


class Trace:
    """An end-effector's actual path: points appended each tick, redrawn at most ``max_rate``.

    Args:
        server: the viser server.
        name: scene name.
        color: RGB 0-255.
        min_step: a point closer than this to the previous one is dropped [m].
        max_points: oldest points are dropped beyond this.
        max_rate: redraws per second at most; the whole polyline is resent each time.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        name: str,
        color: tuple[int, int, int] = TRACE_COLOR,
        *,
        min_step: float = 1e-3,
        max_points: int = 2000,
        max_rate: float = 10.0,
    ):
        self.server, self.name, self.color = server, name, color
        self.min_step, self.max_points, self.max_rate = min_step, max_points, max_rate
        self._points: list[np.ndarray] = []
        self._handle: viser.LineSegmentsHandle | None = None
        self._dirty = False
        self._last_draw = -math.inf

    @property
    def points(self) -> np.ndarray:
        return np.array(self._points).reshape(-1, 3)

    def add(self, p: Iterable[float]) -> None:
        p = np.asarray(list(p), dtype=float)
        if self._points and np.linalg.norm(p - self._points[-1]) < self.min_step:
            return
        self._points.append(p)
        del self._points[: -self.max_points]
        self._dirty = True
        self.draw()

    def draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not self._dirty or len(self._points) < 2:
            return
        if not force and now - self._last_draw < 1.0 / self.max_rate:
            return
        seg = _segments(self.points)
        if self._handle is None:
            self._handle = self.server.scene.add_line_segments(
                self.name, seg, colors=self.color, thickness=2.0, thickness_units="screen"
            )
        else:
            self._handle.points = seg
        self._dirty, self._last_draw = False, now

    def clear(self) -> None:
        self._points = []
        if self._handle is not None:
            self._handle.remove()
            self._handle = None


class ClosestPairs:
    """The collision pairs closest to touching, drawn as lines between their nearest points
    with the distance as a label (``/collision/...``), like MuJoCo's contact display.

    Args:
        server: the viser server.
        model: the robot.
        count: pairs drawn (the closest ones).
        within: pairs farther apart than this are not drawn [m].
    """

    def __init__(
        self, server: viser.ViserServer, model: RobotModel, count: int = 3, within: float = 0.25
    ):
        self.server, self.model, self.count, self.within = server, model, count, within
        self.data = mujoco.MjData(model.mj)
        self._fromto = np.zeros(6)
        self._lines: viser.LineSegmentsHandle | None = None
        self._labels: list[viser.LabelHandle] = []
        #: What is drawn: (geom a, geom b, distance [m]), closest first.
        self.shown: list[tuple[str, str, float]] = []

    def update(self, q: np.ndarray, pairs: Sequence[tuple[int, int]], names) -> None:  # type: ignore[no-untyped-def]
        """Draw the closest of ``pairs`` (geom ids, with their ``names``) at ``q``."""
        mj, data = self.model.mj, self.data
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        found = []
        for (a, b), (na, nb) in zip(pairs, names, strict=True):
            d = mujoco.mj_geomDistance(mj, data, a, b, self.within, self._fromto)
            if d < self.within:
                found.append((d, na, nb, self._fromto.copy()))
        found.sort(key=lambda x: x[0])
        found = found[: self.count]
        self.clear()
        self.shown = [(na, nb, d) for d, na, nb, _ in found]
        if not found:
            return
        seg = np.array([ft.reshape(2, 3) for *_, ft in found], dtype=np.float32)
        self._lines = self.server.scene.add_line_segments(
            "/collision/closest", seg, colors=(230, 40, 40), thickness=3.0, thickness_units="screen"
        )
        for i, (d, na, nb, ft) in enumerate(found):
            self._labels.append(
                self.server.scene.add_label(
                    f"/collision/label{i}",
                    f"{na}–{nb}: {d * 1e3:.1f} mm",
                    position=tuple(0.5 * (ft[:3] + ft[3:])),
                )
            )

    def clear(self) -> None:
        self.shown = []
        if self._lines is not None:
            self._lines.remove()
            self._lines = None
        for h in self._labels:
            h.remove()
        self._labels = []
