"""The camera-IMU pipeline's files: ``calibration.yaml`` (``camera_imu:`` and the ``camera:``
used), Kalibr's ``camchain-imucam.yaml``, and the report (rotation rates after alignment,
reprojection residuals, the estimated trajectory, the time offset's start-value search).

The report's plots are SVGs drawn by :mod:`calibgraph.svgplot`, as the IMU, flight, GNSS and noise
reports' are: each is built by a ``figure_*`` function that returns the
:class:`~calibgraph.svgplot.Figure` (its axes' labels, limits and series can be read before it is
written), written as ``NAME.svg`` beside ``report.html``, which shows it inline; no plotting
library is imported. The trajectory and the residual scatter are drawn to scale (equal axes)."""

from __future__ import annotations

import html
from pathlib import Path

import gtsam
import numpy as np

from calibgraph import svgplot
from calibgraph.pipelines.base import Context, ReportSection
from calibgraph.pipelines.stages.flight_data import interval_mean
from calibgraph.pipelines.stages.report import write_html
from calibgraph.pipelines.stages.camera_results import intrinsics_keys, sigma_keys
from calibgraph.pipelines.stages.results import mat, vec, write_calibration
from calibgraph.svgplot import Figure
from calibgraph.vision.calibration_files import CameraCalibration, write_kalibr_camchain


def _camera_section(intr, sol) -> dict:
    cam = sol.camera if sol.camera is not None else intr.camera
    source = (f"estimated in the camera-IMU graph, starting from: {intr.source}" if sol.intrinsics_cov is not None
              else intr.source)
    out = {**intrinsics_keys(cam), "source": source}
    sigma = np.sqrt(np.diag(sol.intrinsics_cov)) if sol.intrinsics_cov is not None else intr.sigma
    if sigma is not None:
        out["sigma"] = sigma_keys(sigma)
    return out


def camera_imu_section(ctx: Context) -> dict:
    sol = ctx.results["camera_imu"]
    start = ctx.results["camera_imu_start"]
    imu = ctx.results["camera_imu_data"]
    sig = sol.cam_imu_sigma
    res = np.concatenate([r for r in sol.residuals])
    res = res[np.all(np.isfinite(res), axis=1)]
    b = sol.states.bias
    return {
        "T_cam_imu": mat(sol.T_cam_imu),
        "T_imu_cam": mat(np.linalg.inv(sol.T_cam_imu)),
        "rotation_sigma_deg": float(np.degrees(np.linalg.norm(sig[:3]))),
        "translation_sigma_m": float(np.linalg.norm(sig[3:])),
        "time_offset_s": float(sol.time_offset),
        "time_offset_sigma_s": float(sol.time_offset_sigma),
        "time_offset_convention": "t_imu = t_cam + time_offset_s (Kalibr timeshift_cam_imu)",
        "line_delay_s": sol.line_delay,
        "line_delay_sigma_s": sol.line_delay_sigma,
        "line_delay_convention": "row v of an image is read line_delay_s * v after its first row, which the image's "
                                 "stamp marks (null: a global shutter)",
        "sigma_tangent": vec(sig),
        "sigma_tangent_order": ["rot_x", "rot_y", "rot_z", "t_x", "t_y", "t_z"],
        "covariance": {"frame": "cam_T_imu, GTSAM Pose3 tangent (right perturbation) [rotation rad, translation m]",
                       "matrix": mat(sol.cam_imu_cov)},
        "sigmas_exclude": ("nothing: the intrinsics are estimated in the same graph" if sol.intrinsics_cov is not None
                           else "the intrinsics' uncertainty (held at the values of camera:)"),
        "images_used": len(sol.views),
        "reprojection_rms_px": float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))) if len(res) else None,
        "sigma_px": float(sol.sigma_px),
        "rotation_during_images_deg": vec(ctx.results.get("camera_imu_excitation_deg", np.zeros(3))),
        "start": {"time_offset_s": float(start.time_offset),
                  "R_cam_imu": mat(start.R_bc.T),
                  "correlation": float(np.max(start.correlation[1]))},
        "passes": sol.passes,
        "imu": {"accel_noise_density": imu.accel_density, "gyro_noise_density": imu.gyro_density,
                "accel_random_walk": imu.accel_random_walk, "gyro_random_walk": imu.gyro_random_walk,
                "noise_source": imu.noise_source, "calibration": imu.calibration, "gravity": imu.gravity,
                "accel_bias_mean": vec(b[:, :3].mean(axis=0)), "gyro_bias_mean": vec(b[:, 3:].mean(axis=0))},
    }


def write(ctx: Context, model_text: str, frames: str) -> None:
    det = ctx.results["camera_detections"]
    intr = ctx.results["camera_imu_intrinsics"]
    sol = ctx.results["camera_imu"]
    target = det.target
    sections = {
        "camera_imu": camera_imu_section(ctx),
        "camera": _camera_section(intr, sol),
        "target": {"type": target.kind, "corners": int(len(target.points)), "detected_images": len(det.views)},
    }
    write_calibration(ctx, model_text, frames, sections)
    camera = sol.camera if sol.camera is not None else intr.camera
    cal = CameraCalibration(det.names[0], camera, sol.T_cam_imu, None, float(sol.time_offset),
                            ctx.out / "calibration.yaml")
    write_kalibr_camchain(ctx.out / "camchain-imucam.yaml", [cal], True)


