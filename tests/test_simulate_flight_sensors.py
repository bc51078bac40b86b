"""calibgraph simulate flight's barometer, range finder, 2D laser scanner, magnetometer (with the
motors' current interference) and battery current: the physics checked against textbook values and
geometry written here (not the estimator's factors), the sensor errors against their configured
figures, every writer's file read back by calibgraph's own readers, and the IMU/GPS streams
unchanged by the new sensors."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
import yaml

from calibgraph.errors import ConfigError
from calibgraph.readers import read_input
from calibgraph.simulation.flight import (
    LOG_START_UNIX, TRUTH_CSV_HEADER, FlightSimulateConfig, cast_rays, isa_altitude, isa_pressure, load_config,
    simulate_flight, simulate_flight_from_config, truth_yaml, write_bag, write_tlog,
)


def cfg_of(**sections) -> FlightSimulateConfig:
    return FlightSimulateConfig.model_validate(sections)


QUIET_BARO = {"sigma_m": 0.0, "bias_random_walk": 0.0, "lsb_pa": 0.0, "spike_fraction": 0.0, "temperature_sigma_c": 0.0}
QUIET_RANGE = {"sigma_m": 0.0, "lsb_m": 0.0, "outlier_fraction": 0.0}
QUIET_MAG = {"sigma": 0.0, "bias_random_walk": 0.0, "bias_start": [0.0, 0.0, 0.0], "lsb": 0.0,
             "motor_c": [0.0, 0.0, 0.0]}
QUIET_BATTERY = {"sigma_a": 0.0, "lsb_a": 0.0}
NO_NEW_SENSORS = {name: {"enabled": False} for name in ("baro", "range", "laser", "mag", "battery")}


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def zyx(rpy_deg) -> np.ndarray:
    r, p, y = np.radians(rpy_deg)
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def isa(h):
    """The ISA troposphere, written out here: 101325 (1 - 0.0065 h / 288.15)^5.25588 Pa."""
    return 101325.0 * (1.0 - 0.0065 * np.asarray(h) / 288.15) ** (9.80665 * 0.0289644 / (8.31446 * 0.0065))


@pytest.fixture(scope="module")
def quiet():
    """60 s, every new sensor without noise, bias walk, rounding, spikes or outliers."""
    return simulate_flight(cfg_of(duration_s=60, seed=7, baro=QUIET_BARO, range=QUIET_RANGE,
                                  laser={"sigma_m": 0.0, "beams": 181}, mag=QUIET_MAG))


@pytest.fixture(scope="module")
def noisy():
    """300 s with the default errors (outliers and spikes more often, some NaN magnetometer samples)."""
    return simulate_flight(cfg_of(duration_s=300, seed=2, baro={"spike_fraction": 0.02},
                                  range={"outlier_fraction": 0.05}, mag={"nan_fraction": 0.05}))


# -- the old streams -----------------------------------------------------------------------------------


def _imu_gps_hash(s) -> str:
    digest = hashlib.sha256()
    for a in (s.imu_t, s.accel, s.gyro, s.accel_true, s.gyro_true, s.gps_t, s.gps_ned, s.gps_vel_ned, s.gps_llh,
              s.truth.accel_bias, s.truth.gyro_bias, s.truth.gps_bias, s.truth.p, s.truth.q):
        digest.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return digest.hexdigest()


def test_default_imu_and_gps_streams_are_unchanged_by_the_new_sensors():
    """Regression values computed with the simulator BEFORE the barometer, range finder, laser and
    magnetometer were added (SeedSequence.spawn(4)): they guard the old streams, which the new
    sensors' random streams (children 4-7) must leave bit-identical."""
    assert _imu_gps_hash(simulate_flight(FlightSimulateConfig())) == \
        "852d8d12eda47bb573e5d7845b6b9d6c7365ff7c466b6b3c00fb7eba7dba36e4"
    assert _imu_gps_hash(simulate_flight(cfg_of(duration_s=60, seed=3))) == \
        "7d1bede24422a14d4b31e00c5b57854425489ddf0d5fbff9a55e7c35701ec225"
    off = simulate_flight(cfg_of(duration_s=60, seed=3, **NO_NEW_SENSORS))
    assert _imu_gps_hash(off) == "7d1bede24422a14d4b31e00c5b57854425489ddf0d5fbff9a55e7c35701ec225"
    assert off.baro is off.range is off.laser is off.mag is off.battery is None


def test_new_sensors_off_write_the_old_tlog_and_bin_byte_for_byte(tmp_path):
    """The pre-change writers' tlog and DataFlash log of duration 20 s, seed 4 (hashes computed before
    the change), written again with the new sensors disabled. (The bag's bytes depend on the rosbags
    version, so they are not pinned here.)"""
    paths = simulate_flight_from_config({"duration_s": 20, "seed": 4, "outputs": ["tlog", "bin"], **NO_NEW_SENSORS},
                                        tmp_path / "old")
    digest = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}
    assert digest["session.tlog"] == "3224d18717eb24ae5ebcfe391ab0981fee3905acbc90f210e157af3847115e1a"
    assert digest["session.bin"] == "a8eb2dc71db823650566afbc3739dc38dd8db75d1cd0823e6be6f3d0da95aab4"


# -- barometer -----------------------------------------------------------------------------------------


def test_isa_against_the_textbook():
    assert isa_pressure(np.array([0.0]))[0] == 101325.0
    np.testing.assert_allclose(isa_pressure(np.array([1000.0, 5000.0, 11000.0])), [89874.6, 54019.9, 22632.1],
                               rtol=3e-5)  # US Standard Atmosphere 1976 tables (their R*, M: 1e-5 apart)
    assert isa_pressure(np.array([1000.0]))[0] == pytest.approx(89874.6, abs=0.2)
    h = np.linspace(-400, 11000, 50)
    np.testing.assert_allclose(isa_altitude(isa_pressure(h)), h, atol=1e-8)
    np.testing.assert_allclose(isa_pressure(h), isa(h), rtol=1e-12)


