"""The GNSS pipeline's files: ``positions.csv``, the ``gnss:`` section of ``calibration.yaml``, and
the report (skyplot, satellites and DOP over time, residuals per satellite, east-north scatter).

The report's plots are SVGs drawn by :mod:`calibgraph.svgplot`, as the IMU and flight reports'
are: each is built by a ``figure_*`` function that returns the :class:`~calibgraph.svgplot.Figure`
(its axes' labels, limits and series can be read before it is written), written as ``NAME.svg``
beside ``report.html``, which shows it inline. SVG drawing needs no plotting library: importing
matplotlib and ``savefig`` took four fifths of a run on the bundled GEONET hour. The skyplot is
drawn on equal-aspect axes without a frame: north up, east right, the zenith at the centre, the
zenith distance (90° − elevation) as the radius, elevation rings and azimuth spokes labelled."""

from __future__ import annotations

import html
from collections import Counter
from pathlib import Path

import numpy as np

from calibgraph import svgplot
from calibgraph.gnss import corrections
from calibgraph.gnss.observations import SYSTEM_NAMES
from calibgraph.pipelines.base import Context, ReportSection
from calibgraph.pipelines.stages.report import save_figure, write_html
from calibgraph.pipelines.stages.results import vec, write_calibration
from calibgraph.pipelines.stages.gnss_solution import gps_date
from calibgraph.svgplot import Figure

POSITIONS_HEADER = "t_gps,x,y,z,lat_deg,lon_deg,h_m,clock_m,n_sats,pdop,sigma_e,sigma_n,sigma_u"
SYSTEM_COLORS = {"G": "#1f77b4", "E": "#2ca02c", "C": "#d62728", "R": "#9467bd", "J": "#ff7f0e"}
# one colour a satellite (matplotlib's default cycle, which the PNGs had); past ten, squares
SAT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
              "#17becf")
DOP_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c")  # PDOP, HDOP, VDOP
SNAPSHOT, SMOOTHED, MEAN, REFERENCE = "#7f7f7f", "#1f77b4", "#d62728", "#2ca02c"
MINUTES = "time from the first epoch [min]"


def _track(ctx: Context):
    """Per epoch of the chosen solution: times, ECEF, ENU covariance, clock of the first system, ok."""
    sol = ctx.results["gnss_solution"]
    snap, sm = sol.snapshot, sol.smoothed
    if sm is None:
        return snap.times, snap.position, snap.enu_covariance(), snap.clock[:, 0], snap.ok
    llh = corrections.ecef_to_llh(sm.position)
    rot = corrections.enu_rotation(llh[:, 0], llh[:, 1])
    return sm.times, sm.position, rot @ sm.position_cov @ np.swapaxes(rot, 1, 2), sm.clock[:, 0], \
        np.ones(len(sm.times), bool)


def _reference(ctx: Context) -> tuple[np.ndarray | None, str]:
    ref = ctx.config.gnss.reference_position
    obs = ctx.results["gnss_data"].obs
    if ref == "header":
        if obs.approx_position is None or np.linalg.norm(obs.approx_position) < 6e6:
            return None, "header (the observation file has no APPROX POSITION XYZ)"
        return np.asarray(obs.approx_position, float), "the observation file's APPROX POSITION XYZ"
    if isinstance(ref, list):
        return np.asarray(ref, float), "gnss.reference_position"
    return None, ""


