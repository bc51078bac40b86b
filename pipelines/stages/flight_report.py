"""Flight report: the track over the GPS fixes, the altitude, the bias tracks, the GPS residuals
against the noise model, and the parameter table, as SVGs (:mod:`calibgraph.svgplot`) and
``report.html`` beside them, which shows them inline. Where the log has them, the aiding sensors
too: each height sensor against the estimated height, the barometer's and the magnetometer's bias
tracks, the magnetometer's residuals, and what each sensor told the graph. A log without them gets
the same report as before.

Each plot is built by a ``figure_*`` function that returns the :class:`~calibgraph.svgplot.Figure`
(its axes' labels, limits and series can be read before it is written) and written as
``NAME.svg``. SVG drawing needs no plotting library: matplotlib's import and ``savefig`` took two
thirds of a run on the bundled PX4 flight. The figures keep every sample; long series are cut to
the axes' pixels when drawn (``svgplot.envelope``, ``thin_points``, ``thin_path``)."""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from calibgraph import svgplot
from calibgraph.pipelines.base import Context, ReportSection
from calibgraph.pipelines.stages import flight_results
from calibgraph.pipelines.stages.report import COLORS, html_table, save_figure, write_html
from calibgraph.svgplot import Axes, Figure

OUTLIER_CHI2 = 16.27  # chi-square, 3 dof, 0.999 (as flight_results counts them)
CHI2_MAX = 20.0  # the histogram's range; beyond it, counted in the legend
TRACK, FIXES, OUTLIER, REFERENCE = "#1f77b4", "#8c8c8c", "#d62728", "#ff7f0e"
NOISE_BAND, STILL, HISTOGRAM = "#d1d1d1", "#ebebeb", "#9ecae1"
AXES_NED = ("north", "east", "down")
SENSOR_COLORS = {"baro": "#9467bd", "range": "#17becf", "laser": "#8c564b"}
SENSOR_NAMES = {"gps": "GPS position", "gps_velocity": "GPS velocity", "baro": "barometer", "range": "range finder",
                "laser": "2D laser", "mag": "magnetometer", "odometry": "wheel odometry"}
OUTLIER_SIGMA = 3.0  # a sample beyond 3 sigma is an outlier (as flight_results counts them)
WHITENED_MAX = 5.0  # the whitened histogram's range, in sigmas
LEFT, RIGHT = 95, 280  # px: room for the tick and axis labels on the left, the legends on the right
DOT = 3.0  # px: a GPS fix's or a sample's dot


def _time_origin(t_first: float) -> float:
    """Times are plotted on the log's clock where it starts near zero, else from the first keyframe."""
    return 0.0 if abs(t_first) < 60.0 else float(t_first)


def _time_label(t0: float) -> str:
    return "time on the log clock [s]" if t0 == 0.0 else f"time [s] from t = {t0:.2f} s on the log clock"


def _shade_still(ax: Axes, start, t0: float) -> None:
    still = getattr(start, "still", None)
    if still is not None:
        ax.spans(still.start - t0, still.end - t0, color=STILL, label="still (start values)")


def _column(fig: Figure, ratios: list[float], gaps: list[float], *, top: float = 45, bottom: float = 60,
            left: float = LEFT, right: float = RIGHT) -> list[Axes]:
    """Axes stacked down the figure: heights in ``ratios`` of what the ``gaps`` (px, one fewer)
    and the margins leave."""
    height = fig.height - top - bottom - sum(gaps)
    r = np.asarray(ratios, float)
    heights = height * r / r.sum()
    axes, y = [], float(top)
    for k, h in enumerate(heights.tolist()):
        axes.append(fig.add_axes(left, y, fig.width - left - right, h))
        y += h + (gaps[k] if k < len(gaps) else 0.0)
    return axes


def _share_time(axes: list[Axes], t0: float) -> None:
    """One time scale for ``axes``, its tick labels and label on the lowest only."""
    svgplot.share([ax.x for ax in axes])
    for ax in axes[:-1]:
        ax.show_xticks = False
    axes[-1].xlabel = _time_label(t0)


def chi2_pdf(x: np.ndarray, dof: int = 3) -> np.ndarray:
    """Density of the chi-square distribution: x^(k/2-1) e^(-x/2) / (2^(k/2) Γ(k/2))."""
    x = np.asarray(x, float)
    k2 = dof / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(x > 0, x ** (k2 - 1.0) * np.exp(-x / 2.0) / (2.0 ** k2 * math.gamma(k2)), 0.0)
    return out


def normal_pdf(x: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * np.asarray(x, float) ** 2) / math.sqrt(2.0 * math.pi)


