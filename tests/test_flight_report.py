"""calibgraph run flight's report: report.html and the PNGs it embeds, on a short simulated flight;
with report.plots=false no PNG at all."""

from __future__ import annotations

import html
import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from calibgraph.runner import InputSpec, run
from calibgraph.simulate_flight import simulate_flight_from_config

SETS = ["gps.sigma_h_m=0.15", "gps.sigma_v_m=0.3"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EXPECTED = {"flight_track.png", "flight_altitude.png", "flight_biases.png", "flight_gps_residuals.png"}


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("flight_report") / "sim"
    simulate_flight_from_config("simulate_flight", out, ["duration_s=40"])
    return out / "session.tlog"


@pytest.fixture(scope="module")
def report(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("flight_report") / "out"
    ctx = run("flight", [InputSpec(session)], out, SETS)
    return ctx, out


def png_size(path: Path) -> tuple[int, int]:
    """Width and height of a PNG, after checking its signature, its IHDR and every chunk's CRC."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name}: not a PNG"
    pos, chunks = 8, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        assert zlib.crc32(kind + body) == crc, f"{path.name}: bad CRC in {kind!r}"
        chunks.append(kind)
        pos += 12 + length
    assert chunks[0] == b"IHDR" and chunks[-1] == b"IEND" and b"IDAT" in chunks, (path.name, chunks)
    ihdr_at = 16
    return struct.unpack(">II", data[ihdr_at:ihdr_at + 8])


def test_report_embeds_every_plot_and_each_is_a_valid_png(report) -> None:
    _, out = report
    page = (out / "report.html").read_text(encoding="utf-8")
    embedded = re.findall(r"<img src='([^']+)'", page)
    assert set(embedded) == EXPECTED and len(embedded) == len(EXPECTED), embedded
    written = {p.name for p in out.glob("*.png")}
    assert written == set(embedded), (written, embedded)  # no PNG left out of the page, none missing
    for name in embedded:
        path = out / name
        assert 10_000 < path.stat().st_size < 1_500_000, (name, path.stat().st_size)
        width, height = png_size(path)
        assert 600 <= width <= 2000 and 300 <= height <= 1500, (name, width, height)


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


def test_no_png_without_plots(session, tmp_path) -> None:
    out = tmp_path / "out"
    run("flight", [InputSpec(session)], out, SETS + ["report.plots=false"])
    assert (out / "calibration.yaml").is_file()
    assert list(out.glob("*.png")) == []
