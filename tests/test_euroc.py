"""EuRoC / ASL folders: small recordings written here, read by readers.euroc."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calibgraph.errors import InputError
from helpers import damage
from calibgraph.readers import read_input
from calibgraph.readers import euroc
from calibgraph.readers.euroc import image_files, read_euroc

T0 = 1_403_636_579_758_555_392  # ns, EuRoC MH_01's first IMU stamp
N = 300
HEADER = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
          "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
CAM_YAML = """# General sensor definitions.
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""


def seconds(ns) -> np.ndarray:
    ns = np.asarray(ns, dtype=np.int64)
    return (ns // 10**9).astype(float) + (ns % 10**9).astype(float) * 1e-9


def imu_data(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ns = T0 + np.arange(N, dtype=np.int64) * 5_000_000
    gyro = rng.normal(0, 0.01, (N, 3))
    accel = np.array([9.2, 0.1, -3.0]) + rng.normal(0, 0.05, (N, 3))
    return ns, gyro, accel


def write_imu(path: Path, ns, gyro, accel, header: str | None = HEADER) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [header] if header is not None else []
    lines += [",".join([str(int(t)), *map(repr, g), *map(repr, a)]) for t, g, a in zip(ns, gyro.tolist(), accel.tolist())]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_cam(folder: Path, ns, *, with_yaml: bool = True, frames: bool = True) -> Path:
    (folder / "data").mkdir(parents=True, exist_ok=True)
    rows = ["#timestamp [ns],filename"] + [f"{int(t)},{int(t)}.png" for t in ns]
    (folder / "data.csv").write_text("\n".join(rows) + "\n")
    if frames:
        for t in ns:
            (folder / "data" / f"{int(t)}.png").write_bytes(b"")
    if with_yaml:
        (folder / "sensor.yaml").write_text(CAM_YAML)
    return folder / "data.csv"


@pytest.fixture
def dataset(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    root = tmp_path / "MH_01_easy"
    ns, gyro, accel = imu_data()
    write_imu(root / "mav0" / "imu0" / "data.csv", ns, gyro, accel)
    cam_ns = T0 + np.arange(15, dtype=np.int64) * 50_000_000
    write_cam(root / "mav0" / "cam0", cam_ns)
    gt = root / "mav0" / "state_groundtruth_estimate0"
    gt.mkdir()
    (gt / "data.csv").write_text("#timestamp, p_RS_R_x [m]\n1,2\n")
    return root, ns, gyro, accel, cam_ns


def test_sniff(dataset, tmp_path: Path) -> None:
    root = dataset[0]
    assert euroc.sniff(root) and euroc.sniff(root / "mav0")
    assert euroc.sniff(root / "mav0" / "imu0" / "data.csv") and euroc.sniff(root / "mav0" / "cam0" / "data.csv")
    table = tmp_path / "plain.csv"
    table.write_text("t,ax,ay,az\n0,1,2,3\n")
    assert not euroc.sniff(table) and not euroc.sniff(tmp_path / "nothing") and not euroc.sniff(root / "mav0" / "cam0")


def test_folder_round_trip(dataset) -> None:
    root, ns, gyro, accel, cam_ns = dataset
    for path in (root, root / "mav0"):
        ds = read_input(path)
        assert [(s.sensor, s.instance) for s in ds.streams] == [("accel", 0), ("gyro", 0), ("image", 0),
                                                                ("camera_info", 0)]
        a, g = ds.get("accel"), ds.get("gyro")
        assert a.count == g.count == N
        np.testing.assert_array_equal(a.values, accel)
        np.testing.assert_array_equal(g.values, gyro)
        np.testing.assert_array_equal(a.t, seconds(ns))
        assert a.rate_hz == pytest.approx(200.0, rel=1e-4)  # UNIX seconds in float64 resolve 0.24 us
        assert (a.units, g.units) == ("m/s^2", "rad/s")
        assert a.source == "imu0/data.csv columns a_RS_S_x a_RS_S_y a_RS_S_z"
        assert a.path == root / "mav0" / "imu0" / "data.csv"
        assert {f.format for f in ds.inputs} == {"euroc"} and len(ds.inputs) == 3  # 2 csv + sensor.yaml
        assert "skipped folders without an imuN/camN data.csv: state_groundtruth_estimate0" in ds.notes[0]


def test_camera_streams(dataset) -> None:
    root, _, _, _, cam_ns = dataset
    ds = read_euroc(root)
    image = ds.get("image")
    np.testing.assert_array_equal(image.values[:, 0], np.arange(15))
    np.testing.assert_array_equal(image.t, seconds(cam_ns))
    assert image.units == "frame index" and "frames in cam0/data/" in image.source
    files = image_files(root)
    assert len(files) == 15 and files[3] == root / "mav0" / "cam0" / "data" / f"{cam_ns[3]}.png"
    info = ds.get("camera_info")
    np.testing.assert_array_equal(info.values, [[752, 480, 458.654, 457.296, 367.215, 248.375,
                                                 -0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]])
    assert info.t[0] == image.t[0] and "pinhole, radial-tangential" in info.source


def test_imu_folder_without_mav0_and_column_order(tmp_path: Path) -> None:
    ns, gyro, accel = imu_data(3)
    header = ("#timestamp [ns],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2],"
              "w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1]")
    write_imu(tmp_path / "imu1" / "data.csv", ns, accel, gyro, header)  # accel first: found by name
    write_imu(tmp_path / "imu0" / "data.csv", ns, gyro, accel)
    ds = read_input(tmp_path)
    assert [(s.sensor, s.instance) for s in ds.streams] == [("accel", 0), ("accel", 1), ("gyro", 0), ("gyro", 1)]
    for i in (0, 1):
        np.testing.assert_array_equal(ds.get("accel", i).values, accel)
        np.testing.assert_array_equal(ds.get("gyro", i).values, gyro)


def test_single_file_and_no_header(tmp_path: Path) -> None:
    ns, gyro, accel = imu_data()
    path = write_imu(tmp_path / "imu0" / "data.csv", ns, gyro, accel, header=None)
    ds = read_euroc(path)
    np.testing.assert_array_equal(ds.get("accel").values, accel)
    assert "no header; the columns are taken in EuRoC order" in ds.notes[0]


def test_non_increasing_rows_dropped(tmp_path: Path) -> None:
    ns, gyro, accel = imu_data()
    ns = ns.copy()
    ns[10] = ns[9]  # a repeated stamp
    ns[20] = ns[18]  # the clock goes back
    path = write_imu(tmp_path / "mav0" / "imu0" / "data.csv", ns, gyro, accel)
    a = read_euroc(tmp_path).get("accel")
    keep = np.ones(N, bool)
    keep[[10, 20]] = False
    np.testing.assert_array_equal(a.values, accel[keep])
    assert a.count == N - 2
    assert f"{path}: dropped 2 of {N} rows whose timestamp did not increase" in read_euroc(tmp_path).notes


@pytest.mark.parametrize(("edit", "message"), [
    (lambda lines: lines.__setitem__(5, lines[5].replace(",", ",x", 1)), r"field 'w_RS_S_x \[rad s\^-1\]': line 6 has 'x.*', not a number"),
    (lambda lines: lines.__setitem__(3, lines[3] + ",1.0"), r"line 4 has 8 columns, not 7"),
    (lambda lines: lines.__setitem__(4, "1.5e18" + lines[4][19:]), r"field 'timestamp \[ns\]': line 5 has '1.5e18', not a time in integer ns"),
    (lambda lines: lines.__setitem__(0, lines[0].replace("w_RS_S_x [rad s^-1]", "w_RS_S_x [deg s^-1]")),
     r"field 'w_RS_S_x \[deg s\^-1\]': unit \[deg s\^-1\], where EuRoC has \[rad s\^-1\]"),
    (lambda lines: lines.__setitem__(0, lines[0].replace("a_RS_S_z", "acc_z")), r"the header has no column a_RS_S_z"),
    (lambda lines: lines.__setitem__(6, lines[6].rsplit(",", 1)[0] + ",nan"), r"field 'a_RS_S_z \[m s\^-2\]': line 7 has a NaN or infinite value"),
    (lambda lines: lines.__delitem__(slice(1, None)), r"has no data rows"),
])
def test_malformed_imu_file(tmp_path: Path, edit, message: str) -> None:
    ns, gyro, accel = imu_data()
    path = write_imu(tmp_path / "mav0" / "imu0" / "data.csv", ns[:10], gyro[:10], accel[:10])
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n")
    message = message.replace("integer ns", "integer nanoseconds")
    with pytest.raises(InputError, match=message) as info:
        read_input(tmp_path)
    assert str(info.value).startswith(str(path))


def test_folder_without_sensors(tmp_path: Path) -> None:
    (tmp_path / "mav0" / "leica0").mkdir(parents=True)
    with pytest.raises(InputError, match=r"mav0: holds no imuN/data.csv or camN/data.csv"):
        read_input(tmp_path)


def test_missing_frames_and_bad_yaml(tmp_path: Path) -> None:
    ns, gyro, accel = imu_data()
    write_imu(tmp_path / "mav0" / "imu0" / "data.csv", ns, gyro, accel)
    cam = write_cam(tmp_path / "mav0" / "cam0", ns[:5], with_yaml=False, frames=False).parent
    (cam / "sensor.yaml").write_text("resolution: [752]\n")
    ds = read_euroc(tmp_path)
    notes = "\n".join(ds.notes)
    assert "5 of 5 listed frames are not in" in notes and "camera_info left out" in notes
    assert ds.get("image").count == 5 and "camera_info" not in ds.sensors()


def test_damaged_files_never_crash(tmp_path: Path) -> None:
    """Flipped, cut, deleted and inserted bytes give a Dataset or a one-line InputError, nothing else."""
    import random

    ns, gyro, accel = imu_data()
    imu = write_imu(tmp_path / "mav0" / "imu0" / "data.csv", ns[:30], gyro[:30], accel[:30])
    cam = write_cam(tmp_path / "mav0" / "cam0", ns[:5])
    seeds = {imu: imu.read_bytes(), cam: cam.read_bytes(), cam.parent / "sensor.yaml": CAM_YAML.encode()}
    rng = random.Random(2)
    for i in range(120):
        for path, data in seeds.items():
            path.write_bytes(data)
        target = list(seeds)[i % 3]
        data = damage(seeds[target], rng, i // 3 % 4)
        target.write_bytes(data)
        try:
            read_input(tmp_path)
        except InputError as exc:
            assert "\n" not in str(exc) and str(tmp_path) in str(exc)
