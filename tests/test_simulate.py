"""calibgraph simulate: files, truth, and the tlog and table agreeing; a run on the tlog."""

import numpy as np
import pytest
import yaml

from calibgraph.cli import main
from calibgraph.readers import TableOptions, read_input
from calibgraph.simulation.imu import SimulateConfig, simulate_session


def test_simulated_session_is_physical():
    cfg = SimulateConfig(seed=1, poses=12, init_duration=10, units="si")
    s = simulate_session(cfg)
    theta = s.truth["accelerometer"]
    T, K, b = np.array(theta["T"]), np.array(theta["K"]), np.array(theta["b"])
    calibrated = (s.accel - b) * K @ T.T
    still = np.concatenate([np.flatnonzero((s.t >= a) & (s.t <= e)) for a, e in s.static])
    # the true calibration maps still readings to gravity's norm, to the noise level
    err = cfg.gravity - np.linalg.norm(calibrated[still], axis=1)
    assert abs(err.mean()) < 1e-3 and 0.5 * 0.01 < err.std() < 2 * 0.01
    assert len(s.static) == 12 and s.truth["max_rate_deg_s"] > 30


def test_simulate_cli_writes_tlog_table_and_truth(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--set", "poses=14", "--set", "init_duration=10", "-q"]) == 0
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert truth["config"]["poses"] == 14 and len(truth["static_intervals"]) == 14
    table = read_input(out / "session.txt")
    tlog = read_input(out / "session.tlog")
    a_table, a_tlog = table.get("accel"), tlog.get("accel")
    assert a_table.count == a_tlog.count
    np.testing.assert_allclose(a_tlog.values, a_table.values, rtol=1e-6, atol=1e-5)  # float32 in HIGHRES_IMU
    np.testing.assert_allclose(a_tlog.t - a_tlog.t[0], a_table.t - a_table.t[0], atol=1e-6)
    assert a_tlog.units == "m/s^2" and tlog.get("gyro").units == "rad/s"

    res = tmp_path / "res"
    assert main(["run", "imu_intrinsics", "--input", str(out / "session.tlog"), "--out", str(res),
                 "--set", "static.init_duration=10", "-q"]) == 0
    cal = yaml.safe_load((res / "calibration.yaml").read_text())
    z = (np.array(cal["accelerometer"]["K"]) - truth["accelerometer"]["K"]) / np.array(cal["accelerometer"]["sigma"]["K"])
    assert np.all(np.abs(z) < 3.5), z
    assert cal["inputs"][0]["format"] == "tlog"
    assert "K_x" in capsys.readouterr().out


def test_crop_keeps_the_asked_span():
    from pathlib import Path

    from calibgraph.dataset import Dataset, Stream

    t = np.arange(0, 100, 0.5) + 1000.0
    ds = Dataset([Stream("accel", 0, t, np.zeros((len(t), 3)), "m/s^2", "x", Path("x")),
                  Stream("gyro", 0, t[t > 1050], np.zeros(((t > 1050).sum(), 3)), "rad/s", "x", Path("x"))])
    ds.crop(10.0, 40.0)  # seconds after the earliest sample of any stream
    a = ds.get("accel")
    assert a.t[0] == 1010.0 and a.t[-1] == 1040.0 and a.count == 61
    assert ds.sensors() == ["accel"]  # the gyro started after the span: its stream is gone
    assert any("input.start" in n for n in ds.notes)


@pytest.mark.parametrize("config, sets", [
    ("simulate_imu", []), ("simulate_mag", []),
    ("simulate_imu", ["gyroscope.rate_hz=200", "gyroscope.phase_s=0.0013", "init_duration=15", "poses=20"]),
    ("simulate_mag", ["motion=poses", "poses=20", "init_duration=12", "realism.accel_rate_hz=104"]),
], ids=["imu", "mag", "imu_own_clocks", "mag_poses_accel_own_clock"])
def test_simulate_prints_the_command_to_run_next_and_it_runs(run_calibgraph, tmp_path, config, sets):
    """`calibgraph simulate` ends with the `calibgraph run` line for what it wrote (sensors on their
    own clocks: a table each; a still start of its own length: static.init_duration); that line works."""
    import shlex

    sets = [x for kv in sets for x in ("--set", kv)]
    done = run_calibgraph(["simulate", config, "--out", str(tmp_path / "sim"), "--set", "seed=3", *sets], tmp_path)
    assert done.returncode == 0, done.stderr
    last = done.stdout.strip().splitlines()[-1]
    assert last.startswith("next: calibgraph run ")
    args = shlex.split(last.removeprefix("next: calibgraph "))
    ran = run_calibgraph(args + ["--set", "report.plots=false"], tmp_path)
    assert ran.returncode == 0, ran.stderr
    assert (tmp_path / "sim-out" / "calibration.yaml").is_file()
    if "motion=poses" in sets:  # the accelerometer is given, so the magnetometer is aligned
        assert "alignment.static.init_duration=12" in last
        assert "R_body_mag" in (tmp_path / "sim-out" / "calibration.yaml").read_text()
