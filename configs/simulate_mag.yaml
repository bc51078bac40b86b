# A simulated magnetometer session with known hard and soft iron (calibgraph simulate).
#   calibgraph simulate configs/simulate_mag.yaml --out sim/ --set seed=3 --set motion=poses
# Truth follows the model calibrated = T K (raw - b) with |calibrated| = the field norm.
simulate: magnetometer_session
seed: 0
motion: hand                 # hand: turned continuously by hand; poses: held still in poses
                             # (with an accelerometer, for the alignment); heading_poses: heading only
rate_hz: 50.0
samples: 2000                # hand: how many samples
turn_seconds: 1.0            # hand: time between random orientations
planar_axis: null            # hand: turn about this body axis only (x, y or z: an unobservable session)
init_duration: 10.0          # poses: s still at the start
poses: 30
static_duration: [2.0, 3.0]
motion_duration: [1.0, 1.5]
field_gauss: 0.5             # the Earth field's strength
dip_deg: 60.0                # its inclination below the horizontal
units: gauss                 # gauss, mgauss, uT, nT, tesla or counts
counts_per_gauss: 1090.0     # for units: counts
magnetometer:
  structure: symmetric       # symmetric or general T
  misalignment: [0.045, -0.06, 0.035]
  scale: [1.08, 0.92, 1.03]
  hard_iron: [2.1, -1.7, 1.2]  # field units (gauss): several times the field
  noise_sigma: 0.004
  outliers: 0.02             # share of samples replaced by outliers
R_body_mag_rpy_deg: [2.0, -1.5, 4.0]  # the magnetometer's mounting in the body frame (roll, pitch, yaw)
accel_noise: 0.01            # m/s^2 per axis (poses: the accelerometer is ideal otherwise)
gravity: 9.80665
outputs: [table]             # table and/or tlog
realism:                     # beyond the calibration's model (0: off); hand-held values in brackets
  turn_wobble: 0.0           # hand: each turn's second axis, perpendicular, as a share of its angle [0.3]
  tremor_deg: 0.0            # hand tremor, RMS angle per axis [0.02-0.1]
  tremor_hz: [4.0, 12.0]     # its band
  bias_walk: 0.0             # the hard iron's random walk, field units per sqrt(s) [1e-4]
  quantum: 0.0               # raw readings rounded to this step, raw units [0.0015 gauss = 0.15 uT]
  accel_rate_hz: null        # poses: the accelerometer on its own clock at this rate (null: the
                             # magnetometer's samples) [100-1000; autopilots log them apart]
  accel_phase_s: 0.0         # its first sample this long after the magnetometer's [0-0.01]
