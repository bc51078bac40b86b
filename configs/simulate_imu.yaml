# A simulated multi-pose static IMU session with known calibration (calibgraph simulate).
#   calibgraph simulate configs/simulate_imu.yaml --out sim/ --set seed=3 --set poses=40
# Truth follows the model calibrated = T K (raw - b); readings are b(t) + (T K)^-1 (true + noise),
# rounded to each sensor's step. The motion is continuous (turns whose axis changes, optional hand
# tremor) and each sensor samples it on its own clock; truth.yaml's b is the walking bias's mean
# over the still poses. Hand-held: --set realism.tremor_deg=0.05 --set realism.tremor_accel=0.02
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
  bias_walk: 3.0e-5         # the bias's random walk, m/s^2 per sqrt(s) (counts: counts per sqrt(s))
  quantum: 0.0024           # m/s^2 a step of the raw reading (16 bits over +-8 g; 0: not rounded; counts: 1)
  rate_hz: null             # its own sample rate (null: rate_hz)
  phase_s: 0.0              # its first sample this long after the start
  latency_s: 0.0            # its time stamps this much later than the instants it samples
gyroscope:                  # T general: misalignment = [t_xy, t_xz, t_yx, t_yz, t_zx, t_zy]
  misalignment: [0.006, -0.004, 0.009, 0.003, -0.008, 0.005]
  K: [0.97, 1.03, 1.015]
  b: [0.011, -0.007, 0.004]
  noise_sigma: 0.002        # rad/s per sample and axis, white
  bias_walk: 3.0e-6         # rad/s per sqrt(s)
  quantum: 0.00053          # rad/s a step (16 bits over +-1000 deg/s)
  rate_hz: null             # e.g. 200 with phase_s 0.0013: the gyroscope on its own clock
  phase_s: 0.0              #   (the tables are then accel.txt and gyro.txt)
  latency_s: 0.0
realism:
  turn_wobble: 0.3          # each turn's second axis, perpendicular to the first, as a share of its angle
  tremor_deg: 0.0           # hand tremor, RMS angle per axis in the held poses (0: a fixture; hands 0.02-0.1)
  tremor_accel: 0.0         # hand tremor, RMS linear acceleration per axis, m/s^2 (hands 0.01-0.05)
  tremor_hz: [4.0, 12.0]    # the tremor's band
  pivot_m: 0.1              # turned about a point this far from the sensor, m (a wrist; 0: its own origin)
outputs: [tlog, table]