# -- report --------------------------------------------------------------------------------------


GYRO, CAMERA = svgplot.COLORS[2], svgplot.COLORS[3]  # blue, orange: the PNGs' (matplotlib's first two)
XYZ = (svgplot.COLORS[2], svgplot.COLORS[3], svgplot.COLORS[1])  # x, y, z: blue, orange, green as the PNGs had


def figure_rates(t: np.ndarray, gyro: np.ndarray, cam: np.ndarray, td: float, source: str, xlabel: str) -> Figure:
    """The gyro (bias removed) against the camera's rotation rate turned into the IMU frame, per
    axis (deg/s), on one time scale."""
    fig = Figure(1100, 700, "rotation_rates")
    label = f"camera ({source}),\nin the IMU frame"
    rows = fig.grid(3, 1, left=85, right=60 + int(svgplot.text_width("in the IMU frame", svgplot.FONT - 1)),
                    top=45, bottom=55, hspace=18, sharex=True)
    for i, (ax,) in enumerate(rows):
        ax.line(t, np.degrees(gyro[:, i]), color=GYRO, width=1.2, label="gyro − bias" if i == 0 else "")
        ax.line(t, np.degrees(cam[:, i]), color=CAMERA, width=1.2, style="--", label=label if i == 0 else "")
        ax.ylabel = f"ω_{'xyz'[i]} [deg/s]"
    top = rows[0][0]
    top.title = f"Rotation rates after alignment (time offset {td * 1e3:+.2f} ms)"
    top.legend = True
    rows[-1][0].xlabel = xlabel
    return fig


def _rates(ctx: Context) -> Figure:
    """The rates at the estimated offset, the gyro bias of the nearest keyframes removed."""
    start = ctx.results["camera_imu_start"]
    sol = ctx.results["camera_imu"]
    imu = ctx.results["camera_imu_data"]
    R_bc = sol.body_T_cam.rotation().matrix()
    spans = start.rate_span
    td = sol.time_offset
    inside = (spans[:, 0] + td >= imu.t[0]) & (spans[:, 1] + td <= imu.t[-1])
    spans = spans[inside]
    gyro = interval_mean(imu.t, imu.gyro, spans[:, 0] + td, spans[:, 1] + td)
    bias = np.column_stack([np.interp(spans.mean(axis=1) + td, sol.keyframes, sol.states.bias[:, 3 + i])
                            for i in range(3)])
    cam = start.rate_cam[inside] @ R_bc.T
    return figure_rates(spans.mean(axis=1) + td - sol.keyframes[0], gyro - bias, cam, td, "PnP",
                        "IMU time since the first keyframe [s]")


def figure_reprojection(ctx: Context) -> Figure:
    """Left: the reprojection RMS of each image over time; right: every corner's residual (model −
    measured, px) to scale, with the 3-sigma circle, on ± max(4 sigma, the 99.5th percentile)."""
    sol = ctx.results["camera_imu"]
    res = [r[np.all(np.isfinite(r), axis=1)] for r in sol.residuals]
    rms = [float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if len(r) else np.nan for r in res]
    allr = np.concatenate(res)
    fig = Figure(1100, 440, "reprojection")
    a1 = fig.add_axes(85, 45, 440, 330)
    a1.dots(sol.keyframes - sol.keyframes[0], rms, color=GYRO, size=3.5)
    a1.xlabel = "IMU time since the first keyframe [s]"
    a1.ylabel = "reprojection RMS [px]"
    a1.title = "Reprojection error per image"
    a1.title_size = 12.0
    a2 = fig.add_axes(640, 45, 330, 330)
    lim = max(4 * sol.sigma_px, float(np.percentile(np.abs(allr), 99.5))) if len(allr) else 4 * sol.sigma_px
    a2.x.fixed = a2.y.fixed = (-lim, lim)
    a2.equal = True
    a2.dots(allr[:, 0], allr[:, 1], color=GYRO, size=2.0, alpha=0.4, label=f"corners ({len(allr)})")
    ring = np.linspace(0, 2 * np.pi, 181)
    r3 = 3 * sol.sigma_px
    a2.line(r3 * np.cos(ring), r3 * np.sin(ring), color="#000", width=1.0, style="--", label="3 sigma")
    a2.xlabel, a2.ylabel = "u residual [px]", "v residual [px]"
    a2.title = f"Residuals (model − measured), sigma {sol.sigma_px:.3f} px"
    a2.title_size = 12.0
    a2.legend = True
    return fig


