<!--
  Universal Robots UR5e: a physics-only model for torch_nnosc.

  Source: MuJoCo Menagerie, universal_robots_ur5e/ur5e.xml (google-deepmind/mujoco_menagerie),
  BSD-3-Clause, Copyright 2018 ROS Industrial Consortium.

  Kept from the source: every body frame, joint axis and joint range, masses, centres of mass and
  inertias, joint armature (0.1 kg m^2), and the published joint torque limits (150 N m for
  joints 1-3, 28 N m for joints 4-6; Universal Robots, "max joint torques").
  Changed:
    * meshes and mesh geoms removed; the collision capsules stay as geoms that never collide
      (contacts are disabled: free motion);
    * the position servos are replaced by torque motors (gear 1) with the same force ranges;
    * Menagerie's joint damping (200 and 15 N m s/rad) steadies its position servos and is not the
      arm's friction: replaced by the viscous and Coulomb friction below, CHOSEN HERE (plausible for
      strain-wave gears, about 4 % of the torque limits; not identified on a real UR5e);
    * site "ee" at Menagerie's attachment site (tool flange, z along the flange normal);
    * keyframe "home": tool pointing straight down, elbow up, well inside the workspace;
    * 0.5 ms Euler steps, as the PUMA 560 model.
-->
<mujoco model="ur5e">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.0005" integrator="Euler">
    <flag contact="disable"/>
  </option>

  <default>
    <joint axis="0 1 0" range="-6.28319 6.28319"/>
    <geom type="capsule" contype="0" conaffinity="0" group="3" rgba="0.49 0.678 0.8 1"/>
    <site size="0.01" rgba="1 0.3 0.1 1" group="4"/>
    <default class="size3">
      <joint armature="0.1" damping="5"/>
      <motor gear="1" ctrlrange="-150 150"/>
      <default class="size3_limited">
        <joint range="-3.1415 3.1415"/>
      </default>
    </default>
    <default class="size1">
      <joint armature="0.1" damping="1"/>
      <motor gear="1" ctrlrange="-28 28"/>
    </default>
  </default>

  <custom>
    <!-- CHOSEN HERE, not measured: Coulomb levels [N m] for q' > 0 and q' < 0 (eq. 6) -->
    <numeric name="coulomb_pos" data="6.0 6.0 5.0 1.2 1.2 1.0"/>
    <numeric name="coulomb_neg" data="6.6 5.4 5.5 1.1 1.3 1.1"/>
    <!-- stiction: 30 % of the mean Coulomb level; Stribeck velocity 0.05 rad/s (as the PUMA) -->
    <numeric name="stiction" data="1.89 1.71 1.575 0.345 0.375 0.315"/>
    <numeric name="stribeck_decay" data="400 400 400 400 400 400"/>
    <!-- one count of a 20-bit absolute joint encoder: 2 pi / 2^20 [rad] (assumed) -->
    <numeric name="encoder_resolution"
             data="5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06"/>
  </custom>

  <worldbody>
    <body name="base" quat="1 0 0 1">
      <inertial mass="4.0" pos="0 0 0" diaginertia="0.00443333156 0.00443333156 0.0072"/>
      <body name="shoulder_link" pos="0 0 0.163">
        <inertial mass="3.7" pos="0 0 0" diaginertia="0.0102675 0.0102675 0.00666"/>
        <joint name="shoulder_pan_joint" class="size3" axis="0 0 1"/>
        <geom size="0.06 0.06" pos="0 0 -0.04"/>
        <body name="upper_arm_link" pos="0 0.138 0" quat="1 0 1 0">
          <inertial mass="8.393" pos="0 0 0.2125" diaginertia="0.133886 0.133886 0.0151074"/>
          <joint name="shoulder_lift_joint" class="size3"/>
          <geom pos="0 -0.04 0" quat="1 1 0 0" size="0.06 0.06"/>
          <geom size="0.05 0.2" pos="0 0 0.2"/>
          <body name="forearm_link" pos="0 -0.131 0.425">
            <inertial mass="2.275" pos="0 0 0.196" diaginertia="0.0311796 0.0311796 0.004095"/>
            <joint name="elbow_joint" class="size3_limited"/>
            <geom pos="0 0.08 0" quat="1 1 0 0" size="0.055 0.06"/>
            <geom size="0.038 0.19" pos="0 0 0.2"/>
            <body name="wrist_1_link" pos="0 0 0.392" quat="1 0 1 0">
              <inertial mass="1.219" pos="0 0.127 0" diaginertia="0.0025599 0.0025599 0.0021942"/>
              <joint name="wrist_1_joint" class="size1"/>
              <geom pos="0 0.05 0" quat="1 1 0 0" size="0.04 0.07"/>
              <body name="wrist_2_link" pos="0 0.127 0">
                <inertial mass="1.219" pos="0 0 0.1" diaginertia="0.0025599 0.0025599 0.0021942"/>
                <joint name="wrist_2_joint" axis="0 0 1" class="size1"/>
                <geom size="0.04 0.06" pos="0 0 0.04"/>
                <geom pos="0 0.02 0.1" quat="1 1 0 0" size="0.04 0.04"/>
                <body name="wrist_3_link" pos="0 0 0.1">
                  <inertial mass="0.1889" pos="0 0.0771683 0" quat="1 0 0 1"
                      diaginertia="0.000132134 9.90863e-05 9.90863e-05"/>
                  <joint name="wrist_3_joint" class="size1"/>
                  <geom type="cylinder" pos="0 0.08 0" quat="1 1 0 0" size="0.04 0.02"/>
                  <site name="ee" pos="0 0.1 0" quat="-1 1 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor class="size3" name="shoulder_pan" joint="shoulder_pan_joint"/>
    <motor class="size3" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <motor class="size3" name="elbow" joint="elbow_joint"/>
    <motor class="size1" name="wrist_1" joint="wrist_1_joint"/>
    <motor class="size1" name="wrist_2" joint="wrist_2_joint"/>
    <motor class="size1" name="wrist_3" joint="wrist_3_joint"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="-1.5708 -1.5708 1.5708 -1.5708 -1.5708 0"/>
  </keyframe>
</mujoco>
