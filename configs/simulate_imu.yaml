# A simulated multi-pose static IMU session with known calibration (calibgraph simulate).
#   calibgraph simulate configs/simulate_imu.yaml --out sim/ --set seed=3 --set poses=40
# Truth follows the model calibrated = T K (raw - b); readings are b + (T K)^-1 (true + noise).
simulate: imu_static_session
seed: 0
rate_hz: 100.0
gravity: 9.80665            # m/s^2
init_duration: 30.0         # s still at the start
poses: 36                   # static orientations, the first one included, drawn uniformly from SO(3)
static_duration: [2.0, 4.0] # s each pose is held (uniform between)
motion_duration: [1.0, 2.0] # s each turn takes
units: si                   # si: m/s^2 and rad/s (tlog: HIGHRES_IMU); counts: integers (tlog: RAW_IMU)
accelerometer:              # T upper triangular: misalignment = [alpha_yz, alpha_zy, alpha_zx]
  misalignment: [0.004, -0.007, 0.011]
  K: [1.021, 0.984, 1.012]
  b: [0.21, -0.14, 0.33]
  noise_sigma: 0.01         # m/s^2 per sample and axis, white
gyroscope:                  # T general: misalignment = [t_xy, t_xz, t_yx, t_yz, t_zx, t_zy]
  misalignment: [0.006, -0.004, 0.009, 0.003, -0.008, 0.005]
  K: [0.97, 1.03, 1.015]
  b: [0.011, -0.007, 0.004]
  noise_sigma: 0.002        # rad/s per sample and axis, white
outputs: [tlog, table]
