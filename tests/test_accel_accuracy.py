"""Accelerometer calibration on simulated sessions: truth within the reported uncertainty."""

from pathlib import Path

import numpy as np
import pytest

from calibgraph.dataset import Stream
from calibgraph.errors import ObservabilityError
from calibgraph.pipelines.imu_intrinsics import ImuIntrinsicsConfig
from calibgraph.pipelines.stages.accel_calibration import MODEL, calibrate
from calibgraph.simulation.imu import SimulateConfig, simulate_session

COUNTS_TRUTH = {"misalignment": [0.004, -0.007, 0.011], "K": [1 / 415, 1 / 413, 1 / 417],
                "b": [33100.0, 33280.0, 32360.0], "noise_sigma": 0.01}


def _run(seed: int, units: str = "si", residual: str = "sample", **accel):
    sim = SimulateConfig(seed=seed, poses=30, init_duration=20, units=units,
                         **({"accelerometer": COUNTS_TRUTH} if units == "counts" else {}))
    session = simulate_session(sim)
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=sim.gravity, static={"init_duration": 20},
                              accelerometer={"residual": residual, **accel})
    stream = Stream("accel", 0, session.t, session.accel, "as recorded", "simulated", Path(f"sim-{seed}"))
    result = calibrate(stream, gravity=sim.gravity, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)
    # the bias walks: the truth is its mean over the still poses
    truth = MODEL.pack(sim.accelerometer.misalignment, sim.accelerometer.K, session.truth["accelerometer"]["b"])
    return result, truth, session


@pytest.mark.parametrize("units", ["si", "counts"])
def test_truth_within_three_sigma(units):
    result, truth, _ = _run(11, units)
    z = (result.theta - truth) / result.sigma
    assert np.all(np.abs(z) < 3.0), dict(zip(MODEL.names, z.round(2)))
    assert result.prescale.units == ("m/s^2" if units == "si" else "counts")
    # and the estimate is far better than the start: the sigmas are small against the effects
    assert np.all(result.sigma[3:6] / result.theta[3:6] < 1e-3)
    assert result.residual_rms < 0.5 * result.residual_rms_before


@pytest.mark.parametrize("residual", ["sample", "interval_mean"])
def test_chi_square_spread_over_50_seeds(residual):
    """Normalised errors over 50 seeds have the spread the covariance claims."""
    d2, z = [], []
    for seed in range(50):
        result, truth, _ = _run(100 + seed, residual=residual)
        e = result.theta - truth
        d2.append(e @ np.linalg.solve(result.cov, e))
        z.append(e / result.sigma)
    total, dof = float(np.sum(d2)), 50 * MODEL.size
    # sum of 50 chi-square(9) draws: mean 450, sd 30; 3.5 sd either side
    assert abs(total - dof) < 3.5 * np.sqrt(2 * dof), total
    # each parameter's normalised error: mean square near 1 (chi-square(50) / 50 at 99.9%)
    ms = np.mean(np.square(z), axis=0)
    assert np.all((ms > 0.45) & (ms < 1.75)), dict(zip(MODEL.names, ms.round(2)))


def test_fixed_groups_stay_fixed_and_carry_no_uncertainty():
    result, truth, _ = _run(5, free=["K", "b"])
    np.testing.assert_array_equal(result.T, np.eye(3))
    assert np.all(result.sigma[:3] == 0) and np.all(result.sigma[3:] > 0)


def test_robust_kernel_resists_outlier_poses():
    """Two of 30 poses whose norm is 1.5% off (the sensor moved slowly while 'still')."""
    _, _, session = _run(3)
    sim = SimulateConfig(seed=3, poses=30, init_duration=20)
    raw, b = session.accel.copy(), np.array(sim.accelerometer.b)
    for start, end in session.static[5:7]:
        inside = (session.t >= start) & (session.t <= end)
        raw[inside] = b + (raw[inside] - b) * 1.015
    truth = MODEL.pack(sim.accelerometer.misalignment, sim.accelerometer.K, session.truth["accelerometer"]["b"])
    clean, _, _ = _run(3)  # the same session without the bad poses: the precision to expect
    z = {}
    for kernel in ("none", "cauchy"):
        cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", static={"init_duration": 20},
                                  accelerometer={"robust": {"kernel": kernel, "k": 3.0}})
        stream = Stream("accel", 0, session.t, raw, "m/s^2", "sim", Path("sim"))
        r = calibrate(stream, gravity=sim.gravity, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)
        z[kernel] = (r.theta - truth) / clean.sigma
        if kernel == "cauchy":
            assert np.all(np.abs(r.theta - truth) < 3.0 * r.sigma)
    # least squares is pulled far off; the kernel stays near the clean precision
    assert np.abs(z["none"]).max() > 8.0, z["none"]
    assert np.abs(z["cauchy"]).max() < 0.5 * np.abs(z["none"]).max(), (z["cauchy"], z["none"])


def test_planar_rotation_is_refused_as_unobservable():
    rng = np.random.default_rng(4)
    rate, t, x = 100.0, [], []
    angles = np.concatenate([[0.0], rng.uniform(0, 2 * np.pi, 20)])
    for k, a in enumerate(angles):  # rotations about the body x axis only: x never sees gravity
        n = 2000 if k == 0 else 300
        f = np.array([0.0, 9.81 * np.sin(a), -9.81 * np.cos(a)])
        x.append(f + rng.normal(scale=0.01, size=(n, 3)))
        if k + 1 < len(angles):
            x.append(f + rng.normal(scale=1.0, size=(100, 3)))
    x = np.vstack(x)
    t = np.arange(len(x)) / rate
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", static={"init_duration": 15})
    stream = Stream("accel", 0, t, x, "m/s^2", "planar", Path("planar.txt"))
    with pytest.raises(ObservabilityError, match=r"planar.txt: the static poses do not spread along \[\+1.00"):
        calibrate(stream, gravity=9.81, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)
