# python -m train.reachable --config configs/reach/iiwa.yaml   (issue 6, item 5; paper Sec. II-B2, Fig. 7-8)
# Reachable space of robosuite's IIWA with the torchcatch hand, as a GMM over 9-D palm poses.
name: iiwa
robot_config: configs/robot/iiwa.yaml   # robot, hand and the conservative joint ranges
hand: null                              # null: the robot config's hand
sampling:
  mode: uniform          # uniform: random configurations; grid: the paper's slices**7 grid (10 slices: 10^7, ~5 min of FK)
  n_samples: 200000      # kept palm poses to train on (about 2.2 draws per kept pose with the default filter)
  slices: 10             # grid mode only
  chunk_size: 10000      # configurations per FK call; memory stays at a few chunks
  fk_dtype: float32
filter:
  z_min: 0.1             # m; the table is the plane z = 0 (paper)
  palm_down_cone_deg: 90 # discard palms whose normal is within this angle of straight down (90: normal_z < 0)
  palm_normal: "+x"      # torchcatch hand: +x of the palm frame is the outward normal (torchcatch.sim.hand)
gmm:
  components: [8, 12, 16, 22, 28, 36, 48]   # K by the lowest BIC (the paper found 22 for the LWR 4+)
  reg_covar: 1.0e-6
  tol: 1.0e-3            # change of the mean log-likelihood per sample
  max_iter: 100
  kmeans_iter: 10
  seed: 0
sweep_samples: 50000     # the sweep fits on this many samples, the chosen K is refitted on all; null: all
threshold_quantile: 0.001  # fraction of training poses below the likelihood threshold (paper's 99%: 0.01)
shell:                   # wrist shell: the wrist centre's distance from the shoulder, learned from FK (WristShell)
  enabled: true          # part of the model's acceptance test; without it ~45% of accepted poses are unreachable
  margin: 0.0005         # m on both sides of the training range (covers rounding and sampling, not IK slack)
  n_fit: 2000            # configurations per least-squares fit of the wrist and shoulder centres
model_path: models/reach/iiwa.safetensors
plot_samples: 4000
trainer:
  max_steps: 10000
  log_dir: runs          # TensorBoard: runs/reach/<name>/version_N, with bic.png, contours.png, summary.json
  log_every_n_steps: 1
  progress_bar: false
  checkpoint_every_n_steps: 0
seed: 0
