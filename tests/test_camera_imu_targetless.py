"""camera_imu with ``target.type: none``: the camera-IMU rotation and time offset from camera
attitudes and the gyro, recovered within their sigmas on simulated sessions; a rendered room
through structure from motion end to end; the EuRoC excerpt (hardly moving) refused.

The accuracy tests take the simulator's IMU and its true camera attitudes (its own motion model) in
a world frame of their own, each attitude turned by white noise of 0.05 deg per axis (SfM's error:
independent image to image), so they test the rotation graph apart from structure from motion.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest
import yaml

from calibgraph.pipelines.camera_imu import CameraImuConfig
from calibgraph.pipelines.stages import camera_imu_rotation as rot
from calibgraph.pipelines.stages.camera_imu_data import ImuData
from calibgraph.simulation.camera import CameraSimulateConfig, simulate_camera, simulate_camera_from_config
from calibgraph.vision.calibration_files import read_calibrations
from helpers import check_no_plots, check_report_svgs  # noqa: E402 (tests/ is on the path)

ATTITUDE_SIGMA_DEG = 0.05
EUROC = Path(__file__).parent / "data" / "euroc_micro" / "mav0"


def _session(seed: int, offset: float, duration: float = 6.0):
    cfg = CameraSimulateConfig.model_validate({"seed": seed, "duration_s": duration, "time_offset_s": offset})
    s = simulate_camera(cfg)
    rng = np.random.default_rng(500 + seed)
    t_cam = (s.frame_ns - cfg.start_ns) * 1e-9
    R_ct, _ = s.T_cam_target(0, s.frame_t_imu)
    world = gtsam.Rot3.Expmap(rng.normal(size=3)).matrix()  # SfM's world is its own
    noise = [gtsam.Rot3.Expmap(rng.normal(size=3) * np.radians(ATTITUDE_SIGMA_DEG)).matrix() for _ in t_cam]
    R_cw = np.array([n @ R @ world for n, R in zip(noise, R_ct)])
    i = cfg.imu
    imu = ImuData(s.imu_t, s.accel, s.gyro, cfg.gravity, i.accel_noise_density, i.gyro_noise_density,
                  i.accel_random_walk, i.gyro_random_walk, "simulator", "none")
    return s, rot.Attitudes(t_cam, R_cw, np.arange(len(t_cam)), "truth + noise"), imu


def _config(**targetless) -> CameraImuConfig:
    return CameraImuConfig.model_validate({"pipeline": "camera_imu", "target": {"type": "none"},
                                           "targetless": targetless})


@pytest.mark.parametrize("seed,offset", [(1, 0.0125), (1, -0.0125), (2, 0.008), (2, -0.008)])
def test_rotation_and_offset_within_their_sigmas(seed, offset):
    s, att, imu = _session(seed, offset)
    cfg = _config()
    start = rot.initialise(att, imu, cfg)
    assert abs(start.time_offset - offset) < 2e-3  # the cross-correlation's start value
    sol = rot.solve(att, start, imu, cfg)
    # error in the estimate's tangent (GTSAM right perturbation of R_cam_imu), against its covariance
    R_true = s.cameras[0].T_cam_imu[:3, :3]
    err = gtsam.Rot3.Logmap(gtsam.Rot3(sol.R_cam_imu).between(gtsam.Rot3(R_true)))
    sigma = np.sqrt(np.diag(sol.R_cam_imu_cov))
    assert np.all(np.abs(err) < 3 * sigma), (np.degrees(err), np.degrees(sigma))
    assert float(err @ np.linalg.solve(sol.R_cam_imu_cov, err)) < 16.3  # 3 dof, p = 0.001
    assert np.degrees(sigma).max() < 0.1
    assert abs(sol.time_offset - offset) < 1e-3
    assert abs(sol.time_offset - offset) < 3 * sol.time_offset_sigma
    assert sol.time_offset_sigma < 3e-4
    # the residuals say what the attitudes' noise was: per image 0.05 deg, lag-one correlation -1/2
    assert sol.image_sigma_deg == pytest.approx(ATTITUDE_SIGMA_DEG, rel=0.2)
    assert sol.lag1_correlation == pytest.approx(-0.5, abs=0.1)


def test_random_walk_bias_agrees_with_the_constant_one():
    s, att, imu = _session(3, 0.02)
    const = rot.solve(att, rot.initialise(att, imu, _config()), imu, _config())
    cfg = _config(gyro_bias="random_walk")
    walk = rot.solve(att, rot.initialise(att, imu, cfg), imu, cfg)
    assert walk.gyro_bias.shape == (len(walk.pairs), 3)
    d = gtsam.Rot3.Logmap(gtsam.Rot3(walk.R_cam_imu).between(gtsam.Rot3(const.R_cam_imu)))
    assert np.degrees(np.linalg.norm(d)) < 0.5 * walk.rotation_sigma_deg
    assert abs(walk.time_offset - const.time_offset) < 0.5 * walk.time_offset_sigma
    assert abs(walk.time_offset - 0.02) < 3 * walk.time_offset_sigma
    # the bias: the simulator's start value (its random walk over 6 s is ~5e-5 rad/s)
    np.testing.assert_allclose(walk.gyro_bias.mean(axis=0), s.gyro_bias.mean(axis=0), atol=1e-3)


def test_uncorrected_sigmas_are_the_marginals():
    """correlation_correction: false gives the graph's marginal covariance, larger here (the
    attitude errors telescope along consecutive pairs)."""
    _, att, imu = _session(1, 0.0125)
    cfg = _config(correlation_correction=False)
    sol = rot.solve(att, rot.initialise(att, imu, cfg), imu, cfg)
    np.testing.assert_allclose(sol.R_bc_cov, sol.naive_cov[:3, :3], rtol=1e-12)
    corrected = rot.solve(att, rot.initialise(att, imu, _config()), imu, _config())
    assert corrected.time_offset_sigma < 0.6 * sol.time_offset_sigma


def _run(args, cwd):
    return subprocess.run([sys.executable, "-m", "calibgraph", "run", "camera_imu", *args], capture_output=True,
                          text=True, cwd=cwd, env={**os.environ, "MPLBACKEND": "Agg"})


def test_refuses_the_euroc_excerpt(tmp_path):
    euroc = EUROC
    out = tmp_path / "out"
    proc = _run(["--input", str(euroc), "--set", "target.type=none", "--out", str(out)], tmp_path)
    assert proc.returncode == 3, proc.stderr[-2000:]  # ObservabilityError
    errors = [line for line in proc.stderr.splitlines() if line.startswith("calibgraph: error:")]
    assert len(errors) == 1 and "does not excite the camera-IMU calibration" in errors[0], proc.stderr[-2000:]
    assert not out.exists()


def test_run_on_a_rendered_room(tmp_path):
    """The command on the simulator's textured room (no target): SfM, correlation, rotation graph."""
    session = tmp_path / "session"
    offset = -0.011
    # small: 3 s at 15 Hz, 320x240 (SfM ~30 s); the rig moved 0.3 m so that SfM finds its initial pair
    camera = {"rate_hz": 15.0, "width": 320, "height": 240,
              "intrinsics": [229.0, 228.5, 160.5, 120.75, -0.28, 0.074, 0.0002, -0.0001]}
    cfg = CameraSimulateConfig.model_validate({"seed": 5, "duration_s": 3.0, "time_offset_s": offset, "scene": "room",
                                               "camera": camera,
                                               "motion": {"look_aways": 0, "translation_m": (0.35, 0.3, 0.25)}})
    simulate_camera_from_config(cfg, session)
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    out = tmp_path / "out"
    proc = _run(["--input", str(session / "mav0"), "--set", "target.type=none",
                 "--prior", f"camera={session / 'camchain-imucam.yaml'}", "--out", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = yaml.safe_load((out / "calibration.yaml").read_text())["camera_imu"]
    assert result["method"] == "targetless" and result["T_cam_imu"] is None
    assert result["translation"] == rot.TRANSLATION_NOTE
    R_true = np.asarray(truth["T_cam_imu"])[:3, :3]
    err = gtsam.Rot3.Logmap(gtsam.Rot3(np.asarray(result["R_cam_imu"])).between(gtsam.Rot3(R_true)))
    assert np.degrees(np.linalg.norm(err)) < 0.3, (np.degrees(err), result["rotation_sigma_deg"])
    assert abs(result["time_offset_s"] - truth["time_offset_s"]) < 2e-3
    # and within the reported sigmas (measured: 0.047 deg against 0.081, 0.008 ms against 0.12 ms)
    assert np.degrees(np.linalg.norm(err)) < 3 * result["rotation_sigma_deg"]
    assert abs(result["time_offset_s"] - truth["time_offset_s"]) < 3 * result["time_offset_sigma_s"]
    assert not (out / "camchain-imucam.yaml").exists()  # it would need the translation
    cal = read_calibrations([out / "calibration.yaml"])[0]  # readable back: intrinsics and offset, no T_cam_imu
    assert cal.T_cam_imu is None and cal.time_offset_s == pytest.approx(result["time_offset_s"], abs=1e-12)
    assert (out / "camchain.yaml").is_file()
    ms = result["time_offset_s"] * 1e3
    check_report_svgs(out, {
        "rotation_rates.svg": ("ω_x [deg/s]", "ω_y [deg/s]", "ω_z [deg/s]", "IMU time since the first image [s]",
                               "gyro − bias", "camera (SfM),", "in the IMU frame",
                               f"Rotation rates after alignment (time offset {ms:+.2f} ms)"),
        "rotation_residuals.svg": ("camera time since the first image [s]", "rotation residual [deg]", "±3 sigma",
                                   "Camera against gyro rotation per pair of images",
                                   f"sigma {result['rotation_measurement']['sigma_deg']:.4f} deg"),
        "time_offset_correlation.svg": ("time offset τ [ms] (t_imu = t_cam + τ)", "correlation of |ω| [1]",
                                        "correlation", "start ", f"estimate {ms:+.2f} ms"),
    })
    quiet = tmp_path / "quiet"  # the same run without plots
    proc = _run(["--input", str(session / "mav0"), "--set", "target.type=none", "--set", "report.plots=false",
                 "--prior", f"camera={session / 'camchain-imucam.yaml'}", "--out", str(quiet)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    check_no_plots(quiet)
