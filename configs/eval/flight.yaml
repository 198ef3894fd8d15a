# Flight data check: python -m eval.flight --config configs/eval/flight.yaml
# Targets (issue 4): ballistic_dev_m_at_0.5s >= 0.03 for bottle, racket, box; 20 throws < 10 s on one core.
seed: 0
objects: [bottle, box, hammer, racket, water_bottle]
n_throws: 20
preset: default        # Table I ranges where the paper has them, the paper's simulation ranges otherwise
ballistic_at_s: 0.5
n_plot: 3
out_dir: runs/eval_flight
throw:
  orientation_spread_deg: 30.0
  timestep: 0.002
  max_time: 1.5
  density: 1.2
  viscosity: 1.8e-5
recording:
  rate_hz: 240.0
  position_noise_m: 0.0002    # OptiTrack-like: 0.2 mm per axis
  orientation_noise_deg: 0.3  # three markers ~10 cm apart
  dropout_prob: 0.01
  dropout_max_frames: 5
  visibility_range_m: 3.5
preprocess:
  cutoff_hz: 25.0
  order: 2
  max_gap_s: 0.025
  min_samples: 12
  edge: quadratic
  edge_fit_s: 0.05
