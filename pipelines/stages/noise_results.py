"""The noise pipeline's results: calibration.yaml's ``noise`` section, a Kalibr ``imu.yaml``,
``allan.csv`` (every point with its interval), the log-log Allan plots and the summary table.

Each sensor's plot is built by :func:`figure_allan`, which returns a :class:`~calibgraph.svgplot.Figure`
(its series, scales and labels can be read back), written as ``allan_<sensor>.svg`` and shown
inline in ``report.html``, as the IMU and flight reports do: no plotting library is imported."""

from __future__ import annotations

import math

import numpy as np

from calibgraph import allan
from calibgraph.output import dump_yaml
from calibgraph.pipelines.base import Context, ReportSection
from calibgraph.pipelines.stages.noise_analysis import NAMES, SensorNoise
from calibgraph.pipelines.stages.report import COLORS
from calibgraph.pipelines.stages.results import text_table, write_calibration
from calibgraph.svgplot import Axes, Figure

KEYS = (("noise_density", "white"), ("bias_instability", "flicker"), ("random_walk", "random_walk"))
KALIBR = {"accel": "accelerometer", "gyro": "gyroscope"}


def units_of(s: SensorNoise) -> dict:
    u = s.units
    return {"samples": u, "noise_density": f"{u}/sqrt(Hz)", "random_walk": f"{u}/s/sqrt(Hz)".replace("m/s^2/s", "m/s^3")
            .replace("rad/s/s", "rad/s^2"), "bias_instability": u}


def sensor_yaml(s: SensorNoise, confidence: float) -> dict:
    data = {
        "units": units_of(s),
        "conversion": s.conversion,
        "axes": list(s.axes),
    }
    for key, term in KEYS:
        data[key] = [float(v) for v in s.per_axis(term)]
    data["sigma"] = {key: [float(v) for v in s.sigma(term)] for key, term in KEYS}
    data["resolved"] = {key: s.resolved(term) for key, term in KEYS}
    data.update({
        "rate_hz": float(s.rate_hz),
        "samples": int(s.allan.n),
        "duration_s": float(s.allan.n / s.rate_hz),
        "fit": {
            "tau_min_s": float(min(s.allan.tau[f.used].min() for f in s.fits)),
            "tau_max_s": float(max(s.allan.tau[f.used].max() for f in s.fits)),
            "taus": [int(f.used.sum()) for f in s.fits],
            "chi2_per_dof": [float(f.chi2 / f.dof) if f.dof else None for f in s.fits],
            "variance_factor": [float(f.variance_factor) for f in s.fits],
        },
        "confidence": confidence,
    })
    if not s.si:
        data["note"] = (f"in {s.units}, not SI: {s.conversion}; pass --prior imu=DIR/calibration.yaml (T, K, b) to "
                        "have them converted")
    return data


MODEL_TEXT = (
    "Allan variance of each axis of a static log, sigma^2(tau) = N^2/tau + (2 ln 2/pi) B^2 + K^2 tau/3 (IEEE Std "
    "952-1997, the sum of its independent terms): N the white noise density (velocity or angle random walk; the "
    "slope -1/2 line at tau = 1 s), B the bias instability (the flat floor 0.664 B), K the rate random walk (bias "
    "diffusion; the slope +1/2 line at tau = 3 s), fitted by generalised least squares over the overlapping Allan "
    "variance at log-spaced tau with the estimates' own covariance. sigma: 1-sigma of each figure."
)
FRAMES = "each sensor's own axes (the calibrated body frame where --prior imu converted them); time in seconds"


def write(ctx: Context) -> None:
    res: dict[str, SensorNoise] = ctx.results["noise"]
    cfg = ctx.config
    sections = {"noise": {s: sensor_yaml(r, cfg.allan.confidence) for s, r in res.items()}}
    for r in res.values():
        ctx.dataset.notes.extend(r.notes)
    kalibr = kalibr_yaml(ctx, res)  # first: its notes go into calibration.yaml
    if kalibr is not None:
        ctx.results["kalibr"] = kalibr
    write_calibration(ctx, MODEL_TEXT, FRAMES, sections)
    write_csv(ctx.out / "allan.csv", res)


