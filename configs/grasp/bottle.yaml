# python -m train.graspable --config configs/grasp/bottle.yaml   (issue 6, item 4; paper Sec. II-B1, Fig. 3-5)
# Graspable space of the bottle for the torchcatch hand: simulated grasp demonstrations -> 9-D GMM.
object: bottle
name: null               # run name; null: the object
sampling:                # candidate palm poses around the graspable part (torchcatch/sim/objects.py);
                         # each range below is [low, high] of the truncated normal draw
  along: [0.75, 1.0]     # upper neck: lower, the 9 cm wide palm plate would start inside the shoulder
  around_deg: [-45.0, 45.0]  # palm direction about the neck axis, from the bottle's x axis
  roll_deg: [-20.0, 20.0]  # hand turned about its palm normal
  tilt_deg: [-5.0, 5.0]  # hand turned about the finger direction
  gap: [0.003, 0.015]    # m from the palm surface to the neck (>= 1.5 mm clears the wider cap)
  palm_offset: [-0.01, 0.03]  # m of the neck axis along the fingers from the palm centre
  flip_probability: 0.5  # thumb towards the cap or towards the shoulder
  distribution: normal   # centred in each range, its ends at +-2 sd (truncated): a person varying a
                         # comfortable grasp; uniform draws leave held-out grasps in the corners
trial:                   # a candidate is a demonstration when this hold trial keeps the object
  duration: 0.5          # s of arm motion after closing (hold_success uses 2 s; 0.5 s keeps collection short)
  arm_speed: 1.0         # rad/s peak joint speed of the shaking motion
  close_time: 0.2        # s for the fingers to close, gravity on the object compensated
  max_slip: 0.05         # m of slip in the palm frame that still counts as held
  max_start_penetration: 0.001  # m; an open hand overlapping the object more is rejected unsimulated
collect:
  n_accept: 300          # successful grasps (the paper: 300 samples)
  cache_dir: data/grasps # <object>.npz + <object>.json; reruns with the same settings read it
  workers: 2             # processes running trials
  batch_size: 32         # candidates per batch and per cache write
  max_trials: 20000
  overwrite: false       # true: discard a cache collected with other settings
  progress: true
holdout_fraction: 0.2    # successful grasps kept out of training for grasp_holdout_accept
gmm:
  components: [1, 2, 3, 4, 5, 6, 8, 10, 12, 15]   # K by the lowest BIC (paper: 10-15)
  reg_covar: 1.0e-3      # added to covariance diagonals of the scaled poses: 1e-5 m^2 on positions, 1e-3 on rotations
  tol: 1.0e-4
  max_iter: 300
  kmeans_iter: 10
  seed: 0
position_scale: 10.0     # EM sees positions in dm (see reg_covar); the model file is in metres
threshold_quantile: 0.01 # the paper's 99% of demonstrations above the threshold
model_path: models/grasp/bottle.safetensors
n_false_accept: 100      # model-accepted samples tried in simulation for grasp_false_accept_rate
plot_slices: true
trainer:
  max_steps: 10000
  log_dir: runs          # TensorBoard: runs/grasp/<name>/version_N, with bic.png, contours.png, summary.json
  log_every_n_steps: 1
  progress_bar: false
  checkpoint_every_n_steps: 0
seed: 0
