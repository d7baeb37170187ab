<!--
  Unimation PUMA 560: the single description of the robot in torch_nnosc (the default robot).
  MuJoCo compiles this file; torch_nnosc.robot reads the compiled model to build the
  pytorch-kinematics chain and the rigid-body model, and torch_nnosc.sim simulates it, so
  simulation and control read the same numbers.

  Sources (see README, "The PUMA 560 model", for the full table):
    * kinematics: standard Denavit-Hartenberg parameters and joint limits of Robotics Toolbox
      for Python 1.5.0, models.DH.Puma560 (Corke & Armstrong-Helouvry, ICRA 1994; limits after
      Wang & Chen 1991);
    * dynamics: link masses m, centres of mass r and inertias I (about the centre of mass, in the
      DH link frame) from the same model;
    * rotor inertia: joint armature = Jm * G^2;  viscous friction: joint damping = B * G^2;
    * Coulomb friction (custom numerics below): Tc+ * |G| for positive and |Tc-| * |G| for
      negative joint velocity, applied by torch_nnosc.sim as joint forces (eq. 6);
    * stiction and Stribeck decay: NOT in the toolbox; values chosen here (README);
    * torque limits (actuator ctrlrange): values commonly quoted for the PUMA 560 after
      Armstrong, Khatib & Burdick (1986); NOT in the toolbox and not checked against that paper;
    * encoder: 1000 counts per motor revolution (250-line quadrature encoder), an assumption.

  Body layout.  Standard DH gives link frame i = frame(i-1) * Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
  Body "link{i}" has its origin at DH frame i-1 rotated by Rz(q_i): its hinge is the body's z
  axis through the body origin (no joint offsets), and the fixed part Tz(d_i) Tx(a_i) Rx(alpha_i)
  is the pos/quat of the next body (pos = (a_i, 0, d_i), quat = Rx(alpha_i)).  The inertial
  element is link i's toolbox inertia moved into that body frame: pos = (a_i, 0, d_i) + Rx(alpha_i) r_i,
  principal axes quat = Rx(alpha_i).  Sites "dh_frame{i}" mark the toolbox's link frames.
  For the PUMA 560 d6 = a6 = alpha6 = 0, so link6's origin is the toolbox end-effector point and
  the site "ee" (no tool offset) is the toolbox end-effector frame.

  Two links are changed because MuJoCo rejects them as given; the dynamics stay identical:
    * link 1: the toolbox gives m = 0 and I = diag(0, 0.35, 0) (y of DH frame 1 is the joint-1
      axis).  Link 1 only ever turns about joint 1, so only Iyy matters: we keep Iyy = 0.35, set
      Ixx = Izz = 0.18 (valid triangle inequality; never excited) and a tiny mass 1e-6 kg at the
      frame origin, which lies on the joint-1 axis (no inertia about it, no gravity torque).
    * link 3: diag(0.066, 0.086, 0.0125) violates Ixx + Izz >= Iyy.  y of DH frame 3 is the
      joint-2/3 axis.  Raising Ixx and Izz by delta = 0.005 adds delta * (|w|^2 - (w.y)^2)/2 to the
      kinetic energy; link 3's angular velocity is q1' z0 + (q2' + q3') y with z0 normal to y, so
      that is exactly delta * q1'^2 / 2: a constant delta on M[0,0], taken off joint 1's armature
      (0.784029968642 - 0.005 = 0.779029968642).
