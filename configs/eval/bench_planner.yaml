# Catch-planner latency and agreement with the NumPy reference (issue 7):
#   python -m eval.bench_planner --config configs/eval/bench_planner.yaml
seed: 0
# The trained models (issue 7): the bottle's all-round graspable space (K = 2 by BIC) and the IIWA's reachable space (L = 48).
# null builds a handle grasp mixture of n_grasp and an arm-like reach mixture of n_reach components instead (the
# paper's K ~ 15, L ~ 22; that synthetic reach mixture's palm axis is -x: --planner.palm_axis "-x").
grasp_model: models/grasp/bottle.safetensors
reach_model: models/reach/iiwa.safetensors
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
baseline: null           # a git revision (--baseline HEAD): its planner timed against this tree's in the same run,
baseline_rounds: 3       # problem by problem, alternating which goes first (metrics: ratio_vs_baseline,
baseline_best_of: 3      # baseline_same_plan_rate); on this machine separate runs move by 20-40%, the ratio by a few %
planner:
  steps: 12               # with cone_step kkt: agreement 0.995 (10: 0.99; 16: 0.995, interleaved 1.014 of the time, p99 +16%)
  tol: 3.0e-4             # the ascent stops when no entry of eta moves more (0.3 mm): interleaved 0.92 of the
                         # time at the default 1e-8 (6e-6 in float32), agreement 0.995 either way; 1e-3: 0.90, 0.99
  candidates: 8
  keep_top: 6
  prune_ratio: 0.001
  palm_d: 0.5
  palm_axis: "+x"         # the torchcatch hand's palm normal (the trained models' frame)
  selection: max_likelihood
  init_distance: pose9
  dtype: float32
  backend: auto          # numba (compiled, slice by slice) when it imports, else torch
  ascent: newton         # Newton steps off the palm cone, mean-shift steps on it
  cone_step: kkt         # steps held to the palm cone's linearization: the ascent ends at the density's maximum
                         # on the cone (the NumPy reference too); "project": the paper's step, then the palm
                         # turned back onto the cone
  prune_slices: true     # skip slices whose upper bound shows they cannot be chosen
