simulate: flight
# A simulated multicopter flight with known truth: IMU + GPS (calibgraph simulate flight).
#   calibgraph simulate flight --out sim/ --set duration_s=300 --set gps.time_offset_s=0.1
# Writes session.tlog, session.bag (session.bin: see outputs), truth.csv, truth.yaml (frames and conventions in words).
# World NED about `origin`, body FRD, gravity g_w = [0, 0, +g], quaternions Hamilton [w, x, y, z]
# body to world, time in s on the log clock (= the IMU clock = the truth's time, from 0).
#   accelerometer:  f_b = R^T (a_w - g_w) + b_a + n_a     (still and level: [0, 0, -g])
#   gyroscope:      omega_m = omega_b + b_g + n_g
#   GPS fix stamped t:  p_fix = p(t - dt) + R(t - dt) lever_arm + b_p(t - dt) + n     (dt = time_offset_s)
#   GPS velocity:       v_fix = v(t - dt) + R(t - dt) (omega_b(t - dt) x lever_arm) + n_v
# Every value below is the default.
seed: 0                      # the trajectory, the clocks, the IMU and the GPS errors draw from separate streams
duration_s: 120.0            # s, the whole recording
still_s: 5.0                 # s still, level on the ground at the start (for roll, pitch and the gyro bias)
gravity: 9.80665             # m/s^2
imu:
  rate_hz: 200.0             # nominal sample rate
  jitter_s: 2.0e-5           # s, std of the sample instants about k / rate_hz (clipped to a quarter period);
                             # the stamps are the true instants (whole µs)
  sample: average            # average: sample k is the mean of the true signal over [t_k, t_k+1];
                             # point: its value at t_k
  accel_noise_density: 2.0e-3  # m/s^2/sqrt(Hz): white noise, sigma per sample = density * sqrt(rate_hz)
  gyro_noise_density: 2.0e-4   # rad/s/sqrt(Hz)
  accel_random_walk: 3.0e-4    # m/s^2/sqrt(s): the bias increment over dt has sigma random_walk * sqrt(dt)
  gyro_random_walk: 2.0e-5     # rad/s/sqrt(s)
  accel_bias_start: [0.05, -0.04, 0.08]     # m/s^2, the turn-on bias (body FRD)
  gyro_bias_start: [0.003, -0.002, 0.001]   # rad/s
  accel_lsb: 0.0024          # m/s^2, readings rounded to a multiple of this (16 bit, +-8 g); 0: not rounded
  gyro_lsb: 0.00107          # rad/s (16 bit, +-2000 deg/s); 0: not rounded
gps:
  rate_hz: 10.0              # fixes on the GPS's own grid (a random phase against the IMU's)
  lever_arm: [0.10, -0.05, -0.25]  # m, IMU -> antenna in the body (FRD: forward, left, up here)
  time_offset_s: 0.06        # s, GPS latency: a fix stamped t measures the state at t - time_offset_s
  sigma_h_m: 0.15            # m, white noise north and east (each)
  sigma_v_m: 0.3             # m, white noise down
  bias_random_walk: 0.02     # m/sqrt(s), a 3-D random-walk position bias starting at 0
  velocity_sigma: 0.05       # m/s per axis, white noise on the NED velocity
  outlier_fraction: 0.005    # share of fixes that jump ...
  outlier_m: 5.0             # ... by this many metres in a uniformly random direction
origin:                      # the local NED origin (WGS84); the vehicle starts here
  lat_deg: 47.397742         # deg north
  lon_deg: 8.545594          # deg east
  h_m: 488.0                 # ellipsoidal height; the fixes' altitudes are ellipsoidal heights too
trajectory:
  altitude_m: 10.0           # m climbed in the take-off
  takeoff_s: 8.0             # s from the end of the still period to full pace
  max_speed: 6.0             # m/s, bound on the horizontal path's speed
  max_accel: 3.0             # m/s^2, bound on the horizontal path's acceleration (tilts to about 17 deg)
  yaw_rate_deg_s: 15.0       # deg/s, the constant part of the turn rate (sign drawn at random)
outputs: [tlog, bag]         # tlog: session.tlog (MAVLink); bag: session.bag (ROS 1); truth.csv, truth.yaml always;
                             # bin: session.bin, an ArduPilot DataFlash log: IMU (FRD, rad/s, m/s^2), GPS (Lat/Lng,
                             # Alt ellipsoidal, Spd, GCrs, VZ down) and GPA (HAcc, VAcc, VV) per fix
