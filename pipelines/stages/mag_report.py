"""Magnetometer report: the samples on the sphere before and after, the norm error per sample,
the dip angle per static pose (SVG, :mod:`calibgraph.svgplot`: each ``NAME.svg``, inline in
``report.html`` too); and the parameter tables (HTML and the CLI's text)."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from calibgraph.dataset import Stream
from calibgraph.pipelines.base import ReportSection
from calibgraph.pipelines.stages.report import COLORS, ORANGE, html_table as _table
from calibgraph.svgplot import Axes, Figure

MAX_POINTS = 4000  # plotted samples (a random subset beyond that)
RED = COLORS[0]
BLUE = COLORS[2]
AZIMUTH, ELEVATION = np.radians(-60.0), np.radians(25.0)  # the 3-D view's direction


def _subset(n: int, rng=None) -> np.ndarray:
    rng = np.random.default_rng(0) if rng is None else rng
    return np.sort(rng.choice(n, MAX_POINTS, replace=False)) if n > MAX_POINTS else np.arange(n)


def _units_label(result) -> str:
    return result.units if result.units != "counts" else "counts"


def _view() -> np.ndarray:
    """Rows: the 3-D view's right, up and towards-the-viewer directions (orthographic)."""
    ca, sa, ce, se = np.cos(AZIMUTH), np.sin(AZIMUTH), np.cos(ELEVATION), np.sin(ELEVATION)
    return np.array([[-sa, ca, 0.0], [-se * ca, -se * sa, ce], [ce * ca, ce * sa, se]])


def _draw_3d(ax: Axes, data: np.ndarray, bad: np.ndarray, centre: np.ndarray, unit: str, sphere: bool) -> None:
    """``data`` seen from (AZIMUTH, ELEVATION) about ``centre``: the far half of the cloud paler,
    the body axes as arrows from the centre; ``sphere`` adds the unit sphere's outline, equator
    and meridians (their far halves dotted)."""
    view = _view()
    p = (data - centre) @ view.T
    near = p[:, 2] >= 0
    for keep, alpha in ((~near & ~bad, 0.2), (near & ~bad, 0.55)):
        ax.dots(p[keep, 0], p[keep, 1], color=BLUE, size=2.0, alpha=alpha)
    ax.dots(p[bad, 0], p[bad, 1], color=RED, size=3.5)
    radius = float(np.max(np.linalg.norm(data - centre, axis=1))) if len(data) else 1.0
    for k, name in enumerate("xyz"):
        tip = 1.2 * radius * view[:2, k]
        ax.line([0, tip[0]], [0, tip[1]], color="#444444", width=1.0)
        ax.text(tip[0], tip[1], name, color="#444444", size=12, dx=4 if tip[0] >= 0 else -4, dy=2,
                anchor="start" if tip[0] >= 0 else "end")
    if sphere:
        angle = np.linspace(0, 2 * np.pi, 181)
        ax.line(np.cos(angle), np.sin(angle), color="#999999", width=0.8)
        zero = np.zeros_like(angle)
        for ring in (np.c_[np.cos(angle), np.sin(angle), zero], np.c_[np.cos(angle), zero, np.sin(angle)],
                     np.c_[zero, np.cos(angle), np.sin(angle)]):
            q = ring @ view.T
            front = q[:, 2] >= 0
            ax.line(q[:, 0], np.where(front, q[:, 1], np.nan), color="#999999", width=0.6)
            ax.line(q[:, 0], np.where(front, np.nan, q[:, 1]), color="#bbbbbb", width=0.6, style=":")
    ax.equal = True
    ax.xlabel = f"across the view [{unit}]"
    ax.ylabel = f"up the view [{unit}]"


def figure_sphere(raw: np.ndarray, result) -> Figure:
    """Three projections and a 3-D view of the raw samples (top) and the calibrated ones divided by
    the field norm (bottom, on the unit sphere); samples beyond 5 sigma in red."""
    pick = _subset(len(raw))
    x = raw[pick]
    m = result.apply(x) / result.field_norm
    bad = np.abs(result.field_norm - np.linalg.norm(m * result.field_norm, axis=1)) > 5 * result.noise_sigma * np.sqrt(result.variance_factor)
    shown = f", a subset of {len(pick)} shown" if len(pick) < len(raw) else ""
    fig = Figure(1300, 700, "mag_sphere",
                 title=f"Magnetometer samples ({len(raw)}{shown}): raw, and calibrated on the unit sphere "
                       f"({100 * result.coverage.share:.0f}% of its cells covered)")
    grid = fig.grid(2, 4, left=90, right=150, top=70, bottom=60, hspace=95, wspace=85)
    circle = np.linspace(0, 2 * np.pi, 200)
    raw_units = _units_label(result)
    for row, (data, label, unit) in enumerate(((x, "raw", raw_units), (m, "calibrated / field norm", "1"))):
        for col, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
            ax = grid[row][col]
            ax.dots(data[~bad, i], data[~bad, j], size=2.0, color=BLUE, alpha=0.5)
            ax.dots(data[bad, i], data[bad, j], size=3.5, color=RED)
            if row == 1:
                ax.line(np.cos(circle), np.sin(circle), color="#222222", width=0.8)
            else:
                ax.dots([result.b[i]], [result.b[j]], color="#222222", size=12, marker="+")
            ax.equal = True
            ax.xlabel = f"{'xyz'[i]} [{unit}]"
            ax.ylabel = f"{'xyz'[j]} [{unit}]"
            ax.title = f"{label}: {'xyz'[i]}-{'xyz'[j]}"
        view = grid[row][3]
        _draw_3d(view, data, bad, np.asarray(result.b, float) if row == 0 else np.zeros(3), unit, sphere=row == 1)
        view.title = f"{label}: 3-D view"
        view.dots([], [], color=BLUE, size=6, label="sample")  # legend entries: dots of a visible size
        view.dots([], [], color=RED, size=6, label="beyond 5σ")
        if row == 0:
            view.dots([], [], color="#222222", size=10, marker="+", label="hard iron b\n(projections)")
        else:
            view.line([], [], color="#222222", width=0.8, label="unit circle\n(projections)")
        view.legend = True
    return fig


