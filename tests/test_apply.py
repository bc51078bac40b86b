"""``calibgraph apply``: a copy of a table, tlog or ROS bag with the readings calibrated.

The simulator's true calibration applied to its session gives its true specific force and rates
(to the noise it added); tlogs and ROS bags are read back by calibgraph's own readers; the input
is never modified (hashed), and bad inputs end in one line, a non-zero exit and nothing written.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.apply import apply_calibration
from calibgraph.errors import CalibgraphError
from calibgraph.mavlink_writer import imu_messages, new_mav, write_dataflash, write_tlog
from calibgraph.readers.rosbag import read_rosbag
from calibgraph.readers.table import TableOptions, read_table
from calibgraph.readers.tlog import read_tlog
from calibgraph.simulation.imu import SimulateConfig, simulate_from_config, simulate_session
from calibgraph.triad import TriadModel

REPO = Path(__file__).resolve().parents[1]
SHORT = ["poses=14", "init_duration=10"]


def sha(path: Path) -> str:
    if path.is_dir():
        return hashlib.sha256(b"".join(sha(p).encode() for p in sorted(path.iterdir()))).hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def calibration(path: Path, sections: dict) -> Path:
    path.write_text(yaml.safe_dump({name: {k: np.asarray(v).tolist() if k in "TKb" else v for k, v in s.items()}
                                    for name, s in sections.items()}))
    return path


def truth_calibration(sim: Path, out: Path) -> Path:
    truth = yaml.safe_load((sim / "truth.yaml").read_text())
    return calibration(out, {
        "accelerometer": {**{k: truth["accelerometer"][k] for k in "TKb"}, "units": {"raw": "m/s^2", "calibrated": "m/s^2"}},
        "gyroscope": {**{k: truth["gyroscope"][k] for k in "TKb"}, "units": {"raw": "rad/s", "calibrated": "rad/s"}},
    })


def true_motion(overrides: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's true specific force and body rates at the samples (before noise, bias and rounding)."""
    cfg = SimulateConfig(**{k: float(v) if "." in v else int(v) for k, v in (o.split("=") for o in overrides)})
    session = simulate_session(cfg)
    return session.force, session.rate


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("apply") / "sim"
    simulate_from_config(REPO / "configs" / "simulate_imu.yaml", out, SHORT)
    return out


@pytest.mark.parametrize("name", ["session.txt", "session.tlog"])
def test_the_true_calibration_gives_the_true_readings(sim, tmp_path, name, run_calibgraph):
    cal = truth_calibration(sim, tmp_path / "cal.yaml")
    before = sha(sim / name)
    out = tmp_path / f"calibrated{Path(name).suffix}"
    proc = run_calibgraph(["apply", cal, sim / name, "--out", out], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sha(sim / name) == before and out.is_file()
    data = read_table(out) if name.endswith(".txt") else read_tlog(out)
    source = read_table(sim / name) if name.endswith(".txt") else read_tlog(sim / name)
    force, omega = true_motion(SHORT)
    for sensor, true, sigma in (("accel", force, 0.01), ("gyro", omega, 0.002)):
        got, raw = data.get(sensor), source.get(sensor)
        np.testing.assert_array_equal(got.t, raw.t)
        err = got.values - true
        rms = np.sqrt(np.mean(err**2, axis=0))
        assert np.all((0.9 * sigma < rms) & (rms < 1.1 * sigma)), (sensor, rms)  # the simulated white noise
        assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma / np.sqrt(len(err)) + 1e-6)
    lines = out.read_text(errors="replace").splitlines() if name.endswith(".txt") else []
    if lines:
        assert lines[0].startswith("# calibgraph apply:") and lines[1].startswith("# t ax ay az")


