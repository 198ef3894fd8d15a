# python -m train.graspable --config configs/grasp/racket.yaml   (issue 6, item 4; paper Sec. II-B1, Fig. 3-5)
# Graspable space of the racket for the torchcatch hand: simulated grasp demonstrations -> 9-D GMM.
object: racket
name: null               # run name; null: the object
sampling:                # candidate palm poses around the graspable part (torchcatch/sim/objects.py);
                         # each range below is [low, high] of the truncated normal draw
  along: [0.0, 1.0]      # fraction along the handle segment, 0 = start, 1 = end
  around_deg: [-180.0, 180.0]  # palm direction about the handle axis, from the object's x axis: from any side
                         # (with [-45, 45] seed 1000 caught 8 of 30 hammers and 17 of 27 rackets)
  roll_deg: [-20.0, 20.0]  # hand turned about its palm normal (handle no longer square across the palm)
  tilt_deg: [-5.0, 5.0]  # hand turned about the finger direction (one handle end nearer the palm)
  gap: [0.005, 0.02]     # m from the palm surface to the handle surface
  palm_offset: [-0.01, 0.03]  # m of the handle axis along the fingers from the palm centre
  flip_probability: 0.5  # thumb towards either end of the handle
  distribution: normal   # centred in each range, its ends at +-2 sd (truncated): a person varying a
                         # comfortable grasp; uniform draws leave held-out grasps in the corners
trial:                   # a candidate is a demonstration when this hold trial keeps the object
  duration: 0.5          # s of arm motion after closing (hold_success uses 2 s; 0.5 s keeps collection short)
  arm_speed: 1.0         # rad/s peak joint speed of the shaking motion
  close_time: 0.2        # s for the fingers to close, gravity on the object compensated
  max_slip: 0.03         # m of slip of the grasp point in the palm frame that still counts as held
  max_start_penetration: 0.001  # m; an open hand overlapping the object more is rejected unsimulated
  slip_at: grasp_point   # the point of the graspable part nearest the palm: the frame origin of a long
                         # object moves a lot when the object only pivots a little about the grasp
  max_rotation_deg: 45.0 # and the object turns less than this in the hand (the same for every object)
collect:
  n_accept: 400          # successful grasps (the paper: 300; 80 held out resolve 0.97 better than 60)
  cache_dir: data/grasps # <object>.npz + <object>.json; reruns with the same settings read it
  workers: 2             # processes running trials
  batch_size: 32         # candidates per batch and per cache write
  max_trials: 20000
  overwrite: false       # true: discard a cache collected with other settings
  progress: true
holdout_fraction: 0.2    # successful grasps kept out of training for grasp_holdout_accept
gmm:
  components: [1, 2, 3, 4, 5, 6, 8, 10, 12, 15]   # K by the lowest BIC (paper: 10-15)
  reg_covar: 1.0e-3      # added to covariance diagonals of the scaled poses: 1.1e-6 m^2 on positions, 1e-3 on rotations
  tol: 1.0e-4
  max_iter: 300
  kmeans_iter: 10
  seed: 0
position_scale: 30.0     # EM sees positions in units of 3.3 cm (see reg_covar; at 10 the bottles' 4 mm
                         # range of palm gaps blurs into the neck); the model file is in metres
threshold_quantile: 0.005 # 99.5% of the training grasps above the threshold: the mixture of 320 grasps
                         # accepts 1-2% fewer held-out grasps than training ones, so the paper's 99%
                         # (0.01) keeps only 96-97% of the held-out ones
model_path: models/grasp/racket.safetensors
n_false_accept: 100      # model-accepted samples tried in simulation for grasp_false_accept_rate
plot_slices: true
trainer:
  max_steps: 10000
  log_dir: runs          # TensorBoard: runs/grasp/<name>/version_N, with bic.png, contours.png, summary.json
  log_every_n_steps: 1
  progress_bar: false
  checkpoint_every_n_steps: 0
seed: 0
