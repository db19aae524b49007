"""The collision pairs' minimum distance in the metrics (issue 24 item 2): measured exactly only
on the pairs whose bounding spheres may be closer than the minimum so far, with the same
figure as every pair measured at every frame."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from real_robots import G1
from treeik.bench.problems import random_q
from treeik.model import RobotModel
from treeik.retarget import load_motion, load_robot, retarget
from treeik.retarget.metrics import _NearPairs
from treeik.retarget.pair_bounds import PairBounds
from treeik.retarget.quality import clip_poses
from treeik.retarget.samples import sample_clip
from treeik.solvers import collision_jit
from treeik.solvers.collision import CollisionSettings, pair_distances, select_pairs

#: Every shape the bound must hold for, a mesh among them, on three hinges.
SHAPES = """
<mujoco>
  <asset><mesh name="wedge" vertex="0 0 0  0.12 0 0  0 0.08 0  0 0 0.1  0.1 0.07 0.09"/></asset>
  <worldbody>
    <body name="a"><joint name="ja" type="hinge" axis="0 0 1" range="-3 3"/>
      <geom type="box" size="0.05 0.02 0.03" pos="0.1 0 0"/>
      <geom type="mesh" mesh="wedge" pos="0.2 0.05 0" euler="0.3 0.2 0.1"/>
      <body name="b" pos="0.25 0 0"><joint name="jb" type="hinge" axis="0 1 0" range="-3 3"/>
        <geom type="capsule" size="0.02" fromto="0 0 0 0.15 0 0"/>
        <geom type="cylinder" size="0.03 0.04" pos="0.2 0 0.05"/>
        <body name="c" pos="0.2 0 0"><joint name="jc" type="hinge" axis="1 0 0" range="-3 3"/>
          <geom type="ellipsoid" size="0.04 0.02 0.06" pos="0 0.1 0"/>
          <geom type="sphere" size="0.03" pos="0 -0.1 0.05"/>
        </body>
      </body>
    </body>
    <body name="d" pos="0.3 0.12 0"><geom type="box" size="0.04 0.04 0.04"/></body>
  </worldbody>
