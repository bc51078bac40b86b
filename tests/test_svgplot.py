"""calibgraph.svgplot: no more points drawn than the pixels show (spikes kept), nice ticks (whole
numbers for counts, decades on log axes), shared scales, escaped text; report.html embeds PNGs by
name and SVGs inline."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from calibgraph import svgplot
from calibgraph.pipelines.base import ReportSection
from calibgraph.pipelines.stages import report


def _paths(svg: str) -> list[str]:
    return re.findall(r"<path d='([^']*)' stroke='#123456'", svg)


def test_a_long_line_is_drawn_with_two_points_a_pixel_column_and_keeps_its_spike():
    fig = svgplot.Figure(700, 300)
    ((ax,),) = fig.grid(left=100, right=100)  # 500 px wide
    t = np.arange(200_000) / 100.0
    y = np.sin(t)
    y[123_457] = 40.0
    ax.line(t, y, color="#123456")
    (d,) = _paths(fig.svg())
    points = np.array([[float(v) for v in p.split(",")] for p in d[1:].split()])
    assert len(points) <= 2 * 500 + 4
    assert np.isclose(points[:, 1].min(), ax.box[1] + ax.box[3] * 0.05 / 1.1, atol=0.1)  # the spike's pixel row


def test_a_dense_cloud_keeps_one_dot_per_dot_sized_cell():
    fig = svgplot.Figure(400, 300)
    ((ax,),) = fig.grid(left=50, right=50, top=50, bottom=50)  # 300 x 200 px
    rng = np.random.default_rng(1)
    ax.dots(rng.normal(size=100_000), rng.normal(size=100_000), color="#123456", size=4)
    (d,) = _paths(fig.svg())
    assert 100 < d.count("M") <= (300 // 4 + 1) * (200 // 4 + 1)


def test_nice_ticks_whole_numbers_for_counts_and_decades_on_log_axes():
    linear = svgplot.Scale()
    assert linear.tick_values(0.0, 1.0, 5).tolist() == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    assert linear.tick_values(-0.45, 0.45, 4).tolist() == pytest.approx([-0.4, -0.2, 0.0, 0.2, 0.4])
    assert linear.labels(linear.tick_values(-0.45, 0.45, 4))[0] == "−0.4"
    counts = svgplot.Scale(integer=True)
    for lo, hi in ((37.6, 42.4), (0.0, 2.5), (0.0, 1000.0)):
        ticks = counts.tick_values(lo, hi, 6)
        assert len(ticks) >= 2 and np.array_equal(ticks, np.round(ticks)), (lo, hi, ticks)
    log = svgplot.Scale(log=True)
    assert log.tick_values(0.05, 20.0, 6).tolist() == [0.1, 1.0, 10.0]
    assert log.labels(np.array([1e-3, 1.0, 1e6])) == ["0.001", "1", "1e+06"]


def test_shared_scales_take_the_union_or_one_set_limit():
    fig = svgplot.Figure(600, 600)
    (top,), (bottom,) = fig.grid(2, 1, sharex=True, sharey=True)
    top.line([0, 1], [0, 1])
    bottom.line([0, 2], [-3, 0])
    assert top.ylim == bottom.ylim and top.ylim[0] < -3 and top.ylim[1] > 1 and top.xlim == bottom.xlim
    bottom.y.fixed = (-5.0, 5.0)
    assert top.ylim == (-5.0, 5.0)
    assert not top.show_xticks and bottom.show_xticks


def test_text_is_escaped_and_the_svg_is_well_formed(tmp_path):
    fig = svgplot.Figure(500, 300, "escape", title="a < b & c > d")
    ((ax,),) = fig.grid(right=150)
    ax.line([0, 1], [1, 2], label="'quoted' <label>")
    ax.xlabel, ax.ylabel, ax.legend = "x & y [m]", "<y> [s]", True
    fig.save(tmp_path / "escape.svg")
    root = ET.parse(tmp_path / "escape.svg").getroot()
    texts = ["".join(t.itertext()) for t in root.iter("{http://www.w3.org/2000/svg}text")]
    assert {"a < b & c > d", "x & y [m]", "<y> [s]", "'quoted' <label>"} <= set(texts)


def test_write_html_embeds_pngs_by_name_and_svgs_inline(tmp_path):
    fig = svgplot.Figure(200, 100, "inline")
    fig.grid()[0][0].line([0, 1], [0, 1])
    fig.save(tmp_path / "b.svg")
    (tmp_path / "a.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    calibration = {"model": "m", "inputs": [], "calibgraph": "test", "created": "now"}
    report.write_html(tmp_path / "report.html", "t", calibration,
                      [ReportSection("s", "", [("a.png", "a PNG"), ("b.svg", "an SVG")])])
    page = (tmp_path / "report.html").read_text()
    assert "<img src='a.png' alt='a PNG'>" in page and (tmp_path / "b.svg").read_text() in page