def figure_trajectory(ctx: Context) -> Figure:
    """Left: the IMU's track and the target's corners from above (world y right, x up), to scale;
    right: the position less the first over time, per axis."""
    sol = ctx.results["camera_imu"]
    p = sol.states.p
    t = sol.keyframes - sol.keyframes[0]
    T_wt = sol.states.T_wt
    corners = ctx.results["camera_detections"].target.points
    q = corners @ T_wt.rotation().matrix().T + T_wt.translation()
    fig = Figure(1200, 460, "trajectory")
    legend = 30 + svgplot.text_width("target corners", svgplot.FONT - 1)
    (a1, a2), = fig.grid(1, 2, left=85, right=70, top=45, bottom=60, wspace=legend + 100)
    a1.line(p[:, 1], p[:, 0], color=GYRO, width=1.2, path=True, label="IMU")
    a1.dots(q[:, 1], q[:, 0], color="#000", size=2.5, label="target corners")
    a1.equal = True
    a1.xlabel, a1.ylabel = "world y [m]", "world x [m]"
    a1.title = "Estimated trajectory (world z down along gravity)"
    a1.title_size = 12.0
    a1.legend = True
    for i in range(3):
        a2.line(t, p[:, i] - p[0, i], color=XYZ[i], width=1.2, label="xyz"[i])
    a2.xlabel = "IMU time since the first keyframe [s]"
    a2.ylabel = "position − first [m]"
    a2.title = "Position over time"
    a2.title_size = 12.0
    a2.legend = True
    return fig


def figure_correlation(ctx: Context) -> Figure:
    """The start value's search: the correlation of the camera's and the gyro's |ω| over the
    offset, the start value found and the estimate (shared by the targetless pipeline)."""
    start = ctx.results["camera_imu_start"]
    sol = ctx.results["camera_imu"]
    taus, corr = start.correlation
    fig = Figure(900, 340, "time_offset_correlation")
    legend = 30 + svgplot.text_width("estimate +00.00 ms", svgplot.FONT - 1)
    ((ax,),) = fig.grid(left=85, right=legend + 25, top=30, bottom=55)
    ok = np.isfinite(corr)
    ax.line(taus[ok] * 1e3, corr[ok], color=GYRO, width=1.2, label="correlation")
    # the estimate under the start value's dashes: both show where they nearly coincide
    ax.vline(sol.time_offset * 1e3, color=svgplot.COLORS[0], width=1.6, label=f"estimate {sol.time_offset * 1e3:+.2f} ms")
    ax.vline(start.time_offset * 1e3, color="#000", width=1.0, style="--", label=f"start {start.time_offset * 1e3:+.2f} ms")
    ax.xlabel = "time offset τ [ms] (t_imu = t_cam + τ)"
    ax.ylabel = "correlation of |ω| [1]"
    ax.legend = True
    return fig


def save(fig: Figure, out: Path, figures: dict[str, Figure] | None) -> str:
    """``NAME.svg`` (NAME the figure's) into ``out``, and the figure into ``figures`` under that file
    name; returns the file name."""
    name = f"{fig.name}.svg"
    fig.save(Path(out) / name)
    if figures is not None:
        figures[name] = fig
    return name


def report(ctx: Context, figures: dict[str, Figure] | None = None) -> None:
    """The plots (SVG) and ``report.html`` into ``ctx.out``; the figures also into ``figures`` by
    file name, for a caller that reads them back."""
    for fig in (_rates(ctx), figure_reprojection(ctx), figure_trajectory(ctx), figure_correlation(ctx)):
        save(fig, ctx.out, figures)
    sec = ctx.results["calibration"]["camera_imu"]
    T = np.asarray(sec["T_cam_imu"])
    rpy = np.degrees(gtsam.Rot3(T[:3, :3]).xyz())
    rows = "".join(f"<tr><td>{html.escape(n)}</td><td>{v}</td><td>{s}</td></tr>" for n, v, s in [
        ("rotation (x-y-z Euler) [deg]", " ".join(f"{x:+.4f}" for x in rpy), f"{sec['rotation_sigma_deg']:.3g}"),
        ("translation [m]", " ".join(f"{x:+.5f}" for x in T[:3, 3]), f"{sec['translation_sigma_m']:.3g}"),
        ("time offset [ms]", f"{sec['time_offset_s'] * 1e3:+.3f}", f"{sec['time_offset_sigma_s'] * 1e3:.3f}")])
    table = f"<table><tr><th>T_cam_imu</th><th>value</th><th>1-sigma</th></tr>{rows}</table>"
    sections = [
        ReportSection("Camera–IMU", table, [("rotation_rates.svg", "Gyro and camera rotation rate after alignment"),
                                            ("time_offset_correlation.svg", "Start value of the time offset")]),
        ReportSection("Residuals", "", [("reprojection.svg", "Reprojection residuals")]),
        ReportSection("Trajectory", "", [("trajectory.svg", "Estimated IMU trajectory")]),
    ]
    write_html(ctx.out / "report.html", "calibgraph camera-IMU calibration", ctx.results["calibration"], sections)
