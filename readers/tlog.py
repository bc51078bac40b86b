"""Ground-station MAVLink telemetry logs (``.tlog``): IMU, barometer, range finder, GPS and attitude.

A tlog is a sequence of records, each an 8-byte big-endian UNIX timestamp in microseconds followed
by one MAVLink v1 (0xFE) or v2 (0xFD) packet. The records are framed here and each packet is checked
and decoded by pymavlink's MAVLink 2 parser (which also reads v1 packets). Framing is done here rather
than through ``mavutil.mavlink_connection`` because that reader loses sync after junk bytes (dropping
many good records), picks the dialect from process-wide state, and treats some paths as serial ports,
UDP addresses or programs to run. Junk and corrupt packets are skipped, counted and noted.

Stream times come from the message (``time_usec`` or ``time_boot_ms``), not from the log timestamp.
Messages (MAVLink common.xml) and what they become, one stream per message type, instance and
sending system/component:

- HIGHRES_IMU, RAW_IMU (instance: ``id``), SCALED_IMU/2/3 (instances 0/1/2): accel, gyro, mag;
  HIGHRES_IMU's ``fields_updated`` (bits 0-2 acc, 3-5 gyro, 6-8 mag) is honoured where a sender
  fills it in (some message has it non-zero): a sensor takes only the messages that flag it, and a
  sensor no message flags is left out, with a note (so an IMU without a magnetometer gives no
  stream of zeros, and a magnetometer sent in HIGHRES_IMU messages of its own is read as mag);
- SCALED_PRESSURE/2/3 (instances 0/1/2): baro (pressure Pa, temperature degC) from ``press_abs``
  (hPa × 100) and ``temperature`` (cdegC × 0.01);
- DISTANCE_SENSOR (instance: ``id``): range (m) from ``current_distance`` (cm × 0.01); readings of
  UINT16_MAX (unknown) and, where ``max_distance`` is set, readings outside [``min_distance``,
  ``max_distance``] (out of range: ArduPilot and PX4 send max_distance + 1) are dropped, with a
  count; ``orientation`` (MAV_SENSOR_ORIENTATION, 25 = PITCH_270: downward) and the bounds are in
  the stream's ``conversion``;
- GPS_RAW_INT, GPS2_RAW (instances 0/1): gps (lat deg, lon deg, alt m above MSL) from ``lat``,
  ``lon`` (1e-7 deg) and ``alt`` (mm), then the horizontal and vertical accuracy (m, 1-sigma) from
  the MAVLink 2 extension fields ``h_acc``, ``v_acc`` (mm; 0 = not known, NaN) where any sample
  has them (``eph``/``epv`` are HDOP and VDOP × 100, not metres, and are not used); samples
  without a fix (``fix_type`` < 2) are dropped. And gps_vel (vn, ve m/s, vd NaN: the message has
  no vertical velocity) from ``vel`` (ground speed, cm/s) and ``cog`` (course over ground, cdeg),
  where ``fix_type`` >= 3 and both are known (not UINT16_MAX);
- GLOBAL_POSITION_INT: position (lat deg, lon deg, alt m above MSL), the autopilot's fused estimate
  (not a receiver fix, hence not "gps");
- ATTITUDE: attitude (roll, pitch, yaw rad);
- BATTERY_STATUS (instance: ``id``), SYS_STATUS (instance 0: the autopilot's main battery): current
  (A) from ``current_battery`` (cA × 0.01; -1, not measured, dropped with a count). Neither message
  has a time field: a sample's time is its record's timestamp put on the sender's boot clock by
  the last message with ``time_boot_ms`` from the same system and component before it (ATTITUDE,
  SCALED_PRESSURE, ... : its time_boot_ms plus the records' time since); samples before any such
  message are dropped, with a count. The ground station's receive times jitter by the link's
  latency (tens of ms), nothing to a battery current.

The log's date: ``dataset.metadata["utc_start_unix"]`` is the first valid record's timestamp
(UNIX s: the ground station's clock when it received it), ``metadata["utc_start_source"]`` says so.

Packets lost on the link show as gaps in each sender's MAVLink sequence number; they are counted
(``dataset.metadata["dropped"]``) and noted. The body frame is FRD (``dataset.metadata["body_frame"]``).
"""

