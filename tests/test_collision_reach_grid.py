"""The sampled out-of-reach bound measures few of its grid's points and gives the full scan's
bound bit for bit (collision_reach._grid_minimum): on a Unitree G1 the full scans were most of
a retarget's pair selection (~1 s of CPU on a loaded machine)."""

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
    configurations: Callable[[np.ndarray], np.ndarray],
    distance: Callable[[np.ndarray], float],
    enough: Callable[[float], bool],
) -> float:
    """Every grid point in scan order (the bound before the pruning), stopping when enough."""
    best = math.inf
    idx = np.array(list(itertools.product(range(n), repeat=len(per_step))))
    for q in configurations(idx):
        best = min(best, distance(q))
        if enough(best):
            break
    return best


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
    pruned = _bounds(mj, pair, 0.05)[0]
    assert calls[0] < 21**3 / 4, calls[0]  # 220 of the 3-hinge grid's 9,261 points
    monkeypatch.setattr(collision_reach, "_grid_minimum", _scan)
    calls[0] = 0
    full = _bounds(mj, pair, 0.05)[0]
    assert calls[0] == 21**3  # the full scan: every point
    assert pruned == full and full > 0.05  # out of reach, by the same bound to the bit


def test_every_pair_bound_equals_the_full_scan_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every pair of the bundled humanoid, at the detection distance and at 0 (joint stops)."""
    mj = load_model("humanoid").mj
    geoms = robot_geoms(mj).tolist()
    pairs = list(itertools.combinations(geoms, 2))
    calls = _counted(monkeypatch)
    pruned = {need: _bounds(mj, pairs, need) for need in (0.0, 0.05)}
    measured = calls[0]
    monkeypatch.setattr(collision_reach, "_grid_minimum", _scan)
    calls[0] = 0
    full = {need: _bounds(mj, pairs, need) for need in (0.0, 0.05)}
    assert pruned == full
    finite = sum(math.isfinite(b) for b in full[0.0])
    assert finite > 10  # many pairs were bounded by the sampling or the tree
    assert measured < calls[0] / 4  # 35,295 of 345,587 points
