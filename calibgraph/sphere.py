"""Coverage of the sphere of directions: how much of it a set of unit vectors visits.

A Fibonacci grid puts ``n`` points almost evenly on the unit sphere; each one stands for the cell
of directions nearer to it than to any other (cells of about ``4 pi / n`` steradians). The share
of cells that hold at least one sample measures coverage independently of how many samples sit
in the well-visited places. The six body axes are checked separately, as cones of a half angle,
so that a refusal can say which directions are missing and how to turn the vehicle to see them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
_AXIS_VECTORS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)

# How to bring the field onto each body axis (FRD: x forward, y right, z down). At mid latitudes
# the field points north and steeply down, so body +z sees it with the vehicle level.
ADVICE = {
    "+x": "nose down",
    "-x": "nose up",
    "+y": "right side down",
    "-y": "left side down",
    "+z": "level, upright",
    "-z": "upside down",
}


def fibonacci_grid(n: int) -> np.ndarray:
    """``n`` nearly evenly spaced unit vectors (n, 3): the golden-angle spiral."""
    if n < 1:
        raise ValueError("a grid needs at least one cell")
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


def cells_of(u: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Index of the grid cell (nearest grid point) of each unit vector in ``u`` (N, 3)."""
    return np.argmax(np.asarray(u, float) @ grid.T, axis=1)


@dataclass(frozen=True)
class Coverage:
    share: float  # share of the grid's cells holding at least one sample
    cells: int
    counts: np.ndarray  # samples per cell
    axis_angle_deg: dict[str, float]  # per body axis: angle to the nearest sample

    def missing(self, cone_deg: float) -> list[str]:
        """The body axes with no sample within ``cone_deg``."""
        return [a for a in AXES if self.axis_angle_deg[a] > cone_deg]

    def describe(self) -> dict:
        return {"share": round(self.share, 4), "cells": self.cells,
                "axis_angle_deg": {a: round(v, 2) for a, v in self.axis_angle_deg.items()}}


def coverage(u: np.ndarray, cells: int = 200, max_samples: int = 2000) -> Coverage:
    """How much of the sphere the unit vectors ``u`` (N, 3) cover.

    The cells are counted over at most ``max_samples`` of them (every k-th: consecutive samples of
    a turning sensor are close anyway); the axis angles over all of them.
    """
    u = np.asarray(u, float)
    grid = fibonacci_grid(cells)
    step = max(1, -(-len(u) // max_samples))
    counts = np.bincount(cells_of(u[::step], grid), minlength=cells)
    cos = np.clip(np.max(u @ _AXIS_VECTORS.T, axis=0), -1.0, 1.0)
    angles = np.degrees(np.arccos(cos))
    return Coverage(float(np.count_nonzero(counts)) / cells, cells, counts,
                    {a: float(v) for a, v in zip(AXES, angles)})


def missing_text(axes: list[str], cone_deg: float) -> str:
    """'no samples within 30° of body -z (upside down) or +x (nose down)'."""
    parts = [f"{a} ({ADVICE[a]})" for a in axes]
    return f"no samples within {cone_deg:g}° of body " + ", ".join(parts)


def pose_faces(directions: np.ndarray) -> np.ndarray:
    """For vectors (n x 3): the face of a cube each points through (0..5 for +x, -x, +y, -y,
    +z, -z): the axis of its largest component and that component's sign."""
    d = np.asarray(directions, float)
    axis = np.argmax(np.abs(d), axis=1)
    negative = d[np.arange(len(d)), axis] < 0
    return 2 * axis + negative
