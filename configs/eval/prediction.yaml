# Forecast accuracy of the learned dynamics vs ballistic and rigid-body baselines (paper Fig. 12, 13).
# python -m eval.prediction --config configs/eval/prediction.yaml
seed: 0
objects: [bottle, water_bottle, racket, box, hammer]
model_dir: models/dynamics         # <object>.safetensors from python -m train.dynamics
data_dir: data                     # test throws of data/<object> (generated if missing)
data_config: configs/data/{object}.yaml
n_test: 10                         # the paper tests ten trajectories per object
horizons: [0.1, 0.2, 0.3, 0.5]     # s before the catch
curve_lead_s: 0.5
curve_step_frames: 6               # Fig. 12 curve every 6 frames (25 ms at 240 Hz)
catch_center: [-0.55, 0.0, 0.79]   # the home palm position; catch time = closest approach of the true flight (m)
init_measurements: 3
forecast_dt: 0.01
ekf:                               # same filter for every process model
  meas_pos_std: 0.0002             # the recordings' noise: 0.2 mm, 0.3 deg (quaternion ~ half the angle)
  meas_quat_std: 0.0026
  accel_noise_std: 0.5
  quat_accel_noise_std: 1.0
  init_vel_std: 3.0
  init_quat_rate_std: 5.0
  max_step: 0.01
# The water as a hidden state (torchcatch.flight.SlidingMassModel, 20-D SlidingMassEKF): the MJCF's shell and
# sliding mass, the air from the learned model of the object with the same shell. Reported as svr_sliding_mass.
sliding_mass: {water_bottle: bottle}
sliding_mass_noise:
  mass_accel_noise_std: 0.5        # m/s^2 per sqrt(Hz) on the water's acceleration. Chosen on 20 training throws
                                   # (0.1 s: 0.25 / 0.5 / 1 gave 1.00 / 0.98 / 1.17 cm, 5.9 / 5.3 / 7.1 deg)
  init_offset_std: 0.05            # m, the water's offset from its rest when the filter starts
  init_offset_rate_std: 0.3        # m/s
train_throws: [20, 50, 100]        # scaling study at the shipped hyperparameters
scaling_data_dir: data/scaling
plot_object: water_bottle
fig13_lead_s: 0.5
true_state_every_s: 0.05           # from_true_state: forecasts from the true state every 50 ms of each test throw
state_parts_horizon: 0.4           # svr state_parts: forecasts 0.4 s ahead from the EKF's state, from it with the true
state_parts_every_frames: 6        # velocity / quaternion rate / both, and from the true state, every 25 ms,
state_parts_bins: [0.05, 0.15, 0.3]  # binned by the time since the first measurement (0-0.05, ..., 0.3- s)
out_dir: runs/eval_prediction
