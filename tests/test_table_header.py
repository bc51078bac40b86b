"""Tables whose header names the columns: read by name in any order; a header that cannot be
mapped is an error naming its columns (issue: a file headed t,gx,gy,gz,ax,ay,az was read as
accelerometer columns first)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calibgraph.errors import InputError
from calibgraph.readers import TableOptions, read_input


def _write(path: Path, header: str, data: np.ndarray, sep: str = ",") -> Path:
    path.write_text(header + "\n" + "\n".join(sep.join(f"{v:.6g}" for v in row) for row in data) + "\n")
    return path


def test_gyro_first_header_is_read_by_name(tmp_path):
    t = np.arange(100) * 0.01
    gyro = np.column_stack([np.full(100, 0.1), np.full(100, 0.2), np.full(100, 0.3)])
    accel = np.column_stack([np.zeros(100), np.zeros(100), np.full(100, -9.81)])
    path = _write(tmp_path / "imu.csv", "t,gx,gy,gz,ax,ay,az", np.column_stack([t, gyro, accel]))
    ds = read_input(path)
    by = {s.sensor: s for s in ds.streams}
    np.testing.assert_allclose(by["accel"].values, accel)
    np.testing.assert_allclose(by["gyro"].values, gyro)


@pytest.mark.parametrize("header, sensor", [("time mx my mz", "mag"), ("timestamp acc_x[m/s^2] acc_y acc_z", "accel"),
                                             ("t gyro_z gyro_y gyro_x", "gyro")])
def test_a_one_sensor_header_names_its_sensor(tmp_path, header, sensor):
    t = np.arange(50) * 0.02
    xyz = np.column_stack([np.full(50, 1.0), np.full(50, 2.0), np.full(50, 3.0)])
    path = _write(tmp_path / "one.txt", header, np.column_stack([t, xyz]), sep=" ")
    (stream,) = read_input(path).streams
    assert stream.sensor == sensor
    want = xyz[:, ::-1] if "gyro_z gyro_y" in header else xyz  # columns given z y x come back x y z
    np.testing.assert_allclose(stream.values, want)


def test_a_header_that_cannot_be_mapped_is_an_error(tmp_path):
    data = np.column_stack([np.arange(10) * 0.1, np.ones((10, 3))])
    with pytest.raises(InputError) as err:
        read_input(_write(tmp_path / "odd.csv", "t,foo,bar,z", data))
    assert "'foo', 'bar'" in str(err.value) and "not understood" in str(err.value)
    with pytest.raises(InputError, match="the header names mag columns .* but the input says accel="):
        read_input(_write(tmp_path / "mag.csv", "t,mx,my,mz", data), TableOptions(sensor="accel"))
    with pytest.raises(InputError, match="the same column twice"):
        read_input(_write(tmp_path / "twice.csv", "t,x,x,z", data))


def test_a_headerless_table_keeps_the_documented_order(tmp_path):
    data = np.column_stack([np.arange(10) * 0.1, np.ones((10, 3)), 2 * np.ones((10, 3))])
    path = tmp_path / "plain.txt"
    np.savetxt(path, data, header="gx gy gz first would be a comment here")  # '# ...': a comment
    by = {s.sensor: s for s in read_input(path).streams}
    np.testing.assert_allclose(by["accel"].values, 1.0) and np.testing.assert_allclose(by["gyro"].values, 2.0)
