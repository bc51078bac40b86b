"""calibgraph run gnss on real data: the GEONET station 0759 (RINEX 2.10) against RTKLIB's
single-point solution of the same files, the Pixel 4 GnssLogger log against its ground truth,
the u-blox F9 log on its own, and the inputs it must refuse."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.errors import CalibgraphError, InputError
from calibgraph.gnss import corrections
from calibgraph.runner import InputSpec, run
from helpers import DATA, check_figure, check_no_matplotlib, check_svg_files

GEONET = DATA / "gnss" / "geonet_0759"
OBS, NAV = GEONET / "07590920.05o", GEONET / "07590920.05n"
HEADER = np.array([-3976219.5082, 3382372.5671, 3652512.9849])  # APPROX POSITION XYZ, RTKLIB's truth for it
PIXEL = DATA / "gnss" / "android_pixel4_2021"
UBLOX = DATA / "gnss" / "ublox_f9p_pygnssutils" / "pygpsdata_testobsnavdata.ubx"
# the report's figures and text each must show: axis labels with their units, legend entries, titles
FIGURE_TEXT = {
    "skyplot.svg": ("spokes: azimuth [deg], clockwise from north", "rings: elevation [deg]", "GPS (11 satellites)",
                    "elevation mask 15°", "N 0°", "E 90°", "30°", "G07", "Satellites seen (elevation, azimuth)"),
    "satellites_dop.svg": ("satellites used [count]", "DOP [1]", "time from the first epoch [min]", "PDOP", "HDOP",
                           "VDOP", "Satellites used per epoch and dilution of precision"),
    "residuals.svg": ("residual (measured − model) [m]", "time from the first epoch [min]", "residual [m]",
                      "satellite [system, PRN]", "G07", "G28", "excluded (0)", "Pseudorange residuals"),
    "scatter_en.svg": ("east [m]", "north [m]", "snapshot epochs (115)", "mean", "reference",
                       "Positions, east-north from the reference"),
}


def rtklib_positions() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GPS seconds, ECEF and sdx/sdy/sdz of RTKLIB EX 2.5.1's rnx2rtkp single-point solution (README)."""
    t, xyz, sd = [], [], []
    for line in (GEONET / "rtklib_spp.pos").read_text().splitlines():
        if line.startswith("%") or not line.strip():
            continue
        f = line.split()
        day = np.datetime64(f[0].replace("/", "-") + "T" + f[1]) - np.datetime64("1980-01-06T00:00:00")
        t.append(day / np.timedelta64(1, "s"))
        xyz.append([float(v) for v in f[2:5]])
        sd.append([float(v) for v in f[7:10]])
    return np.array(t), np.array(xyz), np.array(sd)


def enu(points: np.ndarray, at: np.ndarray) -> np.ndarray:
    llh = corrections.ecef_to_llh(at)[0]
    return (np.atleast_2d(points) - at) @ corrections.enu_rotation(llh[:1], llh[1:2])[0].T


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory):
    logging.getLogger("calibgraph").setLevel(logging.WARNING)
    out = tmp_path_factory.mktemp("geonet") / "snapshot"
    return run("gnss", [InputSpec(OBS), InputSpec(NAV)], out, ["gnss.reference_position=header"]), out


@pytest.fixture(scope="module")
def smoothed(tmp_path_factory):
    out = tmp_path_factory.mktemp("geonet") / "smoothed"
    return run("gnss", [InputSpec(OBS), InputSpec(NAV)], out,
               ["gnss.mode=smoothed", "gnss.reference_position=header", "report.plots=false"]), out


def read_positions(out: Path) -> tuple[list[str], np.ndarray]:
    lines = (out / "positions.csv").read_text().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in line.split(",")] for line in lines[1:]])