</mujoco>
"""


def _all_pairs(mj: mujoco.MjModel) -> list[tuple[int, int]]:
    return [(a, b) for a in range(mj.ngeom) for b in range(a + 1, mj.ngeom)
            if mj.geom_bodyid[a] != mj.geom_bodyid[b]]  # fmt: skip


def _robots() -> list[RobotModel]:
    out = [RobotModel(mujoco.MjModel.from_xml_string(SHAPES), name="shapes"),
           load_robot("humanoid"), load_robot("gymnasium_humanoid")]  # fmt: skip
    if G1 is not None:
        out.append(load_robot(str(G1)))
    return out


@pytest.mark.parametrize("robot", _robots(), ids=lambda r: r.name)
def test_the_bounds_never_exceed_a_pair_s_distance(robot: RobotModel) -> None:
    """On random configurations in the joint ranges, every pair's bound is at most its exact
    signed distance (``mj_geomDistance``), penetrating pairs included."""
    mj = robot.mj
    pairs = _all_pairs(mj)
    near = _NearPairs(mj, pairs)
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(3)
    closest = np.inf
    for _ in range(60):
        data.qpos[:] = random_q(robot, rng)
        mujoco.mj_kinematics(mj, data)
        exact = pair_distances(robot, data, pairs)
        closest = min(closest, float(exact.min()))
        every = np.arange(len(pairs))
        x, R = data.geom_xpos[None], data.geom_xmat[None]
        assert (near.spheres(x)[0] <= exact).all()
        assert (near.bound(x, R, np.zeros_like(every), every) <= exact).all()
    assert closest < 0  # some configurations penetrate: the bound holds there too


def test_the_metric_s_minimum_equals_every_pair_at_every_frame() -> None:
    """The sample walk on the bundled humanoid with the collision limit: the clip's minimum
    bit for bit."""
    res = retarget(load_motion(sample_clip()), "humanoid")
    robot = res.model
    pairs = select_pairs(robot, CollisionSettings(), robot.home_q()).pairs
    assert len(pairs) == res.metrics["collision_pairs"]
    assert res.metrics["collision_min_distance_m"] == _every(robot, res.qpos, pairs)


@pytest.mark.parametrize("robot", _robots(), ids=lambda r: r.name)
def test_the_pruned_minimum_equals_every_pair_at_every_frame(robot: RobotModel) -> None:
    """Random paths through the joint ranges (penetrating ones among them), every pair."""
    rng = np.random.default_rng(11)
    pairs = _all_pairs(robot.mj)
    for _ in range(3):
        ends = [random_q(robot, rng) for _ in range(4)]
        qpos = np.concatenate([np.linspace(a, b, 40) for a, b in itertools.pairwise(ends)])
        poses = clip_poses(robot, qpos)
        got = _NearPairs(robot.mj, pairs).minimum(robot, qpos, poses)
        assert got == _every(robot, qpos, pairs)


def _every(robot: RobotModel, qpos: np.ndarray, pairs: list[tuple[int, int]]) -> float:
    data = mujoco.MjData(robot.mj)
    best = np.inf
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(robot.mj, data)
        best = min(best, float(pair_distances(robot, data, pairs).min()))
    return best


def test_the_segment_gap_is_the_closest_sampled_points() -> None:
    """Random segments (points among them, parallel ones too) against 400 x 400 samples."""
    from treeik.retarget.pair_bounds import segments_gap as _segments_gap

    rng = np.random.default_rng(5)
    w = np.linspace(-1.0, 1.0, 400)
    for k in range(60):
        c1, c2 = rng.normal(size=3), rng.normal(size=3)
        h1, h2 = rng.normal(size=3) * (k % 3 != 0), rng.normal(size=3) * (k % 5 != 0)
        if k % 7 == 0:
            h2 = 0.5 * h1  # parallel
        p1, p2 = c1 + w[:, None] * h1, c2 + w[:, None] * h2
        sampled = np.linalg.norm(p1[:, None] - p2[None], axis=-1).min()
        got = float(_segments_gap(c1, h1, c2, h2))
        step = 2.0 * (np.linalg.norm(h1) + np.linalg.norm(h2)) / 399
        assert sampled - step <= got <= sampled + 1e-12, k


@pytest.mark.parametrize("robot", _robots(), ids=lambda r: r.name)
def test_a_capped_distance_is_exact_below_the_cap_and_the_cap_above(robot: RobotModel) -> None:
    """``pair_distances(..., distmax)``: MuJoCo stops early on a pair farther than the cap (5x
    cheaper on a G1's meshes) and reads the cap; a nearer pair reads its exact distance bit for
    bit. The metrics' minimum caps each frame at the minimum so far."""
    mj = robot.mj
    pairs = _all_pairs(mj)
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(8)
    below = above = 0
    for _ in range(20):
        data.qpos[:] = random_q(robot, rng)
        mujoco.mj_kinematics(mj, data)
        exact = pair_distances(robot, data, pairs)
        cap = float(np.median(exact))
        capped = pair_distances(robot, data, pairs, cap)
        near = exact < cap
        assert np.array_equal(capped[near], exact[near])
        assert (capped[~near] == cap).all()
        below, above = below + int(near.sum()), above + int((~near).sum())
    assert below > 0 and above > 0


def test_the_minimum_caps_its_frames_at_the_minimum_so_far(monkeypatch: pytest.MonkeyPatch) -> None:
    """From Python (the compiled kernels unloaded), after its first measurement, every frame
    the minimum measures is capped at the minimum so far (the figure stays the one of every
    pair at every frame)."""
    from treeik.retarget import metrics

    monkeypatch.setattr(metrics.collision_jit, "kernels", lambda jit: None)

    robot = load_robot("humanoid")
    pairs = _all_pairs(robot.mj)
    rng = np.random.default_rng(4)
    ends = [random_q(robot, rng) for _ in range(3)]
    qpos = np.concatenate([np.linspace(a, b, 30) for a, b in itertools.pairwise(ends)])
    caps: list[float] = []
    real = metrics.pair_distances

    def spy(
        model: RobotModel, data: mujoco.MjData, p: list[tuple[int, int]], distmax: float = 10.0
    ) -> np.ndarray:
        caps.append(distmax)
        return real(model, data, p, distmax)

    monkeypatch.setattr(metrics, "pair_distances", spy)
    got = _NearPairs(robot.mj, pairs).minimum(robot, qpos, clip_poses(robot, qpos))
    monkeypatch.undo()
    assert got == _every(robot, qpos, pairs)
    assert len(caps) > 1 and all(c < 1.0 for c in caps[1:]), caps


def _rods(rng: np.random.Generator) -> RobotModel:
    """Two long thin meshes of random vertices on hinged links (random names), a box beside."""
    n = [f"r{rng.integers(1e6)}" for _ in range(4)]
    verts = [" ".join(f"{v:.4f}" for v in rng.uniform(-1, 1, (40, 3)).ravel()) for _ in range(2)]
    xml = f"""
<mujoco>
  <asset>
    <mesh name="{n[0]}m" vertex="{verts[0]}" scale="0.2 0.02 0.03"/>
    <mesh name="{n[1]}m" vertex="{verts[1]}" scale="0.03 0.025 0.25"/>
  </asset>
  <worldbody>
    <body name="{n[0]}"><joint name="{n[0]}j" axis="0 0 1" range="-3 3"/>
      <geom type="mesh" mesh="{n[0]}m" pos="0.2 0 0" euler="0.2 0.4 0.1"/>
      <body name="{n[1]}" pos="0.4 0 0"><joint name="{n[1]}j" axis="0 1 0" range="-3 3"/>
        <geom type="mesh" mesh="{n[1]}m" pos="-0.1 0.05 0.2"/>
      </body>
    </body>
    <body name="{n[2]}" pos="0.3 0.1 0"><joint name="{n[2]}j" axis="1 0 0" range="-3 3"/>
      <geom type="box" size="0.05 0.1 0.02" pos="0 0 0.05"/>
    </body>
  </worldbody>
</mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name="rods")


def test_a_mesh_capsule_holds_every_vertex_and_bounds_its_pairs() -> None:
    """A long mesh's capsule (the self-penetration pass's bound) holds each of its vertices,
    is far thinner than its bounding sphere, and never bounds a pair above its exact signed
    distance, penetrating ones included."""
    from treeik.retarget.pair_bounds import PairBounds, mesh_capsule

    rng = np.random.default_rng(21)
    robot = _rods(rng)
    mj = robot.mj
    for g in np.flatnonzero(mj.geom_type == mujoco.mjtGeom.mjGEOM_MESH).tolist():
        axis, half, radius = mesh_capsule(mj, g)
        m = mj.geom_dataid[g]
        V = mj.mesh_vert[mj.mesh_vertadr[m] : mj.mesh_vertadr[m] + mj.mesh_vertnum[m]]
        along = np.clip(V[:, axis], -half, half)
        off = V.astype(float).copy()
        off[:, axis] -= along
        assert np.linalg.norm(off, axis=1).max() <= radius + 1e-12
        assert radius < 0.3 * mj.geom_rbound[g], (radius, mj.geom_rbound[g])
    pairs = _all_pairs(mj)
    bounds = PairBounds(mj, pairs)
    data = mujoco.MjData(mj)
    closest = np.inf
    for _ in range(300):
        data.qpos[:] = random_q(robot, rng)
        mujoco.mj_kinematics(mj, data)
        exact = pair_distances(robot, data, pairs)
        closest = min(closest, float(exact.min()))
        every = np.arange(len(pairs))
        x, R = data.geom_xpos[None], data.geom_xmat[None]
        assert (bounds.bound(x, R, np.zeros_like(every), every, spheres=False) <= exact).all()
    assert closest < 0


def test_a_pair_s_capsules_are_made_for_its_own_meshes_only(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Bounds of one pair make the capsules of that pair's meshes only (a G1's 61 mesh geoms,
    25 of them visual, cost its first pass 47 ms under load; its pairs' 36, from their hull
    vertices, 8 ms), each the capsule of all its vertices (to 1e-8 m): the farthest vertex
    from the axis's origin and from the segment are hull vertices."""
    from treeik.retarget import pair_bounds

    rng = np.random.default_rng(22)
    robot = _rods(rng)
    mj = robot.mj
    made: list[int] = []
    real = pair_bounds.mesh_capsule
    monkeypatch.setattr(pair_bounds, "mesh_capsule", lambda m, g: made.append(g) or real(m, g))
    meshes = np.flatnonzero(mj.geom_type == mujoco.mjtGeom.mjGEOM_MESH).tolist()
    box = int(np.flatnonzero(mj.geom_type == mujoco.mjtGeom.mjGEOM_BOX)[0])
    pair_bounds.PairBounds(mj, [(meshes[0], box)])
    assert made == [meshes[0]]
    for g in meshes:  # against the capsule of every vertex (the same arithmetic)
        m = mj.geom_dataid[g]
        V = np.asarray(mj.mesh_vert[mj.mesh_vertadr[m] : mj.mesh_vertadr[m] + mj.mesh_vertnum[m]])
        axis = int(np.argmax(np.abs(V).max(axis=0)))
        halves = pair_bounds._HALF_SHARES * float(np.abs(V[:, axis]).max())
        out = np.abs(V[:, axis])[None] - halves[:, None]
        across = (np.delete(V, axis, axis=1) ** 2).sum(axis=1)[None]
        radii = np.sqrt(np.maximum(out, 0.0) ** 2 + across).max(axis=1)
        i = int(np.argmin(radii**2 * (2.0 * halves + 4.0 / 3.0 * radii)))
        got = real(mj, g)  # MuJoCo's hull leaves out points within ~1e-9 m of it
        assert got[0] == axis and np.allclose(got[1:], (halves[i], radii[i]), rtol=0, atol=1e-8)


