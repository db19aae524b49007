"""Where MuJoCo's C function cannot be found, the limit measures step by step from Python
(each distance through ``mujoco.mj_geomDistance``): the same pairs, distances and nearest
points as the one-call measurement, with the distances kept the same way."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import load_model
from treeik.solvers import collision_jit
from treeik.solvers.collision import CollisionSettings, collision_limit
from treeik.solvers.jit import available

JIT_MODES = [
    False,
    pytest.param(True, marks=pytest.mark.skipif(not available(), reason="Numba unavailable")),
]


@pytest.mark.parametrize("jit", JIT_MODES, ids=["python", "compiled"])
def test_the_fallback_measures_what_the_one_call_measures(monkeypatch, jit: bool) -> None:
    if collision_jit.geom_distance_c() is None:
        pytest.skip("no libmujoco beside the mujoco package: the fallback is all there is")
    if jit:
        collision_jit.kernels(True)
    robot = load_model("humanoid")
    settings = CollisionSettings(detection_distance=0.08, minimum_distance=0.02)
    one, _ = collision_limit(robot, settings, robot.home_q())
    steps, _ = collision_limit(robot, settings, robot.home_q())
    one.jit = steps.jit = jit
    mj, data = robot.mj, mujoco.MjData(robot.mj)
    rng = np.random.default_rng(4)
    q, lo, hi = robot.home_q(), *robot.lower_upper()
    near = 0
    for i in range(60):
        mujoco.mj_integratePos(mj, q, rng.normal(0.0, 0.3 if i % 10 == 0 else 0.01, mj.nv), 1.0)
        q = np.clip(q, lo, hi)
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        a = one.measure(data)
        with monkeypatch.context() as m:
            m.setattr(collision_jit, "geom_distance_c", lambda: None)
            b = steps.measure(data)
        assert np.array_equal(a.idx, b.idx) and np.array_equal(a.dist, b.dist)
        assert np.array_equal(a.fromto, b.fromto)
        assert np.array_equal(one._kept, steps._kept)  # the same reuse next time
        near += a.idx.size
    assert near > 50