def section(ctx: Context) -> dict:
    sol = ctx.results["gnss_solution"]
    snap, sm, rows = sol.snapshot, sol.smoothed, sol.snapshot.rows
    times, position, cov_enu, clock, ok = _track(ctx)
    mean = position[ok].mean(axis=0)
    llh = corrections.ecef_to_llh(mean)[0]
    rot = corrections.enu_rotation(llh[:1], llh[1:2])[0]
    snap_enu = (snap.position[snap.ok] - mean) @ rot.T
    if sm is None:
        sigma = snap_enu.std(axis=0, ddof=1) if snap.ok.sum() > 1 else np.sqrt(np.diag(cov_enu[ok][0]))
        meaning = "the scatter of the per-epoch positions: what one epoch's position is good to"
    elif ctx.config.gnss.motion == "static" and sm.static_covariance is not None:
        llh0 = corrections.ecef_to_llh(position[:1])[0]
        r0 = corrections.enu_rotation(llh0[:1], llh0[1:2])[0]
        sigma = np.sqrt(np.diag(r0 @ sm.static_covariance @ r0.T))
        meaning = ("the static position's sigma with each satellite's orbit, clock and atmosphere errors constant "
                   "along its arc (sandwich covariance); sigma_white_enu_m: all errors white (the graph's marginal)")
    elif ctx.config.gnss.motion == "static":
        sigma = np.sqrt(np.diag(cov_enu[0]))
        meaning = "the marginal sigma of the one static position"
    else:
        sigma = np.sqrt(np.mean(np.diagonal(cov_enu, axis1=1, axis2=2), axis=0))
        meaning = "the RMS over epochs of each epoch's marginal sigma"
    residual = sm.residual if sm is not None else rows.residual
    used = np.isfinite(residual)
    names = rows.sat_names
    constellations = rows.constellations(residual)
    clocks = sm.clock[:, :len(rows.systems)] if sm is not None else snap.clock
    isb = {}
    for i, s in enumerate(rows.systems[1:], start=1):
        d = clocks[:, i] - clocks[:, 0]
        if np.any(np.isfinite(d)):
            isb[f"{s}-{rows.systems[0]}"] = float(np.nanmedian(d))
    excluded = [{"t_gps": float(rows.times[rows.epoch[i]]), "satellite": str(names[i]),
                 "residual_m": float(rows.residual[i]) if np.isfinite(rows.residual[i]) else None}
                for i in np.flatnonzero(rows.excluded)]
    failed = Counter(snap.status[~snap.ok])
    out = {
        "mode": ctx.config.gnss.mode,
        "motion": ctx.config.gnss.motion if sm is not None else None,
        "epochs": int(len(snap.times)),
        "epochs_solved": int(ok.sum()),
        "epochs_without_position": {str(k): int(v) for k, v in failed.items()},
        "first_epoch_gpst": gps_date(times[0]),
        "last_epoch_gpst": gps_date(times[-1]),
        "mean_ecef": vec(mean),
        "mean_llh": [float(np.rad2deg(llh[0])), float(np.rad2deg(llh[1])), float(llh[2])],
        "sigma_enu_m": vec(sigma),
        "sigma_meaning": meaning,
        "sigma_white_enu_m": vec(np.sqrt(np.diag(cov_enu[0]))) if sm is not None and ctx.config.gnss.motion == "static"
        else None,
        "scatter_enu_m": vec(snap_enu.std(axis=0, ddof=1)) if len(snap_enu) > 1 else None,
        "residual_rms_m": float(np.sqrt(np.mean(residual[used] ** 2))),
        "chi2_per_dof": float(np.nansum((residual / rows.sigma) ** 2) / max(1, used.sum() - 3 - len(rows.systems)))
        if sm is None else float(sm.chi2 / max(sm.dof, 1)),
        "excluded": excluded,
        "constellations": constellations,
        "inter_system_bias_m": isb,
        "pdop_median": float(np.nanmedian(snap.dop[snap.ok, 1])) if snap.ok.any() else None,
        "elevation_mask_deg": sol.options.elevation_mask_deg,
        "clock_breaks_gpst": [gps_date(t) for t in sm.clock_breaks] if sm is not None else [],
        "units": {"mean_ecef": "m", "mean_llh": "deg, deg, m (WGS84 ellipsoidal height)", "sigma_enu_m": "m",
                  "residual_rms_m": "m, measured minus modelled corrected pseudorange",
                  "inter_system_bias_m": "m, clock of the system minus that of the first, median over epochs"},
    }
    ref, source = _reference(ctx)
    if ref is not None:
        r_llh = corrections.ecef_to_llh(ref)[0]
        r_rot = corrections.enu_rotation(r_llh[:1], r_llh[1:2])[0]
        err = (position[ok] - ref) @ r_rot.T
        out["reference"] = {
            "source": source, "position_ecef": vec(ref),
            "mean_error_enu_m": vec(err.mean(axis=0)),
            "error_of_mean_3d_m": float(np.linalg.norm(err.mean(axis=0))),
            "rms_3d_m": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
            "rms_horizontal_m": float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))),
            "rms_vertical_m": float(np.sqrt(np.mean(err[:, 2] ** 2))),
        }
    return out


