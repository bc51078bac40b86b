"""PX4 ULogs: real logs in tests/data/px4 read by readers.ulog, checked against pyulog itself."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import pyulog

from calibgraph.errors import InputError
from calibgraph.readers import read_input
from calibgraph.readers.ulog import _candidates, read_ulog, sniff

PX4 = Path(__file__).resolve().parent / "data" / "px4"
SAMPLE = PX4 / "pyulog_sample_auav_x21.ulg"
FMUV5 = PX4 / "robologs_test_fmuv5.ulg"
FLIGHT = PX4 / "esc_status_log.ulg"


def _pyulog(path: Path, topic: str, instance: int = 0) -> dict[str, np.ndarray]:
    return pyulog.ULog(str(path), [topic]).get_dataset(topic, instance).data


def _stream(ds, sensor: str, source_prefix: str, instance: int = 0):
    found = [s for s in ds.streams if s.sensor == sensor and s.instance == instance and s.source.startswith(source_prefix)]
    assert len(found) == 1, [(s.sensor, s.instance, s.source) for s in ds.streams]
    return found[0]


@pytest.fixture(scope="module")
def sample():
    return read_ulog(SAMPLE)


@pytest.fixture(scope="module")
def fmuv5():
    return read_ulog(FMUV5)


@pytest.fixture(scope="module")
def flight():
    return read_ulog(FLIGHT)


def test_sample_sensor_combined_matches_pyulog(sample) -> None:
    ref = _pyulog(SAMPLE, "sensor_combined")
    t_ref = ref["timestamp"].astype(np.int64)
    assert len(t_ref) == 17070
    accel, gyro = sample.get("accel"), sample.get("gyro")
    assert accel.source.startswith("sensor_combined") and gyro.source == "sensor_combined.gyro_rad@timestamp"
    assert accel.count == gyro.count == 17070
    np.testing.assert_array_equal(gyro.t, t_ref * 1e-6)
    np.testing.assert_array_equal(accel.t, (t_ref + ref["accelerometer_timestamp_relative"]) * 1e-6)
    np.testing.assert_array_equal(accel.values[:, 2], ref["accelerometer_m_s2[2]"].astype(np.float64))
    np.testing.assert_array_equal(gyro.values[:, 0], ref["gyro_rad[0]"].astype(np.float64))
    assert gyro.rate_hz == pytest.approx(1e6 / np.median(np.diff(t_ref)))  # 250 Hz nominal
    assert (gyro.count - 1) / (gyro.t[-1] - gyro.t[0]) == pytest.approx(248, abs=1)  # with its dropouts
    assert (accel.units, gyro.units) == ("m/s^2", "rad/s")


def test_sample_values_are_si(sample) -> None:
    accel, mag = sample.get("accel"), sample.get("mag")
    assert np.median(np.linalg.norm(accel.values, axis=1)) == pytest.approx(9.8, abs=0.3)
    assert np.median(np.linalg.norm(mag.values, axis=1)) == pytest.approx(0.48, abs=0.03)
    assert mag.units == "gauss"


def test_sample_mag_repeats_dropped(sample) -> None:
    ref = _pyulog(SAMPLE, "sensor_combined")
    t_mag = ref["timestamp"].astype(np.int64) + ref["magnetometer_timestamp_relative"]
    mag = sample.get("mag")
    assert mag.count == len(np.unique(t_mag)) == 6759  # one sample per new magnetometer reading
    assert np.all(np.diff(mag.t) > 0)
    assert not any("mag" in n for n in sample.notes)  # repeats are the topic's design, not a fault


def test_sample_parameters_and_dropouts(sample) -> None:
    ref = pyulog.ULog(str(SAMPLE), [])
    params = sample.metadata["parameters"]
    assert len(params) == len(ref.initial_parameters) == 493
    assert params["CAL_ACC0_XOFF"] == ref.initial_parameters["CAL_ACC0_XOFF"]
    assert params["CAL_ACC0_ZSCALE"] == pytest.approx(0.98784, abs=1e-5)
    assert sample.metadata["dropped"] == len(ref.dropouts) == 4
    assert any("dropped data 4 time(s), 119 ms" in n for n in sample.notes)
    assert sample.inputs[0].format == "ulog"
    assert sample.inputs[0].sha256 == "81952e6059bc095717e7911c010e07f85749d6b04d332a5ffc51575a3fd0a558"


def test_fmuv5_instances_kept_apart(fmuv5) -> None:
    for sensor, topic in (("accel", "sensor_accel"), ("gyro", "sensor_gyro"), ("mag", "sensor_mag")):
        streams = [s for s in fmuv5.streams if s.sensor == sensor and s.source.startswith(topic)]
        assert [s.instance for s in streams] == [0, 1]
        for s in streams:
            ref = _pyulog(FMUV5, topic, s.instance)
            assert s.source == f"{topic}@timestamp_sample"
            np.testing.assert_array_equal(s.t, ref["timestamp_sample"].astype(np.int64) * 1e-6)
            np.testing.assert_array_equal(s.values[:, 0], ref["x"].astype(np.float64))
    a0, a1 = (_stream(fmuv5, "accel", "sensor_accel", i) for i in (0, 1))
    assert not np.array_equal(a0.values, a1.values)
    assert _stream(fmuv5, "accel", "sensor_combined").count == 1737
    assert fmuv5.get("accel").source.startswith("sensor_combined")  # the primary, full-rate IMU first


def test_fmuv5_baro_hpa_converted(fmuv5) -> None:
    baro = _stream(fmuv5, "baro", "sensor_baro")
    ref = _pyulog(FMUV5, "sensor_baro")
    np.testing.assert_allclose(baro.values[:, 0], ref["pressure"].astype(np.float64) * 100.0)
    assert baro.units == "Pa, degC" and "hPa × 100 -> Pa" in baro.conversion
    np.testing.assert_array_equal(baro.values[:, 1], ref["temperature"].astype(np.float64))
    air = _stream(fmuv5, "baro", "vehicle_air_data")
    assert air.conversion == "none"
    assert np.median(air.values[:, 0]) == pytest.approx(np.median(baro.values[:, 0]), abs=10.0)  # same sensor, Pa


def test_fmuv5_gps(fmuv5) -> None:
    gps = _stream(fmuv5, "gps", "vehicle_gps_position")
    ref = _pyulog(FMUV5, "vehicle_gps_position")
    assert gps.count == len(ref["timestamp"]) == 19 and gps.units == "deg, deg, m, m, m"  # + eph, epv
    np.testing.assert_allclose(gps.values[:, 0], ref["lat"] * 1e-7)
    np.testing.assert_allclose(gps.values[:, 2], ref["alt"] * 1e-3)
    assert gps.values[0, :2] == pytest.approx([31.7534189, 119.9146501])
    assert [s.instance for s in fmuv5.streams if s.sensor == "gps"] == [0, 0]  # two topics, same receiver


def test_flight_range_and_gps(flight) -> None:
    rng = flight.get("range")
    ref = _pyulog(FLIGHT, "distance_sensor")
    assert rng.count == len(ref["timestamp"]) == 361 and rng.units == "m"
    assert rng.rate_hz == pytest.approx(1e6 / np.median(np.diff(ref["timestamp"].astype(np.int64))))
    assert rng.values.min() == pytest.approx(0.44) and rng.values.max() == pytest.approx(12.71)
    gps = flight.get("gps")
    assert gps.count == 179 and gps.values[0, :3] == pytest.approx([47.3565765, 8.5189121, 428.924])
    baro = flight.get("baro")
    assert baro.source == "vehicle_air_data.baro_pressure_pa@timestamp" and 97_000 < baro.values[0, 0] < 99_000
    att = flight.get("attitude")
    assert att.units == "rad" and np.all(np.abs(att.values) <= np.pi + 1e-9)
    assert flight.metadata["dropped"] == 0 and flight.notes == []


def test_flight_battery_current_and_utc_date(flight) -> None:
    """battery_status.current_a (A) as the ``current`` stream; vehicle_gps_position's first
    time_utc_usec as the log's date: 2019-05-13."""
    import datetime as dt

    cur = flight.get("current")
    ref = _pyulog(FLIGHT, "battery_status")
    assert cur.source == "battery_status.current_a@timestamp" and cur.units == "A" and cur.values.shape == (73, 1)
    np.testing.assert_array_equal(cur.t, ref["timestamp"].astype(np.int64) * 1e-6)
    np.testing.assert_array_equal(cur.values[:, 0], ref["current_a"].astype(np.float64))
    assert 26.0 < cur.values.min() and cur.values.max() < 74.0  # a multicopter in the air draws tens of amperes
    gps = _pyulog(FLIGHT, "vehicle_gps_position")
    assert flight.metadata["utc_start_unix"] == int(gps["time_utc_usec"][0]) * 1e-6
    assert flight.metadata["utc_start_boot_s"] == int(gps["timestamp"][0]) * 1e-6
    assert flight.metadata["utc_start_source"] == "vehicle_gps_position[0].time_utc_usec"
    start = dt.datetime.fromtimestamp(flight.metadata["utc_start_unix"], tz=dt.timezone.utc)
    assert start.date() == dt.date(2019, 5, 13) and (start.hour, start.minute) == (14, 9)


