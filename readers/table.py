"""Numeric tables: whitespace or comma separated, optional header, ``#`` comments, optionally gzipped.

Column layouts (time in seconds):

- 4 columns ``t x y z``: one sensor, named by the input (``--input accel=FILE``);
- 7 columns ``t ax ay az gx gy gz``: accelerometer and gyroscope;
- 6 columns ``ax ay az gx gy gz`` or 3 columns ``x y z``: no time; samples are taken as evenly
  spaced at ``rate_hz``, which must then be given for 6 columns; without it a 3-column table's
  "time" is the row number (enough for calibrations that need no time, like the magnetometer's).

A header line (the first non-comment line, not numeric) names the columns, and they are read by
name in any order: ``t``/``time``/``timestamp``; ``ax ay az`` (``acc_x``, ``accel_x``, ...);
``gx gy gz`` (``gyro_x``, ``wx``, ``omega_x``, ...); ``mx my mz`` (``mag_x``, ...) or plain ``x y
z``; a unit after the name (``ax[m/s^2]``, ``gx (rad/s)``) is allowed. A header that cannot be
mapped is an error naming its columns; only a table without a header falls back to the order
above. A ``# ...`` comment line is a comment, not a header.

Values are kept as recorded (units ``as recorded``): a pipeline that needs SI works out the
scale from the data and states it.
"""

from __future__ import annotations

import gzip
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibgraph.dataset import Dataset, InputFile, Stream
from calibgraph.errors import InputError

_SPLIT = re.compile(r"[,;\s]+")
_TIME_NAMES = {"t", "time", "timestamp", "stamp", "sec", "secs", "seconds", "time_s", "t_s"}
_PREFIXES = {
    "accel": {"a", "acc", "accel", "accelerometer", "linear_acceleration", "la"},
    "gyro": {"g", "gyr", "gyro", "gyroscope", "w", "omega", "angular_velocity", "av", "rate"},
    "mag": {"m", "mag", "magnetometer", "magnetic_field", "b"},
}
_SPELLINGS = "t (or time, timestamp), ax ay az (acc_x ...), gx gy gz (gyro_x, wx ...), mx my mz (mag_x ...) or x y z"


def _role(token: str) -> tuple[str | None, str] | None:
    """A header token's (sensor or None for a plain axis, axis 't'/'x'/'y'/'z'), or None."""
    name = re.sub(r"[\[(].*$", "", token.strip().lower())  # a unit after the name: ax[m/s^2], gx (rad/s)
    name = re.sub(r"[^a-z0-9_]", "", name).strip("_")
    if name in _TIME_NAMES:
        return None, "t"
    m = re.fullmatch(r"([a-z_]*?)_?([xyz])", name)
    if m is None:
        return None
    prefix, axis = m.group(1).rstrip("_"), m.group(2)
    if not prefix:
        return None, axis
    sensor = next((sensor for sensor, names in _PREFIXES.items() if prefix in names), None)
    return (sensor, axis) if sensor else None


def _by_header(path: Path, header: list[str], ncols: int, named: str | None) -> tuple[list[int], str | None]:
    """The column order (canonical: t, then accel x y z and gyro x y z, or one sensor's x y z) the
    header says, and the one sensor it names (None: plain x y z)."""
    if len(header) != ncols:
        raise InputError(path, f"the header names {len(header)} columns ({' '.join(header)}), the rows have {ncols}",
                         hint="fix the header, or remove it for the default order")
    roles = [_role(t) for t in header]
    unknown = [t for t, r in zip(header, roles) if r is None]
    if unknown:
        raise InputError(path, f"header column{'s' if len(unknown) > 1 else ''} {', '.join(repr(u) for u in unknown)} "
                         f"not understood (header: {' '.join(header)})", hint=f"name the columns {_SPELLINGS}")
    where = {}
    for i, role in enumerate(roles):
        if role in where:
            raise InputError(path, f"the header names {header[where[role]]!r} and {header[i]!r}: the same column twice",
                             hint=f"name the columns {_SPELLINGS}")
        where[role] = i
    order = [where[(None, "t")]] if (None, "t") in where else []
    sensors = sorted({r[0] for r in roles if r[1] != "t"}, key=lambda x: (x is None, x or ""))
    if set(sensors) == {"accel", "gyro"} and ncols - len(order) == 6:
        order += [where.get(("accel", a), -1) for a in "xyz"] + [where.get(("gyro", a), -1) for a in "xyz"]
        sensor = None
    elif len(sensors) == 1 and ncols - len(order) == 3:
        sensor = sensors[0]
        order += [where.get((sensor, a), -1) for a in "xyz"]
        if sensor is not None and named is not None and sensor != named:
            raise InputError(path, f"the header names {sensor} columns ({' '.join(header)}) but the input says {named}=",
                             hint=f"pass it as --input {sensor}={path}, or fix the header")
    else:
        raise InputError(path, f"the header ({' '.join(header)}) does not name one sensor's x y z or the "
                         "accelerometer's and the gyroscope's", hint=f"name the columns {_SPELLINGS}")
    if -1 in order or ((None, "t") not in where and ncols in (4, 7)):
        raise InputError(path, f"the header ({' '.join(header)}) misses an axis or the time column",
                         hint=f"name the columns {_SPELLINGS}")
    return order, sensor


