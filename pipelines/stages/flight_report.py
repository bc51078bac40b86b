"""Flight report: the track over the GPS fixes, the altitude, the bias tracks, the GPS residuals
against the noise model, and the parameter table, as PNGs and ``report.html`` beside them."""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from calibgraph.pipelines.base import Context, ReportSection
from calibgraph.pipelines.stages import flight_results
from calibgraph.pipelines.stages.report import COLORS, html_table, plt, write_html  # plt: imported on first use

MAX_POINTS = 4000  # per plotted line or cloud: more than any figure here has pixels across
OUTLIER_CHI2 = 16.27  # chi-square, 3 dof, 0.999 (as flight_results counts them)
CHI2_MAX = 20.0  # the histogram's range; beyond it, counted in the legend
DPI = 100
TRACK, FIXES, OUTLIER, REFERENCE = "#1f77b4", "0.55", "#d62728", "#ff7f0e"
AXES_NED = ("north", "east", "down")


def _stride(n: int, limit: int = MAX_POINTS) -> slice:
    """Every k-th sample, k the smallest that leaves at most ``limit``."""
    return slice(None, None, max(1, math.ceil(n / limit)))


def _legend_right(ax, **kw) -> None:
    """The legend beside the axes, off the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8, frameon=False, **kw)


def _save(fig, path: Path) -> None:
    fig.savefig(path, dpi=DPI, pil_kwargs={"compress_level": 3})  # zlib's default 6: 40% slower, 6% smaller
    plt.close(fig)


def _time_origin(t_first: float) -> float:
    """Times are plotted on the log's clock where it starts near zero, else from the first keyframe."""
    return 0.0 if abs(t_first) < 60.0 else float(t_first)


def _time_label(t0: float) -> str:
    return "time on the log clock [s]" if t0 == 0.0 else f"time [s] from t = {t0:.2f} s on the log clock"


def _shade_still(ax, start, t0: float) -> None:
    still = getattr(start, "still", None)
    if still is not None:
        ax.axvspan(still.start - t0, still.end - t0, color="0.92", lw=0, zorder=0, label="still (start values)")


def chi2_pdf(x: np.ndarray, dof: int = 3) -> np.ndarray:
    """Density of the chi-square distribution: x^(k/2-1) e^(-x/2) / (2^(k/2) Γ(k/2))."""
    x = np.asarray(x, float)
    k2 = dof / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(x > 0, x ** (k2 - 1.0) * np.exp(-x / 2.0) / (2.0 ** k2 * math.gamma(k2)), 0.0)
    return out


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


def plot_track(path: Path, st, data, res: dict, ref) -> None:
    """North over east: the estimated track, the GPS fixes, the outliers and the reference."""
    out = res["chi2"] > OUTLIER_CHI2
    fig, ax = plt.subplots(figsize=(9.5, 7.0))
    good = ~out
    fixes = data.gps_ned[good]
    s = _stride(len(fixes))
    ax.plot(fixes[s, 1], fixes[s, 0], ".", ms=2.5, color=FIXES, zorder=1, label=f"GPS fixes ({len(data.gps_t)})")
    if ref is not None:
        rs = _stride(len(ref[0]))
        ax.plot(ref[1][rs, 1], ref[1][rs, 0], "--", lw=1.2, color=REFERENCE, zorder=2,
                label="autopilot's estimate\n(moved by its mean offset)")
    ks = _stride(len(st.t))
    ax.plot(st.p[ks, 1], st.p[ks, 0], "-", lw=1.1, color=TRACK, zorder=3, label="estimated track (IMU)")
    if out.any():
        ax.plot(data.gps_ned[out, 1], data.gps_ned[out, 0], "x", ms=6, mew=1.5, color=OUTLIER, zorder=4,
                label=f"outliers: χ² > {OUTLIER_CHI2:g} ({int(out.sum())})")
    ax.plot(st.p[0, 1], st.p[0, 0], "o", ms=8, mfc="none", mec="k", mew=1.5, zorder=5, label="start")
    ax.plot(st.p[-1, 1], st.p[-1, 0], "s", ms=8, mfc="none", mec="k", mew=1.5, zorder=5, label="end")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(True, lw=0.4, color="0.85")
    ax.set_title("Track over the GPS fixes (NED from the first fix)", fontsize=11)
    _legend_right(ax)
    fig.subplots_adjust(left=0.08, right=0.76, top=0.94, bottom=0.08)
    _save(fig, path)