def test_fmuv5_battery_current_and_utc_date(fmuv5) -> None:
    import datetime as dt

    cur = fmuv5.get("current")
    assert cur.count == 46 and cur.values[0, 0] == 0.0 and cur.values.max() == pytest.approx(12.1888, abs=1e-4)
    start = dt.datetime.fromtimestamp(fmuv5.metadata["utc_start_unix"], tz=dt.timezone.utc)
    assert start.date() == dt.date(2023, 10, 31)
    assert fmuv5.metadata["utc_start_source"] == "vehicle_gps_position[0].time_utc_usec"


def test_sample_without_gps_has_no_date(sample) -> None:
    assert "utc_start_unix" not in sample.metadata


def test_read_input_dispatches_and_filters() -> None:
    ds = read_input(FLIGHT)
    assert ds.inputs[0].format == "ulog"
    assert {s.sensor for s in ds.streams} == {"accel", "gyro", "mag", "baro", "range", "gps", "gps_vel", "attitude",
                                              "reference", "current"}


def test_sniff(tmp_path: Path) -> None:
    renamed = tmp_path / "log_no_suffix"
    renamed.write_bytes(FMUV5.read_bytes()[:4096])
    text = tmp_path / "imu.csv"
    text.write_text("0 1 2 3\n")
    assert sniff(SAMPLE) and sniff(renamed)
    assert not sniff(text) and not sniff(tmp_path / "missing.ulg") and not sniff(tmp_path)


