"""Any MJCF model in a viser scene: geoms, body poses, frame axes, paths and traces.

One viser frame per body that has visible geoms, named ``<root>/<body>`` and posed in the world
from ``data.xpos`` / ``data.xquat``; the body's geoms are its children at ``geom_pos`` /
``geom_quat``. :meth:`RobotScene.update` sends one tick's poses in one ``server.atomic()`` block,
so a client never draws half a tick. :class:`Viewer` bundles a server, the robot, end-effector and
target axes, desired paths and actual traces: the API the scenario runner streams through.

Units: metres, radians; quaternions (w, x, y, z).
"""

from __future__ import annotations

import contextlib
import math
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import viser

from treeik.errors import TreeikError, ViewerError
from treeik.model import (
    Frame,
    RobotModel,
    com_body,
    com_position,
    frame_pose,
    is_com,
    rotation_to_wxyz,
)
from treeik.viewer.guard import OriginPolicy, open_policed_server
from treeik.viewer.server_log import quiet_connection_errors

GT = mujoco.mjtGeom
# MuJoCo's internal default geom colour; a geom with this rgba and a material shows the material.
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0])
# MuJoCo's viewer shows geom groups 0-2 by default; models put collision geoms in group 3.
DEFAULT_GROUPS = (0, 1, 2)
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")

# Colours of frame markers and lines, RGB 0-255.
TARGET_COLOR = (255, 140, 0)
TRACE_COLOR = (220, 30, 30)
PATH_COLOR = (40, 90, 230)


