"""Report: the IMU intrinsics plots (SVG, :mod:`calibgraph.svgplot`) and ``report.html``.

Each plot is built by a ``figure_*`` function that returns the :class:`~calibgraph.svgplot.Figure`
(its axes' labels, limits and series can be read before it is written) and written as ``NAME.svg``,
which ``report.html`` also shows inline. SVG drawing needs no plotting library: importing
matplotlib alone took longer than the whole run. The figures keep every property the PNGs had:
before and after on one scale, legends beside the axes, units on every axis, whole-number ticks
for counts, the faces the poses covered. Long series are cut to the axes' pixel columns when
drawn (see ``svgplot.envelope`` and ``svgplot.thin_points``).

Every pipeline's report draws SVG this way (:mod:`.flight_report`, :mod:`.gnss_results`,
:mod:`.noise_results`, :mod:`.camera_results`, :mod:`.camera_imu_results`); ``write_html``
inlines them (and would still embed a PNG). Only ``calibgraph check camera`` draws its
``check.png`` with matplotlib."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from calibgraph import svgplot
from calibgraph.dataset import Stream
from calibgraph.pipelines.base import ReportSection
from calibgraph.sphere import pose_faces
from calibgraph.svgplot import Figure

COLORS = svgplot.COLORS[:3]  # x, y, z
GREY = "#8c8c8c"
ORANGE = svgplot.COLORS[3]



def _accel_units(stream: Stream, result) -> str:
    return stream.units if stream.units != "as recorded" else result.prescale.units


def _squared(units: str) -> str:
    return f"{units}²" if " " not in units and "/" not in units else f"({units})²"


def figure_static_intervals(stream: Stream, result) -> Figure:
    det, iv = result.detector, result.intervals
    t = stream.t - stream.t[0]
    units = _accel_units(stream, result).replace("^2", "²")
    fig = Figure(1100, 650, "static_intervals")
    (ax1,), (ax2,) = fig.grid(2, 1, right=230, hspace=14, sharex=True, height_ratios=[3, 2])
    ax1.spans(t[iv.starts], t[iv.ends - 1], color="#d9d9d9", label=f"static ({len(iv)} intervals)")
    for k, name in enumerate("xyz"):
        ax1.line(t, stream.values[:, k], width=0.8, color=COLORS[k], label=f"raw {name}")
    ax1.ylabel = f"accelerometer [{units}]"
    ax1.title = "Static intervals detected over the raw signal"
    ax1.legend = True
    ax2.y.log = True
    ax2.spans(0.0, t[det.init_end - 1], color=COLORS[2], alpha=0.15, label="initial still period")
    ax2.line(t, np.maximum(det.statistic, 1e-30), width=0.8, label="‖per-axis variance‖\nover the window")
    ax2.hline(iv.threshold, color=ORANGE, style="--", width=1.2, label=f"threshold =\n{iv.multiplier:g} × initial")
    ax2.xlabel = "time [s]"
    ax2.ylabel = f"detector statistic [{_squared(units)}]"
    ax2.legend = True
    return fig


def solve_samples(result) -> np.ndarray | None:
    """Indices of the accelerometer samples that were the solve's rows (the central samples of
    each interval), or None where the rows are interval means."""
    iv, n = result.intervals, len(result.rows)
    if result.residual_mode == "interval_mean" or n == len(iv) and n != int(iv.lengths().sum()):
        return None
    lengths = iv.lengths()
    lo, hi = 1, int(lengths.max())
    while lo < hi:  # the per-interval count that gives the solve its rows
        mid = (lo + hi) // 2
        lo, hi = (mid + 1, hi) if np.minimum(lengths, mid).sum() < n else (lo, mid)
    return np.concatenate(iv.central(lo))


def figure_norm_error(stream: Stream, result) -> Figure:
    """g - ||a|| of the solve's rows, before and after, on one scale (the RMS in the titles is the
    one the terminal and calibration.yaml give)."""
    iv = result.intervals
    index = solve_samples(result)
    label0 = "raw reading" if result.prescale.units == "m/s^2" else "starting point from the data"
    fig = Figure(1100, 650, "gravity_norm_error")
    (before_ax,), (after_ax,) = fig.grid(2, 1, right=160, hspace=45, sharex=True, sharey=True)
    if index is None:  # interval means
        t = (stream.t[iv.starts] + stream.t[iv.ends - 1]) / 2 - stream.t[0]
        groups = np.arange(len(iv))
        raw = iv.means(np.asarray(stream.values, float))
    else:
        t = stream.t[index] - stream.t[0]
        groups = np.searchsorted(iv.starts, index, side="right") - 1
        raw = np.asarray(stream.values, float)[index]
    before = result.gravity - np.linalg.norm(result.prescale.apply(raw), axis=1)
    after = result.gravity - np.linalg.norm(result.apply(raw), axis=1)
    lim = 1.08 * float(np.max(np.abs(np.concatenate([before, after]))))
    mid = (stream.t[iv.starts] + stream.t[iv.ends - 1]) / 2 - stream.t[0]
    what = "interval means" if index is None else f"{len(index)} static samples"
    for ax, err, rms, title in ((before_ax, before, result.residual_rms_before, f"before ({label0})"),
                                (after_ax, after, result.residual_rms, "after calibration")):
        counts = np.bincount(groups, minlength=len(iv))
        means = np.bincount(groups, weights=err, minlength=len(iv)) / np.maximum(counts, 1)
        if index is not None:
            ax.dots(t, err, size=2.5, color=GREY, label="static sample\n(rows of the solve)")
        ax.dots(mid, means, size=6, color=COLORS[0], label="interval mean")
        ax.hline(0.0, width=0.7)
        ax.title = (f"g − ‖a‖ {title}: RMS {rms:.4g} m/s² over the {what}; interval means RMS "
                    f"{np.sqrt(np.mean(means**2)):.4g} m/s²")
        ax.ylabel = "g − ‖a‖ [m/s²]"
        ax.legend = True
    before_ax.y.fixed = (-lim, lim)
    after_ax.xlabel = "time [s]"
    return fig


def figure_sweep(result) -> Figure:
    """Each threshold multiplier's detection by how well it determines the calibration: the
    geometric mean of its parameters' sigmas (its covariance's determinant, variance factor
    included) over the kept detection's, which is the least."""
    done = [e for e in result.sweep if e.log_det is not None and np.isfinite(e.log_det)]
    fig = Figure(750, 380, "detection_sweep")
    ((ax,),) = fig.grid(right=330)
    n = max(int(np.sum(result.mask)), 1)
    best = min(e.log_det for e in done)
    x, spread = [e.multiplier for e in done], [float(np.exp((e.log_det - best) / (2 * n))) for e in done]
    ax.line(x, spread, color=COLORS[2], width=1.5, label="sigmas over the kept")
    ax.dots(x, spread, color=COLORS[2], size=7)
    ax.vline(result.intervals.multiplier, color=ORANGE, style="--", width=1.2, label="kept")
    ax.xlabel = "threshold multiplier [× initial statistic]"
    ax.ylabel = "parameters' sigmas over the kept\n(geometric mean) [1]"
    ax.ylabel_color = COLORS[2]
    counts = ax.twin()
    multipliers, intervals = [e.multiplier for e in result.sweep], [e.intervals for e in result.sweep]
    counts.line(multipliers, intervals, color="#666666", width=1.2, style=":", label="static intervals")
    counts.dots(multipliers, intervals, color="#666666", size=6, marker="s")
    counts.ylabel = "static intervals [count]"
    counts.ylabel_color = "#666666"
    counts.y.integer = True
    ax.title = "Detection sweep"
    ax.legend = True
    return fig


