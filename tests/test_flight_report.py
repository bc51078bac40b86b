"""calibgraph run flight's report: report.html and the SVGs it shows inline, on a short simulated
flight; with report.plots=false no plot file at all. Each figure has units on every axis, its
legends beside the axes (off the data, clear of each other), and no more points drawn than its
pixels show; the flight pipeline never imports matplotlib. With the aiding sensors (a simulated
flight with barometer, range finder, 2D laser and magnetometer, and the bundled PX4 flight with
barometer, downward lidar and magnetometer) their figures, the information table and their
parameter rows; a flight without them has none of these."""

from __future__ import annotations

import html
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from calibgraph import svgplot
from calibgraph.runner import InputSpec, run
from calibgraph.simulation.flight import simulate_flight_from_config
from helpers import NO_AIDING, SVG_NS, check_figure, check_no_matplotlib, check_svg_files

SETS = ["gps.sigma_h_m=0.15", "gps.sigma_v_m=0.3"]
EXPECTED = {"flight_track.svg", "flight_altitude.svg", "flight_biases.svg", "flight_gps_residuals.svg"}
AIDING_SVG = {"flight_heights.svg", "flight_height_agreement.svg", "flight_aiding_biases.svg",
              "flight_mag_residuals.svg"}
# text each figure must show: axis labels with their units, legend entries, titles
FIGURE_TEXT = {
    "flight_track.svg": ("east [m]", "north [m]", "GPS fixes (", "estimated track (IMU)", "start", "end",
                         "Track over the GPS fixes"),
    "flight_altitude.svg": ("altitude above the origin [m]", "time", "±1σ", "estimated (IMU)", "GPS fixes"),
    "flight_biases.svg": ("accelerometer\nbias [m/s²]", "gyroscope\nbias [deg/s]", "GPS receiver\nbias [m]",
                          "start → end;\nband ±1σ", "start → end;\ndashed ±1σ", "x: ", "N: "),
    "flight_gps_residuals.svg": ("north [m]", "east [m]", "down [m]", "±1σ of the noise model", "fix",
                                 "north: RMS", "down: RMS", "probability density [1]",
                                 "χ² of a fix: whitened squared residual, 3 dof [1]",
                                 "χ²(3) density: what the\nnoise model claims", "outlier threshold (p = 0.001):"),
    "flight_heights.svg": ("height above\nthe origin [m]", "height above\nthe ground [m]", "residual [m]",
                           "predicted − measured", "±1σ of the noise model", "residual: RMS"),
    "flight_height_agreement.svg": ("barometer height, its bias removed [m]", "range finder (",
                                    "slope 1 through the same offset", "fit: "),
    "flight_aiding_biases.svg": ("barometer\nbias [m]", "magnetometer\nhard iron [gauss]",
                                 "ground plane's NED z\n(down on the page) [m]", "±1σ",
                                 "barometer − GPS height\nat each fix"),
    "flight_mag_residuals.svg": ("x [mG]", "y [mG]", "z [mG]", "x: RMS", "probability density [1]",
                                 "N(0, 1) density: what the\nnoise model claims", "±3σ"),
}
AIDING_TITLES = ("Height sensors", "Aiding sensor biases", "Magnetometer", "What each sensor told the graph")
AIDING_IDS = ("id='information'", "id='height-agreement'")
AIDING_ROWS = {  # a parameter-table row each sensor's section brings
    "baro": ("barometer bias at the start [m]", "barometer bias at the end [m]", "barometer time offset [ms]"),
    "range": ("range finder lever arm x [m, body FRD]", "range finder time offset [ms]",
              "ground plane NED z at the start [m]"),
    "laser": ("2D laser lever arm x [m, body FRD]", "2D laser time offset [ms]"),
    "mag": ("magnetometer hard iron at the start x [", "Earth field N [", "R_body_mag roll [deg]",
            "magnetometer time offset [ms]"),
}
# the simulator's scanner mounting (scan plane the body's x-z plane; the pipeline's default is its y-z plane)
SIM_LASER = ["laser.rpy_deg=[-90,-90,0]"]
PX4_FLIGHT = Path(__file__).parent / "data" / "px4" / "esc_status_log.ulg"  # barometer, downward lidar, magnetometer


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """A simulated flight with IMU and GPS only."""
    out = tmp_path_factory.mktemp("flight_report") / "sim"
    simulate_flight_from_config("simulate_flight", out, ["duration_s=40"] + NO_AIDING)
    return out / "session.tlog"


