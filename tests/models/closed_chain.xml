<!-- treeik test model (written for treeik, MIT): a planar five-bar closed loop and a
     two-finger gripper whose fingers are coupled, both as MJCF <equality> constraints.
     Chain A: a1, a2 (links of 1 m) from the origin; chain B: b1 (1 m along +y) and b2
     (a sqrt(2) m link back to chain A's tip) from (3, 0, 0). <connect> closes the loop at
     chain A's tip (2, 0, 0) in the home configuration (all joints 0), so the residual there
     is 0. finger2 = finger1 by <joint joint1="finger2" joint2="finger1"/>. -->
<mujoco model="closed_chain">
  <compiler angle="radian"/>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="obstacle" type="sphere" size="0.2" pos="1.0 1.2 0" contype="1" conaffinity="1"/>
    <body name="l1">
      <joint name="a1" type="hinge" axis="0 0 1" range="-3 3"/>
      <geom name="l1_geom" type="capsule" fromto="0 0 0 1 0 0" size="0.05" mass="1"
            contype="1" conaffinity="1"/>
      <body name="l2" pos="1 0 0">
        <joint name="a2" type="hinge" axis="0 0 1" range="-3 3"/>
        <geom name="l2_geom" type="capsule" fromto="0 0 0 1 0 0" size="0.05" mass="1"
              contype="1" conaffinity="1"/>
        <site name="tip" pos="1 0 0"/>
        <body name="finger_l" pos="1 0 0">
          <joint name="finger1" type="slide" axis="0 1 0" range="0 0.05"/>
          <geom type="box" size="0.02 0.02 0.02" mass="0.1"/>
          <site name="finger_l_site"/>
        </body>
        <body name="finger_r" pos="1 0 0">
          <joint name="finger2" type="slide" axis="0 -1 0" range="0 0.05"/>
          <geom type="box" size="0.02 0.02 0.02" mass="0.1"/>
        </body>
      </body>
    </body>
    <body name="m1" pos="3 0 0">
      <joint name="b1" type="hinge" axis="0 0 1" range="-3 3"/>
      <geom type="capsule" fromto="0 0 0 0 1 0" size="0.05" mass="1"/>
      <body name="m2" pos="0 1 0">
        <joint name="b2" type="hinge" axis="0 0 1" range="-3 3"/>
        <geom type="capsule" fromto="0 0 0 -1 -1 0" size="0.05" mass="1"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <connect name="loop" body1="m2" body2="l2" anchor="-1 -1 0"/>
    <joint name="fingers" joint1="finger2" joint2="finger1"/>
  </equality>
</mujoco>
