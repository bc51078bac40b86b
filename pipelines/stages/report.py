"""Report: plots (PNG) and ``report.html`` beside them."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from calibgraph.dataset import Stream
from calibgraph.pipelines.base import ReportSection


class _LazyPyplot:
    """matplotlib.pyplot, imported (with the Agg backend) on first use: a run without plots,
    and every other command, starts without paying for it."""

    def __getattr__(self, name):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot

        return getattr(matplotlib.pyplot, name)


plt = _LazyPyplot()

COLORS = ("#d62728", "#2ca02c", "#1f77b4")


def _shade(ax, t: np.ndarray, starts: np.ndarray, ends: np.ndarray, **kw) -> None:
    for k, (s, e) in enumerate(zip(starts, ends)):
        ax.axvspan(t[s], t[e - 1], lw=0, zorder=0, label=kw.pop("label", None) if k == 0 else None, **kw)


def plot_static_intervals(path: Path, stream: Stream, result) -> None:
    det, iv = result.detector, result.intervals
    t = stream.t - stream.t[0]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    for k, name in enumerate("xyz"):
        ax1.plot(t, stream.values[:, k], lw=0.7, color=COLORS[k], label=f"raw {name}")
    _shade(ax1, t, iv.starts, iv.ends, color="0.85", label=f"static ({len(iv)} intervals)")
    ax1.set_ylabel(f"accelerometer [{stream.units if stream.units != 'as recorded' else result.prescale.units}]")
    ax1.legend(loc="upper right", ncol=4, fontsize=8)
    ax1.set_title("Static intervals detected over the raw signal")
    ax2.semilogy(t, np.maximum(det.statistic, 1e-30), lw=0.7, color="k", label="‖per-axis variance‖ over window")
    ax2.axhline(iv.threshold, color="#ff7f0e", ls="--", label=f"threshold = {iv.multiplier:g} × initial")
    ax2.axvspan(0, t[det.init_end - 1], color="#1f77b4", alpha=0.12, lw=0, label="initial still period")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("detector statistic")
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_norm_error(path: Path, stream: Stream, result) -> None:
    iv = result.intervals
    index = np.concatenate([np.arange(s, e) for s, e in zip(iv.starts, iv.ends)])
    raw = stream.values[index]
    t = stream.t[index] - stream.t[0]
    before = result.gravity - np.linalg.norm(result.prescale.apply(raw), axis=1)
    after = result.gravity - np.linalg.norm(result.apply(raw), axis=1)
    label0 = "raw reading" if result.prescale.units == "m/s^2" else "starting point from the data"
    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for ax, err, title in ((axes[0], before, f"before ({label0})"), (axes[1], after, "after calibration")):
        ax.plot(t, err, ".", ms=1.5, color="0.55", label="static sample")
        groups = np.repeat(np.arange(len(iv)), iv.lengths())
        means = np.bincount(groups, weights=err) / iv.lengths()
        mid = (stream.t[iv.starts] + stream.t[iv.ends - 1]) / 2 - stream.t[0]
        ax.plot(mid, means, "o", ms=4, color="#d62728", label="interval mean")
        ax.axhline(0, color="k", lw=0.6)
        rms = float(np.sqrt(np.mean(err**2)))
        ax.set_title(f"g − ‖a‖ {title}: RMS {rms:.4f} m/s², interval means RMS {np.sqrt(np.mean(means**2)):.4f}")
        ax.set_ylabel("m/s²")
        ax.legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sweep(path: Path, result) -> None:
    done = [e for e in result.sweep if e.cost_per_residual is not None]
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    ax.plot([e.multiplier for e in done], [e.cost_per_residual for e in done], "o-", color="#1f77b4")
    ax.axvline(result.intervals.multiplier, color="#ff7f0e", ls="--", label="kept")
    ax.set_xlabel("threshold multiplier")
    ax.set_ylabel("cost per residual", color="#1f77b4")
    ax2 = ax.twinx()
    ax2.plot([e.multiplier for e in result.sweep], [e.intervals for e in result.sweep], "s:", color="0.4")
    ax2.set_ylabel("static intervals", color="0.4")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("Detection sweep")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)



def accel_report(out: Path, stream: Stream, result, reference: dict | None) -> ReportSection:
    plot_static_intervals(out / "static_intervals.png", stream, result)
    plot_norm_error(out / "gravity_norm_error.png", stream, result)
    plot_sweep(out / "detection_sweep.png", result)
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
            ("gravity_norm_error.png", "Gravity-norm error per static sample, before and after calibration"),
            ("static_intervals.png", "Static intervals over the raw signal, and the detector statistic"),
            ("detection_sweep.png", "Cost per residual for each threshold multiplier of the detector"),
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
th{background:#f4f4f4}figure{margin:1.5em 0}img{max-width:100%}figcaption{color:#555;font-size:90%}
code{background:#f4f4f4;padding:1px 4px}
"""


