"""Distances measured with the geoms' poses written into an ``MjData`` (no kinematics, issue 23
item 4): the pair choice's grid (:class:`treeik.solvers.collision_reach.Reach`) compiled gives
the bounds of its configurations through ``mj_kinematics``; the self-penetration frames of a
clip where a pair sinks in are those of every pair measured at every frame."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from treeik.bench.problems import random_q
from treeik.model import RobotModel
from treeik.retarget import pair_bounds
from treeik.retarget.floor import judged_geoms
from treeik.retarget.quality import SELF_DEPTH_M, clip_poses
from treeik.retarget.self_penetration import self_pairs
from treeik.solvers import collision_jit, collision_reach
from treeik.solvers.collision_reach import Reach


def _limbs(rng: np.random.Generator) -> RobotModel:
    """A post with two limbs of one, two and three hinges (one body with two of them, hinges
    with a ``ref``: qpos0 off zero), meshes, boxes, capsules and a sphere; random names."""
    n = [f"k{rng.integers(1e6)}_{i}" for i in range(8)]
    verts = " ".join(f"{v:.4f}" for v in rng.uniform(-1, 1, (30, 3)).ravel())
    ax = [" ".join(f"{v:.3f}" for v in rng.normal(size=3)) for _ in range(5)]
    xml = f"""