def reference_track(st, data) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The autopilot's own track (``reference``: px, py, pz NED in its frame) moved into ours by
    the mean offset over the keyframes both cover: (t, p (N, 3), offset)."""
    overlap = flight_results.reference_overlap(st, data)
    if overlap is None:
        return None
    rt, rp, inside, theirs = overlap
    offset = (st.p[inside] - theirs).mean(axis=0)
    return rt, rp + offset, offset


# -- the plots -------------------------------------------------------------------------------------


def figure_track(st, data, res: dict, ref) -> Figure:
    """North over east, to scale: the estimated track, the GPS fixes, the outliers and the reference."""
    out = res["chi2"] > OUTLIER_CHI2
    fig = Figure(950, 700, "flight_track")
    ((ax,),) = fig.grid(left=75, right=245, top=40, bottom=55)
    fixes = data.gps_ned[~out]
    ax.dots(fixes[:, 1], fixes[:, 0], color=FIXES, size=DOT, label=f"GPS fixes ({len(data.gps_t)})")
    if ref is not None:
        ax.line(ref[1][:, 1], ref[1][:, 0], color=REFERENCE, width=1.2, style="--", path=True,
                label="autopilot's estimate\n(moved by its mean offset)")
    ax.line(st.p[:, 1], st.p[:, 0], color=TRACK, width=1.1, path=True, label="estimated track (IMU)")
    if out.any():
        ax.dots(data.gps_ned[out, 1], data.gps_ned[out, 0], color=OUTLIER, size=7, marker="x",
                label=f"outliers: χ² > {OUTLIER_CHI2:g} ({int(out.sum())})")
    ax.dots(st.p[:1, 1], st.p[:1, 0], color="#000", size=10, marker="o-open", label="start")
    ax.dots(st.p[-1:, 1], st.p[-1:, 0], color="#000", size=10, marker="s-open", label="end")
    ax.equal = True
    ax.xlabel, ax.ylabel = "east [m]", "north [m]"
    ax.title = "Track over the GPS fixes (NED from the first fix)"
    ax.legend = True
    return fig


def figure_altitude(st, data, start, ref) -> Figure:
    t0 = _time_origin(st.t[0])
    fig = Figure(1100, 420, "flight_altitude")
    ((ax,),) = fig.grid(right=RIGHT, top=40)
    _shade_still(ax, start, t0)
    t, up, sig = st.t - t0, -st.p[:, 2], st.sigma[:, 2]
    ax.dots(data.gps_t - t0, -data.gps_ned[:, 2], color=FIXES, size=DOT, label="GPS fixes")
    if ref is not None:
        ax.line(ref[0] - t0, -ref[1][:, 2], color=REFERENCE, width=1.2, style="--",
                label="autopilot's estimate\n(moved by its mean offset)")
    if np.isfinite(sig).all():
        ax.band(t, up - sig, up + sig, color=TRACK, alpha=0.3, label="±1σ")
    ax.line(t, up, color=TRACK, width=1.1, label="estimated (IMU)")
    ax.xlabel = _time_label(t0)
    ax.ylabel = "altitude above the origin [m]"
    ax.title = (f"Altitude (−down); its 1σ {np.nanmedian(st.sigma[:, 2]):.2f} m median, "
                f"{np.nanmax(st.sigma[:, 2]):.2f} m at most")
    ax.legend = True
    return fig


def figure_biases(st, start) -> Figure:
    t0 = _time_origin(st.t[0])
    t = st.t - t0
    panels = (
        (st.ba, st.sigma[:, 10:13], 1.0, "accelerometer\nbias [m/s²]", "xyz", "{:+.3f}", True),
        (st.bg, st.sigma[:, 13:16], 180.0 / np.pi, "gyroscope\nbias [deg/s]", "xyz", "{:+.3f}", True),
        # the receiver bias's three bands nearly coincide (it starts at 0 by definition): outlines
        (st.gps_bias, st.sigma[:, 16:19], 1.0, "GPS receiver\nbias [m]", ("N", "E", "D"), "{:+.2f}", False),
    )
    fig = Figure(1100, 840, "flight_biases")
    axes = _column(fig, [1, 1, 1], [20, 20], top=40)
    _share_time(axes, t0)
    empty = []
    for ax, (value, sigma, scale, label, names, fmt, fill) in zip(axes, panels):
        _shade_still(ax, start, t0)
        ax.ylabel = label
        if not fill and not np.any(value) and not np.any(np.nan_to_num(sigma)):
            empty.append(ax)
            continue
        for i, name in enumerate(names):
            v, s = value[:, i] * scale, sigma[:, i] * scale
            if np.isfinite(s).all():
                if fill:
                    ax.band(t, v - s, v + s, color=COLORS[i], alpha=0.2)
                else:
                    ax.line(t, v - s, color=COLORS[i], width=0.7, style="--")
                    ax.line(t, v + s, color=COLORS[i], width=0.7, style="--")
            ax.line(t, v, color=COLORS[i], width=1.2,
                    label=f"{name}: {fmt.format(value[0, i] * scale)} → {fmt.format(value[-1, i] * scale)}")
        ax.legend = True
        ax.legend_title = "start → end;\n" + ("band" if fill else "dashed") + " ±1σ"
    for ax in empty:  # in the middle of the time axis the others set
        ax.y.fixed = (-1.0, 1.0)
        ax.text(float(np.mean(ax.xlim)), 0.0, "not estimated (gps.bias.model: none)", color="#666", size=12)
    axes[0].title = "Bias tracks (random walks) with their ±1σ"
    return fig


def _lim(r: np.ndarray, sigma: np.ndarray) -> float:
    """A symmetric axis limit for residuals: their robust spread or the noise model's, not the outliers."""
    ok = np.abs(r) <= OUTLIER_SIGMA * sigma
    inl = r[ok] if ok.any() else r
    mad = 1.4826 * np.median(np.abs(inl - np.median(inl))) if inl.size else 0.0
    return max(6.0 * mad, 3.0 * float(np.median(sigma)) if sigma.size else 0.0, 1e-4)


def _residual_panel(ax: Axes, t: np.ndarray, r: np.ndarray, sigma: np.ndarray, color: str, unit: str, name: str,
                    *, out: np.ndarray | None = None, lim: float | None = None, scale: float = 1.0,
                    fmt: str = "{:.3f}", sample: str = "sample", outlier: str | None = None,
                    labels: bool = True) -> None:
    """Residuals over time against the ±1σ of the noise model; outliers (``out``, by default
    beyond 3σ) crossed, clipped to the axis's edge; the legend (beside the axes) has the inliers'
    RMS as its last entry, the band and the dots only with ``labels``, the outliers unless
    ``outlier`` (their entry's text; by default their count) is empty."""
    order = np.argsort(t, kind="stable")
    t, r, sigma = t[order], r[order] * scale, sigma[order] * scale
    out = np.abs(r) > OUTLIER_SIGMA * sigma if out is None else np.asarray(out, bool)[order]
    lim = _lim(r, sigma) if lim is None else lim
    ax.band(t, -sigma, sigma, color=NOISE_BAND, label="±1σ of the noise model" if labels else "")
    ax.hline(0.0, color="#000", width=0.6)
    ti, ri = t[~out], r[~out]
    ax.dots(ti, ri, color=color, size=DOT, label=sample if labels else "")
    if out.any():
        many = out.sum() > 300  # a cloud of crosses hides the inliers: smaller ones
        what = f"beyond {OUTLIER_SIGMA:g}σ ({int(out.sum())})" if outlier is None else outlier
        ax.dots(t[out], np.clip(r[out], -0.97 * lim, 0.97 * lim), color=OUTLIER, size=4 if many else 6, marker="x",
                label=f"{what}\n(beyond the axis: on its edge)" if what else "")
    ax.y.fixed = (-lim, lim)
    rms = float(np.sqrt(np.mean(ri ** 2))) if ri.size else float("nan")
    beyond = int((np.abs(r) > lim).sum())
    more = f"; {beyond} beyond the axis" if beyond else ""
    ax.note(f"{name}: RMS {fmt.format(rms)} {unit}\n(inliers){more}")
    ax.legend = True


