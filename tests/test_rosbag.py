"""ROS bags: small ROS 1, ROS 2 sqlite3 and ROS 2 MCAP bags written with rosbags, read by readers.rosbag."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from calibgraph.errors import InputError
from helpers import damage
from calibgraph.readers import read_input
from calibgraph.readers import rosbag
from calibgraph.readers.rosbag import RosbagOptions, frames, read_rosbag

T0 = 1_700_000_000_000_000_000  # ns
RECV_DELAY = 1_000_000  # ns: the receive time lags the header stamp by 1 ms
N_IMU, IMU_RATE = 400, 200.0

TS1 = get_typestore(Stores.ROS1_NOETIC)
TS2 = get_typestore(Stores.ROS2_HUMBLE)


def seconds(ns: np.ndarray) -> np.ndarray:
    ns = np.asarray(ns, dtype=np.int64)
    return (ns // 10**9).astype(float) + (ns % 10**9).astype(float) * 1e-9


@dataclass
class Topic:
    name: str
    msgtype: str
    messages: list[tuple[int, Any]]  # (receive ns, message)


class Builder:
    """Messages of one typestore (ROS 1 or ROS 2 field names)."""

    def __init__(self, ts: Any, ros1: bool) -> None:
        self.ts, self.ros1, self.T = ts, ros1, ts.types

    def header(self, ns: int, frame: str = "base") -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def v3(self, x: float, y: float, z: float) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def imu(self, ns: int, accel, gyro, accel_cov0: float = 0.0) -> Any:
        cov = np.zeros(9)
        acov = cov.copy()
        acov[0] = accel_cov0
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(ns, "imu_link"), orientation=self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=cov, angular_velocity=self.v3(*gyro), angular_velocity_covariance=cov,
            linear_acceleration=self.v3(*accel), linear_acceleration_covariance=acov)

    def mag(self, ns: int, field) -> Any:
        return self.T["sensor_msgs/msg/MagneticField"](header=self.header(ns), magnetic_field=self.v3(*field),
                                                       magnetic_field_covariance=np.zeros(9))

    def pressure(self, ns: int, pa: float) -> Any:
        return self.T["sensor_msgs/msg/FluidPressure"](header=self.header(ns), fluid_pressure=pa, variance=0.0)

    def range(self, ns: int, r: float) -> Any:
        return self.T["sensor_msgs/msg/Range"](header=self.header(ns), radiation_type=0, field_of_view=0.1,
                                               min_range=0.2, max_range=4.0, range=r)

    def scan(self, ns: int, ranges) -> Any:
        return self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(ns), angle_min=-0.5, angle_max=0.5, angle_increment=0.25, time_increment=0.0,
            scan_time=0.1, range_min=0.5, range_max=10.0, ranges=np.asarray(ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32))

    def fix(self, ns: int, lat: float, lon: float, alt: float, status: int = 0) -> Any:
        st = self.T["sensor_msgs/msg/NavSatStatus"](status=status, service=1)
        return self.T["sensor_msgs/msg/NavSatFix"](header=self.header(ns), status=st, latitude=lat, longitude=lon,
                                                   altitude=alt, position_covariance=np.zeros(9),
                                                   position_covariance_type=0)

    def image(self, ns: int, pixels: np.ndarray, encoding: str) -> Any:
        h, w = pixels.shape[:2]
        step = pixels.strides[0]
        return self.T["sensor_msgs/msg/Image"](header=self.header(ns, "cam"), height=h, width=w, encoding=encoding,
                                               is_bigendian=0, step=step, data=pixels.reshape(-1).view(np.uint8))

    def compressed(self, ns: int, png: bytes) -> Any:
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(ns, "cam"), format="png",
                                                         data=np.frombuffer(png, dtype=np.uint8))

    def camera_info(self, ns: int, d: list[float]) -> Any:
        k = np.array([400.0, 0, 320.5, 0, 401.0, 240.5, 0, 0, 1])
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, "cam"), height=480, width=640, distortion_model="plumb_bob",
            **dict(zip(names, (np.asarray(d, float), k, np.eye(3).reshape(-1), np.zeros(12)))),
            binning_x=0, binning_y=0, roi=roi)

    def string(self, text: str) -> Any:
        return self.T["std_msgs/msg/String"](data=text)


# The expected content, shared by every bag kind.
IMU_T = T0 + np.arange(N_IMU) * 5_000_000
RNG = np.random.default_rng(1)
ACCEL = np.array([0.1, -0.2, 9.81]) + RNG.normal(0, 0.05, (N_IMU, 3))
GYRO = RNG.normal(0, 0.01, (N_IMU, 3))
MAG_T = T0 + np.arange(100) * 20_000_000
MAG = np.column_stack([2e-5 + 1e-8 * np.arange(100), np.full(100, -3e-6), np.full(100, 4.1e-5)])
BARO_T = T0 + np.arange(40) * 50_000_000
BARO = 101325.0 + np.arange(40) * 0.5
RANGE_T = T0 + np.arange(10) * 100_000_000
RANGE = np.array([1.0, 1.1, np.inf, 1.3, 5.0, 1.5, 0.1, 1.7, 1.8, 1.9])  # inf, > max 4, < min 0.2 dropped
RANGE_OK = np.isfinite(RANGE) & (RANGE >= 0.2) & (RANGE <= 4.0)
SCANS = [[1.0, 2.0, np.inf, 3.0, 0.1], [np.nan, 4.0, 4.0, 12.0, 2.0], [np.inf, np.inf, 0.2, 0.3, np.nan], [2.5] * 5]
SCAN_T = T0 + np.arange(len(SCANS)) * 100_000_000
FIX_T = T0 + np.arange(6) * 200_000_000
FIX_STATUS = [0, 0, -1, 0, 2, 0]
PIXELS = [np.arange(12, dtype=np.uint8).reshape(3, 4) + i for i in range(5)]
IMAGE_T = T0 + np.arange(5) * 50_000_000


def png(i: int) -> bytes:
    import cv2

    ok, data = cv2.imencode(".png", np.full((2, 3), 10 * i, dtype=np.uint8))
    assert ok
    return data.tobytes()


def topics(b: Builder) -> list[Topic]:
    out = [
        Topic("/imu", "sensor_msgs/msg/Imu",
              [(int(ns) + RECV_DELAY, b.imu(int(ns), a, g)) for ns, a, g in zip(IMU_T, ACCEL.tolist(), GYRO.tolist())]),
        Topic("/imu_gyro_only", "sensor_msgs/msg/Imu",
              [(int(ns) + RECV_DELAY, b.imu(int(ns), (0, 0, 9.8), (0.01, 0.02, 0.03), accel_cov0=-1.0))
               for ns in IMU_T[:20]]),
        Topic("/mag", "sensor_msgs/msg/MagneticField",
              [(int(ns) + RECV_DELAY, b.mag(int(ns), m)) for ns, m in zip(MAG_T, MAG.tolist())]),
        Topic("/baro", "sensor_msgs/msg/FluidPressure",
              [(int(ns) + RECV_DELAY, b.pressure(int(ns), p)) for ns, p in zip(BARO_T, BARO.tolist())]),
        Topic("/sonar", "sensor_msgs/msg/Range",
              [(int(ns) + RECV_DELAY, b.range(int(ns), r)) for ns, r in zip(RANGE_T, RANGE.tolist())]),
        Topic("/scan", "sensor_msgs/msg/LaserScan",
              [(int(ns) + RECV_DELAY, b.scan(int(ns), r)) for ns, r in zip(SCAN_T, SCANS)]),
        Topic("/fix", "sensor_msgs/msg/NavSatFix",
              [(int(ns) + RECV_DELAY, b.fix(int(ns), 45.0 + i * 1e-6, 7.5, 300.0 + i, FIX_STATUS[i]))
               for i, ns in enumerate(FIX_T)]),
        Topic("/cam/image_raw", "sensor_msgs/msg/Image",
              [(int(ns) + RECV_DELAY, b.image(int(ns), p, "mono8")) for ns, p in zip(IMAGE_T, PIXELS)]),
        Topic("/cam/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
              [(int(ns) + RECV_DELAY, b.compressed(int(ns), png(i))) for i, ns in enumerate(IMAGE_T[:3])]),
        Topic("/cam/camera_info", "sensor_msgs/msg/CameraInfo",
              [(int(IMAGE_T[0]), b.camera_info(int(IMAGE_T[0]), [0.1, -0.2, 0.0, 0.0, 0.01])),
               (int(IMAGE_T[1]), b.camera_info(int(IMAGE_T[1]), [0.1, -0.2, 0.0]))]),
        # header stamps all zero: the reader falls back to the receive time
        Topic("/imu_unstamped", "sensor_msgs/msg/Imu",
              [(int(ns), b.imu(0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))) for ns in IMU_T[:10]]),
        Topic("/chatter", "std_msgs/msg/String", [(T0, b.string("hello"))]),
    ]
    return out


def write_ros1(path: Path, content: list[Topic] | None = None) -> Path:
    b = Builder(TS1, True)
    with Writer1(path) as writer:
        for topic in content or topics(b):
            conn = writer.add_connection(topic.name, topic.msgtype, typestore=TS1)
            for ns, msg in topic.messages:
                writer.write(conn, ns, TS1.serialize_ros1(msg, topic.msgtype))
    return path


def write_ros2(path: Path, plugin: StoragePlugin, content: list[Topic] | None = None) -> Path:
    b = Builder(TS2, False)
    with Writer2(path, version=9, storage_plugin=plugin) as writer:
        for topic in content or topics(b):
            conn = writer.add_connection(topic.name, topic.msgtype, typestore=TS2)
            for ns, msg in topic.messages:
                writer.write(conn, ns, TS2.serialize_cdr(msg, topic.msgtype))
    return path


KINDS = ("ros1", "ros2_sqlite3", "ros2_mcap")


def write_bag(kind: str, folder: Path) -> Path:
    if kind == "ros1":
        return write_ros1(folder / "flight.bag")
    plugin = StoragePlugin.SQLITE3 if kind == "ros2_sqlite3" else StoragePlugin.MCAP
    return write_ros2(folder / "flight", plugin)


@pytest.fixture(scope="module", params=KINDS)
def bag(request, tmp_path_factory) -> tuple[str, Path]:
    return request.param, write_bag(request.param, tmp_path_factory.mktemp(request.param))


def test_sniff(bag) -> None:
    kind, path = bag
    assert rosbag.sniff(path)
    if kind != "ros1":
        assert rosbag.sniff(path / "metadata.yaml")
        assert all(rosbag.sniff(p) for p in path.iterdir())


def test_streams_and_instances(bag) -> None:
    _, path = bag
    ds = read_input(path)
    got = [(s.sensor, s.instance, s.source.split(" ")[0]) for s in ds.streams]
    assert got == [
        ("baro", 0, "/baro"),
        ("camera_info", 0, "/cam/camera_info"),
        ("image", 0, "/cam/image_raw"),
        ("image", 1, "/cam/image_raw/compressed"),
        ("gps", 0, "/fix"),
        ("accel", 0, "/imu"), ("gyro", 0, "/imu"),
        ("gyro", 1, "/imu_gyro_only"),  # accel covariance[0] = -1: no accel stream
        ("accel", 2, "/imu_unstamped"), ("gyro", 2, "/imu_unstamped"),
        ("mag", 0, "/mag"),
        ("scan", 0, "/scan"),
        ("range", 0, "/sonar"),
    ]
    assert all(s.path == path for s in ds.streams)
    assert {i.format for i in ds.inputs} == {"rosbag"} and all(len(i.sha256) == 64 for i in ds.inputs)
    notes = "\n".join(ds.notes)
    assert "/chatter (std_msgs/String)" in notes
    assert "/imu_unstamped: header.stamp is zero in 10 of 10 messages" in notes
    assert "/imu_gyro_only: accel left out" in notes


def test_imu_exact(bag) -> None:
    _, path = bag
    ds = read_rosbag(path)
    a, g = ds.get("accel", 0), ds.get("gyro", 0)
    assert a.count == g.count == N_IMU
    np.testing.assert_array_equal(a.values, ACCEL)
    np.testing.assert_array_equal(g.values, GYRO)
    np.testing.assert_array_equal(a.t, seconds(IMU_T))
    # UNIX times as float64 seconds resolve 0.24 us, so one 5 ms step is known to 5e-5
    assert a.rate_hz == pytest.approx(IMU_RATE, rel=1e-4)
    assert (a.units, g.units, a.conversion) == ("m/s^2", "rad/s", "none")
    assert "header.stamp" in a.source and "frame 'imu_link'" in a.source
    unstamped = ds.get("accel", 2)
    np.testing.assert_array_equal(unstamped.t, seconds(IMU_T[:10]))  # the receive times
    assert "receive time" in unstamped.source


def test_mag_baro_range_gps(bag) -> None:
    _, path = bag
    ds = read_rosbag(path)
    mag = ds.get("mag")
    np.testing.assert_array_equal(mag.values, MAG * 1e4)
    assert mag.units == "gauss" and mag.conversion == "tesla × 1e4 -> gauss"
    assert mag.rate_hz == pytest.approx(50.0, rel=1e-4)
    baro = ds.get("baro")
    np.testing.assert_array_equal(baro.values[:, 0], BARO)
    np.testing.assert_array_equal(baro.t, seconds(BARO_T))
    assert baro.units == "Pa" and baro.rate_hz == pytest.approx(20.0, rel=1e-4)
    sonar = ds.get("range", 0)
    np.testing.assert_array_equal(sonar.values[:, 0], RANGE[RANGE_OK].astype(np.float32))  # Range.range is float32
    np.testing.assert_array_equal(sonar.t, seconds(RANGE_T[RANGE_OK]))
    assert "/sonar: dropped 3 of 10 messages" in "\n".join(ds.notes)
    assert "min_range 0.2 m, max_range 4 m" in sonar.source
    scan = ds.get("scan", 0)
    expected = []
    for r in SCANS:
        r = np.asarray(r, dtype=np.float32).astype(float)
        ok = np.isfinite(r) & (r >= 0.5) & (r <= 10.0)
        expected.append(np.where(ok, r, np.nan) if ok.any() else None)
    kept = [e for e in expected if e is not None]  # scan 2 has no valid beam: dropped
    assert scan.count == 3 and scan.values.shape == (3, 2 + 5) and scan.units == "rad, rad, m"
    np.testing.assert_array_equal(scan.values[:, :2], np.tile([-0.5, 0.25], (3, 1)))  # angle_min, angle_increment
    np.testing.assert_array_equal(scan.values[:, 2:], np.array(kept))
    np.testing.assert_array_equal(scan.t, seconds(SCAN_T[[0, 1, 3]]))
    assert "/scan: dropped 1 of 4 messages (no beam within [range_min, range_max]" in "\n".join(ds.notes)
    assert "5 beams" in scan.source and "NaN where not finite" in scan.conversion
    gps = ds.get("gps")
    ok = np.array(FIX_STATUS) >= 0
    lat = 45.0 + np.arange(6) * 1e-6
    np.testing.assert_array_equal(gps.values, np.column_stack([lat, np.full(6, 7.5), 300.0 + np.arange(6)])[ok])
    assert gps.units == "deg, deg, m"


def test_images_and_camera_info(bag) -> None:
    _, path = bag
    ds = read_rosbag(path)
    raw, comp = ds.get("image", 0), ds.get("image", 1)
    np.testing.assert_array_equal(raw.values[:, 0], np.arange(5))
    np.testing.assert_array_equal(raw.t, seconds(IMAGE_T))
    assert raw.units == "frame index" and "4x3 mono8" in raw.source
    assert comp.count == 3 and "png" in comp.source
    decoded = dict(frames(path, "/cam/image_raw", [1, 3]))
    assert sorted(decoded) == [1, 3]
    np.testing.assert_array_equal(decoded[3], PIXELS[3])
    for index, image in frames(path, "/cam/image_raw/compressed"):
        np.testing.assert_array_equal(image, np.full((2, 3), 10 * index, dtype=np.uint8))
    info = ds.get("camera_info")
    np.testing.assert_array_equal(info.values, [[640, 480, 400, 401, 320.5, 240.5, 0.1, -0.2, 0, 0, 0.01],
                                                [640, 480, 400, 401, 320.5, 240.5, 0.1, -0.2, 0, 0, 0]])


def test_topic_and_sensor_selection(bag) -> None:
    _, path = bag
    ds = read_rosbag(path, RosbagOptions(topics=("/mag",)))
    assert [(s.sensor, s.instance) for s in ds.streams] == [("mag", 0)]
    ds = read_rosbag(path, RosbagOptions(sensor="accel"))
    assert {s.sensor for s in ds.streams} <= {"accel", "gyro"}
    ds = read_rosbag(path, RosbagOptions(time="receive"))
    np.testing.assert_array_equal(ds.get("accel").t, seconds(IMU_T + RECV_DELAY))
    with pytest.raises(InputError, match=r"has no topic /nope.*its topics: /baro \(sensor_msgs/FluidPressure\)"):
        read_rosbag(path, RosbagOptions(topics=("/nope",)))
    with pytest.raises(InputError, match="/chatter is std_msgs/String, which cannot be read"):
        read_rosbag(path, RosbagOptions(topics=("/chatter",)))
    # read_input's sensor filter
    from calibgraph.readers import TableOptions

    only = read_input(path, TableOptions(sensor="baro"))
    assert [s.sensor for s in only.streams] == ["baro"]


def test_bare_storage_files(tmp_path: Path) -> None:
    for plugin, suffix in ((StoragePlugin.SQLITE3, ".db3"), (StoragePlugin.MCAP, ".mcap")):
        folder = write_ros2(tmp_path / suffix[1:], plugin)
        (storage,) = folder.glob(f"*{suffix}")
        ds = read_input(storage)
        np.testing.assert_array_equal(ds.get("accel").values, ACCEL)
        assert [i.path for i in ds.inputs] == [storage]


def test_out_of_order_and_repeated_stamps(tmp_path: Path) -> None:
    b = Builder(TS1, True)
    stamps = [T0, T0 + 20_000_000, T0 + 10_000_000, T0 + 30_000_000, T0 + 30_000_000, T0 + 40_000_000]
    content = [Topic("/baro", "sensor_msgs/msg/FluidPressure",
                     [(T0 + i, b.pressure(ns, 1000.0 + i)) for i, ns in enumerate(stamps)])]
    ds = read_rosbag(write_ros1(tmp_path / "b.bag", content))
    baro = ds.get("baro")
    np.testing.assert_array_equal(baro.values[:, 0], [1000, 1002, 1001, 1003, 1005])
    np.testing.assert_array_equal(baro.t, seconds([T0, T0 + 10**7, T0 + 2 * 10**7, T0 + 3 * 10**7, T0 + 4 * 10**7]))
    notes = "\n".join(ds.notes)
    assert "out of order by header.stamp; sorted" in notes and "dropped 1 messages repeating" in notes


def test_log_date_from_unix_header_stamps(bag) -> None:
    """The earliest header.stamp that looks like UNIX time dates the bag: T0, 2023-11-14 UTC."""
    import datetime as dt

    _, path = bag
    ds = read_rosbag(path)
    assert ds.metadata["utc_start_unix"] == T0 * 1e-9
    assert ds.metadata["utc_start_source"] == "/baro header.stamp"  # of the topics stamped T0, the first by name
    assert dt.datetime.fromtimestamp(ds.metadata["utc_start_unix"], tz=dt.timezone.utc).date() == dt.date(2023, 11, 14)


def test_simulated_time_gives_no_date(tmp_path: Path) -> None:
    """Gazebo's clock starts at 0: stamps of seconds are not a date (nor are receive times)."""
    b = Builder(TS1, True)
    sim = [5_000_000_000 + i * 100_000_000 for i in range(5)]
    content = [Topic("/baro", "sensor_msgs/msg/FluidPressure", [(T0 + i, b.pressure(ns, 1000.0)) for i, ns in
                                                                enumerate(sim)]),
               Topic("/imu_unstamped", "sensor_msgs/msg/Imu", [(T0 + i, b.imu(0, (0, 0, 9.8), (0, 0, 0)))
                                                               for i in range(5)])]
    ds = read_rosbag(write_ros1(tmp_path / "sim.bag", content))
    assert ds.get("baro").t[0] == 5.0 and "receive time" in ds.get("accel").source
    assert "utc_start_unix" not in ds.metadata