from __future__ import annotations

import mmap
import re
import struct
from array import array
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np


class _LazyDialect:
    """pymavlink's dialect (a large module), imported when a tlog is first read rather than when
    calibgraph.readers sniffs a file; the first use rebinds ``mavlink`` to the module itself."""

    def __getattr__(self, name: str) -> Any:
        global mavlink
        from pymavlink.dialects.v20 import all as dialect

        mavlink = dialect
        return getattr(dialect, name)


mavlink: Any = _LazyDialect()

from calibgraph.dataset import Dataset, InputFile, Stream
from calibgraph.errors import InputError
from calibgraph.progress import Progress

_MAGIC_V1, _MAGIC_V2 = 0xFE, 0xFD
_MAGIC = re.compile(b"[\xfd\xfe]")
_MIN_RECORD = 8 + 8  # timestamp + the smallest (empty) v1 packet
_T_MIN_US, _T_MAX_US = 946_684_800 * 10**6, 4_102_444_800 * 10**6  # 2000-01-01 .. 2100-01-01
_G = 9.80665e-3  # m/s^2 per mG

_HINT = "record HIGHRES_IMU, RAW_IMU or SCALED_IMU at 50 Hz or more (SR*_RAW_SENS / MAV_CMD_SET_MESSAGE_INTERVAL)"


@dataclass(frozen=True)
class _Kind:
    """How one IMU message type becomes streams."""

    instance: int | None  # fixed instance, or None to take the ``id`` field (0 when absent)
    time_field: str
    time_scale: float
    units: tuple[str, str, str]  # accel, gyro, mag
    scales: tuple[float, float, float]
    conversions: tuple[str, str, str]


_SI = ("m/s^2", "rad/s", "gauss")
_SCALED = _Kind(
    0, "time_boot_ms", 1e-3, _SI, (_G, 1e-3, 1e-3),
    ("mG × 9.80665e-3 -> m/s^2", "mrad/s × 1e-3 -> rad/s", "mgauss × 1e-3 -> gauss"),
)
_KINDS: dict[str, _Kind] = {
    "HIGHRES_IMU": _Kind(None, "time_usec", 1e-6, _SI, (1.0, 1.0, 1.0), ("none",) * 3),
    "RAW_IMU": _Kind(None, "time_usec", 1e-6, ("counts",) * 3, (1.0, 1.0, 1.0), ("none",) * 3),
    "SCALED_IMU": _SCALED,
    "SCALED_IMU2": replace(_SCALED, instance=1),
    "SCALED_IMU3": replace(_SCALED, instance=2),
}
# MAVLink common.xml ids of HIGHRES_IMU, RAW_IMU, SCALED_IMU, SCALED_IMU2, SCALED_IMU3
_IMU_IDS = frozenset((105, 27, 26, 116, 129))
_SENSORS = ("accel", "gyro", "mag")


@dataclass(frozen=True)
class _Other:
    """How one non-IMU message type becomes a stream (a message may give several)."""

    sensor: str
    instance: int | None  # fixed instance, or None to take the ``id`` field
    time_field: str
    time_scale: float
    fields: tuple[str, ...]
    scales: tuple[float, ...]
    units: str
    conversion: str
    valid_field: str | None = None  # a sample counts only when this field passes ``valid``
    valid_min: int = 0
    invalid_value: int | None = None
    # The raw ``fields`` (N, k) -> values, units, conversion, instead of ``scales`` (NaN: not known).
    post: Callable[[np.ndarray], tuple[np.ndarray, str, str]] | None = None
    required: int | None = None  # leading columns that must be finite (None: all)
    # (min field, max field): samples whose first field lies outside are dropped (where max > 0)
    bounds: tuple[str, str] | None = None
    orientation_field: str | None = None  # MAV_SENSOR_ORIENTATION, named in the conversion
    # time_field "": the message has none; its record's time on the sender's boot clock (see _add_other)


