# Flight calibration: one graph per flight log with the trajectory (pose, velocity and IMU bias at
# keyframes, linked by GTSAM's IMU preintegration), the biases' random walks, and GPS with the
# antenna lever arm, its time offset and the receiver's random-walk position bias. Every key is
# shown with its default.
#
#   calibgraph run flight --input flight.ulg --out results/
#   calibgraph run flight --input flight.tlog --prior imu=bench/calibration.yaml --out results/
#
# Model: a_m = a + b_a + n_a, w_m = w + b_g + n_g (after the bench calibration T K (raw - b)),
# db/dt = n_b; a GPS fix stamped t measures the antenna at true time t - time_offset:
# p_gps = p + R r_gps + b_p + n, db_p/dt = n_p. World NED from the first fix (WGS84), body FRD.
# Any key can be set from the command line with --set dotted.key=value.
pipeline: flight

# Local gravity magnitude in m/s^2, or the location to compute it from (WGS-84 normal gravity):
#   gravity: {latitude_deg: 47.4, height_m: 400}
gravity: 9.80665

input:
  time_scale: 1.0     # a table's time column times this gives seconds (1e-3 for ms, 1e-6 for us)
  rate_hz: null       # sample rate, only for tables without a time column
  topics: null        # ROS bags: the topics to read, e.g. [/imu/data, /fix]; null: every
                      # topic of a readable message type
  start: 0.0          # s after the first sample: drop what comes before
  end: null           # s after the first sample: drop what comes after (null: keep to the end)
  streams: {}         # the stream to use for a sensor where the log has several (`calibgraph inspect`
                      # lists them), e.g. {accel: "sensor_accel[1]", gps: vehicle_gps_position}:
                      # the start of its source, [instance], or both. {}: the highest-rate stream

keyframes:
  rate_hz: 10.0       # states at least this often; every GPS fix also gets a keyframe

imu:
  # Continuous-time noise of the calibrated readings (datasheet or Allan variance), or auto: from
  # the readings' sample-to-sample scatter over the flight (white noise plus the vibration a
  # slowly logged IMU aliases, which the preintegration must treat as noise):
  accel_noise_density: auto     # m/s^2/sqrt(Hz) (velocity random walk)
  gyro_noise_density: auto      # rad/s/sqrt(Hz) (angle random walk)
  accel_random_walk: 0.0003     # m/s^3/sqrt(Hz): strength of the accelerometer bias random walk
  gyro_random_walk: 2.0e-05     # rad/s^2/sqrt(Hz): strength of the gyroscope bias random walk
  accel_bias_sigma: 0.5         # m/s^2: prior 1-sigma of the first accelerometer bias (its turn-on
                                # repeatability; with --prior imu added to the bench's sigma of b)
  gyro_bias_sigma: 0.05         # rad/s: the same for the gyroscope
  body_frame: auto              # axes of the logged IMU: FRD, FLU (ROS REP 103), or auto (FLU for ROS bags)
  still:                        # the first still period: roll, pitch and the gyroscope bias start there
    window_s: 0.5               # s: windows whose per-axis standard deviations are tested
    accel_std: 0.15             # m/s^2: still when every axis varies less than this ...
    gyro_std: 0.02              # rad/s: ... and the gyroscope less than this
    min_duration_s: 1.0         # s: the shortest still period used

gps:
  sigma_h_m: auto               # 1-sigma of a fix, horizontal: auto = the receiver's own accuracy (eph)
                                # where the log has it, else default_sigma_h_m
  sigma_v_m: auto               # the same, vertical (epv)
  default_sigma_h_m: 1.0        # m: where the receiver does not say
  default_sigma_v_m: 2.0        # m
  velocity: auto                # GPS velocity factors: auto = where the log has velocity; true = required
  velocity_sigma: 0.2           # m/s per axis
  robust:                       # against jumps and multipath
    kernel: huber               # none, huber, cauchy, tukey, geman_mcclure
    k: 2.0                      # threshold in sigmas
  min_fixes: 10                 # fewer fixes during the IMU's span is refused
  lever_arm:                    # antenna position in the body frame (FRD), m
    estimate: auto              # auto: estimated, held at the prior when the flight does not determine
                                # it (sigma above max_sigma_m); true: always estimated; false: held
    prior: [0.0, 0.0, 0.0]      # m
    prior_sigma_m: 0.5          # m
    max_sigma_m: 0.05           # m
  time_offset:                  # GPS latency: a fix stamped t is the antenna at t - offset
    estimate: auto              # as for the lever arm
    prior_s: 0.0                # s
    prior_sigma_s: 0.2          # s
    max_sigma_s: 0.02           # s
  bias:                         # the receiver's slowly wandering position error, zero at the first fix
                                # by definition (a constant receiver error and the track's absolute
                                # position are one unknown: the track is in the receiver's frame there)
    model: random_walk          # random_walk (one state per fix) or none
    random_walk: 0.02           # m/sqrt(s)

odometry:                       # wheel odometry (nav_msgs/Odometry): the body-frame velocity
  use: auto                     # auto: where the log has it; true: required; false: ignored
  rotation:                     # R_body_odom, the odometer's frame into the IMU's (a robot's IMU is often
                                # mounted turned); its start from the IMU alone: the odometer's z axis
                                # along gravity (a ground vehicle is about level), its forward axis along
                                # the accelerations it sees
    estimate: true              # false: held at that start
    tilt_sigma_deg: 1.0         # 1-sigma of roll and pitch about the start (gravity's: velocities tell
                                # them only through the receiver's vertical, rarely better)
    yaw_sigma_deg: 5.0          # 1-sigma of the yaw about the odometer's z axis
  sigma: [0.1, 0.1, 0.1]        # m/s, body x (forward), y, z
  robust:
    kernel: huber               # wheel slip
    k: 2.0

solver:
  max_iterations: 50
  relative_tolerance: 1.0e-06   # stop when the cost falls by less than this fraction

report:
  plots: true                   # false: no report.html plots
