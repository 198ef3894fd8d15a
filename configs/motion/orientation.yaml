# python -m train.motion --config configs/motion/orientation.yaml : the hand orientation SEDS alone
# (x_o = log(R*^T R), scaled axis-angle relative to the target). Other keys: the defaults of configs/motion/iiwa.yaml.
seed: 0
models: [orientation]
orientation:
  n_components: 3
  objective: mse
  margin: 0.05
  max_outer: 30
