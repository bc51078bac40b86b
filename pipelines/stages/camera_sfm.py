"""``target.type: none``: camera intrinsics from natural images by structure from motion.

Every camera's frames (``input.max_frames`` spread over the recording) through
:func:`calibgraph.vision.sfm.reconstruct` (pycolmap: SIFT, sequential matching, incremental
mapping, one global bundle adjustment with every intrinsic free). The start: ``--prior camera=FILE``
or ``fx = fy = 1.2 max(w, h)``, the principal point at the image centre, no distortion. Sigmas: the
marginal covariance of the intrinsics from ``pycolmap.estimate_ba_covariance`` (the points' Schur
complement of the adjustment's normal equations, inverted), scaled by the residuals' own variance
(a-posteriori variance factor, dof = 2 observations - 6 poses - 3 points - intrinsics + 7 for the
similarity gauge); ``sigma: null`` where pycolmap gives none.
"""

from __future__ import annotations

import html
import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import Field

from calibgraph.config import Strict
from calibgraph.errors import InputError
from calibgraph.pipelines.base import Context, ReportSection
from calibgraph.vision.camera_model import CameraModel

log = logging.getLogger("calibgraph")

MODEL_TEXT = (
    "Structure from motion (COLMAP through pycolmap): a scene point X_j seen in image i at "
    "pi(K, R_cw_i X_j + t_cw_i); x = X/Z, y = Y/Z, distortion radtan (OpenCV k1 k2 p1 p2 = COLMAP OPENCV), "
    "equidistant (OpenCV fisheye k1..k4 = COLMAP OPENCV_FISHEYE) or none (pinhole), u = fx x_d + cx, v = fy y_d + cy "
    "(pixel centres at integers; COLMAP's cx, cy less 0.5). Poses, points and intrinsics by one bundle adjustment "
    "(least squares in pixels) after incremental mapping; the scale and world frame of the poses are arbitrary. "
    "sigma: 1-sigma from pycolmap's bundle-adjustment covariance at the residuals' own pixel sigma."
)


class SfmSettings(Strict):
    """Structure from motion (``target.type: none``)."""

    refine_intrinsics: bool = True
    max_features: int = Field(2048, ge=100, le=65536, description="SIFT features per image")
    upsample: bool = Field(False, description="SIFT on each image doubled: more small features, slower")
    overlap: int = Field(5, ge=1, le=100, description="sequential matching: neighbours matched per image")
    min_motion_px: float = Field(8.0, ge=0, description="refuse when the best-moving pair's features move less")
    min_baseline_ratio: float = Field(0.02, ge=0, description="refuse when the camera path spans less of the depth")
    seed: int = 0


@dataclass
class SfmCamera:
    name: str
    result: object  # calibgraph.vision.sfm.SfmResult
    start: str  # where the intrinsics started


def _prior(path: Path, name: str) -> CameraModel:
    from calibgraph.vision.calibration_files import read_calibrations

    cals = read_calibrations([path])
    pick = [c for c in cals if c.name == name] or (cals if len(cals) == 1 else [])
    if not pick:
        raise InputError(path, f"holds cameras {', '.join(c.name for c in cals)}, not {name}",
                         hint="pass the calibration of the camera in the recording (input.cameras chooses it)")
    return pick[0].camera


