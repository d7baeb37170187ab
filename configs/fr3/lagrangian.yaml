# Model-based operational-space inverse dynamics (Khatib 1987), the Lagrangian baseline on the Franka Research 3 (7 joints; the null-space posture term holds the home posture).
# The robot adds gravity itself (gravity_compensated), so the baseline drops its g(q) term; its model
# knows the joint damping but not MuJoCo's frictionloss. The gains are the Panda's, on the FR3's
# circle (50 mm, 4 s; see configs/fr3/nn_observer.yaml). Not yet measured with
# `nnosc compare --robot fr3`.
# Otherwise as configs/puma560/lagrangian.yaml; keys not listed take the built-in defaults.
name: fr3_lagrangian

robot:
  model: fr3

controller:
  type: lagrangian
  Kp: [900.0, 900.0, 900.0, 100.0, 100.0, 100.0]   # [1/s²]
  Kv: [60.0, 60.0, 60.0, 20.0, 20.0, 20.0]         # [1/s]
  filter_cutoff_hz: 20.0
  filter_order: 2

trajectory:
  size: 0.05                   # circle radius [m]
  period: 4.0                  # [s]

safety:                        # a Franka's own limits (docs/online.md); the rest are the built-in defaults
  torque_rate_limit: 1000.0    # [N m/s]: 1 N m per 1 ms tick, what the FR3 accepts before a reflex
  joint_velocity_limit: 2.0    # [rad/s], under the FR3's 2.62 (joints 1-4)
  tracking_error_limit: 0.03   # [m]
