# python -m eval.spaces --config configs/eval/spaces.yaml   (issue 6, item 6)
# Reach and grasp spaces: reach_outside_fraction, reach_false_accept_rate, grasp_holdout_accept, grasp_false_accept_rate, EM timing.
reach_model: models/reach/iiwa.safetensors   # written by python -m train.reachable --config configs/reach/iiwa.yaml
robot_config: configs/robot/iiwa.yaml        # home configuration = the IK's start
reach_fresh: 1000000          # fresh uniform joint configurations; those passing the model's z/palm filter are scored
false_accept_samples: 1000    # model-accepted poses (drawn from the model, projected onto rotations, above the
                              # threshold, passing the filter and the model's wrist shell) checked with IK
tradeoff_quantiles: [0.5, 0.2, 0.05, 0.01, 0.002, 0.0005]   # other thresholds: fraction of fresh reachable poses below them
ik:
  max_iters: 100
  pos_tol: 1.0e-3             # m: a pose within 1 mm and 0.01 rad counts as reached
  rot_tol: 1.0e-2             # rad
  rot_weight: 0.2
  damping: 1.0e-2
  damping_min: 1.0e-4
  damping_max: 1.0
  max_step: 0.3
  null_gain: 0.0
  rest: null
  restarts: 16                # seeded random restarts for the targets not solved from home
  patience: 10
  seed: 0
em_samples: 200000            # reachable poses for the EM timing (same data for both implementations)
em_components: 22             # the paper's K for the LWR 4+
em_tol: 1.0e-3
em_max_iter: 100
em_reg_covar: 1.0e-6
em_sklearn: true
em_timing: true
chunk_size: 10000
out_dir: runs/eval/spaces
seed: 12345                   # not the training seed: fresh configurations
# Grasp part: held-out grasps are those train.graspable kept out (its config gives cache, split and seed).
grasp_objects: [hammer, racket, bottle, water_bottle, box]
grasp_config: "configs/grasp/{object}.yaml"
grasp_model: "models/grasp/{object}.safetensors"
grasp_false_accept: 100       # accepted model samples tried in simulation per object
