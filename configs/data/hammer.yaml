# Throw dataset of the hammer: python -m train.throws --config configs/data/hammer.yaml
# The hammer was thrown only in the paper's iCub simulation (section III-A): its ranges, at 100 Hz.
object: hammer
seed: 0
n_train: 20
n_test: 20
out_dir: data
throw:
  preset: paper_sim
  orientation_spread_deg: 30.0
  timestep: 0.002
  max_time: 1.5
  density: 1.2
  viscosity: 1.8e-5
recording:
  rate_hz: 100.0
  position_noise_m: 0.0002    # OptiTrack-like: 0.2 mm per axis
  orientation_noise_deg: 0.3  # three markers ~10 cm apart
  dropout_prob: 0.01
  dropout_max_frames: 5
  visibility_range_m: 3.5
