# python -m eval.platform --config configs/eval/platform.yaml   (issue 3, item 5)
robot_config: configs/robot/iiwa.yaml
hand: null                # null: the robot config's hand (torchcatch_hand); "bare" needs no simulator
fk_configs: 1000          # random configurations, torch chain vs MuJoCo
ik_targets: 1000          # reachable targets: FK of random configurations within the joint limits
ik_dtype: float64
ik:
  max_iters: 100
  pos_tol: 1.0e-4         # m
  rot_tol: 1.0e-3         # rad
  rot_weight: 0.2         # m per rad of orientation error in the least-squares cost
  damping: 1.0e-2
  damping_min: 1.0e-4
  damping_max: 1.0
  max_step: 0.3           # rad per iteration, largest joint change
  null_gain: 0.0
  rest: null
  restarts: 8             # seeded random restarts for the targets the start from home does not solve
  patience: 10
  seed: 0
hold: true
hold_trials: 20
out_dir: runs/eval/platform
seed: 0
