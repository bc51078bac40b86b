"""The report's plots: decimation that keeps what the pixels show, units on every axis, one scale
for before and after, whole-number ticks for counts, legends off the data, the poses' faces; every
listed SVG written, well-formed and inline in report.html."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from calibgraph.dataset import Stream
from calibgraph.pipelines.imu_intrinsics import ImuIntrinsicsConfig
from calibgraph.pipelines.stages import accel_calibration, gyro_calibration, mag_report, report
from calibgraph.readers import TableOptions, read_input
from calibgraph.svgplot import envelope, thin_points
from helpers import XSENS_ACC, XSENS_GRAVITY, XSENS_GYRO, overlaps

UNIT = re.compile(r"\[[^\]]+\]\s*$")  # a label ends in its unit: "time [s]", "static poses [count]"


def _columns(t, columns, span):
    return np.minimum(((t - span[0]) * (columns / (span[1] - span[0]))).astype(int), columns - 1)


@pytest.mark.parametrize("seed", range(5))
def test_envelope_keeps_each_pixel_columns_min_and_max(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5_000, 60_000))
    t = np.cumsum(rng.uniform(0.5, 1.5, n))
    y = np.cumsum(rng.normal(size=n))
    spikes = rng.choice(n, 7, replace=False)
    y[spikes] += rng.choice([-1, 1], 7) * 1e3  # one-sample spikes must stay visible
    columns = int(rng.integers(300, 1500))
    tt, yy = envelope(t, y, columns)
    assert len(tt) <= 2 * columns + 2 < n and np.all(np.diff(tt) > 0)
    assert tt[0] == t[0] and tt[-1] == t[-1]  # the line spans the series
    full, cut = _columns(t, columns, t[[0, -1]]), _columns(tt, columns, t[[0, -1]])
    assert np.array_equal(np.unique(full), np.unique(cut))
    for stat in (np.maximum, np.minimum):
        assert np.array_equal(_per_column(stat, full, y, columns), _per_column(stat, cut, yy, columns))
    assert set(y[spikes]) <= set(yy)


def _per_column(ufunc, col, values, columns):
    out = np.full(columns, -np.inf if ufunc is np.maximum else np.inf)
    ufunc.at(out, col, values)
    return out


def test_envelope_leaves_short_series_and_drops_nan():
    t = np.arange(100.0)
    y = np.sin(t)
    assert np.array_equal(envelope(t, y, 80)[1], y)
    y[5] = np.nan
    tt, yy = envelope(t, y, 10)
    assert np.all(np.isfinite(yy)) and 5.0 not in tt


def test_thin_points_keeps_one_point_per_occupied_cell():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=50_000), rng.normal(size=50_000)
    pick = thin_points(x, y, 200, 100)
    assert len(pick) < len(x) and np.all(np.diff(pick) > 0)
    cell = lambda xs, ys: set(zip(_cells(xs, x, 200), _cells(ys, y, 100)))  # noqa: E731
    assert cell(x[pick], y[pick]) == cell(x, y) and len(pick) == len(cell(x, y))


def _cells(v, ref, k):
    lo, hi = ref.min(), ref.max()
    return np.clip(((v - lo) * (k / (hi - lo))).astype(int), 0, k - 1).tolist()


@pytest.fixture(scope="module")
def xsens():
    acc = read_input(XSENS_ACC, TableOptions(sensor="accel")).get("accel")
    gyr = read_input(XSENS_GYRO, TableOptions(sensor="gyro")).get("gyro")
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=XSENS_GRAVITY, static={"init_duration": 50})
    a = accel_calibration.calibrate(acc, gravity=XSENS_GRAVITY, static=cfg.static, accel=cfg.accelerometer,
                                    solver=cfg.solver)
    g = gyro_calibration.calibrate(gyr, acc, a, static=cfg.static, cfg=cfg.gyroscope, solver=cfg.solver)
    return acc, gyr, a, g


def _all_axes(fig):
    """Every axes of the figure, the right-hand twins included."""
    assert fig.axes
    return [a for ax in fig.axes for a in ([ax, ax.right] if ax.right is not None else [ax])]


def _assert_units(fig):
    """Every axis label ends in a unit; only an x axis drawn without tick labels, above another
    sharing its scale, may go without one. A twin's x is its host's."""
    for ax in _all_axes(fig):
        labels = [ax.ylabel] if ax.is_twin else [ax.xlabel, ax.ylabel]
        for label in labels:
            unlabelled_shared = label == ax.xlabel and not label and ax.x.shared and not ax.show_xticks
            if not unlabelled_shared:
                assert UNIT.search(label), f"{ax.title!r}: axis label {label!r} has no unit"


def _legends_beside(fig):
    """A legend is off the data: right of its axes, clear of every axes' box, inside the figure."""
    legends = 0
    for ax in fig.axes:
        if not ax.legend:
            continue
        legends += 1
        box = ax.legend_box()
        assert ax.legend_entries() and box[0] >= ax.box[0] + ax.box[2], (ax.title, box)
        assert box[0] + box[2] <= fig.width and box[1] + box[3] <= fig.height, (ax.title, box, fig.width)
        assert not any(overlaps(box, other.box) for other in fig.axes), (ax.title, box)
    return legends


