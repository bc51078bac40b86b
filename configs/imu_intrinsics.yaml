# IMU intrinsics: accelerometer misalignment T_a, scale K_a and bias b_a from a multi-pose
# static session (Tedaldi, Pretto, Menegatti, ICRA 2014). Every key is shown with its default.
#
#   calibgraph run configs/imu_intrinsics.yaml --input accel=acc.txt --out results/
#   calibgraph run imu_intrinsics --input session.tlog --out results/ --set gravity=9.81744
#   calibgraph run imu_intrinsics --input session.tlog --prior noise=still/calibration.yaml --out results/
#
# Calibrated reading = T K (raw - b); T upper triangular with unit diagonal (the accelerometer's
# axes define the body frame), K diagonal. Any key can be set from the command line with
# --set dotted.key=value.
pipeline: imu_intrinsics

# Local gravity magnitude in m/s^2, or the location to compute it from (WGS-84 normal gravity):
#   gravity: {latitude_deg: 45.41, height_m: 12}
gravity: 9.80665
# Its 1-sigma in m/s^2, part of the accelerometer scales' sigma (K scales with gravity, the same on
# all three axes); calibration.yaml gravity: {value, sigma, source}. null: 0.026 for the default
# 9.80665 (half the Earth's range, 9.780 to 9.832: 0.26 %), 0.0004 for a location or another number
# (the anomaly normal gravity leaves out, ~40 mGal).
gravity_sigma: null

input:
  time_scale: 1.0     # a table's time column times this gives seconds (1e-3 for ms, 1e-6 for us)
  rate_hz: null       # sample rate, only for tables without a time column
  topics: null        # ROS bags: the topics to read, e.g. [/imu/data, /imu/mag]; null: every
                      # topic of a readable message type
  start: 0.0          # s after the first sample: drop what comes before (a log that opens with handling)
  end: null           # s after the first sample: drop what comes after (null: keep to the end)
  streams: {}         # the stream to use for a sensor where the log has several (`calibgraph inspect`
                      # lists them), e.g. {accel: "sensor_accel[1]", gps: vehicle_gps_position}:
                      # the start of its source, [instance], or both; the sensor's other streams are
                      # left out. {}: the pipeline's default choice

static:
  init_duration: 30.0     # s: the still period at the start of the recording (the detector's reference)
  window: 1.0             # s: centred window of the variance used to detect still samples
  multipliers: [2, 3, 4, 5, 6, 7, 8, 9, 10]  # threshold = multiplier x the variance norm of the still period;
                          # each is tried and the one that determines the calibration best is kept
                          # (least det of the parameters' covariance, the poses' variance factor in it)
  min_intervals: 12       # fewer static intervals than this is refused (9 parameters to observe)
  min_duration: 1.0       # s: shorter still periods are not used
  samples_per_interval: 100  # central samples taken from each interval (null: all of them)

accelerometer:
  factor: triad_norm      # the norm factor (see `calibgraph factors`); a plugin's may be named instead
  residual: sample        # sample: one residual per static sample; interval_mean: one per interval
  noise_sigma: auto       # m/s^2 per sample; auto: from --prior noise=DIR/calibration.yaml where given
                          # (its densities N at this log's rate f: sqrt(mean(N^2) f)), else the spread
                          # of the norm over the still period
  robust:
    kernel: none          # none, huber, cauchy, tukey or geman_mcclure, applied to each residual
    k: 1.345              # kernel threshold, in sigmas
  free: [T, K, b]         # parameter groups to estimate; the others stay at identity / zero
  factors: []             # extra factors on the variable 'accel.intrinsics', e.g.
                          # - {name: vector_prior, params: {components: [K_x], mean: [0.00241], sigma: [1.0e-5]}}
                          # (in the units calibration.yaml reports: K in m/s^2 per raw unit, b in raw units)

gyroscope:
  calibrate: auto         # auto: when a gyroscope is among the inputs; true: required; false: skip
  bias: estimate          # estimate: in the solve, from the zero rate of every still pose;
                          # init_mean: held at the mean of the initial still period (as imu_tk)
  in_pose_motion: auto    # carry the poses' own motion (a hand's tremor) through the pose pairs, which
                          # then integrate from all of one pose to all of the next; auto: where the
                          # poses' rate spreads more than 1.5x the still start's; true; false
  noise_sigma: auto       # rad/s per sample; auto: from --prior noise=DIR/calibration.yaml where given
                          # (as the accelerometer's), else the spread over the initial still period
  free: [T, K, b]         # T general with unit diagonal (6), K diagonal (3), b (3)
  min_pairs: 8            # fewer usable pairs of consecutive poses than this is refused
  factors: []             # extra factors on 'gyro.intrinsics' (and 'accel.intrinsics')

joint:
  enabled: true           # refine both sensors in one graph after the sequential stages

solver:
  max_iterations: 100
  relative_tolerance: 1.0e-8     # stop when an iteration lowers the cost by less than this share

exports:                  # parameter files written beside calibration.yaml (calibgraph.imu_exports has the formulas)
  ardupilot: true         # ardupilot.parm: INS_ACCOFFS_*, INS_ACCSCAL_*, INS_GYROFFS_* (INS_ACC2*, INS_GYR2OFFS_* ... for IMU 2, 3)
  px4: true               # px4.params: CAL_ACCn_[XYZ]OFF, CAL_ACCn_[XYZ]SCALE, CAL_GYROn_[XYZ]OFF
  kalibr: true            # kalibr_imu.yaml: Kalibr's scale-misalignment intrinsics (its imu-<bag>.yaml form)
  instance: null          # the autopilot's IMU number (0 = the first); null: the recorded stream's instance
                          # (the misalignment, and the gyroscope's scale, have no autopilot parameter: each file
                          # and the run's notes say so, with the error left)

report:
  plots: true             # write report.html with its PNG plots
