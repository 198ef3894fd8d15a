# Dynamics of the water_bottle (paper sec. II-A, eq. 1-3): python -m train.dynamics --config configs/dynamics/water_bottle.yaml
# The dataset data/water_bottle is generated from configs/data/water_bottle.yaml if it is missing.
object: water_bottle
seed: 0
data_dir: data
data_config: configs/data/{object}.yaml
max_train_throws: 100    # the first 100 training throws (the dataset is extended to 100 if it has fewer; 0: all).
                         # The paper threw each object 20 times; with 50 the 0.1-s forecast errors fell (racket
                         # 1.8 -> 0.7 cm, 8.2 -> 2.5 deg) and the loop caught more (validation seed 2000, 40 per
                         # object: 47 vs 31 of 101); 100 instead of 50 (trimmed ends): 141 vs 133 of 212 (seed
                         # 1000), 114 vs 110 of 170 (seed 3000)
max_samples: 900         # the stride is raised to ceil(n / 900): about this many samples, 848-919 (798-894
                         # support vectors; 1200: 933-1166, 44 of 101 and 55 of 148 in the loop, the same errors)
stride: 1
model_dir: models/dynamics
inputs: body             # SVRs of 9 body-frame features -> 6 body-frame accelerations (state: the paper's 14 -> 7)
prior: rigid_body        # the torque-free rigid body of the MJCF (Euler, COM offset) is part of the model, the SVRs
                         # fit what it leaves out (drag, lift, water); none: the SVRs alone, as the paper. Seed 1000
                         # 153 vs 142 of 212 (McNemar p 0.04), seed 3000 120 vs 114 of 170, seed 2000 109 vs 109 of
                         # 162: 40 throws gained, 23 lost over the three (p 0.04)
preprocess:
  cutoff_hz: 10.0        # Butterworth cutoff of the recordings: at 25 Hz the second derivatives were mostly noise
  trim_s: 0.03           # s dropped at both ends of each throw, where the filter's end effects stay in the
                         # second derivatives (bottle: SVR 0.23 -> 0.15 std off the true accelerations)
grid:                    # standardized inputs and outputs; epsilon in output standard deviations
  C: [10.0, 30.0, 100.0, 300.0, 1000.0]  # C [3, 10, 30] x gamma [0.03, 0.1] chose C 30 (10), gamma 0.03: its edges;
  gamma: [0.003, 0.01, 0.03]             # with the prior this grid chooses C / gamma bottle 100 / 0.03, box 300 /
                                         # 0.01, hammer 10 / 0.003, racket 1000 / 0.01, water bottle 10 / 0.03
  epsilon: [0.1]
  folds: 3               # grouped by throw
  tol: 1.0e-3
  max_iter: 200000
trainer:
  iters_per_step: 200    # SMO iterations per Lightning step
  max_iter: 1000000
  tol: 1.0e-3
  log_dir: runs
  progress_bar: true
