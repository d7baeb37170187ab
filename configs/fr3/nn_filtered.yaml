# NN adaptive controller with filtered backward-difference velocity (eqs. 118-131) on the Franka Research 3 (7 joints; the null-space posture term holds the home posture).
# As configs/panda/nn_filtered.yaml with the networks' gains F at a quarter of the Panda's and the
# FR3's circle (50 mm, 4 s): see configs/fr3/nn_observer.yaml. Not yet measured with
# `nnosc compare --robot fr3`.
# Otherwise as configs/puma560/nn_filtered.yaml; keys not listed take the built-in defaults.
name: fr3_nn_filtered

robot:
  model: fr3

controller:
  type: nn_filtered
  lam: [30.0, 30.0, 30.0, 10.0, 10.0, 10.0]   # Λ [1/s], eqs. (119)-(122)
  filter_cutoff_hz: 100.0      # backward difference, then a first-order low-pass at 100 Hz
  filter_order: 1

networks:
  kappa: 0.05                  # e-modification κ (times ‖r‖) for ĝx, τ̂x
  M:
    F: 2.5                     # Panda 10 / 4
    kappa: 1.0
  B:
    F: 5.0                     # Panda 20 / 4
    kappa: 1.0
  g:
    F: 1000.0                  # Panda 4000 / 4
  tau:
    F: 1000.0                  # Panda 4000 / 4

trajectory:
  size: 0.05                   # circle radius [m]
  period: 4.0                  # [s]

safety:                        # a Franka's own limits (docs/online.md); the rest are the built-in defaults
  torque_rate_limit: 1000.0    # [N m/s]: 1 N m per 1 ms tick, what the FR3 accepts before a reflex
  joint_velocity_limit: 2.0    # [rad/s], under the FR3's 2.62 (joints 1-4)
  tracking_error_limit: 0.03   # [m]
