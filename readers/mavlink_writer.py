"""Write MAVLink telemetry logs (``.tlog``), the format a ground station records.

A tlog is a sequence of records, each an 8-byte big-endian UNIX timestamp in microseconds
followed by one packed MAVLink packet. Used by ``calibgraph simulate`` and by the tests.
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
