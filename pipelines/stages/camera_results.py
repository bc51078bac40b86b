"""The camera pipeline's files: ``calibration.yaml`` (``camera:``, and ``cameras:`` for a rig), the
exports users load (OpenCV YAML, ROS camera_info, Kalibr camchain), and the report: SVG plots drawn
by :mod:`calibgraph.svgplot` (``reprojection_per_image.svg``, ``coverage.svg``,
``residual_vectors.svg``, ``undistorted.svg``), shown inline in ``report.html``."""

from __future__ import annotations

import html
import logging
from pathlib import Path

import cv2
import gtsam
import numpy as np

from calibgraph import svgplot
from calibgraph.pipelines.base import Context, ReportSection
from calibgraph.pipelines.stages.camera_calibration import CameraResult
from calibgraph.pipelines.stages.report import save_figure, write_html
from calibgraph.pipelines.stages.results import mat, vec, write_calibration
from calibgraph.svgplot import Figure
from calibgraph.vision.calibration_files import (CameraCalibration, write_kalibr_camchain, write_opencv_yaml,
                                                 write_ros_camera_info)

log = logging.getLogger("calibgraph")


def intrinsics_keys(camera) -> dict:
    """A camera model as calibration.yaml's ``camera:`` keys: model, width, height, fx, fy, cx, cy, distortion."""
    k = np.asarray(camera.intrinsics, float)
    return {"model": camera.model, "width": int(camera.width), "height": int(camera.height),
            "fx": float(k[0]), "fy": float(k[1]), "cx": float(k[2]), "cy": float(k[3]), "distortion": vec(k[4:])}


def sigma_keys(sigma: np.ndarray) -> dict:
    """The intrinsics' 1-sigma as calibration.yaml's ``sigma:`` keys."""
    s = np.asarray(sigma, float)
    return {"fx": float(s[0]), "fy": float(s[1]), "cx": float(s[2]), "cy": float(s[3]), "distortion": vec(s[4:])}


def write_exports(out, cals: list[CameraCalibration]) -> None:
    """What users load beside calibration.yaml: per camera OpenCV YAML and ROS camera_info, and Kalibr's camchain."""
    for c in cals:
        write_opencv_yaml(out / f"{c.name}_opencv.yaml", c)
        write_ros_camera_info(out / f"{c.name}_camera_info.yaml", c)
    write_kalibr_camchain(out / "camchain.yaml", cals, False)


def _camera_section(cam: CameraResult, detections, calibration) -> dict:
    c = detections.names.index(cam.name)
    return {
        "name": cam.name,
        **intrinsics_keys(cam.model),
        "distortion_names": cam.names[4:],
        "sigma": sigma_keys(cam.sigma),
        "covariance": {"order": cam.names, "matrix": mat(cam.covariance)},
        "rms_px": cam.rms_px,
        "max_correlation": {"pair": cam.max_correlation[0], "value": cam.max_correlation[1]},
        "images_used": len(cam.views_used),
        "images_rejected": len(cam.views_rejected),
        "images_without_target": int(detections.frames_tried[c] - sum(v.camera == c for v in detections.views)),
        "sigma_px": calibration.sigma_px,
    }


def _extrinsic(cam: CameraResult) -> dict:
    T = cam.camera_T_cam0.matrix()
    sig = np.sqrt(np.diag(cam.extrinsic_covariance))
    return {"T_cam_cam0": mat(T), "rotation_sigma_deg": float(np.degrees(np.linalg.norm(sig[:3]))),
            "translation_sigma_m": float(np.linalg.norm(sig[3:])), "baseline_m": float(np.linalg.norm(T[:3, 3])),
            "sigma_tangent": vec(sig)}


def calibrations(ctx: Context) -> list[CameraCalibration]:
    cal = ctx.results["camera_calibration"]
    return [CameraCalibration(cam.name, cam.model, None,
                              cam.camera_T_cam0.matrix() if cam.camera_T_cam0 is not None else None, None,
                              ctx.out / "calibration.yaml") for cam in cal.cameras]


