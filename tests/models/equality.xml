<!--
  A test model with MJCF equality constraints: a gripper whose two fingers are coupled by a
  joint equality (as Franka Panda's are), and a four-bar closed loop whose last link is pinned
  back to the base by a connect. A third constraint starts inactive (active="false").
-->
<mujoco model="equality">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <geom contype="0" conaffinity="0" type="capsule" size="0.02"/>
  </default>
  <worldbody>
    <body name="palm" pos="0 0 0.5">
      <joint name="wrist" type="hinge" axis="0 0 1" range="-2 2"/>
      <geom fromto="0 0 0 0 0 0.1"/>
      <body name="left_finger" pos="0 0.05 0.1">
        <joint name="finger_joint1" type="slide" axis="0 1 0" range="0 0.04"/>
        <geom fromto="0 0 0 0 0 0.05"/>
        <site name="left_tip" pos="0 0 0.05"/>
      </body>
      <body name="right_finger" pos="0 -0.05 0.1">
        <joint name="finger_joint2" type="slide" axis="0 -1 0" range="0 0.04"/>
        <geom fromto="0 0 0 0 0 0.05"/>
        <site name="right_tip" pos="0 0 0.05"/>
      </body>
    </body>
    <body name="crank" pos="1 0 0">
      <joint name="crank_joint" type="hinge" axis="0 1 0" range="-1 1"/>
      <geom fromto="0 0 0 0 0 0.3"/>
      <body name="coupler" pos="0 0 0.3">
        <joint name="coupler_joint" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom fromto="0 0 0 0.4 0 0"/>
        <body name="rocker" pos="0.4 0 0">
          <joint name="rocker_joint" type="hinge" axis="0 1 0" range="-2 2"/>
          <geom fromto="0 0 0 0 0 -0.3"/>
          <site name="rocker_end" pos="0 0 -0.3"/>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint name="fingers" joint1="finger_joint1" joint2="finger_joint2"/>
    <connect body1="rocker" body2="world" anchor="0 0 -0.3"/>
    <joint joint1="wrist" joint2="crank_joint" active="false"/>
  </equality>
</mujoco>
