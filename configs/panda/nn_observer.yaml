# NN adaptive controller with velocity observer (eqs. 17-32, 71-78, 112-117) on the Franka Panda (7 joints; the null-space posture term holds the home posture).
# The PUMA 560's gains carry over unchanged: the task-space laws see the arm only through
# Mx(q) and the torque limits, and both arms sit in the PUMA's range (see the README's tuning
# rules); measured with `nnosc compare --robot panda`: observer 0.84 mm / 0.059 deg, filtered 1.22 mm / 0.067 deg, Lagrangian 1.86 mm / 3.75 deg
# (5 x 60 s warm-up, 60 s measured run, the default circle of 75 mm at the home pose).
# Keys not listed take the built-in defaults (= configs/puma560/nn_observer.yaml).
name: panda_nn_observer

robot:
  model: panda

controller:
  type: nn_observer
