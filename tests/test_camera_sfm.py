"""calibgraph run camera --set target.type=none: intrinsics by structure from motion (pycolmap) on a
rendered room against the simulator's truth (intrinsics and camera rotations), COLMAP's own camera
models against calibgraph's (the 0.5 px pixel-centre shift), and the refusals: the EuRoC excerpt
(the camera hardly moves), the double-sphere model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
import pytest
import yaml

from calibgraph.cli import main
from calibgraph.simulation.camera import CameraSimulateConfig, simulate_camera, simulate_camera_from_config
from calibgraph.vision.camera_model import CameraModel
from calibgraph.vision.sfm import from_colmap, to_colmap_params

EUROC = Path(__file__).parent / "data" / "euroc_micro" / "mav0"
ROOM = {"scene": "room", "duration_s": 4.2, "seed": 0, "camera": {"rate_hz": 10.0}}  # 41 frames, 640x480 radtan


@pytest.mark.parametrize("model,k", [
    ("pinhole", [455.0, 456.0, 320.2, 239.7]),
    ("radtan", [458.0, 457.0, 321.5, 242.0, -0.28, 0.074, 0.0002, -0.0001]),
    ("equidistant", [380.0, 381.0, 320.0, 240.0, -0.02, 0.003, -0.001, 0.0002]),
])
def test_colmap_models_are_calibgraphs_with_the_pixel_centre_shift(model, k):
    """COLMAP's PINHOLE / OPENCV / OPENCV_FISHEYE projection of the same points equals calibgraph's
    plus 0.5 px (COLMAP's upper-left pixel centre is at (0.5, 0.5))."""
    cam = CameraModel(model, 640, 480, np.array(k))
    colmap = pycolmap.Camera.create_from_model_name(1, {"pinhole": "PINHOLE", "radtan": "OPENCV",
                                                        "equidistant": "OPENCV_FISHEYE"}[model], 400.0, 640, 480)
    colmap.params = to_colmap_params(cam)
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.5, 0.5, (200, 2)), rng.uniform(1.0, 3.0, 200)])
    ours, ok = cam.project(P)
    theirs = colmap.img_from_cam(P)
    assert ok.all()
    np.testing.assert_allclose(theirs, ours + 0.5, atol=1e-9)
    np.testing.assert_allclose(from_colmap(colmap.model.name, colmap.params, 640, 480).intrinsics, k, atol=1e-12)


@pytest.fixture(scope="module")
def room_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("sfm")
    sim = base / "room"
    simulate_camera_from_config(ROOM, sim)
    out = base / "out"
    code = main(["run", "camera", "--input", str(sim / "mav0"), "--set", "target.type=none", "--set",
                 "report.plots=false", "--out", str(out)])
    return code, out, yaml.safe_load((sim / "truth.yaml").read_text())


def test_sfm_map_is_an_svg_to_scale_with_units_and_legend():
    """sfm_map.svg: the points and camera centres from above (x-z) on equal-aspect axes, labelled
    with units, the legend beside the axes; the points thinned to at most about 5000."""
    import xml.etree.ElementTree as ET
    from types import SimpleNamespace

    from calibgraph.pipelines.stages.camera_sfm import SfmCamera, figure_sfm_map

    rng = np.random.default_rng(0)
    points = rng.uniform([-150, -5, -30], [90, 5, 180], (12000, 3))
    centres = np.column_stack([np.linspace(-2, 2, 41), np.zeros(41), np.linspace(-6, 5, 41)])
    result = SimpleNamespace(points=points, c_w=centres, registered=41, tried=41)
    fig = figure_sfm_map([SfmCamera("cam0", result, "start")])
    (ax,) = fig.axes
    assert ax.equal and ax.xlabel == "x [SfM units, arbitrary scale]" and ax.ylabel == "z [SfM units]"
    (x0, x1), (y0, y1) = ax.limits()
    assert (x1 - x0) / ax.box[2] == pytest.approx((y1 - y0) / ax.box[3])  # to scale
    assert len(ax.series[0].x) <= 6000
    lx = ax.legend_box()
    assert lx[0] > ax.box[0] + ax.box[2] and lx[0] + lx[2] <= fig.width  # beside the axes, inside the figure
    root = ET.fromstring(fig.svg())
    assert root.tag == "{http://www.w3.org/2000/svg}svg" and float(root.get("width")) > 100
    text = " ".join("".join(t.itertext()) for t in root.iter("{http://www.w3.org/2000/svg}text"))
    for t in ("x [SfM units, arbitrary scale]", "z [SfM units]", "points", "camera centres",
              "cam0: 41 of 41 images, 12000 points"):
        assert t in text


