"""The segments an IMU preintegration integrates between keyframes, shared by the flight graph and
the camera–IMU graph (each chooses its own readings for a segment and its own GTSAM class).

A keyframe interval ``[t_k, t_k+1]`` is cut at every IMU stamp inside it, so each segment lies
within one sample interval and ends on the keyframes exactly; ``mid`` is each segment's midpoint,
where the graphs take the readings they integrate over it; each segment is one GTSAM
``integrateMeasurement`` step (Forster et al., "On-Manifold Preintegration for Real-Time
Visual-Inertial Odometry", IEEE T-RO 2017).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, TypeVar

import numpy as np

P = TypeVar("P")


@dataclass(frozen=True)
class Segments:
    bounds: np.ndarray  # (S+1,) the IMU stamps inside the keyframes' span and the keyframes, sorted
    mid: np.ndarray  # (S,) each segment's midpoint
    dt: np.ndarray  # (S,) each segment's length (s)
    cut: np.ndarray  # (K,) index in ``bounds`` of each keyframe: interval k is segments cut[k]:cut[k+1]


def segments(t: np.ndarray, keyframes: np.ndarray) -> Segments:
    """The segments between ``keyframes`` (sorted, seconds), cut at the IMU stamps ``t``."""
    bounds = np.unique(np.r_[t[(t > keyframes[0]) & (t < keyframes[-1])], keyframes])
    return Segments(bounds, 0.5 * (bounds[1:] + bounds[:-1]), np.diff(bounds), np.searchsorted(bounds, keyframes))


def per_interval(new: Callable[[], P], seg: Segments, acc: np.ndarray, gyr: np.ndarray) -> list[P]:
    """One preintegration per keyframe interval: ``new()`` (a GTSAM ``Preintegrated*Measurements``)
    fed each of its segments' specific force ``acc[s]``, rate ``gyr[s]`` and length."""
    pims = []
    for k in range(len(seg.cut) - 1):
        pim = new()
        for s in range(seg.cut[k], seg.cut[k + 1]):
            pim.integrateMeasurement(acc[s], gyr[s], seg.dt[s])
        pims.append(pim)
    return pims
