"""PX4 flight logs (ULog, ``.ulg``), read with pyulog.

Topics read (message definitions: PX4-Autopilot ``msg/*.msg``; one stream per topic and ``multi_id``,
which is the stream's instance; several topics of one sensor are separate streams, never merged):

=====================  =========  ==============================================================
topic                  sensor     values (units)
=====================  =========  ==============================================================
sensor_combined        accel      ``accelerometer_m_s2[0..2]`` (m/s^2), time ``timestamp`` +
                                  ``accelerometer_timestamp_relative``
                       gyro       ``gyro_rad[0..2]`` (rad/s; ``gyro_rad_s`` in old logs), ``timestamp``
                       mag        ``magnetometer_ga[0..2]`` (gauss), old logs only, time ``timestamp``
                                  + ``magnetometer_timestamp_relative``; repeats of one sample dropped
                       baro       ``baro_pres_mbar`` × 100 -> Pa, ``baro_temp_celcius`` (old logs only)
sensor_accel           accel      ``x, y, z`` (m/s^2)
sensor_gyro            gyro       ``x, y, z`` (rad/s)
sensor_mag             mag        ``x, y, z`` (gauss)
vehicle_magnetometer   mag        ``magnetometer_ga[0..2]`` (gauss)
sensor_baro            baro       ``pressure`` (Pa; hPa in PX4 before about v1.13, recognised by its
                                  magnitude and × 100), ``temperature`` (degC)
vehicle_air_data       baro       ``baro_pressure_pa`` (Pa), ``baro_temp_celcius`` (degC)
distance_sensor        range      ``current_distance`` (m); readings outside [``min_distance``,
                                  ``max_distance``] (out of range) dropped, with a count; the
                                  ``orientation`` (25 = ROTATION_DOWNWARD_FACING) and the bounds in
                                  the stream's conversion
vehicle_gps_position,  gps        ``lat, lon`` (int32, 1e-7 deg) and ``alt`` (int32, mm above MSL) in
sensor_gps                        older logs; ``latitude_deg, longitude_deg`` (deg) and
                                  ``altitude_msl_m`` (m above MSL) in newer; then ``eph``, ``epv``
                                  (m, 1-sigma; NaN where 0); samples without a fix (fix_type < 2)
                                  are dropped
                       gps_vel    ``vel_n_m_s, vel_e_m_s, vel_d_m_s`` (m/s, NED) where
                                  ``vel_ned_valid`` and fix_type >= 3
vehicle_attitude       attitude   roll, pitch, yaw (rad, ZYX Euler angles) from ``q[0..3]`` (w, x, y, z)
vehicle_local_position reference  ``x, y, z`` (m) and ``vx, vy, vz`` (m/s): the estimator's own track,
                                  NED from its local origin; a component is NaN where ``xy_valid``,
                                  ``z_valid``, ``v_xy_valid`` or ``v_z_valid`` is false. The origin
                                  (``ref_lat, ref_lon`` deg, ``ref_alt`` m above MSL of the first row
                                  with ``xy_global``) is in the stream's ``conversion`` and in
                                  ``dataset.metadata["reference_origin"]``; samples relative to
                                  another origin are dropped, with a note
battery_status         current    ``current_a`` (A, the battery's current draw); -1 (unknown: no
                                  current sensor) dropped, with a count
=====================  =========  ==============================================================

Columns: baro is (pressure Pa, temperature degC) or pressure alone; gps is (lat deg, lon deg,
alt m above MSL, horizontal and vertical accuracy m) where the topic has ``eph``/``epv``, else the
first three; gps_vel is (vn, ve, vd m/s); reference is (x, y, z m, vx, vy, vz m/s). The body
frame is FRD (``dataset.metadata["body_frame"]``). Time is the log's boot clock (µs -> s): ``timestamp_sample`` (when the sensor
sampled) where the topic has it and fills it in, else ``timestamp`` (when it was published): a
topic whose ``timestamp_sample`` is mostly 0 (unset, as PX4 v1.14's GPS drivers leave it) uses
``timestamp``, and a note says so. The stream's ``source`` names the field used, e.g.
``sensor_accel@timestamp_sample``; ``@timestamp+relative`` is
sensor_combined's ``timestamp`` plus the sensor's ``*_timestamp_relative`` field. Samples whose time does not
increase, or with a NaN/infinite value, are dropped and noted. The log's parameters (with the
vehicle's own calibration, CAL_*) go to ``dataset.metadata["parameters"]``.

The log's date: ``dataset.metadata["utc_start_unix"]`` (UTC, seconds since 1970) is the
``time_utc_usec`` (µs) of the first ``vehicle_gps_position`` (else ``sensor_gps``) sample that has
one (after 2000-01-01; receivers give the time before their first fix). It is the UTC of that
sample, whose time on the log's clock is ``metadata["utc_start_boot_s"]`` (s), not of the log's
first timestamp (earlier by the difference, seconds to minutes: nothing to the date);
``metadata["utc_start_source"]`` names the topic. Absent when no receiver gave the time.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from calibgraph.dataset import Dataset, InputFile, Stream
from calibgraph.errors import InputError
from calibgraph.readers.raw import RawStream, clean

FORMAT = "ulog"
MAGIC = b"ULog\x01\x12\x35"
TOPICS = (
    "sensor_combined", "sensor_accel", "sensor_gyro", "sensor_mag", "vehicle_magnetometer",
    "sensor_baro", "vehicle_air_data", "distance_sensor", "vehicle_gps_position", "sensor_gps",
    "vehicle_attitude", "vehicle_local_position", "battery_status",
)
_RELATIVE_INVALID = 0x7FFFFFFF  # sensor_combined: *_timestamp_relative when that sensor has no data
_HINT = "pass the .ulg the vehicle wrote to its SD card (log/<date>/<time>.ulg), complete"


def sniff(path: Path) -> bool:
    """A ``.ulg`` file, or one starting with the ULog magic bytes ``ULog 01 12 35``."""
    path = Path(path)
    if not path.is_file():
        return False
    if path.suffix.lower() == ".ulg":
        return True
    try:
        with open(path, "rb") as handle:
            return handle.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def _columns(data: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    return np.column_stack([np.asarray(data[n], dtype=np.float64) for n in names])


def _vector(data: dict[str, np.ndarray], *bases: str) -> tuple[str, np.ndarray] | None:
    """The first of ``bases`` present as ``base[0..2]`` fields (or ``base`` + x, y, z), with its values."""
    for base in bases:
        names = [f"{base}[{i}]" for i in range(3)]
        if all(n in data for n in names):
            return base, _columns(data, names)
    return None


def _sample_time(data: dict[str, np.ndarray]) -> tuple[str, np.ndarray, str]:
    """The topic's time field, its µs values and a note (or "").

    ``timestamp_sample`` (when the sensor sampled) where the topic has it and fills it in, else
    ``timestamp`` (when it was published). Some drivers leave ``timestamp_sample`` at 0 (PX4 v1.14's
    GPS drivers in ``sensor_gps`` / ``vehicle_gps_position``): when more than half of it is 0 the
    topic's ``timestamp`` is used throughout; a few zeros are replaced by their ``timestamp``.
    """
    t = data["timestamp"].astype(np.int64)
    if "timestamp_sample" not in data:
        return "timestamp", t, ""
    sample = data["timestamp_sample"].astype(np.int64)
    unset = sample == 0
    if not unset.any():
        return "timestamp_sample", sample, ""
    count = f"timestamp_sample is 0 (unset) in {int(unset.sum())} of {len(sample)} samples"
    if 2 * int(unset.sum()) > len(sample):
        return "timestamp", t, f"{count}: the times are timestamp (when published) instead"
    return "timestamp_sample", np.where(unset, t, sample), f"{count}: their timestamp (when published) is used"


def _xyz(name: str, instance: int, data: dict[str, np.ndarray], sensor: str, units: str) -> Iterator[RawStream]:
    if all(k in data for k in ("x", "y", "z")):
        field, t, note = _sample_time(data)
        yield RawStream(sensor, instance, t, _columns(data, ["x", "y", "z"]), units, f"{name}@{field}",
                        note=note)


def _combined(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    """sensor_combined: gyro at ``timestamp``, the others at ``timestamp`` + their relative offset."""
    t = data["timestamp"].astype(np.int64)
    gyro = _vector(data, "gyro_rad", "gyro_rad_s")
    if gyro is not None:
        yield RawStream("gyro", instance, t, gyro[1], "rad/s", f"{name}.{gyro[0]}@timestamp")

    def shifted(field: str) -> tuple[np.ndarray, np.ndarray]:
        if field not in data:
            return t, np.ones(len(t), dtype=bool)
        rel = data[field].astype(np.int64)
        return t + rel, rel != _RELATIVE_INVALID

    accel = _vector(data, "accelerometer_m_s2")
    if accel is not None:
        ta, ok = shifted("accelerometer_timestamp_relative")
        yield RawStream("accel", instance, ta[ok], accel[1][ok], "m/s^2", f"{name}.accelerometer_m_s2@timestamp+relative")
    mag = _vector(data, "magnetometer_ga")
    if mag is not None:
        tm, ok = shifted("magnetometer_timestamp_relative")
        ok &= np.r_[True, tm[1:] != tm[:-1]]  # the topic repeats the last mag sample until a new one
        yield RawStream("mag", instance, tm[ok], mag[1][ok], "gauss", f"{name}.magnetometer_ga@timestamp+relative")
    if "baro_pres_mbar" in data:
        tb, ok = shifted("baro_timestamp_relative")
        cols = [np.asarray(data["baro_pres_mbar"], dtype=np.float64) * 100.0]
        if "baro_temp_celcius" in data:
            cols.append(np.asarray(data["baro_temp_celcius"], dtype=np.float64))
        units = "Pa, degC" if len(cols) == 2 else "Pa"
        yield RawStream("baro", instance, tb[ok], np.column_stack(cols)[ok], units,
                   f"{name}.baro_pres_mbar@timestamp+relative", "mbar × 100 -> Pa")


def _pressure_pa(p: np.ndarray) -> tuple[np.ndarray, str]:
    """Pressure in Pa: values below 2000 can only be hPa (mbar), as older PX4 logged them."""
    finite = p[np.isfinite(p)]
    median = float(np.median(np.abs(finite))) if len(finite) else 0.0
    if 0.0 < median < 2000.0:
        return p * 100.0, f"hPa × 100 -> Pa (median {median:.6g} can only be hPa)"
    return p, "none"


def _baro(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    pressure = next((f for f in ("baro_pressure_pa", "pressure") if f in data), None)
    if pressure is None:
        return
    p, conversion = _pressure_pa(np.asarray(data[pressure], dtype=np.float64))
    cols, units = [p], "Pa"
    temp = next((f for f in ("baro_temp_celcius", "temperature", "ambient_temperature") if f in data), None)
    if temp is not None:
        cols.append(np.asarray(data[temp], dtype=np.float64))
        units = "Pa, degC"
    field, t, note = _sample_time(data)
    yield RawStream("baro", instance, t, np.column_stack(cols), units, f"{name}.{pressure}@{field}", conversion,
                    note=note)


# PX4 distance_sensor.orientation (ROTATION_*): where the range finder looks.
_ORIENTATIONS = {0: "FORWARD", 2: "RIGHT", 4: "BACKWARD", 6: "LEFT", 24: "UPWARD", 25: "DOWNWARD"}


def _range(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    """current_distance (m); where the topic gives max_distance (> 0), readings outside [min_distance,
    max_distance] (out of range) are dropped with a count, and so are readings whose signal_quality
    is 0 (the driver's invalid; -1 is unknown); the orientation is named in the conversion."""
    if "current_distance" not in data:
        return
    field, t, note = _sample_time(data)
    values = _columns(data, ["current_distance"])
    parts, notes = [], [note]
    keep = np.ones(len(t), dtype=bool)
    if "min_distance" in data and "max_distance" in data:
        lo, hi = (np.asarray(data[k], dtype=np.float64) for k in ("min_distance", "max_distance"))
        with np.errstate(invalid="ignore"):
            outside = (hi > 0) & ((values[:, 0] < lo) | (values[:, 0] > hi))
        if outside.any():
            notes.append(f"dropped {int(outside.sum())} of {len(t)} readings outside [min_distance, max_distance] "
                         "(out of range)")
        keep &= ~outside
        if (hi > 0).any():
            parts.append(f"min_distance {float(np.min(lo[hi > 0])):g} m, max_distance {float(np.max(hi)):g} m "
                         "(readings outside dropped)")
    if "signal_quality" in data:
        invalid = np.asarray(data["signal_quality"]).astype(np.int64) == 0
        if (invalid & keep).any():
            notes.append(f"dropped {int((invalid & keep).sum())} of {len(t)} readings with signal_quality 0 (invalid)")
        keep &= ~invalid
    if "orientation" in data and len(data["orientation"]):
        seen = np.unique(np.asarray(data["orientation"]).astype(np.int64))
        parts.append("orientation " + ", ".join(f"{int(v)} ({_ORIENTATIONS.get(int(v), 'ROTATION')})" for v in seen))
    yield RawStream("range", instance, t[keep], values[keep], "m", f"{name}@{field}", "; ".join(parts) or "none",
                    note="; ".join(filter(None, notes)))


def _gps(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    """gps (lat, lon, alt above MSL, and eph, epv where the topic has them) and gps_vel."""
    if all(k in data for k in ("latitude_deg", "longitude_deg", "altitude_msl_m")):
        values = _columns(data, ["latitude_deg", "longitude_deg", "altitude_msl_m"])
        conversion = "none"  # already deg, deg, m (above MSL)
    elif all(k in data for k in ("lat", "lon", "alt")):
        values = _columns(data, ["lat", "lon", "alt"])
        if np.issubdtype(data["lat"].dtype, np.integer):
            values[:, :2] *= 1e-7
            conversion = "lat, lon 1e-7 deg × 1e-7 -> deg"
        else:
            conversion = "lat, lon in deg"
        if np.issubdtype(data["alt"].dtype, np.integer):
            values[:, 2] *= 1e-3
            conversion += "; alt mm × 1e-3 -> m above MSL"
        else:
            conversion += "; alt m above MSL"
    else:
        return
    units = "deg, deg, m"
    if "eph" in data and "epv" in data:
        values = np.column_stack([values, _columns(data, ["eph", "epv"])])
        values[:, 3:][~(values[:, 3:] > 0)] = np.nan  # 0 (or less): not known
        units = "deg, deg, m, m, m"
        accuracy = "eph, epv: the receiver's horizontal and vertical accuracy, 1-sigma m"
        conversion = accuracy if conversion == "none" else f"{conversion}; {accuracy}"
    field, t, note = _sample_time(data)
    fix = data["fix_type"].astype(np.int64) if "fix_type" in data else np.full(len(t), 3)
    fixed = fix >= 2
    yield RawStream("gps", instance, t[fixed], values[fixed], units, f"{name}@{field}", conversion, required=3,
                    note=note)
    velocity = ["vel_n_m_s", "vel_e_m_s", "vel_d_m_s"]
    if all(k in data for k in velocity):
        valid = fix >= 3
        if "vel_ned_valid" in data:
            valid &= data["vel_ned_valid"].astype(bool)
        yield RawStream("gps_vel", instance, t[valid], _columns(data, velocity)[valid], "m/s", f"{name}@{field}",
                        "vel_n_m_s, vel_e_m_s, vel_d_m_s (NED) where vel_ned_valid and fix_type >= 3", note=note)


def origin(data: dict[str, np.ndarray]) -> tuple[float, float, float] | None:
    """(ref_lat deg, ref_lon deg, ref_alt m above MSL) of vehicle_local_position's first row with a
    global origin (``xy_global``), or None when it never has one."""
    if not all(k in data for k in ("ref_lat", "ref_lon", "ref_alt", "xy_global")):
        return None
    ref = _columns(data, ["ref_lat", "ref_lon", "ref_alt"])
    ok = data["xy_global"].astype(bool) & np.isfinite(ref).all(axis=1)
    if not ok.any():
        return None
    return tuple(float(v) for v in ref[np.argmax(ok)])


def _reference(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    """vehicle_local_position: the estimator's position and velocity, NED, from its local origin."""
    fields = ["x", "y", "z", "vx", "vy", "vz"]
    if not all(k in data for k in fields):
        return
    values = _columns(data, fields)
    for flag, cols in (("xy_valid", [0, 1]), ("z_valid", [2]), ("v_xy_valid", [3, 4]), ("v_z_valid", [5])):
        if flag in data:
            values[~data[flag].astype(bool)[:, None] & np.isin(np.arange(6), cols)[None, :]] = np.nan
    field, t, note = _sample_time(data)
    where = origin(data)
    if where is None:
        conversion = ("x, y, z, vx, vy, vz (NED, m, m/s), NaN where the estimator marks them invalid; "
                      "origin: the estimator's local one, with no global position (xy_global never set)")
    else:
        ref = _columns(data, ["ref_lat", "ref_lon", "ref_alt"])
        same = np.all(ref == np.asarray(where), axis=1)
        if not same.all():
            note = "; ".join(filter(None, [note, f"dropped {int((~same).sum())} of {len(t)} samples relative to "
                                           "another origin (before the global origin was set, or after it moved)"]))
            t, values = t[same], values[same]
        conversion = ("x, y, z, vx, vy, vz (NED, m, m/s), NaN where the estimator marks them invalid; origin "
                      f"ref_lat {where[0]:.7f} deg, ref_lon {where[1]:.7f} deg, ref_alt {where[2]:.3f} m above MSL")
    yield RawStream("reference", instance, t, values, "m, m, m, m/s, m/s, m/s", f"{name}@{field}", conversion,
                    required=0, note=note)


def _attitude(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    names = [f"q[{i}]" for i in range(4)]
    if not all(n in data for n in names):
        return
    w, x, y, z = _columns(data, names).T
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf samples are dropped afterwards
        roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    field, t, note = _sample_time(data)
    yield RawStream("attitude", instance, t, np.column_stack([roll, pitch, yaw]), "rad", f"{name}@{field}",
               "quaternion q[0..3] (w, x, y, z) -> roll, pitch, yaw (ZYX Euler)", note=note)


_CURRENT_UNKNOWN = -1.0  # battery_status.current_a when the battery has no current sensor


def _current(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    """battery_status: the battery's current draw ``current_a`` (A), its -1 (unknown) dropped."""
    if "current_a" not in data:
        return
    field, t, note = _sample_time(data)
    values = _columns(data, ["current_a"])
    unknown = values[:, 0] == _CURRENT_UNKNOWN
    if unknown.all():
        return  # no current sensor at all: no stream
    if unknown.any():
        note = "; ".join(filter(None, [note, f"dropped {int(unknown.sum())} of {len(t)} samples with current_a -1 "
                                       "(unknown)"]))
    yield RawStream("current", instance, t[~unknown], values[~unknown], "A", f"{name}.current_a@{field}",
                    note=note)


_UTC_MIN_US = 946_684_800_000_000  # 2000-01-01 in µs: earlier time_utc_usec is not a real date


def utc_start(data_list) -> tuple[float, float, str] | None:
    """(UTC unix s, boot s, topic) of the first GPS sample with ``time_utc_usec`` set: the
    lowest ``multi_id`` of ``vehicle_gps_position``, else of ``sensor_gps``; None when none has it."""
    for topic in ("vehicle_gps_position", "sensor_gps"):
        for d in sorted((d for d in data_list if d.name == topic), key=lambda d: d.multi_id):
            if "time_utc_usec" not in d.data or "timestamp" not in d.data:
                continue
            utc = np.asarray(d.data["time_utc_usec"]).astype(np.int64)
            ok = utc > _UTC_MIN_US
            if ok.any():
                i = int(np.argmax(ok))
                return float(utc[i]) * 1e-6, float(d.data["timestamp"][i]) * 1e-6, f"{topic}[{d.multi_id}]"
    return None


def _candidates(name: str, instance: int, data: dict[str, np.ndarray]) -> Iterator[RawStream]:
    if name == "sensor_combined":
        yield from _combined(name, instance, data)
    elif name == "sensor_accel":
        yield from _xyz(name, instance, data, "accel", "m/s^2")
    elif name == "sensor_gyro":
        yield from _xyz(name, instance, data, "gyro", "rad/s")
    elif name == "sensor_mag":
        yield from _xyz(name, instance, data, "mag", "gauss")
    elif name == "vehicle_magnetometer":
        mag = _vector(data, "magnetometer_ga")
        if mag is not None:
            field, t, note = _sample_time(data)
            yield RawStream("mag", instance, t, mag[1], "gauss", f"{name}@{field}", note=note)
    elif name in ("sensor_baro", "vehicle_air_data"):
        yield from _baro(name, instance, data)
    elif name == "distance_sensor":
        yield from _range(name, instance, data)
    elif name in ("vehicle_gps_position", "sensor_gps"):
        yield from _gps(name, instance, data)
    elif name == "vehicle_attitude":
        yield from _attitude(name, instance, data)
    elif name == "vehicle_local_position":
        yield from _reference(name, instance, data)
    elif name == "battery_status":
        yield from _current(name, instance, data)


class _GuardedFile:
    """The file as pyulog reads it, kept from going round in circles on damaged data.

    pyulog 1.x, meeting a corrupt header in the definitions section, seeks back ``2 + size`` bytes
    to advance by one byte; after a short read at the end of the file that moves it backwards, to
    the same place, for ever. Its byte-by-byte recovery elsewhere can also re-read one stretch many
    times. So a backward seek that repeats one made from the end of the file, or that brings the
    bytes read again past a budget (16 times the file), goes to the end of the file instead: pyulog
    then finishes with what it has parsed. ``stopped_at`` says where that happened. ``read`` and
    ``tell`` are the file's own (C) methods, so pyulog runs at its usual speed.
    """

    def __init__(self, path: Path) -> None:
        self._handle = open(path, "rb")
        self.read, self.tell, self.close = self._handle.read, self._handle.tell, self._handle.close
        self.size = path.stat().st_size
        self.stopped_at: int | None = None
        self._reread_left = 16 * self.size + (32 << 20)
        self._from_end: set[int] = set()

    def seek(self, offset: int, whence: int = 0) -> int:
        here = self._handle.tell()
        target = offset if whence == 0 else here + offset if whence == 1 else self.size + offset
        if target < here and self.stopped_at is None:
            self._reread_left -= here - target
            looping = here >= self.size and target in self._from_end
            if here >= self.size:
                self._from_end.add(target)
            if looping or self._reread_left < 0:
                self.stopped_at = target
        if self.stopped_at is not None:
            return self._handle.seek(0, io.SEEK_END)
        return self._handle.seek(offset, whence)


def _parse(path: Path) -> tuple[Any, int | None]:
    """The pyulog.ULog of ``path`` and where pyulog had to stop (None: it read it all).

    pyulog's printed warnings are kept out of our output.
    """
    import pyulog
    from pyulog.core import ULogException

    printed = io.StringIO()
    try:
        guarded = _GuardedFile(path)
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror or exc})", hint="check the file's permissions") from None
    try:
        with contextlib.redirect_stdout(printed):
            return pyulog.ULog(guarded, list(TOPICS)), guarded.stopped_at
    except ULogException as exc:
        raise InputError(path, f"not a readable PX4 ULog ({exc})", hint=_HINT) from None
    except MemoryError:
        raise InputError(path, "is too large to read into memory", hint="free memory or read the log on a larger machine") from None
    except Exception as exc:  # pyulog raises struct.error, ValueError, ... on damaged files
        raise InputError(path, f"cannot be parsed as a PX4 ULog ({type(exc).__name__}: {exc})", hint=_HINT) from None
    finally:
        guarded.close()


def read_ulog(path: Path) -> Dataset:
    """Read the sensor streams of a PX4 ULog (see the module docstring for topics and units).

    Raises InputError when the file is not a ULog, cannot be parsed, or holds none of the topics.
    A damaged file is read as far as pyulog can recover it, and that is noted.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file", hint="check the path of the .ulg")
    ulog, stopped_at = _parse(path)
    notes: list[str] = []
    if stopped_at is not None:
        notes.append(f"{path}: pyulog could not get past damaged data near byte {stopped_at}; the rest of the file "
                     "was not read")
    streams: list[Stream] = []
    order = {name: i for i, name in enumerate(TOPICS)}
    for data in sorted(ulog.data_list, key=lambda d: (order.get(d.name, len(order)), d.multi_id)):
        try:
            with np.errstate(all="ignore"):  # damaged values (NaN, inf) are dropped in readers.raw.clean, and noted
                raws = list(_candidates(data.name, int(data.multi_id), data.data))
        except (KeyError, ValueError, TypeError) as exc:
            notes.append(f"{path}: topic {data.name}[{data.multi_id}] has an unexpected layout ({exc}); skipped")
            continue
        for raw in raws:
            stream = clean(path, raw, notes)
            if stream is not None:
                streams.append(stream)
    sensors = {"accel": 0, "gyro": 1, "mag": 2, "baro": 3, "range": 4, "gps": 5, "gps_vel": 6, "attitude": 7,
               "reference": 8, "current": 9}
    streams.sort(key=lambda s: (sensors.get(s.sensor, 99), s.instance))  # stable: topic order kept

    if ulog.file_corruption:
        notes.append(f"{path}: the file is damaged in places; pyulog skipped what it could not parse")
    dropouts = list(ulog.dropouts)
    if dropouts:
        total_ms = sum(int(d.duration) for d in dropouts)
        notes.append(f"{path}: the logger dropped data {len(dropouts)} time(s), {total_ms} ms in all "
                     "(SD card too slow or too many topics)")
    if not streams:
        if ulog.file_corruption or stopped_at is not None:
            raise InputError(path, "is damaged: pyulog recovered no sensor data from it", hint=_HINT)
        found = ", ".join(sorted({f"{d.name}[{d.multi_id}]" for d in ulog.data_list})) or "none of them"
        raise InputError(path, f"holds no sensor data (looked for {', '.join(TOPICS)}; found {found})",
                         hint="log the sensor topics (SDLOG_PROFILE: default or high rate / sensor comparison)")
    dataset = Dataset(streams=streams, inputs=[InputFile.of(path, FORMAT)], notes=notes)
    meta = dataset.__dict__.setdefault("metadata", {})  # until Dataset has a ``metadata`` field
    meta.update({
        "format": FORMAT,
        "dropped": len(dropouts),
        "parameters": dict(ulog.initial_parameters),
        "changed_parameters": [(int(t) * 1e-6, k, v) for t, k, v in ulog.changed_parameters],
        "info": {k: v for k, v in ulog.msg_info_dict.items() if isinstance(v, (str, int, float))},
        "body_frame": "FRD",
    })
    local = next((d for d in sorted(ulog.data_list, key=lambda d: d.multi_id) if d.name == "vehicle_local_position"), None)
    where = origin(local.data) if local is not None else None
    if where is not None:
        meta["reference_origin"] = where
    utc = utc_start(ulog.data_list)
    if utc is not None:
        meta["utc_start_unix"], meta["utc_start_boot_s"], meta["utc_start_source"] = utc[0], utc[1], f"{utc[2]}.time_utc_usec"
    return dataset


def read(path: Path, options: Any = None) -> Dataset:
    return read_ulog(Path(path))
