"""Readers: each turns one log or table format into a :class:`calibgraph.dataset.Dataset`.

:func:`read_input` picks the reader from the file's content and name.
"""

from __future__ import annotations

from pathlib import Path

from calibgraph.dataset import Dataset
from calibgraph.errors import InputError
from calibgraph.readers.table import TableOptions, read_table

__all__ = ["read_input", "TableOptions"]

_NOT_YET = {".ulg": "PX4 ULog", ".bin": "ArduPilot DataFlash", ".bag": "ROS 1 bag", ".mcap": "ROS 2 MCAP bag", ".db3": "ROS 2 bag"}


def read_input(path: str | Path, options: TableOptions = TableOptions()) -> Dataset:
    """Read one input file; ``options.sensor`` keeps only that sensor's streams where given."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file", hint="check the path given to --input")
    if path.is_dir():
        raise InputError(path, "is a folder, not a file", hint="name the log or table file itself")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty", hint="record again or pass the complete file")
    if path.suffix.lower() in _NOT_YET:
        raise InputError(path, f"{_NOT_YET[path.suffix.lower()]} logs are not read yet",
                         hint="convert to a table 't x y z' or a MAVLink tlog")
    from calibgraph.readers.tlog import looks_like_tlog, read_tlog

    if looks_like_tlog(path):
        dataset = read_tlog(path)
        if options.sensor is not None:
            dataset.streams = [s for s in dataset.streams if s.sensor == options.sensor]
            if not dataset.streams:
                raise InputError(path, f"holds no {options.sensor} stream")
        return dataset
    return read_table(path, options)