def test_bounds_are_made_once_per_model_pairs_and_geometry() -> None:
    """:meth:`PairBounds.of` gives one object per model and pair list (a batch worker's
    clips share it), another for another list or class, and a fresh one once a geom field it
    reads changes (the cached one would bound the old shapes)."""
    mj = mujoco.MjModel.from_xml_string(SHAPES)
    pairs = _all_pairs(mj)
    a = _NearPairs.of(mj, pairs)
    assert _NearPairs.of(mj, list(pairs)) is a
    assert _NearPairs.of(mj, pairs[:-1]) is not a
    assert PairBounds.of(mj, pairs) is not a and type(PairBounds.of(mj, pairs)) is PairBounds
    mj.geom_size[0, 0] *= 1.5
    b = _NearPairs.of(mj, pairs)
    assert b is not a and b.half[0] == 1.5 * a.half[0]


@pytest.mark.parametrize("robot", _robots(), ids=lambda r: r.name)
def test_a_shorter_clip_after_a_longer_is_bounded_as_on_fresh_bounds(robot: RobotModel) -> None:
    """Kept bounds tile their pairs for the longest clip so far; a shorter clip's bounds (broad
    phase and capsules) and its minimum then equal those of bounds made for it alone."""
    if not collision_jit.available():
        pytest.skip("no Numba: no compiled broad phase, nothing tiled")
    assert collision_jit.kernels(True) is not None  # the compiled broad phase (it tiles)
    rng = np.random.default_rng(5)
    pairs = _all_pairs(robot.mj)
    kept = _NearPairs(robot.mj, pairs)
    for T in (90, 37, 90, 1):
        ends = [random_q(robot, rng) for _ in range(3)]
        qpos = np.concatenate([np.linspace(a, b, T) for a, b in itertools.pairwise(ends)])[:T]
        poses = clip_poses(robot, qpos)
        x, R = poses.geom_xpos, poses.geom_xmat
        fresh = _NearPairs(robot.mj, pairs)
        for within in (-np.inf, 0.05, np.inf):
            assert np.array_equal(kept.lower(x, R, within), fresh.lower(x, R, within))
        assert kept.minimum(robot, qpos, poses) == fresh.minimum(robot, qpos, poses)
    assert kept.broad._tiled is not None and kept.broad._tiled[0] == 90