def test_baro_reads_the_isa_of_the_height_at_t_minus_offset(quiet):
    s, b = quiet, quiet.baro
    cfg = s.config.baro
    assert cfg.time_offset_s == 0.02 and cfg.rate_hz == 50.0
    z = s.truth_at(b.t - cfg.time_offset_s).p[:, 2]
    expected = isa(s.origin[2] - z + cfg.bias_start_m)
    np.testing.assert_allclose(b.pressure_pa, expected, rtol=1e-13)
    np.testing.assert_allclose(b.altitude_true, s.origin[2] - z, atol=1e-9)
    # not the height at t, nor at t + dt: the sign of the latency
    climbing = (b.t > s.config.still_s + 1) & (b.t < s.config.still_s + s.config.trajectory.takeoff_s - 1)
    for other in (b.t, b.t + cfg.time_offset_s):
        wrong = isa(s.origin[2] - s.truth_at(other).p[:, 2] + cfg.bias_start_m)
        assert np.abs(wrong - b.pressure_pa)[climbing].max() > 0.2  # Pa; about 11 Pa per metre
    still = b.t < s.config.still_s
    np.testing.assert_allclose(b.pressure_pa[still], isa(s.origin[2] + 1.5), rtol=1e-13)  # 488 m + 1.5 m bias
    assert 95500 < b.pressure_pa[still][0] < 95700
    np.testing.assert_allclose(b.temperature_c, 20.0)


def test_baro_errors_have_the_configured_figures(noisy):
    s, b = noisy, noisy.baro
    cfg = s.config.baro
    np.testing.assert_allclose(np.diff(b.t), 0.02, atol=1e-9)
    np.testing.assert_allclose(b.t * 1e3, np.round(b.t * 1e3), rtol=0, atol=1e-6)  # whole ms
    np.testing.assert_array_equal(b.pressure_pa, np.round(b.pressure_pa))  # lsb 1 Pa
    assert 0.01 < b.spike.mean() < 0.03
    height = isa_altitude(b.pressure_pa)
    residual = height - b.altitude_true - b.bias
    clean = ~b.spike
    # white noise sigma_m on the height, plus the 1 Pa rounding (about 0.09 m / sqrt(12))
    dh_dp = 1.0 / (isa(s.origin[2]) * 9.80665 * 0.0289644 / (8.31446 * (288.15 - 0.0065 * s.origin[2])))
    expected = math.sqrt(cfg.sigma_m ** 2 + (cfg.lsb_pa * dh_dp) ** 2 / 12)
    np.testing.assert_allclose(residual[clean].std(), expected, rtol=0.05)
    jumps = isa_pressure(height[b.spike]) - isa_pressure(b.altitude_true[b.spike] + b.bias[b.spike])
    assert np.all(np.abs(np.abs(jumps) - cfg.spike_pa) < 5.0) and (jumps > 0).any() and (jumps < 0).any()
    assert s.baro_bias_fn(np.array([0.0]))[0, 0] == cfg.bias_start_m
    steps = np.diff(s.baro_bias_fn(np.arange(0, 300, 1.0))[:, 0])
    np.testing.assert_allclose(steps.std(), cfg.bias_random_walk, rtol=0.15)
    np.testing.assert_allclose(s.truth_at(b.t).baro_bias, b.bias, atol=1e-15)


# -- range finder and laser: the scene -----------------------------------------------------------------


def test_level_vehicle_over_flat_ground_reads_height_minus_lever_z():
    for h in (0.5, 3.0, 17.25):
        o = np.array([[1.0, 2.0, -h + 0.08]])  # IMU at height h above z = 0, sensor 0.08 m below it
        d, what = cast_rays(o, np.array([[0.0, 0.0, 1.0]]), 0.0, np.zeros((0, 2, 3)))
        assert d[0] == pytest.approx(h - 0.08, abs=1e-12) and what[0] == 0
    # tilted 30 deg: h / cos 30; pointing up or level: no return
    tilt = np.array([[0.5, 0.0, math.sqrt(3) / 2]])
    slant = cast_rays(np.array([[0.0, 0.0, -2.0]]), tilt, 0.0, np.zeros((0, 2, 3)))[0][0]
    assert slant == pytest.approx(4 / math.sqrt(3))
    d, what = cast_rays(np.zeros((2, 3)) - [0, 0, 1], np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), 0.0,
                        np.zeros((0, 2, 3)))
    assert np.all(np.isinf(d)) and np.all(what == -1)


def test_the_box_is_hit_where_it_is():
    box = np.array([[[4.0, -1.0, -3.0], [6.0, 1.0, 0.0]]])  # 2 m square, 3 m tall, on z = 0
    down = np.array([[0.0, 0.0, 1.0]] * 3)
    o = np.array([[5.0, 0.0, -10.0], [5.0, 1.5, -10.0], [3.0, 0.0, -10.0]])
    d, what = cast_rays(o, down, 0.0, box)
    np.testing.assert_allclose(d, [7.0, 10.0, 10.0])  # the top at z = -3; beside it the ground
    np.testing.assert_array_equal(what, [1, 0, 0])
    # sideways into the box's west face (north = 4) from 1 m south-west of it, and from inside it
    d, what = cast_rays(np.array([[2.5, 0.0, -1.0], [5.0, 0.0, -1.0]]), np.array([[1.0, 0.0, 0.0]] * 2), 0.0, box)
    np.testing.assert_allclose(d, [1.5, 0.0])
    np.testing.assert_array_equal(what, [1, 1])


