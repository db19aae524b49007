"""A closed linkage's dependent equality rows: held by the QP as an independent set.

The model is generated here (no Menagerie file): a planar parallelogram whose closing link is
held by two ``connect`` equalities offset along the hinge axis, as Menagerie's ToddlerBot 2xc
holds its neck: 6 rows on 3 hinges, of rank 2 (the two connects' in-plane rows repeat each
other, the rows along the axis are 0), and one connect's sites 14 µm apart, the other's
together, so that linearised the rows are also slightly inconsistent. Held as they are, every
QP tick fails (daqp: no solution; measured on main 83b2e35).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel, equalities, equality_residual
from treeik.solvers import make_solver, make_target

DT = 1 / 120
# One closing site on the coupler 14 µm off the rocker's (no pose closes both connects).
OFF = 1.4e-5

LINKAGE = f"""
<mujoco model="parallelogram">
  <compiler angle="radian"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="crank">
      <joint name="crank" type="hinge" axis="0 1 0" range="-1.2 1.2"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.005" mass="0.1"/>
      <body name="coupler" pos="0 0 0.1">
        <joint name="coupler" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.005" mass="0.1"/>
        <site name="mid" pos="0.1 0 0.02"/>
        <site name="close_a" pos="{0.2 + OFF} 0 0"/>
        <site name="close_b" pos="0.2 0.05 0"/>
      </body>
    </body>
    <body name="rocker" pos="0.2 0 0">
      <joint name="rocker" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.005" mass="0.1"/>
      <site name="tip_a" pos="0 0 0.1"/>
      <site name="tip_b" pos="0 0.05 0.1"/>
    </body>
  </worldbody>
  <equality>
    <connect name="close_a" site1="close_a" site2="tip_a"/>
    <connect name="close_b" site1="close_b" site2="tip_b"/>
  </equality>
</mujoco>
"""


@pytest.fixture(scope="module")
def linkage() -> RobotModel:
    return RobotModel(mujoco.MjModel.from_xml_string(LINKAGE), name="parallelogram")


def test_independent_rows_keep_the_least_squares_solutions() -> None:
    """Repeated, slightly inconsistent rows: the kept rows' solutions are the least-squares
    ones; full-rank rows are returned as they are."""
    from treeik.solvers.terms.equality import independent_rows

    rng = np.random.default_rng(7)
    A0 = rng.normal(size=(2, 5))
    A = np.vstack((A0, A0 + 1e-9 * rng.normal(size=(2, 5)), np.zeros((1, 5))))
    b = np.concatenate((rng.normal(size=2), np.zeros(3)))
    b[2:4] = b[:2] + 1e-3  # the repeat asks for 1 mm more: no Δq meets all five rows
    kept = independent_rows(A, b)
    assert kept.A.shape == (2, 5)
    dq = np.linalg.lstsq(kept.A, kept.b, rcond=None)[0]  # the kept rows' least-norm solution
    np.testing.assert_allclose(dq, np.linalg.lstsq(A, b, rcond=1e-6)[0], atol=1e-12)
    np.testing.assert_allclose(A0 @ dq, b[:2] + 5e-4, atol=1e-6)  # halfway: least squares
    full = independent_rows(A0, b[:2])
    assert full.A is A0 and np.array_equal(full.b, b[:2])


def test_a_closed_linkage_moves_and_stays_closed(linkage: RobotModel) -> None:
    """The parallelogram follows a target on its coupler (every tick solved; on main every
    tick failed and it never moved), its loop held to least squares by MuJoCo's residual."""
    ids = [e.id for e in equalities(linkage)]
    data = mujoco.MjData(linkage.mj)
    data.qpos[:] = linkage.home_q()
    start = equality_residual(linkage, data, ids)
    assert 1e-5 < start < 2e-5  # the sites' 14 µm
    solver = make_solver("qp", linkage)
    lo, hi = linkage.lower_upper()
    q = linkage.home_q()
    for k in range(240):  # the crank swung to 0.6 rad over 2 s
        a = 0.6 * min(1.0, k / 120)
        aim = [0.1 + 0.1 * np.sin(a), 0.0, 0.1 * np.cos(a) + 0.02]  # the level coupler's
        q = solver.step(q, [make_target("mid", aim)], DT)
        assert np.all(np.isfinite(q)) and np.all(q >= lo) and np.all(q <= hi)
    assert solver.failed_ticks == 0, solver.last_status
    names = [j.name for j in linkage.joints]
    crank, coupler, rocker = (q[names.index(n)] for n in ("crank", "coupler", "rocker"))
    assert crank == pytest.approx(0.6, abs=0.02)  # the crank went where the target led it
    # A parallelogram, but for the 14 µm on 0.1 m links (1.4e-4 rad): rocker = crank, and the
    # coupler stays level.
    assert rocker == pytest.approx(crank, abs=5e-4)
    assert coupler == pytest.approx(-crank, abs=5e-4)
    data.qpos[:] = q
    end = equality_residual(linkage, data, ids)
    # Least squares between the two connects: half the 14 µm on each.
    assert end == pytest.approx(OFF / 2, abs=1e-6)