def figure_gps_residuals(data, res: dict, t0: float) -> Figure:
    raw, chi2 = res["raw"], res["chi2"]
    out = chi2 > OUTLIER_CHI2
    t = data.gps_t - t0
    fig = Figure(1100, 860, "flight_gps_residuals")
    *axes, hist = _column(fig, [1, 1, 1, 1.6], [12, 12, 90], top=40)
    _share_time(axes, t0)
    for i, ax in enumerate(axes):
        inl = raw[~out, i]
        mad = 1.4826 * np.median(np.abs(inl - np.median(inl))) if inl.size else 0.0
        lim = max(6.0 * mad, 3.0 * float(np.median(data.gps_sigma[:, i])), 1e-3)
        _residual_panel(ax, t, raw[:, i], data.gps_sigma[:, i], COLORS[i], "m", AXES_NED[i], out=out, lim=lim,
                        sample="fix", labels=i == 0,  # the same fixes on every axis: their entry once
                        outlier=f"outlier, χ² > {OUTLIER_CHI2:g}" if i == 0 else "")
        ax.ylabel = f"{AXES_NED[i]} [m]"
    axes[0].title = "GPS residuals: predicted antenna position − fix"

    c = chi2[res["dof"] == 3]
    bins = np.linspace(0.0, CHI2_MAX, 41)
    counts, _ = np.histogram(c, bins=bins)
    density = counts / max(len(c), 1) / (bins[1] - bins[0])
    hist.bars((bins[:-1] + bins[1:]) / 2, density, width=bins[1] - bins[0], color=HISTOGRAM,
              label=f"whitened residual² of each fix ({len(c)})")
    x = np.linspace(0.02, CHI2_MAX, 300)
    hist.line(x, chi2_pdf(x, 3), color="#000", width=1.4, label="χ²(3) density: what the\nnoise model claims")
    n_out = int((c > OUTLIER_CHI2).sum())
    hist.vline(OUTLIER_CHI2, color=OUTLIER, style="--", width=1.2,
               label=f"outlier threshold (p = 0.001):\n{n_out} beyond ({100.0 * n_out / max(len(c), 1):.1f}%, "
                     f"0.1% expected)")
    over = int((c > CHI2_MAX).sum())
    if over:
        hist.note(f"{over} beyond χ² = {CHI2_MAX:g} (not shown)")
    inl = c[c <= OUTLIER_CHI2]
    mean = float(np.mean(inl) / 3.0) if inl.size else float("nan")
    hist.x.fixed = (0.0, CHI2_MAX)
    hist.y.fixed = (0.0, max(0.3, 1.1 * float(density.max(initial=0.0))))
    hist.xlabel = "χ² of a fix: whitened squared residual, 3 dof [1]"
    hist.ylabel = "probability density [1]"
    hist.title = (f"Whitened residuals against the noise model: χ²/dof of the inliers {mean:.2f} "
                  "(1 if the sigmas are right)")
    hist.title_size = 12.0
    hist.legend = True
    return fig


# -- the aiding sensors ----------------------------------------------------------------------------


def _aiding(sol):
    """The solution's aiding sensors (``flight_sensors.Aiding``), or None."""
    builder = getattr(sol, "builder", None)
    return None if builder is None else builder.aid


def _sensor_offset(sol, name: str) -> float:
    return float(flight_results.constant(sol, f"{name}.time_offset")[0][0])


def height_series(sol, st) -> list[dict]:
    """Per height sensor present: its height on the state clock (the barometer's bias removed, a
    range sensor's corrected by its lever arm and the attitude), the estimate it measures, and the
    factor's residuals (predicted − measured)."""
    aid = _aiding(sol)
    if aid is None:
        return []
    out = []
    if aid.baro is not None and "baro_bias" in st.extra:
        tb, hb = flight_results.baro_height(sol, st)
        res = flight_results.batch_residuals(sol, "baro")
        out.append({
            "name": "baro", "label": "barometer (its bias removed)", "t": tb, "h": hb,
            "estimate": -st.p[:, 2], "estimate_sigma": st.sigma[:, 2],
            "estimate_label": "estimated height (−p_z)", "ylabel": "height above\nthe origin [m]",
            "res": res, "res_offset": _sensor_offset(sol, "baro"),
            "res_label": "residual [m]", "stream": aid.baro.stream,
        })
    if "ground_z" in st.extra:
        for group, label in (("range", "range finder"), ("laser", "2D laser (the scan's mean height)")):
            rh = flight_results._range_height(sol, st, group)
            if rh is None:
                continue
            res = flight_results.batch_residuals(sol, group)
            sensor = aid.range if group == "range" else aid.laser
            out.append({
                "name": group, "label": label + ",\nlever arm and attitude removed", "t": rh[0], "h": rh[1],
                "estimate": st.extra["ground_z"] - st.p[:, 2], "estimate_sigma": None,
                "estimate_label": "estimated height above\nthe ground (z_ground − p_z)",
                "ylabel": "height above\nthe ground [m]", "res": res, "res_offset": _sensor_offset(sol, group),
                "res_label": "residual along\nthe ray [m]", "stream": sensor.stream,
            })
    return out