def test_not_a_ulog(tmp_path: Path) -> None:
    fake = tmp_path / "fake.ulg"
    fake.write_text("this is not a log\n")
    with pytest.raises(InputError, match="not a readable PX4 ULog") as err:
        read_ulog(fake)
    assert str(fake) in str(err.value)
    with pytest.raises(InputError, match="no such file"):
        read_ulog(tmp_path / "missing.ulg")


def test_truncated_reads_what_is_sound(tmp_path: Path, capsys) -> None:
    data = FMUV5.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2])
    ds = read_ulog(cut)
    full = _pyulog(FMUV5, "sensor_combined")
    assert 0 < ds.get("accel").count < len(full["timestamp"])
    head = tmp_path / "head.ulg"
    head.write_bytes(data[:3000])  # inside the definitions: no data at all
    with pytest.raises(InputError, match="no sensor data") as err:
        read_ulog(head)
    assert str(head) in str(err.value)
    assert capsys.readouterr().out == ""  # pyulog's printed warnings are kept out of our output


def test_pyulog_kept_from_looping(tmp_path: Path) -> None:
    """A corrupt definitions header near the end sends pyulog 1.3 back and forth for ever (alone)."""
    header = b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 1000)
    # zeros (corrupt headers: pyulog advances byte by byte), then one claiming 65535 bytes past the end
    bad = tmp_path / "loop.ulg"
    bad.write_bytes(header + b"\x00" * 70_000 + b"\xff\xff\x01" + b"\x00" * 37)
    with pytest.raises(InputError, match="no sensor data"):
        read_ulog(bad)