def test_imu_figures_have_units_one_scale_integer_counts_and_faces(xsens):
    acc, gyr, a, g = xsens
    figures = {
        "static": report.figure_static_intervals(acc, a),
        "norm": report.figure_norm_error(acc, a),
        "sweep": report.figure_sweep(a),
        "faces": report.figure_pose_faces(acc, a),
        "pairs": report.figure_pair_errors(g),
        "attitude": report.figure_attitude(gyr, acc, a, g),
    }
    for name, fig in figures.items():
        _assert_units(fig)
        assert _legends_beside(fig), name  # every IMU figure has a legend
    before, after = figures["norm"].axes[:2]
    assert before.ylim == after.ylim  # before and after on one scale
    assert max(np.max(np.abs(s.y)) for s in before.series if s.kind == "dots") <= before.ylim[1]
    assert f"{a.residual_rms_before:.4g}" in before.title and f"{a.residual_rms:.4g}" in after.title
    pairs = figures["pairs"].axes[0]
    bars = [s for s in pairs.series if s.kind == "bars"]
    assert pairs.y.log and len(bars) == 2 and pairs.ylim[0] <= min(np.min(b.y) for b in bars)  # one log axis
    counts = figures["sweep"].axes[0].right  # the static intervals' axis
    assert "[count]" in counts.ylabel
    for lo, hi in ((37.6, 42.4), (39.8, 40.3), (0.0, 3.0)):
        ticks = counts.y.tick_values(lo, hi)
        assert len(ticks) and np.allclose(ticks, np.round(ticks)), (lo, hi, ticks)
    faces = figures["faces"].axes[0]
    (heights,) = [s.y for s in faces.series if s.kind == "bars"]
    expect = np.bincount(report.pose_faces(a.intervals.means(a.apply(acc.values))), minlength=6)
    assert heights.tolist() == expect.tolist() and heights.sum() == len(a.intervals)
    labels = faces.x.labels(faces.x.tick_values(*faces.xlim))
    assert len(labels) == 6 and all(t.endswith("up") for t in labels)
    ticks = faces.y.tick_values(0, 5)
    assert np.allclose(ticks, np.round(ticks))
    for hemisphere in figures["faces"].axes[1:]:  # the unit circle drawn round
        (x0, x1), (y0, y1) = hemisphere.limits()
        assert np.isclose((x1 - x0) / hemisphere.box[2], (y1 - y0) / hemisphere.box[3])


def test_pose_faces_names_the_axis_nearest_to_up():
    d = np.array([[0.1, 0.2, 0.97], [-0.9, 0.3, 0.1], [0.0, -1.0, 0.0], [0.6, 0.0, -0.8]])
    assert report.FACES[0] == "+x" and report.pose_faces(d).tolist() == [4, 1, 3, 5]


def _svg_ok(path: Path) -> None:
    root = ET.fromstring(path.read_text(encoding="utf-8"))  # well-formed: text escaped
    assert root.tag == "{http://www.w3.org/2000/svg}svg" and int(root.get("width")) > 0, path.name


def test_every_listed_svg_is_written_and_inline_in_the_page(xsens, tmp_path):
    acc, gyr, a, g = xsens
    sections = [report.accel_report(tmp_path, acc, a, None), report.gyro_report(tmp_path, gyr, acc, a, g, None)]
    names = [name for section in sections for name, _ in section.images]
    assert "pose_faces.svg" in names and len(names) == 6
    for name in names:
        _svg_ok(tmp_path / name)
    assert sorted(p.name for p in tmp_path.glob("*.svg")) == sorted(names)
    calibration = {"model": "T K (raw - b)", "inputs": [], "calibgraph": "test", "created": "now"}
    report.write_html(tmp_path / "report.html", "IMU intrinsics", calibration, sections)
    page = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert page.count("<svg ") == len(names) and "<img" not in page
    for name in names:
        assert (tmp_path / name).read_text(encoding="utf-8") in page, name


def test_mag_figures_have_units_and_one_scale(tmp_path):
    from calibgraph.pipelines.magnetometer import MagnetometerPipelineConfig
    from calibgraph.pipelines.stages.mag_calibration import calibrate
    from calibgraph.simulation.mag import MagSimulateConfig, simulate_mag_session

    session = simulate_mag_session(MagSimulateConfig(seed=4))
    cfg = MagnetometerPipelineConfig(pipeline="magnetometer")
    stream = Stream("mag", 0, session.t, session.mag, "as recorded", "simulated", Path("sim"))
    result = calibrate(stream, field_norm=cfg.field_norm, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage,
                       solver=cfg.solver)
    raw = np.asarray(stream.values, float)[result.index]
    t = np.asarray(stream.t, float)[result.index]
    sphere = mag_report.figure_sphere(raw, result)
    norm = mag_report.figure_norm_error(t - t[0], raw, result)
    for fig in (sphere, norm):
        _assert_units(fig)
    assert _legends_beside(sphere) == 2 and _legends_beside(norm) == 0
    assert all(ax.equal for ax in sphere.axes)  # projections and views to scale
    limits = {ax.ylim for ax in norm.axes}
    assert len(limits) == 1  # raw, start and calibrated on one scale
    section = mag_report.mag_report(tmp_path, stream, result, None, None)
    assert [name for name, _ in section.images] == ["mag_sphere.svg", "mag_norm_error.svg"]
    for name, _ in section.images:
        _svg_ok(tmp_path / name)
        assert (tmp_path / name).stat().st_size > 5_000, name