_PRESSURE = _Other("baro", 0, "time_boot_ms", 1e-3, ("press_abs", "temperature"), (100.0, 0.01), "Pa, degC",
                   "press_abs hPa × 100 -> Pa; temperature cdegC × 0.01 -> degC")
_UINT16_MAX = 0xFFFF


def _gps_fix(raw: np.ndarray) -> tuple[np.ndarray, str, str]:
    """lat, lon, alt and, where the log has them, h_acc, v_acc (mm) -> deg, deg, m, m, m."""
    values = raw[:, :3] * np.array([1e-7, 1e-7, 1e-3])
    conversion = "lat, lon 1e-7 deg × 1e-7 -> deg; alt mm × 1e-3 -> m"
    accuracy = np.where(raw[:, 3:5] > 0, raw[:, 3:5] * 1e-3, np.nan)
    if np.isnan(accuracy).all():
        return values, "deg, deg, m", (conversion + "; no accuracy: h_acc, v_acc not sent (eph, epv are HDOP, "
                                       "VDOP × 100, not metres: not used)")
    return (np.column_stack([values, accuracy]), "deg, deg, m, m, m",
            conversion + "; h_acc, v_acc mm × 1e-3 -> m (1-sigma; NaN where 0, not known; eph, epv not used)")


def _gps_velocity(raw: np.ndarray) -> tuple[np.ndarray, str, str]:
    """vel (cm/s), cog (cdeg) -> vn, ve (m/s) and vd NaN; NaN where either is UINT16_MAX (not known)."""
    known = (raw[:, 0] != _UINT16_MAX) & (raw[:, 1] != _UINT16_MAX)
    speed = np.where(known, raw[:, 0] * 0.01, np.nan)
    course = np.radians(raw[:, 1] * 0.01)
    values = np.column_stack([speed * np.cos(course), speed * np.sin(course), np.full(len(raw), np.nan)])
    return values, "m/s", ("vel cm/s × 0.01 -> m/s, cog cdeg × 0.01 -> deg; vn = vel cos(cog), ve = vel sin(cog) "
                           "(NED); vd NaN: not in the message")


_GPS = _Other("gps", 0, "time_usec", 1e-6, ("lat", "lon", "alt", "h_acc", "v_acc"), (), "", "",
              valid_field="fix_type", valid_min=2, post=_gps_fix, required=3)
_GPS_VEL = _Other("gps_vel", 0, "time_usec", 1e-6, ("vel", "cog"), (), "", "", valid_field="fix_type", valid_min=3,
                  post=_gps_velocity, required=2)
_CURRENT = _Other("current", None, "", 1e-6, ("current_battery",), (0.01,), "A",
                  "current_battery cA × 0.01 -> A; time: the record's, on the sender's boot clock (its last "
                  "time_boot_ms message before)", valid_field="current_battery", valid_min=-32768, invalid_value=-1)
_OTHERS: dict[str, tuple[_Other, ...]] = {
    "SCALED_PRESSURE": (_PRESSURE,),
    "SCALED_PRESSURE2": (replace(_PRESSURE, instance=1),),
    "SCALED_PRESSURE3": (replace(_PRESSURE, instance=2),),
    "DISTANCE_SENSOR": (_Other("range", None, "time_boot_ms", 1e-3, ("current_distance",), (0.01,), "m",
                               "cm × 0.01 -> m", valid_field="current_distance", invalid_value=0xFFFF,
                               bounds=("min_distance", "max_distance"), orientation_field="orientation"),),
    "GPS_RAW_INT": (_GPS, _GPS_VEL),
    "GPS2_RAW": (replace(_GPS, instance=1), replace(_GPS_VEL, instance=1)),
    "GLOBAL_POSITION_INT": (_Other("position", 0, "time_boot_ms", 1e-3, ("lat", "lon", "alt"), (1e-7, 1e-7, 1e-3),
                                   "deg, deg, m",
                                   "lat, lon 1e-7 deg × 1e-7 -> deg; alt mm × 1e-3 -> m (fused estimate)"),),
    "ATTITUDE": (_Other("attitude", 0, "time_boot_ms", 1e-3, ("roll", "pitch", "yaw"), (1.0, 1.0, 1.0), "rad",
                        "none"),),
    "BATTERY_STATUS": (_CURRENT,),
    "SYS_STATUS": (replace(_CURRENT, instance=0),),
}


