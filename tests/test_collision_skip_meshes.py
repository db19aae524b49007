"""The step guard's measurement skips no pair within the detection distance, on mesh links
driven into each other (issue 23 item 4: the collision check after the step).

Each tick's end is measured once (:meth:`~treeik.solvers.collision_limit.WatchedLimit.measure`
with ``leave_out``): the broad phase and the distances kept from earlier ticks, less how far
the geoms may have moved since, skip ``mj_geomDistance`` for the pairs they prove beyond the
detection distance, and leave out those they prove farther than their minimum plus a margin.
On a generated arm of convex meshes (random names, hulls of random points) swept through a
mesh trunk, every tick's measurement is checked against measuring every pair with the same
call: the pairs within the detection distance are the measured ones (the same distances, bit
for bit) and the left-out ones (each bound at most its true distance and above its minimum).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel
from treeik.solvers import make_solver, make_target
from treeik.solvers.jit import available

DT = 1.0 / 120.0
SETTING = {"minimum_distance": 0.01, "detection_distance": 0.05, "gain": 0.85 * DT}
JIT_MODES = [
    False,
    pytest.param(True, marks=pytest.mark.skipif(not available(), reason="Numba unavailable")),
]


def _hull(rng: np.random.Generator, half: tuple[float, float, float], n: int = 40) -> str:
    """``n`` random points on an ellipsoid of half axes ``half`` [m]: MuJoCo's mesh is their
    convex hull."""
    p = rng.normal(size=(n, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * np.array(half)
    return " ".join(f"{v:.5f}" for v in p.ravel())


def _arm(name: list[str], side: float) -> str:
    """A three-link mesh arm on hinges at the trunk's ``side`` (+1 left, -1 right)."""
    return f"""
      <body name="{name[0]}" pos="0 {0.16 * side} 0.18">
        <joint type="hinge" axis="1 0 0" range="-2.6 2.6"/>
        <joint type="hinge" axis="0 1 0" range="-2.6 2.6"/>
        <geom type="mesh" mesh="{name[3]}" pos="0 0 -0.12"/>
        <body name="{name[1]}" pos="0 0 -0.25">
          <joint type="hinge" axis="0 1 0" range="-2.6 2.6"/>
          <geom type="mesh" mesh="{name[4]}" pos="0 0 -0.11"/>
          <body name="{name[2]}" pos="0 0 -0.23">
            <joint type="hinge" axis="1 0 0" range="-1.5 1.5"/>
            <geom type="mesh" mesh="{name[5]}" pos="0 0 -0.05"/>
          </body>
        </body>
      </body>"""


def _model(seed: int) -> tuple[RobotModel, tuple[str, str]]:
    """A floating mesh trunk and two three-link mesh arms on hinges, random names; the two
    hands' body names."""
    rng = np.random.default_rng(seed)
    name = [f"x{rng.integers(1 << 30):x}" for _ in range(14)]
    meshes = f'<mesh name="{name[0]}" vertex="{_hull(rng, (0.1, 0.12, 0.22))}"/>'
    for i in (3, 9):  # each arm's upper arm, forearm and hand
        meshes += f'<mesh name="{name[i]}" vertex="{_hull(rng, (0.03, 0.03, 0.11))}"/>'
        meshes += f'<mesh name="{name[i + 1]}" vertex="{_hull(rng, (0.025, 0.025, 0.1))}"/>'
        meshes += f'<mesh name="{name[i + 2]}" vertex="{_hull(rng, (0.035, 0.02, 0.045))}"/>'
    xml = f"""
<mujoco>
  <compiler angle="radian"/>
  <asset>{meshes}</asset>
  <worldbody>
    <body name="{name[1]}" pos="0 0 1"><joint type="hinge" axis="0 0 1" range="-0.5 0.5"/>
      <geom type="mesh" mesh="{name[0]}"/>{_arm(name[6:9] + name[3:6], 1.0)}{
        _arm(name[12:14] + name[2:3] + name[9:12], -1.0)
    }
    </body>
  </worldbody>
</mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml)), (name[8], name[2])


def _hand_targets(hands: tuple[str, str], k: int) -> list:
    """The two hands swept across the trunk's front and through it, crossing each other."""
    s, c = np.sin(2.0 * np.pi * k / 150.0), np.cos(3.0 * k / 50.0)
    return [
        make_target(hands[0], [0.1 + 0.05 * c, -0.2 * s, 0.85 + 0.1 * s]),
        make_target(hands[1], [0.1 - 0.05 * c, 0.2 * s, 0.9 - 0.1 * s]),
    ]


@pytest.mark.parametrize("jit", JIT_MODES, ids=["python", "compiled"])
@pytest.mark.parametrize("seed", [1, 2])
def test_the_check_after_the_step_skips_no_pair_within_the_detection_distance(
    seed: int, jit: bool
) -> None:
    """300 ticks of the hand swept through the trunk: after every tick, the guard's
    measurement of its end holds every pair within the detection distance, measured (the
    same distance as measuring it again, bit for bit) or left out (its bound at most its
    distance and above its minimum: the next tick checks its row); no pair beyond it is
    measured as within. The sweep brings pairs within the detection distance on most
    ticks and to their minimum; the reuse skips the measurement of most pairs."""
    model, hands = _model(seed)
    solver = make_solver("qp", model, collision=SETTING, jit=jit, posture_cost=0.05)
    limit = solver._guard.limit
    assert len(limit._pair_list) >= 4  # the hands with the trunk, each other, the forearms
    mj, det = model.mj, SETTING["detection_distance"]
    check = mujoco.MjData(mj)
    caps = limit._caps(det)
    q = model.home_q()
    within_ticks = measured_total = all_total = 0
    closest = np.inf
    for k in range(300):
        q = solver.step(q, _hand_targets(hands, k), DT)
        m = limit._recall(q.tobytes())  # the guard's measurement of this tick's end
        assert m is not None, k
        check.qpos[:] = q
        mujoco.mj_kinematics(mj, check)
        true = np.array(
            [
                mujoco.mj_geomDistance(mj, check, a, b, caps[i], np.zeros(6))
                for i, (a, b) in enumerate(limit._pair_list)
            ]
        )
        within = set(np.flatnonzero(true <= det - 1e-12).tolist())
        measured, left = set(m.idx.tolist()), set(m.left.tolist())
        assert within <= measured | left and measured <= within, (k, measured, left, within)
        assert np.array_equal(m.dist, true[m.idx]), k  # the same call, the same bits
        assert np.all(m.left_lower <= true[m.left] + 1e-12), k
        assert np.all(m.left_lower > limit.pair_minimum[m.left]), k
        within_ticks += bool(within)
        closest = min(closest, float(true.min()))
        measured_total += m.idx.size
        all_total += len(limit._pair_list)
    assert solver.failed_ticks == 0
    assert within_ticks >= 150, within_ticks  # pairs within the detection distance
    assert closest < SETTING["minimum_distance"] + 0.003, closest  # held near the minimum
    assert measured_total < 0.8 * all_total, (measured_total, all_total)