def reconstruct(ctx: Context) -> list[SfmCamera]:
    from calibgraph.pipelines.stages.camera_targets import _pick, camera_streams
    from calibgraph.vision import sfm

    cfg = ctx.config
    s = cfg.sfm
    sfm._check_model(cfg.camera.model)
    if cfg.camera.model == "radtan" and cfg.camera.k3:
        from calibgraph.errors import ConfigError

        raise ConfigError("camera.k3: COLMAP's OPENCV model has k1 k2 p1 p2 only; set camera.k3=false for "
                          "structure from motion")
    out: list[SfmCamera] = []
    for stream in camera_streams(ctx.dataset, cfg.input.cameras):
        name = f"cam{stream.instance}"
        picks = _pick(stream.count, cfg.input.max_frames)
        indices = [int(stream.values[k, 0]) for k in picks]
        prior_path = ctx.priors.get("camera")
        prior = _prior(prior_path, name) if prior_path is not None else None
        start = f"{prior_path} ({name})" if prior is not None else "fx = fy = 1.2 max(width, height), centre at the " \
                                                                   "image centre, no distortion"
        with tempfile.TemporaryDirectory(prefix="calibgraph-sfm-") as tmp:
            result = sfm.reconstruct(stream, indices, prior, cfg.camera.model, s.refine_intrinsics, Path(tmp) / name,
                                     min_registered=cfg.solver.min_images, min_motion_px=s.min_motion_px,
                                     min_baseline_ratio=s.min_baseline_ratio, max_features=s.max_features,
                                     upsample=s.upsample, overlap=s.overlap, seed=s.seed)
        for note in result.notes:
            log.info("  %s: %s", name, note)
        out.append(SfmCamera(name, result, start))
    return out


def _section(cam: SfmCamera, refine: bool) -> dict:
    import pycolmap

    from calibgraph.pipelines.stages.camera_results import intrinsics_keys, sigma_keys
    from calibgraph.pipelines.stages.results import mat
    from calibgraph.vision.camera_model import intrinsic_names

    r = cam.result
    names = list(intrinsic_names(r.camera.model, r.camera.intrinsics.size))
    section = {"name": cam.name, "method": "sfm", **intrinsics_keys(r.camera), "distortion_names": names[4:]}
    if r.covariance is not None:
        section["sigma"] = sigma_keys(np.sqrt(np.diag(r.covariance)))
        section["covariance"] = {"order": names, "matrix": mat(r.covariance)}
        section["sigma_px"] = r.sigma_px
    else:
        section["sigma"] = None
        section["sigma_note"] = ("the intrinsics were held at the prior (sfm.refine_intrinsics: false)" if not refine
                                 else "pycolmap's bundle adjustment gave no covariance: " +
                                 "; ".join(n for n in r.notes if "covariance" in n))
    section.update({
        "rms_px": r.reprojection_rms_px,
        "images_used": int(r.registered),
        "images_rejected": int(r.tried - r.registered),
        "start": cam.start,
        "sfm": {"tool": f"pycolmap {pycolmap.__version__} (COLMAP {getattr(pycolmap, 'COLMAP_version', '?')})",
                "points": int(len(r.points)), "observations": int(r.observations), "registered": int(r.registered),
                "tried": int(r.tried), "notes": list(r.notes), "poses": f"{cam.name}_sfm_poses.csv"},
    })
    return section


def write_poses(path: Path, r) -> None:
    """Each registered frame: index, time, the camera-to-world rotation (Hamilton w x y z) and centre."""
    from calibgraph.simulation.flight import matrix_to_quat

    q = matrix_to_quat(np.transpose(r.R_cw, (0, 2, 1)))
    lines = ["# structure from motion poses: q = camera to world (Hamilton w x y z), c = camera centre in the world "
             "(COLMAP's frame and scale, arbitrary); x_c = R_cw (X_w - c_w)", "frame,t,qw,qx,qy,qz,cx,cy,cz"]
    for f, t, qq, c in zip(r.frames, r.t, q, r.c_w):
        lines.append(f"{int(f)},{t:.9f}," + ",".join(f"{v:.12f}" for v in qq) + "," + ",".join(f"{v:.9f}" for v in c))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write(ctx: Context, frames: str) -> None:
    from calibgraph.pipelines.stages.camera_results import write_exports
    from calibgraph.pipelines.stages.results import write_calibration
    from calibgraph.vision.calibration_files import CameraCalibration

    cams: list[SfmCamera] = ctx.results["camera_sfm"]
    refine = ctx.config.sfm.refine_intrinsics
    sections_list = [_section(c, refine) for c in cams]
    sections: dict = {"camera": {k: v for k, v in sections_list[0].items() if k != "name"},
                      "target": {"type": "none"}}
    if len(cams) > 1:
        sections["cameras"] = sections_list
    write_calibration(ctx, MODEL_TEXT, frames, sections)
    cals = [CameraCalibration(c.name, c.result.camera, None, None, None, ctx.out / "calibration.yaml") for c in cams]
    write_exports(ctx.out, cals)
    for c in cams:
        write_poses(ctx.out / f"{c.name}_sfm_poses.csv", c.result)