@lru_cache(maxsize=None)
def _message_fields(name: str) -> tuple[str, ...]:
    """The fields kept of a message: those of all its streams and their validity fields."""
    out: list[str] = []
    for kind in _OTHERS[name]:
        for f in (*kind.fields, *((kind.valid_field,) if kind.valid_field else ()), *(kind.bounds or ()),
                  *((kind.orientation_field,) if kind.orientation_field else ())):
            if f not in out:
                out.append(f)
    return tuple(out)


# MAV_SENSOR_ORIENTATION values a range finder is mounted at (common.xml), for the conversion text.
_ORIENTATIONS = {0: "NONE: forward", 2: "YAW_90: right", 4: "YAW_180: backward", 6: "YAW_270: left",
                 24: "PITCH_90: upward", 25: "PITCH_270: downward", 100: "CUSTOM"}


def _orientation_text(values: np.ndarray) -> str:
    seen = [int(v) for v in np.unique(values)]
    return ", ".join(f"{v} ({_ORIENTATIONS.get(v, 'MAV_SENSOR_ORIENTATION')})" for v in seen)


@lru_cache(maxsize=1)
def _decode_ids() -> frozenset:
    """Ids of the messages decoded (the rest are only checked and counted): needs the dialect."""
    return _IMU_IDS | frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in _OTHERS)
_FIELDS = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag")

# Key of one message stream: (message type, instance, system id, component id).
_Key = tuple[str, int, int, int]


def _plausible_us(tusec: int) -> bool:
    return _T_MIN_US <= tusec < _T_MAX_US


def looks_like_tlog(path: Path) -> bool:
    """True for a ``.tlog`` file, or one that starts with a plausible µs UNIX time and a MAVLink magic byte."""
    path = Path(path)
    if path.suffix.lower() == ".tlog":
        return True
    try:
        with open(path, "rb") as handle:
            head = handle.read(9)
    except OSError:
        return False
    return len(head) == 9 and _plausible_us(struct.unpack(">Q", head[:8])[0]) and head[8] in (_MAGIC_V1, _MAGIC_V2)


@dataclass
class _Scan:
    """What a pass over the file found."""

    # Per stream key: times, and the rows' values one after the other (float64 arrays: 8 bytes a value).
    times: dict[_Key, array] = field(default_factory=dict)
    rows: dict[_Key, array] = field(default_factory=dict)
    other_times: dict[_Key, array] = field(default_factory=dict)  # the _OTHERS messages
    other_rows: dict[_Key, array] = field(default_factory=dict)
    updated: dict[_Key, array] = field(default_factory=dict)  # HIGHRES_IMU fields_updated per message
    last_seq: dict[tuple[int, int], int] = field(default_factory=dict)  # (sysid, compid) -> sequence
    lost: Counter[tuple[int, int]] = field(default_factory=Counter)  # packets missing from each sender
    found: Counter[str] = field(default_factory=Counter)  # message name -> valid records
    bad_stretches: int = 0  # places where bytes were not a valid record (junk or corrupt packet)
    bad_bytes: int = 0
    truncated_bytes: int = 0  # an incomplete record at the end of the file
    first_record_us: int | None = None  # the first valid record's timestamp (UNIX µs)
    # (sysid, compid) -> (record µs, boot s) of the sender's last message with time_boot_ms
    boot_anchor: dict[tuple[int, int], tuple[int, float]] = field(default_factory=dict)
    unanchored: Counter[tuple[str, int, int]] = field(default_factory=Counter)  # untimed, before any anchor


