"""Candidate streams as readers collect them, and the one cleaning step they all go through."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibgraph.dataset import Stream
from calibgraph.errors import InputError


@dataclass
class RawStream:
    """One candidate stream: times in µs and values, before cleaning."""

    sensor: str
    instance: int
    t_us: np.ndarray
    values: np.ndarray
    units: str
    source: str
    conversion: str = "none"
    ordered: bool = True  # False: rows may share a time (raw GNSS epochs); keep them all
    # Leading columns that must be finite for a row to be kept (None: all); the others may be NaN
    # ("not known", e.g. a GPS fix without an accuracy). A row needs at least one finite value.
    required: int | None = None
    note: str = ""  # what the reader has to say about the stream, added to the notes by clean()


def clean(path: Path, raw: RawStream, notes: list[str]) -> Stream | None:
    """Drop samples with a non-finite value (in the ``required`` columns) or a time that does not
    increase, noting how many; None if none is left.

    For ``ordered=False`` streams (raw GNSS: one row per satellite, an epoch's rows share a time)
    equal times are kept. Raises InputError when more than half of a stream's samples have a time
    that does not increase: its times are not usable, and dropping most of them would hide that.
    """
    values = raw.values.reshape(len(raw.t_us), -1)
    t = np.asarray(raw.t_us, dtype=np.float64)
    checked = values if raw.required is None else values[:, : raw.required]
    finite = np.isfinite(checked).all(axis=1) & np.isfinite(t)
    if raw.required is not None:
        finite &= np.isfinite(values).any(axis=1)
    keep = finite.copy()
    if len(t) > 1:
        prior = np.maximum.accumulate(np.where(finite, t, -np.inf))[:-1]
        keep[1:] &= (t[1:] > prior) if raw.ordered else (t[1:] >= prior)
    label = f"{raw.sensor}[{raw.instance}] from {raw.source}"
    if raw.note:
        notes.append(f"{path}: {label}: {raw.note}")
    if (~finite).any():
        notes.append(f"{path}: {label}: dropped {int((~finite).sum())} of {len(t)} samples with a NaN or infinite value")
    back = int((finite & ~keep).sum())
    if back and 2 * back > len(t):
        raise InputError(path, f"{label}: the time of {back} of {len(t)} samples does not increase, so most of the "
                         "stream would be dropped (its time field is unset or repeats, or the clock went back)",
                         hint="if the vehicle rebooted during the log, split the log at the reboot; if the file is "
                              "damaged, use an undamaged copy")
    if back:
        notes.append(f"{path}: {label}: dropped {back} of {len(t)} samples whose time did not increase "
                     "(repeats of one sample, or the clock went back: a reboot)")
    if not keep.any():
        return None
    return Stream(raw.sensor, raw.instance, t[keep] * 1e-6, np.ascontiguousarray(values[keep], dtype=np.float64),
                  raw.units, raw.source, path, raw.conversion)
