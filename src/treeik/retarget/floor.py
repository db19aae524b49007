"""Heights above the floor of a clip's robot geoms: the floor figures' measurements.

:func:`judged_geoms` picks the geoms judged (the collision ones, else all), :func:`lowest_points`
finds each geom's lowest point in the world, exact for every shape (spheres, capsules,
cylinders and ellipsoids analytically, a box's lowest corner, a mesh's lowest hull vertex;
height fields their bounding box), and :func:`floor_heights` the per-frame lowest point of the
robot and of each foot, with the horizontal speed of the foot's lowest *material* point
(carried rigidly by its geom from the frame before). :mod:`treeik.retarget.quality` turns them
into the figures; the sole passes (:mod:`treeik.retarget.feet`) and contacts read them too.
The floor is z = 0.
"""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from treeik.model import RobotModel, hull_vertex_ids, mesh_vertices
from treeik.solvers.collision_pairs import robot_geoms

__all__ = [
    "COLLISION_FIELDS_LOCK",
    "FloorHeights",
    "floor_heights",
    "foot_columns",
    "foot_groups",
    "judged_geoms",
    "lowest_points",
]

#: Per model: mesh id → its hull's vertices (:func:`_hull_vertices`), made when first searched.
_HULLS: weakref.WeakKeyDictionary[mujoco.MjModel, dict[int, np.ndarray]] = (
    weakref.WeakKeyDictionary()
)
#: Per model: mesh id → its :func:`_mesh_samples`.
_SAMPLES: weakref.WeakKeyDictionary[mujoco.MjModel, dict[int, np.ndarray]] = (
    weakref.WeakKeyDictionary()
)
# Geom types as plain ints: a NumPy integer compares equal to MuJoCo's enum, but ``in`` a
# tuple of them is False.
_G = mujoco.mjtGeom
_PLANE, _SPHERE, _CAPSULE = int(_G.mjGEOM_PLANE), int(_G.mjGEOM_SPHERE), int(_G.mjGEOM_CAPSULE)
_CYLINDER, _ELLIPSOID = int(_G.mjGEOM_CYLINDER), int(_G.mjGEOM_ELLIPSOID)
_BOX, _MESH = int(_G.mjGEOM_BOX), int(_G.mjGEOM_MESH)


#: Held while a model's collision fields are switched for the self-penetration pass
#: (:mod:`treeik.retarget.self_penetration`) and while :func:`judged_geoms` reads them: a batch
#: worker's writer thread plots the last clip (``--plots``) on the model the next clip's pass
#: switches, and would otherwise read the pass's fields.
COLLISION_FIELDS_LOCK = threading.RLock()


def judged_geoms(mj: mujoco.MjModel) -> tuple[np.ndarray, str]:
    """The geoms the figures judge (module docstring) and which set: ``"collision"`` or
    ``"all"``."""
    robot = robot_geoms(mj)
    with COLLISION_FIELDS_LOCK:
        collide = robot[(mj.geom_contype[robot] != 0) | (mj.geom_conaffinity[robot] != 0)]
    if collide.size:
        return collide, "collision"
    return robot, "all"


def _hull_vertices(mj: mujoco.MjModel, mesh: int) -> np.ndarray:
    """A mesh's vertices in its geom's frame, those of its convex hull only (the lowest vertex
    is always on it): MuJoCo's hull when it built one (collision meshes), else the one MuJoCo
    builds of those vertices alone (:func:`_built_hull`); kept per model."""
    memo = _HULLS.setdefault(mj, {})
    if mesh not in memo:
        verts, ids = mesh_vertices(mj, mesh), hull_vertex_ids(mj, mesh)
        memo[mesh] = _built_hull(verts) if ids is None else verts[ids]
    return memo[mesh]


def _built_hull(verts: np.ndarray) -> np.ndarray:
    """The vertices of ``verts`` ``(N, 3)`` on their convex hull, in their order, by MuJoCo's
    Qhull (a model of that mesh alone compiled; a visual mesh of 18,000 vertices has a few
    hundred on its hull): SciPy's ``ConvexHull`` found the same vertices on ten robots' visual
    meshes, but importing ``scipy.spatial`` cost a G1's first call 50 ms of CPU. Every vertex
    when MuJoCo builds none (flat, degenerate or fewer than 5 points)."""
    if verts.shape[0] <= 4:
        return verts
    spec = mujoco.MjSpec()
    spec.add_mesh(name="hull", uservert=verts.ravel().tolist())
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="hull")
    try:
        m = spec.compile()
    except ValueError:  # coplanar or degenerate: no hull
        return verts
    ids = hull_vertex_ids(m, 0)
    if int(m.mesh_vertnum[0]) != verts.shape[0] or ids is None:
        return verts  # vertices merged or no graph: its indices would not be ours
    return verts[np.sort(ids)]