def write(ctx: Context, model_text: str, frames: str) -> None:
    cal = ctx.results["camera_calibration"]
    det = ctx.results["camera_detections"]
    cams = [_camera_section(cam, det, cal) for cam in cal.cameras]
    sections: dict = {"camera": {k: v for k, v in cams[0].items() if k != "name"}}
    target = det.target
    sections["target"] = {"type": target.kind, "corners": int(len(target.points)),
                          "detected_images": len(det.views)}
    if len(cams) > 1:
        for cam, section in zip(cal.cameras[1:], cams[1:]):
            section.update(_extrinsic(cam))
        sections["cameras"] = cams
    if cal.opencv:
        sections["camera"]["opencv_reference"] = cal.opencv[0]
    write_calibration(ctx, model_text, frames, sections)
    write_exports(ctx.out, calibrations(ctx))
    write_corners(ctx.out / "corners.csv", cal, det)


CORNERS_HEADER = "camera,frame,t,id,u,v,used,residual_u,residual_v"


def write_corners(path, cal, det) -> None:
    """Every detected corner: the camera, its frame index and time, the target corner id, the pixel, whether
    the image was used, and its residual (model − measured, px; empty for images not used)."""
    lines = ["# detected target corners; u, v in pixels (x right, y down, pixel centres at integers); residual = "
             "model - measured", CORNERS_HEADER]
    for i, v in enumerate(cal.views):
        res = cal.residuals[i]
        used = len(res) > 0
        for k, (cid, (u, w)) in enumerate(zip(v.ids, v.pixels)):
            r = f"{res[k, 0]:.5f},{res[k, 1]:.5f}" if used else ","
            lines.append(f"{det.names[v.camera]},{v.frame},{v.t:.9f},{cid},{u:.5f},{w:.5f},{int(used)},{r}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


# -- report --------------------------------------------------------------------------------------
# The plots are SVGs drawn by calibgraph.svgplot (as the IMU, flight, GNSS and noise reports'): each
# figure_* function returns the Figure, written as NAME.svg beside report.html and shown inline in it.
# The camera images and the coverage heat map are embedded PNGs (svgplot's Axes.image), resampled
# to the pixels they are shown at; the image panels are at the image's aspect ratio.

PANEL = 480  # px: the width of an image panel (its height follows the image's aspect ratio)


def _image_axes(fig: Figure, left: float, top: float, w: int, h: int, width: float = PANEL,
                edges: tuple[float, float] = (0.0, 0.0)) -> svgplot.Axes:
    """An axes ``width`` px wide at the image's aspect ratio, u right and v down in pixels, the
    limits the image's (``edges``: where its first and last pixel's edges are, less 0 and w)."""
    ax = fig.add_axes(left, top, width, width * h / w)
    ax.x.fixed = (edges[0], w + edges[1])
    ax.y.fixed = (edges[0], h + edges[1])
    ax.y.invert = True
    ax.equal = True
    ax.xlabel, ax.ylabel = "u [px]", "v [px]"
    return ax


def _panels(n: int, w: int, h: int, legend: float, name: str) -> tuple[Figure, list[svgplot.Axes]]:
    """``n`` image panels side by side, each with room for its legend (``legend`` px) on its right."""
    left, gap, top = 70.0, 12.0 + legend + 70.0, 45.0
    height = PANEL * h / w
    fig = Figure(int(left + n * PANEL + (n - 1) * gap + 12 + legend + 10), int(top + height + 60), name)
    return fig, [_image_axes(fig, left + c * (PANEL + gap), top, w, h) for c in range(n)]


def per_image_rms(cal, c: int) -> tuple[list[int], np.ndarray]:
    """Camera ``c``'s views (indices into cal.views, in time order) and each one's RMS [px] (NaN: not used)."""
    idx = [i for i, v in enumerate(cal.views) if v.camera == c]
    rms = [np.sqrt(np.mean(np.sum(cal.residuals[i] ** 2, axis=1))) if len(cal.residuals[i]) else np.nan for i in idx]
    return idx, np.asarray(rms, float)


def figure_reprojection_per_image(cal, det) -> Figure:
    """Each image's reprojection RMS, per camera side by side; rejected images crossed at zero."""
    n = len(det.names)
    fig = Figure(1100, 420, "reprojection_per_image")
    ((ax,),) = fig.grid(right=180, left=85)
    width = 0.8 / n
    for c, name in enumerate(det.names):
        idx, rms = per_image_rms(cal, c)
        x = np.arange(len(idx)) + (c - (n - 1) / 2) * width
        used = np.isfinite(rms)
        ax.bars(x[used], rms[used], width=width, color=svgplot.COLORS[(2 + c) % len(svgplot.COLORS)],
                label=f"{name} used")
        rejected = [k for k, i in enumerate(idx) if i in cal.rejected_reason]
        if rejected:
            ax.dots(x[rejected], np.zeros(len(rejected)), color=svgplot.COLORS[0], size=9, marker="x",
                    label=f"{name} rejected")
    ax.hline(cal.cameras[0].rms_px, color=svgplot.TEXT, width=0.8, style="--",
             label=f"overall RMS\n({cal.cameras[0].rms_px:.3f} px)")
    ax.x.integer = True
    ax.xlabel = "image (in time order) [index]"
    ax.ylabel = "reprojection RMS [px]"
    ax.title = "Reprojection error per image"
    ax.legend = True
    return fig


def coverage_grid(det, c: int) -> tuple[np.ndarray, int]:
    """Camera ``c``'s detected target corners counted over a 16 x 10 grid of the image (rows: v), and their number."""
    w, h = det.sizes[c]
    pts = np.concatenate([v.pixels for v in det.views if v.camera == c] or [np.zeros((0, 2))])
    grid, _, _ = np.histogram2d(pts[:, 0], pts[:, 1], bins=(16, 10), range=((0, w), (0, h)))
    return grid.T, len(pts)


def figure_coverage(cal, det) -> Figure:
    """Per camera, a heat map of the detected target corners per cell of the image."""
    w, h = det.sizes[0]
    fig, axes = _panels(len(det.names), w, h, 120, "coverage")
    for c, ax in enumerate(axes):
        w, h = det.sizes[c]
        grid, count = coverage_grid(det, c)
        top = max(int(grid.max()), 1)
        ax.image(grid, (0, w, 0, h), vmin=0, vmax=top, nearest=True)
        ax.colorbar(0, top, "corners per cell", integer=True, height=min(180.0, ax.box[3] - 30))
        ax.title = f"{det.names[c]}: target corners over the image ({count} corners)"
        ax.legend = True
    return fig


def figure_residual_vectors(cal, det) -> Figure:
    """Per camera, each used corner's residual (model − measured) as an arrow from the measured
    corner, scaled so that the 95th percentile is 4 % of the image width, coloured by its length."""
    w, h = det.sizes[0]
    fig, axes = _panels(len(det.names), w, h, 150, "residual_vectors")
    for c, ax in enumerate(axes):
        w, h = det.sizes[c]
        ax.legend = True
        idx = [i for i, v in enumerate(cal.views) if v.camera == c and len(cal.residuals[i])]
        if not idx:
            ax.title = f"{det.names[c]}: no image used"
            ax.note("no residuals")
            continue
        pts = np.concatenate([cal.views[i].pixels for i in idx])
        res = np.concatenate([cal.residuals[i] for i in idx])
        norm = np.linalg.norm(res, axis=1)
        scale = 0.04 * w / max(float(np.percentile(norm, 95)), 1e-6)
        tip = pts + res * scale
        per_px = w / ax.box[2]  # data units (px of the image) per figure pixel
        length = norm * scale
        head = np.minimum(0.35 * length, 4.0 * per_px)
        unit = res / np.maximum(norm, 1e-12)[:, None]
        normal = np.column_stack([-unit[:, 1], unit[:, 0]])
        left = tip - unit * head[:, None] + normal * (0.5 * head)[:, None]
        right = tip - unit * head[:, None] - normal * (0.5 * head)[:, None]
        has_head = length > 3.0 * per_px
        lo, hi = float(norm.min()), float(norm.max())
        bins = 10
        k = np.minimum(((norm - lo) / (hi - lo) * bins).astype(int), bins - 1) if hi > lo else np.zeros(len(norm), int)
        colors = svgplot.sequential((np.arange(bins) + 0.5) / bins)
        gap = np.full((1, 2), np.nan)
        for b in range(bins):
            sel = np.flatnonzero(k == b)
            if not len(sel):
                continue
            pieces = []
            for j in sel.tolist():
                pieces += [pts[j : j + 1], tip[j : j + 1], gap]
                if has_head[j]:
                    pieces += [left[j : j + 1], tip[j : j + 1], right[j : j + 1], gap]
            xy = np.concatenate(pieces)
            ax.line(xy[:, 0], xy[:, 1], color=colors[b], width=1.0)
        ax.colorbar(lo, hi, "|residual| [px]", height=min(180.0, ax.box[3] - 70))
        ax.note(f"arrows: residual × {scale:.0f},\nfrom the measured\ncorner")
        ax.title = f"{det.names[c]}: residuals (model − measured), ×{scale:.0f}"
    return fig


def undistort_maps(camera, width: int, height: int):
    """cv2.remap maps from a pinhole view with the camera's fx, fy, cx, cy to the camera's image, any model."""
    k = camera.intrinsics
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays = np.stack([(u - k[2]) / k[0], (v - k[3]) / k[1], np.ones_like(u)], axis=-1).reshape(-1, 3)
    uv, ok = camera.project(rays)
    uv[~ok] = -1
    return uv[:, 0].reshape(height, width).astype(np.float32), uv[:, 1].reshape(height, width).astype(np.float32)


def figure_undistorted(cal, det) -> Figure:
    """Per camera, its sample image as recorded and undistorted (a pinhole view with the
    calibrated fx, fy, cx, cy), grayscale, side by side at the image's aspect ratio."""
    n = len(det.names)
    w0, h0 = det.sizes[0]
    width, left, gap, top, row_gap = 470.0, 70.0, 85.0, 40.0, 95.0
    height = width * h0 / w0
    fig = Figure(int(left + 2 * width + gap + 20), int(top + n * height + (n - 1) * row_gap + 60), "undistorted")
    for c in range(n):
        image = det.sample_image.get(c)
        y = top + c * (height + row_gap)
        w, h = det.sizes[c]
        if image is None:
            continue
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        image = np.asarray(image)
        if image.dtype != np.uint8:
            image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        h, w = image.shape[:2]
        cam = cal.cameras[c].model
        mx, my = undistort_maps(cam, w, h)
        flat = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderValue=0)
        for k, (picture, title) in enumerate(((image, f"{det.names[c]}: as recorded"),
                                              (flat, f"{det.names[c]}: undistorted with the calibration ({cam.model})"))):
            ax = _image_axes(fig, left + k * (width + gap), y, w, h, width, edges=(-0.5, -0.5))
            ax.image(picture, (-0.5, w - 0.5, -0.5, h - 0.5))
            ax.title = title
    return fig