# ---------------------------------------------------------------------------- server
def open_server(
    host: str = "127.0.0.1",
    port: int = 8080,
    *,
    allow_origins: Sequence[str] = (),
    any_origin: bool = False,
) -> viser.ViserServer:
    """Start a viser server on exactly ``host:port`` (``port=0``: any free port).

    viser silently moves to the next port when the requested one is busy, and retries an address
    it cannot bind a thousand times; both become a :class:`ViewerError` here instead. Websocket
    handshakes from another web page's origin are refused unless ``allow_origins`` lists it or
    ``any_origin`` is set (:mod:`treeik.viewer.guard`); so are client GUI updates viser would
    choke on.

    Raises:
        ViewerError: the address cannot be bound, the port is in use, or an origin is malformed.
    """
    policy = OriginPolicy(host, tuple(allow_origins), any_origin)
    if not 0 <= port <= 65535:
        raise ViewerError(f"port must be in 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ViewerError(f"cannot resolve host {host!r}: {exc.strerror or exc}") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        # asyncio binds with SO_REUSEADDR too, so this probe fails exactly when viser's bind would.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(addr)
        except OSError as exc:
            if exc.errno == 98:  # EADDRINUSE
                raise ViewerError(
                    f"port {port} on {host} is already in use; pass another --port "
                    "(or --port 0 for any free port)"
                ) from None
            raise ViewerError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    quiet_connection_errors()  # garbage from a client: one line, not a traceback
    server = open_policed_server(host, port, policy)
    if port != 0 and server.get_port() != port:
        # Lost a race with another process between the probe and viser's bind.
        stop_server(server)
        raise ViewerError(f"port {port} on {host} is already in use; pass another --port")
    return server


def stop_server(server: viser.ViserServer) -> None:
    """Stop a viser server; its "Server stopped" line goes to stderr, not stdout."""
    with contextlib.redirect_stdout(sys.stderr):
        server.stop()


def server_url(server: viser.ViserServer) -> str:
    host = server.get_host()
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{server.get_port()}"


def network_warning(host: str) -> str | None:
    """The warning to print when ``host`` is not loopback, else ``None``."""
    if host in LOOPBACK_HOSTS:
        return None
    return (
        f"warning: listening on {host}: the viewer (and control of the IK targets) is reachable "
        "from the network by anyone who can reach this address; there is no authentication"
    )


# ---------------------------------------------------------------------------- geometry
def geom_rgba(mj: mujoco.MjModel, g: int) -> np.ndarray:
    """A geom's colour as MuJoCo shows it: its rgba, or its material's (times texture mean)."""
    rgba = np.array(mj.geom_rgba[g], dtype=float)
    mat = int(mj.geom_matid[g])
    if mat < 0 or not np.allclose(rgba, _DEFAULT_RGBA):
        return rgba
    rgba = np.array(mj.mat_rgba[mat], dtype=float)
    tex = int(mj.mat_texid[mat, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
    if tex >= 0 and int(mj.tex_nchannel[tex]) >= 3:
        n, c = int(mj.tex_width[tex] * mj.tex_height[tex]), int(mj.tex_nchannel[tex])
        start = int(mj.tex_adr[tex])
        pixels = np.asarray(mj.tex_data[start : start + n * c]).reshape(n, c)[:, :3]
        rgba[:3] *= pixels.mean(axis=0) / 255.0
    return rgba


def _rgb255(rgba: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (round(255 * float(np.clip(x, 0, 1))) for x in rgba[:3])
    return (r, g, b)


def mesh_arrays(mj: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V×3, mesh frame [m]) and faces (F×3) of a compiled mesh asset."""
    v0, nv = int(mj.mesh_vertadr[mesh_id]), int(mj.mesh_vertnum[mesh_id])
    f0, nf = int(mj.mesh_faceadr[mesh_id]), int(mj.mesh_facenum[mesh_id])
    verts = np.array(mj.mesh_vert[v0 : v0 + nv], dtype=np.float32)
    faces = np.array(mj.mesh_face[f0 : f0 + nf], dtype=np.uint32)
    return verts, faces


def hfield_mesh(mj: mujoco.MjModel, hfield_id: int) -> tuple[np.ndarray, np.ndarray]:
    """The top surface of a height field as a triangle mesh in its geom frame [m]."""
    nrow, ncol = int(mj.hfield_nrow[hfield_id]), int(mj.hfield_ncol[hfield_id])
    sx, sy, sz, _ = (float(v) for v in mj.hfield_size[hfield_id])
    start = int(mj.hfield_adr[hfield_id])
    # MuJoCo stores elevations in [0, 1], row-major, rows along y and columns along x.
    z = np.asarray(mj.hfield_data[start : start + nrow * ncol]).reshape(nrow, ncol) * sz
    x, y = np.meshgrid(np.linspace(-sx, sx, ncol), np.linspace(-sy, sy, nrow))
    verts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1).astype(np.float32)
    idx = np.arange(nrow * ncol).reshape(nrow, ncol)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return verts, faces.astype(np.uint32)


def _capsule_mesh(radius: float, half_length: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh  # only needed for capsules; viser has no capsule primitive

    mesh = trimesh.creation.capsule(height=2.0 * half_length, radius=radius, count=[16, 16])
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


def _nice_step(length: float) -> float:
    """A 1-2-5 number close to ``length``."""
    if length <= 0:
        return 1.0
    exp = math.floor(math.log10(length))
    frac = length / 10**exp
    return (1 if frac < 1.5 else 2 if frac < 3.5 else 5 if frac < 7.5 else 10) * 10**exp


def robot_bounds(model: RobotModel, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box [m] around the visible non-plane geoms at ``q`` (default home)."""
    mj = model.mj
    data = mujoco.MjData(mj)
    data.qpos[:] = model.home_q() if q is None else q
    mujoco.mj_kinematics(mj, data)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in range(mj.ngeom):
        if int(mj.geom_type[g]) == GT.mjGEOM_PLANE or int(mj.geom_group[g]) not in DEFAULT_GROUPS:
            continue
        r = float(mj.geom_rbound[g]) if mj.geom_rbound[g] > 0 else float(np.max(mj.geom_size[g]))
        # rbound overstates long thin geoms; clip by the geom's box half-extent per axis.
        R = data.geom_xmat[g].reshape(3, 3)
        half = _geom_half_extent(mj, g)
        ext = np.minimum(np.abs(R) @ half, r) if half is not None else np.full(3, r)
        lo = np.minimum(lo, data.geom_xpos[g] - ext)
        hi = np.maximum(hi, data.geom_xpos[g] + ext)
    for s in range(mj.nsite):
        lo = np.minimum(lo, data.site_xpos[s])
        hi = np.maximum(hi, data.site_xpos[s])
    if not np.all(np.isfinite(lo)):
        lo, hi = np.full(3, -0.5), np.full(3, 0.5)
    return lo, hi


def _geom_half_extent(mj: mujoco.MjModel, g: int) -> np.ndarray | None:
    t, s = int(mj.geom_type[g]), mj.geom_size[g]
    if t == GT.mjGEOM_BOX or t == GT.mjGEOM_ELLIPSOID:
        return np.array(s[:3], dtype=float)
    if t == GT.mjGEOM_SPHERE:
        return np.full(3, float(s[0]))
    if t == GT.mjGEOM_CAPSULE:
        return np.array([s[0], s[0], s[1] + s[0]], dtype=float)
    if t == GT.mjGEOM_CYLINDER:
        return np.array([s[0], s[0], s[1]], dtype=float)
    if t == GT.mjGEOM_MESH and int(mj.geom_dataid[g]) >= 0:
        verts, _ = mesh_arrays(mj, int(mj.geom_dataid[g]))
        return np.max(np.abs(verts), axis=0).astype(float) if len(verts) else None
    return None


def set_initial_camera(server: viser.ViserServer, model: RobotModel) -> float:
    """Point new clients' cameras at the robot from its +x side and a little above.

    The view fits the robot's bounding sphere and is nudged so the robot sits left of the GUI
    panel. Returns the bounding radius [m], a length scale for markers and gizmos.
    """
    lo, hi = robot_bounds(model)
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    fov = 75.0 * math.pi / 180.0  # viser's default vertical field of view
    distance = 0.9 * radius / math.sin(fov / 2)
    back = np.array([1.0, 0.1, 0.45])
    back /= np.linalg.norm(back)
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(-back, up)
    right /= np.linalg.norm(right)
    # The GUI panel covers the right quarter of the page: aim a bit right of the robot.
    look_at = center + 0.25 * distance * math.tan(fov / 2) * right
    # Looking down from above puts the floor in the lower half: aim a little higher.
    look_at[2] += 0.15 * (hi[2] - lo[2])
    server.initial_camera.look_at = tuple(look_at)
    server.initial_camera.position = tuple(look_at + distance * back)
    server.initial_camera.up = tuple(up)
    server.initial_camera.near = max(radius * 1e-3, 1e-4)
    server.initial_camera.far = max(radius * 50, 100.0)
    return radius


@dataclass
class _BodyVisual:
    body: int
    handle: viser.FrameHandle


class RobotScene:
    """The visible geoms of a MuJoCo model as viser nodes, posed per body.

    Args:
        server: the viser server.
        model: the robot.
        root: scene-tree prefix, e.g. ``/robot`` or ``/ghost``.
        opacity: overrides every geom's opacity (a translucent ghost), or ``None`` for the rgba's.
        tint: RGB 0-255 for every geom instead of its own colour.
        static: also draw the world body's geoms (floor, pedestal); off for a ghost.
        groups: geom groups to draw.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        model: RobotModel,
        *,
        root: str = "/robot",
        opacity: float | None = None,
        tint: tuple[int, int, int] | None = None,
        static: bool = True,
        groups: Sequence[int] = DEFAULT_GROUPS,
    ):
        self.server = server
        self.model = model
        self.root = root.rstrip("/")
        self.data = mujoco.MjData(model.mj)
        self.skipped: list[str] = []  # geoms of types not drawn (sdf)
        self.geom_nodes: dict[int, str] = {}
        self._bodies: list[_BodyVisual] = []
        mj = model.mj
        by_body: dict[int, list[int]] = {}
        for g in range(mj.ngeom):
            if int(mj.geom_group[g]) not in groups:
                continue
            if geom_rgba(mj, g)[3] <= 0:
                continue  # invisible in MuJoCo too
            b = int(mj.geom_bodyid[g])
            if b == 0 and not static:
                continue
            by_body.setdefault(b, []).append(g)
        mujoco.mj_kinematics(mj, self.data)
        for b, geoms in by_body.items():
            bname = mj.body(b).name or f"body{b}"
            node = f"{self.root}/{_safe(bname)}"
            handle = server.scene.add_frame(
                node,
                show_axes=False,
                position=self.data.xpos[b].copy(),
                wxyz=self.data.xquat[b].copy(),
            )
            for g in geoms:
                name = self._add_geom(node, g, opacity, tint)
                if name is not None:
                    self.geom_nodes[g] = name
            if b != 0:  # the world body never moves
                self._bodies.append(_BodyVisual(b, handle))

    def _add_geom(
        self, parent: str, g: int, opacity: float | None, tint: tuple[int, int, int] | None
    ) -> str | None:
        mj = self.model.mj
        t = int(mj.geom_type[g])
        size = np.array(mj.geom_size[g], dtype=float)
        rgba = geom_rgba(mj, g)
        color = tint if tint is not None else _rgb255(rgba)
        alpha = opacity if opacity is not None else (None if rgba[3] >= 1 else float(rgba[3]))
        name = f"{parent}/{_safe(mj.geom(g).name or f'geom{g}')}"
        pose = {"position": mj.geom_pos[g].copy(), "wxyz": mj.geom_quat[g].copy()}
        look = {"color": color, "opacity": alpha}
        scene = self.server.scene
        if t == GT.mjGEOM_BOX:
            scene.add_box(name, dimensions=2 * size, **look, **pose)
        elif t == GT.mjGEOM_SPHERE:
            scene.add_icosphere(name, radius=size[0], subdivisions=2, **look, **pose)
        elif t == GT.mjGEOM_ELLIPSOID:
            scene.add_icosphere(name, radius=1.0, scale=tuple(size), subdivisions=2, **look, **pose)
        elif t == GT.mjGEOM_CYLINDER:
            scene.add_cylinder(name, radius=size[0], height=2 * size[1], **look, **pose)
        elif t == GT.mjGEOM_CAPSULE:
            verts, faces = _capsule_mesh(size[0], size[1])
            scene.add_mesh_simple(name, verts, faces, **look, **pose)
        elif t == GT.mjGEOM_MESH and int(mj.geom_dataid[g]) >= 0:
            verts, faces = mesh_arrays(mj, int(mj.geom_dataid[g]))
            scene.add_mesh_simple(name, verts, faces, **look, **pose)
        elif t == GT.mjGEOM_PLANE:
            self._add_plane(name, size, color, alpha, pose)
        elif t == GT.mjGEOM_HFIELD and int(mj.geom_dataid[g]) >= 0:
            verts, faces = hfield_mesh(mj, int(mj.geom_dataid[g]))
            scene.add_mesh_simple(name, verts, faces, side="double", **look, **pose)
        else:
            self.skipped.append(mj.geom(g).name or f"geom{g}")
            return None
        return name

    def _add_plane(
        self,
        name: str,
        size: np.ndarray,
        color: tuple[int, int, int],
        alpha: float | None,
        pose: dict[str, np.ndarray],
    ) -> None:
        # MuJoCo planes have size 0 along an axis to mean "infinite".
        infinite = size[0] <= 0 or size[1] <= 0
        width = 2 * size[0] if size[0] > 0 else 20.0
        height = 2 * size[1] if size[1] > 0 else 20.0
        cell = _nice_step(max(width, height) / 16)
        line = tuple(max(0, int(c * 0.8)) for c in color)
        self.server.scene.add_grid(
            name,
            width=width,
            height=height,
            plane="xy",
            cell_size=cell,
            section_size=5 * cell,
            cell_color=line,
            section_color=tuple(max(0, int(c * 0.65)) for c in color),
            plane_color=color,
            plane_opacity=1.0 if alpha is None else alpha,
            infinite_grid=infinite,
            shadow_opacity=0.2,
            **pose,
        )

    @property
    def node_names(self) -> list[str]:
        """Scene names of the moving body frames, in body order."""
        return [bv.handle.name for bv in self._bodies]

    def update(self, data: mujoco.MjData) -> None:
        """Pose every body from ``data`` (after kinematics), in one atomic update."""
        with self.server.atomic():
            for bv in self._bodies:
                bv.handle.position = data.xpos[bv.body]
                bv.handle.wxyz = data.xquat[bv.body]

    def update_q(self, q: np.ndarray) -> mujoco.MjData:
        """Run kinematics at ``q`` and :meth:`update`; returns the scene's own data."""
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model.mj, self.data)
        self.update(self.data)
        return self.data

    def set_visible(self, visible: bool) -> None:
        with self.server.atomic():
            for bv in self._bodies:
                bv.handle.visible = visible

    def remove(self) -> None:
        for bv in self._bodies:
            bv.handle.remove()
        self._bodies = []


def resolve_frame(model: RobotModel, spec: str) -> Frame | None:
    """A shown frame's model frame; None for ``com``, the centre of mass (checked to exist)."""
    if is_com(spec):
        try:
            com_body(model)
        except TreeikError as exc:
            raise ViewerError(f"frame com: {exc}") from None
        return None
    return model.frame(spec)


def pose_of(model: RobotModel, data: mujoco.MjData, frame: Frame | None) -> np.ndarray:
    """``T_world_frame`` after ``mj_kinematics``; for ``None`` the centre of mass, world axes."""
    if frame is not None:
        return frame_pose(data, frame)
    T = np.eye(4)
    T[:3, 3] = com_position(model, data)
    return T


def _safe(name: str) -> str:
    return name.replace("/", "_") or "_"


# ---------------------------------------------------------------------------- markers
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
                f: add_axes(self.server, f"/ee/{_safe(f)}", T, self.marker)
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
                            self.server, f"/targets_axes/{_safe(f)}", T, 0.6 * self.marker
                        )
                    set_pose(self.target_axes[f], T)
            if self.tracing if trace is None else trace:
                for f, T in poses.items():
                    if f not in self.traces:
                        self.traces[f] = Trace(self.server, f"/traces/{_safe(f)}")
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
            self.paths[frame] = add_path(self.server, f"/paths/{_safe(frame)}", points, color)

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


def print_start(url: str, host: str, stream=None, wait: bool = False) -> None:
    """The lines a command prints when its viewer is up; ``wait``: it waits for a browser."""
    out = stream or sys.stdout
    if wait:
        print(
            f"treeik viewer: open {url}  (the run starts when a browser connects; "
            "--no-wait starts at once; Ctrl-C to stop)",
            file=out,
            flush=True,
        )
    else:
        print(f"treeik viewer: open {url}  (Ctrl-C to stop)", file=out, flush=True)
    warning = network_warning(host)
    if warning:
        print(warning, file=sys.stderr, flush=True)
