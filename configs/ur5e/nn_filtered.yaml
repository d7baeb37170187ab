# NN adaptive controller with filtered backward-difference velocity (eqs. 118-131) on the UR5e.
# The PUMA 560's gains carry over unchanged: the task-space laws see the arm only through
# Mx(q) and the torque limits, and both arms sit in the PUMA's range (see the README's tuning
# rules); measured with `nnosc compare --robot ur5e`: observer 0.68 mm / 0.056 deg, filtered 1.24 mm / 0.082 deg, Lagrangian 9.84 mm / 4.55 deg
# (5 x 60 s warm-up, 60 s measured run, the default circle of 75 mm at the home pose).
# Otherwise as configs/puma560/nn_filtered.yaml; keys not listed take the built-in defaults.
name: ur5e_nn_filtered

robot:
  model: ur5e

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
