"""Real PX4 logs that cannot be calibrated from are refused with the reason, not a traceback."""

import subprocess
import sys
from pathlib import Path

from helpers import DATA

PX4 = DATA / "px4"


def _run(args, cwd):
    exe = Path(sys.executable).parent / "calibgraph"
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=120)


def test_bench_log_that_starts_moving_is_refused_for_the_imu(tmp_path):
    # pyulog's sample: the vehicle is handled for its first ~10 s, then rests on the bench
    log = PX4 / "pyulog_sample_auav_x21.ulg"
    proc = _run(["run", "imu_intrinsics", "--input", log, "--out", tmp_path / "out", "-q",
                 "--set", "static.init_duration=20"], tmp_path)
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    assert str(log) in line and "static.init_duration" in line and "are not still" in line
    assert not (tmp_path / "out").exists()
    # a shorter "still" period lies wholly in the handling: its windows are all busy
    proc = _run(["run", "imu_intrinsics", "--input", log, "--out", tmp_path / "out", "-q",
                 "--set", "static.init_duration=5"], tmp_path)
    assert proc.returncode == 2 and "the first 5 s are not still" in proc.stderr
    assert "quietest stretches" in proc.stderr
    # cropped to its still part (input.start), the log is one pose: too few for a calibration
    proc = _run(["run", "imu_intrinsics", "--input", log, "--out", tmp_path / "out", "-q",
                 "--set", "input.start=10", "--set", "static.init_duration=20"], tmp_path)
    assert proc.returncode == 3 and "found at most 1 static interval" in proc.stderr


def test_flight_log_has_too_few_magnetometer_samples(tmp_path):
    log = PX4 / "esc_status_log.ulg"
    proc = _run(["run", "magnetometer", "--input", log, "--out", tmp_path / "out", "-q"], tmp_path)
    assert proc.returncode == 2
    assert "magnetometer samples" in proc.stderr and "magnetometer.min_samples" in proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()
