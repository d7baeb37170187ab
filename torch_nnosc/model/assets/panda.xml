<!--
  Franka Emika Panda (no hand): a physics-only model for torch_nnosc.

  Source: MuJoCo Menagerie, franka_emika_panda/panda_nohand.xml (google-deepmind/mujoco_menagerie),
  Apache-2.0, with its mesh assets and mesh geoms removed (every body has an explicit <inertial>,
  so the dynamics are unchanged).

  Kept from the source: every body frame, joint axis and joint range, masses, centres of mass and
  full inertias, joint armature (0.1 kg m^2) and damping (1 N m s/rad), and the published torque
  limits (87 N m for joints 1-4, 12 N m for joints 5-7).
  Changed:
    * the position servos (general actuators with affine bias) are replaced by torque motors
      (gear 1) with the same force ranges;
    * Coulomb friction (custom numerics below): the asymptotic levels of the sigmoid friction model
      identified by Gaz, Cognetti, Oliva, Robuffo Giordano & De Luca (IEEE RA-L 2019), with the
      values published in marcocognetti/FrankaEmikaPandaDynModel: coulomb_pos = phi1 - c,
      coulomb_neg = c with c = phi1 / (1 + exp(-phi2 phi3)); no stiction (that model has none);
    * the end-effector frame is Menagerie's "attachment_site" (the flange; z along the flange normal);
    * keyframe "home": the common "ready" pose, tool pointing straight down;
    * 0.5 ms Euler steps (Menagerie: implicitfast), contacts disabled (free motion).
  With 7 joints the arm is redundant for the 6-D task: J is 6 x 7.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.0005" integrator="Euler">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="panda">
      <joint armature="0.1" damping="1" axis="0 0 1" range="-2.8973 2.8973"/>
      <motor gear="1" ctrlrange="-87 87"/>
      <site size="0.001" rgba="0.5 0.5 0.5 0.3" group="4"/>
    </default>
  </default>

  <custom>
    <numeric name="coulomb_pos" data="0.24554 0.38519 0.3938 0.5752 0.37378 0.17853 0.27726"/>
    <numeric name="coulomb_neg" data="0.30061 0.48705 0.24688 0.7042 0.46526 0.12448 0.28763"/>
    <!-- one count of a 20-bit absolute joint encoder: 2 pi / 2^20 [rad] (assumed) -->
    <numeric name="encoder_resolution"
             data="5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06 5.992112452678286e-06"/>
  </custom>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974"
        fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
          fullinertia="0.70337 0.70661 0.0091170 -0.00013900 0.0067720 0.019169"/>
        <joint name="joint1"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
            fullinertia="0.0079620 2.8110e-2 2.5995e-2 -3.925e-3 1.0254e-2 7.04e-4"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <joint name="joint3"/>
            <inertial mass="3.228604" pos="2.7518e-2 3.9252e-2 -6.6502e-2"
              fullinertia="3.7242e-2 3.6155e-2 1.083e-2 -4.761e-3 -1.1396e-2 -1.2805e-2"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial mass="3.587895" pos="-5.317e-2 1.04419e-1 2.7454e-2"
                fullinertia="2.5853e-2 1.9552e-2 2.8323e-2 7.796e-3 -1.332e-3 8.641e-3"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial mass="1.225946" pos="-1.1953e-2 4.1065e-2 -3.8437e-2"
                  fullinertia="3.5549e-2 2.9474e-2 8.627e-3 -2.117e-3 -4.037e-3 2.29e-4"/>
                <joint name="joint5"/>
                <body name="link6" quat="1 1 0 0">
                  <inertial mass="1.666555" pos="6.0149e-2 -1.4117e-2 -1.0517e-2"
                    fullinertia="1.964e-3 4.354e-3 5.433e-3 1.09e-4 -1.158e-3 3.41e-4"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial mass="7.35522e-01" pos="1.0517e-2 -4.252e-3 6.1597e-2"
                      fullinertia="1.2516e-2 1.0027e-2 4.815e-3 -4.28e-4 -1.196e-3 -7.41e-4"/>
                    <joint name="joint7"/>
                    <body name="attachment" pos="0 0 0.107" quat="0.3826834 0 0 0.9238795">
                      <site name="attachment_site"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor class="panda" name="actuator1" joint="joint1"/>
    <motor class="panda" name="actuator2" joint="joint2"/>
    <motor class="panda" name="actuator3" joint="joint3"/>
    <motor class="panda" name="actuator4" joint="joint4"/>
    <motor class="panda" name="actuator5" joint="joint5" ctrlrange="-12 12"/>
    <motor class="panda" name="actuator6" joint="joint6" ctrlrange="-12 12"/>
    <motor class="panda" name="actuator7" joint="joint7" ctrlrange="-12 12"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 -0.785398 0 -2.356194 0 1.570796 0.785398"/>
  </keyframe>
</mujoco>
