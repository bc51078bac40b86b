"""camera_imu: the extrinsics and time offset recovered from simulated sessions within the reported
sigmas, the whole command on a rendered session, and a refusal on a recording that hardly turns.

The simulator (calibgraph.simulation.camera) has its own motion, IMU and camera models. The accuracy
tests take its session's IMU and its exact corner projections with white pixel noise (rendering
and corner detection cost ~0.3 s an image; they are exercised end to end once, on a short session).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest
import yaml

from calibgraph.pipelines.camera_imu import CameraImuConfig
from calibgraph.pipelines.stages import camera_imu_graph, camera_imu_init
from calibgraph.pipelines.stages.camera_calibration import View
from calibgraph.pipelines.stages.camera_imu_data import ImuData
from calibgraph.simulation.camera import CameraSimulateConfig, simulate_camera, simulate_camera_from_config
from calibgraph.vision.calibration_files import read_calibrations
from calibgraph.vision.camera_model import CameraModel
from helpers import check_no_plots, check_report_svgs  # noqa: E402 (tests/ is on the path)

EUROC = Path(__file__).parent / "data" / "euroc_micro"
TARGET = {"kind": "chessboard", "cols": 7, "rows": 5, "square_m": 0.04}
PIXEL_SIGMA = 0.15


def _session(seed: int, offset: float, duration: float = 6.0, line_delay: float = 0.0):
    cfg = CameraSimulateConfig.model_validate({"seed": seed, "duration_s": duration, "time_offset_s": offset,
                                               "target": TARGET, "motion": {"look_aways": 0},
                                               "camera": {"line_delay_s": line_delay}})
    s = simulate_camera(cfg)
    rng = np.random.default_rng(1000 + seed)
    t_cam = (s.frame_ns - cfg.start_ns) * 1e-9
    views = []
    for k in range(len(t_cam)):
        uv, ok = s.corners(0, k)
        ids = np.flatnonzero(ok)
        if len(ids) >= 8:
            views.append(View(0, k, float(t_cam[k]), ids, uv[ids] + rng.normal(size=(len(ids), 2)) * PIXEL_SIGMA))
    i = cfg.imu
    imu = ImuData(s.imu_t, s.accel, s.gyro, cfg.gravity, i.accel_noise_density, i.gyro_noise_density,
                  i.accel_random_walk, i.gyro_random_walk, "simulator", "none")
    c = s.cameras[0]
    return s, views, imu, CameraModel(c.model, c.width, c.height, np.asarray(c.intrinsics)), 1.0 / cfg.camera.rate_hz


@pytest.mark.parametrize("seed,offset", [(1, 0.0125), (2, -0.008)])
def test_extrinsics_and_offset_within_their_sigmas(seed, offset):
    s, views, imu, camera, period = _session(seed, offset)
    cfg = CameraImuConfig.model_validate({"pipeline": "camera_imu"})
    start = camera_imu_init.initialise(views, camera, s.layout.points, imu, period, cfg)
    assert abs(start.time_offset - offset) < 2e-3  # the cross-correlation's start value
    sol = camera_imu_graph.solve(start, imu, camera, s.layout.points, cfg, None)
    assert sol.sigma_px == pytest.approx(PIXEL_SIGMA, rel=0.1)
    # error in the estimate's tangent (GTSAM right perturbation of cam_T_imu), against its covariance
    err = gtsam.Pose3.Logmap(gtsam.Pose3(sol.T_cam_imu).inverse().compose(gtsam.Pose3(s.cameras[0].T_cam_imu)))
    sigma = sol.cam_imu_sigma
    assert np.all(np.abs(err) < 3 * sigma), (err, sigma)
    assert np.degrees(sigma[:3]).max() < 0.05 and sigma[3:].max() < 1e-3  # and the sigmas are small
    chi2 = float(err @ np.linalg.solve(sol.cam_imu_cov, err))
    assert chi2 < 22.5  # 6 dof, p = 0.001
    assert abs(sol.time_offset - offset) < 1e-3
    assert abs(sol.time_offset - offset) < 3 * sol.time_offset_sigma


def test_rolling_shutter_line_delay_within_its_sigma():
    """A rolling shutter reading a row every 30 us (14 ms for the image): with ``line_delay.estimate`` the
    line delay, the offset and the extrinsics come out within 3 sigma; left out (a global shutter assumed),
    the offset absorbs half the read-out time and the rotation is off by more."""
    line = 3.0e-5
    s, views, imu, camera, period = _session(3, 0.010, line_delay=line)
    truth = gtsam.Pose3(s.cameras[0].T_cam_imu)
    cfg = CameraImuConfig.model_validate({"pipeline": "camera_imu", "line_delay": {"estimate": True},
                                          "solver": {"intrinsics": "fixed"}})
    start = camera_imu_init.initialise(views, camera, s.layout.points, imu, period, cfg)
    sol = camera_imu_graph.solve(start, imu, camera, s.layout.points, cfg, None)
    assert abs(sol.line_delay - line) < 3 * sol.line_delay_sigma and sol.line_delay_sigma < 0.1 * line
    assert abs(sol.time_offset - 0.010) < 3 * sol.time_offset_sigma
    err = gtsam.Pose3.Logmap(gtsam.Pose3(sol.T_cam_imu).inverse().compose(truth))
    assert np.all(np.abs(err) < 3 * sol.cam_imu_sigma), (err, sol.cam_imu_sigma)
    plain = CameraImuConfig.model_validate({"pipeline": "camera_imu", "solver": {"intrinsics": "fixed"}})
    sol0 = camera_imu_graph.solve(camera_imu_init.initialise(views, camera, s.layout.points, imu, period, plain),
                                  imu, camera, s.layout.points, plain, None)
    assert sol0.line_delay is None
    assert abs(sol0.time_offset - 0.010) > 10 * sol0.time_offset_sigma  # the model without it is wrong


def test_run_on_a_rendered_session(tmp_path):
    """The command, from the simulator's EuRoC folder: images rendered, corners detected, intrinsics
    from the simulator's Kalibr camchain; Kalibr's camchain-imucam read back."""
    session = tmp_path / "session"
    cfg = CameraSimulateConfig.model_validate({"seed": 4, "duration_s": 4.0, "time_offset_s": -0.015,
                                               "target": TARGET, "motion": {"look_aways": 0},
                                               "camera": {"rate_hz": 15.0}})
    simulate_camera_from_config(cfg, session)
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "calibgraph", "run", "camera_imu", "--input", str(session / "mav0"),
                           "--set", f"target.kalibr_yaml={session / 'target.yaml'}",
                           "--prior", f"camera={session / 'camchain-imucam.yaml'}", "--out", str(out)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = yaml.safe_load((out / "calibration.yaml").read_text())["camera_imu"]
    T_true = np.asarray(truth["T_cam_imu"])
    T = np.asarray(result["T_cam_imu"])
    err = gtsam.Pose3.Logmap(gtsam.Pose3(T).inverse().compose(gtsam.Pose3(T_true)))
    # detected corners are not white noise (blur, sub-pixel bias): millimetres and hundredths of a degree
    assert np.degrees(np.linalg.norm(err[:3])) < 0.1
    assert np.linalg.norm(err[3:]) < 2e-3
    assert abs(result["time_offset_s"] - truth["time_offset_s"]) < 1e-3
    kalibr = read_calibrations([out / "camchain-imucam.yaml"])[0]
    np.testing.assert_allclose(kalibr.T_cam_imu, T, atol=1e-9)
    assert kalibr.time_offset_s == pytest.approx(result["time_offset_s"], abs=1e-12)
    ms = result["time_offset_s"] * 1e3
    check_report_svgs(out, {
        "rotation_rates.svg": ("ω_x [deg/s]", "ω_y [deg/s]", "ω_z [deg/s]", "IMU time since the first keyframe [s]",
                               "gyro − bias", "camera (PnP),", "in the IMU frame",
                               f"Rotation rates after alignment (time offset {ms:+.2f} ms)"),
        "reprojection.svg": ("IMU time since the first keyframe [s]", "reprojection RMS [px]", "u residual [px]",
                             "v residual [px]", "3 sigma", "corners (", "Reprojection error per image",
                             "Residuals (model − measured)"),
        "trajectory.svg": ("world y [m]", "world x [m]", "IMU", "target corners", "position − first [m]",
                           "IMU time since the first keyframe [s]", "Estimated trajectory (world z down along gravity)"),
        "time_offset_correlation.svg": ("time offset τ [ms] (t_imu = t_cam + τ)", "correlation of |ω| [1]",
                                        "correlation", "start ", f"estimate {ms:+.2f} ms"),
    })
    quiet = tmp_path / "quiet"  # the same run without plots
    proc = subprocess.run([sys.executable, "-m", "calibgraph", "run", "camera_imu", "--input", str(session / "mav0"),
                           "--set", f"target.kalibr_yaml={session / 'target.yaml'}", "--set", "report.plots=false",
                           "--prior", f"camera={session / 'camchain-imucam.yaml'}", "--out", str(quiet)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    check_no_plots(quiet)


def test_refuses_a_recording_that_hardly_turns(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "calibgraph", "run", "camera_imu", "--input", str(EUROC),
                           "--out", str(out)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 3  # ObservabilityError
    errors = [line for line in proc.stderr.splitlines() if line.startswith("calibgraph: error:")]
    assert len(errors) == 1 and "does not excite the camera-IMU calibration" in errors[0]
    assert not out.exists() and not list(tmp_path.glob(".out*"))
