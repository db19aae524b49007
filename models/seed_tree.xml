<!--
  The branched robot of the seed report ("Humanoid Robot Control", ME F366), as MJCF.

  Geometry follows the report's link lengths and home poses M1, M2, M3 exactly.
  Joint axes follow the report's screw-axis list for J1-J7; J8 and J9 use the values
  consistent with the link lengths (see models/README.md for the discrepancy).
  Units: metres and radians. Kinematic model: geoms are visual only (no contacts); each link's
  capsule has a twin of class "collision" (name "Ln_collision", contype/conaffinity bit 2,
  group 3, mass 0: masses and looks unchanged) for treeik's collision avoidance.
-->
<mujoco model="seed_tree">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>

  <default>
    <joint damping="1" armature="0.01"/>
    <geom contype="0" conaffinity="0" density="100"/>
    <default class="link">
      <geom type="capsule" size="0.12"/>
    </default>
    <default class="hinge_vis">
      <geom type="cylinder" size="0.22 0.22" rgba="0.15 0.15 0.15 1"/>
    </default>
    <default class="slide_vis">
      <geom type="box" size="0.2 0.2 0.2" rgba="0.35 0.35 0.35 1"/>
    </default>
    <default class="collision">
      <geom type="capsule" size="0.12" contype="2" conaffinity="2" group="3" mass="0" rgba="0.2 0.8 0.3 0.4"/>
    </default>
    <site size="0.08" rgba="1 1 0 1"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.92 0.92 0.92" rgb2="0.82 0.82 0.82" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light pos="0 -4 14" dir="0 0.3 -1"/>
    <geom name="floor" type="plane" size="8 12 0.05" pos="0 -3 -0.5" material="grid"/>
    <geom name="pedestal" type="cylinder" size="0.6 0.25" pos="0 0 -0.25" rgba="0.3 0.3 0.35 1"/>

    <!-- Trunk: J1 -> J2 -> J3 -> J4 along +z (J1J2 = 2, J2J3 = 3, J3J4 = 1). -->
    <body name="L1" pos="0 0 0">
      <joint name="J1" type="hinge" axis="1 0 0" range="-1.5707963267948966 1.5707963267948966"/>
      <geom class="hinge_vis" name="J1_vis" euler="0 1.5707963267948966 0"/>
      <geom class="link" name="L1_vis" fromto="0 0 0 0 0 2" rgba="0.20 0.45 0.85 1"/>
      <geom class="collision" name="L1_collision" fromto="0 0 0 0 0 2"/>
      <body name="L2" pos="0 0 2">
        <joint name="J2" type="hinge" axis="1 0 0" range="-1.5707963267948966 1.5707963267948966"/>
        <geom class="hinge_vis" name="J2_vis" euler="0 1.5707963267948966 0"/>
        <geom class="link" name="L2_vis" fromto="0 0 0 0 0 3" rgba="0.20 0.45 0.85 1"/>
        <geom class="collision" name="L2_collision" fromto="0 0 0 0 0 3"/>
        <body name="L3" pos="0 0 3">
          <joint name="J3" type="hinge" axis="1 0 0" range="-1.5707963267948966 1.5707963267948966"/>
          <geom class="hinge_vis" name="J3_vis" euler="0 1.5707963267948966 0"/>
          <geom class="link" name="L3_vis" fromto="0 0 0 0 0 1" rgba="0.20 0.45 0.85 1"/>
          <geom class="collision" name="L3_collision" fromto="0 0 0 0 0 1"/>
          <body name="L4" pos="0 0 1">
            <joint name="J4" type="hinge" axis="0 0 1" range="-1.5707963267948966 1.5707963267948966"/>
            <geom class="hinge_vis" name="J4_vis"/>

            <!-- Branch 1: J4 -> J5 -> E1 along +y (J4J5 = 2, J5E1 = 2). -->
            <geom class="link" name="L4_vis" fromto="0 0 0 0 2 0" rgba="0.85 0.35 0.20 1"/>
            <geom class="collision" name="L4_collision" fromto="0 0 0 0 2 0"/>
            <body name="L5" pos="0 2 0">
              <joint name="J5" type="hinge" axis="1 0 0" range="-1.5707963267948966 1.5707963267948966"/>
              <geom class="hinge_vis" name="J5_vis" euler="0 1.5707963267948966 0"/>
              <geom class="link" name="L5_vis" fromto="0 0 0 0 2 0" rgba="0.85 0.35 0.20 1"/>
              <geom class="collision" name="L5_collision" fromto="0 0 0 0 2 0"/>
              <!-- M1: rotation about x by +90 deg, at (0, 4, 6). -->
              <site name="E1" pos="0 2 0" xyaxes="1 0 0 0 0 1"/>
            </body>

            <!-- Branch 2: J4 -> J6 (slide) -> J7 -> J8 -> E2, and J8 -> J9 (slide) -> E3. -->
            <geom class="link" name="L6_vis" fromto="0 0 0 0 -1 0" rgba="0.25 0.70 0.35 1"/>
            <geom class="collision" name="L6_collision" fromto="0 0 0 0 -1 0"/>
            <body name="L6" pos="0 -1 0">
              <joint name="J6" type="slide" axis="0 1 0" range="-0.5 1.5"/>
              <geom class="slide_vis" name="J6_vis"/>
              <geom class="link" name="L7_vis" fromto="0 0 0 0 -2 0" rgba="0.25 0.70 0.35 1"/>
              <geom class="collision" name="L7_collision" fromto="0 0 0 0 -2 0"/>
              <body name="L7" pos="0 -2 0">
                <joint name="J7" type="hinge" axis="0 0 1" range="-1.5707963267948966 1.5707963267948966"/>
                <geom class="hinge_vis" name="J7_vis"/>
                <geom class="link" name="L8_vis" fromto="0 0 0 3 0 0" rgba="0.25 0.70 0.35 1"/>
                <geom class="collision" name="L8_collision" fromto="0 0 0 3 0 0"/>
                <body name="L8" pos="3 0 0">
                  <joint name="J8" type="hinge" axis="0 0 1" range="-1.5707963267948966 1.5707963267948966"/>
                  <geom class="hinge_vis" name="J8_vis"/>
                  <geom class="link" name="L9_vis" fromto="0 0 0 0 0 -1" rgba="0.25 0.70 0.35 1"/>
                  <geom class="collision" name="L9_collision" fromto="0 0 0 0 0 -1"/>
                  <!-- M2: rotation about x by 180 deg, at (3, -3, 5). -->
                  <site name="E2" pos="0 0 -1" xyaxes="1 0 0 0 -1 0"/>
                  <geom class="link" name="L10_vis" fromto="0 0 0 0 -6 0" rgba="0.60 0.30 0.75 1"/>
                  <geom class="collision" name="L10_collision" fromto="0 0 0 0 -6 0"/>
                  <body name="L9" pos="0 -6 0">
                    <joint name="J9" type="slide" axis="0 1 0" range="-1 11"/>
                    <geom class="slide_vis" name="J9_vis"/>
                    <geom class="link" name="L11_vis" fromto="0 0 0 0 -1 0" rgba="0.60 0.30 0.75 1"/>
                    <geom class="collision" name="L11_collision" fromto="0 0 0 0 -1 0"/>
                    <!-- M3: rotation about x by -90 deg, at (3, -10, 6). -->
                    <site name="E3" pos="0 -1 0" xyaxes="1 0 0 0 0 -1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <!-- The report's zero configuration: all joints at 0, end-effectors at M1, M2, M3. -->
    <key name="home" qpos="0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