def baro_minus_gps(sol, data, st, res_gps: dict, gps_offset: float):
    """The barometer's raw height minus the GPS height at each inlier fix (both on the state
    clock): the barometer's bias as the GPS alone sees it (plus the GPS's own vertical error)."""
    aid = _aiding(sol)
    if aid is None or aid.baro is None:
        return None
    tb = aid.baro.t - _sensor_offset(sol, "baro")
    tg = data.gps_t - gps_offset
    ok = (tg >= tb[0]) & (tg <= tb[-1]) & (res_gps["chi2"] <= OUTLIER_CHI2) & np.isfinite(data.gps_ned[:, 2])
    if ok.sum() < 3:
        return None
    return tg[ok], np.interp(tg[ok], tb, aid.baro.height) + data.gps_ned[ok, 2]




def figure_heights(st, series: list[dict], start) -> Figure:
    """Each height sensor against the height it measures, its residuals below."""
    t0 = _time_origin(st.t[0])
    n = len(series)
    fig = Figure(1100, 420 * n + 60, "flight_heights")
    ratios, gaps = [], []
    for i in range(n):
        ratios += [2.0, 1.0]
        gaps += [12.0] + ([50.0] if i < n - 1 else [])
    axes = _column(fig, ratios, gaps, top=40)
    _share_time(axes, t0)
    t = st.t - t0
    for i, s in enumerate(series):
        color = SENSOR_COLORS[s["name"]]
        ax, res_ax = axes[2 * i], axes[2 * i + 1]
        _shade_still(ax, start, t0)
        est, sig = s["estimate"], s["estimate_sigma"]
        if sig is not None and np.isfinite(sig).all():
            ax.band(t, est - sig, est + sig, color=TRACK, alpha=0.25, label="±1σ of the estimate")
        ax.line(t, est, color=TRACK, width=1.0, label=s["estimate_label"])
        ax.dots(s["t"] - t0, s["h"], color=color, size=DOT, label=f"{s['label']} ({len(s['t'])})")  # over the line
        ax.ylabel = s["ylabel"]
        stream = s["stream"].split(" (")[0]  # "baro[0] /baro", without the reader's long description
        name = SENSOR_NAMES[s["name"]]
        ax.title = f"{name[0].upper() + name[1:]} ({stream}) against the estimated height"
        ax.title_size = 12.0
        ax.legend = True
        res = s["res"]
        if res:
            _residual_panel(res_ax, res["t"] - s["res_offset"] - t0, res["raw"][:, 0], res["sigma"][:, 0], color,
                            "m", "residual", fmt="{:.3f}")
            res_ax.legend_title = "predicted − measured"
        res_ax.ylabel = s["res_label"]
    return fig


BARO_MINUS_GPS = "barometer − GPS height\nat each fix (the bias as\nthe GPS sees it)"


def figure_aiding_biases(sol, st, start, versus_gps, mag_units: str) -> tuple[Figure, list[str]]:
    """The barometer's bias (with the barometer − GPS height for comparison), the magnetometer's
    hard iron and the ground plane's height, each over the flight with its ±1σ band; returns the
    figure and the panels drawn."""
    from calibgraph.pipelines.stages.flight_graph import BARO_BIAS, MAG_BIAS

    t0 = _time_origin(st.t[0])
    t = st.t - t0
    panels = []
    baro = flight_results.chain(sol, BARO_BIAS) if "baro_bias" in st.extra else None
    if baro is not None:
        panels.append("baro")
    mag = flight_results.chain(sol, MAG_BIAS) if "bmx" in st.extra else None
    if mag is not None:
        panels.append("mag")
    ground = flight_results.ground_track(sol) if "ground_z" in st.extra else None
    if ground is not None:
        panels.append("ground")
    fig = Figure(1100, 100 + 290 * len(panels), "flight_aiding_biases")
    axes = _column(fig, [1.0] * len(panels), [20.0] * (len(panels) - 1), top=40)
    _share_time(axes, t0)
    for ax, name in zip(axes, panels):
        _shade_still(ax, start, t0)
        ax.legend = True
        if name == "baro":
            v, sg = baro[0][:, 0], baro[1][:, 0]
            if versus_gps is not None:
                ax.dots(versus_gps[0] - t0, versus_gps[1], color=FIXES, size=DOT, label=BARO_MINUS_GPS)
            if np.isfinite(sg).all():
                ax.band(t, v - sg, v + sg, color=SENSOR_COLORS["baro"], alpha=0.25, label="±1σ")
            ax.line(t, v, color=SENSOR_COLORS["baro"], width=1.3,
                    label=f"estimated: {baro[0][0, 0]:+.2f} → {baro[0][-1, 0]:+.2f} m")
            if versus_gps is not None:  # the GPS's scatter must not hide the track
                lo, hi = float(np.nanmin(v - np.nan_to_num(sg))), float(np.nanmax(v + np.nan_to_num(sg)))
                spread = np.percentile(versus_gps[1], [2, 98])
                pad = 0.1 * max(hi - lo, spread[1] - spread[0], 0.1)
                ax.y.fixed = (min(lo, spread[0]) - pad, max(hi, spread[1]) + pad)
            ax.ylabel = "barometer\nbias [m]"
            ax.legend_title = "height = −p_z + bias;\nstart → end"
        elif name == "mag":
            for i, a in enumerate("xyz"):
                v, sg = mag[0][:, i], mag[1][:, i]
                if np.isfinite(sg).all():
                    ax.band(t, v - sg, v + sg, color=COLORS[i], alpha=0.2)
                ax.line(t, v, color=COLORS[i], width=1.2, label=f"{a}: {mag[0][0, i]:+.4f} → {mag[0][-1, i]:+.4f}")
            ax.ylabel = f"magnetometer\nhard iron [{mag_units}]"
            ax.legend_title = "magnetometer frame;\nstart → end; band ±1σ"
        else:
            v, sg = ground[0], ground[1]
            if np.isfinite(sg).all():
                ax.band(t, v - sg, v + sg, color=SENSOR_COLORS["range"], alpha=0.25, label="±1σ")
            ax.line(t, v, color=SENSOR_COLORS["range"], width=1.3,
                    label=f"{ground[0][0]:+.2f} → {ground[0][-1]:+.2f} m")
            ax.y.invert = True  # NED z: down is down on the page
            ax.ylabel = "ground plane's NED z\n(down on the page) [m]"
            ax.legend_title = "under the vehicle;\nstart → end"
    axes[0].title = "Aiding sensors' bias tracks (random walks) with their ±1σ"
    return fig, panels


