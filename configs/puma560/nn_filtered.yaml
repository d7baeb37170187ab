# NN adaptive controller with filtered backward-difference velocity (eqs. 118-131) on the PUMA
# 560: the paper's comparison method. Same Λ as the observer controller (Λ = Λ1); the
# e-modification leakage κ‖r‖ of eqs. (124)-(131) is much weaker than the observer's κ at the
# small ‖r‖ of good tracking, so the leakages are larger here; without them the weights creep
# into torque chatter. Keys not listed take the defaults of nn_observer.yaml.
name: nn_filtered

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
