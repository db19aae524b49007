<!--
  The seed report's planar 2R arm: l1 = 3 m, l2 = 2 m, both joint axes along z.
  The tool site sits at the tip, (5, 0, 0) at q = 0, with the world's orientation,
  so the body-frame screws are B1 = [0 0 1 0 5 0], B2 = [0 0 1 0 2 0] as in the report.
-->
<mujoco model="planar_2r">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>

  <default>
    <joint damping="1" armature="0.01"/>
    <geom contype="0" conaffinity="0" density="100"/>
    <site size="0.06" rgba="1 1 0 1"/>
  </default>

  <worldbody>
    <light pos="2 2 8" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="7 7 0.05" pos="1 1 -0.3" rgba="0.88 0.88 0.88 1"/>
    <geom name="base" type="cylinder" size="0.3 0.15" pos="0 0 -0.15" rgba="0.3 0.3 0.35 1"/>
    <body name="link1">
      <joint name="joint1" type="hinge" axis="0 0 1" range="-3.141592653589793 3.141592653589793"/>
      <geom name="joint1_vis" type="cylinder" size="0.18 0.12" rgba="0.15 0.15 0.15 1"/>
      <geom name="link1_vis" type="capsule" fromto="0 0 0 3 0 0" size="0.1" rgba="0.20 0.45 0.85 1"/>
      <body name="link2" pos="3 0 0">
        <joint name="joint2" type="hinge" axis="0 0 1" range="-3.141592653589793 3.141592653589793"/>
        <geom name="joint2_vis" type="cylinder" size="0.16 0.12" rgba="0.15 0.15 0.15 1"/>
        <geom name="link2_vis" type="capsule" fromto="0 0 0 2 0 0" size="0.08" rgba="0.85 0.35 0.20 1"/>
        <site name="tool" pos="2 0 0"/>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0.2617993877991494 0.2617993877991494"/>
  </keyframe>
</mujoco>
