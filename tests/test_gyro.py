"""Gyroscope calibration: exact derivatives, the integrator, accuracy against truth, bad input."""

import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph import _core
from calibgraph.dataset import Stream
from calibgraph.errors import InputError, ObservabilityError
from calibgraph.factors.gyro_gravity import GyroGravityFactor
from calibgraph.factors.zero_rate import ZeroRateFactor
from calibgraph.pipelines.imu_intrinsics import ImuIntrinsicsConfig
from calibgraph.pipelines.stages import accel_calibration as acc
from calibgraph.pipelines.stages import gyro_calibration as gyr
from calibgraph.pipelines.stages import imu_joint
from calibgraph.rotation import exp_so3
from calibgraph.simulation.imu import SimulateConfig, simulate_session
from calibgraph.triad import STRUCTURES, TriadModel
from helpers import XSENS_ACC, XSENS_FACTORY, XSENS_GRAVITY, XSENS_GYRO, numerical_jacobian

RNG = np.random.default_rng(11)


def _unit(n):
    u = RNG.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _random_rates(structure: str, n: int = 400):
    """A model, n samples of irregular time and random raw rates, and a calibration near identity."""
    model = TriadModel(structure)
    t = np.cumsum(RNG.uniform(0.009, 0.011, n))
    raw = RNG.normal(scale=1.5, size=(n, 3))
    theta = model.pack(RNG.normal(scale=0.02, size=model.m), 1 + RNG.normal(scale=0.03, size=3),
                       RNG.normal(scale=0.05, size=3))
    return model, n, t, raw, theta


