# Model-based operational-space inverse dynamics (Khatib 1987), the Lagrangian baseline on the UR5e.
# The PUMA 560's gains carry over unchanged: the task-space laws see the arm only through
# Mx(q) and the torque limits, and both arms sit in the PUMA's range (see the README's tuning
# rules); measured with `nnosc compare --robot ur5e`: observer 0.68 mm / 0.056 deg, filtered 1.24 mm / 0.082 deg, Lagrangian 9.84 mm / 4.55 deg
# (5 x 60 s warm-up, 60 s measured run, the default circle of 75 mm at the home pose).
# Otherwise as configs/puma560/lagrangian.yaml; keys not listed take the built-in defaults.
name: ur5e_lagrangian

robot:
  model: ur5e

controller:
  type: lagrangian
  Kp: [900.0, 900.0, 900.0, 100.0, 100.0, 100.0]   # [1/s²]
  Kv: [60.0, 60.0, 60.0, 20.0, 20.0, 20.0]         # [1/s]
  filter_cutoff_hz: 20.0
  filter_order: 2
