"""``model.mesh_vertices`` / ``model.hull_vertex_ids``: a mesh's vertices and those on the
convex hull MuJoCo built of it, read in one place (the floor's lowest points, the collision
limit's reach bound and the metrics' capsules all use it)."""

from __future__ import annotations

import mujoco
import numpy as np

from treeik.model import hull_vertex_ids, mesh_vertices

CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


def _model(contype: int) -> mujoco.MjModel:
    """A cube's 8 corners [0.1 m] and two points inside it, as one mesh geom."""
    inside = np.array([[0.2, -0.1, 0.3], [0.0, 0.0, 0.0]])
    verts = 0.1 * np.vstack([inside[:1], CORNERS, inside[1:]])
    spec = mujoco.MjSpec()
    spec.add_mesh(name="m", uservert=verts.ravel().tolist())
    spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_MESH, meshname="m", contype=contype, conaffinity=contype
    )
    return spec.compile()


def test_a_collision_mesh_s_hull_has_its_corners_and_not_its_inner_points() -> None:
    mj = _model(1)
    every = mesh_vertices(mj, 0)
    assert every.shape == (10, 3)
    ids = hull_vertex_ids(mj, 0)
    assert ids is not None and sorted(ids.tolist()) == list(range(1, 9))
    hull = mesh_vertices(mj, 0, hull=True)
    # MuJoCo centres a mesh on its volume's centroid: the cube's centre, so corners at ±0.1
    np.testing.assert_allclose(np.sort(np.abs(hull), axis=0), np.full((8, 3), 0.1), atol=1e-9)
