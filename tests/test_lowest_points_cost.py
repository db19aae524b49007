"""The geoms' lowest points (:func:`treeik.retarget.floor.lowest_points`) at a clip's cost:
a mesh's hull and its sample vertices made once per model, and the same points as the plain
search over every vertex of the mesh, or MuJoCo's distance from the floor for other shapes."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.bench.problems import random_q
from treeik.retarget import floor
from treeik.retarget.floor import lowest_points
from treeik.retarget.pipeline import load_robot
from treeik.solvers.collision_pairs import robot_geoms


def _blob_mesh(rng: np.random.Generator, name: str, n: int) -> str:
    """A lumpy convex-ish point cloud: ``n`` points on a stretched, dented sphere and as many
    inside it (not on its hull), with 40 points on one flat face (ties along its normal)."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    shell = u * rng.uniform(0.9, 1.0, size=(n, 1)) * [0.06, 0.04, 0.03]
    inner = shell * rng.uniform(0.0, 0.8, size=(n, 1))
    face = np.c_[rng.uniform(-0.02, 0.02, (40, 2)), np.full(40, -0.031)]
    pts = np.concatenate([shell, inner, face])
    return f'<mesh name="{name}" vertex="{" ".join(f"{v:.6f}" for v in pts.ravel())}"/>'


def _faced_mesh(rng: np.random.Generator, name: str, rings: int = 24, cuts: int = 32) -> str:
    """A dented ellipsoid of ``rings`` x ``cuts`` vertices and two poles with its faces (a mesh
    of vertices alone gets a hull from MuJoCo, visual or not; one with faces only if it
    collides): its dents are off its hull."""
    lat = np.linspace(0.0, np.pi, rings + 2)[1:-1, None]
    lon = np.linspace(0.0, 2.0 * np.pi, cuts, endpoint=False)[None]
    ring = np.stack([np.sin(lat) * np.cos(lon), np.sin(lat) * np.sin(lon),
                     np.cos(lat) * np.ones_like(lon)], axis=-1).reshape(-1, 3)  # fmt: skip
    pts = np.r_[[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]]
    pts *= rng.uniform(0.85, 1.0, (len(pts), 1)) * [0.06, 0.04, 0.03]
    faces = [(0, 1 + j, 1 + (j + 1) % cuts) for j in range(cuts)]
    for r in range(rings - 1):
        for j in range(cuts):
            a, b = 1 + r * cuts + j, 1 + r * cuts + (j + 1) % cuts
            faces += [(a, a + cuts, b), (b, a + cuts, b + cuts)]
    last = len(pts) - 1
    faces += [(last, 1 + (rings - 1) * cuts + (j + 1) % cuts, 1 + (rings - 1) * cuts + j)
              for j in range(cuts)]  # fmt: skip
    v = " ".join(f"{x:.6f}" for x in pts.ravel())
    return f'<mesh name="{name}" vertex="{v}" face="{" ".join(map(str, np.ravel(faces)))}"/>'