def plot_altitude(path: Path, st, data, start, ref) -> None:
    t0 = _time_origin(st.t[0])
    fig, ax = plt.subplots(figsize=(11, 4.2))
    _shade_still(ax, start, t0)
    ks = _stride(len(st.t))
    t, up, sig = st.t[ks] - t0, -st.p[ks, 2], st.sigma[ks, 2]
    gs = _stride(len(data.gps_t))
    ax.plot(data.gps_t[gs] - t0, -data.gps_ned[gs, 2], ".", ms=2.5, color=FIXES, label="GPS fixes")
    if ref is not None:
        rs = _stride(len(ref[0]))
        ax.plot(ref[0][rs] - t0, -ref[1][rs, 2], "--", lw=1.2, color=REFERENCE,
                label="autopilot's estimate\n(moved by its mean offset)")
    if np.isfinite(sig).all():
        ax.fill_between(t, up - sig, up + sig, color=TRACK, alpha=0.3, lw=0, label="±1σ")
    ax.plot(t, up, "-", lw=1.1, color=TRACK, label="estimated (IMU)")
    ax.set_xlabel(_time_label(t0))
    ax.set_ylabel("altitude above the origin [m]")
    ax.grid(True, lw=0.4, color="0.85")
    ax.set_title(f"Altitude (−down); its 1σ {np.nanmedian(st.sigma[:, 2]):.2f} m median, "
                 f"{np.nanmax(st.sigma[:, 2]):.2f} m at most", fontsize=11)
    _legend_right(ax)
    fig.subplots_adjust(left=0.07, right=0.8, top=0.92, bottom=0.12)
    _save(fig, path)


def plot_biases(path: Path, st, start) -> None:
    t0 = _time_origin(st.t[0])
    ks = _stride(len(st.t))
    t = st.t[ks] - t0
    panels = (
        (st.ba, st.sigma[:, 10:13], 1.0, "accelerometer\nbias [m/s²]", "xyz", "{:+.3f}", True),
        (st.bg, st.sigma[:, 13:16], 180.0 / np.pi, "gyroscope\nbias [deg/s]", "xyz", "{:+.3f}", True),
        # the receiver bias's three bands nearly coincide (it starts at 0 by definition): outlines
        (st.gps_bias, st.sigma[:, 16:19], 1.0, "GPS receiver\nbias [m]", ("N", "E", "D"), "{:+.2f}", False),
    )
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.4), sharex=True)
    for ax, (value, sigma, scale, label, names, fmt, fill) in zip(axes, panels):
        _shade_still(ax, start, t0)
        ax.set_ylabel(label)
        ax.grid(True, lw=0.4, color="0.85")
        if not fill and not np.any(value) and not np.any(np.nan_to_num(sigma)):
            ax.text(0.5, 0.5, "not estimated (gps.bias.model: none)", transform=ax.transAxes, ha="center",
                    va="center", color="0.4")
            continue
        for i, name in enumerate(names):
            v, s = value[ks, i] * scale, sigma[ks, i] * scale
            if np.isfinite(s).all():
                if fill:
                    ax.fill_between(t, v - s, v + s, color=COLORS[i], alpha=0.2, lw=0)
                else:
                    ax.plot(t, v - s, t, v + s, color=COLORS[i], lw=0.7, ls=(0, (3, 3)))
            ax.plot(t, v, lw=1.2, color=COLORS[i],
                    label=f"{name}: {fmt.format(value[0, i] * scale)} → {fmt.format(value[-1, i] * scale)}")
        _legend_right(ax, title="start → end;\n" + ("band" if fill else "dashed") + " ±1σ", title_fontsize=8)
    axes[0].set_title("Bias tracks (random walks) with their ±1σ", fontsize=11)
    axes[-1].set_xlabel(_time_label(t0))
    fig.subplots_adjust(left=0.09, right=0.8, top=0.95, bottom=0.07, hspace=0.12)
    _save(fig, path)


