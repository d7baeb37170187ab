# NN adaptive controller with velocity observer (eqs. 17-32, 71-78, 112-117) on the PUMA 560: the
# paper's method. Every key is listed; these values are also the built-in defaults
# (tests/test_config.py checks). Task-space vectors are [x, y, z, rx, ry, rz] (or one number for
# all six); a gain may also be {per_robot: [...]} or {value: v, spread: s, seed: k} (run.batch_size).
name: nn_observer

robot:
  model: puma560               # puma560 | ur5e | panda | path/to/model.xml | path/to/model.urdf
  ee_site: null                # end-effector site (null: "ee", else "attachment_site")

controller:
  type: nn_observer            # nn_observer | nn_filtered | lagrangian (each has its own keys)
  lambda_1: [30.0, 30.0, 30.0, 10.0, 10.0, 10.0]   # Λ1 [1/s], eqs. (18), (20), (21)
  lambda_2: 60.0               # Λ2 [1/s], eqs. (19), (31), (32)
  l_D: 300.0                   # lD [1/s], observer gain, eqs. (31), (32); dt*(lD+Λ2) must stay < 1
  xdot_max: [1.0, 1.0, 1.0, 3.0, 3.0, 3.0]         # clamp of the estimated velocity [m/s; rad/s]
  min_singular_value: 0.001    # smallest σ(J) accepted before a SingularityError
  adapt: true                  # run the update laws
  compile: true                # compile the control step ahead of time (one-off ~30 s, cached)
  null_space:                  # posture term of a redundant arm (n > 6); unused on the PUMA
    Kp: 20.0                   # [N m/rad] toward the home posture
    Kv: 4.0                    # [N m s/rad] on filtered joint velocity
    filter_cutoff_hz: 20.0
    filter_order: 2