def figure_mag_residuals(st, res: dict, offset: float, units: str) -> Figure:
    """The in-flight magnetometer's residuals per axis over time, and the histogram of the
    whitened residuals against the standard normal the noise model claims."""
    t0 = _time_origin(st.t[0])
    t = res["t"] - offset - t0
    raw, sigma = res["raw"], res["sigma"]
    scale, unit = (1e3, "mG") if units.strip().lower() == "gauss" else (1.0, units)
    fig = Figure(1100, 860, "flight_mag_residuals")
    *axes, hist = _column(fig, [1, 1, 1, 1.6], [12, 12, 90], top=40)
    _share_time(axes, t0)
    for i, ax in enumerate(axes):
        _residual_panel(ax, t, raw[:, i], sigma[:, i], COLORS[i], unit, "xyz"[i], scale=scale, fmt="{:.2f}",
                        labels=i == 0)
        ax.ylabel = f"{'xyz'[i]} [{unit}]"
    axes[0].title = "Magnetometer residuals in flight: predicted field (R_bmᵀ Rᵀ m_e + b) − reading"

    w = (raw / sigma).ravel()
    bins = np.linspace(-WHITENED_MAX, WHITENED_MAX, 51)
    counts, _ = np.histogram(w, bins=bins)
    density = counts / max(len(w), 1) / (bins[1] - bins[0])
    hist.bars((bins[:-1] + bins[1:]) / 2, density, width=bins[1] - bins[0], color=HISTOGRAM,
              label=f"whitened residual, each axis ({len(w)})")
    x = np.linspace(-WHITENED_MAX, WHITENED_MAX, 300)
    hist.line(x, normal_pdf(x), color="#000", width=1.4, label="N(0, 1) density: what the\nnoise model claims")
    for sgn in (-1, 1):
        hist.vline(sgn * OUTLIER_SIGMA, color=OUTLIER, style="--", width=1.0,
                   label=f"±{OUTLIER_SIGMA:g}σ" if sgn > 0 else "")
    over = int((np.abs(w) > WHITENED_MAX).sum())
    if over:
        hist.note(f"{over} beyond ±{WHITENED_MAX:g}σ (not shown)")
    inl = w[np.abs(w) <= OUTLIER_SIGMA]
    std = float(np.std(inl)) if inl.size else float("nan")
    hist.x.fixed = (-WHITENED_MAX, WHITENED_MAX)
    hist.y.fixed = (0.0, max(0.5, 1.1 * float(density.max(initial=0.0))))
    hist.xlabel = f"residual / σ of the noise model (σ = {float(np.median(sigma)) * scale:.2g} {unit}) [1]"
    hist.ylabel = "probability density [1]"
    hist.title = (f"Whitened residuals against the noise model: their spread within ±{OUTLIER_SIGMA:g}σ "
                  f"{std:.2f} (0.99 if the sigma is right)")
    hist.title_size = 12.0
    hist.legend = True
    return fig


def figure_agreement(points: dict, fits: dict) -> Figure:
    """The barometer's height against each range sensor's, with the fitted line."""
    fig = Figure(950, 560, "flight_height_agreement")
    ((ax,),) = fig.grid(left=75, right=265, top=40, bottom=55)
    first = next(iter(points))
    for group, (x, y) in points.items():
        fit = fits[f"{group}_vs_baro"]
        color = SENSOR_COLORS[group]
        ax.dots(x, y, color=color, size=3.5, alpha=0.6, label=f"{SENSOR_NAMES[group]} ({len(x)})")
        xs = np.array([np.min(x), np.max(x)])
        ax.line(xs, fit["slope"] * xs + fit["offset_m"], color=color, width=1.6,
                label=f"fit: {fit['slope']:.3f} h {fit['offset_m']:+.2f} m\nresidual RMS {fit['residual_rms_m']:.2f} m")
        ax.line(xs, xs + fit["offset_m"], color="#000", width=1.2, style=":",
                label="slope 1 through the same offset" if group == first else "")
    ax.xlabel = "height above the ground from the range sensor, lever arm and attitude removed [m]"
    ax.ylabel = "barometer height, its bias removed [m]"
    ax.title = "Barometer against the range sensors: slope 1 if the barometer's scale is right"
    ax.legend = True
    return fig


# -- the tables ------------------------------------------------------------------------------------


def _triple(name: str, values, sigmas, unit: str, fmt: str, axes: str = "xyz", scale: float = 1.0):
    return [(f"{name} {a} [{unit}]", fmt.format(v * scale), f"{s * scale:.2g}")
            for a, v, s in zip(axes, values, sigmas)]


