"""Issue 13: the a-posteriori variance factor under coloured noise (the accelerometer's interval
test, the magnetometer's block test) and its false-alarm rate under white noise.

Coloured noise is AR(1) in calibrated units, ``n_k = rho n_(k-1) + sqrt(1 - rho^2) sigma e_k``
(``e_k`` white, unit), mapped into the raw readings by the true calibration:
``raw = b + (T K)^-1 (true + n)``. Its per-sample variance is ``sigma^2``, so the per-sample
noise model holds sample by sample while the mean of ``n`` samples has the variance
``sigma^2 / n * ((1 + rho) / (1 - rho) - 2 rho (1 - rho^n) / (n (1 - rho)^2))``, not ``sigma^2 / n``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calibgraph.dataset import Stream
from calibgraph.pipelines.imu_intrinsics import ImuIntrinsicsConfig
from calibgraph.pipelines.magnetometer import MagnetometerPipelineConfig
from calibgraph.pipelines.stages import accel_calibration, mag_calibration
from calibgraph.simulation.imu import SimulateConfig, TriadTruth, simulate_session, true_triad
from calibgraph.simulation.mag import MagSimulateConfig, MagTruth, simulate_mag_session, true_calibration
from calibgraph.statistics import chi2_quantile

SEEDS = 20


def ar1(rng: np.random.Generator, n: int, rho: float, sigma: float) -> np.ndarray:
    """(n, 3) AR(1) noise of stationary standard deviation ``sigma`` per axis."""
    e = rng.normal(scale=sigma * np.sqrt(1.0 - rho**2), size=(n, 3))
    x = np.empty_like(e)
    x[0] = rng.normal(scale=sigma, size=3)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + e[k]
    return x


def mean_inflation(rho: float, n: int) -> float:
    """Variance of the mean of ``n`` AR(1) samples over that of ``n`` white ones."""
    return (1 + rho) / (1 - rho) - 2 * rho * (1 - rho**n) / (n * (1 - rho) ** 2)


def _accel(seed: int, rho: float, noise_sigma="auto", poses: int = 50):
    """An accelerometer calibration on a session whose noise is AR(1) (``rho > 0``) or white."""
    truth = {"misalignment": [0.004, -0.007, 0.011], "K": [1.021, 0.984, 1.012], "b": [0.21, -0.14, 0.33],
             "noise_sigma": 0.0 if rho > 0 else 0.01}
    truth.update({k: 0.0 for k in ("bias_walk", "quantum") if k in TriadTruth.model_fields})  # the noise alone
    sim = SimulateConfig(seed=seed, poses=poses, init_duration=20, accelerometer=truth)
    session = simulate_session(sim)
    a = sim.accelerometer
    true = true_triad("upper", a.misalignment, a.K, a.b, "accelerometer")
    raw = session.accel
    if rho > 0:  # b + (T K)^-1 (f + n) = raw + (T K)^-1 n
        raw = raw + true.raw(ar1(np.random.default_rng(seed), len(raw), rho, 0.01)) - true.b
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=sim.gravity, static={"init_duration": 20},
                              accelerometer={"noise_sigma": noise_sigma})
    stream = Stream("accel", 0, session.t, raw, "as recorded", "simulated", Path(f"sim-{seed}"))
    result = accel_calibration.calibrate(stream, gravity=sim.gravity, static=cfg.static, accel=cfg.accelerometer,
                                         solver=cfg.solver)
    return result, true.theta, cfg


def _d2(theta: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> float:
    e = theta - truth
    return float(e @ np.linalg.solve(cov, e))


def test_accel_factor_under_coloured_noise_makes_the_sigmas_cover_the_truth():
    """AR(1) noise of rho 0.7 on 20 sessions of 50 poses: every session's factor is > 1 and near
    what the interval means' scatter should be (5.5 for 100 samples a pose); with it the
    covariance covers the truth, without it the errors are several times what it claims.

    The factor is estimated from the ``poses - 9`` interval means, so the normalised error is
    Hotelling's ``9 F(9, d)``-like rather than chi-square(9): its mean is ``d / (d - 2)`` times
    larger, which the upper bound allows for."""
    rho = 0.7
    d2, d2_raw, factors, dof_f = [], [], [], []
    for seed in range(SEEDS):
        r, truth, cfg = _accel(500 + seed, rho)
        factors.append(r.variance_factor)
        d2.append(_d2(r.theta, r.cov, truth))
        d2_raw.append(_d2(r.theta, r.cov / r.variance_factor, truth))  # the covariance the noise model claims
        dof_f.append(len(r.intervals) - 9)
    factors = np.array(factors)
    assert np.all(factors > 1.0), factors
    expect = mean_inflation(rho, cfg.static.samples_per_interval)
    assert abs(np.mean(factors) / expect - 1.0) < 0.25, (np.mean(factors), expect)
    k, d = 9 * SEEDS, float(np.min(dof_f))
    assert chi2_quantile(0.001, k) < np.sum(d2) < chi2_quantile(0.999, k) * d / (d - 2.0), np.sum(d2)
    assert np.sum(d2_raw) > 2.0 * chi2_quantile(0.999, k), np.sum(d2_raw)


def test_accel_factor_under_white_noise_holds_its_false_alarm_rate_and_covers():
    """White noise of the sigma given, 60 sessions of 30 poses: the interval means' factor passes
    its 99 % chi-square limit in about 1 % of them (at most 4 here: 4 or more has a chance of
    0.3 % at 1 %), and the covariance, scaled or not, covers the truth."""
    d2, beyond = [], 0
    for seed in range(60):
        r, truth, _ = _accel(1500 + seed, 0.0, 0.01, poses=30)
        d = len(r.intervals) - 9
        beyond += r.variance_factor > chi2_quantile(0.99, d) / d
        d2.append(_d2(r.theta, r.cov, truth))
    assert beyond <= 3, beyond
    k = 9 * len(d2)
    assert chi2_quantile(0.001, k) < np.sum(d2) < chi2_quantile(0.999, k), np.sum(d2)


def _mag(seed: int, rho: float):
    sim = MagSimulateConfig(seed=seed, magnetometer=MagTruth(noise_sigma=0.0))
    session = simulate_mag_session(sim)
    true = true_calibration(sim)
    raw = session.mag + true.raw(ar1(np.random.default_rng(seed), len(session.mag), rho, 0.004)) - true.b
    cfg = MagnetometerPipelineConfig(pipeline="magnetometer")
    stream = Stream("mag", 0, session.t, raw, "as recorded", "simulated", Path(f"sim-{seed}"))
    result = mag_calibration.calibrate(stream, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage,
                                       solver=cfg.solver)
    return result, true.theta


@pytest.mark.parametrize("rho", [0.5, 0.8])
def test_mag_block_factor_under_coloured_noise_makes_the_sigmas_cover_the_truth(rho):
    """Hand-turned sessions (2 % outliers) with AR(1) noise: the block test's factor is > 1 in
    every session and the covariance covers the truth (sum of 20 chi-square(9): 173 and 198
    measured; 258 and 277 while the block means were weighted by the Cauchy kernel), the
    noise model's alone does not (448 and 1311)."""
    d2, d2_raw, factors = [], [], []
    for seed in range(SEEDS):
        r, truth = _mag(2000 + seed, rho)
        factors.append(r.variance_factor)
        d2.append(_d2(r.theta, r.cov, truth))
        d2_raw.append(_d2(r.theta, r.cov / r.variance_factor, truth))
    assert np.all(np.array(factors) > 1.0), factors
    k = 9 * SEEDS
    assert chi2_quantile(0.001, k) < np.sum(d2) < chi2_quantile(0.999, k), np.sum(d2)
    assert np.sum(d2_raw) > 1.5 * chi2_quantile(0.999, k), np.sum(d2_raw)


def test_mag_block_test_counts_what_the_fit_takes_out_of_the_block_means():
    """``G - tr(B H)``: a Jacobian constant within each block takes ``params`` (the still-pose
    case), one that varies within blocks takes less; white residuals of that dof pass."""
    rng = np.random.default_rng(1)
    blocks, size, params = 100, 20, 4
    const = np.repeat(rng.normal(size=(blocks, params)), size, axis=0)
    varying = rng.normal(size=(blocks * size, params))
    for J, expect in ((const, params), (varying, params / size)):
        H_taken = J @ np.linalg.solve(J.T @ J, J.T)  # the hat matrix, dense
        group = np.arange(len(J)) // size
        B = (group[:, None] == group[None, :]) / size
        assert np.trace(B @ H_taken) == pytest.approx(expect, rel=0.3)
    # residuals of the fit itself: their block means carry G - params dof, so the factor is near 1
    alarms = 0
    for _ in range(200):
        n = rng.normal(size=blocks * size)
        resid = n - const @ np.linalg.lstsq(const, n, rcond=None)[0]
        alarms += mag_calibration.block_variance_test(resid, 1.0, size, const) > 1.0
    assert alarms <= 8, alarms  # nominal 1 % of 200