def _mesh_robot(seed: int) -> mujoco.MjModel:
    """Three mesh geoms with random names on a free body and a ball-jointed child: a collision
    mesh, a visual one (both with MuJoCo's hull: a mesh of vertices alone gets one) and a small
    one of 5 vertices."""
    rng = np.random.default_rng(seed)
    a, b, c = (f"m{rng.integers(1e6)}" for _ in range(3))
    small = f'<mesh name="{c}" vertex="0 0 0 0.05 0 0 0 0.04 0 0 0 0.03 0.01 0.01 0.01"/>'
    xml = f"""<mujoco><asset>{_blob_mesh(rng, a, 300)}{_blob_mesh(rng, b, 500)}{small}</asset>
      <worldbody><body name="b{seed}_0" pos="0 0 0.3"><freejoint/>
        <geom name="g{a}" type="mesh" mesh="{a}"/>
        <geom name="g{b}" type="mesh" mesh="{b}" pos="0.1 0 0" contype="0" conaffinity="0"/>
        <body name="b{seed}_1" pos="0 0.1 0"><joint type="ball"/>
          <geom name="g{c}" type="mesh" mesh="{c}" pos="0 0.03 0"/></body>
      </body></worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _poses(mj: mujoco.MjModel, qpos: np.ndarray, geoms: np.ndarray):
    d = mujoco.MjData(mj)
    T = qpos.shape[0]
    xpos, xmat = np.empty((T, geoms.size, 3)), np.empty((T, geoms.size, 3, 3))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(mj, d)
        xpos[t], xmat[t] = d.geom_xpos[geoms], d.geom_xmat[geoms].reshape(-1, 3, 3)
    return xpos, xmat


def _random_turns(mj: mujoco.MjModel, T: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.tile(mj.qpos0, (T, 1))
    for j in range(mj.njnt):
        adr, kind = int(mj.jnt_qposadr[j]), int(mj.jnt_type[j])
        if kind in (0, 1):  # free, ball: a random unit quaternion
            quat = rng.normal(size=(T, 4))
            q[:, adr + (3 if kind == 0 else 0) :][:, :4] = (
                quat / np.linalg.norm(quat, axis=1)[:, None]
            )
    return q


@pytest.mark.parametrize("seed", [0, 1])
def test_a_mesh_s_lowest_point_is_its_lowest_vertex_over_all_of_them(seed: int) -> None:
    """At 300 random orientations the lowest point of each mesh geom is, within 1e-12 m, the
    lowest of all its vertices (not only the hull's) carried to the world, and is one of them;
    asked for group minima only, those minima are the same."""
    mj = _mesh_robot(seed)
    geoms = robot_geoms(mj)
    qpos = _random_turns(mj, 300, seed)
    xpos, xmat = _poses(mj, qpos, geoms)
    got = lowest_points(mj, geoms, xpos, xmat)
    for i, g in enumerate(geoms.tolist()):
        m = int(mj.geom_dataid[g])
        V = mj.mesh_vert[mj.mesh_vertadr[m] : mj.mesh_vertadr[m] + mj.mesh_vertnum[m]]
        world = xpos[:, i, None] + np.einsum("tij,vj->tvi", xmat[:, i], V)  # (T, N, 3)
        plain = world[..., 2].min(axis=1)
        assert np.abs(got[:, i, 2] - plain).max() < 1e-12
        gap = np.linalg.norm(world - got[:, i, None], axis=-1).min(axis=1)
        assert gap.max() < 1e-12  # a vertex, not a point between them
    groups = [np.arange(geoms.size), np.array([0, 1]), np.array([2])]
    fast = lowest_points(mj, geoms, xpos, xmat, groups)
    for cols in groups:
        assert np.array_equal(fast[:, cols, 2].min(axis=1), got[:, cols, 2].min(axis=1))


@pytest.mark.parametrize("name", ["humanoid", "gymnasium_humanoid"])
def test_every_bundled_geom_s_lowest_point_is_mujocos_distance_to_the_floor(name: str) -> None:
    """The bundled models' geoms at 40 random configurations, lifted and tilted: each lowest
    point's height is MuJoCo's signed distance of the geom from a floor plane (1e-9 m)."""
    robot = load_robot(name)
    mj = robot.mj
    floor = [g for g in range(mj.ngeom) if mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE]
    if not floor:
        pytest.skip(f"{name} has no floor plane")
    geoms = robot_geoms(mj)
    rng = np.random.default_rng(3)
    qpos = np.array([random_q(robot, rng) for _ in range(40)])
    xpos, xmat = _poses(mj, qpos, geoms)
    got = lowest_points(mj, geoms, xpos, xmat, [np.arange(geoms.size)])
    d = mujoco.MjData(mj)
    ft = np.zeros(6)
    for t in range(qpos.shape[0]):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(mj, d)
        want = [mujoco.mj_geomDistance(mj, d, floor[0], int(g), 10.0, ft) for g in geoms]
        assert abs(got[t, :, 2].min() - min(want)) < 1e-9


def test_a_mesh_s_hull_samples_are_made_once_per_model(monkeypatch: pytest.MonkeyPatch) -> None:
    """A clip's lowest points over groups, twice: each mesh's sample vertices (the upper bounds
    that decide where its hull is searched) are made once, not once a call (a G1's 61 meshes
    cost each call 16 ms under load), with the same points both times."""
    made: list[int] = []
    real = floor._mesh_samples
    monkeypatch.setattr(floor, "_mesh_samples", lambda V: made.append(len(V)) or real(V))
    mj = _mesh_robot(7)
    geoms = robot_geoms(mj)
    xpos, xmat = _poses(mj, _random_turns(mj, 50, 7), geoms)
    groups = [np.arange(geoms.size), np.array([2])]
    first = lowest_points(mj, geoms, xpos, xmat, groups)
    again = lowest_points(mj, geoms, xpos, xmat, groups)
    assert len(made) == 3
    assert np.array_equal(first, again)


_ONLY_SEARCHED = """
import sys
import mujoco
import numpy as np
sys.path.insert(0, {tests!r})
from test_lowest_points_cost import _faced_mesh, _poses
from treeik.retarget import floor
from treeik.solvers.collision_pairs import robot_geoms

rng = np.random.default_rng(5)
xml = f'''<mujoco><asset>{{_faced_mesh(rng, "sole")}}{{_faced_mesh(rng, "hat")}}</asset>
  <worldbody><body pos="0 0 0.3"><freejoint/>
    <geom type="capsule" size="0.03" fromto="0 0 -0.2 0 0 0.2"/>
    <geom type="mesh" mesh="sole" pos="0 0 -0.25" contype="0" conaffinity="0"/>
    <geom type="mesh" mesh="hat" pos="0 0 0.5" contype="0" conaffinity="0"/>
  </body></worldbody></mujoco>'''
mj = mujoco.MjModel.from_xml_string(xml)
geoms = robot_geoms(mj)
q = np.tile(mj.qpos0, (30, 1))
assert all(mj.mesh_graphadr < 0), "MuJoCo built a hull: the test needs a visual mesh without"
q[:, 2] += np.linspace(0.0, 0.05, 30)
tilt = np.linspace(0.05, 0.3, 30)  # about x, off any tie of the sole's flat face; the hat high
q[:, 3:7] = np.c_[np.cos(tilt / 2), np.sin(tilt / 2), np.zeros(30), np.zeros(30)]
xpos, xmat = _poses(mj, q, geoms)
low = floor.lowest_points(mj, geoms, xpos, xmat, [np.arange(geoms.size)])
V = mj.mesh_vert[: mj.mesh_vertnum[0]]  # the sole's (mesh 0)
world = xpos[:, 1, None] + np.einsum("tij,vj->tvi", xmat[:, 1], V)
assert np.abs(low[..., 2].min(axis=1) - world[..., 2].min(axis=1)).max() < 1e-12
print(sorted(floor._HULLS[mj]), "scipy.spatial" in sys.modules)
"""


def test_a_visual_mesh_s_hull_is_made_only_where_searched_and_without_scipy() -> None:
    """A visual mesh (no hull of MuJoCo's) on the sole and one on the head of an upright body:
    the robot's lowest point is the sole's lowest vertex of all (1e-12 m), only the sole's
    hull is made (a G1's first call made all 11, 83,641 vertices, and imported
    ``scipy.spatial`` for them: 160 ms of CPU; two are searched on the hop clip), and SciPy is
    never loaded."""
    import subprocess
    import sys
    from pathlib import Path

    code = _ONLY_SEARCHED.format(tests=str(Path(__file__).parent))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["[0]", "False"]


@pytest.mark.parametrize("block", [1, 700, 5_000, 1 << 16])
def test_a_mesh_s_rows_searched_a_block_at_a_time_give_the_whole_table_s(
    monkeypatch: pytest.MonkeyPatch, block: int
) -> None:
    """The mesh search a block of frames at a time (one frame a block up to all at once):
    the same lowest points, bit for bit, as the height table made whole."""
    mj = _mesh_robot(2)
    geoms = robot_geoms(mj)
    qpos = _random_turns(mj, 257, 2)
    xpos, xmat = _poses(mj, qpos, geoms)
    whole = lowest_points(mj, geoms, xpos, xmat)
    monkeypatch.setattr(floor, "LOWEST_BLOCK", block)
    blocked = lowest_points(mj, geoms, xpos, xmat)
    assert np.array_equal(blocked, whole)
    w, V = xmat[:, 0, 2, :], floor._hull_vertices(mj, int(mj.geom_dataid[geoms[0]]))
    assert np.array_equal(floor._lowest(w, V), np.argmin(floor._heights(w, V), axis=1))