@pytest.mark.parametrize("structure", STRUCTURES)
def test_pair_residual_jacobian_is_exact(structure):
    model, n, t, raw, theta = _random_rates(structure)
    begin, end = np.array([0, 60, 150], np.int64), np.array([50, 140, 399], np.int64)
    u0, u1 = _unit(3), _unit(3)
    r, jac, rot = _core.gyro_pair_residuals(t, raw, begin, end, u0, u1, theta, model.basis, True)
    f = lambda th: _core.gyro_pair_residuals(t, raw, begin, end, u0, u1, th, model.basis, False)[0].ravel()
    np.testing.assert_allclose(jac.reshape(9, -1), numerical_jacobian(f, theta, 1e-6), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(r, np.einsum("pji,pj->pi", rot, u0) - u1, atol=1e-14)
    # against an independent rotation: a constant raw rate turns the body by Exp(w dt) over each
    # interval, w = T K (raw - b) (written here from the model's parts, not from the kernel)
    raw_c = np.tile([0.4, -0.2, 0.9], (n, 1))
    r_c = _core.gyro_pair_residuals(t, raw_c, begin, end, u0, u1, theta, model.basis, False)[0]
    w = model.T(theta) @ np.diag(model.K(theta)) @ (raw_c[0] - model.b(theta))
    for p in range(3):
        R = exp_so3(w * (t[end[p]] - t[begin[p]]))
        np.testing.assert_allclose(r_c[p], R.T @ u0[p] - u1[p], atol=1e-10)


@pytest.mark.parametrize("structure", STRUCTURES)
def test_pair_map_over_the_poses_spans_jacobian_is_exact(structure):
    """With the poses' spans (first .. begin, end .. last) the residual M u0 - u1 and its Jacobian
    agree with central differences, rot is M^T, and spans of one sample give the plain pair."""
    model, n, t, raw, theta = _random_rates(structure)
    first, begin = np.array([0, 70, 200], np.int64), np.array([50, 140, 260], np.int64)
    end, last = np.array([60, 160, 300], np.int64), np.array([65, 190, 399], np.int64)
    u0, u1 = _unit(3), _unit(3)
    r, jac, rot = _core.gyro_pair_residuals(t, raw, begin, end, u0, u1, theta, model.basis, True, first, last)
    f = lambda th: _core.gyro_pair_residuals(t, raw, begin, end, u0, u1, th, model.basis, False, first, last)[0].ravel()
    np.testing.assert_allclose(jac.reshape(9, -1), numerical_jacobian(f, theta, 1e-6), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(r, np.einsum("pji,pj->pi", rot, u0) - u1, atol=1e-14)
    plain = _core.gyro_pair_residuals(t, raw, begin, end, u0, u1, theta, model.basis, False)[0]
    same = _core.gyro_pair_residuals(t, raw, begin, end, u0, u1, theta, model.basis, False, begin, end)[0]
    np.testing.assert_array_equal(plain, same)
    assert not np.allclose(r, plain)


def test_pair_map_carries_a_pose_s_tremor():
    """Poses held with a 0.1 deg tremor, read by an ideal gyroscope: with the true calibration, the
    map between the poses' mean directions (from the true specific force) leaves 1.3e-6 rad RMS,
    where taking each pose's orientation at the gap's ends as its mean leaves 3.4e-3 rad."""
    ideal = {"misalignment": [0.0] * 6, "K": [1, 1, 1], "b": [0, 0, 0], "noise_sigma": 0.0, "quantum": 0.0,
             "bias_walk": 0.0}
    sim, s = _session(3, poses=12, realism={"tremor_deg": 0.1}, gyroscope=ideal)
    t, model = s.t, TriadModel("general")
    still = [(np.searchsorted(t, a + 0.1), np.searchsorted(t, b - 0.1)) for a, b in s.static]
    u = np.array([s.force[a:b].mean(axis=0) for a, b in still])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    begin = np.array([b - 1 for _, b in still[:-1]], np.int64)
    end = np.array([a for a, _ in still[1:]], np.int64)
    first = np.array([a for a, _ in still[:-1]], np.int64)
    last = np.array([b - 1 for _, b in still[1:]], np.int64)
    args = (t, np.ascontiguousarray(s.gyro), begin, end, np.ascontiguousarray(u[:-1]), np.ascontiguousarray(u[1:]),
            model.identity(), model.basis, False)
    plain = np.linalg.norm(_core.gyro_pair_residuals(*args)[0], axis=1)
    carried = np.linalg.norm(_core.gyro_pair_residuals(*args, first, last)[0], axis=1)
    assert np.sqrt(np.mean(plain**2)) > 1e-3  # the tremor's angle at the two ends
    assert np.sqrt(np.mean(carried**2)) < 1e-5, (carried, plain)


def test_rk4_integrates_known_rotations():
    model = TriadModel("general")
    # constant rate: R = Exp(w T)
    w, t = np.array([0.3, -0.5, 1.2]), np.arange(101) * 0.01
    q = _core.integrate_attitude(t, np.tile(w, (101, 1)), model.identity(), model.basis)
    from calibgraph.rotation import quat_to_matrix

    np.testing.assert_allclose(quat_to_matrix(q[-1]), exp_so3(w * 1.0), atol=1e-12)
    # rate linear in time about a fixed axis: angle = integral, exact up to RK4's tiny error
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    t = np.arange(201) * 0.005
    rate = (2.0 * t)[:, None] * axis  # angle(t) = t^2
    q = _core.integrate_attitude(t, rate, model.identity(), model.basis)
    np.testing.assert_allclose(quat_to_matrix(q[-1]), exp_so3(axis * t[-1] ** 2), atol=1e-12)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)


def _rk4_linear_rate(t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """RK4 with the rate linear between samples (the midpoint the mean of the ends), in Python:
    what the integrator did before its midpoint came from the cubic through four samples."""
    from calibgraph.rotation import quat_to_matrix

    def kin(q, v):  # q' = 1/2 q (x) (0, v)
        a, b = q, np.concatenate([[0.0], v])
        return 0.5 * np.array([a[0] * b[0] - a[1:] @ b[1:], *(a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:]))])

    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(len(t) - 1):
        h, w0, w1 = t[k + 1] - t[k], w[k], w[k + 1]
        wm = 0.5 * (w0 + w1)
        k1 = kin(q, w0)
        k2 = kin(q + 0.5 * h * k1, wm)
        k3 = kin(q + 0.5 * h * k2, wm)
        k4 = kin(q + h * k3, w1)
        q = q + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        q /= np.linalg.norm(q)
    return quat_to_matrix(q)


