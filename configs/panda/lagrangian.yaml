# Model-based operational-space inverse dynamics (Khatib 1987), the Lagrangian baseline on the Franka Panda (7 joints; the null-space posture term holds the home posture).
# The PUMA 560's gains carry over unchanged: the task-space laws see the arm only through
# Mx(q) and the torque limits, and both arms sit in the PUMA's range (see the README's tuning
# rules); measured with `nnosc compare --robot panda`: observer 0.84 mm / 0.059 deg, filtered 1.22 mm / 0.067 deg, Lagrangian 1.86 mm / 3.75 deg
# (5 x 60 s warm-up, 60 s measured run, the default circle of 75 mm at the home pose).
# Otherwise as configs/puma560/lagrangian.yaml; keys not listed take the built-in defaults.
name: panda_lagrangian

robot:
  model: panda

controller:
  type: lagrangian
  Kp: [900.0, 900.0, 900.0, 100.0, 100.0, 100.0]   # [1/s²]
  Kv: [60.0, 60.0, 60.0, 20.0, 20.0, 20.0]         # [1/s]
  filter_cutoff_hz: 20.0
  filter_order: 2
