"""The automatic map's head point on a head without neck joints (treeik.retarget.automap):
above the shoulder line's centre, so where the head's geom sits fore and aft does not turn the
chest's rest frame, whose pitch only the chest -> head line fixes (issue 23 item 3: limb
angles on a ToddlerBot)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from treeik.model import load_model
from treeik.retarget.align import align
from treeik.retarget.automap import automatic_map
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import _with_points
from treeik.retarget.samples import sample_clip
from treeik.retarget.targets import rest_q

HOP = sample_clip("cmu_131_03_hop.bvh")
_INERTIAL = '<inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>'


def _humanoid_xml(head_ahead: float = 0.008, head_up: float = 0.031) -> str:
    """A small humanoid (0.47 m, a ToddlerBot's proportions): free pelvis; waist yaw and roll (no
    joint pitches the trunk); hips pitch-roll-yaw, knees, ankle pitch-roll; shoulders
    pitch-roll-yaw, elbows; a head welded to the torso, its geom's bottom head_up above the
    shoulder line and head_ahead in front of it."""

    def leg(side: str, y: float) -> str:
        return f"""
      <body name="{side}_hip_a" pos="0 {y} -0.05">{_INERTIAL}
        <joint name="{side}_hp" axis="0 1 0" range="-1.5 2.3"/>
        <body name="{side}_hip_b">{_INERTIAL}
          <joint name="{side}_hr" axis="1 0 0" range="-0.8 0.8"/>
          <body name="{side}_thigh">
            <joint name="{side}_hy" axis="0 0 1" range="-1.5 1.5"/>
            <geom type="capsule" fromto="0 0 -0.01 0 0 -0.12" size="0.018"/>
            <body name="{side}_shin" pos="0 0 -0.131">
              <joint name="{side}_knee" axis="0 1 0" range="0 2.1"/>
              <geom type="capsule" fromto="0 0 -0.01 0 0 -0.09" size="0.015"/>
              <body name="{side}_ankle_a" pos="0 0 -0.1">{_INERTIAL}
                <joint name="{side}_ap" axis="0 1 0" range="-1 1"/>
                <body name="{side}_foot">
                  <joint name="{side}_ar" axis="1 0 0" range="-0.6 0.6"/>
                  <geom type="box" pos="0.025 0 -0.03" size="0.063 0.025 0.009"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>"""

    def arm(side: str, y: float, s: float) -> str:
        return f"""
        <body name="{side}_sho_a" pos="0 {y} 0">{_INERTIAL}
          <joint name="{side}_sp" axis="0 1 0" range="-3 1.5"/>
          <body name="{side}_sho_b">{_INERTIAL}
            <joint name="{side}_sr" axis="{s} 0 0" range="-0.3 1.5"/>
            <body name="{side}_upper">
              <joint name="{side}_sy" axis="0 0 1" range="-2.5 2.5"/>
              <geom type="capsule" fromto="0 0 -0.01 0 0 -0.075" size="0.013"/>
              <body name="{side}_fore" pos="0 0 -0.087">
                <joint name="{side}_el" axis="0 1 0" range="-2.2 0"/>
                <geom type="capsule" fromto="0 0 -0.01 0 0 -0.1" size="0.012"/>
                <body name="{side}_hand" pos="0 0 -0.111">
                  <geom type="sphere" size="0.015"/>
                </body>
              </body>
            </body>
          </body>
        </body>"""

    return f"""<mujoco model="toddlike">
  <worldbody>
    <body name="pelvis" pos="0 0 0.322">
      <freejoint/>
      <geom type="box" size="0.03 0.05 0.02"/>
      {leg("l", 0.037)}{leg("r", -0.037)}
      <body name="torso" pos="0 0 0.02">
        <joint name="waist_yaw" axis="0 0 1" range="-1 1"/>
        <joint name="waist_roll" axis="1 0 0" range="-0.5 0.5"/>
        <geom type="box" pos="0 0 0.05" size="0.03 0.06 0.05"/>
        <body name="shoulders" pos="0 0 0.098">
          {arm("l", 0.094, -1)}{arm("r", -0.094, 1)}
          <body name="head" pos="{head_ahead} 0 {head_up + 0.025}">
            <geom type="sphere" size="0.025"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _trunk_lean_deg(head_ahead: float, tmp_path: Path) -> float:
    """Median over the clip's first 2 s of the angle between the chest target's up (the
    robot's rest line pelvis -> chest point in the chest's frame, turned by the chest's
    orientation target) and the targets' own line pelvis -> chest [deg]. The trunk has no
    pitch joint, so the robot meets both targets only where they agree."""
    path = tmp_path / "small.xml"
    path.write_text(_humanoid_xml(head_ahead))
    model = load_model(path)
    m = automatic_map(model, "cmu")
    robot = _with_points(model, m, floating=True)
    al = align(load_motion(HOP).slice(0.0, 2.0), m, robot, rest_q(robot, m))
    assert al.rotations is not None
    names = [k.source for k in m.keypoints]
    p, c = names.index("Hips"), names.index("Spine1")
    up = al.rest_rotations[c].T @ (al.rest_points[c] - al.rest_points[p])
    aimed = np.einsum("tij,j->ti", al.rotations[:, c], up / np.linalg.norm(up))
    line = al.positions[:, c] - al.positions[:, p]
    cos = np.einsum("ti,ti->t", aimed, line) / np.linalg.norm(line, axis=-1)
    return float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))


def test_the_heads_place_does_not_turn_the_chest(tmp_path: Path) -> None:
    """A 0.47 m humanoid (a ToddlerBot's proportions) whose head geom sits 31 mm above its
    shoulder line and 0, 15 or 30 mm ahead of it (a ToddlerBot's: 8 mm): the angle between
    the chest's orientation target and the pelvis -> chest line (6.6 degrees: the actor's own
    spine) stays within a degree; with the head point at the geom's centre it ran 6.6, 22.5
    and 40.6 degrees (11.4 at 8 mm; the real robot's trunk leaned back 9 degrees)."""
    leans = [_trunk_lean_deg(ahead, tmp_path) for ahead in (0.0, 0.015, 0.03)]
    assert max(leans) - min(leans) < 1.0, leans