def test_integration_of_a_fast_turn_about_a_swinging_axis_at_100_hz():
    """A 0.5 s turn of 300+ deg/s whose axis swings (the simulator's motion, its rate taken from
    the exact orientation): the cubic midpoint integrates it 250x closer to the truth (4e-6 rad
    against 1e-3 rad) than the linear rate, which biased the 100 Hz session below's K by 5.6 sigma."""
    from calibgraph.rotation import log_so3, quat_to_matrix
    from calibgraph.simulation.motion import draw_motion

    motion = draw_motion(np.random.default_rng(3), 1.0, 2, (1.0, 1.0), (0.5, 0.5), wobble=0.3)
    t = np.arange(1.0 - 0.03, 1.5 + 0.035, 0.01)  # the turn, and three samples either side
    w = motion.body_rate(t)
    assert np.degrees(np.linalg.norm(w, axis=1)).max() > 300.0
    true = motion.orientation(t[:1])[0].T @ motion.orientation(t[-1:])[0]
    model = TriadModel("general")
    cubic = quat_to_matrix(_core.integrate_attitude(t, w, model.identity(), model.basis)[-1])
    linear = _rk4_linear_rate(t, w)
    err_cubic, err_linear = np.linalg.norm(log_so3(true.T @ cubic)), np.linalg.norm(log_so3(true.T @ linear))
    assert err_linear > 1e-4 and err_cubic < err_linear / 100.0, (err_cubic, err_linear)


def test_joint_factor_jacobian_over_the_accelerometer():
    gm, am = TriadModel("general"), TriadModel("upper")
    n = 300
    t = np.arange(n) * 0.01
    rate = RNG.normal(size=(n, 3))
    means = _unit(4) * 9.8 + RNG.normal(scale=0.1, size=(4, 3))
    fac = GyroGravityFactor(1, t, rate, np.array([0, 100, 200]), np.array([80, 180, 290]), np.array([0.01, 0.02, 0.01]),
                            np.array([0, 1, 2]), gyro_model=gm, accel_key=2, accel_means=means, accel_model=am)
    xg = gm.identity() + RNG.normal(scale=0.01, size=gm.size)
    xa = am.identity() + RNG.normal(scale=0.01, size=am.size)
    e, jg, ja = fac.evaluate(xg, xa)
    np.testing.assert_allclose(jg, numerical_jacobian(lambda x: fac.evaluate(x, xa, False)[0], xg), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ja, numerical_jacobian(lambda x: fac.evaluate(xg, x, False)[0], xa), rtol=1e-5, atol=1e-6)


def test_zero_rate_factor_jacobian():
    model = TriadModel("general")
    fac = ZeroRateFactor(3, RNG.normal(size=(5, 3)), RNG.uniform(0.1, 1, 5), model=model)
    x = model.identity() + RNG.normal(scale=0.05, size=model.size)
    e, jac = fac.evaluate(x)
    np.testing.assert_allclose(jac, numerical_jacobian(lambda v: fac.evaluate(v, False)[0], x), rtol=1e-6, atol=1e-8)


def _session(seed, **sim_kw):
    sim = SimulateConfig(seed=seed, poses=sim_kw.pop("poses", 30), init_duration=20, **sim_kw)
    s = simulate_session(sim)
    return sim, s


def _calibrate(sim, s, joint=True):
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=sim.gravity, static={"init_duration": 20})
    sa = Stream("accel", 0, s.t, s.accel, "as recorded", "sim", Path("sim-accel"))
    sg = Stream("gyro", 0, s.t, s.gyro, "as recorded", "sim", Path("sim-gyro"))
    ra = acc.calibrate(sa, gravity=sim.gravity, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)
    rg = gyr.calibrate(sg, sa, ra, static=cfg.static, cfg=cfg.gyroscope, solver=cfg.solver)
    if not joint:
        return ra, rg
    j = imu_joint.refine(sa, ra, rg, solver=cfg.solver)
    return j.accel, j.gyro


def _truth(sim, s):
    """The true calibrations; the biases walk, and the truth is their mean over the still poses."""
    g = sim.gyroscope
    a = sim.accelerometer
    return (acc.MODEL.pack(a.misalignment, a.K, s.truth["accelerometer"]["b"]),
            gyr.MODEL.pack(g.misalignment, g.K, s.truth["gyroscope"]["b"]))