def test_the_estimated_calibration_recovers_the_truth(sim, tmp_path):
    """calibgraph run imu_intrinsics, then apply: within the noise of the truth."""
    from calibgraph.runner import InputSpec, run

    run("imu_intrinsics", [InputSpec.parse(str(sim / "session.txt"))], tmp_path / "res",
        ["static.init_duration=10", "report.plots=false"])
    apply_calibration(tmp_path / "res" / "calibration.yaml", str(sim / "session.tlog"), tmp_path / "c.tlog")
    force, omega = true_motion(SHORT)
    data = read_tlog(tmp_path / "c.tlog")
    assert np.sqrt(np.mean((data.get("accel").values - force) ** 2)) < 0.012
    assert np.sqrt(np.mean((data.get("gyro").values - omega) ** 2)) < 0.0025


def _calibrations(raw_units=("m/s^2", "rad/s", "gauss")):
    ma, mg, mm = TriadModel("upper"), TriadModel("general"), TriadModel("symmetric")
    ta = ma.pack([0.01, -0.02, 0.015], [1.02, 0.98, 1.01], [0.2, -0.1, 0.3])
    tg = mg.pack([0.01, 0.0, -0.01, 0.02, 0.0, 0.01], [0.97, 1.03, 1.0], [0.01, -0.02, 0.005])
    tm = mm.pack([0.03, -0.02, 0.01], [1.8, 2.1, 1.9], [0.05, -0.04, 0.1])
    return {
        "accelerometer": {"T": ma.T(ta), "K": ma.K(ta), "b": ma.b(ta), "units": {"raw": raw_units[0], "calibrated": "m/s^2"}},
        "gyroscope": {"T": mg.T(tg), "K": mg.K(tg), "b": mg.b(tg), "units": {"raw": raw_units[1], "calibrated": "rad/s"}},
        "magnetometer": {"T": mm.T(tm), "K": mm.K(tm), "b": mm.b(tm), "units": {"raw": raw_units[2], "calibrated": "gauss"}},
    }


def _corrected(section: dict, raw: np.ndarray) -> np.ndarray:
    return (raw - np.asarray(section["b"])) * np.asarray(section["K"]) @ np.asarray(section["T"]).T


def _imu_data(n: int = 300, seed: int = 3):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    accel = np.array([0.3, -0.2, -9.7]) + rng.normal(0, 0.5, (n, 3))
    gyro = rng.normal(0, 0.3, (n, 3))
    mag = np.array([0.2, 0.05, 0.4]) + rng.normal(0, 0.05, (n, 3))
    return t, accel, gyro, mag


def test_tlog_round_trip_scaled_imu_with_the_other_messages_kept(tmp_path):
    t, accel, gyro, mag = _imu_data()
    mav = new_mav()
    imu = imu_messages(mav, t, accel, gyro, message="SCALED_IMU2", mag=mag)
    records = []
    for i, msg in enumerate(imu):
        records.append((1.7e9 + t[i], msg))
        if i % 10 == 0:
            records.append((1.7e9 + t[i], mav.attitude_encode(int(t[i] * 1e3), 0.1, -0.2, 1.0 + i * 1e-3, 0, 0, 0)))
    write_tlog(tmp_path / "in.tlog", records, mav=mav)
    cal = calibration(tmp_path / "cal.yaml", _calibrations())
    before = sha(tmp_path / "in.tlog")
    notes = apply_calibration(cal, str(tmp_path / "in.tlog"), tmp_path / "out.tlog")
    assert sha(tmp_path / "in.tlog") == before
    assert any("SCALED_IMU2 [1]" in n for n in notes)
    src, got = read_tlog(tmp_path / "in.tlog"), read_tlog(tmp_path / "out.tlog")
    sections = _calibrations()
    for sensor, section, lsb in (("accel", "accelerometer", 9.80665e-3), ("gyro", "gyroscope", 1e-3),
                                 ("mag", "magnetometer", 1e-3)):
        a, b = src.get(sensor, 1), got.get(sensor, 1)
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_allclose(b.values, _corrected(sections[section], a.values), atol=0.51 * lsb)
    np.testing.assert_array_equal(src.get("attitude").values, got.get("attitude").values)
    assert got.metadata["dropped"] == 0 and not any("corrupt" in n or "junk" in n for n in got.notes)
    assert (tmp_path / "out.tlog").stat().st_size == (tmp_path / "in.tlog").stat().st_size


