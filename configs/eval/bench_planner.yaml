# Catch-planner latency and agreement with the NumPy reference (issue 7):
#   python -m eval.bench_planner --config configs/eval/bench_planner.yaml
seed: 0
# Trained models (graspable / reachable space files, or GaussianMixture files); null builds a handle grasp mixture and an arm-like reach mixture.
grasp_model: null
reach_model: null
n_grasp: 15
n_reach: 22
n_slices: 50
n_problems: 200
repeats: 300
numpy_repeats: 10
numpy_steps: 20
agree_cm: 1.0
agree_deg: 5.0
threads: 1
out_dir: runs/bench_planner
planner:
  steps: 16
  candidates: 8
  keep_top: 6
  prune_ratio: 0.001
  palm_d: 0.5
  palm_axis: "-x"
  selection: max_likelihood
  init_distance: pose9
  dtype: float32
  backend: auto          # numba (compiled, slice by slice) when it imports, else torch
  ascent: newton         # Newton steps off the palm cone, mean-shift steps on it
  prune_slices: true     # skip slices whose upper bound shows they cannot be chosen
