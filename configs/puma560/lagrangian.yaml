# Model-based operational-space inverse dynamics (Khatib 1987), the paper's Lagrangian baseline on
# the PUMA 560: the rigid-body model of the same MJCF (no friction compensation, no payload
# knowledge), velocity from filtered backward differences. Kp = Λ1², Kv = 2 Λ1 with the observer
# controller's Λ1, i.e. the closed-loop bandwidth the NN controller reaches once M̂x F* carries Mx
# (eq. 20 with M̂x = Mx). Keys not listed take the defaults of nn_observer.yaml.
name: lagrangian

controller:
  type: lagrangian
  Kp: [900.0, 900.0, 900.0, 100.0, 100.0, 100.0]   # [1/s²]
  Kv: [60.0, 60.0, 60.0, 20.0, 20.0, 20.0]         # [1/s]
  filter_cutoff_hz: 20.0
  filter_order: 2
