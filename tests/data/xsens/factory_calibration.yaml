# Xsens MTi factory calibration for the imu_tk test recording, in calibgraph's convention
# calibrated = T K (raw - b), K = 1 / (counts per SI unit). Source: tests/data/xsens/README.md.
accelerometer:
  T: [[1.00, 0.00, -0.01], [0.01, 1.00, 0.01], [0.02, 0.01, 1.00]]
  K: [0.0024096385542168677, 0.0024213075060532689, 0.0024096385542168677]   # 1/415, 1/413, 1/415
  b: [33123, 33276, 32360]
  counts_per_unit: [415, 413, 415]
gyroscope:
  T: [[1.00, -0.01, -0.02], [0.00, 1.00, 0.04], [-0.01, 0.01, 1.00]]
  K: [0.00020929259104227711, 0.00021017234131988231, 0.00020981955518254302]  # 1/4778, 1/4758, 1/4766
  b: [32768, 32466, 32485]
  counts_per_unit: [4778, 4758, 4766]