def write_positions(ctx: Context) -> None:
    times, position, cov_enu, clock, ok = _track(ctx)
    snap = ctx.results["gnss_solution"].snapshot
    llh = corrections.ecef_to_llh(position)
    sig = np.sqrt(np.clip(np.diagonal(cov_enu, axis1=1, axis2=2), 0, None))
    n_sats = snap.n_sats if len(snap.n_sats) == len(times) else np.zeros(len(times), int)
    lines = [POSITIONS_HEADER]
    for k in np.flatnonzero(ok):
        lines.append(f"{times[k]:.3f},{position[k, 0]:.4f},{position[k, 1]:.4f},{position[k, 2]:.4f},"
                     f"{np.rad2deg(llh[k, 0]):.9f},{np.rad2deg(llh[k, 1]):.9f},{llh[k, 2]:.4f},{clock[k]:.4f},"
                     f"{n_sats[k]},{snap.dop[k, 1]:.3f},{sig[k, 0]:.4f},{sig[k, 1]:.4f},{sig[k, 2]:.4f}")
    (ctx.out / "positions.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def write(ctx: Context, model_text: str, frames: str) -> None:
    gnss = section(ctx)
    ctx.results["gnss"] = gnss
    write_positions(ctx)
    ctx.dataset.notes.extend(ctx.results["gnss_data"].notes + ctx.results["gnss_solution"].snapshot.notes)
    write_calibration(ctx, model_text, frames, {"gnss": gnss})


# ---- report -------------------------------------------------------------------------------------

def figure_skyplot(rows, mask_deg: float) -> Figure:
    """Each satellite's track over the sky (the rows with an azimuth), coloured by system and
    named at its last point, and the elevation mask: on equal-aspect axes, north up, east right,
    the zenith at the centre and the radius the zenith distance (90° − elevation, degrees)."""
    fig = Figure(820, 680, "skyplot")
    ax = fig.add_axes(50, 45, 560, 560)
    ax.frame, ax.equal = False, True
    ax.x.fixed = ax.y.fixed = (-100.0, 100.0)
    label_at = np.deg2rad(22.5)  # the rings' labels: between the north and north-east spokes
    ring = np.linspace(0, 2 * np.pi, 361)
    for el in (0, 30, 60):  # the horizon (0°) solid, the others light
        ax.line((90 - el) * np.sin(ring), (90 - el) * np.cos(ring), color="#444" if el == 0 else "#c8c8c8",
                width=1.0 if el == 0 else 0.8)
    for el in (0, 30, 60, 90):
        ax.text((90 - el) * np.sin(label_at), (90 - el) * np.cos(label_at), f"{el}°", color="#666", size=10,
                anchor="start", dx=3, dy=3)
    for az in range(0, 360, 45):  # spokes from the zenith to the horizon, named outside it
        a = np.deg2rad(az)
        ax.line([0.0, 90 * np.sin(a)], [0.0, 90 * np.cos(a)], color="#c8c8c8", width=0.8)
        name = {0: "N 0°", 90: "E 90°", 180: "S 180°", 270: "W 270°"}.get(az, f"{az}°")
        anchor = "middle" if az in (0, 180) else ("start" if az < 180 else "end")
        ax.text(96 * np.sin(a), 96 * np.cos(a), name, color=svgplot.TEXT, size=11, anchor=anchor, dy=-4)
    ok = np.isfinite(rows.az) & np.isfinite(rows.el)
    names = rows.sat_names
    zenith = 90 - np.rad2deg(rows.el)
    x, y = zenith * np.sin(rows.az), zenith * np.cos(rows.az)
    first = np.array([str(n)[:1] for n in names])
    for system in sorted(set(first[ok])):  # one series a system: its legend entry
        m = ok & (first == system)
        count = len(set(names[m]))
        ax.dots(x[m], y[m], color=SYSTEM_COLORS.get(system, "#000"), size=2.5,
                label=f"{SYSTEM_NAMES.get(system, system)} ({count} satellite{'s' if count != 1 else ''})")
    for sat in sorted(set(names[ok])):
        last = np.flatnonzero(ok & (names == sat))[-1]
        ax.text(float(x[last]), float(y[last]), str(sat), size=9, anchor="start", dx=3, dy=2)
    ax.line((90 - mask_deg) * np.sin(ring), (90 - mask_deg) * np.cos(ring), color="#808080", width=1.0, style="--",
            label=f"elevation mask {mask_deg:g}°")
    ax.xlabel = "spokes: azimuth [deg], clockwise from north\nrings: elevation [deg], 90° at the zenith (centre)"
    ax.title = "Satellites seen (elevation, azimuth); colour by system"
    ax.legend = True
    return fig


def _steps(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A step line through (t, v) that changes value half-way between samples (matplotlib's
    ``step(where="mid")``)."""
    t, v = np.asarray(t, float), np.asarray(v, float)
    if len(t) < 2:
        return t, v
    mid = (t[1:] + t[:-1]) / 2
    return np.r_[t[0], np.repeat(mid, 2), t[-1]], np.repeat(v, 2)


def figure_satellites_dop(snap) -> Figure:
    """Satellites used per epoch (whole numbers) and the PDOP, HDOP and VDOP, on one time scale."""
    t = (snap.times - snap.times[0]) / 60
    fig = Figure(1100, 520, "satellites_dop")
    (a1,), (a2,) = fig.grid(2, 1, right=150, hspace=16, sharex=True)
    a1.line(*_steps(t, snap.n_sats), color="#000", width=1.5, label="satellites used")
    a1.y.integer = True
    a1.ylabel = "satellites used [count]"
    a1.title = "Satellites used per epoch and dilution of precision"
    a1.legend = True
    for j, name, color in ((1, "PDOP", DOP_COLORS[0]), (2, "HDOP", DOP_COLORS[1]), (3, "VDOP", DOP_COLORS[2])):
        a2.line(t, snap.dop[:, j], color=color, width=1.2, label=name)
    a2.ylabel = "DOP [1]"
    a2.xlabel = MINUTES
    a2.legend = True
    return fig


def _box(values: np.ndarray) -> tuple[float, float, float, float, float]:
    """matplotlib's boxplot of ``values`` (no fliers): the whiskers' ends (the furthest values
    within 1.5 interquartile ranges of the box), the quartiles and the median."""
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    iqr = q3 - q1
    inside = values[(values >= q1 - 1.5 * iqr) & (values <= q3 + 1.5 * iqr)]
    return float(inside.min()), float(q1), float(med), float(q3), float(inside.max())


def figure_residuals(rows, residual: np.ndarray) -> Figure:
    """Each used measurement's residual over time, one colour a satellite (named in the legend and
    under its box), the excluded ones crossed at their residual (at 0 where it is not finite);
    beside it each satellite's box plot, on the same residual scale."""
    names = rows.sat_names
    t = (rows.times[rows.epoch] - rows.times[0]) / 60
    ok = np.isfinite(residual)
    sats = sorted(set(names[ok]))
    entries = len(sats) + 1
    fig = Figure(1200, max(480, int(130 + 19 * entries)), "residuals")
    legend = 30 + max((svgplot.text_width(s, svgplot.FONT - 1) for s in sats + ["excluded (00)"]), default=0)
    (a1, a2), = fig.grid(1, 2, left=95, right=25, top=45, bottom=75, wspace=legend + 80, width_ratios=[3, 2],
                         sharey=True)
    styles = [(SAT_COLORS[k % len(SAT_COLORS)], "o" if k < len(SAT_COLORS) else "s") for k in range(len(sats))]
    for sat, (color, marker) in zip(sats, styles):
        m = ok & (names == sat)
        a1.dots(t[m], residual[m], color=color, size=3.0, marker=marker, label=sat)
    ex = rows.excluded
    a1.dots(t[ex], np.nan_to_num(rows.residual[ex]), color="#000", size=7, marker="x",
            label=f"excluded ({int(ex.sum())})")
    a1.xlabel = MINUTES
    a1.ylabel = "residual (measured − model) [m]"
    a1.title = "Pseudorange residuals"
    a1.legend = True
    for k, (sat, (color, _)) in enumerate(zip(sats, styles)):
        lo, q1, med, q3, hi = _box(residual[ok & (names == sat)])
        a2.line([k - 0.3, k + 0.3, k + 0.3, k - 0.3, k - 0.3], [q1, q1, q3, q3, q1], color=color, width=1.3)
        a2.line([k - 0.3, k + 0.3], [med, med], color=color, width=2.5)
        a2.line([k, k, np.nan, k, k], [q1, lo, np.nan, q3, hi], color=color, width=1.0)
        a2.line([k - 0.15, k + 0.15, np.nan, k - 0.15, k + 0.15], [lo, lo, np.nan, hi, hi], color=color, width=1.0)
    a2.x.fixed = (-0.7, len(sats) - 0.3)
    a2.x.ticks_at = [(float(k), str(s)) for k, s in enumerate(sats)]
    a2.xticks_vertical = len(sats) * svgplot.text_width("G00", svgplot.FONT - 1) > 0.8 * a2.box[2]
    a2.xlabel = "satellite [system, PRN]"
    a2.ylabel = "residual [m]"
    a2.title = "per satellite: median, quartiles (box), furthest within 1.5 IQR (whiskers)"
    return fig


def figure_scatter(ctx: Context, gnss: dict) -> Figure:
    """The snapshot positions (and the smoothed track or position) in east-north metres from the
    reference position where there is one, else from the mean; to scale."""
    sol = ctx.results["gnss_solution"]
    snap, sm = sol.snapshot, sol.smoothed
    mean = np.asarray(gnss["mean_ecef"])
    ref, _ = _reference(ctx)
    centre = ref if ref is not None else mean
    llh = corrections.ecef_to_llh(centre)[0]
    rot = corrections.enu_rotation(llh[:1], llh[1:2])[0]
    e = (snap.position[snap.ok] - centre) @ rot.T
    fig = Figure(820, 680, "scatter_en")
    ((ax,),) = fig.grid(left=80, right=210, top=45, bottom=60)
    ax.dots(e[:, 0], e[:, 1], color=SNAPSHOT, size=3.5, label=f"snapshot epochs ({len(e)})")
    if sm is not None:
        s = (sm.position - centre) @ rot.T
        if ctx.config.gnss.motion == "kinematic":
            ax.line(s[:, 0], s[:, 1], color=SMOOTHED, width=1.5, path=True, label="smoothed")
        else:
            ax.dots(s[:, 0], s[:, 1], color=SMOOTHED, size=8, label="smoothed")
    m = (mean - centre) @ rot.T
    ax.dots([m[0]], [m[1]], color=MEAN, size=16, marker="+", label="mean")
    if ref is not None:
        ax.dots([0.0], [0.0], color=REFERENCE, size=16, marker="*", label="reference")
    ax.equal = True
    ax.xlabel, ax.ylabel = "east [m]", "north [m]"
    ax.title = "Positions, east-north" + (" from the reference" if ref is not None else " from the mean")
    ax.legend = True
    return fig


def report(ctx: Context, figures: dict[str, Figure] | None = None) -> None:
    """The plots (SVG) and ``report.html`` into ``ctx.out``; the figures also into ``figures`` by
    file name, for a caller that reads them back."""
    gnss = ctx.results["gnss"]
    sol = ctx.results["gnss_solution"]
    rows = sol.snapshot.rows
    residual = sol.smoothed.residual if sol.smoothed is not None else rows.residual
    out = Path(ctx.out)
    save_figure(figure_skyplot(rows, sol.options.elevation_mask_deg), out, figures)
    save_figure(figure_satellites_dop(sol.snapshot), out, figures)
    save_figure(figure_residuals(rows, residual), out, figures)
    save_figure(figure_scatter(ctx, gnss), out, figures)
    table = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>" for k, v in (
        ("mode", gnss["mode"] + (f" ({gnss['motion']})" if gnss["motion"] else "")),
        ("epochs solved", f"{gnss['epochs_solved']} of {gnss['epochs']}"),
        ("mean position (lat, lon, h)", ", ".join(f"{v:.8f}" for v in gnss["mean_llh"][:2]) + f", {gnss['mean_llh'][2]:.3f} m"),
        ("1-sigma east, north, up", " ".join(f"{v:.3f}" for v in gnss["sigma_enu_m"]) + " m"),
        ("residual RMS", f"{gnss['residual_rms_m']:.3f} m"),
        ("excluded measurements", len(gnss["excluded"])),
    ))
    ref = gnss.get("reference")
    if ref:
        table += (f"<tr><td>error vs reference ({html.escape(ref['source'])})</td><td>3D RMS {ref['rms_3d_m']:.3f} m, "
                  f"horizontal {ref['rms_horizontal_m']:.3f} m, vertical {ref['rms_vertical_m']:.3f} m</td></tr>")
    sections = [
        ReportSection("Solution", f"<table>{table}</table>", [("scatter_en.svg", "Positions in east-north")]),
        ReportSection("Satellites", "", [("skyplot.svg", "Skyplot of the satellites used"),
                                         ("satellites_dop.svg", "Satellites and DOP over time")]),
        ReportSection("Residuals", "", [("residuals.svg", "Pseudorange residuals per satellite")]),
    ]
    write_html(ctx.out / "report.html", "calibgraph GNSS positions", ctx.results["calibration"], sections)