def test_snapshot_matches_rtklib_epoch_by_epoch(snapshot):
    """The same 115 epochs solved (RTKLIB's GDOP limit refuses the last five), each position within
    0.3 m of RTKLIB's, the per-epoch sigmas within 10 %. (The troposphere's mapping differs:
    RTKLIB's 1/sin(el), ours DO-229's; with RTKLIB's the largest difference falls from 0.27 to 0.18 m.)"""
    _, out = snapshot
    header, rows = read_positions(out)
    t_ref, xyz_ref, sd_ref = rtklib_positions()
    assert len(rows) == len(t_ref) == 115
    assert np.allclose(rows[:, 0], t_ref)
    assert np.linalg.norm(rows[:, 1:4] - xyz_ref, axis=1).max() < 0.3
    # RTKLIB's sdx, sdy, sdz (ECEF) against ours, turned from ENU: compare the 3-D sigma
    ours = np.sqrt(np.sum(rows[:, 10:13] ** 2, axis=1))
    theirs = np.sqrt(np.sum(sd_ref**2, axis=1))
    assert np.all(np.abs(ours / theirs - 1) < 0.1)


def test_snapshot_error_no_worse_than_rtklib(snapshot):
    ctx, _ = snapshot
    ref = ctx.results["gnss"]["reference"]
    t_ref, xyz_ref, _ = rtklib_positions()
    rtk = enu(xyz_ref, HEADER)
    rtk_rms = float(np.sqrt(np.mean(np.sum(rtk**2, axis=1))))
    assert rtk_rms == pytest.approx(1.62, abs=0.01)  # the README's table
    assert ref["rms_3d_m"] <= rtk_rms * 1.01
    assert ref["rms_horizontal_m"] < 0.7 and ref["rms_vertical_m"] < 1.5


def test_smoothed_static_position_is_better_and_within_its_sigma(snapshot, smoothed):
    """One position for the station from all 120 epochs (the five weak ones too): under 0.4 m from
    the header against the snapshot's 1.6 m per-epoch RMS, each axis within 3 sigma even of the
    graph's all-white sigma (0.2-0.6 m); the reported sigma, which does not let the satellites'
    slow errors average out, is wider still."""
    snap, sm = snapshot[0].results["gnss"], smoothed[0].results["gnss"]
    err = np.asarray(sm["reference"]["mean_error_enu_m"])
    assert np.linalg.norm(err) < snap["reference"]["rms_3d_m"] / 3
    assert sm["epochs_solved"] == 120
    white = np.asarray(sm["sigma_white_enu_m"])
    assert np.all(np.abs(err) < 3 * white) and white[2] < 1.0
    assert np.all(np.asarray(sm["sigma_enu_m"]) > white)


def test_files_and_report(snapshot, smoothed):
    ctx, out = snapshot
    header, rows = read_positions(out)
    assert ",".join(header) == "t_gps,x,y,z,lat_deg,lon_deg,h_m,clock_m,n_sats,pdop,sigma_e,sigma_n,sigma_u"
    assert np.all(rows[:, 8] >= 5) and np.all((rows[:, 9] > 1) & (rows[:, 9] < 30))
    llh = corrections.ecef_to_llh(rows[:1, 1:4])[0]
    assert rows[0, 4] == pytest.approx(np.rad2deg(llh[0]), abs=1e-8)
    cal = yaml.safe_load((out / "calibration.yaml").read_text())
    g = cal["gnss"]
    for key in ("mean_ecef", "mean_llh", "sigma_enu_m", "epochs", "residual_rms_m", "excluded", "constellations"):
        assert key in g
    assert g["constellations"]["G"]["satellites"] == 7 and g["epochs"] == 120
    check_svg_files(out, FIGURE_TEXT, 500_000)
    assert not list(smoothed[1].glob("*.svg")) and not list(smoothed[1].glob("*.png"))  # report.plots: false
    assert not (smoothed[1] / "report.html").exists()


