"""A pair with a mesh is measured up to the detection distance only, other pairs beyond it.

:class:`~treeik.solvers.collision_limit.WatchedLimit` measures a pair up to the detection
distance plus :data:`~treeik.solvers.collision_limit.REUSE_MARGIN`, so that the distance kept
proves it beyond for the next ticks; a mesh's distance beyond the cap costs more than that
saves (a Unitree G1's hulls), so a pair with a mesh is capped at the detection distance. The
pairs within it, their distances and nearest points are the same either way.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.solvers import _collision_kernels as ck
from treeik.solvers.collision_limit import REUSE_MARGIN, WatchedLimit

DET = 0.05
# A tetrahedron's corner region is empty inside its bounding box: a small ball there survives
# the broad phase (its box bound is negative) while 60 mm from the mesh, beyond DET.
_A = (0.1 + (0.06 + 0.005) * np.sqrt(3.0)) / 3.0
XML = f"""
<mujoco>
  <asset>
    <mesh name="tet" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
  </asset>
  <worldbody>
    <body name="tet"><geom name="tet" type="mesh" mesh="tet"/></body>
    <body name="ball" pos="{_A} {_A} {_A}"><geom name="ball" size="0.005"/></body>
    <body name="s1" pos="1 0 0"><geom name="s1" size="0.05"/></body>
    <body name="s2" pos="1 0.13 0"><geom name="s2" size="0.05"/></body>
  </worldbody>
</mujoco>
"""


def _limit() -> tuple[mujoco.MjModel, mujoco.MjData, WatchedLimit]:
    mj = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, data)
    limit = WatchedLimit(
        mj,
        [(["tet"], ["ball"]), (["s1"], ["s2"])],
        minimum_distance_from_collisions=0.01,
        collision_detection_distance=DET,
    )
    limit.jit = False  # the loops in Python: every distance through ck.geom_distance
    return mj, data, limit


def test_a_mesh_pair_is_measured_to_the_detection_distance_only(monkeypatch) -> None:
    mj, data, limit = _limit()
    tet, ball, s1 = (mj.geom(n).id for n in ("tet", "ball", "s1"))
    true = mujoco.mj_geomDistance(mj, data, tet, ball, 10.0, np.zeros(6))
    assert DET < true < DET + REUSE_MARGIN  # the case the margin is for
    calls: dict[int, list[float]] = {}
    inner, inner_c = mujoco.mj_geomDistance, ck.geom_distance

    def spy(m, d, a, b, distmax, fromto):  # type: ignore[no-untyped-def]
        calls.setdefault(min(a, b), []).append(distmax)
        return inner(m, d, a, b, distmax, fromto)

    def spy_c(address, m, d, a, b, distmax, fromto):  # type: ignore[no-untyped-def]
        calls.setdefault(min(a, b), []).append(distmax)
        return inner_c(address, m, d, a, b, distmax, fromto)

    # Uncompiled, the limit calls MuJoCo's C function through ck.geom_distance (mujoco's
    # binding where that function cannot be found).
    monkeypatch.setattr(mujoco, "mj_geomDistance", spy)
    monkeypatch.setattr(ck, "geom_distance", spy_c)
    measured = limit.measure(data)
    assert calls[min(tet, ball)] == [DET]  # the mesh pair survived the broad phase: capped
    assert calls[s1] == [DET + REUSE_MARGIN]  # two spheres: measured beyond, for reuse
    # Within the detection distance: the spheres only, at their true distance and points.
    assert measured.idx.tolist() == [1]
    ft = np.zeros(6)
    assert measured.dist[0] == pytest.approx(inner(mj, data, s1, s1 + 1, 10.0, ft), abs=1e-12)
    np.testing.assert_allclose(measured.fromto[0], ft, atol=1e-12)
