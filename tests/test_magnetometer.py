"""Magnetometer calibration on simulated sessions: hard and soft iron, coverage, IMU alignment."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.dataset import Stream
from calibgraph.errors import ObservabilityError
from calibgraph.factors.robust import RowKernel
from calibgraph.pipelines.magnetometer import MagnetometerPipelineConfig
from calibgraph.pipelines.stages.mag_alignment import DipFactor, align
from calibgraph.pipelines.stages.mag_calibration import calibrate, ellipsoid_fit, split_symmetric
from calibgraph.rotation import exp_so3, log_so3
from calibgraph.simulation.mag import MagSimulateConfig, MagTruth, simulate_mag_session, truth_theta
from calibgraph.triad import TriadModel
from helpers import ROOT, numerical_jacobian

GENERAL = MagTruth(structure="general", misalignment=[0.03, -0.05, 0.06, 0.02, -0.04, 0.05])


def _config(**sections) -> MagnetometerPipelineConfig:
    return MagnetometerPipelineConfig(pipeline="magnetometer", **sections)


def _stream(sensor, t, values, units="as recorded", name="sim"):
    return Stream(sensor, 0, t, values, units, "simulated", Path(name))


def _calibrate(sim: MagSimulateConfig, **sections):
    session = simulate_mag_session(sim)
    cfg = _config(**sections)
    stream = _stream("mag", session.t, session.mag)
    result = calibrate(stream, field_norm=cfg.field_norm, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage,
                       solver=cfg.solver)
    return result, truth_theta(sim)[1], session


def test_truth_within_three_sigma_with_outliers():
    """Hard iron 3x the field, soft iron +-10 %, 2 % outliers, 2000 samples, no guess given."""
    sim = MagSimulateConfig(seed=21)
    result, truth, session = _calibrate(sim)
    assert session.outlier.mean() > 0.01 and np.linalg.norm(sim.magnetometer.hard_iron) > 2.9
    z = (result.theta - truth) / result.sigma
    assert np.all(np.abs(z) < 3.0), dict(zip(result.model.names, z.round(2)))
    assert result.units == "gauss" and "guessed" in result.units_note
    assert result.coverage.share > 0.5 and result.mode == "soft and hard iron"
    # the geometric solve is far better than the algebraic start, and at the noise
    assert result.residual_rms_inliers < 0.2 * result.residual_rms_initial
    assert abs(result.residual_rms_inliers / sim.magnetometer.noise_sigma - 1.0) < 0.1
    assert result.outliers >= 0.5 * session.outlier.sum()


def test_chi_square_spread_over_50_seeds():
    """Normalised errors over 50 seeds have the spread the covariance claims."""
    d2, z = [], []
    for seed in range(50):
        result, truth, _ = _calibrate(MagSimulateConfig(seed=300 + seed))
        e = result.theta - truth
        d2.append(e @ np.linalg.solve(result.cov, e))
        z.append(e / result.sigma)
    total, dof = float(np.sum(d2)), 50 * 9
    assert abs(total - dof) < 3.5 * np.sqrt(2 * dof), total  # sum of 50 chi-square(9): 450 +- 30
    ms = np.mean(np.square(z), axis=0)
    assert np.all((ms > 0.45) & (ms < 1.75)), ms.round(2)


def test_least_squares_is_pulled_off_by_outliers_the_kernel_is_not():
    sim = MagSimulateConfig(seed=4)
    robust, truth, _ = _calibrate(sim)
    plain, _, _ = _calibrate(sim, magnetometer={"robust": {"kernel": "none"}})
    assert np.abs((plain.theta - truth) / robust.sigma).max() > 8.0
    assert np.abs((robust.theta - truth) / robust.sigma).max() < 3.0


@pytest.mark.parametrize("units, expect", [("mgauss", "mgauss"), ("uT", "uT"), ("counts", "counts")])
def test_units_are_guessed_from_the_field_size(units, expect):
    # 6842 counts per gauss (LIS3MDL at +-4 gauss): a radius of 3400, in no magnetic unit like Earth's field;
    # 1090 counts per gauss (HMC5883L) would look like mgauss: magnetometer.units then says what they are
    result, truth, _ = _calibrate(MagSimulateConfig(seed=2, units=units, counts_per_gauss=6842))
    assert result.units == expect
    np.testing.assert_allclose(result.b, truth[-3:], rtol=2e-3)


def test_field_norm_in_physical_units_scales_K():
    sim = MagSimulateConfig(seed=6)
    unit, truth, _ = _calibrate(sim)
    phys, _, _ = _calibrate(sim, field_norm={"value": 50.0, "units": "uT"})
    np.testing.assert_allclose(phys.K, 50.0 * unit.K, rtol=1e-6)
    np.testing.assert_allclose(phys.b, unit.b, rtol=1e-6)
    assert phys.field_units == "uT" and phys.field_norm == 50.0


def test_closed_form_start_splits_the_ellipsoid_into_symmetric_T_and_K():
    model = TriadModel("symmetric")
    theta = model.pack([0.05, -0.04, 0.03], [2.1, 1.8, 2.0], [1.0, -0.8, 0.6])
    u = np.random.default_rng(0).normal(size=(500, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    A = model.T(theta) * model.K(theta)[None, :]
    raw = u @ np.linalg.inv(A).T + model.b(theta)
    fit = ellipsoid_fit(raw)
    np.testing.assert_allclose(fit.centre, model.b(theta), atol=1e-10)
    T, k = split_symmetric(fit.shape)
    np.testing.assert_allclose(T, model.T(theta), atol=1e-10)
    np.testing.assert_allclose(k, model.K(theta), rtol=1e-10)


def test_planar_rotation_is_refused_as_unobservable():
    with pytest.raises(ObservabilityError, match=r"sim: the magnetometer samples lie in one plane.*body z only"):
        _calibrate(MagSimulateConfig(seed=3, planar_axis="z", R_body_mag_rpy_deg=(0, 0, 0),
                                     magnetometer={"misalignment": [0, 0, 0], "scale": [1, 1, 1]}))


def _hemisphere(seed: int):
    """A session where the field was never seen from body -z (the vehicle never upside down)."""
    sim = MagSimulateConfig(seed=seed, samples=3000, R_body_mag_rpy_deg=(0, 0, 0))
    session = simulate_mag_session(sim)
    dip = np.radians(sim.dip_deg)
    h_body = np.einsum("nji,j->ni", session.rotations, [np.cos(dip), 0.0, np.sin(dip)])
    keep = h_body[:, 2] > 0.0
    return sim, _stream("mag", session.t[keep], session.mag[keep])


def test_poor_coverage_is_refused_naming_the_missing_directions():
    _, stream = _hemisphere(8)
    cfg = _config()
    with pytest.raises(ObservabilityError, match=r"no samples within 45° of body -z \(upside down\).*fallback: hard_iron"):
        calibrate(stream, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)


def test_hard_iron_fallback_only_when_asked():
    sim, stream = _hemisphere(8)
    cfg = _config(magnetometer={"fallback": "hard_iron"})
    result = calibrate(stream, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)
    assert result.mode.startswith("hard iron only")
    np.testing.assert_array_equal(result.T, np.eye(3))
    assert np.ptp(result.K) == 0 and np.all(result.sigma[:6] == 0) and np.all(result.sigma[6:] > 0)
    # soft iron is not modelled: b is near the truth, to a fraction of the field, not to its sigma
    truth = truth_theta(sim)[1]
    assert np.linalg.norm(result.b - truth[-3:]) < 0.15 * sim.field_gauss


def _aligned(seed: int, structure: str = "symmetric", **sim):
    truth_cfg = GENERAL if structure == "general" else MagTruth()
    rpy = (0, 0, 0) if structure == "general" else sim.pop("rpy", (2.0, -1.5, 4.0))
    simc = MagSimulateConfig(seed=seed, motion="poses", poses=sim.pop("poses", 20), magnetometer=truth_cfg,
                             R_body_mag_rpy_deg=rpy, **sim)
    session = simulate_mag_session(simc)
    cfg = _config(magnetometer={"structure": structure})
    mag = _stream("mag", session.t, session.mag)
    acc = _stream("accel", session.t, session.accel, "m/s^2")
    alone = calibrate(mag, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)
    result, joint = align(alone, mag, acc, cfg=cfg.alignment, mag_cfg=cfg.magnetometer, solver=cfg.solver,
                          structure=structure)
    return result, joint, simc, session


def test_alignment_recovers_R_body_mag_and_dip_within_three_sigma():
    result, joint, sim, session = _aligned(5)
    d = log_so3(np.array(session.truth["R_body_mag"]).T @ result.R)
    z = np.linalg.solve(np.linalg.cholesky(result.cov_R), d)
    assert np.all(np.abs(z) < 3.0), z
    assert abs(result.dip_deg - sim.dip_deg) < 3.0 * result.psi_sigma_deg
    np.testing.assert_allclose(result.rpy_deg, sim.R_body_mag_rpy_deg, atol=3.0 * result.rpy_sigma_deg.max())
    assert result.residual_rms_deg < 0.05 * result.residual_rms_deg_before
    truth = truth_theta(sim)[1]
    assert np.all(np.abs((joint.theta - truth) / joint.sigma) < 3.0)
    assert joint.estimation.startswith("joint")


def test_alignment_applies_the_accelerometer_calibration_given(tmp_path):
    """An accelerometer with scale and bias errors, corrected by an imu_intrinsics calibration.yaml."""
    sim = MagSimulateConfig(seed=14, motion="poses", poses=20)
    session = simulate_mag_session(sim)
    K, b = np.array([1.0 / 0.97, 1.0 / 1.02, 1.0 / 1.01]), np.array([0.3, -0.2, 0.25])
    (tmp_path / "imu.yaml").write_text(yaml.safe_dump({"accelerometer": {"T": np.eye(3).tolist(), "K": K.tolist(),
                                                                         "b": b.tolist()}}))
    cfg = _config(alignment={"accel_calibration": str(tmp_path / "imu.yaml")})
    mag = _stream("mag", session.t, session.mag)
    acc = _stream("accel", session.t, session.accel / K + b, "m/s^2")
    alone = calibrate(mag, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)
    result, _ = align(alone, mag, acc, cfg=cfg.alignment, mag_cfg=cfg.magnetometer, solver=cfg.solver)
    assert "imu.yaml" in result.accel_source
    d = log_so3(np.array(session.truth["R_body_mag"]).T @ result.R)
    assert np.all(np.abs(np.linalg.solve(np.linalg.cholesky(result.cov_R), d)) < 3.0)


def test_alignment_spread_over_20_seeds():
    """The rotation's errors have the spread its covariance claims: sum of 20 chi-square(3)."""
    d2 = []
    for seed in range(20):
        result, _, _, session = _aligned(700 + seed)
        d = log_so3(np.array(session.truth["R_body_mag"]).T @ result.R)
        d2.append(d @ np.linalg.solve(result.cov_R, d))
    assert abs(np.sum(d2) - 60) < 3.5 * np.sqrt(120), np.round(d2, 2)


