<!--
  InterAgent humanoid: 15 bodies (pelvis root), 28 PD-actuated hinge DoF.
  Z is up, the humanoid faces +x, its left is +y. Standing pelvis height 0.93 m, about 1.6 m tall,
  48.7 kg. Every 3-DoF joint is three hinges composed in the order y (flexion), x (ab/adduction),
  z (twist); MuJoCo applies them intrinsically, R = R_y R_x R_z, so the singular pose of a limb is
  pointing straight sideways (rare in the interactions we model) rather than straight forward.
  Joint ranges are in degrees (compiler angle="degree"); PD targets are radians.
  Self-collision inside one agent is off (contype/conaffinity are set per agent by the scene
  builder); the two agents collide with each other and with the floor.
-->
<mujoco model="interagent_humanoid">
  <compiler angle="degree" inertiafromgeom="true" autolimits="true"/>
  <default>
    <joint type="hinge" damping="2" armature="0.02" limited="true"/>
    <geom condim="3" friction="1.0 0.05 0.01" solref="0.01 1" rgba="0.8 0.6 0.4 1"/>
    <position inheritrange="1" forcelimited="true"/>
    <default class="spine">
      <joint damping="5"/>
      <position kp="800" kv="80" forcerange="-300 300"/>
    </default>
    <default class="neck">
      <joint damping="1"/>
      <position kp="80" kv="8" forcerange="-50 50"/>
    </default>
    <default class="shoulder">
      <position kp="300" kv="30" forcerange="-150 150"/>
    </default>
    <default class="elbow">
      <position kp="200" kv="20" forcerange="-100 100"/>
    </default>
    <default class="hip">
      <joint damping="4"/>
      <position kp="500" kv="50" forcerange="-300 300"/>
    </default>
    <default class="knee">
      <joint damping="4"/>
      <position kp="500" kv="50" forcerange="-300 300"/>
    </default>
    <default class="ankle">
      <position kp="300" kv="30" forcerange="-150 150"/>
    </default>
  </default>

  <worldbody>
    <body name="pelvis" pos="0 0 0.93">
      <freejoint name="root"/>
      <geom name="pelvis" type="capsule" fromto="0 -0.07 0 0 0.07 0" size="0.09" mass="7.5"/>
      <body name="torso" pos="0 0 0.12">
        <joint name="abdomen_y" axis="0 1 0" range="-30 75" class="spine"/>
        <joint name="abdomen_x" axis="1 0 0" range="-35 35" class="spine"/>
        <joint name="abdomen_z" axis="0 0 1" range="-45 45" class="spine"/>
        <geom name="waist" type="sphere" pos="0 0 0.04" size="0.08" mass="3.0"/>
        <geom name="chest" type="capsule" fromto="0 -0.08 0.2 0 0.08 0.2" size="0.1" mass="9.0"/>
        <body name="head" pos="0 0 0.34">
          <joint name="neck_y" axis="0 1 0" range="-45 60" class="neck"/>
          <joint name="neck_x" axis="1 0 0" range="-40 40" class="neck"/>
          <joint name="neck_z" axis="0 0 1" range="-80 80" class="neck"/>
          <geom name="head" type="sphere" pos="0 0 0.12" size="0.095" mass="4.0"/>
        </body>
        <body name="right_upper_arm" pos="0 -0.19 0.26">
          <joint name="right_shoulder_y" axis="0 1 0" range="-180 60" class="shoulder"/>
          <joint name="right_shoulder_x" axis="1 0 0" range="-170 35" class="shoulder"/>
          <joint name="right_shoulder_z" axis="0 0 1" range="-120 120" class="shoulder"/>
          <geom name="right_upper_arm" type="capsule" fromto="0 0 -0.03 0 0 -0.24" size="0.045" mass="1.8"/>
          <body name="right_lower_arm" pos="0 0 -0.28">
            <joint name="right_elbow" axis="0 -1 0" range="0 150" class="elbow"/>
            <geom name="right_lower_arm" type="capsule" fromto="0 0 -0.02 0 0 -0.2" size="0.04" mass="1.2"/>
            <body name="right_hand" pos="0 0 -0.25">
              <geom name="right_hand" type="sphere" pos="0 0 -0.03" size="0.04" mass="0.4"/>
            </body>
          </body>
        </body>
        <body name="left_upper_arm" pos="0 0.19 0.26">
          <joint name="left_shoulder_y" axis="0 1 0" range="-180 60" class="shoulder"/>
          <joint name="left_shoulder_x" axis="1 0 0" range="-35 170" class="shoulder"/>
          <joint name="left_shoulder_z" axis="0 0 1" range="-120 120" class="shoulder"/>
          <geom name="left_upper_arm" type="capsule" fromto="0 0 -0.03 0 0 -0.24" size="0.045" mass="1.8"/>
          <body name="left_lower_arm" pos="0 0 -0.28">
            <joint name="left_elbow" axis="0 -1 0" range="0 150" class="elbow"/>
            <geom name="left_lower_arm" type="capsule" fromto="0 0 -0.02 0 0 -0.2" size="0.04" mass="1.2"/>
            <body name="left_hand" pos="0 0 -0.25">
              <geom name="left_hand" type="sphere" pos="0 0 -0.03" size="0.04" mass="0.4"/>
            </body>
          </body>
        </body>
      </body>
      <body name="right_thigh" pos="0 -0.09 -0.03">
        <joint name="right_hip_y" axis="0 1 0" range="-120 30" class="hip"/>
        <joint name="right_hip_x" axis="1 0 0" range="-45 20" class="hip"/>
        <joint name="right_hip_z" axis="0 0 1" range="-45 45" class="hip"/>
        <geom name="right_thigh" type="capsule" fromto="0 0 -0.04 0 0 -0.38" size="0.06" mass="5.0"/>
        <body name="right_shin" pos="0 0 -0.42">
          <joint name="right_knee" axis="0 1 0" range="0 150" class="knee"/>
          <geom name="right_shin" type="capsule" fromto="0 0 -0.03 0 0 -0.36" size="0.05" mass="3.2"/>
          <body name="right_foot" pos="0 0 -0.41">
            <joint name="right_ankle_y" axis="0 1 0" range="-45 45" class="ankle"/>
            <joint name="right_ankle_x" axis="1 0 0" range="-25 25" class="ankle"/>
            <joint name="right_ankle_z" axis="0 0 1" range="-25 25" class="ankle"/>
            <geom name="right_foot" type="box" pos="0.045 0 -0.045" size="0.09 0.045 0.025" mass="1.0"/>
          </body>
        </body>
      </body>
      <body name="left_thigh" pos="0 0.09 -0.03">
        <joint name="left_hip_y" axis="0 1 0" range="-120 30" class="hip"/>
        <joint name="left_hip_x" axis="1 0 0" range="-20 45" class="hip"/>
        <joint name="left_hip_z" axis="0 0 1" range="-45 45" class="hip"/>
        <geom name="left_thigh" type="capsule" fromto="0 0 -0.04 0 0 -0.38" size="0.06" mass="5.0"/>
        <body name="left_shin" pos="0 0 -0.42">
          <joint name="left_knee" axis="0 1 0" range="0 150" class="knee"/>
          <geom name="left_shin" type="capsule" fromto="0 0 -0.03 0 0 -0.36" size="0.05" mass="3.2"/>
          <body name="left_foot" pos="0 0 -0.41">
            <joint name="left_ankle_y" axis="0 1 0" range="-45 45" class="ankle"/>
            <joint name="left_ankle_x" axis="1 0 0" range="-25 25" class="ankle"/>
            <joint name="left_ankle_z" axis="0 0 1" range="-25 25" class="ankle"/>
            <geom name="left_foot" type="box" pos="0.045 0 -0.045" size="0.09 0.045 0.025" mass="1.0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="abdomen_y" joint="abdomen_y" class="spine"/>
    <position name="abdomen_x" joint="abdomen_x" class="spine"/>
    <position name="abdomen_z" joint="abdomen_z" class="spine"/>
    <position name="neck_y" joint="neck_y" class="neck"/>
    <position name="neck_x" joint="neck_x" class="neck"/>
    <position name="neck_z" joint="neck_z" class="neck"/>
    <position name="right_shoulder_y" joint="right_shoulder_y" class="shoulder"/>
    <position name="right_shoulder_x" joint="right_shoulder_x" class="shoulder"/>
    <position name="right_shoulder_z" joint="right_shoulder_z" class="shoulder"/>
    <position name="right_elbow" joint="right_elbow" class="elbow"/>
    <position name="left_shoulder_y" joint="left_shoulder_y" class="shoulder"/>
    <position name="left_shoulder_x" joint="left_shoulder_x" class="shoulder"/>
    <position name="left_shoulder_z" joint="left_shoulder_z" class="shoulder"/>
    <position name="left_elbow" joint="left_elbow" class="elbow"/>
    <position name="right_hip_y" joint="right_hip_y" class="hip"/>
    <position name="right_hip_x" joint="right_hip_x" class="hip"/>
    <position name="right_hip_z" joint="right_hip_z" class="hip"/>
    <position name="right_knee" joint="right_knee" class="knee"/>
    <position name="right_ankle_y" joint="right_ankle_y" class="ankle"/>
    <position name="right_ankle_x" joint="right_ankle_x" class="ankle"/>
    <position name="right_ankle_z" joint="right_ankle_z" class="ankle"/>
    <position name="left_hip_y" joint="left_hip_y" class="hip"/>
    <position name="left_hip_x" joint="left_hip_x" class="hip"/>
    <position name="left_hip_z" joint="left_hip_z" class="hip"/>
    <position name="left_knee" joint="left_knee" class="knee"/>
    <position name="left_ankle_y" joint="left_ankle_y" class="ankle"/>
    <position name="left_ankle_x" joint="left_ankle_x" class="ankle"/>
    <position name="left_ankle_z" joint="left_ankle_z" class="ankle"/>
  </actuator>
</mujoco>
