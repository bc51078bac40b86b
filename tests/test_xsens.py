"""The real Xsens MTi recording (imu_tk): accuracy against the factory calibration, end to end."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.pipelines.imu_intrinsics import ImuIntrinsicsConfig
from calibgraph.pipelines.stages.accel_calibration import calibrate
from calibgraph.readers import TableOptions, read_input
from helpers import XSENS_ACC, XSENS_FACTORY, XSENS_GRAVITY, ROOT

FACTORY = yaml.safe_load(XSENS_FACTORY.read_text())


@pytest.fixture(scope="module")
def xsens_result():
    stream = read_input(XSENS_ACC, TableOptions(sensor="accel")).get("accel")
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=XSENS_GRAVITY, static={"init_duration": 50})
    return stream, calibrate(stream, gravity=XSENS_GRAVITY, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)


def test_scales_agree_with_factory_within_half_percent(xsens_result):
    _, result = xsens_result
    counts_per_unit = 1.0 / result.K
    factory = np.array(FACTORY["accelerometer"]["counts_per_unit"], float)
    assert np.all(np.abs(counts_per_unit / factory - 1.0) < 0.005), counts_per_unit
    # the biases near the factory offsets (datasheet values, a few counts apart)
    assert np.all(np.abs(result.b - FACTORY["accelerometer"]["b"]) < 10.0), result.b


def test_gravity_norm_consistent(xsens_result):
    stream, result = xsens_result
    assert result.residual_rms < 0.01
    assert 30 <= len(result.intervals) <= 50
    # per pose (interval means) the calibrated norm agrees with g to well under 0.01 m/s^2
    means = result.intervals.means(result.apply(stream.values))
    per_pose = XSENS_GRAVITY - np.linalg.norm(means, axis=1)
    assert np.sqrt(np.mean(per_pose**2)) < 0.003
    # and the uncalibrated starting point was far worse
    raw_means = result.intervals.means(result.prescale.apply(stream.values))
    assert np.sqrt(np.mean((XSENS_GRAVITY - np.linalg.norm(raw_means, axis=1)) ** 2)) > 0.02


def test_cli_run_writes_the_documented_results(tmp_path):
    out = tmp_path / "out"
    cmd = [str(Path(sys.executable).parent / "calibgraph"), "run", str(ROOT / "configs" / "imu_intrinsics.yaml"),
           "--input", f"accel={XSENS_ACC}", "--out", str(out), "--set", f"gravity={XSENS_GRAVITY}",
           "--set", "static.init_duration=50", "--reference", str(XSENS_FACTORY)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "1/K_x" in proc.stdout and "reference" in proc.stdout
    cal = yaml.safe_load((out / "calibration.yaml").read_text())
    acc = cal["accelerometer"]
    assert np.array(acc["T"]).shape == (3, 3) and len(acc["K"]) == 3 and len(acc["b"]) == 3
    assert np.array(acc["sigma"]["T"]).shape == (3, 3) and len(acc["sigma"]["K"]) == 3 and len(acc["sigma"]["b"]) == 3
    T = np.array(acc["T"])
    assert np.allclose(np.diag(T), 1.0) and np.allclose(np.tril(T, -1), 0.0)
    assert np.all(np.array(acc["sigma"]["K"]) > 0) and np.array(acc["sigma"]["T"])[1, 0] == 0
    assert isinstance(acc["residual_rms"], float) and acc["residual_rms"] < 0.01
    assert isinstance(cal["static_intervals"], int) and cal["static_intervals"] >= 30
    assert "T K (raw - b)" in cal["model"]
    assert acc["units"]["raw"] == "counts" and acc["units"]["calibrated"] == "m/s^2"
    import hashlib

    assert cal["inputs"][0]["sha256"] == hashlib.sha256(XSENS_ACC.read_bytes()).hexdigest()
    assert cal["config"]["gravity"] == XSENS_GRAVITY and cal["config"]["static"]["init_duration"] == 50
    assert cal["calibgraph"]
    html = (out / "report.html").read_text()
    for svg in ("gravity_norm_error.svg", "static_intervals.svg", "detection_sweep.svg"):
        assert (out / svg).stat().st_size > 4_000 and (out / svg).read_text() in html  # written and inline
    assert not list(tmp_path.glob(".out.partial-*"))


def test_vector_prior_speaks_physical_units_on_raw_counts():
    """A datasheet prior on K_x (m/s^2 per count) holds it there, though the solver's variable
    is the calibration of the prescaled reading."""
    stream = read_input(XSENS_ACC, TableOptions(sensor="accel")).get("accel")
    prior = {"name": "vector_prior", "params": {"components": ["K_x", "b_y"], "mean": [1 / 415.0, 33276.0],
                                                "sigma": [1e-10, 1e-6]}}
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=XSENS_GRAVITY, static={"init_duration": 50},
                              accelerometer={"factors": [prior]})
    result = calibrate(stream, gravity=XSENS_GRAVITY, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)
    assert result.K[0] == pytest.approx(1 / 415.0, rel=1e-6)
    assert result.b[1] == pytest.approx(33276.0, abs=1e-3)
    assert abs(1.0 / result.K[1] - 413) < 3  # the others still come from the data
