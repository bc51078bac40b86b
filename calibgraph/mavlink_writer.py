"""Write MAVLink telemetry logs (``.tlog``) and ArduPilot DataFlash logs (``.bin``).

A tlog is a sequence of records, each an 8-byte big-endian UNIX timestamp in microseconds
followed by one packed MAVLink packet. Used by ``calibgraph simulate`` and by the tests.

A DataFlash log is a sequence of records ``A3 95 <type> <payload>``, the payload packed (little
endian, no padding) per the format of its type, which an earlier FMT record (type 128) defines:
see :func:`write_dataflash`. Used by the tests and the ingest benchmark (ArduPilot writes no
other kind of file we could ship).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

_INT16_MIN, _INT16_MAX = -32768, 32767
_G_PER_MG = 9.80665e-3  # m/s^2 per mG

IMU_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")


def new_mav(src_system: int = 1, src_component: int = 1) -> mavlink2.MAVLink:
    """A MAVLink 2 (common dialect) encoder whose packets say they come from ``src_system/src_component``."""
    return mavlink2.MAVLink(file=None, srcSystem=src_system, srcComponent=src_component)


def write_tlog(path: Path, records: Iterable[tuple[float, Any]], *, mav: mavlink2.MAVLink | None = None) -> int:
    """Write ``records`` of (UNIX time in seconds, pymavlink message) to ``path`` as a tlog.

    Each message is packed with ``mav`` (default: system 1, component 1); a message may also be
    given already packed as ``bytes``. The sequence number advances per packet, as on a real link.
    Returns the number of records written.
    """
    mav = mav or new_mav()
    count = 0
    with open(path, "wb") as handle:
        for unix_s, msg in records:
            packet = bytes(msg) if isinstance(msg, (bytes, bytearray)) else msg.pack(mav)
            if not isinstance(msg, (bytes, bytearray)):
                mav.seq = (mav.seq + 1) % 256
            handle.write(struct.pack(">Q", int(round(unix_s * 1e6))) + packet)
            count += 1
    return count


def _int16(values: np.ndarray) -> np.ndarray:
    """Round to the nearest integer and clip into int16, as firmware does before sending."""
    return np.clip(np.rint(values), _INT16_MIN, _INT16_MAX).astype(np.int64)


def imu_messages(
    mav: mavlink2.MAVLink,
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    *,
    message: str = "HIGHRES_IMU",
    mag: np.ndarray | None = None,
    instance: int = 0,
) -> list[Any]:
    """One IMU message per sample. ``t`` (N,) s since boot, ``accel``/``gyro``/``mag`` (N,3).

    HIGHRES_IMU takes SI values (m/s^2, rad/s, gauss) as float32; SCALED_IMU* take SI values and
    quantise them to int16 mG, mrad/s, mgauss; RAW_IMU takes values already in counts. ``instance``
    goes into the ``id`` field of HIGHRES_IMU and RAW_IMU.
    """
    t = np.asarray(t, dtype=np.float64)
    accel = np.asarray(accel, dtype=np.float64).reshape(len(t), 3)
    gyro = np.asarray(gyro, dtype=np.float64).reshape(len(t), 3)
    has_mag = mag is not None
    mag_v = np.zeros((len(t), 3)) if mag is None else np.asarray(mag, dtype=np.float64).reshape(len(t), 3)
    usec = np.rint(t * 1e6).astype(np.int64)
    out: list[Any] = []
    if message == "HIGHRES_IMU":
        updated = 0b111111 | (0b111000000 if has_mag else 0)
        for i in range(len(t)):
            a, g, m = accel[i].tolist(), gyro[i].tolist(), mag_v[i].tolist()
            out.append(mav.highres_imu_encode(int(usec[i]), *a, *g, *m, 0.0, 0.0, 0.0, 0.0, updated, instance))
    elif message in ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
        encode = getattr(mav, f"{message.lower()}_encode")
        ms = np.rint(t * 1e3).astype(np.int64)
        a_i, g_i, m_i = _int16(accel / _G_PER_MG), _int16(gyro * 1e3), _int16(mag_v * 1e3)
        for i in range(len(t)):
            out.append(encode(int(ms[i]), *a_i[i].tolist(), *g_i[i].tolist(), *m_i[i].tolist()))
    elif message == "RAW_IMU":
        a_i, g_i, m_i = _int16(accel), _int16(gyro), _int16(mag_v)
        for i in range(len(t)):
            out.append(mav.raw_imu_encode(int(usec[i]), *a_i[i].tolist(), *g_i[i].tolist(), *m_i[i].tolist(), instance))
    else:
        raise ValueError(f"message {message!r} is not an IMU message; use one of {', '.join(IMU_MESSAGES)}")
    return out


def imu_tlog(
    path: Path,
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    *,
    message: str = "HIGHRES_IMU",
    start_unix: float = 1.7e9,
    mag: np.ndarray | None = None,
    src_system: int = 1,
    src_component: int = 1,
    instance: int = 0,
) -> int:
    """Write a tlog with one ``message`` per IMU sample; ``t`` (N,) seconds since start.

    Each record's log timestamp is ``start_unix + t``. See :func:`imu_messages` for units.
    Returns the number of records written.
    """
    mav = new_mav(src_system, src_component)
    msgs = imu_messages(mav, t, accel, gyro, message=message, mag=mag, instance=instance)
    t = np.asarray(t, dtype=np.float64)
    return write_tlog(path, zip((start_unix + t).tolist(), msgs), mav=mav)


def highres_imu_own_clocks(path: Path, sensors: dict[str, tuple[np.ndarray, np.ndarray]], *,
                           start_unix: float = 1.7e9) -> int:
    """Write a tlog of HIGHRES_IMU with each sensor on its own clock: ``sensors`` maps ``accel``,
    ``gyro`` or ``mag`` to its ``(t (N,) s since start, values (N, 3) SI / gauss)``; each sample is
    a message with only that sensor's ``fields_updated`` bits (0-2 accel, 3-5 gyro, 6-8 mag), in time
    order (the given sensors' order on a tie). Returns the number of records written."""
    mav, zero = new_mav(), [0.0, 0.0, 0.0]
    slot = {"accel": 0, "gyro": 1, "mag": 2}
    records = []
    for name, (t, values) in sensors.items():
        for ti, v in zip(np.asarray(t, np.float64), np.asarray(values, np.float64)):
            fields = [zero, zero, zero]
            fields[slot[name]] = v.tolist()
            records.append((float(ti), mav.highres_imu_encode(int(round(ti * 1e6)), *fields[0], *fields[1], *fields[2],
                                                              0.0, 0.0, 0.0, 0.0, 0b111 << (3 * slot[name]), 0)))
    records.sort(key=lambda r: r[0])
    return write_tlog(path, [(start_unix + t, m) for t, m in records], mav=mav)


# --- ArduPilot DataFlash -----------------------------------------------------------------------

DF_HEAD = b"\xa3\x95"
DF_FMT_TYPE = 0x80
# Format characters (pymavlink DFReader.FORMAT_TO_STRUCT, ArduPilot AP_Logger/LogStructure.h): the
# struct code, and the multiplier a reader applies to the stored integer (None: stored as is).
DF_FORMAT_CHARS: dict[str, tuple[str, float | None]] = {
    "a": ("64s", None), "b": ("b", None), "B": ("B", None), "g": ("e", None), "h": ("h", None),
    "H": ("H", None), "i": ("i", None), "I": ("I", None), "f": ("f", None), "n": ("4s", None),
    "N": ("16s", None), "Z": ("64s", None), "c": ("h", 0.01), "C": ("H", 0.01), "e": ("i", 0.01),
    "E": ("I", 0.01), "L": ("i", 1e-7), "d": ("d", None), "M": ("b", None), "q": ("q", None),
    "Q": ("Q", None),
}
# Current ArduPilot definitions (LogStructure.h, AP_InertialSensor/LogStructure.h, AP_GPS, AP_Baro,
# AP_Compass, AP_NavEKF3): name -> (format, columns, unit ids, multiplier ids).
DATAFLASH_FORMATS: dict[str, tuple[str, str, str, str]] = {
    "PARM": ("QNff", "TimeUS,Name,Value,Default", "s---", "F---"),
    "IMU": ("QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz",
            "s#EEEooo--O--zz", "F-000000-----00"),
    "ACC": ("QBQfff", "TimeUS,I,SampleUS,AccX,AccY,AccZ", "s#sooo", "F-F000"),
    "GYR": ("QBQfff", "TimeUS,I,SampleUS,GyrX,GyrY,GyrZ", "s#sEEE", "F-F000"),
    "ISBH": ("QHBBHHQf", "TimeUS,N,type,instance,mul,smp_cnt,SampleUS,smp_rate", "s-----sz", "F-----F-"),
    "ISBD": ("QHHaaa", "TimeUS,N,seqno,x,y,z", "s--ooo", "F--???"),
    "MAG": ("QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S",
            "s#GGGGGGGGG-s", "F-CCCCCCCCC-F"),
    "BARO": ("QBffcfIffB", "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health", "s#mPOnsmO-", "F-00B0C?0-"),
    "GPS": ("QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
            "s#-s-S-DUmnhnh-", "F--C-0BGGB000--"),
    "GPA": ("QBCCCCfBIHfB", "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta,Und,cn0", "s#mmmnd-ssm-",
            "F-BBBB0-CC0-"),
    "RFND": ("QBCBB", "TimeUS,Instance,Dist,Stat,Orient", "s#m--", "F-B--"),
    "ATT": ("QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF", "sddddhhdd-",
            "FBBBBBBBB-"),
    "GRXH": ("QdHbBB", "TimeUS,rcvTime,week,leapS,numMeas,recStat", "", ""),
    "GRXS": ("QddfBBBHBBBBB", "TimeUS,prMes,cpMes,doMes,gnss,sv,freq,lock,cno,prD,cpD,doD,trk", "", ""),
    "XKF1": ("QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH", "s#ddhnnnnmmmkkkm",
             "F-BBB0000000BBBB"),
    "ORGN": ("QBLLe", "TimeUS,Type,Lat,Lng,Alt", "s#DUm", "F-GGB"),
}
# ArduPilot's UNIT and MULT tables (AP_Logger/LogStructure.h), the entries the formats above use.
DATAFLASH_UNITS = {"s": "s", "#": "instance", "-": "", "E": "rad/s", "o": "m/s/s", "O": "degC", "G": "Gauss",
                   "P": "Pa", "m": "m", "n": "m/s", "d": "deg", "h": "degheading", "D": "deglatitude",
                   "U": "deglongitude", "S": "satellites", "z": "Hz", "k": "deg/s"}
DATAFLASH_MULTS = {"-": 0.0, "?": 1.0, "0": 1.0, "A": 1e-1, "B": 1e-2, "C": 1e-3, "F": 1e-6, "G": 1e-7}


def _df_struct(fmt: str) -> struct.Struct:
    return struct.Struct("<" + "".join(DF_FORMAT_CHARS[c][0] for c in fmt))


def _df_text(value: Any, size: int) -> bytes:
    raw = value if isinstance(value, (bytes, bytearray)) else str(value).encode("ascii")
    return bytes(raw[:size]).ljust(size, b"\0")


class DataFlashWriter:
    """Writes records of named message types, each type's FMT (and FMTU) before its first record.

    ``formats`` maps a name to ``(format, columns, unit ids, multiplier ids)``; unit and multiplier
    ids may be "" (no FMTU record: a reader must then assume the units). Values are given in the
    units a reader reports: the writer divides by a format character's multiplier and rounds
    (``L`` takes degrees, ``c``/``C``/``e``/``E`` hundredths), ``a`` takes 32 int16 values, strings
    are padded with NULs.
    """

    def __init__(self, handle: Any, formats: dict[str, tuple[str, str, str, str]] | None = None,
                 *, units: bool = True) -> None:
        self.handle = handle
        self.formats = dict(DATAFLASH_FORMATS if formats is None else formats)
        self.units = units
        self.types: dict[str, int] = {}
        self.structs: dict[str, struct.Struct] = {}
        self.count = 0
        self._fmt = _df_struct("BBnNZ")
        self._raw(DF_FMT_TYPE, self._fmt.pack(DF_FMT_TYPE, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns"))
        if units:
            for name, spec in (("UNIT", ("QbZ", "TimeUS,Id,Label")), ("MULT", ("Qbd", "TimeUS,Id,Mult")),
                               ("FMTU", ("QBNN", "TimeUS,FmtType,UnitIds,MultIds"))):
                self.formats.setdefault(name, (*spec, "", ""))
            for uid, label in DATAFLASH_UNITS.items():
                self.write("UNIT", (0, ord(uid), label))
            for mid, mult in DATAFLASH_MULTS.items():
                self.write("MULT", (0, ord(mid), mult))

    def _raw(self, mtype: int, payload: bytes) -> None:
        self.handle.write(DF_HEAD + bytes((mtype,)) + payload)
        self.count += 1

    def _define(self, name: str) -> int:
        fmt, columns, unit_ids, mult_ids = self.formats[name]
        mtype = len(self.types) + 1 if len(self.types) + 1 < DF_FMT_TYPE else len(self.types) + 2
        packer = _df_struct(fmt)
        self.types[name], self.structs[name] = mtype, packer
        self._raw(DF_FMT_TYPE, self._fmt.pack(mtype, packer.size + 3, name.encode("ascii"), fmt.encode("ascii"),
                                              columns.encode("ascii")))
        if self.units and unit_ids and name not in ("UNIT", "MULT", "FMTU"):
            self.write("FMTU", (0, mtype, unit_ids, mult_ids))
        return mtype

    def write(self, name: str, values: Any) -> None:
        """One record of message type ``name`` with ``values`` in column order (see the class docstring)."""
        mtype = self.types.get(name)
        if mtype is None:
            mtype = self._define(name)
        fmt = self.formats[name][0]
        if len(values) != len(fmt):
            raise ValueError(f"{name} has {len(fmt)} columns ({self.formats[name][1]}); got {len(values)} values")
        packed: list[Any] = []
        for char, value in zip(fmt, values):
            code, mult = DF_FORMAT_CHARS[char]
            if char == "a":
                packed.append(struct.pack("<32h", *(list(value) + [0] * 32)[:32]))
            elif code.endswith("s"):
                packed.append(_df_text(value, int(code[:-1])))
            elif mult is not None:
                packed.append(int(round(float(value) / mult)))
            elif code in "fde":
                packed.append(float(value))
            else:
                packed.append(int(value))
        self._raw(mtype, self.structs[name].pack(*packed))


def write_dataflash(path: Path, messages: Iterable[tuple[str, Any]], *,
                    formats: dict[str, tuple[str, str, str, str]] | None = None, units: bool = True) -> int:
    """Write ``messages`` of (message name, values) to ``path`` as an ArduPilot DataFlash log.

    The formats default to :data:`DATAFLASH_FORMATS` (current ArduPilot); ``units=False`` leaves out
    the UNIT, MULT and FMTU records, as older firmware did. Returns the number of records written
    (FMT and unit records included). See :class:`DataFlashWriter` for how values are given.
    """
    with open(path, "wb") as handle:
        writer = DataFlashWriter(handle, formats, units=units)
        for name, values in messages:
            writer.write(name, values)
        return writer.count
