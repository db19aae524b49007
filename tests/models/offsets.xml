<!--
  A test model that no report describes: rotated bodies, joint pos offsets, two and three
  joints in one body, a slide and a hinge sharing a body, a joint with a nonzero `ref`, and
  frames deep in two branches (sites, a body and a geom).
-->
<mujoco model="offsets">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <geom contype="0" conaffinity="0" type="capsule" size="0.03"/>
  </default>
  <worldbody>
    <body name="base" pos="0.1 -0.2 0.3" euler="0.3 -0.2 0.5">
      <joint name="a1" type="hinge" axis="0.3 0.4 0.866" pos="0.05 0.02 -0.01" range="-2 2"/>
      <joint name="a2" type="hinge" axis="1 0 0" pos="0 0.1 0" range="-2 2"/>
      <geom name="base_geom" fromto="0 0 0 0 0 0.4"/>
      <body name="upper" pos="0 0 0.4" quat="0.9 0.1 -0.3 0.2">
        <joint name="b_slide" type="slide" axis="0.2 1 0.1" range="-0.3 0.3"/>
        <joint name="b_hinge" type="hinge" axis="0 1 0" pos="0.02 0 0.05" ref="0.3" range="-1.5 2"/>
        <geom fromto="0 0 0 0.3 0 0.1"/>
        <body name="left" pos="0.3 0 0.1" euler="0 0.7 -0.4">
          <joint name="l1" type="hinge" axis="0 0 1" pos="0 0.03 0" range="-2.5 2.5"/>
          <joint name="l2" type="hinge" axis="1 1 0" range="-2 2"/>
          <joint name="l3" type="slide" axis="0 0 1" pos="0.1 0 0" range="-0.2 0.4"/>
          <geom name="left_geom" fromto="0 0 0 0 0.25 0" euler="0.2 0 0"/>
          <site name="left_tip" pos="0 0.25 0" euler="0.4 -1.1 2.0"/>
        </body>
        <body name="right" pos="-0.1 0.05 0.2" axisangle="1 -1 0.5 1.2">
          <joint name="r1" type="hinge" axis="0 1 0" pos="0.02 -0.02 0.04" range="-2 2"/>
          <geom fromto="0 0 0 0.2 0 0"/>
          <body name="right_hand" pos="0.2 0 0" euler="1.0 0.2 -0.3">
            <joint name="r2" type="hinge" axis="1 0 0.2" range="-2 2"/>
            <geom fromto="0 0 0 0.1 0.1 0"/>
            <site name="right_tip" pos="0.1 0.1 0" quat="0.5 0.5 -0.5 0.5"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