@dataclass(frozen=True)
class TableOptions:
    """What the config says about reading inputs (every reader gets these; each takes its part)."""

    sensor: str | None = None  # for 4- and 3-column tables; other readers keep only that sensor
    time_scale: float = 1.0  # multiply the time column by this to get seconds
    rate_hz: float | None = None  # for tables without a time column
    topics: tuple[str, ...] | None = None  # ROS bags: read these topics (None: every supported one)
    table_sensor: str | None = None  # a one-sensor table without a named sensor is this one's (the pipeline's)
    sensors: tuple[str, ...] = ("accel", "gyro", "mag")  # what the pipeline takes, for the hint


def _open_text(path: Path):
    with open(path, "rb") as probe:
        gzipped = probe.read(2) == b"\x1f\x8b"
    if gzipped:
        return gzip.open(path, "rt", encoding="utf-8", errors="replace")
    return open(path, encoding="utf-8", errors="replace")


def _is_number(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def _fast_parse(path: Path) -> tuple[list[str] | None, np.ndarray] | None:
    """The whole table through numpy's C parser, or None where anything is unusual (the line by
    line reader then finds and names the problem)."""
    try:
        with _open_text(path) as handle:
            text = handle.read()
    except (OSError, EOFError, gzip.BadGzipFile):
        return None
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.split("#", 1)[0].strip()), None)
    if first is None:
        return None
    head = lines[first].split("#", 1)[0].strip()
    tokens = [t for t in _SPLIT.split(head) if t]
    header = None if all(_is_number(t) for t in tokens) else tokens
    skip = first + (1 if header else 0)
    sample = next((line for line in lines[skip:] if line.split("#", 1)[0].strip()), "")
    delimiter = "," if "," in sample else ";" if ";" in sample else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": the slow path says it better
            data = np.loadtxt(lines[skip:], comments="#", delimiter=delimiter, ndmin=2, dtype=float)
    except ValueError:
        return None
    if data.size == 0:
        return None
    return header, data


def _clean(data: np.ndarray) -> bool:
    """A table with nothing to report: a known layout, finite values, increasing time."""
    if data.shape[1] not in (3, 4, 6, 7) or not np.isfinite(data).all():
        return False
    return data.shape[1] not in (4, 7) or bool(np.all(np.diff(data[:, 0]) > 0))


def _read_rows(path: Path) -> tuple[list[str] | None, list[int], list[list[str]]]:
    """Header (or None), the line numbers of data rows, and their tokens."""
    header: list[str] | None = None
    numbers: list[int] = []
    rows: list[list[str]] = []
    try:
        with _open_text(path) as handle:
            for number, line in enumerate(handle, start=1):
                text = line.split("#", 1)[0].strip()
                if not text:
                    continue
                tokens = [t for t in _SPLIT.split(text) if t]
                if not rows and header is None and not all(_is_number(t) for t in tokens):
                    header = tokens
                    continue
                numbers.append(number)
                rows.append(tokens)
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise InputError(path, f"cannot be read ({exc})", hint="check that the file is complete") from None
    return header, numbers, rows


def _column_names(ncols: int, sensor: str | None) -> list[str]:
    if ncols == 7:
        return ["t", "ax", "ay", "az", "gx", "gy", "gz"]
    if ncols == 6:
        return ["ax", "ay", "az", "gx", "gy", "gz"]
    if ncols == 4:
        return ["t", "x", "y", "z"]
    return ["x", "y", "z"]


