"""Static-interval detection (Tedaldi, Pretto, Menegatti, ICRA 2014, Sec. IV-A).

A sample is static when the norm of the per-axis variance over a centred window is below
``multiplier x`` that norm over the initial still period. The windowed pass is C++ (O(N)).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calibgraph import _core
from calibgraph.dataset import Stream
from calibgraph.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StaticIntervals:
    """Static intervals as sample index ranges ``[start, end)``."""

    starts: np.ndarray
    ends: np.ndarray
    multiplier: float
    threshold: float
    too_short: tuple[tuple[float, float], ...] = ()  # (t_start, duration) of still runs dropped as too short

    def __len__(self) -> int:
        return len(self.starts)

    def lengths(self) -> np.ndarray:
        return self.ends - self.starts

    def means(self, values: np.ndarray) -> np.ndarray:
        """Mean reading of each interval (len x 3), from prefix sums."""
        cum = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values - values[0], axis=0)])
        return (cum[self.ends] - cum[self.starts]) / self.lengths()[:, None] + values[0]

    def central(self, count: int | None) -> list[np.ndarray]:
        """Indices of at most ``count`` central samples of each interval (all when None)."""
        out = []
        for start, end in zip(self.starts, self.ends):
            if count is not None and end - start > count:
                start = start + (end - start - count) // 2
                end = start + count
            out.append(np.arange(start, end))
        return out


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start (inclusive) and end (exclusive) indices of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


@dataclass(frozen=True)
class StaticDetector:
    t: np.ndarray
    statistic: np.ndarray  # per sample: || per-axis variance over the window ||
    base: float  # the statistic over the whole initial still period
    init_end: int  # first sample after the initial still period
    half_window: int

    @classmethod
    def from_stream(cls, stream: Stream, init_duration: float, window: float) -> "StaticDetector":
        t, x = stream.t, np.ascontiguousarray(stream.values, dtype=float)
        if stream.count < 10:
            raise InputError(stream.path, f"only {stream.count} {stream.sensor} samples", hint="pass a complete recording")
        dt = float(np.median(np.diff(t)))
        half = max(1, int(round(window / dt / 2.0)))
        init_end = int(np.searchsorted(t, t[0] + init_duration))
        if init_end < 2 * half + 1:
            raise InputError(
                stream.path,
                f"the initial still period static.init_duration = {init_duration:g} s holds {init_end} samples, "
                f"fewer than one detection window (static.window = {window:g} s, {2 * half + 1} samples)",
                field="static.init_duration", hint="record a still period of 10-50 s first and set static.init_duration to it",
            )
        if t[-1] - t[0] - init_duration < 5.0:
            raise InputError(
                stream.path,
                f"the recording lasts {t[-1] - t[0]:.1f} s, hardly more than its initial still period ({init_duration:g} s)",
                hint="record the multi-pose session after the still period, or lower static.init_duration",
            )
        init = x[:init_end]
        base = float(np.linalg.norm(init.var(axis=0, ddof=1)))
        statistic = _core.windowed_variance_norm(x, half)
        inner = statistic[half : init_end - half]
        if base <= 0.0:
            raise InputError(stream.path, "the initial still period has zero variance (a constant or stuck signal)",
                             hint="check that the sensor was recording")
        # A still start has windows like the whole period; motion in it inflates the whole-period
        # variance far above the typical window's.
        if np.median(inner) < base / 25.0:
            raise InputError(
                stream.path,
                f"the first {init_duration:g} s are not still (their variance is {base / np.median(inner):.0f}x "
                "that of a typical window in them)",
                field="static.init_duration", hint="set static.init_duration to the still period at the start of the recording",
            )
        quiet = float(np.percentile(statistic, 5))
        if np.median(inner) > 10.0 * quiet:
            # moving all through the "still" period: its windows are as busy as its whole
            raise InputError(
                stream.path,
                f"the first {init_duration:g} s are not still (their windows vary {np.median(inner) / quiet:.0f}x more "
                "than the quietest stretches of the recording)",
                field="static.init_duration", hint="set static.init_duration to the still period at the start of the recording",
            )
        return cls(t, statistic, base, init_end, half)

    def intervals(self, multiplier: float, min_duration: float) -> StaticIntervals:
        threshold = multiplier * self.base
        starts, ends = runs(self.statistic < threshold)
        durations = self.t[np.maximum(ends - 1, starts)] - self.t[starts]
        keep = durations >= min_duration
        # runs of at least a quarter window that were still too short to be a pose
        short = ~keep & (ends - starts >= max(3, self.half_window // 2))
        dropped = tuple((float(self.t[s] - self.t[0]), float(d)) for s, d in zip(starts[short], durations[short]))
        return StaticIntervals(starts[keep], ends[keep], multiplier, threshold, dropped)
