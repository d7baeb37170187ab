# NN adaptive controller with velocity observer (eqs. 17-32, 71-78, 112-117) on the UR5e.
# The PUMA 560's gains carry over unchanged: the task-space laws see the arm only through
# Mx(q) and the torque limits, and both arms sit in the PUMA's range (see the README's tuning
# rules); measured with `nnosc compare --robot ur5e`: observer 0.68 mm / 0.056 deg, filtered 1.24 mm / 0.082 deg, Lagrangian 9.84 mm / 4.55 deg
# (5 x 60 s warm-up, 60 s measured run, the default circle of 75 mm at the home pose).
# Keys not listed take the built-in defaults (= configs/puma560/nn_observer.yaml).
name: ur5e_nn_observer

robot:
  model: ur5e

controller:
  type: nn_observer
