# Throw dataset of the water_bottle: python -m train.throws --config configs/data/water_bottle.yaml
# Ranges of the paper's Table I (real throws), recorded like the paper's OptiTrack at 240 Hz.
object: water_bottle
seed: 0
n_train: 20
n_test: 20
out_dir: data
throw:
  preset: table1
  orientation_spread_deg: 30.0
  timestep: 0.002      # upper bound; 240 Hz sampling runs the simulator at 1/720 s
  max_time: 1.5
  density: 1.2         # air, kg/m^3
  viscosity: 1.8e-5    # air, Pa s
recording:
  rate_hz: 240.0
  position_noise_m: 0.0002    # OptiTrack-like: 0.2 mm per axis
  orientation_noise_deg: 0.3  # three markers ~10 cm apart
  dropout_prob: 0.01
  dropout_max_frames: 5
  visibility_range_m: 3.5