def test_corrupt_middle_is_noted(tmp_path: Path, capsys) -> None:
    data = bytearray(FMUV5.read_bytes())
    rng = np.random.default_rng(1)
    for at in rng.integers(len(data) // 3, len(data), 40):
        data[at] ^= 0xFF
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(bytes(data))
    ds = read_ulog(bad)
    assert ds.get("accel").count > 100
    assert any("damaged" in n for n in ds.notes)
    assert capsys.readouterr().out == ""


def _topic(**fields) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in fields.items()}


def test_newer_px4_gps_fields_and_fix() -> None:
    data = _topic(timestamp=np.array([1, 2, 3], dtype=np.uint64) * 200_000,
                  timestamp_sample=np.array([1, 2, 3], dtype=np.uint64) * 200_000 - 50,
                  latitude_deg=[47.1, 47.2, 47.3], longitude_deg=[8.1, 8.2, 8.3], altitude_msl_m=[400.5, 401.0, 402.0],
                  fix_type=np.array([1, 3, 3], dtype=np.uint8))
    (raw,) = _candidates("sensor_gps", 0, data)
    assert raw.source == "sensor_gps@timestamp_sample" and raw.conversion == "none"
    np.testing.assert_array_equal(raw.values, [[47.2, 8.2, 401.0], [47.3, 8.3, 402.0]])  # no fix dropped
    np.testing.assert_array_equal(raw.t_us, [399_950, 599_950])


def test_distance_sensor_out_of_range_dropped_and_orientation_named() -> None:
    data = _topic(timestamp=np.arange(1, 7, dtype=np.uint64) * 50_000,
                  current_distance=np.array([0.5, 25.01, 3.0, 0.04, 12.0, 24.99], np.float32),
                  min_distance=np.full(6, 0.05, np.float32), max_distance=np.full(6, 25.0, np.float32),
                  orientation=np.full(6, 25, np.uint8))
    (raw,) = _candidates("distance_sensor", 0, data)
    np.testing.assert_allclose(raw.values[:, 0], np.float32([0.5, 3.0, 12.0, 24.99]))
    np.testing.assert_array_equal(raw.t_us, [50_000, 150_000, 250_000, 300_000])
    assert "dropped 2 of 6 readings outside [min_distance, max_distance] (out of range)" in raw.note
    assert "orientation 25 (DOWNWARD)" in raw.conversion and "max_distance 25 m" in raw.conversion


def test_distance_sensor_invalid_signal_dropped() -> None:
    """signal_quality 0 is the driver's "invalid" (-1 unknown, 100 best): dropped and counted, as the
    out-of-range readings are, each reading counted once."""
    data = _topic(timestamp=np.arange(1, 6, dtype=np.uint64) * 50_000,
                  current_distance=np.array([2.0, 2.1, 30.0, 2.2, 2.3], np.float32),
                  min_distance=np.full(5, 0.05, np.float32), max_distance=np.full(5, 25.0, np.float32),
                  signal_quality=np.array([100, 0, 0, -1, 90], np.int8))
    (raw,) = _candidates("distance_sensor", 0, data)
    np.testing.assert_allclose(raw.values[:, 0], np.float32([2.0, 2.2, 2.3]))
    assert "dropped 1 of 5 readings outside" in raw.note and "dropped 1 of 5 readings with signal_quality 0" in raw.note


