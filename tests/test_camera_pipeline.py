"""calibgraph run camera: intrinsics on real target images against OpenCV's own calibration of the
same corners, a stereo rig against its published calibration, the covariance against simulated
truth over seeds (chi-square), a rendered session end to end, the exports read back, bad inputs."""

from __future__ import annotations

import base64
import csv
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from calibgraph.cli import main
from calibgraph.pipelines.camera import CameraConfig
from calibgraph.pipelines.stages import camera_calibration
from calibgraph.pipelines.stages.camera_calibration import View
from calibgraph.simulation.camera import CameraSimulateConfig, simulate_camera
from calibgraph.vision.calibration_files import read_calibrations

DATA = Path(__file__).parent / "data" / "camera"
PINHOLE = DATA / "pinhole_chessboard_sensorscalibration"
FISHEYE = DATA / "fisheye_mono_pr439"
STEREO = DATA / "fisheye_stereo_pr439"


def _run(tmp_path: Path, name: str, *args: str) -> tuple[int, Path]:
    out = tmp_path / name
    return main(["run", "camera", *args, "--out", str(out)]), out


def _corners(out: Path, camera: str = "cam0"):
    """The pipeline's corners.csv as OpenCV's object/image point lists, image by image (used ones)."""
    rows = [r for r in csv.DictReader(line for line in (out / "corners.csv").open() if not line.startswith("#"))
            if r["camera"] == camera and r["used"] == "1"]
    frames: dict[int, list] = {}
    for r in rows:
        frames.setdefault(int(r["frame"]), []).append((int(r["id"]), float(r["u"]), float(r["v"])))
    return [np.array(v) for _, v in sorted(frames.items())]


SVG = "{http://www.w3.org/2000/svg}"
PLOTS = ("reprojection_per_image.svg", "coverage.svg", "residual_vectors.svg", "undistorted.svg")


def _text(root) -> str:
    return " ".join("".join(t.itertext()) for t in root.iter(SVG + "text"))