def figure_sfm_map(cams: list[SfmCamera]):
    """Per camera, the reconstruction from above: the scene points (at most about 5000) and the
    camera centres in the SfM frame's x-z plane, to scale (SVG, :mod:`calibgraph.svgplot`)."""
    from calibgraph import svgplot

    n = len(cams)
    fig = svgplot.Figure(int(120 + 700 * n), 580, "sfm_map")
    axes = fig.grid(1, n, left=85, right=170, top=45, bottom=60, wspace=250)[0]
    for ax, c in zip(axes, cams):
        r = c.result
        pts = r.points[:: max(1, len(r.points) // 5000)]
        ax.dots(pts[:, 0], pts[:, 2], size=2, color="#999999", label="points")
        ax.line(r.c_w[:, 0], r.c_w[:, 2], color=svgplot.COLORS[0], width=1.2, path=True, label="camera centres")
        ax.dots(r.c_w[:, 0], r.c_w[:, 2], size=5, color=svgplot.COLORS[0])
        ax.equal = True
        ax.xlabel = "x [SfM units, arbitrary scale]"
        ax.ylabel = "z [SfM units]"
        ax.title = f"{c.name}: {r.registered} of {r.tried} images, {len(r.points)} points"
        ax.legend = True
    return fig


def report(ctx: Context, figures: dict | None = None) -> None:
    """``sfm_map.svg`` and ``report.html`` into ``ctx.out``; the figure also into ``figures``."""
    from calibgraph.pipelines.stages.report import write_html

    cams: list[SfmCamera] = ctx.results["camera_sfm"]
    fig = figure_sfm_map(cams)
    fig.save(Path(ctx.out) / "sfm_map.svg")
    if figures is not None:
        figures["sfm_map.svg"] = fig
    rows = ""
    for c in cams:
        sig = np.sqrt(np.diag(c.result.covariance)) if c.result.covariance is not None else [None] * 99
        for name, value, s in zip(c.result.camera.names, c.result.camera.intrinsics, sig):
            rows += (f"<tr><td>{html.escape(c.name)}</td><td>{html.escape(name)}</td><td>{value:.6g}</td>"
                     f"<td>{'null' if s is None else f'{s:.2g}'}</td></tr>")
    table = f"<table><tr><th>camera</th><th>parameter</th><th>value</th><th>1-sigma</th></tr>{rows}</table>"
    notes = "".join(f"<p>{html.escape(c.name)}: {html.escape(n)}</p>" for c in cams for n in c.result.notes)
    sections = [ReportSection("Intrinsics by structure from motion", table + notes,
                              [("sfm_map.svg", "The reconstruction seen from above")])]
    write_html(ctx.out / "report.html", "calibgraph camera calibration (structure from motion)",
               ctx.results["calibration"], sections)


def summary(ctx: Context) -> str:
    lines = []
    for c in ctx.results["camera_sfm"]:
        r = c.result
        cam = r.camera
        lines.append(f"{c.name} ({cam.model}, {cam.width}x{cam.height}) by structure from motion: RMS "
                     f"{r.reprojection_rms_px:.3f} px, {r.registered} of {r.tried} images, {len(r.points)} points")
        sig = np.sqrt(np.diag(r.covariance)) if r.covariance is not None else None
        lines.append(f"  {'':8s}{'value':>14s}{'1-sigma':>11s}")
        for k, (name, value) in enumerate(zip(cam.names, cam.intrinsics)):
            lines.append(f"  {name:8s}{value:14.6g}" + (f"{sig[k]:11.2g}" if sig is not None else f"{'null':>11s}"))
    return "\n".join(lines)
