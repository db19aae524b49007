"""The automatic map on a humanoid whose hinges are driven through gears, as MuJoCo Menagerie's
ToddlerBot 2xc and 2xm are: beside each driven hinge (hip yaw, shoulder yaw, forearm twist) a
leaf body holds the drive's own hinge, which a joint equality couples to the driven one. Read
as limbs, those leaves cut each arm at the shoulder (two jointed branches: fingers) and the
model was refused ("the left arm ... has no elbow"). Its legs are short beside its feet: the
left foot's outer toe corner, 9.8 cm from the ankle pitch, farther than the knee from the hip
(9.2 cm), made that pitch the knee; a leg's far end is now the sole's height under each hinge.
Its 9 cm hand on a 9 cm forearm put the wrist pitch 1.7 % farther from both arm ends than the
elbow, which took it for the elbow; a later hinge must now be 10 % farther."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from _humanoids import Names
from treeik.model import RobotModel
from treeik.retarget.automap import automatic_map, find_landmarks


def _toddler(seed: int, coupled: bool = True) -> tuple[str, dict[str, str]]:
    """A 0.4 m humanoid MJCF with random names at a random scale (0.85-1.15) with a ToddlerBot
    2xc's leg and arm offsets, a gear-drive leaf beside each hip yaw, shoulder yaw, forearm
    twist and wrist pitch (a joint equality coupling it to that hinge unless ``coupled`` is
    False), a 9 cm hand past the wrist pitch and a box foot turned half a turn about the
    vertical (its first bounding-box corner at the toe, as a mesh's frame may put it). Returns
    the MJCF and role -> body name."""
    rng = np.random.default_rng(seed)
    s = float(rng.uniform(0.85, 1.15))
    n, couples = Names(rng, "D"), []
    roles: dict[str, str] = {}

    def v(*xyz: float) -> str:
        return " ".join(f"{s * c:.5f}" for c in xyz)

    def body(role: str | None = None) -> str:
        name = n()
        if role:
            roles[role] = name
        return name

    def hinge(axis: str, lo: float, hi: float) -> tuple[str, str]:
        name = n()
        return name, f'<joint name="{name}" axis="{axis}" range="{lo} {hi}"/>'

    def geared(axis: str, lo: float, hi: float, at: tuple[float, float, float]) -> tuple[str, str]:
        """A driven hinge's joint and, beside it, the leaf body of its drive (coupled)."""
        driven, joint = hinge(axis, lo, hi)
        drive, drive_joint = hinge(axis, 1.2 * lo, 1.2 * hi)
        couples.append((driven, drive))
        leaf = f"""<body name="{body()}" pos="{v(*at)}">{drive_joint}
              <geom type="cylinder" size="{v(0.01, 0.004)}" contype="0" conaffinity="0"/></body>"""
        return joint, leaf

    def leg(side: str, y: float) -> str:
        yaw, gear = geared("0 0 1", -1.57, 1.57, (-0.019, 0, 0))
        return f"""
      <body name="{body()}" pos="{v(-0.023, y * 0.018, -0.048)}">{hinge("0 1 0", -2.36, 1.83)[1]}
        <geom type="box" size="{v(0.012, 0.012, 0.012)}"/>
        <body name="{body()}" pos="{v(0.019, y * 0.019, -0.024)}">{hinge("1 0 0", -0.79, 0.79)[1]}
          <geom type="box" size="{v(0.012, 0.012, 0.012)}"/>
          <body name="{body()}" pos="{v(-0.019, 0, -0.033)}">{yaw}
            <geom type="box" size="{v(0.015, 0.015, 0.012)}"/>{gear}
            <body name="{body(f"{side}_knee")}" pos="{v(0, -y * 0.019, -0.044)}">
              {hinge("0 1 0", 0.0, 2.09)[1]}
              <geom type="capsule" fromto="{v(0, 0, -0.01, 0, 0, -0.1)}" size="{v(0.015)}"/>
              <body name="{body()}" pos="{v(0, 0, -0.11)}">{hinge("0 1 0", -1.83, 0.96)[1]}
                <geom type="sphere" size="{v(0.012)}"/>
                <body name="{body(f"{side}_foot")}" pos="{v(-0.023, y * 0.019, 0)}">
                  {hinge("1 0 0", -1.22, 1.22)[1]}
                  <geom type="box" pos="{v(0.063, 0, -0.03)}" quat="0 0 0 1"
                        size="{v(0.06, 0.025, 0.009)}"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>"""

    def arm(side: str, y: float) -> str:
        yaw, gear = geared("0 0 1", -3.14, 3.14, (0.019, y * 0.024, -0.019))
        twist, twist_gear = geared("0 0 1", -3.14, 3.14, (0.019, y * 0.024, -0.019))
        pitch, pitch_gear = geared("0 1 0", -2.09, 2.09, (0, -y * 0.003, 0.024))
        return f"""
        <body name="{body()}" pos="{v(-0.02, y * 0.067, 0.102)}">{hinge("0 1 0", -3.0, 3.0)[1]}
          <geom type="sphere" size="{v(0.012)}"/>
          <body name="{body()}" pos="{v(0, y * 0.027, 0)}">{hinge("1 0 0", -0.44, 1.57)[1]}
            <geom type="box" size="{v(0.012, 0.012, 0.012)}"/>{gear}
            <body name="{body()}" pos="{v(0, 0, -0.025)}">{yaw}
              <geom type="capsule" fromto="{v(0, 0, -0.01, 0, 0, -0.05)}" size="{v(0.012)}"/>
              <body name="{body(f"{side}_elbow")}" pos="{v(0, 0, -0.061)}">
                {hinge("0 1 0", -2.27, 0.0)[1]}
                <geom type="box" size="{v(0.012, 0.012, 0.012)}"/>{twist_gear}
                <body name="{body()}" pos="{v(0, 0, -0.025)}">{twist}
                  <geom type="capsule" fromto="{v(0, 0, -0.01, 0, 0, -0.05)}" size="{v(0.011)}"/>
                  <body name="{body()}" pos="{v(0, 0, -0.061)}">{pitch}
                    <geom type="sphere" size="{v(0.01)}"/>{pitch_gear}
                    <body name="{body()}" pos="{v(0, 0, -0.022)}">{hinge("1 0 0", -1.57, 1.57)[1]}
                      <geom type="box" pos="{v(0, 0, -0.035)}" size="{v(0.012, 0.015, 0.035)}"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>"""

    legs = leg("left", 1.0) + leg("right", -1.0)  # drawn first: the names follow file order
    arms = arm("left", 1.0) + arm("right", -1.0)
    equality = "".join(
        f'<joint joint1="{a}" joint2="{b}" polycoef="0 -1 0 0 0"/>' for a, b in couples
    )
    xml = f"""<mujoco model="geared_{seed}">
  <compiler angle="radian"/>
  <worldbody>
    <body name="{body("pelvis")}" pos="0 0 {s * 0.28:.5f}">
      <freejoint name="{n()}"/>
      <geom type="box" size="{v(0.035, 0.045, 0.02)}"/>{legs}
      <body name="{body("chest")}" pos="{v(0, 0, 0.03)}">{hinge("0 0 1", -1.57, 1.57)[1]}
        <geom type="box" pos="{v(-0.015, 0, 0.07)}" size="{v(0.035, 0.05, 0.05)}"/>{arms}
        <body name="{body()}" pos="{v(0, 0, 0.14)}">
          <geom type="sphere" pos="{v(0, 0, 0.04)}" size="{v(0.04)}"/>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>{equality if coupled else ""}</equality>
</mujoco>"""
    return xml, roles


def _robot(xml: str, seed: int) -> RobotModel:
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"geared_{seed}")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gear_drives_beside_hinges_are_no_fingers_and_a_long_foot_no_knee(seed: int) -> None:
    """The map is found with each knee on the knee hinge's body, each elbow on the elbow's,
    each ankle on the foot, the arms' ends past their elbows, and no point on a drive leaf."""
    xml, roles = _toddler(seed)
    robot = _robot(xml, seed)
    mj = robot.mj
    lm = find_landmarks(robot)
    for side in ("left", "right"):
        assert mj.body(lm[f"{side}_knee"].body).name == roles[f"{side}_knee"]
        assert mj.body(lm[f"{side}_ankle"].body).name == roles[f"{side}_foot"]
        assert mj.body(lm[f"{side}_elbow"].body).name == roles[f"{side}_elbow"]
        wrist, elbow = lm[f"{side}_wrist"].point, lm[f"{side}_elbow"].point
        assert elbow[2] - wrist[2] > 0.1 * robot.mj.body(roles["pelvis"]).pos[2]  # below it
    assert mj.body(lm["pelvis"].body).name == roles["pelvis"]
    assert mj.body(lm["chest"].body).name == roles["chest"]
    leaves = {b for b in range(1, mj.nbody) if b not in set(mj.body_parentid[1:])}
    drives = {b for b in leaves if mj.body_jntnum[b] and mj.body_geomnum[b]}
    drives = {b for b in drives if mj.geom_contype[mj.body_geomadr[b]] == 0}
    assert len(drives) == 8  # hips, shoulders, forearms, wrists
    assert not {p.body for p in lm.values()} & drives
    keypoints = automatic_map(robot, "cmu").keypoints
    assert len(keypoints) == len(lm)  # every landmark mapped (the two hips as scaling points)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_same_leaves_uncoupled_are_fingers_and_cut_the_arm_at_the_shoulder(seed: int) -> None:
    """Without the joint equalities the leaves are free hinges beside the shoulders, which no
    structure tells from fingers: each arm is cut there (its "elbow" a shoulder hinge), as
    every arm was before the drives were read; the legs are unchanged."""
    xml, roles = _toddler(seed, coupled=False)
    robot = _robot(xml, seed)
    lm = find_landmarks(robot)
    for side in ("left", "right"):
        assert robot.mj.body(lm[f"{side}_knee"].body).name == roles[f"{side}_knee"]
        assert robot.mj.body(lm[f"{side}_elbow"].body).name != roles[f"{side}_elbow"]
        elbow = lm[f"{side}_elbow"].point
        assert abs(elbow[2] - lm["chest"].point[2]) < 0.01  # at the shoulder's height