FACES = ("+x", "−x", "+y", "−y", "+z", "−z")


def figure_pose_faces(stream: Stream, result) -> Figure:
    """Which faces the static poses covered: per pose, the body axis nearest to the direction of
    the calibrated accelerometer's mean reading (up, against gravity); counted per face, and each
    pose's direction drawn on the two hemispheres (+z up, -z up) seen along z."""
    u = result.intervals.means(result.apply(np.asarray(stream.values, float)))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    faces = pose_faces(u)
    count = np.bincount(faces, minlength=6)
    fig = Figure(1100, 400, "pose_faces")
    (bars, *hemispheres), = fig.grid(1, 3, right=170, wspace=95, width_ratios=[1.3, 1, 1])
    bars.bars(np.arange(6), count, color=[COLORS[2] if c else COLORS[0] for c in count])
    bars.x.ticks_at = [(float(k), f"{f} up") for k, f in enumerate(FACES)]
    bars.xlabel = "body axis nearest to up [face]"
    bars.ylabel = "static poses [count]"
    bars.y.integer = True
    bars.y.fixed = (0.0, max(count.max() * 1.18, 1.0))
    for k, c in enumerate(count.tolist()):
        bars.text(k, c, f"{c}" if c else "none", size=11, dy=4)
    bars.title = f"Poses per face: {np.count_nonzero(count)} of 6 faces"
    circle = np.linspace(0, 2 * np.pi, 121)
    order = svgplot.sequential(np.arange(len(u)) / max(len(u) - 1, 1))
    for ax, sign, name in ((hemispheres[0], 1.0, "+z"), (hemispheres[1], -1.0, "−z")):
        side = np.flatnonzero(sign * u[:, 2] >= 0)
        ax.line(np.cos(circle), np.sin(circle), color="#999999", width=0.8)
        ax.line(np.cos(circle) * np.sqrt(0.5), np.sin(circle) * np.sqrt(0.5), color="#d0d0d0", width=0.8, style=":")
        ax.dots([0, 1, -1, 0, 0], [0, 0, 0, 1, -1], color="#808080", size=10, marker="+")
        for x, y, label in ((0, 0, f"{name} up"), (1, 0, "+x"), (-1, 0, "−x"), (0, 1, "+y"), (0, -1, "−y")):
            ax.text(x, y, label, color="#595959", size=11, anchor="start", dx=4, dy=4)
        ax.dots(u[side, 0], u[side, 1], color=[order[i] for i in side], size=8,
                label="a static pose\n(colour: its order)")
        ax.x.fixed = ax.y.fixed = (-1.3, 1.3)
        ax.equal = True
        ax.xlabel = "x component of up [1]"
        ax.ylabel = "y component of up [1]"
        ax.title = f"Poses with {name} above the horizontal ({len(side)})"
    hemispheres[1].legend = True
    return fig