def parameter_rows(f: dict) -> list[tuple[str, str, str]]:
    g, imu = f["gps"], f["imu"]
    held = " (held at its prior)"
    est = g["lever_arm_estimated"]  # per axis (a single bool in older results)
    est = [bool(est)] * 3 if isinstance(est, bool) else [bool(e) for e in est]
    rows = [(f"GPS lever arm {a} [m, body FRD]{'' if e else held}", f"{v:+.3f}", f"{sg:.2g}")
            for a, v, sg, e in zip("xyz", g["lever_arm"], g["lever_arm_sigma"], est)]
    rows.append(("GPS time offset [ms]" + ("" if g["time_offset_estimated"] else held),
                 f"{g['time_offset_s'] * 1e3:+.1f}", f"{g['time_offset_sigma_s'] * 1e3:.2g}"))
    rows += _triple("GPS bias at the end", g["bias_end"], g["bias_end_sigma"], "m", "{:+.3f}", "NED")
    rows += _triple("accelerometer bias at the start", imu["accel_bias_start"], imu["accel_bias_sigma"],
                    "m/s²", "{:+.4f}")
    rows += [(n.replace("start", "end"), v, "") for n, v, _ in
             _triple("accelerometer bias at the start", imu["accel_bias_end"], [0, 0, 0], "m/s²", "{:+.4f}")]
    deg = 180.0 / np.pi
    rows += _triple("gyroscope bias at the start", imu["gyro_bias_start"], imu["gyro_bias_sigma"], "deg/s",
                    "{:+.4f}", scale=deg)
    rows += [(n.replace("start", "end"), v, "") for n, v, _ in
             _triple("gyroscope bias at the start", imu["gyro_bias_end"], [0, 0, 0], "deg/s", "{:+.4f}", scale=deg)]
    rows += [(f"GPS residual RMS {a} [m]", f"{v:.3f}", "") for a, v in zip("NED", g["residual_rms_m"])]
    rows.append(("GPS χ²/dof of the inliers [1]", f"{g['normalised_chi2_per_dof']:.2f}", ""))
    rows.append(("GPS fixes (outliers)", f"{g['fixes']} ({g['outliers']})", ""))
    return rows + aiding_rows(f)


HELD = " (held at its prior)"


def _sigma(x: float) -> str:
    """Two significant digits, without an exponent for the sigmas a table shows (100, not 1e+02)."""
    return f"{x:.0f}" if abs(x) >= 10.0 else f"{x:.2g}"


def _offset_row(what: str, e: dict) -> tuple[str, str, str]:
    return (f"{what} time offset [ms]" + ("" if e["time_offset_estimated"] else HELD),
            f"{e['time_offset_s'] * 1e3:+.1f}", _sigma(e["time_offset_sigma_s"] * 1e3))


def _lever_rows(what: str, e: dict) -> list[tuple[str, str, str]]:
    return [(f"{what} lever arm {a} [m, body FRD]" + ("" if est else HELD), f"{v:+.3f}", f"{sg:.2g}")
            for a, v, sg, est in zip("xyz", e["lever_arm"], e["lever_arm_sigma"], e["lever_arm_estimated"])]


def aiding_rows(f: dict) -> list[tuple[str, str, str]]:
    """The aiding sensors' rows of the parameter table (none for a flight without them)."""
    rows: list[tuple[str, str, str]] = []
    b = f.get("baro")
    if b:
        rows += [("barometer bias at the start [m]", f"{b['bias_start_m']:+.3f}", f"{b['bias_sigma_m']:.2g}"),
                 ("barometer bias at the end [m]", f"{b['bias_end_m']:+.3f}", f"{b['bias_end_sigma_m']:.2g}"),
                 _offset_row("barometer", b),
                 ("barometer noise σ [m]", f"{b['sigma_m']:.3f}", ""),
                 ("barometer residual RMS [m]", f"{b['residual_rms_m']:.3f}", ""),
                 ("barometer samples (outliers)", f"{b['samples']} ({b['outliers']})", "")]
    ground = None
    for group, what in (("range", "range finder"), ("laser", "2D laser")):
        e = f.get(group)
        if not e:
            continue
        ground = ground or e
        rows += _lever_rows(what, e)
        rows.append(_offset_row(what, e))
        rows.append((f"{what} residual RMS [m]", f"{e['residual_rms_m']:.3f}", ""))
        rows.append((f"{what} {'scans' if group == 'laser' else 'samples'} (outliers)",
                     f"{e['valid']} ({e['outliers']})", ""))
    if ground:
        rows += [("ground plane NED z at the start [m]", f"{ground['offset_m']:+.3f}",
                  f"{ground['offset_sigma_m']:.2g}"),
                 ("ground plane NED z at the end [m]", f"{ground['ground_end_m']:+.3f}", "")]
    m = f.get("mag")
    if m:
        u = m["units"]
        rows += _triple("magnetometer hard iron at the start", m["b"], m["b_sigma"], u, "{:+.4f}")
        rows += _triple("magnetometer hard iron at the end", m["b_end"], m["b_end_sigma"], u, "{:+.4f}")
        rows += [(f"Earth field {a} [{u}] (prior {p:+.4f})", f"{v:+.4f}", f"{sg:.2g}")
                 for a, v, sg, p in zip("NED", m["field_ned"], m["field_sigma"], m["field_prior"])]
        held = "" if m["R_estimated"] else HELD
        rows += [(f"R_body_mag {a} [deg]{held}", f"{v:+.2f}", f"{sg:.2g}")
                 for a, v, sg in zip(("roll", "pitch", "yaw"), m["R_body_mag_rpy_deg"], m["R_sigma_deg"])]
        rows.append(_offset_row("magnetometer", m))
        rows += [(f"magnetometer residual RMS {a} [{u}]", f"{v:.4f}", "") for a, v in zip("xyz", m["residual_rms"])]
        rows.append(("magnetometer samples (outliers)", f"{m['samples']} ({m['outliers']})", ""))
    return rows


def aiding_notes(f: dict) -> list[tuple[str, str]]:
    """(what, why) for each aiding constant held at its prior."""
    out = []
    for group, what in (("baro", "barometer"), ("range", "range finder"), ("laser", "2D laser"),
                        ("mag", "magnetometer")):
        e = f.get(group) or {}
        for key, name in (("lever_arm_note", "lever arm"), ("time_offset_note", "time offset"),
                          ("R_note", "rotation R_body_mag")):
            if key in e:
                out.append((f"{what} {name}", str(e[key])))
    return out


def _share_cell(share: float) -> str:
    pct = 100.0 * float(share)
    return (f"<td style='text-align:left;min-width:12em'><div style='display:inline-block;width:7em;"
            f"background:#eee;vertical-align:middle'><div style='width:{min(max(pct, 0.0), 100.0):.1f}%;"
            f"height:0.8em;background:#6baed6'></div></div> {pct:.1f}%</td>")