def report(ctx: Context, figures: dict[str, Figure] | None = None) -> None:
    """The plots (SVG) and ``report.html`` into ``ctx.out``; the figures also into ``figures`` by
    file name, for a caller that reads them back."""
    cal = ctx.results["camera_calibration"]
    det = ctx.results["camera_detections"]
    out = Path(ctx.out)
    for figure in (figure_reprojection_per_image, figure_coverage, figure_residual_vectors, figure_undistorted):
        save_figure(figure(cal, det), out, figures)
    rows = ""
    for cam in cal.cameras:
        for name, value, sigma in zip(cam.names, cam.model.intrinsics, cam.sigma):
            rows += (f"<tr><td>{html.escape(cam.name)}</td><td>{html.escape(name)}</td><td>{value:.6g}</td>"
                     f"<td>{sigma:.2g}</td></tr>")
    table = f"<table><tr><th>camera</th><th>parameter</th><th>value</th><th>1-sigma</th></tr>{rows}</table>"
    info = "".join(f"<p>{html.escape(c.name)}: RMS {c.rms_px:.3f} px over {len(c.views_used)} images, "
                   f"{len(c.views_rejected)} rejected</p>" for c in cal.cameras)
    sections = [
        ReportSection("Intrinsics", table + info, [("reprojection_per_image.svg", "Reprojection RMS per image"),
                                                   ("residual_vectors.svg", "Residual vectors over the image")]),
        ReportSection("Coverage", "<p>Corners near the image edges determine the distortion; empty cells are "
                      "where the calibration is extrapolated.</p>", [("coverage.svg", "Target corners per image cell")]),
        ReportSection("Undistortion", "", [("undistorted.svg", "One image, as recorded and undistorted")]),
    ]
    write_html(ctx.out / "report.html", "calibgraph camera calibration", ctx.results["calibration"], sections)