-->
<mujoco model="puma560">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <!-- 0.5 ms physics step: two substeps per 1 ms control period.  No contacts: free motion. -->
  <option timestep="0.0005" gravity="0 0 -9.81" integrator="Euler">
    <flag contact="disable"/>
  </option>

  <default>
    <joint type="hinge" axis="0 0 1"/>
    <geom type="capsule" size="0.035" contype="0" conaffinity="0" rgba="0.75 0.75 0.78 1"/>
    <site size="0.01" rgba="1 0.3 0.1 1" group="4"/>
    <motor gear="1" ctrllimited="true"/>
  </default>

  <custom>
    <!-- joint-side Coulomb friction [N m]: Tc+ * |G| (q' > 0) and |Tc-| * |G| (q' < 0) -->
    <numeric name="coulomb_pos" data="24.7313845 13.58469 7.0892316 0.85160768 0.66600698 0.30367656"/>
    <numeric name="coulomb_neg" data="27.2358285 7.654865 5.6391615 1.28501516 1.0428835 0.805203"/>
    <!-- stiction (extra breakaway torque of eq. 6) [N m]: 30 % of the mean Coulomb level (chosen) -->
    <numeric name="stiction" data="7.79508195 3.18593325 1.909258965 0.320493426 0.256333572 0.166331934"/>
    <!-- Stribeck decay tau_dec of eq. 6 [s^2/rad^2]: 1 / (0.05 rad/s)^2 (chosen) -->
    <numeric name="stribeck_decay" data="400 400 400 400 400 400"/>
    <!-- gear ratios G (toolbox) and encoder counts per motor revolution (assumed) -->
    <numeric name="gear_ratio" data="-62.6111 107.815 -53.7063 76.0364 71.923 76.686"/>
    <numeric name="encoder_counts_per_motor_rev" data="1000 1000 1000 1000 1000 1000"/>
  </custom>

  <worldbody>
    <geom name="pedestal" type="cylinder" fromto="0 0 0 0 0 0.55" size="0.1" rgba="0.3 0.3 0.35 1"/>
    <site name="dh_frame0"/>
    <!-- link 1: d = 0.67183, a = 0, alpha = pi/2 -->
    <body name="link1">
      <joint name="joint1" range="-2.792526803190927 2.792526803190927"
             armature="0.779029968642" damping="5.801821767950799"/>
      <inertial pos="0 0 0.67183" quat="0.7071067811865476 0.7071067811865476 0 0"
                mass="1e-6" diaginertia="0.18 0.35 0.18"/>
      <geom name="column" fromto="0 0 0.5 0 0 0.67183" size="0.08"/>
      <site name="dh_frame1" pos="0 0 0.67183" quat="0.7071067811865476 0.7071067811865476 0 0"/>
      <!-- link 2: d = 0, a = 0.4318, alpha = 0 -->
      <body name="link2" pos="0 0 0.67183" quat="0.7071067811865476 0.7071067811865476 0 0">
        <joint name="joint2" range="-0.7853981633974483 3.9269908169872414"
               armature="2.324814845" damping="9.496868641825"/>
        <inertial pos="0.068 0.006 0.2275" mass="17.4" diaginertia="0.13 0.524 0.539"/>
        <geom name="upper_arm" fromto="0 0 0.2 0.4318 0 0.2" size="0.06"/>
        <site name="dh_frame2" pos="0.4318 0 0"/>
        <!-- link 3: d = 0.15005, a = 0.0203, alpha = -pi/2 -->
        <body name="link3" pos="0.4318 0 0">
          <joint name="joint3" range="-3.9269908169872414 0.7853981633974483"
                 armature="0.576873331938" damping="3.9804259903721997"/>
          <inertial pos="0 0.07 0.16415" quat="0.7071067811865476 -0.7071067811865476 0 0"
                    mass="4.8" diaginertia="0.071 0.086 0.0175"/>
          <geom name="elbow" fromto="0 0 0 0.0203 0 0.15005" size="0.05"/>
          <site name="dh_frame3" pos="0.0203 0 0.15005" quat="0.7071067811865476 -0.7071067811865476 0 0"/>
          <!-- link 4: d = 0.4318, a = 0, alpha = pi/2 -->
          <body name="link4" pos="0.0203 0 0.15005" quat="0.7071067811865476 -0.7071067811865476 0 0">
            <joint name="joint4" range="-1.9198621771937625 2.9670597283903604"
                   armature="0.19079062612368" damping="0.411645229697152"/>
            <inertial pos="0 0 0.4508" quat="0.7071067811865476 0.7071067811865476 0 0"
                      mass="0.82" diaginertia="0.0018 0.0013 0.0018"/>
            <geom name="forearm" fromto="0 0 0 0 0 0.4318" size="0.04"/>
            <site name="dh_frame4" pos="0 0 0.4318" quat="0.7071067811865476 0.7071067811865476 0 0"/>
            <!-- link 5: d = 0, a = 0, alpha = -pi/2 -->
            <body name="link5" pos="0 0 0.4318" quat="0.7071067811865476 0.7071067811865476 0 0">
              <joint name="joint5" range="-1.7453292519943295 1.7453292519943295"
                     armature="0.17070629165700002" damping="0.4272830209354"/>
              <inertial pos="0 0 0" quat="0.7071067811865476 -0.7071067811865476 0 0"
                        mass="0.34" diaginertia="0.0003 0.0004 0.0003"/>
              <geom name="wrist" type="sphere" size="0.04"/>
              <site name="dh_frame5" quat="0.7071067811865476 -0.7071067811865476 0 0"/>
              <!-- link 6: d = 0, a = 0, alpha = 0 -->
              <body name="link6" quat="0.7071067811865476 -0.7071067811865476 0 0">
                <joint name="joint6" range="-4.642575810304916 4.642575810304916"
                       armature="0.19406450566800004" damping="0.2158232532732"/>
                <inertial pos="0 0 0.032" mass="0.09" diaginertia="0.00015 0.00015 0.00004"/>
                <geom name="flange" fromto="0 0 0 0 0 0.05" size="0.025" rgba="0.9 0.5 0.1 1"/>
                <site name="dh_frame6"/>
                <site name="ee"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- joint torque limits [N m] -->
    <motor name="motor1" joint="joint1" ctrlrange="-97.6 97.6"/>
    <motor name="motor2" joint="joint2" ctrlrange="-186.4 186.4"/>
    <motor name="motor3" joint="joint3" ctrlrange="-89.4 89.4"/>
    <motor name="motor4" joint="joint4" ctrlrange="-24.2 24.2"/>
    <motor name="motor5" joint="joint5" ctrlrange="-20.1 20.1"/>
    <motor name="motor6" joint="joint6" ctrlrange="-21.3 21.3"/>
  </actuator>

  <keyframe>
    <!-- tool pointing vertically down, elbow up, away from singularities -->
    <key name="home" qpos="0 0.7853981633974483 -3.141592653589793 0 -0.7853981633974483 0"/>
    <key name="qz" qpos="0 0 0 0 0 0"/>
    <key name="qr" qpos="0 1.5707963267948966 -1.5707963267948966 0 0 0"/>
    <key name="qs" qpos="0 0 -1.5707963267948966 0 0 0"/>
    <key name="qn" qpos="0 0.7853981633974483 -3.141592653589793 0 0.7853981633974483 0"/>
  </keyframe>
</mujoco>