def test_battery_current_unknown_dropped() -> None:
    """current_a -1: the battery monitor has no current sensor; such samples are dropped, counted;
    a topic that never knows its current gives no stream."""
    data = _topic(timestamp=np.arange(1, 6, dtype=np.uint64) * 100_000,
                  current_a=np.array([-1.0, 12.5, -1.0, 30.25, -0.5], np.float32))
    (raw,) = _candidates("battery_status", 1, data)
    assert raw.sensor == "current" and raw.instance == 1 and raw.units == "A"
    np.testing.assert_array_equal(raw.values[:, 0], [12.5, 30.25, -0.5])  # a negative current (charging) is kept
    np.testing.assert_array_equal(raw.t_us, [200_000, 400_000, 500_000])
    assert "dropped 2 of 5 samples with current_a -1 (unknown)" in raw.note
    assert list(_candidates("battery_status", 0, _topic(timestamp=np.arange(1, 3, dtype=np.uint64),
                                                        current_a=np.full(2, -1.0, np.float32)))) == []


def test_utc_start_skips_unset_times() -> None:
    from types import SimpleNamespace

    from calibgraph.readers.ulog import utc_start

    gps = SimpleNamespace(name="sensor_gps", multi_id=0, data=_topic(
        timestamp=np.array([10, 20, 30], np.uint64) * 1_000_000,
        time_utc_usec=np.array([0, 1_700_000_000_250_000, 1_700_000_010_250_000], np.uint64)))
    assert utc_start([gps]) == (1_700_000_000.25, 20.0, "sensor_gps[0]")
    gps.data["time_utc_usec"][:] = 0
    assert utc_start([gps]) is None


def test_baro_in_pascal_is_kept() -> None:
    data = _topic(timestamp=np.arange(1, 4, dtype=np.uint64), pressure=np.array([98000.0, 98001.0, 98002.0], np.float32),
                  temperature=np.array([20.0, 20.0, 20.5], np.float32))
    (raw,) = _candidates("sensor_baro", 1, data)
    assert raw.conversion == "none" and raw.instance == 1 and raw.units == "Pa, degC"
    np.testing.assert_array_equal(raw.values[:, 0], [98000.0, 98001.0, 98002.0])


def test_old_sensor_combined_layout() -> None:
    n = 4
    data = _topic(timestamp=np.arange(1, n + 1, dtype=np.uint64) * 4000, baro_pres_mbar=np.full(n, 1013.25, np.float32),
                  baro_temp_celcius=np.full(n, 21.0, np.float32), baro_timestamp_relative=np.zeros(n, np.int32),
                  **{f"gyro_rad_s[{i}]": np.zeros(n, np.float32) for i in range(3)},
                  **{f"accelerometer_m_s2[{i}]": np.full(n, 1.0, np.float32) for i in range(3)},
                  accelerometer_timestamp_relative=np.array([0, 0, 0x7FFFFFFF, 0], np.int32))
    raws = {r.sensor: r for r in _candidates("sensor_combined", 0, data)}
    assert set(raws) == {"gyro", "accel", "baro"}
    assert raws["gyro"].source == "sensor_combined.gyro_rad_s@timestamp"
    assert len(raws["accel"].t_us) == 3  # the sample marked invalid is left out
    np.testing.assert_allclose(raws["baro"].values[0], [101325.0, 21.0])


def test_attitude_from_quaternion() -> None:
    half = np.sqrt(0.5)
    data = _topic(timestamp=np.array([1, 2], dtype=np.uint64),
                  **{"q[0]": [1.0, half], "q[1]": [0.0, 0.0], "q[2]": [0.0, 0.0], "q[3]": [0.0, half]})
    (raw,) = _candidates("vehicle_attitude", 0, data)
    np.testing.assert_allclose(raw.values, [[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]], atol=1e-12)