def test_alignment_from_poses_differing_in_heading_only_is_refused():
    sim = MagSimulateConfig(seed=1, motion="heading_poses", poses=15)
    session = simulate_mag_session(sim)
    cfg = _config()
    mag = _stream("mag", session.t, session.mag)
    acc = _stream("accel", session.t, session.accel, "m/s^2", "level.txt")
    alone = calibrate(mag, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)
    with pytest.raises(ObservabilityError, match=r"level.txt: the rotation R_body_mag.* not determined.*heading"):
        align(alone, mag, acc, cfg=cfg.alignment, mag_cfg=cfg.magnetometer, solver=cfg.solver)


def test_general_structure_is_observable_with_the_dip_factor():
    result, joint, sim, _ = _aligned(9, "general")
    truth = truth_theta(sim)[1]
    z = (joint.theta - truth) / joint.sigma
    assert joint.model.structure == "general" and result.in_T
    assert np.all(np.abs(z) < 3.0), dict(zip(joint.model.names, z.round(2)))


def test_dip_factor_jacobian_matches_numerical():
    rng = np.random.default_rng(3)
    model = TriadModel("symmetric")
    theta = model.pack([0.03, -0.02, 0.04], [1.05, 0.97, 1.02], [0.05, -0.04, 0.02])
    means, a = rng.normal(size=(12, 3)), rng.normal(size=(12, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    free = model.group_mask(["T", "K", "b"])
    factor = DipFactor(1, 2, 3, means, a, rng.uniform(0.5, 2.0, 12), model=model, free=free, fixed=model.identity(),
                       kernel=RowKernel("cauchy", 1.5))
    R, psi = exp_so3(np.array([0.3, -0.2, 0.5])), 1.9
    _, (j_theta, j_rot, j_psi) = factor.evaluate(theta, R, psi)
    f = lambda th: factor.evaluate(th, R, psi, False)[0]  # noqa: E731
    np.testing.assert_allclose(j_theta, numerical_jacobian(f, theta, 1e-7), rtol=1e-5, atol=1e-6)
    g = lambda d: factor.evaluate(theta, R @ exp_so3(d), psi, False)[0]  # noqa: E731
    np.testing.assert_allclose(j_rot, numerical_jacobian(g, np.zeros(3), 1e-7), rtol=1e-5, atol=1e-6)
    h = lambda p: factor.evaluate(theta, R, p[0], False)[0]  # noqa: E731
    np.testing.assert_allclose(j_psi, numerical_jacobian(h, np.array([psi]), 1e-7), rtol=1e-5, atol=1e-6)


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_magnetometer_yaml_documents_every_default():
    raw = yaml.safe_load((ROOT / "configs" / "magnetometer.yaml").read_text())
    assert _flatten(raw) == _flatten(_config().model_dump(mode="json"))


def test_cli_run_on_a_tlog_writes_results_report_and_exports(tmp_path, run_calibgraph):
    from calibgraph.simulation.mag import simulate_from_config

    simulate_from_config({"motion": "poses", "poses": 14, "seed": 12, "outputs": ["tlog"]}, tmp_path / "sim")
    proc = run_calibgraph(["run", "magnetometer", "--input", tmp_path / "sim" / "session.tlog", "--out", tmp_path / "out",
                           "--set", "field_norm={value: 50, units: uT}", "-q"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for line in ("T[0][1]", "K_x [uT per gauss]", "b_z [gauss]", "R_body_mag yaw [deg]", "dip [deg]",
                 "exports: ardupilot.parm, px4.params"):
        assert line in proc.stdout, proc.stdout
    out = tmp_path / "out"
    data = yaml.safe_load((out / "calibration.yaml").read_text())
    mag = data["magnetometer"]
    for key in ("T", "K", "b", "sigma", "residual_rms", "field_norm", "coverage", "R_body_mag", "dip_deg", "units"):
        assert key in mag, key
    assert set(mag["sigma"]) == {"T", "K", "b"} and mag["units"]["raw"] == "gauss"
    assert mag["field_norm"] == {"value": 50.0, "units": "uT"}
    assert abs(mag["dip_deg"] - 60.0) < 3 * mag["dip_sigma_deg"]
    assert data["inputs"][0]["sha256"] and data["config"]["pipeline"] == "magnetometer"
    assert "T K (raw - b)" in data["model"]
    for name in ("report.html", "mag_sphere.svg", "mag_norm_error.svg", "mag_dip.svg", "ardupilot.parm", "px4.params"):
        assert (out / name).is_file(), name
    assert "Autopilot exports" in (out / "report.html").read_text()


def test_three_column_table_without_time(tmp_path):
    """x y z rows (the row number stands in for time): calibrated, no alignment asked for."""
    from calibgraph.runner import InputSpec, run

    session = simulate_mag_session(MagSimulateConfig(seed=17))
    np.savetxt(tmp_path / "xyz.txt", session.mag, header="x y z")
    ctx = run("magnetometer", [InputSpec.parse(f"mag={tmp_path / 'xyz.txt'}")], tmp_path / "out", ["report.plots=false"])
    result = ctx.results["magnetometer"]
    truth = truth_theta(MagSimulateConfig(seed=17))[1]
    assert np.all(np.abs((result.theta - truth) / result.sigma) < 3.0)
    assert "alignment" not in ctx.results and (tmp_path / "out" / "px4.params").is_file()
