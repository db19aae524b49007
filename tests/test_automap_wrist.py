"""The automatic map's wrist point on an arm whose wrist joints are not co-located (issue 23
item 3: joints off their limits): a Kuavo S45's wrist pitch sits 21 mm past its roll, and the
point nearest all three wrist axes (10.5 mm from each) kept the pitch on a stop reaching for
the hand's last millimetres. The point is where the first axes meet, which no wrist joint
moves."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from _humanoids import Names, humanoid_xml
from treeik.model import RobotModel
from treeik.retarget.automap import automatic_map

TURN = 0.3  # [rad]: each wrist hinge is turned this far both ways


def _humanoid(seed: int) -> tuple[str, list[str]]:
    """A 1.3 m humanoid MJCF with random link names whose wrists are a forearm twist (along the
    forearm), a roll at the forearm's end and a pitch ``gap`` (15-30 mm) past the roll; and the
    wrist hinges' names."""
    rng = np.random.default_rng(seed)
    gap = float(rng.uniform(0.015, 0.03))
    names, wrists = Names(rng, "W"), []
    h = names.hinge

    def ankle() -> str:
        return f"""
          <body name="{names()}" pos="0 0 -0.34">
            {h("0 1 0", -0.8, 0.6)}{h("1 0 0", -0.3, 0.3)}
            <geom type="box" pos="0.04 0 -0.04" size="0.11 0.045 0.02"/>
          </body>"""

    def forearm() -> str:
        return f"""
            <geom type="capsule" fromto="0 0 -0.03 0 0 -0.10" size="0.03"/>
            <body name="{names()}" pos="0 0 -0.12">
              {h("0 0 1", -1.5, 1.5, wrists)}
              <geom type="capsule" fromto="0 0 -0.01 0 0 -0.10" size="0.028"/>
              <body name="{names()}" pos="0 0 -0.12">
                {h("1 0 0", -1.2, 0.7, wrists)}
                <geom type="sphere" size="0.02" contype="0" conaffinity="0"/>
                <body name="{names()}" pos="0 0 {-gap:.4f}">
                  {h("0 1 0", -0.7, 0.7, wrists)}
                  <geom type="box" pos="0 0 -0.05" size="0.015 0.035 0.05"/>
                </body>
              </body>
            </body>"""

    xml = humanoid_xml(f"spread_wrist_{seed}", names, hip_y=0.09, pelvis_half_width=0.12,
                       ankle=ankle, forearm=forearm)  # fmt: skip
    return xml, wrists


def _point(mj: mujoco.MjModel, data: mujoco.MjData, frame: str, offset: np.ndarray) -> np.ndarray:
    b = mj.body(frame.removeprefix("body:")).id
    return data.xpos[b] + data.xmat[b].reshape(3, 3) @ offset


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_spread_wrists_point_is_moved_by_none_of_its_joints(seed: int) -> None:
    """Each wrist hinge turned ±0.3 rad from rest moves the map's hand point by under 0.1 mm
    (at the point nearest all three axes: by 4-9 mm, the pitch's lever times the turn)."""
    xml, wrists = _humanoid(seed)
    robot = RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"spread_wrist_{seed}")
    mj = robot.mj
    hands = [k for k in automatic_map(robot, "cmu").keypoints if k.source.endswith("Hand")]
    assert len(hands) == 2 and len(wrists) == 6
    data = mujoco.MjData(mj)
    moved = 0.0
    for k in hands:
        offset = np.asarray(k.offset, float)
        data.qpos[:] = mj.qpos0
        mujoco.mj_kinematics(mj, data)
        rest = _point(mj, data, k.frame, offset)
        for w in wrists:
            for turn in (-TURN, TURN):
                data.qpos[:] = mj.qpos0
                data.qpos[mj.joint(w).qposadr[0]] = turn
                mujoco.mj_kinematics(mj, data)
                moved = max(moved, float(np.linalg.norm(_point(mj, data, k.frame, offset) - rest)))
    assert moved < 1e-4, moved