def test_report_figures_have_units_legends_beside_and_the_data(snapshot):
    from calibgraph.pipelines.stages import gnss_results

    ctx, _ = snapshot
    figures: dict = {}
    gnss_results.report(ctx, figures)  # writes into ctx.out again: the same files
    assert set(figures) == set(FIGURE_TEXT)
    for name, fig in figures.items():
        check_figure(name, fig)
    snap = ctx.results["gnss_solution"].snapshot
    rows = snap.rows

    (sky,) = figures["skyplot.svg"].axes
    (x0, x1), (y0, y1) = sky.limits()
    assert sky.equal and not sky.frame and np.isclose((x1 - x0) / sky.box[2], (y1 - y0) / sky.box[3])
    gps = next(s for s in sky.series if s.label.startswith("GPS ("))
    ok = np.isfinite(rows.az)
    assert len(gps.x) == ok.sum() and gps.label == f"GPS ({len(set(rows.sat_names[ok]))} satellites)"
    zenith = 90 - np.rad2deg(rows.el[ok])
    assert np.allclose(np.hypot(gps.x, gps.y), zenith)  # the radius is the zenith distance
    assert np.allclose(np.arctan2(gps.x, gps.y) % (2 * np.pi), rows.az[ok] % (2 * np.pi))  # north up, east right
    assert max(np.hypot(gps.x, gps.y)) < x1 and -x1 == x0
    texts = [s.text for s in sky.series if s.kind == "text"]
    assert {"0°", "30°", "60°", "90°", "N 0°", "E 90°", "S 180°", "W 270°"} <= set(texts)
    assert set(rows.sat_names[ok]) <= set(texts)  # each satellite named
    mask = next(s for s in sky.series if s.label.startswith("elevation mask"))
    assert np.allclose(np.hypot(mask.x, mask.y), 90 - ctx.results["gnss_solution"].options.elevation_mask_deg)

    sats, dop = figures["satellites_dop.svg"].axes
    assert sats.y.integer and sats.xlim == dop.xlim and not sats.show_xticks
    step = next(s for s in sats.series if s.label == "satellites used")
    assert set(step.y.tolist()) == set(snap.n_sats.tolist()) and len(step.x) == 2 * len(snap.times)
    labels = sats.y.labels(sats.y.tick_values(*sats.ylim))
    assert all(t.lstrip("−").isdigit() for t in labels), labels  # whole numbers
    assert [s.label for s in dop.series] == ["PDOP", "HDOP", "VDOP"]
    assert np.array_equal(dop.series[0].y, snap.dop[:, 1], equal_nan=True)

    over_time, boxes = figures["residuals.svg"].axes
    used = np.isfinite(rows.residual)
    dots = [s for s in over_time.series if s.kind == "dots" and not s.label.startswith("excluded")]
    assert sum(len(s.x) for s in dots) == used.sum() and over_time.ylim == boxes.ylim
    assert [v for v, _ in boxes.x.ticks_at] == list(range(len(dots)))
    g07 = rows.residual[used & (rows.sat_names == "G07")]
    box = next(s for s in boxes.series if s.color == dots[0].color and len(s.x) == 5)
    assert np.allclose(sorted(set(box.y.tolist())), np.percentile(g07, [25, 75]))  # the quartiles

    (en,) = figures["scatter_en.svg"].axes
    assert en.equal and [s.label for s in en.series] == ["snapshot epochs (115)", "mean", "reference"]
    assert len(en.series[0].x) == snap.ok.sum()
    x_lo, x_hi = en.xlim
    assert x_lo <= np.min(en.series[0].x) and np.max(en.series[0].x) <= x_hi


def test_residual_figure_with_many_satellites_keeps_its_legend_and_labels_clear():
    """A multi-constellation log: 32 satellites in the legend (the figure grows for them), their
    names turned under the boxes, a square marker once the ten colours are used up."""
    from types import SimpleNamespace

    from calibgraph.pipelines.stages import gnss_results

    sats = [f"{s}{k:02d}" for s in "GEC" for k in range(1, 12)][:32]
    names = np.repeat(np.array(sats), 40)
    rng = np.random.default_rng(1)
    rows = SimpleNamespace(sat_names=names, times=np.arange(40) * 30.0, epoch=np.tile(np.arange(40), len(sats)),
                           excluded=np.zeros(len(names), bool), residual=rng.normal(0, 0.5, len(names)))
    fig = gnss_results.figure_residuals(rows, rows.residual)
    check_figure("residuals.svg", fig)
    over_time, boxes = fig.axes
    assert len(over_time.legend_entries()) == 33 and boxes.xticks_vertical
    assert {s.style for s in over_time.series if s.label in sats} == {"o", "s"}
    assert "rotate(-90" in fig.svg()


