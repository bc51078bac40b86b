"""ROS bags: ROS 1 (``.bag``) and ROS 2 (a folder with ``metadata.yaml`` and ``.db3``/``.mcap`` storage,
or a bare ``.db3``/``.mcap`` file), read with ``rosbags`` (no ROS installation needed).

Topics are chosen by message type (all supported topics unless ``topics`` names some):

========================  ===============  ===========  ==============================================
message                   sensor           units        values
========================  ===============  ===========  ==============================================
sensor_msgs/Imu           accel, gyro      m/s^2, rad/s linear_acceleration, angular_velocity, in the
                                                        message's frame, not converted (a stream is
                                                        left out when every covariance[0] is -1, the
                                                        ROS mark for "not provided")
                          attitude         rad          roll, pitch, yaw (ZYX Euler) of orientation:
                                                        the message frame (FLU) in the world (ENU),
                                                        not PX4's FRD-in-NED angles; messages whose
                                                        orientation_covariance[0] is -1 dropped; left
                                                        out when every orientation is the message
                                                        default (0, 0, 0, 1 or all zero: not filled in)
sensor_msgs/MagneticField mag              gauss        magnetic_field, tesla × 1e4; NaN samples (drivers
                                                        publishing NaN between updates) are kept as NaN
sensor_msgs/FluidPressure baro             Pa           fluid_pressure
sensor_msgs/Range         range            m            range; samples outside [min_range, max_range]
                                                        or not finite (REP 117: ±inf) are dropped, with
                                                        a count; min_range, max_range in ``source``
sensor_msgs/LaserScan     scan             rad, rad, m  (N, 2 + M): angle_min, angle_increment, then
                                                        the M ranges (beam j at angle_min + j
                                                        angle_increment), NaN where not finite (REP
                                                        117: +inf no return, -inf too close) or
                                                        outside [range_min, range_max]; a scan with no
                                                        valid beam is dropped, with a count; scans of
                                                        fewer beams are padded with NaN
sensor_msgs/NavSatFix     gps              deg, deg, m  latitude, longitude, altitude (above the WGS 84
                          (+ m, m)                      ellipsoid, not MSL), then horizontal and
                                                        vertical accuracy (m, 1-sigma) from the
                                                        position_covariance diagonal (ENU):
                                                        sqrt((E + N) / 2), sqrt(U); NaN where its type
                                                        is unknown (0); the two columns are left out
                                                        when no message has one; samples without a
                                                        fix dropped
geometry_msgs/            gps_vel          m/s          twist.linear (ENU, as GPS drivers publish
TwistStamped,                                           /fix_velocity, /vel) -> NED: vn = y, ve = x,
TwistWithCovariance-                                    vd = -z
Stamped
nav_msgs/Odometry         odometry         m/s          twist.twist.linear, in child_frame_id (REP 103:
                                                        FLU body) -> FRD: x, -y, -z
sensor_msgs/Image,        image            frame index  (N, 1): each frame's position in its topic
CompressedImage                                         (0-based, bag order); :func:`frames` decodes
sensor_msgs/CameraInfo    camera_info      px           width, height, fx, fy, cx, cy, then the
                                                        distortion coefficients (zero-padded)
sensor_msgs/BatteryState  current          A            -current: the message defines the current as
                                                        negative while discharging; the stream is the
                                                        draw, positive while discharging (as MAVLink's
                                                        and ArduPilot's); NaN (not measured) dropped,
                                                        with a count; a note when most samples come
                                                        out negative (a driver publishing discharge as
                                                        positive, against the definition)
========================  ===============  ===========  ==============================================

One stream per topic and sensor; ``instance`` is the topic's position among the topics giving that
sensor, sorted by name (an Imu topic's accel, gyro and attitude share it). The body frame is the
message's own, REP 103's FLU for ROS (``dataset.metadata["body_frame"]`` = "FLU"): the IMU values are
not converted; the wheel odometry and GPS velocity are (to FRD and NED). Time is ``header.stamp`` (seconds,
float64); a topic whose stamps are zero uses the bag's receive time instead, and ``source`` says
which. Samples are sorted by time and repeated stamps dropped, with a note.

The log's date: ``dataset.metadata["utc_start_unix"]`` is the earliest ``header.stamp`` (s) of the
streams timed by it, where it looks like UNIX time (after 2001-09-09, 1e9 s, and before 2100): a
driver stamping with the wall clock. Simulated time (Gazebo's, from 0) or receive times give none.
``metadata["utc_start_source"]`` names the topic.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calibgraph.dataset import Dataset, InputFile, Stream
from calibgraph.errors import InputError

FORMAT = "rosbag"

_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_HINTS = {  # what to do about a storage file that cannot be read, by its suffix
    ".bag": "if the recording was cut off, rebuild its index with `rosbag reindex FILE` (ROS 1)",
    ".mcap": "if the recording was cut off, repair it with `mcap recover FILE -o FIXED.mcap` (the mcap CLI)",
    ".db3": "if the recording was cut off, repair it with `sqlite3 FILE .recover | sqlite3 FIXED.db3`",
}
_HINT_FOLDER = "check that the bag folder is complete (metadata.yaml and every storage file it lists)"
_TIME_SOURCES = ("auto", "header", "receive")
_UNIX_MIN_S, _UNIX_MAX_S = 1e9, 4_102_444_800.0  # header stamps between these are UNIX time (2001 .. 2100)


@dataclass(frozen=True)
class RosbagOptions:
    """What to read: ``topics`` (None: every supported topic), ``time`` auto | header | receive."""

    topics: tuple[str, ...] | None = None
    time: str = "auto"
    sensor: str | None = None  # read only the topics giving this sensor (as read_input's options)


# -- message types ------------------------------------------------------------------------------


def _v3(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _imu(msg: Any) -> tuple[float, ...]:
    q = msg.orientation
    return (*_v3(msg.linear_acceleration), *_v3(msg.angular_velocity),
            float(msg.linear_acceleration_covariance[0]), float(msg.angular_velocity_covariance[0]),
            float(q.x), float(q.y), float(q.z), float(q.w), float(msg.orientation_covariance[0]))


def _euler(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions x, y, z, w (ROS order) -> (N, 3) roll, pitch, yaw (ZYX Euler angles)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def _range(msg: Any) -> tuple[float, ...] | str:
    r = float(msg.range)
    if not np.isfinite(r) or r < msg.min_range or r > msg.max_range:
        return "range outside [min_range, max_range] or not finite"
    return (r,)


def _scan(msg: Any) -> tuple[float, ...] | str:
    r = np.asarray(msg.ranges, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= msg.range_min) & (r <= msg.range_max)
    if not valid.any():
        return "no beam within [range_min, range_max]: no return, or every beam out of range"
    r[~valid] = np.nan
    return (float(msg.angle_min), float(msg.angle_increment), *r.tolist())


def _battery(msg: Any) -> tuple[float, ...] | str:
    current = float(msg.current)
    if not np.isfinite(current):
        return "current not finite (NaN: not measured)"
    return (0.0 - current,)  # negative while discharging (BatteryState) -> the draw, positive; 0.0 - x: no -0.0


def _range_meta(msg: Any) -> str:
    return f"min_range {float(msg.min_range):.6g} m, max_range {float(msg.max_range):.6g} m"


def _scan_meta(msg: Any) -> str:
    return (f"{len(msg.ranges)} beams, angle_min {float(msg.angle_min):.6g} rad, angle_increment "
            f"{float(msg.angle_increment):.6g} rad, range_min {float(msg.range_min):.6g} m, range_max "
            f"{float(msg.range_max):.6g} m")


def _gps(msg: Any) -> tuple[float, ...] | str:
    row = (float(msg.latitude), float(msg.longitude), float(msg.altitude))
    if int(msg.status.status) < 0:
        return "no fix (status -1)"
    if not all(np.isfinite(row)):
        return "latitude, longitude or altitude not finite"
    cov = np.asarray(msg.position_covariance, dtype=np.float64)
    if int(msg.position_covariance_type) == 0 or len(cov) != 9:  # COVARIANCE_TYPE_UNKNOWN
        return (*row, np.nan, np.nan)
    with np.errstate(invalid="ignore"):
        horizontal, vertical = np.sqrt(0.5 * (cov[0] + cov[4])), np.sqrt(cov[8])
    return (*row, float(horizontal) if horizontal > 0 else np.nan, float(vertical) if vertical > 0 else np.nan)


def _enu_to_ned(v: Any) -> tuple[float, float, float]:
    return (float(v.y), float(v.x), 0.0 - float(v.z))  # 0.0 - x: no -0.0


def _flu_to_frd(v: Any) -> tuple[float, float, float]:
    return (float(v.x), 0.0 - float(v.y), 0.0 - float(v.z))


def _camera_info(msg: Any) -> tuple[float, ...]:
    k = np.asarray(msg.K if hasattr(msg, "K") else msg.k, dtype=np.float64)  # ROS 1: K, D; ROS 2: k, d
    d = np.asarray(msg.D if hasattr(msg, "D") else msg.d, dtype=np.float64)
    return (float(msg.width), float(msg.height), k[0], k[4], k[2], k[5], *d.tolist())


def _image_meta(msg: Any) -> str:
    if hasattr(msg, "encoding"):
        return f"{msg.width}x{msg.height} {msg.encoding}"
    return f"{msg.format}"


@dataclass(frozen=True)
class _Kind:
    """How one message type becomes streams."""

    group: str  # topics of one group share the instance numbering
    sensors: tuple[str, ...]
    units: tuple[str, ...]
    conversions: tuple[str, ...]
    field: str
    extract: Callable[[Any], tuple[float, ...] | str] | None  # None: the frame index
    scale: float = 1.0


_KINDS: dict[str, _Kind] = {
    "sensor_msgs/Imu": _Kind("imu", ("accel", "gyro", "attitude"), ("m/s^2", "rad/s", "rad"),
                             ("none", "none", "orientation quaternion (x, y, z, w) -> roll, pitch, yaw (ZYX Euler) of "
                              "the message frame (FLU) in the world frame (ENU), as REP 103 has them"),
                             "linear_acceleration, angular_velocity", _imu),
    "sensor_msgs/MagneticField": _Kind("mag", ("mag",), ("gauss",), ("tesla × 1e4 -> gauss",), "magnetic_field",
                                       lambda m: _v3(m.magnetic_field), 1e4),
    "sensor_msgs/FluidPressure": _Kind("baro", ("baro",), ("Pa",), ("none",), "fluid_pressure",
                                       lambda m: (float(m.fluid_pressure),)),
    "sensor_msgs/Range": _Kind("range", ("range",), ("m",), ("none",), "range", _range),
    "sensor_msgs/LaserScan": _Kind(
        "scan", ("scan",), ("rad, rad, m",), ("angle_min, angle_increment (rad), then the ranges (m); NaN where not "
                                             "finite or outside [range_min, range_max]",),
        "angle_min, angle_increment, ranges", _scan),
    "sensor_msgs/NavSatFix": _Kind("gps", ("gps",), ("deg, deg, m",), ("altitude above the WGS 84 ellipsoid, not MSL",),
                                   "latitude, longitude, altitude (WGS 84 ellipsoid)", _gps),
    "geometry_msgs/TwistStamped": _Kind(
        "gps_vel", ("gps_vel",), ("m/s",), ("twist.linear ENU -> NED: vn = y, ve = x, vd = -z (assumed ENU, as GPS "
                                            "drivers publish it)",),
        "twist.linear", lambda m: _enu_to_ned(m.twist.linear)),
    "geometry_msgs/TwistWithCovarianceStamped": _Kind(
        "gps_vel", ("gps_vel",), ("m/s",), ("twist.twist.linear ENU -> NED: vn = y, ve = x, vd = -z (assumed ENU, as "
                                            "GPS drivers publish it)",),
        "twist.twist.linear", lambda m: _enu_to_ned(m.twist.twist.linear)),
    "nav_msgs/Odometry": _Kind(
        "odometry", ("odometry",), ("m/s",), ("twist.twist.linear FLU (REP 103) -> FRD: x, -y, -z",),
        "twist.twist.linear", lambda m: _flu_to_frd(m.twist.twist.linear)),
    "sensor_msgs/Image": _Kind("image", ("image",), ("frame index",), ("none",), "frame index in the topic", None),
    "sensor_msgs/CompressedImage": _Kind("image", ("image",), ("frame index",), ("none",),
                                         "frame index in the topic", None),
    "sensor_msgs/CameraInfo": _Kind("camera_info", ("camera_info",), ("px",), ("none",),
                                    "width, height, fx, fy, cx, cy, distortion coefficients", _camera_info),
    "sensor_msgs/BatteryState": _Kind(
        "current", ("current",), ("A",), ("-current -> A, positive while discharging (BatteryState defines the "
                                          "current as negative while discharging)",), "current", _battery),
}


def _short_type(msgtype: str) -> str:
    """``sensor_msgs/msg/Imu`` (rosbags' name for ROS 1 and ROS 2 types) -> ``sensor_msgs/Imu``."""
    return msgtype.replace("/msg/", "/")


# -- finding and opening the bag ----------------------------------------------------------------


def _head(path: Path, n: int = 16) -> bytes:
    try:
        with open(path, "rb") as handle:
            return handle.read(n)
    except OSError:
        return b""


def sniff(path: Path) -> bool:
    """A ``.bag``/``.db3``/``.mcap`` file, a ROS 2 bag folder (``metadata.yaml``), its metadata.yaml,
    or a file starting with the ROS 1 or MCAP magic."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    if not path.is_file():
        return False
    if path.suffix.lower() in (".bag", ".db3", ".mcap"):
        return True
    if path.name == "metadata.yaml":
        return b"rosbag2_bagfile_information" in _head(path, 4096)
    head = _head(path)
    return head.startswith(b"#ROSBAG V") or head.startswith(_MCAP_MAGIC)


def _bag_root(path: Path) -> Path:
    """The path rosbags opens: a ROS 2 folder, or a ``.bag``/``.db3``/``.mcap`` file; checks the ROS 1 magic."""
    if path.is_file() and path.name == "metadata.yaml":
        return path.parent
    if path.is_dir():
        return path
    head = _head(path)
    suffix = path.suffix.lower()
    if head.startswith(b"#ROSBAG V") and head[: len(_ROS1_MAGIC)] != _ROS1_MAGIC:
        version = head.split(b"\n", 1)[0].decode("ascii", "replace")
        raise InputError(path, f"is a ROS 1 bag of format '{version}'; only '#ROSBAG V2.0' can be read",
                         hint="rewrite it with ROS 1 (`rosbag filter IN OUT True`)")
    if suffix == ".bag" and not head.startswith(_ROS1_MAGIC):
        raise InputError(path, f"not a ROS 1 bag: it starts with {head[:13]!r}, not '#ROSBAG V2.0'",
                         hint="pass the .bag as recorded by `rosbag record`")
    if suffix not in (".bag", ".db3", ".mcap"):
        wanted = ".bag" if head.startswith(b"#ROSBAG") else ".mcap"
        raise InputError(path, f"looks like a ROS bag but is not named *{wanted}", hint=f"rename it to end in {wanted}")
    if suffix == ".mcap" and not head.startswith(_MCAP_MAGIC):
        raise InputError(path, f"not an MCAP file: it starts with {head[:8]!r}", hint=_HINTS[".mcap"])
    return path


def _bag_files(root: Path) -> list[Path]:
    if root.is_dir():
        return sorted(p for p in root.iterdir() if p.is_file() and (p.suffix in (".db3", ".mcap", ".zstd")
                                                                  or p.name == "metadata.yaml"))
    return [root]


def _open(root: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    # ROS 1 bags carry their message definitions; older ROS 2 bags may not: use Humble's.
    return AnyReader([root], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


# -- reading ------------------------------------------------------------------------------------


@dataclass
class _Topic:
    """The messages of one supported topic, as read."""

    name: str
    msgtype: str
    kind: _Kind
    stamp_ns: list[int] = field(default_factory=list)
    recv_ns: list[int] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)
    frame_id: str = ""
    meta: str = ""
    seen: int = 0  # messages of the topic (the next frame index)
    dropped: Counter[str] = field(default_factory=Counter)

    def add(self, msg: Any, recv_ns: int) -> None:
        index, self.seen = self.seen, self.seen + 1
        if index == 0:
            self.frame_id = str(getattr(msg.header, "frame_id", ""))
            self.meta = _image_meta(msg) if self.kind.group == "image" else ""
            if self.kind.group == "odometry":
                self.meta = f"child frame '{msg.child_frame_id}'"
            elif self.kind.group == "range":
                self.meta = _range_meta(msg)
            elif self.kind.group == "scan":
                self.meta = _scan_meta(msg)
        row = (float(index),) if self.kind.extract is None else self.kind.extract(msg)
        if isinstance(row, str):
            self.dropped[row] += 1
            return
        stamp = msg.header.stamp
        self.stamp_ns.append(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec))
        self.recv_ns.append(int(recv_ns))
        self.rows.append(row)


def _seconds(ns: np.ndarray) -> np.ndarray:
    """Integer nanoseconds -> float64 seconds, without going through a float of 1e18."""
    return (ns // 1_000_000_000).astype(np.float64) + (ns % 1_000_000_000).astype(np.float64) * 1e-9


def _rows_array(rows: list[tuple[float, ...]], fill: float = 0.0) -> np.ndarray:
    width = max(len(r) for r in rows)
    if all(len(r) == width for r in rows):
        return np.array(rows, dtype=np.float64)
    out = np.full((len(rows), width), fill, dtype=np.float64)  # CameraInfo: distortion zero-padded
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


def _topic_streams(path: Path, topic: _Topic, instance: int, time: str, notes: list[str]) -> list[Stream]:
    where = f"{path}: {topic.name}"
    for reason, count in topic.dropped.items():
        notes.append(f"{where}: dropped {count} of {topic.seen} messages ({reason})")
    if not topic.rows:
        return []
    stamps = np.asarray(topic.stamp_ns, dtype=np.int64)
    zero = int((stamps <= 0).sum())
    use_header = time == "header" or (time == "auto" and zero == 0)
    if time == "auto" and zero:
        notes.append(f"{where}: header.stamp is zero in {zero} of {len(stamps)} messages; "
                     "its times are the bag's receive times")
    ns = stamps if use_header else np.asarray(topic.recv_ns, dtype=np.int64)
    clock = "header.stamp" if use_header else "receive time"
    values = _rows_array(topic.rows, np.nan if topic.kind.group == "scan" else 0.0)  # scans: NaN, no beam
    order = np.argsort(ns, kind="stable")
    if np.any(np.diff(order) != 1):
        notes.append(f"{where}: {int(np.sum(order != np.arange(len(order))))} messages out of order by {clock}; sorted")
    ns, values = ns[order], values[order]
    keep = np.ones(len(ns), dtype=bool)
    keep[1:] = ns[1:] != ns[:-1]
    if not keep.all():
        notes.append(f"{where}: dropped {int((~keep).sum())} messages repeating the {clock} before them")
    ns, values = ns[keep], values[keep]
    t = _seconds(ns)
    kind = topic.kind
    short = _short_type(topic.msgtype)
    detail = f", {topic.meta}" if topic.meta else ""
    frame = f", frame '{topic.frame_id}'" if topic.frame_id else ""
    streams: list[Stream] = []
    if kind.group == "imu":
        parts = [(0, slice(0, 3), 6), (1, slice(3, 6), 7)]
        for i, cols, cov in parts:
            if np.all(values[:, cov] == -1.0):
                notes.append(f"{where}: {kind.sensors[i]} left out: covariance[0] is -1 (not provided) in every message")
                continue
            fieldname = ("linear_acceleration", "angular_velocity")[i]
            source = f"{topic.name} ({short} {fieldname}{frame}; time: {clock})"
            streams.append(Stream(kind.sensors[i], instance, t, np.ascontiguousarray(values[:, cols]),
                                  kind.units[i], source, path, kind.conversions[i]))
        streams.extend(_attitude(path, topic, instance, t, values, f"{short} orientation{frame}; time: {clock}", notes))
        return streams
    if kind.group == "gps" and np.isnan(values[:, 3:]).all():
        values = values[:, :3]  # no message gives an accuracy
    elif kind.group == "gps":
        units = "deg, deg, m, m, m"
        conversion = (kind.conversions[0] + "; accuracy from position_covariance (ENU): sqrt((E + N) / 2), sqrt(U), "
                      "1-sigma m, NaN where its type is unknown")
        source = f"{topic.name} ({short} {kind.field}, position_covariance{frame}; time: {clock})"
        return [Stream("gps", instance, t, np.ascontiguousarray(values), units, source, path, conversion)]
    if kind.group == "current":
        negative = int((values[:, 0] < 0).sum())
        if 2 * negative > len(values):
            notes.append(f"{where}: current: {negative} of {len(values)} samples negative (charging) after the sign "
                         "change: BatteryState defines the current as negative while discharging, but some drivers "
                         "(Gazebo's linear battery plugin through ros_gz, for one) publish the discharge as positive; "
                         "check the sign")
    if kind.scale != 1.0:
        values = values * kind.scale
    source = f"{topic.name} ({short} {kind.field}{detail}{frame}; time: {clock})"
    return [Stream(kind.sensors[0], instance, t, np.ascontiguousarray(values), kind.units[0], source, path,
                   kind.conversions[0])]


def _attitude(path: Path, topic: _Topic, instance: int, t: np.ndarray, values: np.ndarray, what: str,
              notes: list[str]) -> list[Stream]:
    """The attitude stream of an Imu topic (values: the rows of :func:`_imu`), or none, with a note."""
    where = f"{path}: {topic.name}"
    q, cov = values[:, 8:12], values[:, 12]
    default = np.all(q == 0.0, axis=1) | np.all(q == (0.0, 0.0, 0.0, 1.0), axis=1)
    if np.all(cov == -1.0):
        notes.append(f"{where}: attitude left out: orientation_covariance[0] is -1 (not provided) in every message")
        return []
    if default.all():
        notes.append(f"{where}: attitude left out: the orientation is the message default (0, 0, 0, 1 or all zero) in "
                     "every message: not filled in")
        return []
    ok = (cov != -1.0) & np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.0)
    if not ok.all():
        notes.append(f"{where}: attitude: dropped {int((~ok).sum())} of {len(ok)} messages without an orientation "
                     "(orientation_covariance[0] -1, or not a quaternion)")
    if not ok.any():
        return []
    kind = topic.kind
    return [Stream("attitude", instance, t[ok], _euler(q[ok]), kind.units[2], f"{topic.name} ({what})", path,
                   kind.conversions[2])]


def _select(path: Path, topics: dict[str, Any], wanted: tuple[str, ...] | None, sensor: str | None,
            notes: list[str]) -> dict[str, str]:
    """Topic name -> message type (short) of the topics to read."""
    types = {name: (_short_type(info.msgtype) if info.msgtype else "mixed types") for name, info in topics.items()}
    if wanted is not None:
        missing = [name for name in wanted if name not in types]
        if missing:
            have = ", ".join(f"{n} ({t})" for n, t in sorted(types.items())) or "none"
            raise InputError(path, f"has no topic {', '.join(missing)}", field="topics", hint=f"its topics: {have}")
        unsupported = [n for n in wanted if types[n] not in _KINDS]
        if unsupported:
            raise InputError(path, f"topic {unsupported[0]} is {types[unsupported[0]]}, which cannot be read",
                             field="topics", hint=f"readable types: {', '.join(_KINDS)}")
        chosen = {n: types[n] for n in wanted}
    else:
        chosen = {n: t for n, t in types.items() if t in _KINDS}
        ignored = sorted(f"{n} ({t})" for n, t in types.items() if t not in _KINDS)
        if ignored:
            notes.append(f"{path}: ignored topics of other types: {', '.join(ignored)}")
        if not chosen:
            have = ", ".join(f"{n} ({t})" for n, t in sorted(types.items())) or "no topic at all"
            raise InputError(path, f"holds no topic of a readable type (found: {have})",
                             hint=f"readable types: {', '.join(_KINDS)}")
    if sensor is not None:
        chosen = {n: t for n, t in chosen.items() if sensor in _KINDS[t].sensors}
    return chosen


def _failure(path: Path, exc: Exception) -> InputError:
    text = " ".join(str(exc).split()) or type(exc).__name__  # one line, as the CLI prints it
    if len(text) > 300:
        text = text[:297] + "..."
    if path.is_dir():
        kinds = {p.suffix.lower() for p in path.iterdir() if p.is_file()}
        storage = next((x for x in (".mcap", ".db3") if x in kinds), None)
        hint = _HINT_FOLDER + (f"; {_HINTS[storage]}" if storage else "")
    else:
        hint = _HINTS.get(path.suffix.lower(), _HINT_FOLDER)
    return InputError(path, f"cannot be read as a ROS bag ({text})", hint=hint)


def read_rosbag(path: Path, options: RosbagOptions = RosbagOptions()) -> Dataset:
    """Read the sensor streams of a ROS 1 or ROS 2 bag (see the module docstring for the mapping).

    Raises InputError naming the bag when it is missing, corrupt or truncated, holds no readable
    topic, or when a topic named in ``options.topics`` is absent or of another type.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file or folder", hint="check the path of the bag")
    if options.time not in _TIME_SOURCES:
        raise InputError(path, f"time source '{options.time}' is not one of {', '.join(_TIME_SOURCES)}", field="time")
    root = _bag_root(path)
    notes: list[str] = []
    read: dict[str, _Topic] = {}
    bad = 0
    try:
        with _open(root) as reader:
            chosen = _select(path, reader.topics, options.topics, options.sensor, notes)
            connections = [c for c in reader.connections if c.topic in chosen]
            for name in chosen:
                msgtype = next(c.msgtype for c in connections if c.topic == name)
                read[name] = _Topic(name, msgtype, _KINDS[chosen[name]])
            for connection, recv_ns, raw in reader.messages(connections=connections):
                try:
                    msg = reader.deserialize(raw, connection.msgtype)
                except Exception:  # a corrupt message: skip it, count it
                    bad += 1
                    continue
                read[connection.topic].add(msg, recv_ns)
    except InputError:
        raise
    except Exception as exc:  # rosbags, sqlite, zstd, struct ... : a bag that cannot be read
        raise _failure(path, exc) from exc
    if bad:
        notes.append(f"{path}: skipped {bad} messages that did not deserialise (corrupt data)")
    streams: list[Stream] = []
    counters: Counter[str] = Counter()
    for name in sorted(read):
        topic = read[name]
        instance = counters[topic.kind.group]
        counters[topic.kind.group] += 1
        streams.extend(_topic_streams(path, topic, instance, options.time, notes))
    if not streams and options.sensor is None:
        why = "; ".join(n.removeprefix(f"{path}: ") for n in notes) or "the topics are empty"
        raise InputError(path, f"its readable topics hold no usable message ({why})",
                         hint="record the sensor topics again")
    metadata: dict[str, Any] = {"format": FORMAT, "body_frame": "FLU"}
    dated = [(float(s.t[0]), s.source.split(" (")[0]) for s in streams
             if s.count and s.source.endswith("time: header.stamp)") and _UNIX_MIN_S < s.t[0] < _UNIX_MAX_S]
    if dated:
        first, topic = min(dated)
        metadata.update(utc_start_unix=first, utc_start_source=f"{topic} header.stamp")
    if options.sensor is not None:
        streams = [s for s in streams if s.sensor == options.sensor]
    inputs = [InputFile.of(f, "rosbag") for f in _bag_files(root)]
    return Dataset(streams=streams, inputs=inputs, notes=notes, metadata=metadata)


# -- images -------------------------------------------------------------------------------------

_ENCODINGS: dict[str, tuple[str, int]] = {
    "mono8": ("u1", 1), "mono16": ("u2", 1), "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4),
    "bgra8": ("u1", 4), "rgb16": ("u2", 3), "bgr16": ("u2", 3), "rgba16": ("u2", 4), "bgra16": ("u2", 4),
    "8UC1": ("u1", 1), "8UC3": ("u1", 3), "8UC4": ("u1", 4), "16UC1": ("u2", 1), "16SC1": ("i2", 1),
    "32FC1": ("f4", 1), "64FC1": ("f8", 1),
}


def _decode_image(msg: Any) -> np.ndarray:
    """An Image or CompressedImage message as an (H, W) or (H, W, C) array (colour order as encoded)."""
    data = np.asarray(msg.data, dtype=np.uint8)
    if not hasattr(msg, "encoding"):
        import cv2

        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"the {msg.format} frame does not decode")
        return image
    encoding = str(msg.encoding)
    if encoding.startswith("bayer_"):
        encoding = "mono16" if encoding.endswith("16") else "mono8"
    if encoding not in _ENCODINGS:
        raise ValueError(f"image encoding '{msg.encoding}' is not supported")
    code, channels = _ENCODINGS[encoding]
    dtype = np.dtype(code).newbyteorder(">" if msg.is_bigendian else "<")
    rows = data[: msg.height * msg.step].reshape(msg.height, msg.step)
    width = msg.width * channels * dtype.itemsize
    image = np.ascontiguousarray(rows[:, :width]).view(dtype).reshape(msg.height, msg.width, channels)
    return image[:, :, 0] if channels == 1 else image


def frames(path: Path, topic: str, indices: Iterable[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """Decode the frames of an image topic: ``(index, image)`` for each wanted frame index, in bag order.

    ``index`` is the value an ``image`` stream holds; ``indices`` None yields every frame.
    """
    path = Path(path)
    root = _bag_root(path)
    wanted = None if indices is None else set(int(i) for i in indices)
    try:
        with _open(root) as reader:
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                raise InputError(path, f"has no topic {topic}", field="topics")
            for index, (connection, _, raw) in enumerate(reader.messages(connections=connections)):
                if wanted is not None and index not in wanted:
                    continue
                yield index, _decode_image(reader.deserialize(raw, connection.msgtype))
    except InputError:
        raise
    except Exception as exc:
        raise _failure(path, exc) from exc


# The reader protocol of calibgraph.readers (see its docstring).


def read(path: Path, options: Any = None) -> Dataset:
    return read_rosbag(Path(path), RosbagOptions(
        topics=tuple(getattr(options, "topics", None) or ()) or None,
        time=getattr(options, "time", "auto") or "auto",
        sensor=getattr(options, "sensor", None),
    ))
