"""The sampled out-of-reach bound measures few of its grid's points (collision_reach._grid_minimum):
without a need, the full scan's bound bit for bit; against a need, the same verdict (above it or
not) from fewer points still, a far pair's bound then only shown above the need. On a Unitree G1
the full scans were most of a retarget's pair selection (~1 s of CPU on a loaded machine)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import mujoco
import numpy as np
import pytest

from treeik.model import load_model
from treeik.solvers import collision_reach
from treeik.solvers.collision_pairs import robot_geoms
from treeik.solvers.collision_reach import Reach

# Three hinges whose ranges keep the arm's tip off a ball beside it: the tree's bound cannot
# tell (the ball is within the arm's length), the sampled one can.
ARM = """<mujoco><compiler angle="radian"/><worldbody>
<geom name="ball" type="sphere" size="0.1" pos="0 0.45 0"/>
<body name="l1"><joint name="a1" axis="0 0 1" range="-0.3 0.3"/>
  <geom name="g1" type="capsule" fromto="0.03 0 0 0.17 0 0" size="0.02"/>
  <body name="l2" pos="0.2 0 0"><joint name="a2" axis="0 0 1" range="-0.3 0.3"/>
    <geom name="g2" type="box" pos="0.1 0 0" size="0.07 0.02 0.02"/>
    <body name="l3" pos="0.2 0 0"><joint name="a3" axis="0 0 1" range="-0.3 0.3"/>
      <geom name="tip" type="sphere" pos="0.15 0 0" size="0.02"/>
    </body></body></body>
</worldbody></mujoco>"""


def _scan(
    n: int,
    per_step: list[float],
    measure: collision_reach.Measure,
    stops: tuple[Callable[[float], bool], Callable[[np.ndarray], np.ndarray]],
) -> float:
    """Every grid point in scan order (the bound before the pruning), stopping when enough."""
    idx = np.array(list(itertools.product(range(n), repeat=len(per_step))))
    return measure(idx, np.full(idx.shape[0], -np.inf), math.inf)[1]


@pytest.fixture(autouse=True)
def stepped(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each grid point through ``mj_kinematics`` and ``mujoco.mj_geomDistance`` from Python,
    where the counts below see them (the compiled grid gives the same bounds to 1e-12 m:
    tests/test_posed_distances.py)."""
    monkeypatch.setattr(collision_reach.collision_jit, "compiled_now", lambda: None)


def _counted(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]
    real = mujoco.mj_geomDistance

    def counting(*args: object) -> float:
        calls[0] += 1
        return real(*args)

    monkeypatch.setattr(mujoco, "mj_geomDistance", counting)
    return calls


def _bounds(mj: mujoco.MjModel, pairs: list[tuple[int, int]], need: float | None) -> list[float]:
    reach = Reach(mj)
    return [reach.lower_bound(a, b, need) for a, b in pairs]


