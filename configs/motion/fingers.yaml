# python -m train.motion --config configs/motion/fingers.yaml : the CDS fingers alone (slave SEDS and the
# inference model); the master is models/motion/position.safetensors, trained before. Other keys: configs/motion/iiwa.yaml.
seed: 0
models: [fingers]
fingers:
  slave: {n_components: 2, objective: mse, margin: 0.05}
  inference_components: 3
  closing_distance: 0.1
  cds: {alpha: 1.0, beta: 1.0, dt: 0.002, epsilon: 0.001, max_steps: 6000}
