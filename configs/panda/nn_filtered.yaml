# NN adaptive controller with filtered backward-difference velocity (eqs. 118-131) on the Franka Panda (7 joints; the null-space posture term holds the home posture).
# The PUMA 560's gains carry over unchanged: the task-space laws see the arm only through
# Mx(q) and the torque limits, and both arms sit in the PUMA's range (see the README's tuning
# rules); measured with `nnosc compare --robot panda`: observer 0.84 mm / 0.059 deg, filtered 1.22 mm / 0.067 deg, Lagrangian 1.86 mm / 3.75 deg
# (5 x 60 s warm-up, 60 s measured run, the default circle of 75 mm at the home pose).
# Otherwise as configs/puma560/nn_filtered.yaml; keys not listed take the built-in defaults.
name: panda_nn_filtered

robot:
  model: panda

controller:
  type: nn_filtered
  lam: [30.0, 30.0, 30.0, 10.0, 10.0, 10.0]   # Λ [1/s], eqs. (119)-(122)
  filter_cutoff_hz: 100.0      # backward difference, then a first-order low-pass at 100 Hz
  filter_order: 1

networks:
  kappa: 0.05                  # e-modification κ (times ‖r‖) for ĝx, τ̂x
  M:
    F: 10.0
    kappa: 1.0
  B:
    kappa: 1.0
  g:
    F: 4000.0
  tau:
    F: 4000.0