def figure_norm_error(t: np.ndarray, raw: np.ndarray, result, time_axis: bool = True) -> Figure:
    """F - ||m|| per sample: raw (scaled uniformly), the algebraic start and after calibration, on
    one scale (set by the raw reading's spread; outliers beyond it clip)."""
    F = result.field_norm
    norm = np.linalg.norm(raw, axis=1)
    start = F - np.linalg.norm(result.model.apply(result.initial_theta, raw), axis=1)
    panels = (
        (F - norm * F / np.median(norm), "raw reading, scaled uniformly to the field norm"),
        (start, "algebraic ellipsoid fit (the start)"),
        (result.norm_error(raw), f"after calibration ({result.estimation})"),
    )
    units = result.field_units if result.field_units != "1" else "1 = field norm"
    spread = [float(1.4826 * np.median(np.abs(err - np.median(err)))) for err, _ in panels]
    lim = max(float(np.quantile(np.abs(panels[0][0]), 0.995)) * 1.15, 8 * spread[-1], 1e-12)
    fig = Figure(1100, 750, "mag_norm_error")
    grid = fig.grid(3, 1, left=100, right=30, hspace=45, sharex=True, sharey=True)
    for (ax,), (err, title), med in zip(grid, panels, spread):
        ax.dots(t, np.clip(err, -lim, lim), size=2.5, color="#737373")
        ax.hline(0.0, width=0.7)
        rms = float(np.sqrt(np.mean(err**2)))
        clipped = int(np.count_nonzero(np.abs(err) > lim))
        ax.title = (f"F − ‖m‖, {title}: RMS {rms:.4g}, robust σ {med:.3g} [{units}]"
                    + (f"; {clipped} beyond the scale, drawn at its edge" if clipped else ""))
        ax.ylabel = f"F − ‖m‖ [{units}]"
    grid[0][0].y.fixed = (-lim, lim)
    grid[-1][0].xlabel = "time [s]" if time_axis else "sample [index]"
    return fig


def figure_dip(align) -> Figure:
    k = np.arange(len(align.angles_after_deg))
    fig = Figure(1100, 380, "mag_dip")
    ((ax,),) = fig.grid(left=110, right=230)
    ax.dots(k, align.angles_before_deg - 90.0, size=7, color="#999999",
            label=f"R = I\n(spread {align.residual_rms_deg_before:.3f}°)")
    ax.dots(k, align.angles_after_deg - 90.0, size=7, color=BLUE,
            label=f"R_body_mag estimated\n(spread {align.residual_rms_deg:.3f}°)")
    ax.hline(align.dip_deg, color=ORANGE, style="--", width=1.2,
             label=f"dip {align.dip_deg:.3f}\n± {align.psi_sigma_deg:.3f}°")
    ax.x.integer = True
    ax.xlabel = "static pose [index]"
    ax.ylabel = "dip: angle of the field below\nthe horizontal of gravity [deg]"
    ax.title = "Dip angle per static pose: it is the same in every pose once the magnetometer is aligned"
    ax.legend = True
    return fig


def parameter_rows(result, reference: dict | None = None) -> list[tuple[str, str, str, str]]:
    """(name, value, 1-sigma, reference) per magnetometer parameter."""
    ref = (reference or {}).get("magnetometer", {})
    rows = []
    T, sT, sig, m = result.T, result.sigma_T(), result.sigma, result.model.m
    pairs = ((0, 1), (0, 2), (1, 2)) if result.model.structure == "symmetric" else \
        ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))
    for i, j in pairs:
        refv = f"{ref['T'][i][j]:.4g}" if "T" in ref else ""
        rows.append((f"T[{i}][{j}]", f"{T[i, j]:+.6f}", f"{sT[i, j]:.2g}", refv))
    ku = f"{result.field_units if result.field_units != '1' else '1'} per {result.units}"
    for k, axis in enumerate("xyz"):
        refv = f"{ref['K'][k]:.6g}" if "K" in ref else ""
        rows.append((f"K_{axis} [{ku}]", f"{result.K[k]:.6g}", f"{sig[m + k]:.2g}", refv))
    for k, axis in enumerate("xyz"):
        refv = f"{ref['b'][k]:.6g}" if "b" in ref else ""
        rows.append((f"b_{axis} [{result.units}]", f"{result.b[k]:.6g}", f"{sig[m + 3 + k]:.2g}", refv))
    return rows