def test_room_session_recovers_the_intrinsics(room_run):
    """41 rendered frames of a textured room, no target, the start fx = fy = 1.2 x 640 (25 % off):
    fx, fy within 1 % and cx, cy within 3 px of the truth, and within 5 of their own sigmas."""
    code, out, truth = room_run
    assert code == 0
    assert not list(out.glob("*.svg")) and not list(out.glob("*.png")) and not (out / "report.html").exists()
    cam = yaml.safe_load((out / "calibration.yaml").read_text())["camera"]
    k = truth["cameras"][0]["intrinsics"]
    assert cam["method"] == "sfm" and cam["model"] == "radtan"
    assert abs(cam["fx"] / k[0] - 1) < 0.01 and abs(cam["fy"] / k[1] - 1) < 0.01
    assert abs(cam["cx"] - k[2]) < 3 and abs(cam["cy"] - k[3]) < 3
    assert cam["images_used"] >= 35 and cam["rms_px"] < 1.0
    est = np.array([cam["fx"], cam["fy"], cam["cx"], cam["cy"]])
    sig = np.array([cam["sigma"][n] for n in ("fx", "fy", "cx", "cy")])
    assert np.all(sig > 0) and np.all(np.abs(est - np.array(k[:4])) < 5 * sig)
    np.testing.assert_allclose(cam["distortion"][:2], k[4:6], atol=5e-3)


def test_room_session_camera_rotations_equal_the_truth(room_run):
    """The reconstruction's relative rotations between registered frames equal the simulator's
    (cam_i from cam_0) within 0.2 degree (seen: 0.07 at most)."""
    code, out, _ = room_run
    assert code == 0
    rows = np.loadtxt(out / "cam0_sfm_poses.csv", delimiter=",", comments="#", skiprows=2)
    frames, q = rows[:, 0].astype(int), rows[:, 2:6]
    s = simulate_camera(CameraSimulateConfig.model_validate(ROOM))
    R_wi, _ = s.path.pose(s.frame_t_imu[frames])
    R_wc_true = R_wi @ np.linalg.inv(s.cameras[0].T_cam_imu)[:3, :3]
    w, x, y, z = q.T
    R_wc = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], axis=1)
    errors = []
    for i in range(1, len(frames)):
        rel = R_wc[i].T @ R_wc[0]
        rel_true = R_wc_true[i].T @ R_wc_true[0]
        errors.append(np.degrees(np.arccos(np.clip((np.trace(rel.T @ rel_true) - 1) / 2, -1, 1))))
    assert len(errors) >= 34 and max(errors) < 0.2


def test_euroc_excerpt_is_refused_in_one_line(tmp_path, capsys):
    """The EuRoC excerpt hardly moves (features under 2 px): exit 3, one line saying so, nothing written."""
    out = tmp_path / "euroc"
    code = main(["run", "camera", "--input", str(EUROC), "--set", "target.type=none", "--set", "input.cameras=[0]",
                 "--out", str(out)])
    assert code == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert "hardly moves" in err[-1] and "px" in err[-1]
    assert not out.exists()


def test_double_sphere_is_refused(tmp_path, capsys):
    out = tmp_path / "ds"
    code = main(["run", "camera", "--input", str(EUROC), "--set", "target.type=none", "--set",
                 "camera.model=double_sphere", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "double-sphere" in err[-1] and "COLMAP" in err[-1]
    assert not out.exists()