def _bag(path: Path, ros1: bool, with_mag: bool = True) -> dict:
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    t, accel, gyro, mag = _imu_data(200)
    t0 = 1_700_000_000_000_000_000

    def header(ns):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return T["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id="imu")

    v3 = lambda v: T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))  # noqa: E731
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    writer = Writer1(path) if ros1 else Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
    with writer:
        ci = writer.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        cm = writer.add_connection("/mag", "sensor_msgs/msg/MagneticField", typestore=ts)
        cs = writer.add_connection("/note", "std_msgs/msg/String", typestore=ts)
        for i in range(len(t)):
            ns = t0 + int(t[i] * 1e9)
            imu = T["sensor_msgs/msg/Imu"](
                header=header(ns), orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.zeros(9), angular_velocity=v3(gyro[i]), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=v3(accel[i]), linear_acceleration_covariance=np.zeros(9))
            writer.write(ci, ns, serialize(imu, "sensor_msgs/msg/Imu"))
            if with_mag:
                m = T["sensor_msgs/msg/MagneticField"](header=header(ns), magnetic_field=v3(mag[i] * 1e-4),
                                                       magnetic_field_covariance=np.zeros(9))
                writer.write(cm, ns, serialize(m, "sensor_msgs/msg/MagneticField"))
            if i % 50 == 0:
                writer.write(cs, ns, serialize(T["std_msgs/msg/String"](data=f"note {i}"), "std_msgs/msg/String"))
    return {"accel": accel, "gyro": gyro, "mag": mag}


def _strings(path: Path) -> list[str]:
    from rosbags.highlevel import AnyReader

    from calibgraph.readers.rosbag import _bag_root

    with AnyReader([_bag_root(path)]) as reader:
        conns = [c for c in reader.connections if c.topic == "/note"]
        return [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages(connections=conns)]


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2-mcap"])
def test_rosbag_round_trip(tmp_path, ros1):
    src = tmp_path / ("in.bag" if ros1 else "in")
    _bag(src, ros1)
    out = tmp_path / ("out.bag" if ros1 else "out")
    cal = calibration(tmp_path / "cal.yaml", _calibrations())
    before = sha(src)
    apply_calibration(cal, str(src), out)
    assert sha(src) == before
    a, b = read_rosbag(src), read_rosbag(out)
    sections = _calibrations()
    for sensor, section in (("accel", "accelerometer"), ("gyro", "gyroscope"), ("mag", "magnetometer")):
        np.testing.assert_array_equal(a.get(sensor).t, b.get(sensor).t)
        np.testing.assert_allclose(b.get(sensor).values, _corrected(sections[section], a.get(sensor).values),
                                   rtol=1e-12, atol=1e-12)
    assert _strings(out) == _strings(src) == [f"note {i}" for i in range(0, 200, 50)]


def test_a_one_sensor_table_named_by_the_log_argument(tmp_path):
    t, _, _, mag = _imu_data(100)
    np.savetxt(tmp_path / "mag.csv", np.column_stack([t, mag]), delimiter=",", fmt="%.9g")
    cal = calibration(tmp_path / "cal.yaml", {"magnetometer": _calibrations()["magnetometer"]})
    apply_calibration(cal, f"mag={tmp_path / 'mag.csv'}", tmp_path / "out.csv")
    got = read_table(tmp_path / "out.csv", TableOptions(sensor="mag"))
    np.testing.assert_allclose(got.get("mag").values, _corrected(_calibrations()["magnetometer"], mag), rtol=1e-8)
    assert "," in (tmp_path / "out.csv").read_text().splitlines()[1]