def _samples(mj: mujoco.MjModel, mesh: int) -> np.ndarray:
    """:func:`_mesh_samples` of a mesh's hull where MuJoCo built one, else of all its vertices
    (the same extreme points; its own hull is made only if the mesh is searched)."""
    memo = _SAMPLES.setdefault(mj, {})
    if mesh not in memo:
        memo[mesh] = _mesh_samples(mesh_vertices(mj, mesh, hull=True))
    return memo[mesh]


def _aabb_low(mj: mujoco.MjModel, g: np.ndarray, x: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``(T, G, 3)``: the lowest corner of geoms ``g``'s ``(G,)`` bounding boxes in their own
    frames (a box's exact lowest point; a lower bound on any other shape's), at poses
    ``(T, G, 3)``, ``(T, G, 3, 3)``."""
    w = R[..., 2, :]
    box = (mj.geom_type[g] == _BOX)[:, None]
    centre = np.where(box, 0.0, mj.geom_aabb[g, :3])
    half = np.where(box, mj.geom_size[g], mj.geom_aabb[g, 3:])
    corner = centre[None] - np.where(w > 0, 1.0, -1.0) * half[None]
    return x + np.einsum("tgij,tgj->tgi", R, corner)


def _mesh_samples(V: np.ndarray) -> np.ndarray:
    """``(26, 3)``: the vertices of ``V`` farthest along the 26 directions of a cube's faces,
    edges and corners: the lowest of them bounds the mesh's lowest point from above."""
    d = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)])
    return V[np.argmax(_heights(d[np.any(d != 0, axis=1)].astype(float), V), axis=1)]


