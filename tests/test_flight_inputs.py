"""Inputs of the flight pipeline: GPS times, velocities and accuracies, wheel odometry, the
autopilot's own estimate, the body frame of each format, and choosing among a sensor's streams."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import pyulog

from calibgraph.errors import InputError
from calibgraph.readers import ulog as ulog_reader
from calibgraph.readers.raw import RawStream, clean
from calibgraph.readers.ulog import _candidates, read_ulog
from helpers import DATA

FMUV5 = DATA / "px4" / "robologs_test_fmuv5.ulg"
FLIGHT = DATA / "px4" / "esc_status_log.ulg"


def _topic(**fields) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in fields.items()}


# -- ULog times ---------------------------------------------------------------------------------


def test_fmuv5_gps_times_are_the_publication_times() -> None:
    """This log's GPS topics have no timestamp_sample: their times are timestamp, and say so."""
    ds = read_ulog(FMUV5)
    ref = pyulog.ULog(str(FMUV5), ["vehicle_gps_position"]).get_dataset("vehicle_gps_position").data
    gps = next(s for s in ds.streams if s.sensor == "gps" and s.source.startswith("vehicle_gps_position"))
    assert gps.source == "vehicle_gps_position@timestamp"
    np.testing.assert_array_equal(gps.t, ref["timestamp"].astype(np.int64) * 1e-6)


def test_unset_timestamp_sample_falls_back_to_timestamp(monkeypatch) -> None:
    """PX4 v1.14 leaves timestamp_sample at 0 in the GPS topics: the whole topic then uses timestamp."""
    parse = ulog_reader._parse

    def zeroed(path):
        ulog, stopped = parse(path)
        for d in ulog.data_list:
            if d.name == "vehicle_gps_position":
                d.data["timestamp_sample"] = np.zeros(len(d.data["timestamp"]), dtype=np.uint64)
        return ulog, stopped

    monkeypatch.setattr(ulog_reader, "_parse", zeroed)
    ds = read_ulog(FMUV5)
    gps = next(s for s in ds.streams if s.sensor == "gps" and s.source.startswith("vehicle_gps_position"))
    assert gps.count == 19 and gps.source == "vehicle_gps_position@timestamp"
    assert np.all(np.diff(gps.t) > 0) and gps.t[0] == pytest.approx(3.237874)
    assert any("timestamp_sample is 0 (unset) in 19 of 19 samples" in n for n in ds.notes)


def test_a_few_unset_sample_times_take_their_timestamp() -> None:
    data = _topic(timestamp=np.array([1000, 2000, 3000, 4000], dtype=np.uint64),
                  timestamp_sample=np.array([990, 0, 2990, 3990], dtype=np.uint64),
                  current_distance=np.array([1.0, 1.1, 1.2, 1.3], dtype=np.float32))
    (raw,) = _candidates("distance_sensor", 0, data)
    assert raw.source == "distance_sensor@timestamp_sample"
    np.testing.assert_array_equal(raw.t_us, [990, 2000, 2990, 3990])
    assert "timestamp_sample is 0 (unset) in 1 of 4 samples" in raw.note


# -- cleaning -----------------------------------------------------------------------------------


def _raw(t_us, values, **kw) -> RawStream:
    return RawStream("gps", 0, np.asarray(t_us, dtype=np.int64), np.asarray(values, dtype=np.float64), "deg, deg, m",
                     "vehicle_gps_position@timestamp_sample", **kw)


def test_most_of_a_stream_with_times_not_increasing_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "log.ulg"
    raw = _raw([0, 0, 0, 0, 0, 100, 200], np.ones((7, 3)))
    with pytest.raises(InputError) as info:
        clean(path, raw, [])
    text = str(info.value)
    assert text.startswith(f"{path}: gps[0] from vehicle_gps_position@timestamp_sample: ")
    assert "the time of 4 of 7 samples does not increase" in text and "split the log at the reboot" in text


def test_a_few_times_not_increasing_are_a_note(tmp_path: Path) -> None:
    notes: list[str] = []
    stream = clean(tmp_path / "log.ulg", _raw([0, 100, 100, 200, 50, 300, 400], np.ones((7, 3))), notes)
    assert stream.count == 5
    assert notes == [f"{tmp_path / 'log.ulg'}: gps[0] from vehicle_gps_position@timestamp_sample: dropped 2 of 7 "
                     "samples whose time did not increase (repeats of one sample, or the clock went back: a reboot)"]


def test_unknown_trailing_columns_do_not_drop_a_row(tmp_path: Path) -> None:
    values = np.array([[1.0, 2.0, np.nan], [1.0, np.nan, np.nan], [np.nan] * 3, [3.0, 4.0, 5.0]])
    notes: list[str] = []
    stream = clean(tmp_path / "x.bin", _raw([1, 2, 3, 4], values, required=2), notes)
    np.testing.assert_array_equal(stream.t, [1e-6, 4e-6])  # rows 1 and 2 lack a required column
    assert "dropped 2 of 4 samples with a NaN" in notes[0]
    anything = clean(tmp_path / "x.bin", _raw([1, 2, 3, 4], values, required=0), [])
    assert anything.count == 3  # only the row with no value at all is dropped