<mujoco>
  <asset><mesh name="{n[0]}m" vertex="{verts}" scale="0.05 0.03 0.08"/></asset>
  <worldbody>
    <body name="{n[0]}"><geom name="{n[0]}g" type="box" size="0.08 0.06 0.2"/>
      <body name="{n[1]}" pos="0.12 0 0.15"><joint name="{n[1]}j" axis="{ax[0]}" range="-2 1.5"
          ref="0.3"/><geom name="{n[1]}g" type="capsule" fromto="0 0 0 0.1 0 -0.15" size="0.03"/>
        <body name="{n[2]}" pos="0.1 0 -0.15"><joint name="{n[2]}a" axis="{ax[1]}" range="-1 2"/>
          <joint name="{n[2]}b" axis="{ax[2]}" range="-1.2 0.7" ref="-0.4"/>
          <geom name="{n[2]}g" type="mesh" mesh="{n[0]}m" pos="0 0 -0.06" euler="0.3 0.1 0.2"/>
        </body>
      </body>
      <body name="{n[3]}" pos="-0.12 0 0.1"><joint name="{n[3]}j" axis="{ax[3]}" range="-2 2"/>
        <geom name="{n[3]}g" type="box" size="0.02 0.03 0.1" pos="0 0 -0.1" euler="0.2 0 0"/>
        <body name="{n[4]}" pos="0 0 -0.2"><joint name="{n[4]}j" axis="{ax[4]}" range="-2 2"/>
          <geom name="{n[4]}g" type="sphere" size="0.04" pos="0.03 0 -0.05"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name="limbs")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_compiled_grid_gives_the_kinematics_grid_s_bounds(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every pair of geoms on different bodies with at most three hinges between them: the
    sampled bound (the grid's minimum, every point it measures) compiled, the two geoms posed
    from the hinges' turns, is the one of each point's configuration through
    ``mj_kinematics`` to 1e-12 m, whatever the need."""
    if collision_jit.compiled_now() is None or collision_jit.geom_distance_c() is None:
        pytest.skip("no compiled collision kernels")
    robot = _limbs(np.random.default_rng(seed))
    mj = robot.mj
    pairs = [(a, b) for a, b in itertools.combinations(range(mj.ngeom), 2)
             if mj.body_weldid[mj.geom_bodyid[a]] != mj.body_weldid[mj.geom_bodyid[b]]]  # fmt: skip
    asked = [(None, None), (0.0, 1e-3), (0.02, None), (0.3, 0.3)]
    compiled = [Reach(mj).lower_bound(a, b, *q) for a, b in pairs for q in asked]
    monkeypatch.setattr(collision_reach.collision_jit, "compiled_now", lambda: None)
    stepped = [Reach(mj).lower_bound(a, b, *q) for a, b in pairs for q in asked]
    sampled = np.isfinite(stepped) & (np.array(stepped) < 0.3)
    assert sampled.sum() >= 8  # the grids ran, to their minima (below the tree's bound)
    np.testing.assert_allclose(compiled, stepped, rtol=0, atol=1e-12)


#: A torso and an arm whose forearm the clip swings into it at the elbow (a pair sinks in), a
#: second arm and a hip that only come near (random names by the test).
SINKING = """
<mujoco>
  <worldbody>
    <body name="{0}"><geom name="{0}g" type="box" size="0.1 0.08 0.25"/>
      <body name="{1}" pos="0 0.2 0.2"><joint name="{1}j" axis="1 0 0" range="-3 3"/>
        <geom name="{1}g" type="capsule" fromto="0 0 0 0 0.1 0" size="0.035"/>
        <body name="{1}f" pos="0 0.1 0"><joint name="{1}e" axis="0 0 1" range="-3 3"/>
          <geom name="{1}fg" type="capsule" fromto="0 0 0 0 0.3 0" size="0.03"/>
        </body>
      </body>
      <body name="{2}" pos="0 -0.25 0.2"><joint name="{2}j" axis="1 0 0" range="-3 3"/>
        <geom name="{2}g" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
      </body>
      <body name="{3}" pos="0 0 -0.3"><joint name="{3}j" axis="0 1 0" range="-1 1"/>
        <geom name="{3}g" type="sphere" size="0.06" pos="0 0 -0.1"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _every_pair_every_frame(robot: RobotModel, qpos: np.ndarray) -> np.ndarray:
    """Frames where some counted pair's ``mj_geomDistance`` is below −5 mm: every pair the
    figure counts (:func:`~treeik.retarget.self_penetration.self_pairs`), every frame."""
    mj = robot.mj
    geoms, _ = judged_geoms(mj)
    allowed, _ = self_pairs(mj, geoms, robot.home_q())
    a, b = np.nonzero(np.triu(allowed))
    data, fromto = mujoco.MjData(mj), np.zeros(6)
    out = np.zeros(qpos.shape[0], dtype=bool)
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        d = [mujoco.mj_geomDistance(mj, data, p, r, 1.0, fromto) for p, r in zip(a, b, strict=True)]
        out[t] = min(d) < -SELF_DEPTH_M
    return out


def test_self_penetration_frames_are_every_pair_at_every_frame(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The forearm swung into the torso and out again over random paths: the self-penetration
    frames are the brute-force ones (some but not all frames); a bound that skipped the
    sinking pair (every bound raised 0.5 m) would miss them."""
    rng = np.random.default_rng(13)
    names = [f"s{rng.integers(1e6)}_{i}" for i in range(4)]
    robot = RobotModel(mujoco.MjModel.from_xml_string(SINKING.format(*names)), name="sinking")
    q0, ends = robot.qpos0, []
    for swing in (0.0, -2.4, 0.5, -1.6, 0.0):  # the first arm's hinge: into the torso and back
        q = random_q(robot, rng)
        q[0] = swing
        ends.append(q)
    qpos = np.concatenate(
        [np.linspace(a, b, 30, endpoint=False) for a, b in itertools.pairwise(ends)]
    )
    assert q0.shape == qpos.shape[1:]
    brute = _every_pair_every_frame(robot, qpos)
    assert 0 < brute.sum() < qpos.shape[0]
    assert np.array_equal(clip_poses(robot, qpos).self_frames, brute)
    monkeypatch.setattr(pair_bounds, "ROUNDING_M", -0.5)  # every bound 0.5 m too high
    assert not np.array_equal(clip_poses(robot, qpos).self_frames, brute)