def alignment_rows(align, reference: dict | None = None) -> list[tuple[str, str, str, str]]:
    ref = (reference or {}).get("magnetometer", {})
    rows = []
    if not align.in_T:
        ref_rpy = ref.get("R_body_mag_rpy_deg")
        for k, name in enumerate(("roll", "pitch", "yaw")):
            refv = f"{ref_rpy[k]:.4f}" if ref_rpy else ""
            rows.append((f"R_body_mag {name} [deg]", f"{align.rpy_deg[k]:+.4f}", f"{align.rpy_sigma_deg[k]:.2g}", refv))
    refv = f"{ref['dip_deg']:.4f}" if "dip_deg" in ref else ""
    rows.append(("dip [deg]", f"{align.dip_deg:+.4f}", f"{align.psi_sigma_deg:.2g}", refv))
    return rows


def mag_report(out: Path, stream: Stream, result, align, reference: dict | None) -> ReportSection:
    raw = np.asarray(stream.values, float)[result.index]
    t = np.asarray(stream.t, float)[result.index]
    figure_sphere(raw, result).save(out / "mag_sphere.svg")
    figure_norm_error(t - t[0], raw, result, time_axis=bool(np.any(np.diff(t) != 1.0))).save(out / "mag_norm_error.svg")
    units = result.field_units if result.field_units != "1" else "(normalised)"
    text = (
        f"<p>{len(raw)} samples; raw units: {html.escape(result.units_note)}. Model: {html.escape(result.mode)}, "
        f"T {result.model.structure}; estimation: {html.escape(result.estimation)}. Field norm {result.field_norm:g} {units}; "
        f"norm residual RMS over all samples {result.residual_rms:.4g} ({result.residual_rms_initial:.4g} for the "
        f"algebraic ellipsoid fit, {result.residual_rms_raw:.4g} raw); over the samples within 3σ "
        f"{result.residual_rms_inliers:.4g} ({result.residual_rms_initial_inliers:.4g} for the algebraic fit); "
        f"noise σ {result.noise_sigma:.3g} per sample; {result.outliers} samples beyond 5σ (kernel "
        f"{result.kernel.kind}, k = {result.kernel.k:g}); a-posteriori variance factor {result.variance_factor:.3g}. "
        f"Coverage: {100 * result.coverage.share:.0f}% of {result.coverage.cells} cells of the sphere of directions.</p>"
        + _table(parameter_rows(result, reference), reference)
    )
    images = [("mag_sphere.svg", "Raw samples (top) and calibrated ones on the unit sphere (bottom): three "
                                 "projections and a 3-D view"),
              ("mag_norm_error.svg", "Norm error per sample: the raw reading, the algebraic start, and after calibration")]
    if align is not None:
        figure_dip(align).save(out / "mag_dip.svg")
        text += (
            f"<h3>Alignment to the IMU</h3><p>{len(align.poses.a)} static poses of the accelerometer (detector "
            f"multiplier {align.multiplier:g}); accelerometer {html.escape(align.accel_source)}. "
            + ("T is general: it maps the magnetometer into the body frame, so R_body_mag is the identity. "
               if align.in_T else
               "R_body_mag = <code>" + html.escape(np.array2string(align.R, precision=6, suppress_small=True)) + "</code>. ")
            + f"Dip-angle spread over the poses {align.residual_rms_deg_before:.3f}° before, {align.residual_rms_deg:.3f}° "
              f"after; variance factor {align.variance_factor:.3g}.</p>"
            + _table(alignment_rows(align, reference), reference)
        )
        images.append(("mag_dip.svg", "Dip angle per static pose, before and after the alignment"))
    for note in result.notes:
        text += f"<p><b>Note.</b> {html.escape(note)}</p>"
    return ReportSection("Magnetometer", text, images)


def exports_section(exports: dict) -> ReportSection:
    items = []
    for name in ("ardupilot", "px4"):
        info = exports.get(name)
        if not info:
            continue
        params = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.6g}</td></tr>" for k, v in info["params"].items())
        notes = "".join(f"<li>{html.escape(n)}</li>" for n in info["notes"])
        items.append(f"<h3><code>{html.escape(info['file'])}</code></h3><p>{html.escape(info['formula'])}</p>"
                     f"<table><tr><th>parameter</th><th>value</th></tr>{params}</table>"
                     + (f"<ul>{notes}</ul>" if notes else ""))
    if exports.get("skipped"):
        items.append(f"<p>Not written: {html.escape(exports['skipped'])}</p>")
    return ReportSection("Autopilot exports", "".join(items))


__all__ = ["mag_report", "exports_section", "parameter_rows", "alignment_rows"]