networks:
  hidden: 10                   # N2 hidden nodes, the same for all four networks (as in the paper)
  slope: 1.0                   # sigmoid slope a, eq. (38)
  init: zero                   # zero (paper) | random (seeded V ~ N(0, init_scale²), W = 0)
  init_scale: 0.1
  seed: 0
  task_velocity_scale: 0.25    # [m/s] divides ẋ0 in B̂x's input
  joint_velocity_scale: 0.5    # [rad/s] divides q̂̇ in τ̂x's input
  kappa: 0.001                 # leakage κ of eqs. (71)-(78), shared unless a network sets its own
  bound_mode: stop             # eq. (61): stop (paper) | projection
  M:                           # M̂x(q), eqs. (71)-(72)
    F: 100.0
    G: 1.0
    W_bound: 10000.0
    V_bound: 1000.0
    F_rows: [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]         # orientation rows adapt 10x slower
    F_cols: [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
    kappa: 0.02                # more leakage on M̂x: keeps ‖Ŵ_M‖ from creeping into torque chatter
  B:                           # B̂x(q, ẋ0), eqs. (73)-(74)
    F: 20.0
    G: 1.0
    W_bound: 10000.0
    V_bound: 1000.0
    F_rows: [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
    F_cols: [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
    kappa: 0.02
  g:                           # ĝx(q), eqs. (75)-(76)
    F: 8000.0
    G: 1.0
    W_bound: 10000.0
    V_bound: 1000.0
    F_rows: [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
    F_cols: null
    kappa: null
  tau:                         # τ̂x(q, q̂̇), eqs. (77)-(78)
    F: 8000.0
    G: 1.0
    W_bound: 10000.0
    V_bound: 1000.0
    F_rows: [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
    F_cols: null
    kappa: null

plant:
  control_period: 0.001        # [s]; physics substeps at the model's timestep (0.5 ms)
  timestep: null               # [s] physics step (null: the model's)
  friction: true               # joint friction of eq. (6): viscous, asymmetric Coulomb, stiction, Stribeck
  friction_smoothing: 0.01     # [rad/s] width of the sgn ramp
  quantize: true               # encoder quantisation (the robot's encoder resolution)
  noise_std: 0.0               # [rad] Gaussian measurement noise before quantisation
  payload_mass: 0.0            # [kg] at the tool; the controllers are not told
  payload_at: 0.0              # [s] time of each run at which the payload is picked up
  seed: 0                      # measurement-noise generator
  threads: null                # MuJoCo batch threads (null: 1 below 64 robots, else all CPUs)

trajectory:
  shape: circle                # circle | figure_eight | point_to_point | sweep
  size: 0.075                  # circle radius / figure-eight size / half the sweep's cube edge [m]
  period: 2.0                  # [s] (duration for point_to_point; sweep: one edge per period/2)
  plane: xy                    # xy (horizontal) | xz | yz
  ramp: 1.0                    # [s] smooth speed ramp from rest
  center_offset: [0.0, 0.0, 0.0]   # [m] moves the start point (and the path) from the home pose
  displacement: [0.1, 0.0, 0.0]    # [m] point_to_point only
  check_dt: 0.01               # [s] sampling of the pre-run workspace / limit / singularity check

warmup:
  passes: 5                    # warm-up passes from zero weights
  seconds: 60.0                # length of each pass and of the measured run [s]

logging:
  tensorboard: true
  stride: 10                   # log every 10 control steps
  model_stride: 500            # compare ĝx, M̂x with the model every 500 steps (0: off)
  progress: true

run:
  device: cpu                  # cpu | cuda
  dtype: float64               # float64 | float32
  batch_size: 1                # robots simulated together (each with its own weights and gains)
  divergence_bound_m: 0.1      # stop a robot whose position error exceeds this [m]
  stability_policy: raise      # forward-Euler products >= 1: raise | warn | ignore
  threads: 1                   # torch CPU threads (small tensors: 1 is fastest)
  saturation_limit: 0.05       # a run saturated on more of its steps is not ok (1: check off)

identify:                      # nnosc identify: logged runs, then a least-squares refit of ĝx and τ̂x
  paths: [circle, figure_eight, sweep]   # trajectories of the logged runs (adaptation on)
  seconds: 60.0                # length of each logged run [s]
  cutoff_hz: 10.0              # causal first-order low-pass on both sides of the regression
  drop_seconds: 2.0            # dropped at the start of each run (filter start, speed ramp)
  decimate: 10                 # keep every 10th row (the low-pass leaves ~10 Hz)
  ridge: 0.01                  # λ on unit-RMS columns (1 % of each column's power)
  constraint_weight: 1.0       # weight of the rows forcing τ̂x(q, 0) = 0 (gravity vs. constant friction)
  g_init_scale: 1.0            # new V_g ~ N(0, s²)
  tau_init_scale: 0.5          # new V_τ's random nodes ~ N(0, s²)
  sign_gain: 80.0              # V_τ: one sigmoid of each q̂̇_j with this gain (a smooth Coulomb sign)
  seed: 0                      # generator of the new V's

safety:                        # nnosc run: the safety layer between controller and robot (docs/online.md)
  torque_margin: 1.0           # clamp at the robot's torque limits x margin
  torque_rate_limit: null      # [N m/s] per joint (null: off; a Franka allows about 1000)
  joint_band: 0.1              # [rad] soft repulsion zone inside each joint limit
  joint_band_stiffness: 20.0   # [N m/rad] of the repulsion, times the depth into the band
  joint_trip: 0.01             # [rad] trip this close to a joint limit
  joint_velocity_limit: 2.0    # [rad/s] trip above (null: off)
  velocity_cutoff_hz: 50.0     # low-pass of the velocity guard's backward difference
  workspace_min: null          # [m] Cartesian box of the tool (null: the planned path's box
  workspace_max: null          #     grown by workspace_margin)
  workspace_margin: 0.1        # [m]
  tracking_error_limit: 0.05   # [m] trip above ‖p_d − p‖ (null: off)
  deadline: 0.02               # [s] trip on one period longer than this (null: off)
  late_factor: 1.5             # a period over late_factor x nominal is late ...
  late_ticks: 10               # ... and this many late in a row trip
  fallback_seconds: 0.5        # [s] of fallback after a trip, then stop
  hold_stiffness: 50.0         # [N m/rad] the damped hold of a robot without gravity compensation
  hold_damping: 5.0            # [N m s/rad]

online:                        # nnosc run: the bring-up and the measured part
  seconds: 60.0                # tracking time [s] (--seconds)
  hold_seconds: 0.5            # hold the measured pose first (and at the end)
  move_speed: 0.05             # [m/s] average speed of the move to the trajectory's start
  move_angular_speed: 0.25     # [rad/s] average
  min_move_seconds: 1.0
  stop_seconds: 1.0            # ramp-down of the velocity at the end or on Ctrl-C
  measure_seconds: 20.0        # metrics over the last seconds of the tracking
  realtime: true               # sim:// paced to the wall clock (sim://?realtime=0 overrides)
  cpu: null                    # pin the loop's thread to this CPU (null: any)
  priority: null               # SCHED_FIFO priority 1-99 of the loop's thread (null: the normal scheduler)
  spin_us: 150.0               # busy-wait until this long [µs] before the next tick is due (null: sleep in read)