def test_the_gnss_pipeline_does_not_import_matplotlib(tmp_path):
    check_no_matplotlib(f"run('gnss', [InputSpec(Path({str(OBS)!r})), InputSpec(Path({str(NAV)!r}))], "
                        f"Path({str(tmp_path / 'out')!r}), ['gnss.reference_position=header'])",
                        tmp_path, tmp_path / "out" / "skyplot.svg")


def test_android_raw_log_with_broadcast_orbits(tmp_path):
    """The Pixel 4's one raw epoch, GPS L1 (the day's navigation file has GPS only): within 15 m of
    the NovAtel ground truth horizontally (the challenge's own L1 baseline: 7.1 m RMS, up to 11.8 m),
    and no further from it than RTKLIB's fix of the same epoch (10.9 m against 11.2 m)."""
    from calibgraph.readers.android_gnss import read_ground_truth

    ctx = run("gnss", [InputSpec(PIXEL / "Pixel4_GnssLog.txt"), InputSpec(PIXEL / "brdc1350.20n")], tmp_path / "o",
              ["report.plots=false"])
    g = ctx.results["gnss"]
    t, lat, lon, h = read_ground_truth(PIXEL / "Pixel4_ground_truth.csv")
    sol = ctx.results["gnss_solution"].snapshot
    k = np.argmin(np.abs(t - sol.times[0]))
    truth = corrections.llh_to_ecef(np.array([[np.deg2rad(lat[k]), np.deg2rad(lon[k]), h[k]]]))[0]
    e = enu(np.asarray(g["mean_ecef"]), truth)[0]
    assert np.hypot(e[0], e[1]) < 15.0
    # RTKLIB's single-point fix of the same epoch (the log written as RINEX, README): no worse than it
    line = next(x for x in (PIXEL / "rtklib_spp.pos").read_text().splitlines() if not x.startswith("%"))
    rtk = enu(np.array([float(v) for v in line.split()[2:5]]), truth)[0]
    assert np.hypot(e[0], e[1]) <= np.hypot(rtk[0], rtk[1]) + 0.05
    assert np.linalg.norm(np.asarray(g["mean_ecef"]) - np.array([float(v) for v in line.split()[2:5]])) < 2.0
    assert g["constellations"]["G"]["satellites"] >= 6
    assert any("without a usable ephemeris" in n for n in ctx.dataset.notes)  # Galileo, GLONASS: said so


def test_ublox_log_alone_is_enough_input(tmp_path):
    """The F9's 75 s log carries its own ephemerides in RXM-SFRBX (GPS LNAV G01 G02 G22, Galileo
    I/NAV, BeiDou D1, GLONASS strings): with no navigation file every epoch is solved. The log has no
    NAV-PVT or NAV-HPPOSLLH, so the fix is checked against independent fixes from disjoint satellite
    sets: GLONASS alone and GPS + Galileo + BeiDou (other decoders, other orbits) agree to ~20 m
    (GLONASS's FDMA code biases), and the all-system fix lies between them."""
    def fix(out, *sets):
        ctx = run("gnss", [InputSpec(UBLOX)], tmp_path / out, ["report.plots=false", *sets])
        return yaml.safe_load((tmp_path / out / "calibration.yaml").read_text())["gnss"], ctx

    g, ctx = fix("o")
    assert g["epochs"] == 75 and g["epochs_solved"] == 75
    assert g["residual_rms_m"] < 5.0
    assert set(g["constellations"]) == {"G", "E", "C", "R"}
    assert g["constellations"]["G"]["satellites"] == 3 and g["constellations"]["R"]["satellites"] >= 5
    assert max(g["sigma_enu_m"]) < 5.0
    lat, lon, h = g["mean_llh"]
    assert abs(lat - 53.4506) < 1e-3 and abs(lon + 2.2403) < 1e-3 and 50 < h < 150  # Manchester
    glonass, _ = fix("r", "gnss.systems=[R]")
    others, _ = fix("gec", "gnss.systems=[G,E,C]")
    assert glonass["epochs_solved"] == 75 and others["epochs_solved"] == 75
    assert glonass["residual_rms_m"] < 5.0 and others["residual_rms_m"] < 3.0
    mean = np.array(g["mean_ecef"])
    r, o = np.array(glonass["mean_ecef"]), np.array(others["mean_ecef"])
    assert np.linalg.norm(r - o) < 30.0
    assert np.linalg.norm(mean - r) < 20.0 and np.linalg.norm(mean - o) < 20.0
    assert not any("without a usable ephemeris" in n and ("G01" in n or "E15" in n or "R15" in n or "C30" in n)
                   for n in ctx.dataset.notes)