def _ground_or_box_distance(o: np.ndarray, d: np.ndarray, ground: float, boxes) -> np.ndarray:
    """Distance along d from o to the ground plane or a box's face, written independently of
    cast_rays (its slab method): each of the box's six faces as a plane, hit where the point lies
    within the face's rectangle; the nearest hit ahead wins."""
    with np.errstate(divide="ignore", invalid="ignore"):
        best = np.where(d[:, 2] > 0, (ground - o[:, 2]) / d[:, 2], np.inf)
        for n, e, size, height in boxes:
            lo = np.array([n - size / 2, e - size / 2, ground - height])
            hi = np.array([n + size / 2, e + size / 2, ground])
            for axis in range(3):
                others = [a for a in range(3) if a != axis]
                for plane in (lo[axis], hi[axis]):
                    t = (plane - o[:, axis]) / d[:, axis]
                    p = o + t[:, None] * d
                    on = np.all([(p[:, a] >= lo[a] - 1e-9) & (p[:, a] <= hi[a] + 1e-9) for a in others], axis=0)
                    best = np.where(on & (t > 0) & (t < best), t, best)
    return best


def test_range_finder_distance_is_the_ray_from_the_lever_arm_at_t_minus_offset(quiet):
    s, r = quiet, quiet.range
    cfg = s.config.range
    at = s.truth_at(r.t - cfg.time_offset_s)
    o = at.p + np.einsum("nij,j->ni", at.R, cfg.lever_arm)
    d = at.R @ (zyx(cfg.rpy_deg) @ [0.0, 0.0, 1.0])
    expected = _ground_or_box_distance(o, d, cfg.ground_z_m, cfg.obstacles)
    np.testing.assert_allclose(r.true_m, expected, rtol=1e-12)
    still = r.t < s.config.still_s
    np.testing.assert_allclose(r.distance_m[still], 0.15 - 0.08, atol=1e-12)  # at rest: ground_z - lever z
    assert (r.hit > 0).any() and (r.hit == 0).any()  # the box was overflown
    over = r.hit == 1
    n, e, size, height = cfg.obstacles[0]
    point = o[over] + r.true_m[over, None] * d[over]
    assert np.all(np.abs(point[:, 0] - n) <= size / 2 + 1e-9) and np.all(np.abs(point[:, 1] - e) <= size / 2 + 1e-9)
    np.testing.assert_allclose(point[:, 2], cfg.ground_z_m - height, atol=1e-9)
    ground_points = o[r.hit == 0] + r.true_m[r.hit == 0, None] * d[r.hit == 0]
    assert not np.any((np.abs(ground_points[:, 0] - n) < size / 2) & (np.abs(ground_points[:, 1] - e) < size / 2))
    in_range = (r.true_m >= cfg.min_m) & (r.true_m <= cfg.max_m)
    np.testing.assert_allclose(r.distance_m[in_range], r.true_m[in_range], rtol=1e-12)


def test_a_tilted_range_finder_at_rest_reads_the_slant_distance():
    s = simulate_flight(cfg_of(duration_s=20, seed=1, range={**QUIET_RANGE, "rpy_deg": [0.0, 30.0, 0.0]}))
    still = s.range.t < s.config.still_s
    np.testing.assert_allclose(s.range.distance_m[still], 0.07 / math.cos(math.radians(30)), rtol=1e-12)


def test_range_errors_and_out_of_range_marks(noisy):
    s, r = noisy, noisy.range
    cfg = s.config.range
    np.testing.assert_allclose(np.diff(r.t), 0.05, atol=1e-9)
    finite = np.isfinite(r.distance_m)
    np.testing.assert_allclose(r.distance_m[finite] / cfg.lsb_m, np.round(r.distance_m[finite] / cfg.lsb_m),
                               atol=1e-6)
    assert 0.03 < r.outlier.mean() < 0.07
    good = finite & ~r.outlier
    noise = r.distance_m[good] - r.true_m[good]
    np.testing.assert_allclose(noise.std(), math.sqrt(cfg.sigma_m ** 2 + cfg.lsb_m ** 2 / 12), rtol=0.08)
    assert np.all(r.distance_m[r.outlier & finite] <= r.true_m[r.outlier & finite] + cfg.lsb_m)  # short
    # at rest (0.07 m, 1 sigma above min_m) some readings fall below min_m: -inf (REP 117); none above
    assert (r.distance_m == -np.inf).sum() > 5 and np.all(r.distance_m[finite] >= cfg.min_m)
    assert np.all(r.distance_m[finite] <= cfg.max_m)


