"""Joint stops: a ``"self"`` pair that the joints' ranges alone keep from touching is left out
of the collision limit (its stop is the joint's), and one whose geoms can cross is kept.

The model is a Kuavo S45's ankle, generated with random names: a shin capsule sunk into the
ankle, its end 6 mm above the foot's plate at rest, two hinges (pitch, roll) between them.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel
from treeik.solvers import make_solver, make_target
from treeik.solvers.collision import CollisionSettings, pair_distances, select_pairs

#: A ball beside the plate keeps one pair watched (a limit with no pair is an error).
BALL = "ball"
SETTINGS = CollisionSettings(environment=[BALL], detection_distance=0.05)


def _ankle(pitch: float, seed: int) -> tuple[RobotModel, str, str]:
    """A shin welded to the world, an ankle pitch hinge of range ±``pitch`` [rad] and a roll
    hinge (±0.26 rad), the foot a plate; its shin and plate geom names."""
    rng = np.random.default_rng(seed)
    n = ["".join(rng.choice(list("abcdefghijk"), 6)) for _ in range(6)]
    xml = f"""<mujoco><compiler angle="radian"/><worldbody>
<geom name="{BALL}" type="sphere" size="0.02" pos="0.03 0.09 0.455"/>
<body name="{n[0]}" pos="0 0 0.5">
 <geom name="{n[1]}" type="capsule" size="0.04" fromto="0 0 0.34 0 0 0.006"/>
 <body name="{n[2]}"><joint name="{n[2]}j" axis="0 1 0" range="{-pitch} {pitch}"/>
  <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
  <body name="{n[3]}"><joint name="{n[3]}j" axis="1 0 0" range="-0.26 0.26"/>
   <geom name="{n[4]}" type="box" size="0.05 0.04 0.005" pos="0.03 0 -0.045"/>
   <site name="{n[5]}" pos="0.15 0 -0.05"/>
  </body>
 </body>
</body></worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), n[0]), n[1], n[4]


@pytest.mark.parametrize("seed", [0, 1])
def test_a_pair_the_joint_ranges_keep_apart_is_a_joint_stop(seed: int) -> None:
    """Within ±0.8 rad of pitch the shin never reaches the plate (its end 6 mm cos(pitch)
    above it): left out as a joint stop, random configurations never closer than the reason
    says, and never touching; with ±2 rad it would cross, and is watched."""
    model, shin, plate = _ankle(0.8, seed)
    chosen = select_pairs(model, SETTINGS, model.home_q())
    assert chosen.names == [(BALL, plate)]
    ((*_, why),) = [d for d in chosen.dropped if {d[0], d[1]} == {shin, plate}]
    assert why.startswith("joint stop"), why
    bound = float(why.split("keep it at least ")[1].split(" mm")[0]) / 1000
    assert 0 < bound < 0.0042  # 6 mm · cos(0.8) at best, less the grid's slack
    mj, data = model.mj, mujoco.MjData(model.mj)
    ids = [(mj.geom(shin).id, mj.geom(plate).id)]
    rng = np.random.default_rng(seed)
    lo, hi = model.lower_upper()
    closest = np.inf
    for _ in range(2000):
        data.qpos[:] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(mj, data)
        closest = min(closest, float(pair_distances(model, data, ids)[0]))
    assert bound - 1e-6 <= closest < 0.0045

    wide, shin, plate = _ankle(2.0, seed)
    chosen = select_pairs(wide, SETTINGS, wide.home_q())
    assert set(chosen.names) == {(BALL, plate), (shin, plate)}  # cos(2) < 0: it would cross


def test_a_joint_stop_lets_the_ankle_reach_its_range() -> None:
    """Toe target at 0.75 rad of pitch: without joint stops the limit held the plate at 5 mm
    (its rest distance, 6 mm, less 1 mm), the ankle stopped near acos(5/6) = 0.59 rad and the
    toe 2.4 cm short; as a joint stop the ankle reaches it, inside its range."""
    model, shin, plate = _ankle(0.8, 3)
    solver = make_solver("qp", model, collision={"environment": [BALL], "detection_distance": 0.05})
    mj, data = model.mj, mujoco.MjData(model.mj)
    site = next(mj.site(i).name for i in range(mj.nsite))
    goal = model.home_q().copy()
    goal[0] = 0.75
    data.qpos[:] = goal
    mujoco.mj_kinematics(mj, data)
    target = data.site(site).xpos.copy()
    q = model.home_q()
    for _ in range(300):
        q = solver.step(q, [make_target(site, target)], 0.01)
    data.qpos[:] = q
    mujoco.mj_kinematics(mj, data)
    assert np.linalg.norm(data.site(site).xpos - target) < 1e-3
    lo, hi = model.lower_upper()
    assert (q >= lo - 1e-9).all() and (q <= hi + 1e-9).all()
    ids = [(mj.geom(shin).id, mj.geom(plate).id)]
    assert float(pair_distances(model, data, ids)[0]) > 0
