# Magnetometer: hard iron b_m and soft iron T_m K_m from the field's constant norm, the alignment
# R_body_mag to the IMU from the constant dip angle, and the parameter files ArduPilot and PX4 load.
# Every key is shown with its default.
#
#   calibgraph run configs/magnetometer.yaml --input mag=mag.txt --out results/
#   calibgraph run magnetometer --input flight.tlog --out results/ --set field_norm="{value: 48.5, units: uT}"
#
# Calibrated field = T K (raw - b), of norm field_norm in every orientation; T symmetric with unit
# diagonal (or general), K diagonal. Record 30-60 s turning the vehicle through every attitude
# (nose down and up, on each side, upside down), away from steel and with the motors off; for the
# alignment, record the accelerometer too and hold the vehicle still in 10-30 attitudes.
pipeline: magnetometer

# The calibrated field's norm: 1 (normalised), or the local field strength, e.g.
#   field_norm: {value: 48.5, units: uT}      (units: gauss, mgauss, uT, nT, tesla)
# The exports then give the field in its physical strength (see docs/magnetometer.md).
field_norm: 1.0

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

magnetometer:
  structure: symmetric    # symmetric: T symmetric, unit diagonal (3 terms; 9 parameters in all);
                          # general: 6 terms (12), needs the accelerometer (T then maps into the body frame)
  units: auto             # the raw readings' units: auto (the reader's, or guessed from the field's size),
                          # gauss, mgauss, uT, nT, tesla or counts
  noise_sigma: auto       # per sample, in field-norm units; auto: the robust spread of the norm residuals
  robust:
    kernel: cauchy        # none, huber, cauchy, tukey or geman_mcclure, applied to each sample's residual
    k: 3.0                # kernel threshold, in sigmas
  fallback: none          # none: refuse when the coverage leaves the soft iron unobservable;
                          # hard_iron: then keep T = I and K isotropic, and estimate b only
  min_samples: 200        # fewer samples than this is refused
  block_samples: 20       # consecutive samples per block of the variance test (noise that is not white)
  free: [T, K, b]         # parameter groups to estimate; the others stay at identity / zero
  factors: []             # extra factors on the variable 'mag.intrinsics', e.g.
                          # - {name: vector_prior, params: {components: [b_z], mean: [0.12], sigma: [0.01]}}
                          # (in the units calibration.yaml reports: K per raw unit, b in raw units)

coverage:                 # of the sphere of directions, by the initially calibrated samples
  cells: 200              # cells of the Fibonacci grid on the sphere
  min_share: 0.25         # share of cells holding samples below which the soft iron is refused
  cone_deg: 45.0          # each body axis (+-x, +-y, +-z) needs a sample within this angle

alignment:                # R_body_mag and the dip angle from the accelerometer's static poses
  enabled: auto           # auto: when an accelerometer is among the inputs; true: required; false: skip
  static:                 # the static detector on the accelerometer (as in imu_intrinsics)
    init_duration: 10.0   # s: the still period at the start of the recording
    window: 1.0
    multipliers: [2, 3, 4, 5, 6, 7, 8, 9, 10]
    min_intervals: 10     # fewer static poses (with magnetometer samples) than this is refused
    min_duration: 1.0
    samples_per_interval: 100   # (not used here: every sample of a pose is averaged)
  accel_calibration: null # an imu_intrinsics calibration.yaml to correct the accelerometer with first
  max_sigma_deg: 2.0      # refuse a rotation R_body_mag less determined than this (1-sigma, any axis)
  robust:
    kernel: cauchy
    k: 3.0

exports:
  ardupilot: true         # ardupilot.parm: COMPASS_OFS, COMPASS_DIA, COMPASS_ODI, COMPASS_SCALE
  px4: true               # px4.params: CAL_MAG0_{X,Y,Z}OFF, SCALE, ODIAG
  instance: null          # compass index (0: COMPASS_OFS_X / CAL_MAG0_*); null: the stream's instance

solver:
  max_iterations: 100
  relative_tolerance: 1.0e-8

report:
  plots: true             # write report.html with its PNG plots
