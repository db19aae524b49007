"""A distance kept from an earlier tick is reused while the pair's geoms move little in each
other's frame, however far they move together.

:func:`~treeik.solvers._collision_kernels.to_measure` skips a pair whose kept distance, less
how much it may have changed since, is still beyond the detection distance. The distance of
two rigid shapes is the same in any frame, so what may change it is the motion of one geom in
the other's frame (:func:`~treeik.solvers._collision_kernels.relative_moved`): a floating
base walking and turning with both geoms (a retarget's every tick) moves them far in the world
and not at all relative to each other.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.solvers import _collision_kernels as ck
from treeik.solvers import collision_jit
from treeik.solvers.collision_limit import REUSE_MARGIN, WatchedLimit
from treeik.solvers.jit import available

DET = 0.05
# A floating box trunk with an arm on a shoulder hinge; its ball hand 60 mm from the trunk's
# side (beyond DET, within DET + REUSE_MARGIN: measured, and kept at its true distance).
XML = """
<mujoco>
  <worldbody>
    <body name="trunk" pos="0 0 1"><freejoint/>
      <geom name="trunk" type="box" size="0.1 0.1 0.2"/>
      <body name="arm" pos="0 0.2 0.15">
        <joint name="shoulder" axis="1 0 0" range="-1.5 1.5"/>
        <geom name="arm" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.015"/>
        <body name="hand" pos="0 0 -0.25"><geom name="hand" size="0.04"/></body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
JIT_MODES = [
    False,
    pytest.param(True, marks=pytest.mark.skipif(not available(), reason="Numba unavailable")),
]


def _setup(jit: bool) -> tuple[mujoco.MjModel, mujoco.MjData, WatchedLimit]:
    if jit:
        collision_jit.kernels(True)
    mj = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, data)
    limit = WatchedLimit(
        mj,
        [(["trunk"], ["hand"])],
        minimum_distance_from_collisions=0.01,
        collision_detection_distance=DET,
    )
    limit.jit = jit
    return mj, data, limit


def _true(mj: mujoco.MjModel, data: mujoco.MjData) -> float:
    return mujoco.mj_geomDistance(mj, data, 0, 2, 10.0, np.zeros(6))


def _turn_z(angle: float) -> np.ndarray:
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


@pytest.mark.parametrize("jit", JIT_MODES, ids=["python", "compiled"])
def test_a_pair_moved_as_one_body_is_not_measured_again(jit: bool) -> None:
    mj, data, limit = _setup(jit)
    assert _true(mj, data) == pytest.approx(0.06) and DET < 0.06 < DET + REUSE_MARGIN
    assert limit.survivors(data).tolist() == [0]  # the broad phase lets it through ...
    assert limit.measure(data).idx.size == 0  # ... measured beyond DET, its distance kept
    for step in range(1, 6):  # the base walks 0.1 m and turns 20 degrees a tick
        data.qpos[:3] += [0.1, 0.05, 0.02]
        data.qpos[3:7] = _turn_z(np.radians(20.0 * step))
        mujoco.mj_kinematics(mj, data)
        assert _true(mj, data) == pytest.approx(0.06)
        assert limit.survivors(data).size == 0, step  # kept: 60 mm, the pair unmoved in itself
        assert limit.measure(data).idx.size == 0
    # The shoulder turns the hand 20 mm toward the trunk: more than the kept 10 mm of slack.
    data.qpos[7] = -0.1
    mujoco.mj_kinematics(mj, data)
    assert _true(mj, data) < DET
    assert limit.survivors(data).tolist() == [0]
    m = limit.measure(data)
    assert m.idx.tolist() == [0] and m.dist[0] == pytest.approx(_true(mj, data), abs=1e-9)


def test_the_relative_bound_bounds_the_change_of_distance() -> None:
    """Random poses of two geoms: the change of their distance (each point's displacement in
    the other's frame) never exceeds :func:`relative_moved`, and a common rigid motion
    gives ~0."""
    mj, data, _ = _setup(False)
    rng = np.random.default_rng(3)
    r = mj.geom_rbound
    for _ in range(200):
        data.qpos[:3] = rng.normal(0.0, 0.5, 3)
        quat = rng.normal(size=4)
        data.qpos[3:7] = quat / np.linalg.norm(quat)
        data.qpos[7] = rng.uniform(-1.5, 1.5)
        mujoco.mj_kinematics(mj, data)
        x0, R0 = data.geom_xpos.copy(), data.geom_xmat.copy()
        d0 = _true(mj, data)
        if rng.random() < 0.5:
            data.qpos[7] += rng.normal(0.0, 0.05)
        data.qpos[:3] += rng.normal(0.0, 0.5, 3)
        quat = rng.normal(size=4)
        data.qpos[3:7] = quat / np.linalg.norm(quat)
        mujoco.mj_kinematics(mj, data)
        x, R = data.geom_xpos, data.geom_xmat
        bound = ck.relative_moved(x[0], R[0], x[2], R[2], r[0], r[2], x0[0], R0[0], x0[2], R0[2])
        assert abs(_true(mj, data) - d0) <= bound + 1e-12
    # Moved as one body: the bound is rounding only.
    x0, R0 = data.geom_xpos.copy(), data.geom_xmat.copy()
    data.qpos[:3] += 1.0
    data.qpos[3:7] = _turn_z(1.0)
    mujoco.mj_kinematics(mj, data)
    x, R = data.geom_xpos, data.geom_xmat
    assert np.abs(x[2] - x0[2]).max() > 0.5  # far in the world
    bound = ck.relative_moved(x[0], R[0], x[2], R[2], r[0], r[2], x0[0], R0[0], x0[2], R0[2])
    assert bound < 1e-6