def read_table(path: Path, options: TableOptions = TableOptions()) -> Dataset:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    fast = _fast_parse(path)
    if fast is not None and _clean(fast[1]):
        header, data = fast
        return _to_dataset(path, options, header, data, None)
    header, numbers, rows = _read_rows(path)
    if not rows:
        raise InputError(path, "has no data rows", hint="expected numeric columns 't x y z' or 't ax ay az gx gy gz'")
    ncols = len(rows[0])
    if ncols not in (3, 4, 6, 7):
        raise InputError(
            path,
            f"line {numbers[0]} has {ncols} columns",
            hint="expected 4 (t x y z), 7 (t ax ay az gx gy gz), 6 (no time) or 3 (x y z, no time)",
        )
    for number, tokens in zip(numbers, rows):
        if len(tokens) != ncols:
            raise InputError(
                path, f"line {number} has {len(tokens)} columns where the first data line has {ncols}",
                hint="fix or remove that line",
            )
    names = _column_names(ncols, options.sensor)
    try:
        data = np.array([float(tok) for tokens in rows for tok in tokens]).reshape(len(rows), ncols)
    except ValueError:
        for number, tokens in zip(numbers, rows):
            for name, tok in zip(names, tokens):
                if not _is_number(tok):
                    raise InputError(path, f"line {number} has '{tok}', not a number", field=name) from None
        raise
    return _to_dataset(path, options, header, data, numbers)


def _to_dataset(path: Path, options: TableOptions, header: list[str] | None, data: np.ndarray,
                numbers: list[int] | None) -> Dataset:
    """Streams of a parsed table; ``numbers`` are the file's line numbers of the rows (for messages)."""
    ncols = data.shape[1]
    names = _column_names(ncols, options.sensor)
    header_sensor = None
    if header is not None:  # the columns by name, in any order
        order, header_sensor = _by_header(path, header, ncols, options.sensor)
        data = data[:, order]
        names = [header[i] for i in order]
    if numbers is None:  # the fast path: clean data, so no message below needs the file's line numbers
        numbers = list(range(1, len(data) + 1))
    bad = ~np.isfinite(data)
    notes: list[str] = []
    if bad.any():  # a recoverable fault (a driver's NaN between updates): dropped with a count
        row, col = np.argwhere(bad)[0]
        rows = bad.any(axis=1)
        first = f"line {numbers[row]} has {data[row, col]} (NaN or infinite)"
        if 2 * int(rows.sum()) > len(data):
            raise InputError(path, f"{first}; {int(rows.sum())} of {len(data)} rows do, more than half", field=names[col],
                             hint="remove those rows or fill them before calibrating")
        notes.append(f"{path}: dropped {int(rows.sum())} of {len(data)} rows with a NaN or infinite value (the first: "
                     f"{first} in column {names[col]})")
        data = data[~rows]
        numbers = [n for n, b in zip(numbers, rows) if not b]

    has_time = ncols in (4, 7)
    if has_time:
        t = data[:, 0] * options.time_scale
        values = data[:, 1:]
        steps = np.diff(t)
        if len(steps) and np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise InputError(
                path, f"time does not increase at line {numbers[i + 1]} (t = {t[i + 1]:.9g} s after {t[i]:.9g} s)",
                field="t", hint="sort the rows by time and remove duplicated samples",
            )
        if len(steps):
            median = float(np.median(steps))
            if median > 0.5 or median < 1e-6:
                guess = "milliseconds" if 0.5 < median <= 500 else "microseconds" if median > 500 else "an unknown unit"
                raise InputError(
                    path, f"the median time step is {median:.6g}, which looks like {guess}, not seconds",
                    field="t", hint="give the time in seconds, or set input.time_scale (1e-3 for ms, 1e-6 for us)",
                )
    elif options.rate_hz is not None:
        t = np.arange(len(data)) / float(options.rate_hz)
        values = data
    elif ncols == 3:  # x y z samples without time (a magnetometer's, say): the row number stands in
        t = np.arange(len(data), dtype=float)
        values = data
    else:
        raise InputError(
            path, f"has {ncols} columns and no time column",
            hint="add a first column t in seconds, or set input.rate_hz to the sample rate",
        )

    source = f"{path.name} columns {' '.join(names)}" + (" (header: " + " ".join(header) + ")" if header else "")
    streams: list[Stream] = []
    if values.shape[1] == 6:
        streams.append(Stream("accel", 0, t, np.ascontiguousarray(values[:, :3]), "as recorded", source, path))
        streams.append(Stream("gyro", 0, t, np.ascontiguousarray(values[:, 3:]), "as recorded", source, path))
    else:
        sensor = options.sensor or header_sensor or options.table_sensor
        if sensor is None:
            takes = [x for x in options.sensors if x in ("accel", "gyro", "mag")] or list(options.sensors)
            raise InputError(
                path, f"has one sensor's columns ({' '.join(names)}) but no sensor was named",
                hint=f"name the sensor before the path, one of {', '.join(takes)}: --input {takes[0]}={path}",
            )
        streams.append(Stream(sensor, 0, t, np.ascontiguousarray(values), "as recorded", source, path))
    return Dataset(streams=streams, inputs=[InputFile.of(path, "table")], notes=notes)