def write_csv(path, res: dict[str, SensorNoise]) -> None:
    lines = ["sensor,axis,tau_s,adev,adev_low,adev_high,edf,dominant,used_in_fit,units"]
    for s, r in res.items():
        for j, axis in enumerate(r.axes):
            fit = r.fits[j]
            for k in range(len(r.allan.m)):
                lines.append(f"{s},{axis},{r.allan.tau[k]:.9g},{r.allan.adev[k, j]:.9g},{r.low[k, j]:.9g},"
                             f"{r.high[k, j]:.9g},{r.edf[k, j]:.6g},{fit.dominant[k]},{int(fit.used[k])},{r.units}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _rostopic(ctx: Context, res: dict[str, SensorNoise]) -> str:
    setting = ctx.config.kalibr.rostopic
    if setting != "auto":
        return setting
    source = res.get("gyro", res.get("accel")).stream.source
    return source.split()[0].split("@")[0] if source.startswith("/") else "/imu0"  # "/imu/data (sensor_msgs/Imu ..."


def kalibr_yaml(ctx: Context, res: dict[str, SensorNoise]) -> dict | None:
    """Kalibr's imu.yaml: one figure per sensor, the largest axis's; a random walk the log does not
    resolve is given as its 2-sigma upper bound (said so in a comment)."""
    if not ({"accel", "gyro"} & set(res)):
        return None
    notes = []
    data: dict = {}
    for sensor in ("accel", "gyro"):
        r = res.get(sensor)
        if r is None:
            notes.append(f"no {NAMES[sensor]} in the log: its figures left out")
            continue
        if not r.si:
            notes.append(f"the {NAMES[sensor]} is in {r.units}: its figures left out (Kalibr takes SI; pass "
                         "--prior imu=DIR/calibration.yaml)")
            continue
        density = max(r.per_axis("white"))
        walks = [k if ok else k + 2.0 * s for k, s, ok in
                 zip(r.per_axis("random_walk"), r.sigma("random_walk"), r.resolved("random_walk"))]
        walk = max(walks)
        if not all(r.resolved("random_walk")):
            notes.append(f"{KALIBR[sensor]}_random_walk: not resolved on every axis by this log "
                         f"({r.allan.n / r.rate_hz:.0f} s): the unresolved axes' 2-sigma upper bound is used")
        data[f"{KALIBR[sensor]}_noise_density"] = float(density)
        data[f"{KALIBR[sensor]}_random_walk"] = float(walk)
    if not data:
        ctx.dataset.notes.extend(notes)
        return None
    rate = res.get("gyro", res.get("accel")).rate_hz
    data["rostopic"] = _rostopic(ctx, res)
    data["update_rate"] = float(round(rate, 3))
    header = ["# Kalibr IMU noise model (imu.yaml), from `calibgraph run noise` (calibration.yaml has every axis",
              "# with its sigma). Units: noise densities m/s^2/sqrt(Hz) and rad/s/sqrt(Hz), random walks",
              "# m/s^3/sqrt(Hz) and rad/s^2/sqrt(Hz); each the largest axis's figure. Kalibr users often inflate",
              "# these (the white noise x2 or more, the random walks x10) for unmodelled effects: these are",
              "# as measured."]
    header += [f"# {n}" for n in notes]
    (ctx.out / "imu.yaml").write_text("\n".join(header) + "\n" + dump_yaml(data), encoding="utf-8")
    ctx.dataset.notes.extend(notes)
    return data


# --- summary and report -----------------------------------------------------------------------

def _fmt(v: float, s: float, ok: bool) -> tuple[str, str]:
    return (f"{v:.4g}" if ok else (f"{v:.3g} (not resolved)" if v > 0 else "0 (not resolved)")), f"{s:.2g}"


def summary_lines(res: dict[str, SensorNoise]) -> list[str]:
    lines: list[str] = []
    for sensor, r in res.items():
        u = units_of(r)
        rows = []
        for key, term in KEYS:
            for j, axis in enumerate(r.axes):
                f = r.fits[j]
                value, sigma = _fmt(f.values[term], f.sigma[term], f.resolved[term])
                rows.append((f"{key}_{axis} [{u[key]}]", value, sigma))
        lines += text_table(f"{NAMES[sensor]} noise", rows, False)
        lines.append(f"{r.allan.n} samples at {r.rate_hz:.4g} Hz ({r.allan.n / r.rate_hz:.0f} s); {r.conversion}\n")
    return lines


SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")
TERMS = (  # term, line style, width (px), legend label: the slope lines of each axis's fit
    ("white", "--", 1.0, "white noise N: slope −1/2\n(N at τ = 1 s, square)"),
    ("flicker", ":", 1.3, "bias instability: slope 0\n(0.664 B)"),
    ("random_walk", "--", 2.0, "rate random walk: slope +1/2\n(K at τ = 3 s, triangle)"),
)
KEY = "#4d4d4d"  # the legend's symbols for what every axis's colour draws
WIDTH, HEIGHT, LEFT, RIGHT, TOP, BOTTOM = 1050, 640, 95, 270, 45, 60  # px


def log_ticks(lo: float, hi: float) -> list[tuple[float, str]]:
    """Ticks of a log axis over [lo, hi]: the decades (with 2 and 5 between where fewer than three
    decades fall inside), labelled as decimals where all lie in 0.0001 ... 10000, else as powers of ten."""
    a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    inside = [k for k in range(a, b + 1) if lo <= 10.0**k <= hi]
    mantissas = (1,) if len(inside) >= 3 else (1, 2, 5)
    ticks = [(m, k) for k in range(a, b + 1) for m in mantissas if lo <= m * 10.0**k <= hi]
    decimal = all(-4 <= k <= 4 for _, k in ticks)

    def label(m: int, k: int) -> str:
        if decimal:
            return f"{m * 10.0**k:g}"
        power = f"10{str(k).translate(SUPERSCRIPT)}"
        return power if m == 1 else f"{m}×{power}"

    return [(m * 10.0**k, label(m, k)) for m, k in ticks] if len(ticks) >= 2 else []  # []: svgplot's own


def _minor_grid(ax: Axes) -> None:
    """Faint lines at 2 ... 9 times each decade inside the limits (the decades are the ticks' grid)."""
    for (lo, hi), add in ((ax.x.fixed, ax.vline), (ax.y.fixed, ax.hline)):
        for k in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1):
            for m in range(2, 10):
                if lo < m * 10.0**k < hi:
                    add(m * 10.0**k, color="#f3f3f3", width=1.0)