def test_all_gyro_parameters_within_three_sigma():
    sim, s = _session(21)
    ra, rg = _calibrate(sim, s)
    ta, tg = _truth(sim, s)
    zg, za = (rg.theta - tg) / rg.sigma, (ra.theta - ta) / ra.sigma
    assert np.all(np.abs(zg) < 3.0), dict(zip(gyr.MODEL.names, zg.round(2)))
    assert np.all(np.abs(za) < 3.0), dict(zip(acc.MODEL.names, za.round(2)))
    assert rg.residual_rms_deg < 0.2 * np.sqrt(np.mean(rg.angles_before_deg**2))
    assert len(rg.pairs.begin) == 29


@pytest.mark.parametrize("joint", [True, False], ids=["joint", "sequential"])
def test_chi_square_spread_over_50_seeds(joint):
    """The sequential result's covariance carries the accelerometer's uncertainty through the gravity
    directions (before it did not: a total of 739 for 600, mean d^2 14.8 for 12; now 582)."""
    d2 = []
    for seed in range(50):
        sim, s = _session(500 + seed, poses=24)
        ra, rg = _calibrate(sim, s, joint=joint)
        _, tg = _truth(sim, s)
        e = rg.theta - tg
        d2.append(e @ np.linalg.solve(rg.cov, e))
    total, dof = float(np.sum(d2)), 50 * gyr.MODEL.size
    assert abs(total - dof) < 3.5 * np.sqrt(2 * dof), total


@pytest.mark.parametrize("rate_hz, wobble", [(100.0, 0.0), (1000.0, 0.0), (100.0, 0.3), (1000.0, 0.3)])
def test_fast_motion_at_100_hz_and_1_khz(rate_hz, wobble):
    """Turns of 0.5-0.7 s (over 300 deg/s), about a fixed axis or one that swings (wobble): within
    3 sigma at 100 Hz too, since each step's middle rate comes from the cubic through four
    samples (with the rate linear between samples the 100 Hz swinging case was 5.6 sigma off)."""
    sim, s = _session(7, rate_hz=rate_hz, poses=18, motion_duration=(0.5, 0.7), static_duration=(2.0, 2.5),
                      realism={"turn_wobble": wobble})
    assert s.truth["max_rate_deg_s"] >= 300.0
    ra, rg = _calibrate(sim, s)
    _, tg = _truth(sim, s)
    z = (rg.theta - tg) / rg.sigma
    assert np.all(np.abs(z) < 3.0), dict(zip(gyr.MODEL.names, z.round(2)))


def test_xsens_gyro_scales_and_direction_error():
    from calibgraph.readers import TableOptions, read_input

    sa = read_input(XSENS_ACC, TableOptions(sensor="accel")).get("accel")
    sg = read_input(XSENS_GYRO, TableOptions(sensor="gyro")).get("gyro")
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=XSENS_GRAVITY, static={"init_duration": 50})
    ra = acc.calibrate(sa, gravity=XSENS_GRAVITY, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)
    rg = gyr.calibrate(sg, sa, ra, static=cfg.static, cfg=cfg.gyroscope, solver=cfg.solver)
    j = imu_joint.refine(sa, ra, rg, solver=cfg.solver)
    factory = np.array(yaml.safe_load(XSENS_FACTORY.read_text())["gyroscope"]["counts_per_unit"], float)
    for result in (rg, j.gyro):
        assert np.all(np.abs((1.0 / result.K) / factory - 1.0) < 0.005), 1.0 / result.K
        assert result.residual_rms_deg < 0.6
    assert rg.prescale.units == "counts"


# --- bad input -------------------------------------------------------------------------------


def _streams(s, gyro=None, t_gyro=None):
    sa = Stream("accel", 0, s.t, s.accel, "as recorded", "sim", Path("accel.txt"))
    sg = Stream("gyro", 0, s.t if t_gyro is None else t_gyro, s.gyro if gyro is None else gyro, "as recorded", "sim",
                Path("gyro.txt"))
    return sa, sg


def _accel_only(sim, sa):
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=sim.gravity, static={"init_duration": 20})
    return cfg, acc.calibrate(sa, gravity=sim.gravity, static=cfg.static, accel=cfg.accelerometer, solver=cfg.solver)