def test_the_tip_off_the_ball_is_bounded_from_few_grid_points(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    mj = mujoco.MjModel.from_xml_string(ARM)
    pair = [(mj.geom("ball").id, mj.geom("tip").id)]
    calls = _counted(monkeypatch)
    pruned = _bounds(mj, pair, None)[0]
    assert calls[0] < 21**3 / 4, calls[0]  # 220 of the 3-hinge grid's 9,261 points
    monkeypatch.setattr(collision_reach, "_grid_minimum", _scan)
    calls[0] = 0
    full = _bounds(mj, pair, None)[0]
    assert calls[0] == 21**3  # the full scan: every point
    assert pruned == full and full > 0.05  # out of reach, by the same bound to the bit


def test_every_pair_bound_equals_the_full_scan_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every pair of the bundled humanoid: without a need the full scan's bound to the bit; at
    the detection distance and at 0 (joint stops) the same verdict, and a bound above the need
    is never above the full scan's (a lower bound still)."""
    mj = load_model("humanoid").mj
    geoms = robot_geoms(mj).tolist()
    pairs = list(itertools.combinations(geoms, 2))
    needs = (None, 0.0, 0.05)
    calls = _counted(monkeypatch)
    pruned = {need: _bounds(mj, pairs, need) for need in needs}
    measured = calls[0]
    monkeypatch.setattr(collision_reach, "_grid_minimum", _scan)
    calls[0] = 0
    full = {need: _bounds(mj, pairs, need) for need in needs}
    assert pruned[None] == full[None]
    for need in (0.0, 0.05):
        assert [b > need for b in pruned[need]] == [b > need for b in full[need]]
        assert all(p <= f for p, f in zip(pruned[need], full[need], strict=True))
        assert [p for p in pruned[need] if p <= need] == [f for f in full[need] if f <= need]
    finite = sum(math.isfinite(b) for b in full[0.0])
    assert finite > 10  # many pairs were bounded by the sampling or the tree
    assert measured < calls[0] / 4  # 201,120 of 907,653 points


# Three hinges on one vertical axis turn a sphere around a ball on that axis: the distance never
# changes (130 mm; the exact bound, less the grid's slack, 113.5 mm), yet each hinge's lever
# lets it move 22 mm a step, so no point near the minimum can be ruled out as the minimum.
FLAT = """<mujoco><compiler angle="radian"/><worldbody>
<geom name="ball" type="sphere" size="0.1" pos="0 0 0.15"/>
<body name="l1"><inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
  <joint name="a1" axis="0 0 1" range="-0.5 0.5"/>
  <body name="l2"><inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
    <joint name="a2" axis="0 0 1" range="-0.5 0.5"/>
    <body name="l3"><joint name="a3" axis="0 0 1" range="-0.5 0.5"/>
      <geom name="tip" type="sphere" pos="0.2 0 0" size="0.02"/>
</body></body></body></worldbody></mujoco>"""


def test_a_far_flat_pair_is_proven_out_of_reach_from_few_points(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Against the detection distance the flat pair is shown out of reach from the coarse grid
    and a few more points (341 of 9,261), its bound then below the exact one but above the need;
    random configurations are never closer than either."""
    mj = mujoco.MjModel.from_xml_string(FLAT)
    pair = [(mj.geom("ball").id, mj.geom("tip").id)]
    calls = _counted(monkeypatch)
    exact = _bounds(mj, pair, None)[0]
    assert calls[0] == 21**3  # the exact minimum: every point
    calls[0] = 0
    proven = _bounds(mj, pair, 0.05)[0]
    assert calls[0] < 21**3 / 10, calls[0]
    assert 0.05 < proven < exact
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(0)
    closest = math.inf
    for q in rng.uniform(-0.5, 0.5, (200, 3)):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        closest = min(closest, mujoco.mj_geomDistance(mj, data, *pair[0], 1.0, np.zeros(6)))
    assert exact <= closest and closest == pytest.approx(0.13, abs=1e-9)


def test_a_bound_proven_against_a_smaller_need_does_not_answer_a_larger_one() -> None:
    """Cached per model: the flat pair's bound against 0 (a joint stop's need, 47.5 mm: shown
    above 0 only) must not answer the detection distance (50 mm), which the pair is out of."""
    mj = mujoco.MjModel.from_xml_string(FLAT)
    a, b = mj.geom("ball").id, mj.geom("tip").id
    reach = Reach(mj)
    low = reach.cached_bound(a, b, 0.0)
    assert 0.0 < low < 0.05
    assert reach.cached_bound(a, b, 0.05) == Reach(mj).lower_bound(a, b, 0.05) > 0.05
    assert reach.cached_bound(a, b, 0.0) == low  # its own need: the kept bound


# A bar turning about its own long axis (a2) beside a ball, tilted a little by a1: every point of
# the bar is within 36 mm of a2's axis but up to 310 mm from its anchor.
_BAR = " ".join(f"{x} {y} {z}" for x in (-0.02, 0.02) for y in (-0.03, 0.03) for z in (-0.15, 0.15))
BAR = f"""<mujoco><compiler angle="radian"/><asset><mesh name="bar" vertex="{_BAR}"/></asset>
<worldbody><geom name="ball" type="sphere" size="0.03" pos="0.09 0 0.2"/>
<body name="l1"><inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
  <joint name="a1" axis="1 0 0" range="-0.2 0.2"/>
  <body name="l2"><joint name="a2" axis="0 0 1" range="-1.5 1.5"/>
    <geom name="bar" type="mesh" mesh="bar" pos="0 0 0.16"/>
</body></body></worldbody></mujoco>"""


def test_a_bar_about_its_own_axis_is_bounded_from_fewer_points(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The grid's pruning reads how far the bar's points are from each hinge's axis (at most
    36 mm from a2's), not from its anchor (310 mm): the full scan's bound bit for bit from 595
    of the 1,681 points (1,291 with the anchor's lever), and as a joint stop the same verdict
    from 123 (989); the slack, and so the bound, is the anchor's."""
    mj = mujoco.MjModel.from_xml_string(BAR)
    pair = [(mj.geom("ball").id, mj.geom("bar").id)]
    calls = _counted(monkeypatch)
    exact = _bounds(mj, pair, None)[0]
    assert calls[0] < 700, calls[0]
    calls[0] = 0
    stop = Reach(mj).lower_bound(*pair[0], 0.0, 0.001)
    assert calls[0] < 300, calls[0]
    monkeypatch.setattr(collision_reach, "_grid_minimum", _scan)
    assert exact == _bounds(mj, pair, None)[0] == pytest.approx(0.01059, abs=1e-5)
    assert 0.001 < stop <= Reach(mj).lower_bound(*pair[0], 0.0, 0.001)


def test_the_axis_lever_bounds_how_far_a_turn_moves_every_point() -> None:
    """Each hinge's lever from its axis (Reach._axis_lever: the bar's vertices, the humanoid's
    capsules by their centres and bounding radii) bounds how far any point of the geom moves
    when that hinge turns by δ from 300 random configurations (chord <= lever · δ), and is at
    most the lever from the anchor."""
    rng = np.random.default_rng(11)
    tighter = 0  # the bar's a2 (the humanoid's capsules hang straight off their joints)
    for mj in (mujoco.MjModel.from_xml_string(BAR), load_model("humanoid").mj):
        reach, data = Reach(mj), mujoco.MjData(mj)
        hinge = [j for j in range(mj.njnt) if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        for g in range(mj.ngeom):
            path = reach._path(int(mj.geom_bodyid[g]), 0)
            for j, lever, tight in reach._levers(g, path):
                if j not in hinge or not math.isfinite(tight):
                    continue
                assert tight <= lever
                tighter += tight < lever - 1e-6
                for _ in range(30):
                    q = mj.qpos0.copy()
                    for k in hinge:
                        q[mj.jnt_qposadr[k]] = rng.uniform(-1.0, 1.0)
                    delta = rng.uniform(-0.5, 0.5)
                    ends = []
                    for turn in (0.0, delta):
                        data.qpos[:] = q
                        data.qpos[mj.jnt_qposadr[j]] += turn
                        mujoco.mj_kinematics(mj, data)
                        ends.append(_points(mj, data, g))
                    moved = np.linalg.norm(ends[1] - ends[0], axis=1).max()
                    assert moved <= tight * abs(delta) + 1e-9
    assert tighter >= 1


def _points(mj: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """A mesh's vertices in the world, or a primitive's centre and its bounding sphere's six
    extreme points along the geom's axes."""
    R = data.geom_xmat[g].reshape(3, 3)
    if mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
        m = int(mj.geom_dataid[g])
        V = mj.mesh_vert[mj.mesh_vertadr[m] : mj.mesh_vertadr[m] + mj.mesh_vertnum[m]]
        return data.geom_xpos[g] + V @ R.T
    pts = data.geom_xpos[g] + float(mj.geom_rbound[g]) * np.r_[np.eye(3), -np.eye(3)] @ R.T
    return np.r_[data.geom_xpos[g][None], pts]
