# NN adaptive controller with velocity observer (eqs. 17-32, 71-78, 112-117) on the Franka Research 3 (7 joints; the null-space posture term holds the home posture).
# The FR3 adds gravity to every command itself (torch_nnosc/model/assets/fr3.xml: gravity_compensated),
# so ĝx only learns what the robot's own compensation leaves. The circle is smaller and slower than
# the Panda's (50 mm, 4 s) and the networks adapt at a quarter of the Panda's gains F: a prototype on
# franky-sim with a 1 N m/tick torque-rate limit saw the Panda's gains oscillate at 40 Hz, and F/4
# track the circle at 1.2 mm max. Measured on franky-sim: docs/online.md#figures-on-franky-sim.
# Otherwise as configs/puma560/nn_observer.yaml; keys not listed take the built-in defaults.
name: fr3_nn_observer

robot:
  model: fr3

controller:
  type: nn_observer
  # the PUMA's Λ1, Λ2 (the defaults). Higher gains tracked better on franky-sim for a while, then
  # not: 2 Λ1 and 2 Λ2 gave 0.69 mm over 30 s, 4 Λ1 and 2 Λ2 0.38 mm over 30 s but a 60 s and a
  # 5-minute run grew a joint-7 oscillation until the velocity guard tripped (2 rad/s, 11.5 and 13.8 s
  # in); these ran 5 minutes at 1.15 mm (docs/online.md#figures-on-franky-sim)

networks:
  M:
    F: 25.0                    # Panda (built-in default) 100 / 4
  B:
    F: 5.0                     # 20 / 4
  g:
    F: 2000.0                  # 8000 / 4
  tau:
    F: 2000.0                  # 8000 / 4

trajectory:
  size: 0.05                   # circle radius [m]
  period: 4.0                  # [s]

safety:                        # a Franka's own limits (docs/online.md); the rest are the built-in defaults
  torque_rate_limit: 1000.0    # [N m/s]: 1 N m per 1 ms tick, what the FR3 accepts before a reflex
  joint_velocity_limit: 2.0    # [rad/s], under the FR3's 2.62 (joints 1-4)
  tracking_error_limit: 0.03   # [m]