def test_laser_central_beam_is_the_range_finder_when_they_coincide():
    """Laser at the range finder's lever arm: its psi = 0 beam (beams = 181) looks straight down the
    body z, as the range finder's boresight; both equal the ray-plane/box distance at their tau."""
    lever = [0.05, 0.02, 0.08]
    s = simulate_flight(cfg_of(duration_s=40, seed=11, range=QUIET_RANGE,
                               laser={"sigma_m": 0.0, "beams": 181, "lever_arm": lever, "time_offset_s": 0.01}))
    lz, cfg = s.laser, s.config.range
    assert lz.angles[90] == 0.0
    np.testing.assert_allclose(lz.R_bl, [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(lz.R_bl @ [1.0, 0.0, 0.0], s.range.R_bs @ [0.0, 0.0, 1.0], atol=1e-15)
    at = s.truth_at(lz.t - 0.01)
    o = at.p + np.einsum("nij,j->ni", at.R, lever)
    boresight = at.R @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(lz.true_m[:, 90], _ground_or_box_distance(o, boresight, cfg.ground_z_m, cfg.obstacles),
                               rtol=1e-12)
    at_r = s.truth_at(s.range.t - 0.01)  # the range finder on its own clock: the same formula
    o_r = at_r.p + np.einsum("nij,j->ni", at_r.R, lever)
    np.testing.assert_allclose(s.range.true_m, _ground_or_box_distance(o_r, at_r.R @ [0.0, 0.0, 1.0], cfg.ground_z_m,
                                                                       cfg.obstacles), rtol=1e-12)
    still_l, still_r = lz.t < s.config.still_s, s.range.t < s.config.still_s
    np.testing.assert_allclose(lz.ranges[still_l, 90], 0.07, atol=1e-12)
    np.testing.assert_allclose(s.range.distance_m[still_r], 0.07, atol=1e-12)


def test_laser_beams_fan_in_the_body_x_z_plane_forward_for_positive_angles(quiet):
    s, lz = quiet, quiet.laser
    c = s.config.laser
    np.testing.assert_allclose(lz.angles[[0, -1]], np.radians([-90.0, 90.0]))
    np.testing.assert_allclose(np.diff(lz.angles), np.radians(180.0 / 180), rtol=1e-12)
    np.testing.assert_allclose(zyx(c.rpy_deg), lz.R_bl, atol=1e-15)
    u = np.stack([np.cos(lz.angles), np.sin(lz.angles), 0 * lz.angles], axis=1) @ lz.R_bl.T  # body
    np.testing.assert_allclose(u[:, 1], 0.0, atol=1e-15)  # the body's x-z plane
    assert np.all(u[lz.angles > 0.01, 0] > 0)  # positive angles towards the nose
    at = s.truth_at(lz.t - c.time_offset_s)
    o = at.p + np.einsum("nij,j->ni", at.R, c.lever_arm)
    ground = s.config.range.ground_z_m
    k = np.arange(0, len(lz.t), 7)
    for j in range(0, len(lz.angles), 15):
        d = at.R[k] @ u[j]
        steep = d[:, 2] > 0.3  # meets the ground or a box top within max_m
        expected = _ground_or_box_distance(o[k][steep], d[steep], ground, s.config.range.obstacles)
        ok = expected <= c.max_m
        np.testing.assert_allclose(lz.ranges[k[steep][ok], j], expected[ok], rtol=1e-12)
    still = lz.t < s.config.still_s
    np.testing.assert_allclose(lz.ranges[still][:, 90], 0.05, atol=1e-12)  # 0.15 - 0.10 straight down
    np.testing.assert_allclose(lz.ranges[still][:, 60], 0.05 / math.cos(math.radians(30)), rtol=1e-12)
    # level: the end beams are horizontal, 5 cm above the ground: no return, or the side of the box
    ends = lz.hit[still][:, [0, -1]]
    assert np.all(ends != 0) and np.all((lz.ranges[still][:, [0, -1]] == np.inf) == (ends == -1))
    assert (lz.hit > 0).any() and np.mean(lz.ranges == np.inf) > 0.05


def test_laser_noise(noisy):
    lz, c = noisy.laser, noisy.config.laser
    ok = np.isfinite(lz.ranges)
    np.testing.assert_allclose((lz.ranges[ok] - lz.true_m[ok]).std(), c.sigma_m, rtol=0.02)
    assert np.all(lz.ranges[np.isinf(lz.true_m)] == np.inf) and np.all(lz.ranges[ok] <= c.max_m)


# -- magnetometer --------------------------------------------------------------------------------------


def test_mag_reading_is_the_rotated_earth_field(quiet):
    s, m = quiet, quiet.mag
    c = s.config.mag
    m_e = np.array(c.field_ned_gauss)
    np.testing.assert_allclose(np.linalg.norm(m.values, axis=1), np.linalg.norm(m_e), rtol=1e-12)
    at = s.truth_at(m.t - c.time_offset_s)
    R_bm = zyx(c.rpy_deg)
    expected = np.einsum("ji,nkj,k->ni", R_bm, at.R, m_e)  # R_bm^T R^T m_e
    np.testing.assert_allclose(m.values, expected, atol=1e-14)
    # at rest: level, heading yaw0: the body sees Rz(yaw0)^T m_e, then the mounting
    still = m.t < s.config.still_s
    yaw0 = s.path.yaw0
    np.testing.assert_allclose(m.values[still], np.tile(R_bm.T @ rot_z(yaw0).T @ m_e, (still.sum(), 1)), atol=1e-14)


def test_mag_errors_have_the_configured_figures(noisy):
    s, m = noisy, noisy.mag
    c = s.config.mag
    assert 0.035 < m.nan.mean() < 0.065
    assert np.isnan(m.values[m.nan]).all() and np.isfinite(m.values[~m.nan]).all()
    good = m.values[~m.nan]
    np.testing.assert_allclose(good / c.lsb, np.round(good / c.lsb), atol=1e-6)
    noise = good - m.true[~m.nan] - m.bias[~m.nan] - m.interference[~m.nan]
    np.testing.assert_allclose(noise.std(axis=0), math.sqrt(c.sigma ** 2 + c.lsb ** 2 / 12), rtol=0.05)
    np.testing.assert_allclose(s.mag_bias_fn(np.array([0.0]))[0], c.bias_start)
    steps = np.diff(s.mag_bias_fn(np.arange(0, 300, 1.0)), axis=0)
    np.testing.assert_allclose(steps.std(), c.bias_random_walk, rtol=0.15)
    np.testing.assert_allclose(s.truth_at(m.t).mag_bias, m.bias, atol=1e-15)


def _current_from_the_path(s, t) -> np.ndarray:
    """The battery current written out here from the truth's acceleration: 1 A before the take-off
    (motors off); from then on 1 A + 20 A (|a - g| / g)^1.5 (the defaults idle_a, hover_a)."""
    at = s.truth_at(t)
    g = s.config.gravity
    thrust = np.linalg.norm(at.a - [0.0, 0.0, g], axis=1) / g
    return np.where(np.asarray(t) < s.config.still_s, 1.0, 1.0 + 20.0 * thrust ** 1.5)


def test_mag_reading_carries_the_motor_current_interference():
    """Quiet magnetometer, the default motor_c, a latency: m = R_bm^T R(tau)^T m_e + c I(tau), the
    current written out here from the truth; on the ground c * idle_a, in flight c * ~21 A."""
    c_motor = np.array([0.0006, -0.0004, 0.0010])
    s = simulate_flight(cfg_of(duration_s=60, seed=7, mag={**QUIET_MAG, "motor_c": c_motor.tolist(),
                                                          "time_offset_s": 0.03}))
    m, c = s.mag, s.config.mag
    tau = m.t - 0.03
    at = s.truth_at(tau)
    current = _current_from_the_path(s, tau)
    expected = np.einsum("ji,nkj,k->ni", zyx(c.rpy_deg), at.R, c.field_ned_gauss) + current[:, None] * c_motor
    np.testing.assert_allclose(m.values, expected, atol=1e-14)
    np.testing.assert_allclose(m.current, current, rtol=1e-13)
    np.testing.assert_allclose(m.interference, current[:, None] * c_motor, rtol=1e-13)
    np.testing.assert_allclose(s.truth_at(tau).current, current, rtol=1e-13)
    still = tau < s.config.still_s
    np.testing.assert_allclose(m.values[still] - m.true[still], np.tile(c_motor, (still.sum(), 1)), atol=1e-15)
    flying = m.interference[~still]
    assert np.all(np.abs(flying.mean(axis=0) - 21.0 * c_motor) < 0.15 * 21.0 * np.abs(c_motor))
    # it varies in flight (separable from the hard iron): the z axis's span is several times sigma
    assert np.ptp(flying[:, 2]) > 3 * s.config.mag.sigma
    # a zero motor_c: no interference, and the draws (so the noise) unchanged
    off = simulate_flight(cfg_of(duration_s=60, seed=7, mag={"motor_c": [0.0, 0.0, 0.0]}))
    on = simulate_flight(cfg_of(duration_s=60, seed=7, mag={"lsb": 0.0}))
    off_raw = simulate_flight(cfg_of(duration_s=60, seed=7, mag={"motor_c": [0.0, 0.0, 0.0], "lsb": 0.0}))
    assert np.all(off.mag.interference == 0.0) and not np.array_equal(off.mag.values, on.mag.values)
    np.testing.assert_allclose(on.mag.values - off_raw.mag.values, on.mag.interference, atol=1e-15)


# -- battery -------------------------------------------------------------------------------------------


def test_battery_current_physics():
    """Idle before the take-off, the momentum-theory draw in flight: hover level where |f| = g, more
    in a climb or a hard turn, less in a descent; the spread over the default flight."""
    s = simulate_flight(cfg_of(battery=QUIET_BATTERY))
    b, t0 = s.battery, s.config.still_s
    np.testing.assert_allclose(np.diff(b.t), 0.1, atol=1e-9)
    np.testing.assert_array_equal(b.t, np.round(b.t * 1e3) / 1e3)  # whole ms
    np.testing.assert_array_equal(b.current_a, b.true_a)  # quiet: the reading is the truth
    np.testing.assert_allclose(b.true_a, _current_from_the_path(s, b.t), rtol=1e-12)
    assert np.all(b.true_a[b.t < t0] == 1.0)  # on the ground, motors off: idle_a
    flying = b.t >= t0
    g = s.config.gravity
    thrust = np.linalg.norm(s.truth_at(b.t).a - [0.0, 0.0, g], axis=1) / g
    hover = flying & (np.abs(thrust - 1.0) < 0.002)
    assert hover.sum() > 10
    np.testing.assert_allclose(b.true_a[hover], 21.0, atol=0.07)  # idle_a + hover_a
    harder, easier = flying & (thrust > 1.02), flying & (thrust < 0.98)
    assert harder.any() and easier.any()
    assert b.true_a[harder].min() > 21.0 > b.true_a[easier].max()
    lo, hi = float(b.true_a[flying].min()), float(b.true_a[flying].max())
    assert 15.0 < lo < 19.0 and 23.0 < hi < 28.0, (lo, hi)  # the default flight: 16.8 .. 26.0 A
    assert b.true_a[flying].std() > 0.5
    dense = np.arange(0.0, s.config.duration_s, 0.001)
    jump = s.current_at(np.array([t0 - 1e-6, t0]))
    np.testing.assert_allclose(jump, [1.0, 21.0], rtol=1e-12)  # the motors start with the take-off, at |f| = g
    assert np.all(s.current_at(dense[dense < t0]) == 1.0)


def test_battery_errors_have_the_configured_figures(noisy):
    b, c = noisy.battery, noisy.config.battery
    np.testing.assert_allclose(b.current_a / c.lsb_a, np.round(b.current_a / c.lsb_a), atol=1e-6)
    assert np.all(b.current_a >= 0.0)
    flying = b.t >= noisy.config.still_s + 1
    noise = b.current_a[flying] - b.true_a[flying]
    np.testing.assert_allclose(noise.std(), math.sqrt(c.sigma_a ** 2 + c.lsb_a ** 2 / 12), rtol=0.05)
    assert abs(noise.mean()) < 0.02


def test_battery_disabled_keeps_the_interference():
    """No current sensor, but the motors still draw it: the magnetometer carries c I all the same,
    and truth.csv has the current (truth.yaml no battery section)."""
    on = simulate_flight(cfg_of(duration_s=30, seed=5))
    off = simulate_flight(cfg_of(duration_s=30, seed=5, battery={"enabled": False}))
    assert off.battery is None
    np.testing.assert_array_equal(off.mag.values, on.mag.values)
    assert "battery" not in truth_yaml(off) and truth_yaml(off)["mag"]["motor_c"] == [0.0006, -0.0004, 0.001]


# -- config --------------------------------------------------------------------------------------------


def test_config_refuses_an_impossible_scene():
    with pytest.raises(ConfigError, match="obstacles"):
        load_config("flight", ["range.obstacles=[[1.0, 0.0, 4.0, 2.0]]"])
    with pytest.raises(ConfigError, match="ground"):
        load_config("flight", ["range.ground_z_m=0.05"])
    with pytest.raises(ConfigError, match="min_m"):
        load_config("flight", ["laser.min_m=50"])
    assert load_config("flight", ["range.obstacles=[]", "laser.enabled=false", "range.enabled=false",
                                  "range.ground_z_m=0.0"]).range.obstacles == []


# -- files read back -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("sensors") / "sim"
    sets = ["duration_s=40", "seed=6", "mag.nan_fraction=0.05", "range.outlier_fraction=0.02",
            "outputs=[tlog, bag, bin]"]
    simulate_flight_from_config("simulate_flight", out, sets)
    return out, simulate_flight(load_config("flight", sets))


def _in_range(s) -> np.ndarray:
    d = s.range.distance_m
    return np.isfinite(d)


def test_bag_gives_every_new_sensor(written):
    out, s = written
    ds = read_input(out / "session.bag")
    t0 = LOG_START_UNIX
    baro = ds.get("baro")
    assert baro.units == "Pa" and baro.count == len(s.baro.t) and baro.source.startswith("/baro")
    np.testing.assert_array_equal(baro.values[:, 0], s.baro.pressure_pa)
    np.testing.assert_allclose(baro.t - t0, s.baro.t, atol=1e-6)
    rng = ds.get("range")
    ok = _in_range(s)
    assert rng.units == "m" and rng.count == ok.sum() < len(s.range.t)
    np.testing.assert_allclose(rng.values[:, 0], s.range.distance_m[ok], atol=1e-6)  # float32
    assert f"/range: dropped {len(ok) - ok.sum()} of {len(ok)} messages" in "\n".join(ds.notes)
    assert "max_range 40 m" in rng.source and "frame 'range'" in rng.source
    scan = ds.get("scan")
    assert scan.units == "rad, rad, m" and scan.values.shape == (len(s.laser.t), 2 + 180)
    np.testing.assert_allclose(scan.values[:, 0], -math.pi / 2, atol=1e-6)
    np.testing.assert_allclose(scan.values[:, 1], math.pi / 179, rtol=1e-6)
    finite = np.isfinite(s.laser.ranges)
    np.testing.assert_array_equal(np.isnan(scan.values[:, 2:]), ~finite)
    np.testing.assert_allclose(scan.values[:, 2:][finite], s.laser.ranges[finite], atol=1e-5)
    mag = ds.get("mag")
    assert mag.units == "gauss" and mag.count == len(s.mag.t)  # NaN samples kept, as NaN
    np.testing.assert_array_equal(np.isnan(mag.values).all(axis=1), s.mag.nan)
    assert s.mag.nan.sum() > 50
    flu = s.mag.values * [1.0, -1.0, -1.0]
    np.testing.assert_allclose(mag.values[~s.mag.nan], flu[~s.mag.nan], rtol=1e-12, atol=1e-15)
    assert {x.sensor for x in ds.streams} == {"accel", "gyro", "gps", "gps_vel", "baro", "range", "scan", "mag",
                                              "current"}


def test_tlog_gives_baro_range_and_mag(written):
    out, s = written
    ds = read_input(out / "session.tlog")
    assert ds.get("accel").count == len(s.imu_t) and ds.get("gyro").count == len(s.imu_t)
    baro = ds.get("baro")
    assert baro.units == "Pa, degC" and baro.source == "SCALED_PRESSURE" and baro.count == len(s.baro.t)
    np.testing.assert_allclose(baro.t, s.baro.t, rtol=0, atol=1e-12)  # whole ms: time_boot_ms is exact
    np.testing.assert_allclose(baro.values[:, 0], s.baro.pressure_pa, atol=0.01)  # hPa as float32
    np.testing.assert_allclose(baro.values[:, 1], s.baro.temperature_c, atol=0.006)  # cdegC
    rng = ds.get("range")
    ok = _in_range(s)
    assert rng.count == ok.sum() and rng.source == "DISTANCE_SENSOR"
    np.testing.assert_allclose(rng.values[:, 0], s.range.distance_m[ok], atol=1e-9)
    np.testing.assert_allclose(rng.t, s.range.t[ok], rtol=0, atol=1e-12)
    assert any(f"dropped {len(ok) - ok.sum()} of {len(ok)} samples outside [min_distance, max_distance]" in n
               for n in ds.notes)
    assert "orientation 25 (PITCH_270: downward)" in rng.conversion
    mag = ds.get("mag")
    assert mag.count == len(s.mag.t) and mag.source == "HIGHRES_IMU" and mag.units == "gauss"
    np.testing.assert_allclose(mag.t, s.mag.t, atol=1e-9)
    np.testing.assert_array_equal(np.isnan(mag.values).all(axis=1), s.mag.nan)
    np.testing.assert_allclose(mag.values[~s.mag.nan], s.mag.values[~s.mag.nan], atol=1e-7)  # float32
    assert "scan" not in ds.sensors()


def test_bin_gives_baro_range_and_mag(written):
    out, s = written
    ds = read_input(out / "session.bin")
    baro = ds.get("baro")
    assert baro.units == "Pa, degC" and baro.count == len(s.baro.t)
    np.testing.assert_allclose(baro.values[:, 0], s.baro.pressure_pa, atol=0.01)  # float32 Pa
    np.testing.assert_allclose(baro.values[:, 1], s.baro.temperature_c, atol=0.006)
    rng = ds.get("range")
    ok = _in_range(s)
    assert rng.count == ok.sum()
    np.testing.assert_allclose(rng.values[:, 0], s.range.distance_m[ok], atol=1e-9)
    assert any("range[0]" in n and f"dropped {len(ok) - ok.sum()} of {len(ok)} readings whose Stat is not 4" in n
               for n in ds.notes)
    mag = ds.get("mag")
    assert mag.count == (~s.mag.nan).sum() and mag.units == "gauss"  # DataFlash has no NaN: not logged
    np.testing.assert_allclose(mag.values, s.mag.values[~s.mag.nan], atol=0.5e-3 + 1e-12)  # milligauss
    np.testing.assert_allclose(mag.t, s.mag.t[~s.mag.nan], atol=1e-9)


def _f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def test_bag_gives_the_current_positive_for_discharge(written):
    out, s = written
    ds = read_input(out / "session.bag")
    cur = ds.get("current")
    assert cur.units == "A" and cur.count == len(s.battery.t) and cur.source.startswith("/battery")
    assert "BatteryState" in cur.source and "positive while discharging" in cur.conversion
    np.testing.assert_array_equal(cur.values[:, 0], _f32(s.battery.current_a))  # float32, sign changed
    assert np.all(cur.values[s.battery.t >= s.config.still_s, 0] > 10.0)
    np.testing.assert_allclose(cur.t - LOG_START_UNIX, s.battery.t, atol=1e-6)
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Reader(out / "session.bag") as reader:  # as written: negative while discharging
        conns = [c for c in reader.connections if c.topic == "/battery"]
        raw = [ts.deserialize_ros1(data, c.msgtype).current for c, _, data in reader.messages(connections=conns)]
    np.testing.assert_array_equal(_f32(raw), -_f32(s.battery.current_a))


def test_bag_reader_battery_state_nan_and_sign_note(tmp_path):
    """BatteryState current NaN (not measured) is dropped, with a count; a driver publishing the
    discharge as positive (against the definition) reads negative, with a note."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    path = tmp_path / "bat.bag"
    with Writer(path) as writer:
        conn = writer.add_connection("/battery_state", "sensor_msgs/msg/BatteryState", typestore=ts)
        for i in range(10):
            ns = 1_600_000_000_000_000_000 + i * 100_000_000
            header = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](
                sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="")
            msg = T["sensor_msgs/msg/BatteryState"](
                header=header, voltage=16.0, temperature=math.nan, current=math.nan if i < 3 else 12.5 + i,
                charge=math.nan, capacity=math.nan, design_capacity=math.nan, percentage=0.5,
                power_supply_status=2, power_supply_health=0, power_supply_technology=3, present=True,
                cell_voltage=np.zeros(0, np.float32), cell_temperature=np.zeros(0, np.float32), location="id0",
                serial_number="")
            writer.write(conn, ns, ts.serialize_ros1(msg, "sensor_msgs/msg/BatteryState"))
    ds = read_input(path)
    cur = ds.get("current")
    np.testing.assert_array_equal(cur.values[:, 0], -(12.5 + np.arange(3, 10)))
    np.testing.assert_allclose(cur.t, 1.6e9 + 0.1 * np.arange(3, 10), atol=1e-6)
    notes = "\n".join(ds.notes)
    assert "/battery_state: dropped 3 of 10 messages (current not finite (NaN: not measured))" in notes
    assert "7 of 7 samples negative" in notes and "check the sign" in notes


def _first_anchor(s) -> float:
    """The first tlog message with time_boot_ms: SCALED_PRESSURE or DISTANCE_SENSOR (inf: none)."""
    return min([x.t[0] for x in (s.baro, s.range) if x is not None], default=math.inf)


def test_tlog_gives_the_current_at_its_own_times(written):
    """BATTERY_STATUS has no time field: the reader carries each record's timestamp onto the boot
    clock from the last SCALED_PRESSURE / DISTANCE_SENSOR; that gives each reading its own stamp,
    readings before the first such message are dropped (with a note)."""
    out, s = written
    ds = read_input(out / "session.tlog")
    cur = ds.get("current")
    kept = s.battery.t >= _first_anchor(s)
    assert cur.source == "BATTERY_STATUS" and cur.units == "A" and cur.instance == 0 and cur.count == kept.sum()
    np.testing.assert_allclose(cur.t, s.battery.t[kept], rtol=0, atol=1e-9)
    np.testing.assert_allclose(cur.values[:, 0], s.battery.current_a[kept], rtol=0, atol=1e-9)  # cA exact
    dropped = int((~kept).sum())
    assert dropped == 0 or any(f"dropped {dropped} sample(s) with no earlier message with time_boot_ms" in n
                               for n in ds.notes)


@pytest.mark.parametrize("off", [["baro"], ["baro", "range"]])
def test_tlog_current_anchored_by_the_range_finder_or_dropped(tmp_path, off):
    """Barometer off: the range finder's DISTANCE_SENSOR (20 Hz) times the readings; the first ones,
    before it, dropped; both off: nothing to time them by, all dropped, with a note."""
    s = simulate_flight(cfg_of(duration_s=15, seed=9, laser={"enabled": False}, **{n: {"enabled": False} for n in off}))
    write_tlog(tmp_path / "s.tlog", s)
    ds = read_input(tmp_path / "s.tlog")
    kept = s.battery.t >= _first_anchor(s)
    if kept.any():
        cur = ds.get("current")
        np.testing.assert_allclose(cur.t, s.battery.t[kept], rtol=0, atol=1e-9)
        np.testing.assert_allclose(cur.values[:, 0], s.battery.current_a[kept], rtol=0, atol=1e-9)
    else:
        assert "current" not in ds.sensors()
    if (~kept).any():
        assert any(f"dropped {int((~kept).sum())} sample(s) with no earlier message with time_boot_ms" in n
                   for n in ds.notes)
    assert kept.any() == ("range" not in off)


def test_bin_gives_the_current(written):
    out, s = written
    ds = read_input(out / "session.bin")
    cur = ds.get("current")
    assert cur.units == "A" and cur.source == "BAT@TimeUS" and cur.conversion == "none" and cur.instance == 0
    np.testing.assert_allclose(cur.t, s.battery.t, rtol=0, atol=1e-12)  # whole ms: TimeUS exact
    np.testing.assert_array_equal(cur.values[:, 0], _f32(s.battery.current_a))
    assert not any("BATT_MONITOR" in n for n in ds.notes)


def test_truth_files_carry_the_new_sensors(written):
    out, s = written
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert truth["scene"] == {"ground_z_m": 0.15, "obstacles": [{"north_m": 8.0, "east_m": 6.0, "size_m": 5.0,
                                                                  "height_m": 2.5}]}
    assert truth["baro"]["bias_start_m"] == 1.5 and truth["baro"]["time_offset_s"] == 0.02
    assert truth["baro"]["bias_end_m"] == pytest.approx(float(s.baro_bias_fn(np.array([40.0]))[0, 0]))
    assert truth["range"]["lever_arm"] == [0.05, 0.02, 0.08] and truth["range"]["time_offset_s"] == 0.01
    assert truth["laser"]["R_bl"] == [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]
    assert truth["laser"]["lever_arm"] == [-0.05, 0.0, 0.1] and truth["laser"]["beams"] == 180
    assert truth["mag"]["field_ned_gauss"] == [0.215, 0.014, 0.433] and truth["mag"]["rpy_deg"] == [0.5, -1.0, 2.0]
    assert truth["mag"]["bias_start"] == [0.05, -0.03, 0.02] and truth["mag"]["nan_samples"] == int(s.mag.nan.sum())
    for key in ("barometer", "scene", "range_finder", "laser", "magnetometer"):
        assert key in truth["conventions"]
    assert "x-z plane" in truth["conventions"]["laser"] and "HIGHRES_IMU" in truth["conventions"]["tlog"]
    header = TRUTH_CSV_HEADER.split(",")
    assert header[-5:] == ["baro_bias", "bmx", "bmy", "bmz", "current"]
    assert header[:20][-3:] == ["gps_bn", "gps_be", "gps_bd"]
    rows = np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1)
    st = s.truth_at(s.gps_t)
    np.testing.assert_allclose(rows[:, 20], st.baro_bias, atol=1e-8)
    np.testing.assert_allclose(rows[:, 21:24], st.mag_bias, atol=1e-9)
    np.testing.assert_allclose(rows[:, 24], _current_from_the_path(s, s.gps_t), rtol=1e-8)
    assert truth["mag"]["motor_c"] == [0.0006, -0.0004, 0.001]
    assert truth["battery"]["samples"] == len(s.battery.t) and truth["battery"]["hover_current_a"] == 21.0
    for key in ("min", "max", "mean"):
        assert truth["battery"]["current_a"][key] == pytest.approx(float(getattr(np, key)(s.battery.true_a)))
    assert truth["battery"]["current_a"]["min"] == 1.0  # on the ground before the take-off
    assert "battery" in truth["conventions"] and "BATTERY_STATUS" in truth["conventions"]["tlog"]


def test_disabled_sensors_leave_no_trace(tmp_path):
    out = tmp_path / "off"
    simulate_flight_from_config({"duration_s": 15, "outputs": ["tlog", "bag", "bin"], **NO_NEW_SENSORS}, out)
    for name in ("session.tlog", "session.bag", "session.bin"):
        assert set(read_input(out / name).sensors()) == {"accel", "gyro", "gps", "gps_vel"}, name
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert not {"baro", "range", "laser", "mag", "battery", "scene"} & set(truth)
    line = (out / "truth.csv").read_text().splitlines()[1].split(",")
    assert line[20:24] == ["", "", "", ""]  # the sensors' columns empty
    assert float(line[24]) == 1.0  # the true current (on the ground: idle_a) is truth, logged or not


def test_ten_minute_bag_with_every_sensor(tmp_path):
    """A ten-minute flight with every sensor is simulated and written as one bag (its speed is
    ``bench/flight.py``'s, which times the simulation of the flights it simulates)."""
    s = simulate_flight(cfg_of(duration_s=600))
    write_bag(tmp_path / "long.bag", s)
    assert s.laser.ranges.shape == (6000, 180) and len(s.mag.t) == 30000
    assert (tmp_path / "long.bag").stat().st_size > s.laser.ranges.size * 4  # the scans as float32 at least