def figure_allan(r: SensorNoise, confidence: float | None = None) -> Figure:
    """One sensor's overlapping Allan deviation, log-log: per axis the points with their
    confidence band, the fitted sum and each of its terms' slope lines (N at tau = 1 s marked by a
    square, K at tau = 3 s by a triangle); the axes' legend and the lines' key beside the axes."""
    tau = r.allan.tau
    fig = Figure(WIDTH, HEIGHT, f"allan_{r.sensor}")
    ((ax,),) = fig.grid(left=LEFT, right=RIGHT, top=TOP, bottom=BOTTOM)
    ax.x.log = ax.y.log = True
    lo, hi = float(np.nanmin(r.low[r.low > 0])), float(np.nanmax(r.high))
    ax.x.fixed = (float(tau[0]) / 1.5, float(tau[-1]) * 1.5)
    ax.y.fixed = (lo / 2, hi * 2)
    ax.x.ticks_at, ax.y.ticks_at = log_ticks(*ax.x.fixed) or None, log_ticks(*ax.y.fixed) or None
    _minor_grid(ax)
    dense = np.logspace(np.log10(tau[0]), np.log10(tau[-1]), 200)
    colors = [COLORS[j % len(COLORS)] for j in range(len(r.axes))]
    for j in range(len(r.axes)):
        ax.band(tau, r.low[:, j], r.high[:, j], color=colors[j], alpha=0.18)
    for j, fit in enumerate(r.fits):
        ax.line(dense, np.sqrt(allan.model_avar(dense, fit.theta)), color=colors[j], width=1.6, alpha=0.9)
        for term, style, width, _ in TERMS:
            if fit.values[term] > 0:
                ax.line(dense, allan.slope_line(dense, fit, term), color=colors[j], width=width, style=style,
                        alpha=0.7)
    for j, axis in enumerate(r.axes):
        ax.dots(tau, r.allan.adev[:, j], color=colors[j], size=5, label=axis)
    for j, fit in enumerate(r.fits):
        if fit.N > 0:
            ax.dots([1.0], [fit.N], color=colors[j], size=8, marker="s-open")
        if fit.K > 0:
            ax.dots([3.0], [fit.K], color=colors[j], size=9, marker="^-open")
    # the key: what each axis's colour draws (symbols without data)
    interval = f"{100 * confidence:.1f} % interval" if confidence is not None else "confidence interval"
    ax.band([], [], [], color=KEY, alpha=0.3, label=f"{interval}\nof each point")
    ax.line([], [], color=KEY, width=1.6, label="sum of the fitted terms")
    for _, style, width, label in TERMS:
        ax.line([], [], color=KEY, width=width, style=style, label=label)
    ax.legend = True
    ax.legend_title = "axis (points: measured)"
    ax.xlabel = "averaging time τ [s]"
    ax.ylabel = f"Allan deviation [{r.units.replace('^2', '²')}]"
    ax.title = f"{NAMES[r.sensor].capitalize()}: overlapping Allan deviation with confidence bands"
    return fig


def _html_table(r: SensorNoise) -> str:
    u = units_of(r)
    head = "<tr><th>figure</th>" + "".join(f"<th>{a}</th>" for a in r.axes) + "<th>units</th></tr>"
    rows = []
    for key, term in KEYS:
        cells = []
        for f in r.fits:
            v, s = f.values[term], f.sigma[term]
            cells.append(f"<td>{v:.4g} ± {s:.2g}{'' if f.resolved[term] else ' (not resolved)'}</td>")
        rows.append(f"<tr><td>{key}</td>{''.join(cells)}<td>{u[key]}</td></tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def report(ctx: Context) -> None:
    from calibgraph.pipelines.stages.report import write_html

    res: dict[str, SensorNoise] = ctx.results["noise"]
    conf = ctx.config.allan.confidence
    for sensor, r in res.items():
        name = f"allan_{sensor}.svg"
        figure_allan(r, conf).save(ctx.out / name)
        text = (f"<p>{r.allan.n} samples at {r.rate_hz:.4g} Hz ({r.allan.n / r.rate_hz:.0f} s), {r.conversion}. "
                f"Bands: the {100 * conf:.1f} % chi-square interval of each point (equivalent degrees of freedom "
                f"of NIST SP 1065 Table 5 for the noise dominating there).</p>" + _html_table(r))
        ctx.report.append(ReportSection(f"{NAMES[sensor].capitalize()}", text,
                                        [(name, f"{NAMES[sensor]}: Allan deviation per axis, the fitted terms and "
                                                f"their slopes")]))
    write_html(ctx.out / "report.html", "Noise identification (Allan variance)", ctx.results["calibration"],
               ctx.report)

