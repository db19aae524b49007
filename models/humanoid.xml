<!--
  A humanoid of human proportions for multi-end-effector IK, written for treeik.

  Kinematic model: geoms are visual only (contype=0 conaffinity=0) and gravity is off, as in the
  other bundled models; masses exist so that the centre of mass (mink's ComTask) is human-like.
  Collision geoms (class "collision", names ending in "_collision") are simpler capsules and
  spheres for collision avoidance (treeik's QP setting `collision`): contype/conaffinity bit 2,
  geom group 3 (not drawn by default) and mass 0, so they change neither the masses, the centre
  of mass nor the look. The floor collides on bit 2 as well.
  Units: metres, radians, kg. World: x forward, y to the robot's left, z up; floor at z = 0.

  Proportions (why the numbers below are what they are): segment lengths and heights are rough
  anthropometric fractions of the standing height H = 1.60 m (Drillis & Contini, as tabulated in
  Winter, "Biomechanics and Motor Control of Human Movement"):
    ankle height         0.039 H = 0.062      hip joint height  0.530 H = 0.848
    thigh (hip-knee)     0.245 H = 0.392      shank (knee-ankle) 0.246 H = 0.394
    foot length          0.152 H = 0.243      foot width        0.055 H = 0.088
    shoulder height      0.818 H = 1.309      biacromial width  0.259 H = 0.414 (joints at +-0.19)
    upper arm            0.186 H = 0.298      forearm           0.146 H = 0.234
    hand                 0.108 H = 0.173      head: top at 1.0 H, chin at 0.870 H = 1.392
  Hip joint centres are 0.17 m apart (+-0.085). Masses come from geom volumes at density
  1000 kg/m^3 (close to soft tissue; head 1100), with sizes chosen so each segment lands near
  Dempster's mass fractions of a 57.7 kg body (thigh 0.100, shank 0.0465, foot 0.0145,
  upper arm 0.028, forearm 0.016, hand 0.006, head+neck 0.081, thorax+abdomen 0.355, pelvis 0.142).

  Joint sign conventions. Left and right axes are mirrored (right = left reflected in the xz
  plane, i.e. roll and yaw axes negated) so that both sides share one range and one meaning:
    hip_pitch, knee, shoulder_pitch, elbow, wrist_pitch: positive = flexion;
    ankle_pitch: positive = dorsiflexion (toes up);
    hip_roll, shoulder_roll: positive = abduction (limb away from the midline);
    ankle_roll: positive = inversion (sole turned toward the midline);
    hip_yaw, shoulder_yaw: positive = external rotation; wrist_roll: positive = pronation;
    waist_pitch / neck_pitch: positive = bend forward / look down; waist_roll: positive = lean
    right; waist_yaw / neck_yaw: positive = turn left.
  Ranges are typical active ranges of motion of an adult, rounded (table in models/README.md).

  Several joints sit away from their body's origin (joint pos offsets), as on real robots:
  the torso's origin is the chest centre with the waist joints at the lumbar spine 0.20 m below;
  the head's origin is the skull centre with the neck joints at its base; the foot's origin is the
  sole centre (site left_foot / right_foot) with the ankle 0.06 m behind and 0.062 m above it;
  the hand's origin is the palm centre (site left_hand / right_hand) with the wrist 0.08 m above.

  qpos0 (all hinges 0, pelvis at z = 0.918): legs straight, arms hanging straight, soles on the
  floor. The `home` keyframe bends the knees by 0.3 rad (hips and ankles 0.15 rad each, so the
  soles stay flat and under the hips), abducts the shoulders 0.1 rad and flexes the elbows
  0.25 rad; the pelvis is lowered so that the soles are again at z = 0.

  The pelvis is the FIRST body in worldbody: mink's ComTask reads subtree_com[1].
-->
<mujoco model="humanoid">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>

  <default>
    <joint type="hinge" damping="1" armature="0.01"/>
    <geom contype="0" conaffinity="0" density="1000"/>
    <site size="0.02" rgba="1 0.9 0 1" group="2"/>
    <default class="trunk">
      <geom rgba="0.55 0.58 0.55 1"/>
    </default>
    <default class="skin">
      <!-- Head and neck: 1100 kg/m^3 (bone-heavy, Dempster), 4.6 kg = 0.081 of the body. -->
      <geom rgba="0.90 0.75 0.62 1" density="1100"/>
    </default>
    <default class="left">
      <geom rgba="0.25 0.50 0.85 1"/>
    </default>
    <default class="right">
      <geom rgba="0.85 0.35 0.25 1"/>
    </default>
    <default class="collision">
      <!-- mass 0: the body's inertia stays the visual geoms' (density ignored when mass is set). -->
      <geom contype="2" conaffinity="2" group="3" mass="0" rgba="0.2 0.8 0.3 0.4"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.92 0.92 0.92" rgb2="0.82 0.82 0.82" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <!-- Root first: mink's ComTask uses subtree_com[1], the subtree of worldbody's first child. -->
    <body name="pelvis" pos="0 0 0.918" childclass="trunk">
      <!-- 0.918 = hip joint height 0.848 + 0.07 from the hip joint centres up to the pelvis centre. -->
      <freejoint name="root"/>
      <site name="pelvis"/>
      <!-- Pelvis block, bi-iliac width ~0.29 m: 0.18 x 0.29 x 0.16 m = 8.4 kg. -->
      <geom name="pelvis" type="box" size="0.09 0.145 0.08" pos="0 0 -0.01"/>
      <geom name="pelvis_collision" class="collision" type="capsule" size="0.085" fromto="0 -0.07 -0.01 0 0.07 -0.01"/>

      <!-- ============================== left leg ============================== -->
      <body name="left_thigh" pos="0 0.085 -0.07" childclass="left">
        <!-- Hip: a ball joint in the body, as three hinges through the hip joint centre. -->
        <joint name="left_hip_pitch" axis="0 -1 0" range="-0.5 2.1"/>
        <joint name="left_hip_roll" axis="1 0 0" range="-0.5 0.8"/>
        <joint name="left_hip_yaw" axis="0 0 1" range="-0.7 0.8"/>
        <geom name="left_thigh" type="capsule" size="0.065" fromto="0 0 -0.02 0 0 -0.372"/>
        <geom name="left_thigh_collision" class="collision" type="capsule" size="0.065" fromto="0 0 -0.02 0 0 -0.372"/>
        <body name="left_shin" pos="0 0 -0.392">
          <joint name="left_knee" axis="0 1 0" range="0 2.35"/>
          <geom name="left_shin" type="capsule" size="0.046" fromto="0 0 -0.02 0 0 -0.36"/>
          <geom name="left_shin_collision" class="collision" type="capsule" size="0.046" fromto="0 0 -0.02 0 0 -0.36"/>
          <!-- Origin at the sole centre; the ankle is 0.06 behind and 0.062 above it. -->
          <body name="left_foot" pos="0.06 0 -0.456">
            <joint name="left_ankle_pitch" pos="-0.06 0 0.062" axis="0 -1 0" range="-0.87 0.52"/>
            <joint name="left_ankle_roll" pos="-0.06 0 0.062" axis="-1 0 0" range="-0.35 0.6"/>
            <geom name="left_foot" type="box" size="0.1215 0.044 0.02" pos="0 0 0.02"/>
            <geom name="left_foot_collision" class="collision" type="capsule" size="0.03" fromto="-0.09 0 0.03 0.09 0 0.03"/>
            <site name="left_foot"/>
          </body>
        </body>
      </body>

      <!-- ============================== right leg (mirror) ============================== -->
      <body name="right_thigh" pos="0 -0.085 -0.07" childclass="right">
        <joint name="right_hip_pitch" axis="0 -1 0" range="-0.5 2.1"/>
        <joint name="right_hip_roll" axis="-1 0 0" range="-0.5 0.8"/>
        <joint name="right_hip_yaw" axis="0 0 -1" range="-0.7 0.8"/>
        <geom name="right_thigh" type="capsule" size="0.065" fromto="0 0 -0.02 0 0 -0.372"/>
        <geom name="right_thigh_collision" class="collision" type="capsule" size="0.065" fromto="0 0 -0.02 0 0 -0.372"/>
        <body name="right_shin" pos="0 0 -0.392">
          <joint name="right_knee" axis="0 1 0" range="0 2.35"/>
          <geom name="right_shin" type="capsule" size="0.046" fromto="0 0 -0.02 0 0 -0.36"/>
          <geom name="right_shin_collision" class="collision" type="capsule" size="0.046" fromto="0 0 -0.02 0 0 -0.36"/>
          <body name="right_foot" pos="0.06 0 -0.456">
            <joint name="right_ankle_pitch" pos="-0.06 0 0.062" axis="0 -1 0" range="-0.87 0.52"/>
            <joint name="right_ankle_roll" pos="-0.06 0 0.062" axis="1 0 0" range="-0.35 0.6"/>
            <geom name="right_foot" type="box" size="0.1215 0.044 0.02" pos="0 0 0.02"/>
            <geom name="right_foot_collision" class="collision" type="capsule" size="0.03" fromto="-0.09 0 0.03 0.09 0 0.03"/>
            <site name="right_foot"/>
          </body>
        </body>
      </body>

      <!-- ============================== torso ============================== -->
      <!-- Origin at the chest centre (z = 1.198 standing); waist joints at the lumbar spine. -->
      <body name="torso" pos="0 0 0.28">
        <joint name="waist_yaw" pos="0 0 -0.2" axis="0 0 1" range="-0.8 0.8"/>
        <joint name="waist_roll" pos="0 0 -0.2" axis="1 0 0" range="-0.5 0.5"/>
        <joint name="waist_pitch" pos="0 0 -0.2" axis="0 1 0" range="-0.5 1.4"/>
        <!-- Thorax 11.2 kg, shoulder girdle 3.0 kg, abdomen 5.8 kg: 20 kg with the lungs' volume. -->
        <geom name="chest" type="box" size="0.09 0.13 0.12"/>
        <geom name="shoulders" type="capsule" size="0.05" fromto="0 -0.16 0.1 0 0.16 0.1"/>
        <geom name="abdomen" type="capsule" size="0.085" fromto="0 -0.07 -0.15 0 0.07 -0.15"/>
        <geom name="chest_collision" class="collision" type="capsule" size="0.11" fromto="0 -0.04 0 0 0.04 0"/>
        <geom name="abdomen_collision" class="collision" type="capsule" size="0.085" fromto="0 -0.07 -0.15 0 0.07 -0.15"/>

        <!-- Head origin at the skull centre (z = 1.515 standing, top of head at 1.60). -->
        <body name="head" pos="0 0 0.317" childclass="skin">
          <!-- Axial rotation low in the neck (C7 level), nodding at the skull base. -->
          <joint name="neck_yaw" pos="0 0 -0.177" axis="0 0 1" range="-1.4 1.4"/>
          <joint name="neck_pitch" pos="0 0 -0.105" axis="0 1 0" range="-1.05 0.87"/>
          <geom name="neck" type="capsule" size="0.05" fromto="0 0 -0.175 0 0 -0.07"/>
          <geom name="head" type="ellipsoid" size="0.1 0.08 0.085"/>
          <geom name="head_collision" class="collision" type="sphere" size="0.1"/>
          <!-- Nose, so the face direction (+x) is visible. -->
          <geom name="nose" type="sphere" size="0.018" pos="0.095 0 -0.01"/>
          <site name="head"/>
        </body>

        <!-- ============================== left arm ============================== -->
        <body name="left_upper_arm" pos="0 0.19 0.111" childclass="left">
          <joint name="left_shoulder_pitch" axis="0 -1 0" range="-1.05 3.1"/>
          <joint name="left_shoulder_roll" axis="1 0 0" range="-0.4 2.8"/>
          <joint name="left_shoulder_yaw" axis="0 0 1" range="-1.2 1.5"/>
          <geom name="left_upper_arm" type="capsule" size="0.042" fromto="0 0 -0.03 0 0 -0.27"/>
          <geom name="left_upper_arm_collision" class="collision" type="capsule" size="0.042" fromto="0 0 -0.03 0 0 -0.27"/>
          <body name="left_forearm" pos="0 0 -0.298">
            <joint name="left_elbow" axis="0 -1 0" range="0 2.5"/>
            <geom name="left_forearm" type="capsule" size="0.035" fromto="0 0 -0.02 0 0 -0.215"/>
            <geom name="left_forearm_collision" class="collision" type="capsule" size="0.035" fromto="0 0 -0.02 0 0 -0.215"/>
            <!-- Origin at the palm centre, 0.08 below the wrist; palm faces the body (-y). -->
            <body name="left_hand" pos="0 0 -0.314">
              <joint name="left_wrist_roll" pos="0 0 0.08" axis="0 0 -1" range="-1.4 1.4"/>
              <joint name="left_wrist_pitch" pos="0 0 0.08" axis="-1 0 0" range="-1.2 1.4"/>
              <geom name="left_hand" type="box" size="0.04 0.015 0.0865" pos="0 0 -0.0065"/>
              <geom name="left_hand_collision" class="collision" type="capsule" size="0.035" fromto="0 0 0.04 0 0 -0.06"/>
              <site name="left_hand"/>
            </body>
          </body>
        </body>

        <!-- ============================== right arm (mirror) ============================== -->
        <body name="right_upper_arm" pos="0 -0.19 0.111" childclass="right">
          <joint name="right_shoulder_pitch" axis="0 -1 0" range="-1.05 3.1"/>
          <joint name="right_shoulder_roll" axis="-1 0 0" range="-0.4 2.8"/>
          <joint name="right_shoulder_yaw" axis="0 0 -1" range="-1.2 1.5"/>
          <geom name="right_upper_arm" type="capsule" size="0.042" fromto="0 0 -0.03 0 0 -0.27"/>
          <geom name="right_upper_arm_collision" class="collision" type="capsule" size="0.042" fromto="0 0 -0.03 0 0 -0.27"/>
          <body name="right_forearm" pos="0 0 -0.298">
            <joint name="right_elbow" axis="0 -1 0" range="0 2.5"/>
            <geom name="right_forearm" type="capsule" size="0.035" fromto="0 0 -0.02 0 0 -0.215"/>
            <geom name="right_forearm_collision" class="collision" type="capsule" size="0.035" fromto="0 0 -0.02 0 0 -0.215"/>
            <body name="right_hand" pos="0 0 -0.314">
              <joint name="right_wrist_roll" pos="0 0 0.08" axis="0 0 1" range="-1.4 1.4"/>
              <joint name="right_wrist_pitch" pos="0 0 0.08" axis="1 0 0" range="-1.2 1.4"/>
              <geom name="right_hand" type="box" size="0.04 0.015 0.0865" pos="0 0 -0.0065"/>
              <geom name="right_hand_collision" class="collision" type="capsule" size="0.035" fromto="0 0 0.04 0 0 -0.06"/>
              <site name="right_hand"/>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Light and floor after the robot: worldbody's children stay robot-first. -->
    <light pos="0 -3 4" dir="0 0.6 -1" directional="true"/>
    <geom name="floor" type="plane" size="4 4 0.05" material="grid" contype="2" conaffinity="2"/>
  </worldbody>

  <keyframe>
    <!-- qpos: root (x y z, quaternion w x y z), then left leg, right leg, waist, neck, left arm,
         right arm, in that body order. Knees 0.3, hips and ankles 0.15: shank and thigh tilt
         0.15 rad each way, the soles stay flat; pelvis z = 0.07 + (0.392 + 0.394) cos 0.15 + 0.062. -->
    <key name="home" qpos="0 0 0.9091740672577293  1 0 0 0  0.15 0 0 0.3 0.15 0  0.15 0 0 0.3 0.15 0  0 0 0  0 0  0 0.1 0 0.25 0 0  0 0.1 0 0.25 0 0"/>
  </keyframe>
</mujoco>
