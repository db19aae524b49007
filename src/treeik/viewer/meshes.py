"""Any MJCF model's geoms as viser meshes: colours, mesh and height-field arrays, primitive
shapes, the robot's bounds and the initial camera; :class:`RobotScene`, one viser frame per
body posed from ``data.xpos`` / ``data.xquat``, one tick in one ``server.atomic()`` block."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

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
)

GT = mujoco.mjtGeom
# MuJoCo's internal default geom colour; a geom with this rgba and a material shows the material.
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0])
# MuJoCo's viewer shows geom groups 0-2 by default; models put collision geoms in group 3.
DEFAULT_GROUPS = (0, 1, 2)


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


def capsule_mesh(radius: float, half_length: float) -> tuple[np.ndarray, np.ndarray]:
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
            node = f"{self.root}/{safe_name(bname)}"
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
        name = f"{parent}/{safe_name(mj.geom(g).name or f'geom{g}')}"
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
            verts, faces = capsule_mesh(size[0], size[1])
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


def safe_name(name: str) -> str:
    return name.replace("/", "_") or "_"