def plot_residuals(path: Path, data, res: dict, t0: float) -> None:
    raw, chi2 = res["raw"], res["chi2"]
    out = chi2 > OUTLIER_CHI2
    t = data.gps_t - t0
    fig = plt.figure(figsize=(11, 8.6))
    grid = fig.add_gridspec(5, 1, height_ratios=[1, 1, 1, 0.45, 1.6], hspace=0.12)
    axes = [fig.add_subplot(grid[0])]
    axes += [fig.add_subplot(grid[i], sharex=axes[0]) for i in (1, 2)]
    s = _stride(len(t))
    ti, ri = t[~out], raw[~out]
    si = _stride(len(ti))
    for i, ax in enumerate(axes):
        r = raw[:, i]
        inl = ri[:, i]
        mad = 1.4826 * np.median(np.abs(inl - np.median(inl))) if inl.size else 0.0
        lim = max(6.0 * mad, 3.0 * float(np.median(data.gps_sigma[:, i])), 1e-3)
        ax.fill_between(t[s], -data.gps_sigma[s, i], data.gps_sigma[s, i], color="0.82", lw=0,
                        label="±1σ of the noise model")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.plot(ti[si], inl[si], ".", ms=2.5, color=COLORS[i], label="fix")
        if out.any():
            ax.plot(t[out], np.clip(r[out], -0.97 * lim, 0.97 * lim), "x", ms=5, mew=1.3, color=OUTLIER,
                    label=f"outlier, χ² > {OUTLIER_CHI2:g}\n(beyond the axis: on its edge)")
        beyond = int((np.abs(r) > lim).sum())
        ax.set_ylim(-lim, lim)
        rms = float(np.sqrt(np.mean(inl ** 2))) if inl.size else float("nan")
        ax.set_ylabel(f"{AXES_NED[i]} [m]")
        more = f"; {beyond} beyond the axis" if beyond else ""
        ax.text(1.01, 0.05, f"{AXES_NED[i]}: RMS {rms:.3f} m\n(inliers){more}",
                transform=ax.transAxes, va="bottom", fontsize=8)
        ax.grid(True, lw=0.4, color="0.85")
        if i < 2:
            ax.tick_params(labelbottom=False)
    _legend_right(axes[0])
    axes[0].set_title("GPS residuals: predicted antenna position − fix", fontsize=11)
    axes[2].set_xlabel(_time_label(t0))

    ax = fig.add_subplot(grid[4])
    c = chi2[res["dof"] == 3]
    bins = np.linspace(0.0, CHI2_MAX, 41)
    counts, _ = np.histogram(c, bins=bins)
    density = counts / max(len(c), 1) / (bins[1] - bins[0])
    ax.stairs(density, bins, fill=True, color="#9ecae1", label=f"whitened residual² of each fix ({len(c)})")
    x = np.linspace(0.02, CHI2_MAX, 300)
    ax.plot(x, chi2_pdf(x, 3), color="k", lw=1.4, label="χ²(3) density: what the\nnoise model claims")
    n_out = int((c > OUTLIER_CHI2).sum())
    ax.axvline(OUTLIER_CHI2, color=OUTLIER, ls="--", lw=1.2,
               label=f"outlier threshold (p = 0.001):\n{n_out} beyond ({100.0 * n_out / max(len(c), 1):.1f}%, "
                     f"0.1% expected)")
    over = int((c > CHI2_MAX).sum())
    if over:
        ax.plot([], [], " ", label=f"{over} beyond χ² = {CHI2_MAX:g} (not shown)")
    inl = c[c <= OUTLIER_CHI2]
    mean = float(np.mean(inl) / 3.0) if inl.size else float("nan")
    ax.set_xlim(0, CHI2_MAX)
    ax.set_ylim(0, max(0.3, 1.1 * float(density.max(initial=0.0))))
    ax.set_xlabel("χ² of a fix: whitened squared residual, 3 dof [1]")
    ax.set_ylabel("probability density [1]")
    ax.set_title(f"Whitened residuals against the noise model: χ²/dof of the inliers {mean:.2f} "
                 "(1 if the sigmas are right)", fontsize=10)
    ax.grid(True, lw=0.4, color="0.85")
    _legend_right(ax)
    fig.subplots_adjust(left=0.07, right=0.76, top=0.95, bottom=0.07)
    _save(fig, path)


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
    return rows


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
    held = [(k[: -len("_note")], v) for k, v in g.items() if k.endswith("_note") and k != "bias_note"]
    items = [f"<li><b>{html.escape(k.replace('_', ' '))}</b>: {html.escape(str(v))}</li>" for k, v in held]
    items.append(f"<li><b>GPS bias</b>: {html.escape(g['bias_note'])}</li>")
    items += [f"<li>{html.escape(str(n))}</li>" for n in notes]
    text += f"<ul>{''.join(items)}</ul>"
    if f.get("reference"):
        text += _reference_html(f["reference"])
    return text