def information_html(f: dict) -> str:
    """What each sensor told the graph about height and yaw, and the barometer against the range
    sensors: ``flight.information`` and ``flight.height_agreement``."""
    text = ""
    info = f.get("information")
    if info:
        groups = list(dict.fromkeys(list(info["height_share"]) + list(info["yaw_share"])))
        body = "".join(f"<tr><td style='text-align:left'>{html.escape(SENSOR_NAMES.get(g, g))}</td>"
                       + _share_cell(info["height_share"].get(g, 0.0)) + _share_cell(info["yaw_share"].get(g, 0.0))
                       + "</tr>" for g in groups)
        text += ("<h3 id='information'>Information on height and yaw</h3><table><tr><th>sensor</th>"
                 "<th>share of the height information</th><th>share of the yaw information</th></tr>"
                 f"{body}</table><p>{html.escape(info['note'])}.</p>")
    agree = f.get("height_agreement")
    if agree:
        body = ""
        for key, a in agree.items():
            group = key[: -len("_vs_baro")] if key.endswith("_vs_baro") else key
            body += (f"<tr><td style='text-align:left'>{html.escape(SENSOR_NAMES.get(group, group))}</td>"
                     f"<td>{a['slope']:.4f}</td><td>{a['offset_m']:+.3f}</td><td>{a['residual_rms_m']:.3f}</td>"
                     f"<td>{a['samples']}</td></tr>")
        relation = next(iter(agree.values()))["relation"]
        text += ("<h3 id='height-agreement'>Barometer against the range sensors</h3>"
                 f"<p>The fitted relation: {html.escape(relation)}. A slope away from 1 is a barometer scale "
                 "error (the temperature it assumes: <code>baro.temperature</code>); the offset is the ground's "
                 "level on the barometer's scale.</p><table><tr><th>range sensor</th><th>slope [1]</th>"
                 f"<th>offset [m]</th><th>residual RMS [m]</th><th>samples</th></tr>{body}</table>")
    return text


def _reference_html(ref: dict) -> str:
    rows = [("horizontal RMS [m]", f"{ref['horizontal_rms_m']:.2f}"),
            ("horizontal max [m]", f"{ref['horizontal_max_m']:.2f}"),
            ("vertical RMS [m]", f"{ref['vertical_rms_m']:.2f}"), ("vertical max [m]", f"{ref['vertical_max_m']:.2f}"),
            ("keyframes compared", str(ref["keyframes_compared"]))]
    body = "".join(f"<tr><td>{html.escape(a)}</td><td>{html.escape(b)}</td></tr>" for a, b in rows)
    return (f"<h3>Against the autopilot's estimate</h3><p>Source <code>{html.escape(str(ref['source']))}</code>; "
            f"{html.escape(ref['note'])}.</p><table><tr><th>difference</th><th>value</th></tr>{body}</table>")


def parameters_html(f: dict, notes: list[str]) -> str:
    g = f["gps"]
    text = (f"<p>{f['duration_s']:.1f} s, {f['keyframes']} keyframes, {g['fixes']} GPS fixes "
            f"({g['outliers']} outliers); {'converged' if f['converged'] else '<b>NOT converged</b>'} in "
            f"{f['iterations']} iterations (cost {f['cost']['initial']:.4g} → {f['cost']['final']:.4g}). "
            f"Yaw started from {html.escape(str(f['initialisation']['yaw_from']))}. Biases at the start and at "
            f"the end of the flight; sigmas from the marginal covariances.</p>")
    text += html_table(parameter_rows(f), None)
    # the aiding sensors' held constants ("range.lever_arm") are listed with their sensor, below
    held = [(k[: -len("_note")], v) for k, v in g.items() if k.endswith("_note") and k != "bias_note" and "." not in k]
    items = [f"<li><b>{html.escape(k.replace('_', ' '))}</b>: {html.escape(str(v))}</li>" for k, v in held]
    items.append(f"<li><b>GPS bias</b>: {html.escape(g['bias_note'])}</li>")
    items += [f"<li><b>{html.escape(k)}</b>: {html.escape(v)}</li>" for k, v in aiding_notes(f)]
    items += [f"<li>{html.escape(str(n))}</li>" for n in notes]
    text += f"<ul>{''.join(items)}</ul>"
    if f.get("reference"):
        text += _reference_html(f["reference"])
    return text


# -- the report ------------------------------------------------------------------------------------


def sections(out: Path, ctx: Context, figures: dict[str, Figure] | None = None) -> list[ReportSection]:
    """The report's sections, their figures written into ``out`` as SVGs (and put into ``figures``
    by file name, for a caller that reads them back)."""
    r = ctx.results
    data, start, sol, st, f = (r["flight_data"], r["flight_start"], r["flight_solution"], r["flight_states"],
                               r["flight"])
    res = flight_results.residuals(sol, "gps")
    ref = reference_track(st, data)
    t0 = _time_origin(st.t[0])
    n_out = int((res["chi2"] > OUTLIER_CHI2).sum())

    save_figure(figure_track(st, data, res, ref), out, figures)
    track_caption = ("North over east: the estimated track (the IMU's position at each keyframe) over the GPS "
                     f"fixes; {n_out} outliers (χ² > {OUTLIER_CHI2:g}) crossed"
                     + ("; the autopilot's own track, moved by its mean offset to ours "
                        f"({', '.join(f'{x:+.2f}' for x in ref[2])} m NED)" if ref is not None else ""))
    save_figure(figure_altitude(st, data, start, ref), out, figures)
    save_figure(figure_biases(st, start), out, figures)
    save_figure(figure_gps_residuals(data, res, t0), out, figures)
    g = f["gps"]
    share = 100.0 * n_out / max(len(res["chi2"]), 1)
    status = (f"<p>{f['duration_s']:.1f} s of flight, {f['keyframes']} keyframes, {g['fixes']} GPS fixes; the solve "
              + (f"converged in {f['iterations']} iterations" if f["converged"] else
                 f"<b>did NOT converge</b> in {f['iterations']} iterations: the plots show where it stopped")
              + ". " + (f"<b>{share:.0f}% of the fixes are outliers</b> (about 0.1% are expected from the noise "
                        "alone): the track does not follow the GPS." if share > 5.0 else
                        f"{n_out} fixes ({share:.1f}%) are outliers.") + "</p>")
    return [
        ReportSection("Track", status, [
            ("flight_track.svg", track_caption),
            ("flight_altitude.svg", "Altitude above the origin (−down) with its ±1σ band, the GPS fixes"
             + (" and the autopilot's estimate" if ref is not None else "")),
        ]),
        ReportSection("Biases", "", [
            ("flight_biases.svg", "Accelerometer, gyroscope and GPS receiver biases over the flight with their ±1σ "
             "bands; the receiver bias is zero at the first fix by definition"),
        ]),
        ReportSection("GPS residuals", "", [
            ("flight_gps_residuals.svg",
             f"GPS residuals (predicted antenna position − fix) per axis, and the histogram of the whitened squared "
             f"residuals against the χ²(3) density the noise model claims; {n_out} of {g['fixes']} fixes are "
             f"outliers (χ² > {OUTLIER_CHI2:g}, p = 0.001; the robust kernel down-weights them)"),
        ]),
    ] + aiding_report(out, sol, data, st, start, f, res, figures) + [
        ReportSection("Parameters", parameters_html(f, list(ctx.dataset.notes))),
    ]


