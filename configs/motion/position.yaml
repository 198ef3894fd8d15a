# python -m train.motion --config configs/motion/position.yaml : the hand position SEDS alone
# (x_h = p - p*, attractor at the origin). Every key not set here takes the defaults of configs/motion/iiwa.yaml.
seed: 0
models: [position]
position:
  n_components: 6
  objective: mse
  margin: 0.05
  max_outer: 30
