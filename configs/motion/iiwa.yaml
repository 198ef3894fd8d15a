# python -m train.motion --config configs/motion/iiwa.yaml   (issue 8, items 3 and 6; paper Sec. II-C, III-B, Fig. 14-15)
# Catching motions of robosuite's IIWA with the torchcatch hand: hand position and orientation SEDS in the
# target's frame (attractor at the origin) and the CDS hand-finger coupling, from simulated reaches.
name: iiwa
models: [position, orientation, fingers]
robot_config: configs/robot/iiwa.yaml   # robot, hand, home (start) configuration, joint limits and speeds
demos:
  n_demos: 20                 # catching poses (the paper's kinesthetic demonstrations: about 20)
  source: auto                # auto: the reachable-space model if models/reach/iiwa.safetensors exists, else sample
  reach_model: models/reach/iiwa.safetensors
  n_candidates: 100           # candidates passing the box / palm filters, then checked by the IK from home
  max_draws: 200000           # stop drawing after this many (reach model: ~0.4% pass; sampling: ~9%)
  box_min: [-0.9, -0.4, 0.3]  # m, base frame: where thrown objects arrive in front of the robot
  box_max: [-0.2, 0.4, 1.3]
  z_min: 0.1                  # reachable-space filter: palm above the table (paper: 0.1 m)
  palm_down_cone_deg: 90      # reachable-space filter: palm normal R[:,0] not facing the ground
  facing_cone_deg: 60         # palm normal within 60 deg of -x, towards the thrower
  max_rotation_deg: 60        # catching orientations within 60 deg of the start orientation
  duration: [0.4, 0.8]        # s, minimum-jerk reference, longer for longer reaches
  speed_fraction: 0.7         # lengthen a reach until its joints need <= 70% of the speed limits
  rate: 500                   # Hz, DLS IK ticks (the simulator's control rate)
  settle: 0.25                # s holding the target after the reference ends
  ik_iters: 2                 # DLS updates per tick
  damping: 0.01               # m
  end_position_tol: 0.002     # m; a reach ending farther from its target is replaced
  end_rotation_tol: 0.01      # rad
  finger_open: 1.0            # xi_f = 1 - synergy: 1 open, 0 closed
  closing_distance: 0.1       # m; the fingers close within about this distance of the target
  seed: 0
cache: data/motion/iiwa.npz   # reused when made with the same demos and robot settings
subsample: 5                  # fit on 100 Hz of the 500 Hz records
position:                     # x_h = p - p*, m
  n_components: 6
  objective: mse              # mse | likelihood
  margin: 0.05                # lambda_max((A_k + A_k^T)/2) <= -margin (normalized units): a margin
                              # of 0.05 keeps the convergence near the attractor fast enough
  max_outer: 30               # augmented-Lagrangian outer iterations = Lightning steps
  max_inner: 100              # L-BFGS iterations per outer iteration
  penalty: 10.0
  penalty_growth: 10.0
  feasibility_tol: 0.001
  objective_tol: 1.0e-6
  em_iters: 200
orientation:                  # x_o = log(R*^T R), rad (scaled axis-angle relative to the target)
  n_components: 3
  objective: mse
  margin: 0.05
  max_outer: 30
  max_inner: 100
  penalty: 10.0
  penalty_growth: 10.0
  feasibility_tol: 0.001
  objective_tol: 1.0e-6
  em_iters: 200
fingers:
  slave:                      # finger SEDS (1-D)
    n_components: 2
    objective: mse
    margin: 0.05
    max_outer: 30
    max_inner: 100
    penalty: 10.0
    penalty_growth: 10.0
    feasibility_tol: 0.001
    objective_tol: 1.0e-6
    em_iters: 200
  inference_components: 3     # P(Psi, xi_f), Psi = |x_h| (eq. 13), E[xi_f | Psi = 0] = 0 exactly (eq. 14)
  inference_iters: 200
  still_fraction: 0.05        # slave data: finger samples moving faster than 5% of their peak speed
  finger_open: 1.0
  closing_distance: 0.1
  cds:                        # Algorithm 1
    alpha: 1.0
    beta: 1.0
    dt: 0.002
    epsilon: 0.001
    max_steps: 6000
check:
  dt: 0.002                   # s, rollouts and timing-controller ticks
  horizon: 4.0                # s of rollout from each demonstration's start
  position_tol: 0.01          # m
  orientation_tol: 0.02       # rad
  timing_targets: 4           # catching poses of the timing check (24 runs, about 2 min)
  desired_times: [0.3, 0.55, 0.8]
  jump: 0.1                   # m, the target also jumps by 10 cm halfway (0: no jump runs)
  reach_radius: 0.005         # m
  time_tol: 0.010             # s
  position_error_tol: 0.01    # m
model_dir: models/motion      # position, orientation, fingers_slave, fingers_inference .safetensors
plots: true
trainer:
  max_steps: 10000
  log_dir: runs               # TensorBoard: runs/motion/<name>/version_N, with the PNGs and summary.json
  log_every_n_steps: 1
  progress_bar: false
  checkpoint_every_n_steps: 0
seed: 0