def test_real_husky_bag_date() -> None:
    import datetime as dt

    ds = read_rosbag(Path(__file__).resolve().parent / "data" / "ros_husky_navsat" / "test1.bag")
    start = dt.datetime.fromtimestamp(ds.metadata["utc_start_unix"], tz=dt.timezone.utc)
    assert start.date() == dt.date(2015, 5, 21) and ds.metadata["utc_start_source"] == "/imu/data header.stamp"


def test_no_readable_topic(tmp_path: Path) -> None:
    b = Builder(TS1, True)
    path = write_ros1(tmp_path / "chat.bag", [Topic("/chatter", "std_msgs/msg/String", [(T0, b.string("x"))])])
    with pytest.raises(InputError, match=r"chat\.bag: holds no topic of a readable type \(found: /chatter "):
        read_input(path)


@pytest.fixture(scope="module")
def small_bags(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("small")
    out = {}
    for kind in KINDS:
        b = Builder(TS1 if kind == "ros1" else TS2, kind == "ros1")
        content = [Topic("/imu", "sensor_msgs/msg/Imu",
                         [(int(ns), b.imu(int(ns), a, g)) for ns, a, g in zip(IMU_T, ACCEL.tolist(), GYRO.tolist())])]
        if kind == "ros1":
            out[kind] = write_ros1(folder / "s.bag", content)
        else:
            out[kind] = write_ros2(folder / kind, StoragePlugin.SQLITE3 if kind == "ros2_sqlite3" else StoragePlugin.MCAP,
                                   content)
    return out


def _storage(path: Path) -> Path:
    return path if path.is_file() else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("cut", [0.5, 0.95])
def test_truncated_bag_is_an_input_error(small_bags, tmp_path: Path, kind: str, cut: float) -> None:
    src = small_bags[kind]
    if src.is_dir():
        import shutil

        path = tmp_path / src.name
        shutil.copytree(src, path)
    else:
        path = tmp_path / src.name
        path.write_bytes(src.read_bytes())
    storage = _storage(path)
    data = storage.read_bytes()
    storage.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(InputError) as info:
        read_input(path)
    text = str(info.value)
    assert text.startswith(f"{path}: cannot be read as a ROS bag (") and "\n" not in text
    assert {"ros1": "rosbag reindex", "ros2_sqlite3": ".recover", "ros2_mcap": "mcap recover"}[kind] in text


@pytest.mark.parametrize(("name", "content", "message"), [
    ("junk.bag", b"hello world, not a bag\n" * 10, "not a ROS 1 bag: it starts with b'hello world, '"),
    ("old.bag", b"#ROSBAG V1.2\n" + b"\0" * 100, "is a ROS 1 bag of format '#ROSBAG V1.2'"),
    ("header.bag", b"#ROSBAG V2.0\n" + b"\x07" * 200, "cannot be read as a ROS bag"),
    ("junk.mcap", b"\x00" * 64, "not an MCAP file"),
    ("junk.db3", b"SQLite format 3\x00" + b"\x01" * 200, "cannot be read as a ROS bag"),
])
def test_corrupt_files(tmp_path: Path, name: str, content: bytes, message: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        read_input(path)
    assert str(info.value).startswith(str(path)) and message in str(info.value)


def test_bad_metadata_folder(tmp_path: Path) -> None:
    folder = tmp_path / "bag2"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(InputError, match=r"bag2: cannot be read as a ROS bag .*metadata\.yaml and every storage file") as info:
        read_input(folder)
    assert "\n" not in str(info.value)  # one line, as the CLI prints it


def test_cli_error_line(tmp_path: Path, run_calibgraph) -> None:
    (tmp_path / "bad.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x01" * 64)
    result = run_calibgraph(["run", "imu_intrinsics", "--input", "bad.bag", "--out", "out", "-q"], cwd=tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("calibgraph: error: bad.bag: cannot be read as a ROS bag")
    assert not (tmp_path / "out").exists()


def test_damaged_bags_never_crash(small_bags, tmp_path: Path) -> None:
    """Flipped, cut, deleted and inserted bytes give a Dataset or a one-line InputError, nothing else."""
    import random

    rng = random.Random(5)
    seeds = {kind: _storage(path).read_bytes() for kind, path in small_bags.items()}
    suffix = {"ros1": ".bag", "ros2_sqlite3": ".db3", "ros2_mcap": ".mcap"}
    for i in range(90):
        kind = KINDS[i % 3]
        data = damage(seeds[kind], rng, i // 3 % 4)
        path = tmp_path / f"damaged{i}{suffix[kind]}"
        path.write_bytes(data)
        try:
            read_input(path)
        except InputError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc)


def test_config_names_the_topics_to_read(tmp_path):
    """input.topics in the config reaches the reader: only the named topics become streams."""
    from calibgraph.runner import load_config, read_inputs, InputSpec

    path = write_bag("ros2_sqlite3", tmp_path)
    pipeline, cfg, _ = load_config("imu_intrinsics", ["input.topics=[/imu, /mag]"])
    dataset = read_inputs([InputSpec.parse(str(path))], cfg, pipeline.sensors)
    sources = {s.source for s in dataset.streams}
    assert {s.sensor for s in dataset.streams} == {"accel", "gyro", "mag"}
    assert all("/imu" in src or "/mag" in src for src in sources) and not any("unstamped" in x for x in sources)
    _, cfg, _ = load_config("imu_intrinsics", ["input.topics=[/nope]"])
    with pytest.raises(InputError, match="has no topic /nope"):
        read_inputs([InputSpec.parse(str(path))], cfg, pipeline.sensors)