def accel_report(out: Path, stream: Stream, result, reference: dict | None) -> ReportSection:
    figure_norm_error(stream, result).save(out / "gravity_norm_error.svg")
    figure_pose_faces(stream, result).save(out / "pose_faces.svg")
    figure_static_intervals(stream, result).save(out / "static_intervals.svg")
    figure_sweep(result).save(out / "detection_sweep.svg")
    text = (
        f"<p>{len(result.intervals)} static intervals (threshold multiplier {result.intervals.multiplier:g}); "
        f"gravity {result.gravity:.5f} m/s²; residual RMS {result.residual_rms:.4g} m/s² "
        f"(before: {result.residual_rms_before:.4g}); noise σ {result.noise_sigma:.3g} m/s² per sample; "
        f"a-posteriori variance factor {result.variance_factor:.3g}"
        f"{' (the covariance is scaled by it)' if result.variance_factor > 1 else ''}.</p>"
        + html_table(parameter_rows(result, reference), reference)
    )
    return ReportSection(
        "Accelerometer",
        text,
        [
            ("gravity_norm_error.svg", "Gravity-norm error per static sample, before and after calibration"),
            ("pose_faces.svg", "Which faces of the sensor the static poses covered: gravity's direction in the "
                               "body frame in each pose"),
            ("static_intervals.svg", "Static intervals over the raw signal, and the detector statistic"),
            ("detection_sweep.svg", "How well each threshold multiplier's detection determines the calibration: the geometric mean of the parameters' sigmas over the kept detection's"),
        ],
    )


