<!--
  "walker_biped": a test humanoid written the way many third-party MJCF files are, and unlike
  models/humanoid.xml, so that tests show treeik working on a model nobody tuned for it:

  * angles in DEGREES (MuJoCo's default compiler setting): joint ranges and body euler angles
    below are degrees; keyframe qpos values are radians regardless (MuJoCo never converts qpos);
  * a torso ("chest") root with an unnamed <freejoint/>, the pelvis ("hips") two bodies down;
  * body origins at segment middles, with the joints offset to the segment ends (joint pos);
  * childclass defaults per limb; oblique, unnormalised shoulder axes; a rotated hand body;
  * no sites at hands or feet: frames are bodies (l_foot, r_foot, l_hand, ...) and geoms
    (l_palm, r_palm, l_sole, ...); one IMU site on the chest;
  * a floor geom, a light and a camera in worldbody BEFORE the robot body (geoms are not
    bodies, so the chest is still body 1 and mink's ComTask sees the whole robot);
  * gravity, contacts and motors as in a simulation model (treeik ignores them);
  * a "stand" keyframe, no "home".
  Sizes: about 1.5 m; hip joints 0.36 m below the chest origin, thigh 0.36, shank 0.36, ankle
  0.05 above the sole.
-->
<mujoco model="walker_biped">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="implicitfast"/>

  <default>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
    <default class="robot">
      <joint type="hinge" limited="true" damping="2" armature="0.02" stiffness="0"/>
      <geom type="capsule" condim="3" friction="0.9 0.02 0.01" density="1000" rgba="0.8 0.6 0.45 1"/>
      <default class="leg">
        <geom rgba="0.3 0.4 0.7 1" density="1080"/>
        <default class="foot">
          <geom type="box" rgba="0.2 0.2 0.25 1"/>
          <joint damping="4"/>
        </default>
      </default>
      <default class="arm">
        <joint damping="1"/>
        <geom size="0.035" rgba="0.7 0.45 0.35 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <geom name="ground" type="plane" size="10 10 0.1" rgba="0.9 0.9 0.9 1"/>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <camera name="side" pos="0 -3 1.2" xyaxes="1 0 0 0 0 1"/>

    <body name="chest" pos="0 0 1.115648" childclass="robot">
      <freejoint/>
      <site name="imu" pos="0 0 0.05" size="0.01"/>
      <geom name="chest" fromto="0 -0.09 0 0 0.09 0" size="0.09"/>
      <geom name="upper_back" fromto="0 -0.06 0.12 0 0.06 0.12" size="0.07"/>

      <body name="head" pos="0 0 0.3">
        <joint name="neck" axis="0 0 1" pos="0 0 -0.12" range="-70 70"/>
        <geom name="head" type="sphere" size="0.1"/>
      </body>

      <body name="l_upper_arm" pos="0 0.21 0.1" childclass="arm">
        <joint name="l_shoulder1" axis="2 1 1" range="-85 60"/>
        <joint name="l_shoulder2" axis="0 -1 1" range="-85 60"/>
        <geom name="l_upper_arm" fromto="0 0 0 0 0 -0.27"/>
        <body name="l_lower_arm" pos="0 0 -0.27">
          <joint name="l_elbow" axis="0 -1 0" range="0 150"/>
          <geom name="l_lower_arm" fromto="0 0 -0.02 0 0 -0.23" size="0.03"/>
          <body name="l_hand" pos="0 0 -0.25" euler="0 0 -30">
            <joint name="l_wrist" axis="1 0 0" range="-60 60"/>
            <geom name="l_palm" type="sphere" pos="0 0 -0.06" size="0.04"/>
          </body>
        </body>
      </body>

      <body name="r_upper_arm" pos="0 -0.21 0.1" childclass="arm">
        <joint name="r_shoulder1" axis="2 -1 1" range="-60 85"/>
        <joint name="r_shoulder2" axis="0 1 1" range="-60 85"/>
        <geom name="r_upper_arm" fromto="0 0 0 0 0 -0.27"/>
        <body name="r_lower_arm" pos="0 0 -0.27">
          <joint name="r_elbow" axis="0 -1 0" range="0 150"/>
          <geom name="r_lower_arm" fromto="0 0 -0.02 0 0 -0.23" size="0.03"/>
          <body name="r_hand" pos="0 0 -0.25" euler="0 0 30">
            <joint name="r_wrist" axis="1 0 0" range="-60 60"/>
            <geom name="r_palm" type="sphere" pos="0 0 -0.06" size="0.04"/>
          </body>
        </body>
      </body>

      <!-- Abdomen: origin at its middle, the spine joints 8 cm above it. -->
      <body name="belly" pos="0 0 -0.18">
        <joint name="spine_z" axis="0 0 1" pos="0 0 0.08" range="-45 45"/>
        <joint name="spine_y" axis="0 1 0" pos="0 0 0.08" range="-75 30"/>
        <geom name="belly" fromto="0 -0.08 0 0 0.08 0" size="0.08"/>
        <body name="hips" pos="0 0 -0.14">
          <joint name="spine_x" axis="1 0 0" pos="0 0 0.07" range="-35 35"/>
          <geom name="hips" fromto="0 -0.08 0 0 0.08 0" size="0.09"/>

          <!-- Thigh origin at mid-thigh; the hip joints 0.18 above it (the hip centre). -->
          <body name="l_thigh" pos="0 0.09 -0.22" childclass="leg">
            <joint name="l_hip_x" axis="1 0 0" pos="0 0 0.18" range="-25 45"/>
            <joint name="l_hip_z" axis="0 0 1" pos="0 0 0.18" range="-40 40"/>
            <joint name="l_hip_y" axis="0 1 0" pos="0 0 0.18" range="-120 25"/>
            <geom name="l_thigh" fromto="0 0 0.16 0 0 -0.16" size="0.06"/>
            <body name="l_shin" pos="0 0 -0.36">
              <joint name="l_knee" axis="0 -1 0" pos="0 0 0.18" range="-150 0"/>
              <geom name="l_shin" fromto="0 0 0.16 0 0 -0.16" size="0.045"/>
              <!-- Foot origin at the sole centre; the ankle 5 cm behind and above it. -->
              <body name="l_foot" pos="0.05 0 -0.23" childclass="foot">
                <joint name="l_ankle_y" axis="0 1 0" pos="-0.05 0 0.05" range="-50 30"/>
                <joint name="l_ankle_x" axis="1 0 0" pos="-0.05 0 0.05" range="-30 30"/>
                <geom name="l_sole" size="0.11 0.045 0.025" pos="0 0 0.025"/>
              </body>
            </body>
          </body>

          <body name="r_thigh" pos="0 -0.09 -0.22" childclass="leg">
            <joint name="r_hip_x" axis="-1 0 0" pos="0 0 0.18" range="-25 45"/>
            <joint name="r_hip_z" axis="0 0 -1" pos="0 0 0.18" range="-40 40"/>
            <joint name="r_hip_y" axis="0 1 0" pos="0 0 0.18" range="-120 25"/>
            <geom name="r_thigh" fromto="0 0 0.16 0 0 -0.16" size="0.06"/>
            <body name="r_shin" pos="0 0 -0.36">
              <joint name="r_knee" axis="0 -1 0" pos="0 0 0.18" range="-150 0"/>
              <geom name="r_shin" fromto="0 0 0.16 0 0 -0.16" size="0.045"/>
              <body name="r_foot" pos="0.05 0 -0.23" childclass="foot">
                <joint name="r_ankle_y" axis="0 1 0" pos="-0.05 0 0.05" range="-50 30"/>
                <joint name="r_ankle_x" axis="-1 0 0" pos="-0.05 0 0.05" range="-30 30"/>
                <geom name="r_sole" size="0.11 0.045 0.025" pos="0 0 0.025"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="l_hip_y" joint="l_hip_y" gear="120"/>
    <motor name="l_knee" joint="l_knee" gear="120"/>
    <motor name="r_hip_y" joint="r_hip_y" gear="120"/>
    <motor name="r_knee" joint="r_knee" gear="120"/>
    <motor name="l_elbow" joint="l_elbow" gear="40"/>
    <motor name="r_elbow" joint="r_elbow" gear="40"/>
  </actuator>

  <keyframe>
    <!-- qpos in RADIANS (MuJoCo does not convert keyframes): chest (x y z, w x y z); neck;
         l arm (shoulder1, shoulder2, elbow, wrist); r arm; spine_z, spine_y; spine_x;
         l leg (hip_x, hip_z, hip_y, knee, ankle_y, ankle_x); r leg. Knees bent 0.4 rad,
         hips and ankles 0.2 rad the other way: the soles stay flat on the floor at z = 0. -->
    <key name="stand" qpos="0 0 1.115648  1 0 0 0  0  0 0 0.4 0  0 0 0.4 0  0 0  0  0 0 -0.2 -0.4 -0.2 0  0 0 -0.2 -0.4 -0.2 0"/>
  </keyframe>
</mujoco>
