"""One dataset of time-series streams, the form every reader produces and every pipeline takes.

Units inside are SI; a stream whose values are raw sensor output (ADC counts) says so in ``units``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from calibgraph.errors import InputError


@dataclass(frozen=True)
class InputFile:
    """A file that was read, with its content hash, so results say exactly what they came from.

    The hash is computed when first asked for (``calibgraph run`` asks right after reading;
    ``calibgraph inspect`` never does)."""

    path: Path
    format: str

    @classmethod
    def of(cls, path: Path, fmt: str) -> "InputFile":
        return cls(Path(path), fmt)

    @cached_property
    def sha256(self) -> str:
        digest = hashlib.sha256()
        with open(self.path, "rb") as handle:
            for chunk in iter(lambda: handle.read(1 << 20), b""):
                digest.update(chunk)
        return digest.hexdigest()


@dataclass(frozen=True)
class Stream:
    """Samples of one sensor instance: ``t`` (N,) seconds on the log's clock, ``values`` (N, k)."""

    sensor: str  # "accel", "gyro", "mag", ...
    instance: int
    t: np.ndarray
    values: np.ndarray
    units: str  # "m/s^2", "rad/s", "gauss", or "counts" for raw output
    source: str  # message or columns it came from
    path: Path
    conversion: str = "none"  # what the reader did to reach ``units``

    def __post_init__(self) -> None:
        if self.t.ndim != 1 or self.values.ndim != 2 or len(self.t) != len(self.values):
            raise ValueError(f"stream {self.sensor}: t (N,) and values (N, k) must agree")

    @property
    def count(self) -> int:
        return len(self.t)

    @property
    def rate_hz(self) -> float:
        steps = np.diff(self.t)
        steps = steps[steps > 0]  # rows sharing a time (raw GNSS: one per satellite) count once
        return float(1.0 / np.median(steps)) if len(steps) else 0.0

    def describe(self) -> dict:
        return {
            "sensor": self.sensor,
            "instance": self.instance,
            "source": self.source,
            "file": str(self.path),
            "count": self.count,
            "rate_hz": round(self.rate_hz, 3),
            "t_start": float(self.t[0]) if self.count else None,
            "t_end": float(self.t[-1]) if self.count else None,
            "units": self.units,
            "conversion": self.conversion,
        }


@dataclass
class Dataset:
    """Streams read from one or more input files of one recording (one clock)."""

    streams: list[Stream] = field(default_factory=list)
    inputs: list[InputFile] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    # Facts about the input that are not streams, set by readers: "format", "dropped" (packets or
    # records lost), "parameters" (the vehicle's own parameters, its calibration among them).
    metadata: dict[str, Any] = field(default_factory=dict)

    def extend(self, other: "Dataset") -> None:
        self.streams.extend(other.streams)
        self.inputs.extend(other.inputs)
        self.notes.extend(other.notes)
        for key, value in other.metadata.items():
            self.metadata.setdefault(key, value)

    def crop(self, start: float = 0.0, end: float | None = None) -> None:
        """Keep the samples from ``start`` to ``end`` seconds after the earliest sample of any
        stream (one clock per log), and note it; streams left empty are dropped."""
        if not self.streams or (start <= 0.0 and end is None):
            return
        t0 = min(float(s.t[0]) for s in self.streams if s.count)
        lo, hi = t0 + start, t0 + (end if end is not None else np.inf)
        kept = []
        for s in self.streams:
            keep = (s.t >= lo) & (s.t <= hi)
            if keep.any():
                kept.append(Stream(s.sensor, s.instance, s.t[keep], s.values[keep], s.units, s.source, s.path,
                                   s.conversion))
        self.streams = kept
        self.notes.append(f"kept {start:g} to {'the end' if end is None else f'{end:g} s'} s of the recording "
                          "(input.start, input.end)")

    def sensors(self) -> list[str]:
        return sorted({s.sensor for s in self.streams})

    def get(self, sensor: str, instance: int | None = None) -> Stream:
        """The stream of ``sensor`` (lowest instance unless one is named), or a clear error."""
        found = [s for s in self.streams if s.sensor == sensor and (instance is None or s.instance == instance)]
        if not found:
            files = ", ".join(str(f.path) for f in self.inputs) or "no input"
            have = ", ".join(f"{s.sensor}[{s.instance}] from {s.source}" for s in self.streams) or "no streams"
            raise InputError(
                files,
                f"no {sensor} data{'' if instance is None else f' of instance {instance}'} (found: {have})",
                hint=f"pass the {sensor} recording with --input {sensor}=PATH",
            )
        return min(found, key=lambda s: s.instance)