def test_gyro_without_motion_is_refused():
    sim, s = _session(3, poses=16)
    still = s.gyro[:1] + np.random.default_rng(0).normal(scale=0.002, size=s.gyro.shape)
    sa, sg = _streams(s, gyro=still)
    cfg, ra = _accel_only(sim, sa)
    with pytest.raises(ObservabilityError, match="gyro.txt: the gyroscope shows no motion between the static poses"):
        gyr.calibrate(sg, sa, ra, static=cfg.static, cfg=cfg.gyroscope, solver=cfg.solver)


def test_gyro_on_another_clock_is_refused():
    sim, s = _session(3, poses=16)
    sa, sg = _streams(s, t_gyro=s.t + 1e6)
    cfg, ra = _accel_only(sim, sa)
    with pytest.raises(InputError, match=r"gyro.txt: field 't': the gyroscope's time .* does not overlap"):
        gyr.calibrate(sg, sa, ra, static=cfg.static, cfg=cfg.gyroscope, solver=cfg.solver)


def test_saturated_turn_is_dropped_with_a_warning(caplog):
    sim, s = _session(4, poses=16)
    gyro = s.gyro.copy()
    # clip the x axis at a range that only the fastest turn exceeds, as a sensor's range would
    peaks = [np.max(gyro[(s.t > s.static[k][1]) & (s.t < s.static[k + 1][0]), 0]) for k in range(len(s.static) - 1)]
    top, second = np.sort(peaks)[-1], np.sort(peaks)[-2]
    gyro[:, 0] = np.minimum(gyro[:, 0], (top + second) / 2.0)
    sa, sg = _streams(s, gyro=gyro)
    cfg, ra = _accel_only(sim, sa)
    with caplog.at_level(logging.WARNING):
        rg = gyr.calibrate(sg, sa, ra, static=cfg.static, cfg=cfg.gyroscope, solver=cfg.solver)
    assert len(rg.pairs.dropped) == 1 and "saturated" in rg.pairs.dropped[0], rg.pairs.dropped
    assert any("dropped pair" in r.message and "saturated" in r.message for r in caplog.records)
    assert len(rg.pairs.begin) + len(rg.pairs.dropped) == len(ra.intervals) - 1


def test_short_pose_is_named_in_a_warning(caplog):
    sim, s = _session(5, poses=16)
    accel = s.accel.copy()
    a, b = s.static[6]
    # shake the middle of a pose so that only a short still piece is left of it
    mid = (s.t > a + 1.5) & (s.t < b)
    accel[mid] += np.random.default_rng(1).normal(scale=0.5, size=(mid.sum(), 3))
    sa = Stream("accel", 0, s.t, accel, "as recorded", "sim", Path("accel.txt"))
    with caplog.at_level(logging.WARNING):
        _accel_only(sim, sa)
    assert any("shorter than static.min_duration" in r.message for r in caplog.records)


def test_threaded_pair_integration_matches_one_pair_at_a_time():
    """Many pairs over many steps are split over threads; each pair alone runs serially: the
    residuals, Jacobians and rotations agree bit for bit (the split's offsets are right)."""
    model = TriadModel("general")
    rng = np.random.default_rng(5)
    n, pairs = 60_000, 40
    t = np.cumsum(rng.uniform(0.0009, 0.0011, n))
    raw = rng.normal(scale=1.0, size=(n, 3))
    theta = model.pack(rng.normal(scale=0.01, size=model.m), 1 + rng.normal(scale=0.02, size=3),
                       rng.normal(scale=0.02, size=3))
    edges = np.linspace(0, n - 1, pairs + 1).astype(np.int64)
    begin, end = edges[:-1] + 5, edges[1:] - 5
    u0, u1 = _unit(pairs), _unit(pairs)
    r, jac, rot = _core.gyro_pair_residuals(t, raw, begin, end, u0, u1, theta, model.basis, True)
    assert int(np.sum(end - begin)) >= 2 * 4000  # enough work for the threaded path
    for p in range(pairs):
        r1, j1, q1 = _core.gyro_pair_residuals(t, raw, begin[p:p + 1], end[p:p + 1], u0[p:p + 1], u1[p:p + 1], theta,
                                               model.basis, True)
        np.testing.assert_array_equal(r[p], r1[0])
        np.testing.assert_array_equal(jac[p], j1[0])
        np.testing.assert_array_equal(rot[p], q1[0])