def triad_rows(result, section: str, reference: dict | None, units: str, si: str) -> list[tuple[str, str, str, str]]:
    """(name, value, 1-sigma, reference) per parameter of a calibrated triad, for tables.

    ``units`` are the raw reading's; where they are not SI (``si``), the scales are also shown
    inverted (raw units per SI unit), as datasheets give them."""
    ref = (reference or {}).get(section, {})
    model, sig, sT = result.model, result.sigma, result.sigma_T()
    m = model.m
    rows = []
    for i, j in zip(*np.nonzero(np.abs(model.basis).sum(axis=0))):
        refv = f"{ref['T'][i][j]:.4g}" if "T" in ref else ""
        rows.append((f"T[{i}][{j}]", f"{result.T[i, j]:+.6f}", f"{sT[i, j]:.2g}", refv))
    for k, axis in enumerate("xyz"):
        refv = f"{ref['K'][k]:.6g}" if "K" in ref else ""
        rows.append((f"K_{axis}", f"{result.K[k]:.6g}", f"{sig[m + k]:.2g}", refv))
    if _same_unit(units, si):  # SI readings: K is the scale itself; show its error from 1 to the sigma's digits
        for k, axis in enumerate("xyz"):
            kv, ks = result.K[k], sig[m + k]
            refv = f"{ref['K'][k] - 1.0:+.{_digits(ks)}f}" if "K" in ref else ""
            rows.append((f"K_{axis} - 1 (scale error)", f"{kv - 1.0:+.{_digits(ks)}f}", f"{ks:.2g}", refv))
    else:
        for k, axis in enumerate("xyz"):
            kv, ks = result.K[k], sig[m + k]
            inv_sigma = ks / kv**2
            refv = f"{1.0 / ref['K'][k]:.{_digits(inv_sigma)}f}" if "K" in ref else ""
            rows.append((f"1/K_{axis} [{units} per {si}]", f"{1.0 / kv:.{_digits(inv_sigma)}f}", f"{inv_sigma:.2g}", refv))
    for k, axis in enumerate("xyz"):
        refv = f"{ref['b'][k]:.6g}" if "b" in ref else ""
        rows.append((f"b_{axis}", f"{result.b[k]:.6g}", f"{sig[m + 3 + k]:.2g}", refv))
    return rows


def _same_unit(a: str, b: str) -> bool:
    """``m/s^2`` and ``m/s²``, ``rad/s`` and ``rad/s``: one unit however it is written."""
    norm = lambda u: u.replace("^2", "²").replace("**2", "²").replace(" ", "")  # noqa: E731
    return norm(a) == norm(b)


def _digits(sigma: float) -> int:
    """Decimals that show a value to its 1-sigma's second significant digit."""
    if not np.isfinite(sigma) or sigma <= 0:
        return 6
    return int(np.clip(1 - np.floor(np.log10(sigma)), 0, 12))