def test_nothing_is_left_when_writing_fails(tmp_path, monkeypatch, sim):
    import calibgraph.apply as apply_module

    def broken(log, sensor, corrections, tmp):
        tmp.write_text("half")
        raise KeyboardInterrupt

    monkeypatch.setattr(apply_module, "_write_table", broken)
    cal = truth_calibration(sim, tmp_path / "cal.yaml")
    with pytest.raises(KeyboardInterrupt):
        apply_calibration(cal, str(sim / "session.txt"), tmp_path / "out.txt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.yaml"]


def _refused(run_calibgraph, cwd: Path, args: list, names: str, pattern: str, watched: list[Path]) -> None:
    hashes = {p: sha(p) for p in watched}
    listing = sorted(p.name for p in cwd.iterdir())
    proc = run_calibgraph(["apply", *args], cwd=cwd)
    assert proc.returncode not in (0, 1) and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibgraph: error: "), proc.stderr
    assert names in lines[0] and pattern in lines[0], lines[0]
    assert sorted(p.name for p in cwd.iterdir()) == listing  # nothing written, no partial file
    assert all(sha(p) == h for p, h in hashes.items())


def test_bad_inputs_are_one_line_errors_and_write_nothing(tmp_path, sim, run_calibgraph):
    log = tmp_path / "session.tlog"
    log.write_bytes((sim / "session.tlog").read_bytes())
    good = truth_calibration(sim, tmp_path / "cal.yaml")
    (tmp_path / "gnss.yaml").write_text(yaml.safe_dump({"gnss": {"position": [1, 2, 3]}, "notes": []}))
    _refused(run_calibgraph, tmp_path, ["gnss.yaml", "session.tlog", "--out", "new.tlog"], "gnss.yaml",
             "no accelerometer, gyroscope or magnetometer section", [log])
    _refused(run_calibgraph, tmp_path, ["cal.yaml", "session.tlog", "--out", "session.tlog"], "session.tlog",
             "never overwrites its input", [log, good])
    _refused(run_calibgraph, tmp_path, ["cal.yaml", "session.tlog", "--out", "./session.tlog"], "session.tlog",
             "never overwrites its input", [log])
    (tmp_path / "taken.tlog").write_bytes(b"keep")
    _refused(run_calibgraph, tmp_path, ["cal.yaml", "session.tlog", "--out", "taken.tlog"], "taken.tlog", "--force",
             [log, tmp_path / "taken.tlog"])
    write_dataflash(tmp_path / "flight.bin", [("PARM", (0, "INS_ACCOFFS_X", 0.1, 0.0))])
    _refused(run_calibgraph, tmp_path, ["cal.yaml", "flight.bin", "--out", "new.bin"], "flight.bin",
             "apply writes tables (.csv, .txt), MAVLink tlogs (.tlog) and ROS bags", [tmp_path / "flight.bin"])
    counts = _calibrations(("counts", "counts", "counts"))
    calibration(tmp_path / "counts.yaml", {k: counts[k] for k in ("accelerometer", "gyroscope")})
    _refused(run_calibgraph, tmp_path, ["counts.yaml", "session.tlog", "--out", "new.tlog"], "session.tlog",
             "in m/s^2, the calibration's raw readings in counts", [log])
    _refused(run_calibgraph, tmp_path, ["cal.yaml", "missing.tlog", "--out", "new.tlog"], "missing.tlog",
             "no such file", [log])


def test_force_replaces_an_earlier_output_never_the_input(tmp_path, sim):
    cal = truth_calibration(sim, tmp_path / "cal.yaml")
    out = tmp_path / "out.tlog"
    out.write_bytes(b"old")
    apply_calibration(cal, str(sim / "session.tlog"), out, force=True)
    assert read_tlog(out).get("accel").count > 0
    with pytest.raises(CalibgraphError, match="never overwrites its input"):
        apply_calibration(cal, str(sim / "session.tlog"), sim / "session.tlog", force=True)