@pytest.fixture(scope="module")
def sensors_session(tmp_path_factory) -> Path:
    """A simulated flight with barometer, range finder, 2D laser and magnetometer: the bag (the
    laser scans are in the bag only)."""
    out = tmp_path_factory.mktemp("flight_report") / "sim_sensors"
    simulate_flight_from_config("simulate_flight", out, ["duration_s=40"])
    return out / "session.bag"


@pytest.fixture(scope="module", params=["simulated", "px4"])
def sensors_report(request, sensors_session, tmp_path_factory):
    out = tmp_path_factory.mktemp("flight_report") / f"out_{request.param}"
    if request.param == "simulated":
        ctx = run("flight", [InputSpec(sensors_session)], out, SETS + SIM_LASER)
    else:
        ctx = run("flight", [InputSpec(PX4_FLIGHT)], out, [])
    return ctx, out


@pytest.fixture(scope="module")
def report(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("flight_report") / "out"
    ctx = run("flight", [InputSpec(session)], out, SETS)
    return ctx, out


def inline_svgs(page: str) -> list[str]:
    """The figures shown inline in report.html, by file name (each figure's clip ids carry its name)."""
    return [f"{name}.svg" for name in re.findall(r"<clipPath id='([\w]+)-clip0'>", page)]


def check_svgs(out: Path, expected: set[str]) -> None:
    """Every expected SVG written, well-formed, of a sensible size, with its labels, and inline in
    report.html (the file's markup itself, each once); no other SVG, no PNG, no <img>."""
    embedded = inline_svgs((out / "report.html").read_text(encoding="utf-8"))
    assert set(embedded) == expected and len(embedded) == len(expected), embedded
    check_svg_files(out, {name: FIGURE_TEXT[name] for name in expected}, 1_500_000)


def figures_of(ctx, tmp_path: Path) -> dict:
    """The report's figures, built again from the run's results (written into ``tmp_path``)."""
    from calibgraph.pipelines.stages import flight_report

    figures: dict = {}
    flight_report.sections(tmp_path, ctx, figures)
    return figures


def test_report_embeds_every_plot_and_each_is_a_valid_svg(report) -> None:
    _, out = report
    check_svgs(out, EXPECTED)


def test_figures_have_units_legends_beside_and_the_data(report, tmp_path) -> None:
    ctx, _ = report
    figures = figures_of(ctx, tmp_path)
    assert set(figures) == EXPECTED
    for name, fig in figures.items():
        check_figure(name, fig)
    st, data = ctx.results["flight_states"], ctx.results["flight_data"]
    (track,) = figures["flight_track.svg"].axes
    (x0, x1), (y0, y1) = track.limits()
    assert track.equal and np.isclose((x1 - x0) / track.box[2], (y1 - y0) / track.box[3])  # to scale
    line = next(s for s in track.series if s.label == "estimated track (IMU)")
    assert line.path and np.array_equal(line.x, st.p[:, 1]) and np.array_equal(line.y, st.p[:, 0])
    assert x0 <= np.nanmin(data.gps_ned[:, 1]) and np.nanmax(data.gps_ned[:, 0]) <= y1  # every fix on the plot
    (altitude,) = figures["flight_altitude.svg"].axes
    band = next(s for s in altitude.series if s.kind == "band")
    assert np.allclose(band.y[:, 1] - band.y[:, 0], 2 * st.sigma[:, 2])  # ±1σ about the estimate
    biases = figures["flight_biases.svg"].axes
    assert len({ax.xlim for ax in biases}) == 1 and [ax.show_xticks for ax in biases] == [False, False, True]
    *residuals, hist = figures["flight_gps_residuals.svg"].axes
    for ax in residuals:
        lo, hi = ax.ylim
        assert lo == -hi and all(np.all(np.abs(s.y) <= hi) for s in ax.series if s.kind == "dots")
    (bars,) = [s for s in hist.series if s.kind == "bars"]
    chi2 = flight_report_chi2(ctx)
    inside = np.mean(chi2 <= 20.0)
    assert np.sum(bars.y) * bars.width == pytest.approx(inside)  # a density over the fixes in range
    assert hist.xlim == (0.0, 20.0)


def flight_report_chi2(ctx) -> np.ndarray:
    from calibgraph.pipelines.stages import flight_results

    res = flight_results.residuals(ctx.results["flight_solution"], "gps")
    return res["chi2"][res["dof"] == 3]


def test_a_long_flight_is_drawn_with_what_the_pixels_show() -> None:
    """A band over 100 000 samples: two points per pixel column on each edge; a track of 100 000
    keyframes (no function of x): a few points per pixel it crosses, its far corner kept."""
    fig = svgplot.Figure(700, 400)
    ((ax,),) = fig.grid(left=100, right=100)  # 500 px wide
    t = np.linspace(0.0, 1000.0, 100_000)
    v = np.sin(t / 50.0)
    v[54_321] = 5.0  # a spike in the band's top edge
    ax.band(t, v - 0.1, v + 0.1, color="#123456")
    (d,) = re.findall(r"<path d='([^']*)' fill='#123456'", fig.svg())
    points = np.array([[float(c) for c in p.split(",")] for p in re.sub("[MLZ]", " ", d).split()])
    assert len(points) <= 2 * (2 * 500 + 4)
    top = ax.box[1] + ax.box[3] * 0.05 / 1.1  # the spike's pixel row (5 % margins)
    assert np.isclose(points[:, 1].min(), top, atol=0.2)

    fig = svgplot.Figure(600, 600)
    ((ax,),) = fig.grid(left=50, right=50, top=50, bottom=50)  # 500 x 500 px
    a = np.linspace(0.0, 20 * np.pi, 100_000)  # ten slow turns of a spiral
    x, y = a * np.cos(a), a * np.sin(a)
    ax.line(x, y, color="#123456", path=True)
    ax.equal = True
    (d,) = re.findall(r"<path d='([^']*)' stroke='#123456'", fig.svg())
    drawn = np.array([[float(c) for c in p.split(",")] for p in d[1:].split()])
    length_px = np.sum(np.hypot(np.diff(x), np.diff(y))) * ax.box[2] / (ax.xlim[1] - ax.xlim[0])
    assert 0.2 * length_px < len(drawn) <= 1.5 * length_px < 100_000
    fx, fy = ax._mappers()
    far = np.argmax(np.hypot(x, y))
    assert np.min(np.hypot(drawn[:, 0] - fx(x[far]), drawn[:, 1] - fy(y[far]))) < 1.5  # the outermost point stays


def test_legend_titles_notes_markers_and_an_inverted_axis_are_drawn() -> None:
    fig = svgplot.Figure(600, 300)
    ((ax,),) = fig.grid(right=250)
    ax.line([0, 1], [0, 1], label="a line")
    ax.dots([0.5], [0.2], marker="x", label="an <outlier>")
    ax.dots([0.2], [0.5], marker="o-open", label="start")
    ax.note("RMS 1 m\n(inliers)")
    ax.legend, ax.legend_title = True, "start → end"
    ax.y.invert = True
    root = ET.fromstring(fig.svg())
    text = [" ".join(s.text for s in t.iter(f"{SVG_NS}tspan")) for t in root.iter(f"{SVG_NS}text")]
    for label in ("start → end", "a line", "an <outlier>", "RMS 1 m (inliers)"):
        assert label in text, (label, text)
    box = ax.legend_box()
    assert box[3] >= 5 * 12 and box[0] >= ax.box[0] + ax.box[2]
    fx, fy = ax._mappers()
    assert fy(1.0) > fy(0.0)  # inverted: larger values lower on the page
    assert len(ax.series) == 4 and ax.series[-1].kind == "note"


def test_the_flight_pipeline_does_not_import_matplotlib(session, tmp_path) -> None:
    check_no_matplotlib(f"run('flight', [InputSpec(Path({str(session)!r}))], Path({str(tmp_path / 'out')!r}), {SETS!r})",
                        tmp_path, tmp_path / "out" / "flight_track.svg")


def test_report_page_has_the_parameter_table_and_the_outlier_count(report) -> None:
    ctx, out = report
    page = (out / "report.html").read_text(encoding="utf-8")
    g = ctx.results["flight"]["gps"]
    for title in ("Track", "Biases", "GPS residuals", "Parameters"):
        assert f"<h2>{title}</h2>" in page
    assert "GPS lever arm x [m, body FRD]" in page and "GPS time offset [ms]" in page
    assert f"{g['time_offset_s'] * 1e3:+.1f}" in page
    assert f"{g['outliers']} of {g['fixes']} fixes are outliers" in page  # the histogram's caption
    for name in ("lever_arm", "time_offset"):
        if f"{name}_note" in g:  # a parameter held at its prior says why
            assert html.escape(g[f"{name}_note"]) in page


def test_chi2_density_integrates_to_one_with_mean_three() -> None:
    from calibgraph.pipelines.stages.flight_report import chi2_pdf

    x = np.linspace(0.0, 200.0, 400_001)
    p = chi2_pdf(x, 3)
    dx = x[1] - x[0]
    assert np.sum(p) * dx == pytest.approx(1.0, abs=2e-3)
    assert np.sum(x * p) * dx == pytest.approx(3.0, abs=1e-2)
    assert chi2_pdf(np.array([1.0]), 3)[0] == pytest.approx(np.exp(-0.5) / np.sqrt(2.0 * np.pi))


def test_no_plot_file_without_plots(session, tmp_path) -> None:
    out = tmp_path / "out"
    run("flight", [InputSpec(session)], out, SETS + ["report.plots=false"])
    assert (out / "calibration.yaml").is_file()
    assert list(out.glob("*.svg")) == [] and list(out.glob("*.png")) == []


def test_report_without_the_aiding_sensors_has_none_of_their_sections(report) -> None:
    from calibgraph.pipelines.stages.flight_report import aiding_rows

    ctx, out = report
    f = ctx.results["flight"]
    assert not any(k in f for k in ("baro", "range", "laser", "mag", "height_agreement"))
    page = (out / "report.html").read_text(encoding="utf-8")
    for title in AIDING_TITLES:
        assert f"<h2>{title}</h2>" not in page
    for marker in AIDING_IDS + tuple(AIDING_SVG) + tuple(name[:-4] for name in AIDING_SVG):
        assert marker not in page
    assert not AIDING_SVG & {p.name for p in out.glob("*.svg")}
    assert aiding_rows(f) == []
    for rows in AIDING_ROWS.values():
        for row in rows:
            assert row not in page


def test_report_with_the_aiding_sensors_embeds_their_figures(sensors_report) -> None:
    ctx, out = sensors_report
    aid = ctx.results["flight_aiding"]
    present = [name for name in ("baro", "range", "laser", "mag") if getattr(aid, name) is not None]
    expected_present = {"baro", "range", "mag"} | ({"laser"} if out.name == "out_simulated" else set())
    assert set(present) == expected_present, present
    check_svgs(out, EXPECTED | AIDING_SVG)
    page = (out / "report.html").read_text(encoding="utf-8")
    titles = re.findall(r"<h2>([^<]+)</h2>", page)
    for title in AIDING_TITLES:
        assert title in titles, (title, titles)
    # the aiding sections between the GPS residuals and the parameter table
    assert titles.index("GPS residuals") < titles.index("Height sensors") < titles.index("Parameters")
    names = {"baro": "barometer", "range": "range finder", "laser": "2D laser"}
    heights = page[page.index("<h2>Height sensors</h2>"):page.index("<h2>Aiding sensor biases</h2>")]
    for name in ("baro", "range", "laser"):
        assert (names[name] in heights) == (name in present), name


def test_aiding_figures_have_units_legends_beside_and_the_data(sensors_report, tmp_path) -> None:
    ctx, _ = sensors_report
    figures = figures_of(ctx, tmp_path)
    assert set(figures) == EXPECTED | AIDING_SVG
    for name, fig in figures.items():
        check_figure(name, fig)
    aid = ctx.results["flight_aiding"]
    present = [name for name in ("baro", "range", "laser") if getattr(aid, name) is not None]
    heights = figures["flight_heights.svg"].axes
    assert len(heights) == 2 * len(present) and len({ax.xlim for ax in heights}) == 1  # one time scale
    assert [ax.show_xticks for ax in heights] == [False] * (len(heights) - 1) + [True]
    for ax in heights[1::2]:  # the residuals: symmetric, outliers on the edge
        lo, hi = ax.ylim
        assert lo == -hi and all(np.all(np.abs(s.y) <= hi) for s in ax.series if s.kind == "dots")
        assert ax.series[-1].kind == "note" and "RMS" in ax.series[-1].label
    ground = figures["flight_aiding_biases.svg"].axes[-1]
    assert ground.y.invert and "NED z" in ground.ylabel  # down drawn down
    *_, hist = figures["flight_mag_residuals.svg"].axes
    (bars,) = [s for s in hist.series if s.kind == "bars"]
    m = ctx.results["flight"]["mag"]
    assert np.sum(bars.y) * bars.width <= 1.0 + 1e-9 and hist.xlim == (-5.0, 5.0)
    assert f"({3 * m['samples']})" in bars.label or f"({m['samples']})" in bars.label


def test_report_with_the_aiding_sensors_has_their_tables(sensors_report) -> None:
    ctx, out = sensors_report
    f = ctx.results["flight"]
    page = (out / "report.html").read_text(encoding="utf-8")
    for marker in AIDING_IDS:
        assert marker in page
    for group, share in f["information"]["height_share"].items():
        assert f"{100.0 * share:.1f}%" in page, group
    for group, share in f["information"]["yaw_share"].items():
        assert f"{100.0 * share:.1f}%" in page, group
    assert html.escape(f["information"]["note"]) in page
    for key, fit in f["height_agreement"].items():
        assert f"<td>{fit['slope']:.4f}</td><td>{fit['offset_m']:+.3f}</td>" in page, key
    for group, rows in AIDING_ROWS.items():
        for row in rows:
            assert (row in page) == (group in f), (group, row)
    b = f["baro"]
    assert f"<td>{b['bias_start_m']:+.3f}</td>" in page and f"<td>{b['bias_end_m']:+.3f}</td>" in page
    m = f["mag"]
    for v in m["R_body_mag_rpy_deg"]:
        assert f"<td>{v:+.2f}</td>" in page
    for group in ("range", "laser", "mag"):  # an aiding constant held at its prior says so, and why
        for key in ("lever_arm_note", "time_offset_note", "R_note"):
            if key in f.get(group, {}):
                assert html.escape(f[group][key]) in page, (group, key)
    for group, what in (("range", "range finder"), ("laser", "2D laser")):
        for axis, estimated in zip("xyz", f.get(group, {}).get("lever_arm_estimated", ())):
            held = f"{what} lever arm {axis} [m, body FRD] (held at its prior)"
            assert (held in page) == (not estimated), held
    table = page.split("<h2>Parameters</h2>")[1].split("<table>")[1].split("</table>")[0]
    assert "e+0" not in table  # sigmas without exponents (a held time offset's 100 ms)


def test_normal_density_integrates_to_one() -> None:
    from calibgraph.pipelines.stages.flight_report import normal_pdf

    x = np.linspace(-10.0, 10.0, 200_001)
    p = normal_pdf(x)
    dx = x[1] - x[0]
    assert np.sum(p) * dx == pytest.approx(1.0, abs=1e-6)
    assert np.sum(x * x * p) * dx == pytest.approx(1.0, abs=1e-4)