def _rasters(root) -> list[tuple[float, float, np.ndarray]]:
    """Each embedded PNG of an SVG: its shown width and height and the decoded image."""
    out = []
    for im in root.iter(SVG + "image"):
        href = im.get("href")
        assert href.startswith("data:image/png;base64,")
        pixels = cv2.imdecode(np.frombuffer(base64.b64decode(href.split(",", 1)[1]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert pixels is not None
        out.append((float(im.get("width")), float(im.get("height")), pixels))
    return out


def _check_plots(out: Path, expected: dict[str, list[str]]) -> dict:
    """Each plot is an SVG with a positive-sized <svg> root, inline in report.html (its markup
    itself), holding the given texts (axis labels, legend entries); no PNG, no <img>."""
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "<img" not in page and not list(out.glob("*.png"))
    roots = {}
    for name, texts in expected.items():
        markup = (out / name).read_text(encoding="utf-8")
        root = ET.fromstring(markup)
        assert root.tag == SVG + "svg" and float(root.get("width")) > 100 and float(root.get("height")) > 100, name
        assert markup in page, name
        text = _text(root)
        for t in texts:
            assert t in text, (name, t)
        roots[name] = root
    return roots


def _object_points(ids, cols: int, square: float) -> np.ndarray:
    ids = ids.astype(int)
    return np.column_stack([(ids % cols) * square, (ids // cols) * square, np.zeros(len(ids))])


def test_real_pinhole_images_agree_with_opencv_on_the_same_corners(tmp_path):
    """22 real 1920x1200 images (PJLab-ADG SensorsCalibration), radtan with k3: calibgraph's estimate
    equals cv2.calibrateCamera's on the very corners it found, within a tenth of its sigmas, with the
    same RMS, and its sigmas equal OpenCV's stdDeviationsIntrinsics within 1 %."""
    code, out = _run(tmp_path, "pin", "--input", str(PINHOLE), "--set", "target.cols=15", "--set", "target.rows=17",
                     "--set", "target.square_m=0.05", "--set", "camera.k3=true", "--set", "report.plots=false",
                     "--set", "solver.compare_opencv=false")
    assert code == 0
    assert not list(out.glob("*.svg")) and not list(out.glob("*.png")) and not (out / "report.html").exists()
    cam = yaml.safe_load((out / "calibration.yaml").read_text())["camera"]
    assert cam["images_used"] == 22 and cam["images_rejected"] == 0
    views = _corners(out)
    obj = [_object_points(v[:, 0], 15, 0.05).astype(np.float32) for v in views]
    img = [v[:, 1:].astype(np.float32) for v in views]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, *_rest, std, _, _ = cv2.calibrateCameraExtended(obj, img, (1920, 1200), None, None, flags=0,
                                                                 criteria=crit)
    ours = np.array([cam["fx"], cam["fy"], cam["cx"], cam["cy"], *cam["distortion"]])
    sigma = np.array([cam["sigma"][k] for k in ("fx", "fy", "cx", "cy")] + cam["sigma"]["distortion"])
    theirs = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist.ravel()[:5]])
    assert np.all(np.abs(ours - theirs) < 0.1 * sigma)
    assert cam["rms_px"] == pytest.approx(rms, rel=1e-3)
    np.testing.assert_allclose(sigma, std.ravel()[:9], rtol=0.01)
    assert 1000 < cam["fx"] < 1100  # a 1920-wide camera of about 85 degrees: not a degenerate solution


def test_real_fisheye_images_agree_with_opencv_and_the_published_calibration(tmp_path):
    """24 real fisheye images (ROS image_pipeline PR #439), equidistant: the same as cv2.fisheye.calibrate
    on the same corners, and the published fx, fy, cx, cy (ost.yaml) within 1.5 px."""
    code, out = _run(tmp_path, "fish", "--input", str(FISHEYE), "--set", "target.cols=6", "--set", "target.rows=8",
                     "--set", "target.square_m=0.04", "--set", "camera.model=equidistant",
                     "--set", "solver.compare_opencv=false")
    assert code == 0
    cal = yaml.safe_load((out / "calibration.yaml").read_text())["camera"]
    views = _corners(out)
    obj = [_object_points(v[:, 0], 6, 0.04).reshape(-1, 1, 3) for v in views]
    img = [v[:, 1:].reshape(-1, 1, 2) for v in views]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, D, _, _ = cv2.fisheye.calibrate(obj, img, (800, 503), None, None,
                                            flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW,
                                            criteria=crit)
    ours = np.array([cal["fx"], cal["fy"], cal["cx"], cal["cy"], *cal["distortion"]])
    sigma = np.array([cal["sigma"][k] for k in ("fx", "fy", "cx", "cy")] + cal["sigma"]["distortion"])
    theirs = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *D.ravel()])
    assert np.all(np.abs(ours - theirs) < 0.1 * sigma)
    assert cal["rms_px"] <= rms * 1.001
    published = yaml.safe_load((FISHEYE / "ost.yaml").read_text())["camera_matrix"]["data"]
    np.testing.assert_allclose(ours[:4], [published[0], published[4], published[2], published[5]], atol=1.5)
    for name in ("report.html", *PLOTS):
        assert (out / name).stat().st_size > 1000
    roots = _check_plots(out, {
        "reprojection_per_image.svg": ["image (in time order) [index]", "reprojection RMS [px]", "cam0 used",
                                       "overall RMS", f"({cal['rms_px']:.3f} px)", "Reprojection error per image"],
        "coverage.svg": ["u [px]", "v [px]", "corners per cell", "cam0: target corners over the image (1152 corners)"],
        "residual_vectors.svg": ["u [px]", "v [px]", "|residual| [px]", "cam0: residuals (model − measured)", "arrows"],
        "undistorted.svg": ["u [px]", "v [px]", "cam0: as recorded", "cam0: undistorted with the calibration (equidistant)"],
    })
    # the x tick labels (centred numbers) are whole image indices; no rejected image, no "rejected" entry
    per_image = roots["reprojection_per_image.svg"]
    xticks = [t for t in per_image.iter(SVG + "text") if t.get("text-anchor") == "middle"
              and re.fullmatch(r"[\d.−]+", "".join(t.itertext()))]
    assert len(xticks) >= 4 and all(re.fullmatch(r"\d+", "".join(t.itertext())) for t in xticks)
    assert "rejected" not in _text(per_image)
    # the heat map: one embedded PNG shown at the image's aspect (800 x 503), its pixels the ones shown
    (shown_w, shown_h, heat), = [r for r in _rasters(roots["coverage.svg"]) if r[0] > 100]
    assert shown_w / shown_h == pytest.approx(800 / 503, rel=0.01)
    assert heat.shape[:2] == (round(shown_h), round(shown_w)) and heat.ndim == 3
    assert len(np.unique(heat.reshape(-1, 3), axis=0)) > 5  # coloured cells, not one colour
    # the camera image, as recorded and undistorted: grayscale, downscaled from 800 x 503 to what is shown
    images = _rasters(roots["undistorted.svg"])
    assert len(images) == 2
    for w, h, pixels in images:
        assert pixels.ndim == 2 and 200 < pixels.shape[1] <= 800 and pixels.shape[1] <= round(w) + 1
        assert w / h == pytest.approx(800 / 503, rel=0.01) and pixels.shape[1] / pixels.shape[0] == pytest.approx(800 / 503, rel=0.02)
        assert pixels.std() > 20  # a picture, not a blank
    # the exports, read back by OpenCV and by calibgraph's Kalibr and ROS readers
    fs = cv2.FileStorage(str(out / "cam0_opencv.yaml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("camera_matrix").mat()[0, 0], cal["fx"], rtol=1e-9)
    np.testing.assert_allclose(fs.getNode("distortion_coefficients").mat().ravel(), cal["distortion"], rtol=1e-9)
    fs.release()
    for name in ("camchain.yaml", "cam0_camera_info.yaml"):
        back = read_calibrations([out / name])[0].camera
        assert back.model == "equidistant"
        np.testing.assert_allclose(back.intrinsics, ours, rtol=1e-9)


def test_real_stereo_rig_against_its_published_extrinsics(tmp_path):
    """15 real fisheye stereo pairs: both cameras and T_cam1_cam0 in one graph. The published stereo
    calibration (left.yaml / right.yaml of the same PR, on 46 pairs) has a 1.165 degree rotation and a
    baseline along -x; ours agrees in direction within 1.5 degrees and in rotation within 0.6 degrees
    (the subset's own OpenCV stereo calibration is 0.56 degrees from the published one)."""
    code, out = _run(tmp_path, "st", "--input", str(STEREO), "--set", "target.cols=6", "--set", "target.rows=8",
                     "--set", "target.square_m=0.039", "--set", "camera.model=equidistant",
                     "--set", "report.plots=false")
    assert code == 0
    cams = yaml.safe_load((out / "calibration.yaml").read_text())["cameras"]
    assert [c["name"] for c in cams] == ["cam0", "cam1"]
    T = np.array(cams[1]["T_cam_cam0"])
    left = yaml.safe_load((STEREO / "left.yaml").read_text())
    right = yaml.safe_load((STEREO / "right.yaml").read_text())
    R1 = np.array(left["rectification_matrix"]["data"]).reshape(3, 3)
    R2 = np.array(right["rectification_matrix"]["data"]).reshape(3, 3)
    P2 = np.array(right["projection_matrix"]["data"]).reshape(3, 4)
    R_pub = R2.T @ R1  # cam1 <- cam0, from the rectifications
    t_pub = R2.T @ np.array([P2[0, 3] / P2[0, 0], 0.0, 0.0])
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(T[:3, :3] @ R_pub.T)[0]))
    assert angle < 0.6
    direction = np.degrees(np.arccos(T[:3, 3] @ t_pub / np.linalg.norm(T[:3, 3]) / np.linalg.norm(t_pub)))
    assert direction < 1.5
    assert cams[1]["rotation_sigma_deg"] < 0.2 and cams[1]["translation_sigma_m"] < 0.002


def _simulated_views(seed: int, model: str, intrinsics, noise_px: float):
    """Views from the simulator's geometry and its own projection (independent of calibgraph's), with
    white pixel noise: the sigma check needs noise whose distribution is known."""
    cfg = CameraSimulateConfig.model_validate({
        "seed": seed, "duration_s": 8.0, "target": {"kind": "chessboard", "cols": 8, "rows": 6, "square_m": 0.04},
        "camera": {"model": model, "intrinsics": list(intrinsics)}})
    s = simulate_camera(cfg)
    rng = np.random.default_rng(seed + 1000)
    views = []
    for k in range(0, len(s.frame_t_imu), 6):
        uv, ok = s.corners(0, k)
        if ok.sum() < 20:
            continue
        ids = np.flatnonzero(ok)
        views.append(View(0, k, float(s.frame_t_imu[k]), ids, uv[ok] + rng.normal(scale=noise_px, size=(len(ids), 2))))
    return s, views


@pytest.mark.parametrize("model, intrinsics", [
    ("radtan", [458.0, 457.0, 321.5, 242.0, -0.28, 0.074, 0.0002, -0.0001]),
    ("equidistant", [300.0, 301.0, 318.0, 243.0, -0.01, 0.02, -0.004, 0.001]),
])
def test_covariance_matches_the_scatter_over_seeds(model, intrinsics):
    """Over 12 simulated sessions the normalised errors d^2 = e^T C^-1 e of the intrinsics have a mean
    near their dimension n (chi-square with n dof: the mean of 12 lies within n ± 3 sqrt(2n/12))."""
    cfg = CameraConfig.model_validate({"pipeline": "camera", "camera": {"model": model},
                                       "solver": {"robust": {"kernel": "none"}}})
    d2 = []
    for seed in range(12):
        s, views = _simulated_views(seed, model, intrinsics, 0.3)
        cal = camera_calibration.calibrate(views, ["cam0"], [(640, 480)], s.layout.points, cfg, 0.05)
        cam = cal.cameras[0]
        err = cam.model.intrinsics - np.asarray(intrinsics)
        d2.append(float(err @ np.linalg.solve(cam.covariance, err)))
        assert cal.sigma_px == pytest.approx(0.3, rel=0.1)
    n = len(intrinsics)
    assert abs(np.mean(d2) - n) < 3 * np.sqrt(2 * n / len(d2)), d2


def test_double_sphere_reproduces_the_lens_and_says_its_parameters_are_entangled():
    """The double sphere's fx, xi and alpha nearly trade off against one another over the angles a
    target covers (noise-free corners fit to under 0.01 px at other values than the truth): the pipeline
    fits the corners and reports the entanglement (the largest correlation among the intrinsics, over
    0.99, and a warning) instead of pretending each parameter is known."""
    intrinsics = np.array([210.0, 211.0, 320.5, 239.5, -0.2, 0.6])
    cfg = CameraConfig.model_validate({"pipeline": "camera", "camera": {"model": "double_sphere"}})
    s, views = _simulated_views(0, "double_sphere", intrinsics, 0.0)
    cal = camera_calibration.calibrate(views, ["cam0"], [(640, 480)], s.layout.points, cfg, 0.05)
    cam = cal.cameras[0]
    assert cam.rms_px < 0.01  # every corner reproduced
    name, value = cam.max_correlation
    assert abs(value) > 0.99 and "fx" in name


def test_rendered_session_end_to_end(tmp_path):
    """A rendered AprilGrid session (the simulator's EuRoC folder and Kalibr target file): corners
    detected in the images, fx and fy within 0.1 % of the truth and cx, cy within 0.5 px (detection
    errors are not white: blur and sub-pixel bias of 0.05 px move cy by about 0.25 px, about 3 of the
    sigmas, so the sigmas are not the yardstick here)."""
    sim = tmp_path / "sim"
    assert main(["simulate", "simulate_camera", "--set", "duration_s=5", "--out", str(sim)]) == 0
    truth = yaml.safe_load((sim / "truth.yaml").read_text())["cameras"][0]["intrinsics"]
    code, out = _run(tmp_path, "out", "--input", str(sim / "mav0"), "--set", f"target.kalibr_yaml={sim / 'target.yaml'}",
                     "--set", "report.plots=false")
    assert code == 0
    cam = yaml.safe_load((out / "calibration.yaml").read_text())["camera"]
    np.testing.assert_allclose([cam["fx"], cam["fy"]], truth[:2], rtol=1e-3)
    np.testing.assert_allclose([cam["cx"], cam["cy"]], truth[2:4], atol=0.5)
    np.testing.assert_allclose(cam["distortion"][:2], truth[4:6], atol=2e-3)
    assert cam["rms_px"] < 0.3


def test_no_target_found_is_an_error_and_nothing_is_written(tmp_path, capsys):
    """EuRoC frames (no board of this size in view): one line, exit 3, no output folder."""
    euroc = Path(__file__).parent / "data" / "euroc_micro" / "mav0"
    code, out = _run(tmp_path, "none", "--input", str(euroc), "--set", "target.cols=13", "--set", "target.rows=11",
                     "--set", "input.cameras=[0]")
    assert code == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert "the target was found in 0 image(s)" in err[-1] and "target.cols and target.rows" in err[-1]
    assert not out.exists()


def test_bad_target_config_says_what_to_give(tmp_path, capsys):
    code, out = _run(tmp_path, "bad", "--input", str(FISHEYE), "--set", "target.type=charuco")
    assert code != 0
    assert "target.marker_m" in capsys.readouterr().err
    assert not out.exists()