def parameter_rows(result, reference: dict | None) -> list[tuple[str, str, str, str]]:
    """Rows of the accelerometer's table."""
    return triad_rows(result, "accelerometer", reference, result.prescale.units, "m/s²")


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 9px;text-align:right}
th{background:#f4f4f4}figure{margin:1.5em 0}img,svg{max-width:100%;height:auto}figcaption{color:#555;font-size:90%}
code{background:#f4f4f4;padding:1px 4px}
"""


def _figure(folder: Path, name: str, caption: str) -> str:
    """A section's plot in the page: an SVG inline (the file's markup), any other image by name."""
    if name.endswith(".svg"):
        image = (folder / name).read_text(encoding="utf-8")
    else:
        image = f"<img src='{html.escape(name)}' alt='{html.escape(caption)}'>"
    return f"<figure>{image}<figcaption>{html.escape(caption)}</figcaption></figure>"


def save_figure(fig: Figure, out: Path, figures: dict[str, Figure] | None = None) -> None:
    """``NAME.svg`` (NAME the figure's) into ``out``, and the figure into ``figures`` under that file
    name, for a caller (a test) that reads it back."""
    fig.save(out / f"{fig.name}.svg")
    if figures is not None:
        figures[f"{fig.name}.svg"] = fig


def write_html(path: Path, title: str, calibration: dict, sections: list[ReportSection]) -> None:
    """``report.html``: the sections' text and plots (PNGs by name, SVGs inline), the inputs."""
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             f"<p><b>Model.</b> {html.escape(calibration['model'])}</p>"]
    for section in sections:
        parts.append(f"<h2>{html.escape(section.title)}</h2>{section.html}")
        parts += [_figure(path.parent, name, caption) for name, caption in section.images]
    inputs = "".join(f"<li><code>{html.escape(i['path'])}</code> sha256 {i['sha256'][:16]}…</li>" for i in calibration["inputs"])
    parts.append(f"<h2>Inputs</h2><ul>{inputs}</ul><p>calibgraph {html.escape(str(calibration['calibgraph']))}, "
                 f"{html.escape(calibration['created'])}; the full config is in calibration.yaml.</p></body></html>")
    path.write_text("".join(parts), encoding="utf-8")


def figure_pair_errors(result) -> Figure:
    fig = Figure(1100, 380, "gyro_pair_errors")
    ((ax,),) = fig.grid(right=190, left=110)
    k = np.arange(len(result.angles_after_deg))
    before_rms = float(np.sqrt(np.mean(result.angles_before_deg**2)))
    ax.y.log = True
    ax.bars(k - 0.2, result.angles_before_deg, 0.4, color="#b3b3b3", label=f"before\n(RMS {before_rms:.3g}°)")
    ax.bars(k + 0.2, result.angles_after_deg, 0.4, color=COLORS[2], label=f"after\n(RMS {result.residual_rms_deg:.3g}°)")
    ax.x.integer = True
    ax.xlabel = "pair of consecutive static poses [index]"
    ax.ylabel = "angle between predicted and\nmeasured gravity [deg]"
    ax.title = "Gyroscope calibration error per pose pair (before and after on one axis)"
    ax.legend = True
    return fig


def _rotate_back(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)^T v for each unit quaternion (w, x, y, z) of ``q`` (n x 4)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, r = q[:, :1], q[:, 1:]
    # R^T v = v - 2 w (r x v) + 2 r x (r x v)  (the conjugate's rotation)
    c = np.cross(r, v)
    return v - 2.0 * w * c + 2.0 * np.cross(r, c)


def figure_attitude(gyro: Stream, accel: Stream, accel_result, gyro_result) -> Figure:
    """Gravity's direction in the body frame: measured by the accelerometer in each pose, and
    carried from each pose through the turn to the next by the integrated calibrated gyroscope."""
    from calibgraph import _core
    from calibgraph.pipelines.stages.gyro_calibration import MODEL

    t, raw = np.ascontiguousarray(gyro.t, float), np.ascontiguousarray(gyro.values, float)
    theta = np.ascontiguousarray(gyro_result.theta)
    iv = accel_result.intervals
    u = iv.means(accel_result.apply(accel.values))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    t0 = t[0]
    fig = Figure(1100, 460, "attitude")
    ((ax,),) = fig.grid(right=230, left=110)
    # the poses: one line with gaps per component
    ts = np.stack([accel.t[iv.starts] - t0, accel.t[iv.ends - 1] - t0, np.full(len(iv), np.nan)], axis=1).ravel()
    times, carried = [], []
    for b, e, i in zip(gyro_result.pairs.begin, gyro_result.pairs.end, gyro_result.pairs.index):
        q = np.asarray(_core.integrate_attitude(np.ascontiguousarray(t[b : e + 1]), np.ascontiguousarray(raw[b : e + 1]),
                                                theta, MODEL.basis))
        times += [t[b : e + 1] - t0, [np.nan]]  # a gap between turns
        carried += [_rotate_back(q, u[i]), np.full((1, 3), np.nan)]
    tt, cc = (np.concatenate(times), np.concatenate(carried)) if times else (np.array([]), np.zeros((0, 3)))
    for k, axis in enumerate("xyz"):
        ax.line(ts, np.repeat(u[:, k], 3), color=COLORS[k], width=3, alpha=0.35,
                label=f"{axis}: accelerometer,\nin each pose")
        ax.line(tt, cc[:, k], color=COLORS[k], width=1.0, label=f"{axis}: gyroscope,\nthrough each turn")
    ax.y.fixed = (-1.1, 1.1)
    ax.xlabel = "time [s]"
    ax.ylabel = "gravity's unit vector,\ncomponent [1]"
    ax.title = ("Gravity's direction in the body frame: measured in each pose, and carried to the next "
                "by the calibrated gyroscope")
    ax.legend = True
    return fig


def gyro_parameter_rows(result, reference: dict | None, units: str) -> list[tuple[str, str, str, str]]:
    """Rows of the gyroscope's table."""
    return triad_rows(result, "gyroscope", reference, units, "rad/s")


def html_table(rows, reference) -> str:
    head = "<tr><th>parameter</th><th>value</th><th>1σ</th>" + ("<th>reference</th>" if reference else "") + "</tr>"
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row[: 4 if reference else 3]) + "</tr>" for row in rows
    )
    return f"<table>{head}{body}</table>"