def _heights(w: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``(n, N)`` ``w · v`` of directions ``w`` ``(n, 3)`` and points ``V`` ``(N, 3)``, term by
    term: BLAS runs the product ``w @ V.T`` of these shapes threaded, at 8 times the CPU on a
    loaded machine (a G1 foot's 930 frames x 1,235 hull vertices: 24 ms against 3 ms)."""
    h = w[:, 0:1] * V[:, 0]
    h += w[:, 1:2] * V[:, 1]
    h += w[:, 2:3] * V[:, 2]
    return h


#: Entries of :func:`_lowest`'s height table a block (512 KB: in cache while argmin reads it).
LOWEST_BLOCK = 1 << 16


def _lowest(w: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``(n,)`` the index of the lowest point of ``V`` ``(N, 3)`` along each of ``w``
    ``(n, 3)`` (:func:`_heights`' argmin), a block of rows at a time: a G1 foot's 930 x 1,235
    table made whole and then read left memory at each pass (11.5 ms against 4.4, the same
    indices)."""
    step = max(1, LOWEST_BLOCK // max(1, V.shape[0]))
    if w.shape[0] <= step:
        return np.argmin(_heights(w, V), axis=1)
    return np.concatenate(
        [np.argmin(_heights(w[a : a + step], V), axis=1) for a in range(0, w.shape[0], step)]
    )


def lowest_points(
    mj: mujoco.MjModel,
    geoms: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    groups: Sequence[np.ndarray] | None = None,
) -> np.ndarray:
    """The lowest world point ``(T, G, 3)`` [m] of each geom at each frame.

    Args:
        mj: the model (shapes from ``geom_type``, ``geom_size``, meshes).
        geoms: ``(G,)`` geom ids.
        xpos: ``(T, G, 3)`` their world positions (``geom_xpos``) [m].
        xmat: ``(T, G, 3, 3)`` their world orientations (``geom_xmat``).
        groups: column index sets of which only the lowest point over the set is wanted (the
            whole robot, a foot). A mesh's vertices are then searched only at frames where it
            may be its group's lowest (its bounding box reaches below the highest group
            minimum it is part of); elsewhere its bounding box's lowest corner stands in, which
            is below the mesh and above that minimum, so each group's minimum stays exact.
            A visual mesh of thousands of hull vertices is searched at the few frames where a
            foot's mesh touches down, not at every frame.
    """
    T = xpos.shape[0]
    out = np.empty_like(xpos)
    ez = np.array([0.0, 0.0, 1.0])
    meshes: list[tuple[int, int, int]] = []  # (column, geom, mesh)
    for i, g in enumerate(geoms.tolist()):
        x, R = xpos[:, i], xmat[:, i]  # (T, 3), (T, 3, 3)
        w = R[:, 2, :]  # world z in the geom's axes: the height of a local point is x_z + w·p
        s = mj.geom_size[g]
        kind = int(mj.geom_type[g])
        if kind == _SPHERE:
            out[:, i] = x - s[0] * ez
        elif kind in (_CAPSULE, _CYLINDER):
            sign = np.where(w[:, 2] > 0, -1.0, 1.0)  # the lower end of the axis
            end = x + (sign * s[1])[:, None] * R[:, :, 2]
            if kind == _CAPSULE:
                out[:, i] = end - s[0] * ez
            else:  # the disc's lowest rim point: down, in the disc's plane
                down = -(ez[None] - w[:, 2:3] * R[:, :, 2])
                n = np.linalg.norm(down, axis=-1, keepdims=True)
                out[:, i] = end + s[0] * np.divide(
                    down, n, out=np.zeros_like(down), where=n > 1e-12
                )
        elif kind == _ELLIPSOID:  # support point of the ellipsoid along −z
            d2w = (s * s)[None] * w
            norm = np.sqrt(np.maximum(np.einsum("ti,ti->t", w, d2w), 1e-300))
            out[:, i] = x - np.einsum("tij,tj->ti", R, d2w) / norm[:, None]
        elif kind == _MESH and mj.geom_dataid[g] >= 0:
            meshes.append((i, g, int(mj.geom_dataid[g])))
        else:  # a box, or any other shape by its bounding box in the geom's frame
            out[:, i] = _aabb_low(mj, np.array([g]), x[:, None], R[:, None])[:, 0]
    if not meshes:
        return out
    search = np.ones((T, len(meshes)), dtype=bool)
    if groups is not None:
        # Upper bounds of each column's lowest point: exact for shapes, sample vertices for
        # meshes; then the highest group minimum each mesh must reach below to matter.
        m_col = np.array([i for i, _, _ in meshes])
        m_geom = np.array([g for _, g, _ in meshes])
        upper = out[..., 2].copy()
        for i, _, mesh in meshes:  # (T, 3) @ (3, 26): too small for BLAS to run threaded
            upper[:, i] = xpos[:, i, 2] + (xmat[:, i, 2, :] @ _samples(mj, mesh).T).min(axis=1)
        need = np.full((T, geoms.size), -np.inf)
        for cols in groups:
            cols = np.asarray(cols, dtype=int)
            if cols.size:
                need[:, cols] = np.maximum(need[:, cols], upper[:, cols].min(axis=1)[:, None])
        box = _aabb_low(mj, m_geom, xpos[:, m_col], xmat[:, m_col])  # (T, M, 3)
        out[:, m_col] = box
        search = (box[..., 2] <= need[:, m_col]) | ~np.isfinite(need[:, m_col])
    for m, (i, _, mesh) in enumerate(meshes):
        rows = np.flatnonzero(search[:, m])
        if rows.size:  # (a visual mesh's hull made only now: most are never searched)
            V = _hull_vertices(mj, mesh)
            R = xmat[rows, i]
            low = V[_lowest(R[:, 2, :], V)]  # (n, 3) local
            out[rows, i] = xpos[rows, i] + np.einsum("tij,tj->ti", R, low)
    return out


def _geom_poses(
    mj: mujoco.MjModel, qpos: np.ndarray, geoms: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    data = mujoco.MjData(mj)
    T = qpos.shape[0]
    xpos = np.empty((T, geoms.size, 3))
    xmat = np.empty((T, geoms.size, 3, 3))
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(mj, data)
        xpos[t] = data.geom_xpos[geoms]
        xmat[t] = data.geom_xmat[geoms].reshape(-1, 3, 3)
    return xpos, xmat


def _ancestors(mj: mujoco.MjModel, body: int) -> list[int]:
    out = [body]
    while body > 0:
        body = int(mj.body_parentid[body])
        out.append(body)
    return out


@dataclass(frozen=True)
class FloorHeights:
    """Per-frame heights above the floor [m] of the lowest judged point, and of each foot.

    Attributes:
        lowest: ``(T,)`` lowest point of any judged geom.
        feet: foot names (the body at the top of each foot).
        foot_keypoints: the contact keypoint indices of each foot.
        foot_lowest: ``(T, F, 3)`` each foot's lowest point (world).
        foot_speed: ``(T, F)`` horizontal speed of that point, carried by its geom [m]/[s].
        geoms: the judged geoms; ``geom_set``: ``"collision"`` or ``"all"``.
    """

    lowest: np.ndarray
    feet: list[str]
    foot_keypoints: list[list[int]]
    foot_lowest: np.ndarray
    foot_speed: np.ndarray
    geoms: np.ndarray
    geom_set: str
    #: ``(T, F, 2)`` that point's horizontal motion from the frame before, carried by its geom [m].
    foot_step: np.ndarray | None = None


def foot_groups(
    robot: RobotModel, frames: Sequence[str], is_contact: np.ndarray
) -> list[tuple[int, list[int]]]:
    """(top body, contact keypoints) of each foot: contact keypoints on one body or on a body
    and its descendants."""
    mj = robot.mj
    bodies = {int(i): robot.frame_body(frames[i]) for i in np.flatnonzero(is_contact)}
    on = set(bodies.values())
    tops: dict[int, list[int]] = {}
    for i, b in bodies.items():
        top = b  # the highest body above this keypoint's that another keypoint is on
        for a in _ancestors(mj, b)[1:-1]:  # upward, the world left out
            if a in on:
                top = a
        tops.setdefault(top, []).append(i)
    return sorted(tops.items(), key=lambda kv: kv[1][0])


def foot_columns(
    mj: mujoco.MjModel, geoms: np.ndarray, feet: list[tuple[int, list[int]]]
) -> list[np.ndarray]:
    """Indices into ``geoms`` of each foot's geoms (those in its top body's subtree)."""
    up = [_ancestors(mj, int(b)) for b in mj.geom_bodyid[geoms]]
    return [np.array([i for i, a in enumerate(up) if top in a], dtype=int) for top, _ in feet]


def floor_heights(
    robot: RobotModel,
    qpos: np.ndarray,
    fps: float,
    frames: Sequence[str],
    is_contact: np.ndarray,
    poses: tuple[np.ndarray, np.ndarray] | None = None,
    low: np.ndarray | None = None,
) -> FloorHeights:
    """The heights the floor figures read (:class:`FloorHeights`), from ``qpos`` ``(T, nq)``.

    ``frames`` are the keypoints' robot frames and ``is_contact`` ``(K,)`` which of them are
    contact (foot) keypoints; ``poses`` the judged geoms' world poses and ``low`` their
    :func:`lowest_points`, if already computed.
    """
    mj = robot.mj
    geoms, geom_set = judged_geoms(mj)
    xpos, xmat = poses if poses is not None else _geom_poses(mj, qpos, geoms)
    T = qpos.shape[0]
    feet = foot_groups(robot, frames, is_contact)
    columns = foot_columns(mj, geoms, feet)
    if low is None:
        low = lowest_points(mj, geoms, xpos, xmat, [np.arange(geoms.size), *columns])
    lowest = low[..., 2].min(axis=1) if geoms.size else np.full(T, math.inf)
    F = len(feet)
    foot_lowest = np.zeros((T, F, 3))
    foot_speed = np.zeros((T, F))
    foot_step = np.zeros((T, F, 2))
    for f, idx in enumerate(columns):
        if not idx.size:
            foot_lowest[:, f] = np.nan
            foot_speed[:, f] = np.nan
            continue
        k = idx[np.argmin(low[:, idx, 2], axis=1)]  # (T,) the lowest geom of the foot
        rows = np.arange(T)
        p = low[rows, k]
        foot_lowest[:, f] = p
        if T < 2:
            continue
        # The same material point one frame earlier (the first frame: one frame later).
        other = np.concatenate([[1], np.arange(T - 1)])
        local = np.einsum("tji,tj->ti", xmat[rows, k], p - xpos[rows, k])
        there = xpos[other, k] + np.einsum("tij,tj->ti", xmat[other, k], local)
        foot_speed[:, f] = np.linalg.norm((p - there)[:, :2], axis=-1) * fps
        foot_step[:, f] = (p - there)[:, :2]
        foot_step[0, f] = 0.0  # the first frame's is measured against the next one
    names = [mj.body(top).name or f"body{top}" for top, _ in feet]
    feet_kp = [kp for _, kp in feet]
    return FloorHeights(lowest, names, feet_kp, foot_lowest, foot_speed, geoms, geom_set, foot_step)