# -- the report ------------------------------------------------------------------------------------


def sections(out: Path, ctx: Context) -> list[ReportSection]:
    r = ctx.results
    data, start, sol, st, f = (r["flight_data"], r["flight_start"], r["flight_solution"], r["flight_states"],
                               r["flight"])
    res = flight_results.residuals(sol, "gps")
    ref = reference_track(st, data)
    t0 = _time_origin(st.t[0])
    n_out = int((res["chi2"] > OUTLIER_CHI2).sum())

    plot_track(out / "flight_track.png", st, data, res, ref)
    track_caption = ("North over east: the estimated track (the IMU's position at each keyframe) over the GPS "
                     f"fixes; {n_out} outliers (χ² > {OUTLIER_CHI2:g}) crossed"
                     + ("; the autopilot's own track, moved by its mean offset to ours "
                        f"({', '.join(f'{x:+.2f}' for x in ref[2])} m NED)" if ref is not None else ""))
    plot_altitude(out / "flight_altitude.png", st, data, start, ref)
    plot_biases(out / "flight_biases.png", st, start)
    plot_residuals(out / "flight_gps_residuals.png", data, res, t0)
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
            ("flight_track.png", track_caption),
            ("flight_altitude.png", "Altitude above the origin (−down) with its ±1σ band, the GPS fixes"
             + (" and the autopilot's estimate" if ref is not None else "")),
        ]),
        ReportSection("Biases", "", [
            ("flight_biases.png", "Accelerometer, gyroscope and GPS receiver biases over the flight with their ±1σ "
             "bands; the receiver bias is zero at the first fix by definition"),
        ]),
        ReportSection("GPS residuals", "", [
            ("flight_gps_residuals.png",
             f"GPS residuals (predicted antenna position − fix) per axis, and the histogram of the whitened squared "
             f"residuals against the χ²(3) density the noise model claims; {n_out} of {g['fixes']} fixes are "
             f"outliers (χ² > {OUTLIER_CHI2:g}, p = 0.001; the robust kernel down-weights them)"),
        ]),
        ReportSection("Parameters", parameters_html(f, list(ctx.dataset.notes))),
    ]


def write(ctx: Context) -> None:
    """The plots and ``report.html`` into ``ctx.out``."""
    ctx.report.extend(sections(Path(ctx.out), ctx))
    write_html(Path(ctx.out) / "report.html", "Flight", ctx.results["calibration"], ctx.report)


__all__ = ["write", "sections", "parameter_rows", "chi2_pdf", "reference_track"]