def joint_report(joint) -> ReportSection:
    """What the joint refinement changed against the sequential stages."""
    text = ("<p>After the two sequential stages both sensors were refined in one graph (the gravity "
            "directions are functions of the accelerometer's calibration); the tables above show the "
            f"joint estimate, after {joint.iterations} iterations.</p>")
    if joint.differs:
        text += "<p>Where joint and sequential estimates differ by more than their sigmas:</p><ul>" + "".join(
            f"<li>{html.escape(d)}</li>" for d in joint.differs) + "</ul>"
    else:
        text += "<p>No parameter moved by more than its sigma.</p>"
    return ReportSection("Joint refinement", text)


def gyro_report(out: Path, gyro: Stream, accel: Stream, accel_result, result, reference) -> ReportSection:
    figure_pair_errors(result).save(out / "gyro_pair_errors.svg")
    figure_attitude(gyro, accel, accel_result, result).save(out / "attitude.svg")
    units = gyro.units if gyro.units != "as recorded" else result.prescale.units
    text = (
        f"<p>{len(result.pairs.begin)} pairs of consecutive static poses"
        f"{f' ({len(result.pairs.dropped)} dropped: ' + html.escape('; '.join(result.pairs.dropped)) + ')' if result.pairs.dropped else ''}; "
        f"gravity-direction error RMS {np.sqrt(np.mean(result.angles_before_deg**2)):.3f}° before, "
        f"{result.residual_rms_deg:.3f}° after; noise σ {result.noise_sigma:.3g} rad/s per sample.</p>"
    )
    text += html_table(gyro_parameter_rows(result, reference, units), reference)
    return ReportSection(
        "Gyroscope",
        text,
        [
            ("gyro_pair_errors.svg", "Angle between the gravity direction predicted by the integrated gyroscope and "
                                     "the one measured in the next pose, before and after calibration"),
            ("attitude.svg", "Attitude over time: each turn integrated from the calibrated gyroscope should end "
                             "where the accelerometer finds gravity in the next pose"),
        ],
    )