def write_html(path: Path, title: str, calibration: dict, sections: list[ReportSection]) -> None:
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             f"<p><b>Model.</b> {html.escape(calibration['model'])}</p>"]
    for section in sections:
        parts.append(f"<h2>{html.escape(section.title)}</h2>{section.html}")
        for name, caption in section.images:
            parts.append(f"<figure><img src='{html.escape(name)}' alt='{html.escape(caption)}'>"
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    inputs = "".join(f"<li><code>{html.escape(i['path'])}</code> sha256 {i['sha256'][:16]}…</li>" for i in calibration["inputs"])
    parts.append(f"<h2>Inputs</h2><ul>{inputs}</ul><p>calibgraph {html.escape(str(calibration['calibgraph']))}, "
                 f"{html.escape(calibration['created'])}; the full config is in calibration.yaml.</p></body></html>")
    path.write_text("".join(parts), encoding="utf-8")


def plot_pair_errors(path: Path, result) -> None:
    fig, ax = plt.subplots(figsize=(11, 3.8))
    k = np.arange(len(result.angles_after_deg))
    ax.bar(k - 0.2, result.angles_before_deg, 0.4, color="0.7", label=f"before (RMS {np.sqrt(np.mean(result.angles_before_deg**2)):.2f}°)")
    ax.bar(k + 0.2, result.angles_after_deg, 0.4, color="#1f77b4", label=f"after (RMS {result.residual_rms_deg:.3f}°)")
    ax.set_yscale("log")
    ax.set_xlabel("pair of consecutive static poses")
    ax.set_ylabel("angle between predicted and\nmeasured gravity [deg]")
    ax.set_title("Gyroscope calibration error per pose pair")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_attitude(path: Path, gyro: Stream, accel: Stream, accel_result, gyro_result) -> None:
    """Gravity's direction in the body frame: measured by the accelerometer in each pose, and
    carried from each pose through the turn to the next by the integrated calibrated gyroscope."""
    from calibgraph import _core
    from calibgraph.pipelines.stages.gyro_calibration import MODEL
    from calibgraph.rotation import quat_to_matrix

    t, raw = np.ascontiguousarray(gyro.t, float), np.ascontiguousarray(gyro.values, float)
    theta = np.ascontiguousarray(gyro_result.theta)
    iv = accel_result.intervals
    u = iv.means(accel_result.apply(accel.values))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    t0 = t[0]
    fig, ax = plt.subplots(figsize=(11, 4.4))
    for k in range(3):
        for i, (s0, e0) in enumerate(zip(iv.starts, iv.ends)):
            ax.plot([accel.t[s0] - t0, accel.t[e0 - 1] - t0], [u[i, k]] * 2, color=COLORS[k], lw=2.5, alpha=0.35)
    pairs = gyro_result.pairs
    for b, e, i in zip(pairs.begin, pairs.end, pairs.index):
        q = _core.integrate_attitude(np.ascontiguousarray(t[b : e + 1]), np.ascontiguousarray(raw[b : e + 1]), theta,
                                     MODEL.basis)
        R = np.array([quat_to_matrix(x) for x in q])
        carried = np.einsum("nji,j->ni", R, u[i])  # R^T u_i
        for k in range(3):
            ax.plot(t[b : e + 1] - t0, carried[:, k], color=COLORS[k], lw=0.9)
    for k, axis in enumerate("xyz"):
        ax.plot([], [], color=COLORS[k], lw=0.9, label=f"{axis}: gyroscope, through each turn")
        ax.plot([], [], color=COLORS[k], lw=2.5, alpha=0.35, label=f"{axis}: accelerometer, in each pose")
    ax.set_ylim(-1.1, 1.1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("unit vector component")
    ax.set_title("Gravity's direction in the body frame: measured in each pose, and carried to the next "
                 "by the calibrated gyroscope", fontsize=10)
    ax.legend(fontsize=7, ncol=3, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
    plot_pair_errors(out / "gyro_pair_errors.png", result)
    plot_attitude(out / "attitude.png", gyro, accel, accel_result, result)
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
            ("gyro_pair_errors.png", "Angle between the gravity direction predicted by the integrated gyroscope and "
                                     "the one measured in the next pose, before and after calibration"),
            ("attitude.png", "Attitude over time: each turn integrated from the calibrated gyroscope should end "
                             "where the accelerometer finds gravity in the next pose"),
        ],
    )
