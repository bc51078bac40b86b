"""Issue 13, "honest numbers": the sigmas the IMU and magnetometer pipelines report cover what
they leave out (the gravity value used, the accelerometer under the sequential gyroscope) and
their statistical tests hold the false-alarm rate they claim."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.gravity import STANDARD_GRAVITY
from calibgraph.runner import InputSpec, run

SHORT = ["static.init_duration=10", "report.plots=false"]


@pytest.fixture(scope="module")
def equator_session(tmp_path_factory) -> Path:
    """A session where gravity is 0.26 % below the default 9.80665 (about the equator's)."""
    from calibgraph.simulation.imu import simulate_from_config

    out = tmp_path_factory.mktemp("equator") / "session"
    g = STANDARD_GRAVITY * (1.0 - 0.0026)
    simulate_from_config(Path(__file__).resolve().parents[1] / "configs" / "simulate_imu.yaml", out, [f"gravity={g}", "init_duration=10", "poses=30", "seed=4",
                                               "outputs=[table]"])
    return out


def test_accel_scale_sigma_covers_the_default_gravity(equator_session: Path, tmp_path, capsys):
    truth = yaml.safe_load((equator_session / "truth.yaml").read_text())
    ctx = run("imu_intrinsics", [InputSpec(equator_session / "session.txt")], tmp_path / "out", SHORT)
    acc = ctx.results["accelerometer"]
    m = acc.model.m
    k_true = np.asarray(truth["accelerometer"]["K"])
    z = (acc.K - k_true) / acc.sigma[m : m + 3]
    # K is 0.26 % high (it scales with the gravity assumed); the default's sigma covers it
    np.testing.assert_allclose(acc.K / k_true, 1.0026, rtol=3e-4)
    assert np.all(np.abs(z) < 3.0), z
    # the three scales' gravity part is one error: fully correlated
    corr = acc.cov[m : m + 3, m : m + 3] / np.outer(acc.sigma[m : m + 3], acc.sigma[m : m + 3])
    assert np.all(corr > 0.99), corr
    doc = yaml.safe_load((tmp_path / "out" / "calibration.yaml").read_text())["accelerometer"]
    assert doc["gravity"]["value"] == STANDARD_GRAVITY and doc["gravity"]["sigma"] == pytest.approx(0.026)
    assert "default" in doc["gravity"]["source"]
    from calibgraph.pipelines.imu_intrinsics import summary

    assert "of K's variance (the default, standard gravity): give gravity: {latitude_deg" in summary(ctx)


def test_accel_scale_with_the_local_gravity(equator_session: Path, tmp_path):
    """Given the true local value the scales meet the truth at their data sigma, and the small
    model error of a local value is inside it (no note in the summary)."""
    truth = yaml.safe_load((equator_session / "truth.yaml").read_text())
    ctx = run("imu_intrinsics", [InputSpec(equator_session / "session.txt")], tmp_path / "out",
              SHORT + [f"gravity={truth['gravity']}"])
    acc = ctx.results["accelerometer"]
    m = acc.model.m
    z = (acc.K - np.asarray(truth["accelerometer"]["K"])) / acc.sigma[m : m + 3]
    assert np.all(np.abs(z) < 3.0), z
    assert acc.gravity_sigma == pytest.approx(4e-4)
    from calibgraph.pipelines.imu_intrinsics import summary

    assert "gravity: {latitude_deg" not in summary(ctx)  # no advice to give what was given
    ctx = run("imu_intrinsics", [InputSpec(equator_session / "session.txt")], tmp_path / "given",
              SHORT + [f"gravity={truth['gravity']}", "gravity_sigma=0"])
    assert ctx.results["accelerometer"].gravity_sigma == 0.0
    assert np.all(ctx.results["accelerometer"].sigma[m : m + 3] < acc.sigma[m : m + 3])


def test_gyro_pair_residual_counts_two_dof():
    """A pair's residual is a difference of unit vectors: three rows, two degrees of freedom. At
    the solution of clean sessions the whitened cost over the dof the stage counts (2 a pair, 3 a
    still pose's mean rate, less the 12 parameters) is 1 (1.01 over these 20 seeds); counting 3 a pair it would be 0.83."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_gyro import _calibrate, _session

    from calibgraph.factors.gyro_gravity import GyroGravityFactor
    from calibgraph.factors.zero_rate import ZeroRateFactor
    from calibgraph.pipelines.stages import gyro_calibration as gyr

    chi2 = dof = 0.0
    for seed in range(20):
        sim, s = _session(900 + seed, poses=24)
        ra, rg = _calibrate(sim, s, joint=False)
        fi, pairs = rg.factor_inputs, rg.pairs
        u = ra.intervals.means(ra.apply(s.accel))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        f = GyroGravityFactor(0, fi["t"], fi["rate"], pairs.begin, pairs.end, fi["pair_sigma"], pairs.index,
                              gyro_model=gyr.MODEL, gyro_free=rg.mask, directions=u)
        z = ZeroRateFactor(1, fi["zero_means"], fi["zero_sigma"], model=gyr.MODEL, free=rg.mask)
        e = np.concatenate([f.evaluate(rg.state, jacobian=False)[0], z.evaluate(rg.state, False)[0]])
        chi2 += float(e @ e)
        dof += 2 * len(pairs.begin) + 3 * len(fi["zero_means"]) - int(rg.mask.sum())
    assert abs(chi2 / dof - 1.0) < 3.5 * np.sqrt(2.0 / dof), chi2 / dof


def test_magnetometer_variance_test_holds_its_false_alarm_rate():
    """The magnetometer's global test of its robust (MAD) scale, on clean simulated sessions with
    the true noise sigma given: at a nominal 1 % (one-sided, 99 %) it rejects about 1 % of them.
    Tested with chi-square quantiles, which hold for a sample variance, it rejected 5.4 % (1000
    sessions; 0.6 % now), since the MAD's scale spreads 1.65x as wide."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_magnetometer import _calibrate

    from calibgraph.pipelines.stages.mag_calibration import robust_variance_factor
    from calibgraph.simulation.mag import MagSimulateConfig, MagTruth

    rng = np.random.default_rng(5)
    for n in (30, 2000):  # the test itself, on Gaussian residuals: ~1 % at the poses' and the samples' sizes
        rate = np.mean([robust_variance_factor(rng.normal(size=n), n) > 1.0 for _ in range(4000)])
        assert 0.005 < rate < 0.017, (n, rate)
    sessions = 150  # 2 alarms (3 of 300); the chi-square quantiles of before would give ~8
    alarms = sum(
        _calibrate(MagSimulateConfig(seed=1000 + seed, magnetometer=MagTruth(outliers=0.0)),
                   magnetometer={"noise_sigma": 0.004})[0].variance_factor > 1.0
        for seed in range(sessions))
    # two tests at 1 % each (the scale, and the block means): at most ~2 %, with room for chance
    assert alarms <= 0.03 * sessions, alarms