class _Framer:
    """Walks the records of a tlog held in memory, resynchronising after junk."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.mav = mavlink.MAVLink(None)

    def packet_at(self, pos: int) -> tuple[int, int] | None:
        """(end offset, message id) when a whole record starts at ``pos``; None if none does.

        Raises EOFError when a plausible record starts at ``pos`` but the file ends inside it.
        """
        data, at = self.data, pos + 8
        if at >= len(data) or data[at] not in (_MAGIC_V1, _MAGIC_V2) or not self._plausible(pos):
            return None
        if at + (6 if data[at] == _MAGIC_V1 else 10) > len(data):
            raise EOFError
        if data[at] == _MAGIC_V1:
            end, msgid = at + 6 + data[at + 1] + 2, data[at + 5]
        else:
            signed = 13 if data[at + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0
            end = at + 10 + data[at + 1] + 2 + signed
            msgid = data[at + 7] | data[at + 8] << 8 | data[at + 9] << 16
        if end > len(data):
            raise EOFError
        return end, msgid

    def _plausible(self, pos: int) -> bool:
        return pos + 8 <= len(self.data) and _plausible_us(struct.unpack_from(">Q", self.data, pos)[0])

    def crc_ok(self, pos: int, end: int, msgid: int) -> bool:
        """Whether the packet's checksum is right (unknown message types cannot be checked: True)."""
        kind = mavlink.mavlink_map.get(msgid)
        if kind is None:
            return True
        data, at = self.data, pos + 8
        trailer = 2 + (13 if data[at] == _MAGIC_V2 and data[at + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        crc = mavlink.x25crc(data[at + 1 : end - trailer])
        crc.accumulate(bytes((kind.crc_extra,)))
        return crc.crc == struct.unpack_from("<H", data, end - trailer)[0]

    def decode(self, pos: int, end: int) -> Any | None:
        """The pymavlink message of the record at ``pos``, or None when it does not decode."""
        try:
            msg = self.mav.decode(bytearray(self.data[pos + 8 : end]))
        except Exception:  # pymavlink raises MAVError, struct.error, ... on corrupt packets
            return None
        return None if msg.get_type() == "BAD_DATA" else msg

    def resync(self, pos: int) -> int | None:
        """The next offset after ``pos`` where a checked record starts, or None."""
        for match in _MAGIC.finditer(self.data, pos + 9):
            start = match.start() - 8
            try:
                found = self.packet_at(start)
            except EOFError:
                return start
            if found is not None and self.crc_ok(start, found[0], found[1]):
                return start
        return None


def _scan(data: bytes, label: str = "tlog") -> _Scan:
    scan, framer = _Scan(), _Framer(data)
    names: dict[int, str] = {}
    pos = 0
    progress = Progress(f"reading {label}", len(data))
    decode_ids = _decode_ids()
    while pos + _MIN_RECORD <= len(data):
        progress.update(pos)
        cut = False
        try:
            found = framer.packet_at(pos)
        except EOFError:  # the file ends inside this record, or its length byte is corrupt
            found, cut = None, True
        msg: Any = None
        if found is not None:
            end, msgid = found
            if msgid in decode_ids:
                msg = framer.decode(pos, end)
            elif framer.crc_ok(pos, end, msgid):
                msg = True
        if msg is None:
            nxt = framer.resync(pos)
            if nxt is None and cut:
                scan.truncated_bytes = len(data) - pos
                return scan
            scan.bad_stretches += 1
            scan.bad_bytes += (len(data) if nxt is None else nxt) - pos
            if nxt is None:
                return scan
            pos = nxt
            continue
        _count_sequence(scan, data, pos + 8)
        record_us = struct.unpack_from(">Q", data, pos)[0]
        if scan.first_record_us is None:
            scan.first_record_us = record_us
        if msg is True:
            name = names.get(msgid)
            if name is None:
                kind = mavlink.mavlink_map.get(msgid)
                name = names[msgid] = kind.msgname if kind is not None else f"UNKNOWN_{msgid}"
            scan.found[name] += 1
        elif msg.get_type() in _KINDS:
            _add_imu(scan, msg, record_us)
        else:
            _add_other(scan, msg, record_us)
        pos = end
    if pos < len(data):
        scan.truncated_bytes = len(data) - pos
    return scan


def _count_sequence(scan: _Scan, data: bytes, at: int) -> None:
    """Count the packets missing before this one in its sender's sequence (v1: bytes 2-4, v2: 4-6)."""
    if data[at] == _MAGIC_V1:
        seq, sender = data[at + 2], (data[at + 3], data[at + 4])
    else:
        seq, sender = data[at + 4], (data[at + 5], data[at + 6])
    last = scan.last_seq.get(sender)
    if last is not None and seq != last:  # the same number twice is a repeat, not a loss
        scan.lost[sender] += (seq - last - 1) % 256
    scan.last_seq[sender] = seq


def _add_other(scan: _Scan, msg: Any, record_us: int) -> None:
    name = msg.get_type()
    kind = _OTHERS[name][0]  # the streams of one message share its time and instance
    scan.found[name] += 1
    sender = (msg.get_srcSystem(), msg.get_srcComponent())
    if kind.time_field == "time_boot_ms":
        scan.boot_anchor[sender] = (record_us, msg.time_boot_ms * 1e-3)
    if kind.time_field:
        t = getattr(msg, kind.time_field) * kind.time_scale
    else:  # no time in the message: the record's, carried from the sender's last boot time
        anchor = scan.boot_anchor.get(sender)
        if anchor is None:
            scan.unanchored[(name, *sender)] += 1
            return
        t = anchor[1] + (record_us - anchor[0]) * kind.time_scale
    instance = kind.instance if kind.instance is not None else int(msg.id)
    key = (name, instance, *sender)
    if key not in scan.other_times:
        scan.other_times[key], scan.other_rows[key] = array("d"), array("d")
    scan.other_times[key].append(t)
    scan.other_rows[key].extend([getattr(msg, f) for f in _message_fields(name)])


def _add_imu(scan: _Scan, msg: Any, record_us: int) -> None:
    name = msg.get_type()
    kind = _KINDS[name]
    scan.found[name] += 1
    if kind.time_field == "time_boot_ms":
        scan.boot_anchor[(msg.get_srcSystem(), msg.get_srcComponent())] = (record_us, msg.time_boot_ms * 1e-3)
    if kind.instance is not None:
        instance = kind.instance
    else:  # the class attribute ``id`` is the message id; only the field is the instance
        instance = int(msg.id) if "id" in msg.get_fieldnames() else 0
    key = (name, instance, msg.get_srcSystem(), msg.get_srcComponent())
    if key not in scan.times:
        scan.times[key], scan.rows[key] = array("d"), array("d")
    scan.times[key].append(getattr(msg, kind.time_field) * kind.time_scale)
    scan.rows[key].extend([getattr(msg, f) for f in _FIELDS])
    if name == "HIGHRES_IMU":
        scan.updated.setdefault(key, array("q")).append(int(msg.fields_updated))


def _increasing(t: np.ndarray) -> np.ndarray:
    """Mask of samples later than every sample before them."""
    keep = np.ones(len(t), dtype=bool)
    if len(t) > 1:
        keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    return keep


def _sources(keys, order) -> list[tuple[_Key, str]]:
    """Stream keys (name, instance, sysid, compid) in message order, each with its source name:
    the message, with the sender added where more than one system/component sends it."""
    senders: dict[str, set[tuple[int, int]]] = {}
    for name, _, sysid, compid in keys:
        senders.setdefault(name, set()).add((sysid, compid))
    order = list(order)
    out = []
    for key in sorted(keys, key=lambda k: (order.index(k[0]), k[1], k[2], k[3])):
        name, _, sysid, compid = key
        out.append((key, name if len(senders[name]) == 1 else f"{name}[sys {sysid} comp {compid}]"))
    return out


def _streams(path: Path, scan: _Scan, notes: list[str]) -> list[Stream]:
    streams: list[Stream] = []
    for key, source in _sources(scan.times, _KINDS):
        name, instance = key[0], key[1]
        kind = _KINDS[name]
        t_all = np.asarray(scan.times[key], dtype=np.float64)
        rows_all = np.asarray(scan.rows[key], dtype=np.float64).reshape(len(t_all), 9)
        flags = np.asarray(scan.updated[key], dtype=np.int64) if key in scan.updated else None
        if flags is not None and not flags.any():
            flags = None  # the sender leaves fields_updated at 0: every message carries every sensor
        for i, sensor in enumerate(_SENSORS):
            t, rows = t_all, rows_all
            label = f"{path}: {sensor}[{instance}] from {source}"
            if flags is not None:
                flagged = (flags & (0b111 << (3 * i))) != 0
                fields = ", ".join(_FIELDS[3 * i : 3 * i + 3])
                if not flagged.any():
                    notes.append(f"{label}: left out: no message's fields_updated flags {fields} (not sent)")
                    continue
                if not flagged.all():
                    notes.append(f"{label}: used the {int(flagged.sum())} of {len(flagged)} messages whose "
                                 f"fields_updated flags {fields} (the others do not update it)")
                    t, rows = t[flagged], rows[flagged]
            keep = _increasing(t)
            dropped = int(len(t) - keep.sum())
            values = rows[keep, 3 * i : 3 * i + 3]
            if kind.scales[i] != 1.0:
                values = values * kind.scales[i]
            streams.append(
                Stream(sensor, instance, t[keep], values, kind.units[i], source, path, kind.conversions[i])
            )
            if dropped:
                notes.append(
                    f"{label}: dropped {dropped} of {len(t)} samples whose "
                    f"{kind.time_field} did not increase (duplicates, or the clock went back, e.g. a reboot)"
                )
    return streams


def _other_streams(path: Path, scan: _Scan, notes: list[str]) -> list[Stream]:
    streams: list[Stream] = []
    for key, source in _sources(scan.other_times, _OTHERS):
        name, instance = key[0], key[1]
        columns = _message_fields(name)
        t_all = np.asarray(scan.other_times[key], dtype=np.float64)
        rows_all = np.asarray(scan.other_rows[key], dtype=np.float64).reshape(len(t_all), len(columns))
        for kind in _OTHERS[name]:
            label = f"{kind.sensor}[{instance}] from {source}"
            t, rows = t_all, rows_all
            if kind.valid_field is not None:
                value = rows[:, columns.index(kind.valid_field)]
                valid = (value >= kind.valid_min) & (value != (kind.invalid_value if kind.invalid_value is not None
                                                                else np.nan))
                if (~valid).any():
                    if kind.valid_field == "fix_type":
                        what = "without a fix" if kind.valid_min <= 2 else "without a 3D fix"
                    elif kind.sensor == "current":
                        what = f"with {kind.valid_field} -1 (not measured)"
                    else:
                        what = f"with {kind.valid_field} unknown"
                    notes.append(f"{path}: {label}: dropped {int((~valid).sum())} samples {what}")
                t, rows = t[valid], rows[valid]
            if kind.bounds is not None and len(t):
                value = rows[:, columns.index(kind.fields[0])]
                lo, hi = (rows[:, columns.index(f)] for f in kind.bounds)
                outside = (hi > 0) & ((value < lo) | (value > hi))
                if outside.any():
                    notes.append(f"{path}: {label}: dropped {int(outside.sum())} of {len(t)} samples outside "
                                 f"[{kind.bounds[0]}, {kind.bounds[1]}] (out of range)")
                    t, rows = t[~outside], rows[~outside]
            if not len(t):
                continue
            raw = rows[:, [columns.index(f) for f in kind.fields]]
            if kind.post is not None:
                values, units, conversion = kind.post(raw)
            else:
                values, units, conversion = raw * np.asarray(kind.scales), kind.units, kind.conversion
            if kind.bounds is not None:
                lo, hi = (rows[:, columns.index(f)] * kind.scales[0] for f in kind.bounds)
                conversion += (f"; {kind.bounds[0]} {float(np.min(lo)):g} m, {kind.bounds[1]} {float(np.max(hi)):g} m "
                               "(readings outside dropped)")
            if kind.orientation_field is not None:
                conversion += f"; orientation {_orientation_text(rows[:, columns.index(kind.orientation_field)])}"
            checked = values if kind.required is None else values[:, : kind.required]
            keep = _increasing(t) & np.isfinite(checked).all(axis=1)
            if not keep.any():
                continue
            dropped = int(len(t) - keep.sum())
            if dropped:
                notes.append(f"{path}: {label}: dropped {dropped} of {len(t)} samples whose "
                             f"{kind.time_field or 'time'} did not increase or whose value was not finite (or not "
                             "known)")
            streams.append(Stream(kind.sensor, instance, t[keep], values[keep], units, source, path, conversion))
    return streams


def _found_text(found: Counter[str]) -> str:
    if not found:
        return "no valid MAVLink record"
    return ", ".join(f"{name}×{count}" for name, count in found.most_common())


def read_tlog(path: Path) -> Dataset:
    """Read the sensor streams of a MAVLink telemetry log (the messages of the module docstring).

    One stream per (message type, instance, sensor) and per sending system/component. Junk, corrupt
    packets, a cut-off last record and samples whose time does not increase are dropped and noted.
    Raises InputError when the file is missing, empty, unreadable or holds no sensor message.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file", hint="check the path of the .tlog")
    if path.is_dir():
        raise InputError(path, "is a directory, not a telemetry log", hint="pass the .tlog file inside it")
    try:
        size = path.stat().st_size
        if not size:
            raise InputError(path, "file is empty", hint="the ground station saved nothing; " + _HINT)
        # Memory-mapped: pages are read as the scan passes and the OS may drop them again, so a
        # large log costs the arrays of its streams, not its size.
        with open(path, "rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data:
            try:
                scan = _scan(data, path.name)
            except Exception as exc:  # a corrupt file must end in an InputError, never a traceback
                raise InputError(path, f"cannot be parsed as a MAVLink telemetry log ({exc})", hint=_HINT) from exc
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror or exc})", hint="check the file's permissions") from exc

    if not scan.times and not any(scan.other_times.values()):
        looked = f"{', '.join(_KINDS)}) and no other sensor message ({', '.join(_OTHERS)}"
        if not scan.found:
            raise InputError(
                path,
                f"not a MAVLink telemetry log: no valid record (8-byte µs timestamp + MAVLink packet) in {size} bytes",
                hint="pass a .tlog saved by a ground station (Mission Planner, QGroundControl, MAVProxy)",
            )
        raise InputError(path, f"no IMU message ({looked}); found {_found_text(scan.found)}", hint=_HINT)

    notes: list[str] = []
    if scan.bad_stretches:
        notes.append(
            f"{path}: dropped {scan.bad_stretches} stretch(es) of {scan.bad_bytes} bytes that were not valid "
            "MAVLink records (junk or corrupt packets)"
        )
    if scan.truncated_bytes:
        notes.append(f"{path}: the file ends inside a record; dropped its last {scan.truncated_bytes} bytes")
    lost = sum(scan.lost.values())
    if lost:
        worst = ", ".join(f"sys {s} comp {c}: {n}" for (s, c), n in scan.lost.most_common(3))
        notes.append(f"{path}: {lost} packet(s) missing from the MAVLink sequence numbers ({worst}): lost on the "
                     "link or corrupt")
    for (name, sysid, compid), count in sorted(scan.unanchored.items()):
        notes.append(f"{path}: current from {name} [sys {sysid} comp {compid}]: dropped {count} sample(s) with no "
                     "earlier message with time_boot_ms from that sender to put them on its boot clock (the message "
                     "has no time of its own)")
    streams = _streams(path, scan, notes) + _other_streams(path, scan, notes)
    dataset = Dataset(streams=streams, inputs=[InputFile.of(path, "tlog")], notes=notes)
    dataset.__dict__.setdefault("metadata", {}).update(  # until Dataset has a ``metadata`` field
        {"format": "tlog", "dropped": lost, "senders": sorted(scan.last_seq), "body_frame": "FRD"})
    if scan.first_record_us is not None:
        dataset.metadata["utc_start_unix"] = scan.first_record_us * 1e-6
        dataset.metadata["utc_start_source"] = "the first record's timestamp (the ground station's clock)"
    return dataset


# The reader protocol of calibgraph.readers (see its docstring).
FORMAT = "tlog"


def sniff(path: Path) -> bool:
    return Path(path).is_file() and looks_like_tlog(Path(path))


def read(path: Path, options: Any = None) -> Dataset:
    return read_tlog(Path(path))