def aiding_report(out: Path, sol, data, st, start, f: dict, res_gps: dict,
                  figures: dict[str, Figure] | None = None) -> list[ReportSection]:
    """The aiding sensors' sections, each only where its sensor is in the log (none without)."""
    aid = _aiding(sol)
    if aid is None or all(getattr(aid, n) is None for n in ("baro", "range", "laser", "mag")):
        return []
    sections: list[ReportSection] = []
    series = height_series(sol, st)
    if series:
        save_figure(figure_heights(st, series, start), out, figures)
        names = ", ".join(SENSOR_NAMES[s["name"]] for s in series)
        streams = "; ".join(f"{SENSOR_NAMES[s['name']]} <code>{html.escape(str(s['stream']))}</code>" for s in series)
        sections.append(ReportSection("Height sensors", f"<p>Streams: {streams}.</p>", [(
            "flight_heights.svg",
            f"Each height sensor ({names}) against the height it measures, on the state clock (its time offset "
            "removed): the barometer's height with its estimated bias removed against the estimated height −p_z "
            "with its ±1σ band; a range sensor's height above the ground (its distance along the ray, corrected "
            "by the lever arm and the attitude) against the estimated ground plane's z − p_z. Below each, the "
            "factor's residuals (predicted − measured) against the ±1σ of the noise model, those beyond "
            f"{OUTLIER_SIGMA:g}σ crossed (the robust kernel down-weights them: an obstacle under a range finder "
            "reads short)")]))
        points = {}
        for group in ("range", "laser"):
            if f"{group}_vs_baro" in (f.get("height_agreement") or {}):
                p = flight_results.baro_vs_range(sol, st, group)
                if p is not None and len(p[0]):
                    points[group] = p
        if points:
            save_figure(figure_agreement(points, f["height_agreement"]), out, figures)
            sections[-1].images.append((
                "flight_height_agreement.svg",
                "The barometer's height (its bias removed) against each range sensor's height above the ground at "
                "the range sensor's samples, with the line fitted through them (flight.height_agreement); over flat "
                "ground the slope is 1 when the barometer's scale is right"))
    gps_offset = float(f["gps"]["time_offset_s"])
    mag_units = (f.get("mag") or {}).get("units", "gauss")
    if any(k in st.extra for k in ("baro_bias", "bmx", "ground_z")):
        fig, panels = figure_aiding_biases(sol, st, start, baro_minus_gps(sol, data, st, res_gps, gps_offset),
                                           mag_units)
        save_figure(fig, out, figures)
        what = {"baro": "the barometer's bias (barometer height = −p_z + bias) beside the barometer − GPS height "
                        "at each GPS fix, the bias as the GPS alone sees it with the GPS's own vertical error",
                "mag": "the magnetometer's in-flight hard iron (magnetometer frame)",
                "ground": "the ground plane's NED z under the vehicle (down on the page is down)"}
        sections.append(ReportSection("Aiding sensor biases", "", [(
            "flight_aiding_biases.svg",
            "Over the flight with their ±1σ bands: " + "; ".join(what[p] for p in panels))]))
    if aid.mag is not None:
        res = flight_results.batch_residuals(sol, "mag", 3)
        if res:
            units = f["mag"]["units"]
            save_figure(figure_mag_residuals(st, res, _sensor_offset(sol, "mag"), units), out, figures)
            m = f["mag"]
            sections.append(ReportSection("Magnetometer", "", [(
                "flight_mag_residuals.svg",
                f"In-flight magnetometer residuals (predicted field − reading, magnetometer frame) per axis against "
                f"the ±1σ of the noise model ({m['sigma']:.2g} {units}), and the histogram of the whitened "
                f"residuals against the N(0, 1) density the noise model claims; {m['outliers']} of {m['samples']} "
                f"samples beyond {OUTLIER_SIGMA:g}σ")]))
    info = information_html(f)
    if info:
        sections.append(ReportSection("What each sensor told the graph", info))
    return sections


def write(ctx: Context) -> None:
    """The plots and ``report.html`` into ``ctx.out``."""
    ctx.report.extend(sections(Path(ctx.out), ctx))
    write_html(Path(ctx.out) / "report.html", "Flight", ctx.results["calibration"], ctx.report)


__all__ = ["write", "sections", "parameter_rows", "aiding_rows", "information_html", "chi2_pdf",
           "normal_pdf", "reference_track", "figure_track", "figure_altitude", "figure_biases",
           "figure_gps_residuals", "figure_heights", "figure_agreement", "figure_aiding_biases",
           "figure_mag_residuals"]
