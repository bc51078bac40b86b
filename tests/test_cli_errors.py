"""``calibgraph run`` on bad input: one clear line on stderr, a non-zero exit, nothing written.

Every failing case checks the same contract: the exit code is non-zero (and not 1, Python's code
for an uncaught exception), stderr is exactly one line starting ``calibgraph: error:`` that names
the file at fault (plus the line, field or key where relevant), no traceback, the ``--out``
folder (and no partial folder beside it) exists afterwards, and the inputs are byte-identical.
The runs use ``--quiet`` so that progress lines do not count; one test checks the error line
without it.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
IMU_CONFIG = REPO / "configs" / "imu_intrinsics.yaml"
SIMULATE_CONFIG = REPO / "configs" / "simulate_imu.yaml"
SHORT_RUN = ("--set", "static.init_duration=10")  # for the short_session fixture's recordings
OUT = "out"


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass
class Case:
    """A bad run: its arguments (besides ``run CONFIG ... --out out -q``) and what the error must say."""

    inputs: list[str]  # --input values, as typed (paths relative to the test's folder)
    files: list[Path]  # the files whose bytes must not change
    names: str  # the file the error must name, as given on the command line
    expect: list[str] = field(default_factory=list)  # regexes the error line must match
    overrides: list[str] = field(default_factory=list)  # --set values
    config: Path = IMU_CONFIG


def assert_clean_error(proc, cwd: Path, files: dict[Path, str], names: str, expect: list[str]) -> str:
    """The shared contract of a refused run; returns the error line."""
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout, proc.stderr
    assert proc.returncode not in (0, 1), f"exit {proc.returncode}\n{proc.stderr}"
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, f"stderr is not one line:\n{proc.stderr}"
    line = lines[0]
    assert line.startswith("calibgraph: error: "), line
    assert names in line, f"the error does not name {names}: {line}"
    for pattern in expect:
        assert re.search(pattern, line), f"{pattern!r} not in: {line}"
    assert not (cwd / OUT).exists(), f"--out was created: {sorted(p.name for p in (cwd / OUT).iterdir())}"
    partial = [p.name for p in cwd.iterdir() if p.name.startswith(f".{OUT}.")]
    assert not partial, f"partial output left behind: {partial}"
    for path, digest in files.items():
        assert sha256(path) == digest, f"{path} was modified"
    return line


# ---------------------------------------------------------------------------------------------
# Bad inputs, built in the test's folder from the shared simulated session.


def _lines(session: Path) -> list[str]:
    """Lines of the simulated table: line 1 is the '# t ax ay az gx gy gz' comment, data from line 2."""
    return (session / "session.txt").read_text().splitlines()


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def _columns(lines: list[str], keep: int) -> list[str]:
    return [" ".join(line.split()[:keep]) if not line.startswith("#") else line for line in lines]


def case_empty(tmp: Path, session: Path) -> Case:
    path = tmp / "empty.txt"
    path.write_bytes(b"")
    return Case(["accel=empty.txt"], [path], "empty.txt", [r"empty"])


def case_nan_rows(tmp: Path, session: Path) -> Case:
    """Most rows NaN: not a recoverable dropout (a few NaN rows are dropped with a count: see
    test_a_few_nan_rows_are_dropped_with_a_count)."""
    lines = _lines(session)
    for number in range(101, len(lines) + 1):  # 1-based line numbers; the 4th token is az
        tokens = lines[number - 1].split()
        tokens[3] = "nan"
        lines[number - 1] = " ".join(tokens)
    path = _write(tmp / "nan.txt", lines)
    return Case(["nan.txt"], [path], "nan.txt", [r"\bline 101\b", r"\baz\b", r"(?i)nan", r"more than half"])


def case_time_not_increasing(tmp: Path, session: Path) -> Case:
    lines = _lines(session)
    lines[500], lines[501] = lines[501], lines[500]  # lines 501 and 502 swapped: time goes back at 502
    path = _write(tmp / "unsorted.txt", lines)
    return Case(["unsorted.txt"], [path], "unsorted.txt", [r"\bline 502\b", r"(?i)time|\bt\b"])


def case_five_columns(tmp: Path, session: Path) -> Case:
    path = _write(tmp / "five.txt", _columns(_lines(session), 5))
    return Case(["five.txt"], [path], "five.txt", [r"\b5 columns\b", r"\b4\b.*\b7\b"])


def case_ragged_line(tmp: Path, session: Path) -> Case:
    lines = _columns(_lines(session), 4)
    lines[300] = " ".join(lines[300].split()[:3])  # line 301 has 3 columns, the others 4
    path = _write(tmp / "ragged.txt", lines)
    return Case(["accel=ragged.txt"], [path], "ragged.txt", [r"\bline 301\b", r"\b3 columns\b", r"\b4\b"])


def case_one_pose(tmp: Path, session: Path) -> Case:
    from calibgraph.simulation.imu import simulate_from_config

    # Still for the whole 30 s: one static interval. (The recording must last at least twice
    # static.init_duration, else the detector refuses it before counting intervals.)
    simulate_from_config(SIMULATE_CONFIG, tmp / "still", ["poses=1", "init_duration=30", "outputs=[table]"])
    path = tmp / "still" / "session.txt"
    return Case(["still/session.txt"], [path], "still/session.txt",
                [r"\b1 static interval", r"\b12\b[^;]*\bneeded\b"], overrides=list(SHORT_RUN[1::2]))


def case_tlog_without_imu(tmp: Path, session: Path) -> Case:
    from calibgraph.mavlink_writer import new_mav, write_tlog

    mav = new_mav()
    path = tmp / "heartbeats.tlog"
    write_tlog(path, [(1.7e9 + i, mav.heartbeat_encode(2, 3, 0, 0, 4)) for i in range(20)])
    return Case(["heartbeats.tlog"], [path], "heartbeats.tlog", [r"no IMU message", r"HIGHRES_IMU", r"HEARTBEAT"])


def case_sensor_not_named(tmp: Path, session: Path) -> Case:
    path = _write(tmp / "acc.txt", _columns(_lines(session), 4))
    return Case(["acc.txt"], [path], "acc.txt", [r"--input accel=\S*acc\.txt"])


def case_time_in_ms(tmp: Path, session: Path) -> Case:
    data = np.loadtxt(session / "session.txt")[:, :4]
    data[:, 0] *= 1e3
    path = tmp / "acc_ms.txt"
    np.savetxt(path, data, fmt="%.10g")
    return Case(["accel=acc_ms.txt"], [path], "acc_ms.txt", [r"millisecond", r"input\.time_scale"])


def _planar_session(path: Path, rng: np.random.Generator) -> None:
    """Poses rotated about the body x axis only: x never sees gravity. 10 s still start, 14 poses."""
    rate, g = 100.0, 9.81
    angles, held = [0.3], [10.0]
    for k in range(1, 14):
        angles.append(0.3 + k * 2 * np.pi / 14 + rng.uniform(-0.1, 0.1))
        held.append(rng.uniform(2.0, 3.0))
    profile: list[float] = []
    for k, (angle, hold) in enumerate(zip(angles, held)):
        if k:
            s = (1 - np.cos(np.pi * np.arange(1, 101) / 100)) / 2  # 1 s smooth turn
            profile.extend(angles[k - 1] + s * (angle - angles[k - 1]))
        profile.extend([angle] * int(hold * rate))
    a = np.asarray(profile)
    # R = Rx(a): raw = R^T [0, 0, -g] = -g [0, sin a, cos a], plus white noise.
    raw = -g * np.column_stack([np.zeros_like(a), np.sin(a), np.cos(a)]) + rng.normal(0.0, 0.01, (len(a), 3))
    np.savetxt(path, np.column_stack([np.arange(len(a)) / rate, raw]), fmt="%.9g", header="t x y z")


def case_planar_rotations(tmp: Path, session: Path) -> Case:
    path = tmp / "planar.txt"
    _planar_session(path, np.random.default_rng(5))
    direction = r"\[\+1\.00, [+-]0\.00, [+-]0\.00\]"  # the body x axis
    return Case(["accel=planar.txt"], [path], "planar.txt", [direction, r"observ"], overrides=list(SHORT_RUN[1::2]))


def case_missing_file(tmp: Path, session: Path) -> Case:
    return Case(["accel=missing.txt"], [], "missing.txt", [r"no such file"])


def _session_case(session: Path, expect: list[str], overrides: list[str], config: Path = IMU_CONFIG) -> Case:
    """A config error on the good session: the error names the config file."""
    table = session / "session.txt"
    return Case([str(table)], [table, config], str(config), expect, [*SHORT_RUN[1::2], *overrides], config)


def case_unknown_key(tmp: Path, session: Path) -> Case:
    allowed = r"init_duration.*window.*min_intervals"
    return _session_case(session, [r"static\.windw", r"unknown", allowed], ["static.windw=1"])


def case_bad_value(tmp: Path, session: Path) -> Case:
    return _session_case(session, [r"static\.window", r"-1\b", r"greater than 0|> ?0"], ["static.window=-1"])


def case_gravity_units(tmp: Path, session: Path) -> Case:
    return _session_case(session, [r"\bgravity\b", r"\b981\b", r"m/s\^2"], ["gravity=981"])


def case_unknown_pipeline(tmp: Path, session: Path) -> Case:
    config = tmp / "extrinsics.yaml"
    raw = yaml.safe_load(IMU_CONFIG.read_text())
    raw["pipeline"] = "imu_extrinsics"
    config.write_text(yaml.safe_dump(raw))
    return _session_case(session, [r"\bpipeline\b", r"imu_extrinsics", r"imu_intrinsics"], [], config)


CASES: dict[str, Callable[[Path, Path], Case]] = {
    name.removeprefix("case_"): fn for name, fn in dict(globals()).items() if name.startswith("case_")
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_clear_line(name: str, tmp_path: Path, short_session: Path, run_calibgraph) -> None:
    case = CASES[name](tmp_path, short_session)
    files = {f: sha256(f) for f in case.files}
    args = ["run", case.config, *[a for i in case.inputs for a in ("--input", i)], "--out", OUT, "--quiet"]
    args += [a for s in case.overrides for a in ("--set", s)]
    proc = run_calibgraph(args, tmp_path)
    assert_clean_error(proc, tmp_path, files, case.names, case.expect)


def test_error_is_last_line_without_quiet(tmp_path: Path, run_calibgraph) -> None:
    """Without --quiet progress lines come first; the error is still the one last line."""
    case = case_one_pose(tmp_path, tmp_path)
    files = {f: sha256(f) for f in case.files}
    proc = run_calibgraph(["run", IMU_CONFIG, "--input", *case.inputs, "--out", OUT, *SHORT_RUN], tmp_path)
    assert "Traceback" not in proc.stderr and proc.returncode not in (0, 1), proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert [line for line in lines if "error" in line.lower()] == lines[-1:], proc.stderr
    assert lines[-1].startswith("calibgraph: error: ") and case.names in lines[-1]
    assert not (tmp_path / OUT).exists()
    assert all(sha256(f) == d for f, d in files.items())


def test_existing_folder_is_refused_and_untouched(tmp_path: Path, short_session: Path, run_calibgraph) -> None:
    table = short_session / "session.txt"
    before = sha256(table)
    out = tmp_path / OUT
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("my notes\n")
    (out / "sub" / "data.csv").write_text("1,2,3\n")
    proc = run_calibgraph(["run", IMU_CONFIG, "--input", table, "--out", OUT, "--quiet", *SHORT_RUN], tmp_path)
    assert "Traceback" not in proc.stderr and proc.returncode not in (0, 1), proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibgraph: error: "), proc.stderr
    assert OUT in lines[0] and "not empty" in lines[0], lines[0]
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == ["notes.txt", "sub", "sub/data.csv"]
    assert (out / "notes.txt").read_text() == "my notes\n" and (out / "sub" / "data.csv").read_text() == "1,2,3\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".{OUT}.")]
    assert sha256(table) == before


def test_valid_session_writes_results(tmp_path: Path, short_session: Path, run_calibgraph) -> None:
    table = short_session / "session.txt"
    before = sha256(table)
    proc = run_calibgraph(["run", IMU_CONFIG, "--input", table, "--out", OUT, "--quiet", *SHORT_RUN], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "error" not in proc.stderr.lower(), proc.stderr
    out = tmp_path / OUT
    assert (out / "calibration.yaml").is_file() and (out / "report.html").is_file()
    plots = sorted(out.glob("*.svg"))
    assert plots, sorted(p.name for p in out.iterdir())
    html = (out / "report.html").read_text()
    assert all(p.read_text() in html for p in plots), "report.html does not show every plot"
    result = yaml.safe_load((out / "calibration.yaml").read_text())
    truth = yaml.safe_load((short_session / "truth.yaml").read_text())
    for name in ("K", "b"):  # within 4 of the sigmas the run reports (not a fixed tolerance)
        est, sig = np.asarray(result["accelerometer"][name]), np.asarray(result["accelerometer"]["sigma"][name])
        assert np.all(np.abs(est - np.asarray(truth["accelerometer"][name])) <= 4 * sig), (name, est, sig)
    assert result["inputs"][0]["sha256"] == before == sha256(table)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".{OUT}.")]


def test_a_one_sensor_table_is_the_one_sensor_pipelines_sensor(tmp_path):
    """`calibgraph run magnetometer --input mag.txt` on what `calibgraph simulate simulate_mag` writes
    (a t x y z table) reads it as the magnetometer; a two-sensor pipeline asks which, naming its own."""
    from calibgraph.errors import InputError
    from calibgraph.runner import InputSpec, run
    from calibgraph.simulation.mag import simulate_from_config

    simulate_from_config("simulate_mag", tmp_path / "sim")
    ctx = run("magnetometer", [InputSpec.parse(str(tmp_path / "sim" / "mag.txt"))], tmp_path / "out",
              ["report.plots=false"])
    assert [s.sensor for s in ctx.dataset.streams] == ["mag"]
    with pytest.raises(InputError) as err:
        run("imu_intrinsics", [InputSpec.parse(str(tmp_path / "sim" / "mag.txt"))], tmp_path / "out2", [])
    text = str(err.value)
    assert "one of accel, gyro:" in text and "--input accel=" in text


def test_a_folder_without_what_a_reader_needs_says_what_is_missing(tmp_path):
    """A ROS 2 bag folder whose metadata.yaml is missing: not "is a folder, not a file" (folders are
    valid inputs) but what a folder needs, and what this one holds."""
    from calibgraph.errors import InputError
    from calibgraph.readers import read_input

    bag = tmp_path / "rosbag2_2024"
    bag.mkdir()
    (bag / "rosbag2_2024_0.db3").write_bytes(b"SQLite format 3\0")
    with pytest.raises(InputError) as err:
        read_input(bag)
    text = str(err.value)
    assert "metadata.yaml" in text and "rosbag2_2024_0.db3" in text and "not a file" not in text


def test_inputs_given_twice_and_a_reference_of_another_pipeline(tmp_path):
    """Accepted silently before: the same file twice, two files for one sensor, a --reference that
    another pipeline wrote. Each is now an error that names both, or a warning where harmless."""
    from calibgraph.errors import CalibgraphError, InputError
    from calibgraph.runner import InputSpec, run
    from calibgraph.simulation.mag import simulate_from_config

    simulate_from_config("simulate_mag", tmp_path / "sim")
    mag = tmp_path / "sim" / "mag.txt"
    other = tmp_path / "mag2.txt"
    other.write_bytes(mag.read_bytes())
    with pytest.raises(CalibgraphError, match="given twice"):
        run("magnetometer", [InputSpec.parse(f"mag={mag}"), InputSpec.parse(str(mag))], tmp_path / "o1", [])
    with pytest.raises(CalibgraphError, match=r"--input mag= given twice .*mag.txt and .*mag2.txt"):
        run("magnetometer", [InputSpec.parse(f"mag={mag}"), InputSpec.parse(f"mag={other}")], tmp_path / "o2", [])
    imu_ref = tmp_path / "imu.yaml"
    imu_ref.write_text("accelerometer: {T: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], K: [1, 1, 1], b: [0, 0, 0]}\n")
    with pytest.raises(InputError) as err:
        run("magnetometer", [InputSpec.parse(f"mag={mag}")], tmp_path / "o3", ["report.plots=false"],
            reference=imu_ref)
    assert "not a reference for the magnetometer pipeline" in str(err.value) and "accelerometer" in str(err.value)
    assert not (tmp_path / "o3").exists()  # nothing half-written


def test_sigterm_stops_a_run_like_ctrl_c(tmp_path, calibgraph_exe):
    """A scheduler's SIGTERM: exit 130 with the interrupted message, no temporary folder beside or
    inside --out, and an earlier result in --out left as it was."""
    import signal
    import subprocess
    import time

    from calibgraph.simulation.flight import simulate_flight_from_config

    simulate_flight_from_config("simulate_flight", tmp_path / "sim", ["duration_s=240", "outputs=[tlog]"])
    out = tmp_path / "out"
    out.mkdir()
    (out / "calibration.yaml").write_text("earlier: true\n")
    proc = subprocess.Popen([calibgraph_exe, "run", "flight", "--input", str(tmp_path / "sim" / "session.tlog"),
                             "--out", str(out)], cwd=tmp_path, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    time.sleep(4.0)  # into the solve (the run takes about 15 s)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert "interrupted" in err.decode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "sim"]
    assert sorted(p.name for p in out.iterdir()) == ["calibration.yaml"]
    assert (out / "calibration.yaml").read_text() == "earlier: true\n"


def test_a_few_nan_rows_are_dropped_with_a_count(tmp_path):
    """A table with NaN rows (a driver's gaps): the rows are dropped, counted in the notes, and the
    run goes on."""
    from calibgraph.readers import read_input

    rows = [f"{i * 0.01:.2f} 0.2 0.0 0.4" for i in range(300)]
    for i in (10, 11, 200):
        rows[i] = f"{i * 0.01:.2f} nan nan nan"
    table = tmp_path / "mag.txt"
    table.write_text("\n".join(rows) + "\n")
    from calibgraph.readers import TableOptions

    ds = read_input(table, TableOptions(sensor="mag"))
    assert ds.streams[0].count == 297
    assert any("dropped 3 of 300 rows with a NaN or infinite value" in n and "line 11" in n for n in ds.notes)


def test_si_readings_show_the_scale_error_to_its_sigma(tmp_path: Path, short_session: Path, run_calibgraph) -> None:
    """An SI table's K is the scale itself: the table shows K - 1 with the digits its sigma needs,
    not a '1/K [m/s^2 per m/s²] 0.98' row."""
    proc = run_calibgraph(["run", IMU_CONFIG, "--input", short_session / "session.txt", "--out", OUT, "--quiet",
                           "--set", "report.plots=false", *SHORT_RUN], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "1/K" not in proc.stdout and "per m/s" not in proc.stdout
    rows = [line.split() for line in proc.stdout.splitlines() if "(scale error)" in line]
    assert len(rows) == 6, proc.stdout  # accelerometer and gyroscope, three axes each
    for row in rows:
        value, sigma = row[-2], float(row[-1])
        decimals = len(value.split(".")[1])
        assert 10.0 ** -decimals <= sigma, (value, sigma)  # the last digit shown is below the sigma


def test_run_help_names_every_packaged_pipeline(tmp_path: Path, run_calibgraph) -> None:
    """`calibgraph run --help` lists the pipelines one can name, and nothing else (no simulate_*)."""
    from calibgraph.pipelines import available_pipelines

    out = run_calibgraph(["run", "--help"], tmp_path).stdout
    listed = " ".join(out.split()).split("packaged config: ")[1].split(" options")[0]
    assert [n.strip() for n in listed.split(",")] == list(available_pipelines())
    assert "simulate" not in listed


NAV = Path(__file__).parent / "data" / "gnss" / "geonet_0759" / "07590920.05n"


@pytest.mark.parametrize("config, sets, message", [
    ("simulate_camera", ["target.cols=30", "target.rows=30"],
     "an aprilgrid of 30 x 30 = 900 tags: DICT_APRILTAG_36h11 has 587; lower target.cols or target.rows"),
    ("simulate_camera", ["target.pixels_per_m=100000"],
     "target.pixels_per_m 100000: the target's texture would be 40400 x 40400 texels (at most 6000 x 6000)"),
    ("simulate_flight", ["duration_s=20", "gnss_raw.enabled=true", f"gnss_raw.navigation={NAV}", "gnss_raw.systems=[C]"],
     "gnss_raw.systems ['C']: the navigation file has no satellite of these systems"),
], ids=["aprilgrid_tags", "target_texture", "gnss_systems"])
def test_a_simulation_it_cannot_make_is_one_line(run_calibgraph, tmp_path, config, sets, message):
    """What a simulator cannot make (more tags than the dictionary has, a texture beyond memory, a
    constellation the navigation file lacks) is one line naming the key, exit 2, nothing written;
    these had been tracebacks."""
    done = run_calibgraph(["simulate", config, "--out", str(tmp_path / "sim"),
                           *[x for kv in sets for x in ("--set", kv)]], tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert lines[-1].startswith("calibgraph: error: ") and message in lines[-1], lines
    assert not (tmp_path / "sim").exists()