def test_navigation_file_of_another_day_is_refused(tmp_path):
    with pytest.raises(InputError, match="is not for the observations' day"):
        run("gnss", [InputSpec(OBS), InputSpec(PIXEL / "brdc1350.20n")], tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_observations_without_navigation_data_are_refused(tmp_path):
    with pytest.raises(InputError, match="no broadcast ephemeris"):
        run("gnss", [InputSpec(OBS)], tmp_path / "o")
    with pytest.raises(InputError, match="no raw GNSS observations"):
        run("gnss", [InputSpec(NAV)], tmp_path / "o")


def test_too_few_satellites_gives_no_fix_and_says_so(tmp_path):
    """Three satellites left: no epoch has a position, and the error says why."""
    exclude = "[G08, G11, G19, G20, G24, G01, G04, G23, G28]"
    with pytest.raises(CalibgraphError, match="fewer satellites than unknowns"):
        run("gnss", [InputSpec(OBS), InputSpec(NAV)], tmp_path / "o", [f"gnss.exclude={exclude}"])


def test_unhealthy_satellite_is_not_used(tmp_path):
    """G07's records flagged unhealthy in a copy of the navigation file (SV health, record line 7,
    second field): its measurements are not used, and the notes say so."""
    lines = NAV.read_text().splitlines()
    end = next(i for i, line in enumerate(lines) if "END OF HEADER" in line)
    for i in range(end + 1, len(lines), 8):
        if lines[i][:2].strip() == "7":
            row = lines[i + 6]
            lines[i + 6] = row[:22] + f"{1.0:19.12E}".replace("E", "D") + row[41:]
    sick = tmp_path / "07590920.05n"
    sick.write_text("\n".join(lines) + "\n")
    ctx = run("gnss", [InputSpec(OBS), InputSpec(sick)], tmp_path / "o", ["report.plots=false"])
    rows = ctx.results["gnss_solution"].snapshot.rows
    assert "G07" not in set(rows.sat_names)
    assert any("unhealthy: G07" in n for n in ctx.dataset.notes)
    assert NAV.read_text() != sick.read_text()


def test_outlier_is_excluded_by_the_chi_square_test(tmp_path):
    """A 60 m error added to G24's pseudorange in one epoch of a copy of the file: the epoch's
    chi-square test excludes G24 there, and its position stays within 3 m of the header."""
    lines = OBS.read_text().splitlines()
    epoch = next(i for i, line in enumerate(lines) if line.startswith(" 05  4  2  0 10  0.0"))
    sats = [lines[epoch][32 + 3 * k: 35 + 3 * k] for k in range(int(lines[epoch][29:32]))]
    row = epoch + 1 + sats.index("G24")
    c1 = float(lines[row][16:30])
    lines[row] = lines[row][:16] + f"{c1 + 60.0:14.3f}" + lines[row][30:]
    bad = tmp_path / "07590920.05o"
    bad.write_text("\n".join(lines) + "\n")
    ctx = run("gnss", [InputSpec(bad), InputSpec(NAV)], tmp_path / "o",
              ["report.plots=false", "gnss.reference_position=header"])
    excluded = ctx.results["gnss"]["excluded"]
    assert [e["satellite"] for e in excluded] == ["G24"]
    sol = ctx.results["gnss_solution"].snapshot
    k = int(np.argmin(np.abs(sol.times - excluded[0]["t_gps"])))
    assert np.linalg.norm(enu(sol.position[k], HEADER)) < 3.0
