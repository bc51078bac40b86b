"""Shared test helpers: numerical derivatives, simulated sessions, the packaged paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parent.parent
XSENS_ACC = DATA / "xsens" / "xsens_acc.mat.gz"
XSENS_GYRO = DATA / "xsens" / "xsens_gyro.mat.gz"
XSENS_FACTORY = DATA / "xsens" / "factory_calibration.yaml"
XSENS_GRAVITY = 9.81744


def numerical_jacobian(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of f: R^n -> R^m, step scaled to each component."""
    x = np.asarray(x, float)
    cols = []
    for i in range(len(x)):
        step = h * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += step
        xm[i] -= step
        cols.append((f(xp) - f(xm)) / (2.0 * step))
    return np.column_stack(cols)


def damage(data: bytes, rng, op: int) -> bytes:
    """``data`` damaged one of four ways (``op`` 0-3): bytes flipped, cut off, deleted, inserted."""
    data = bytearray(data)
    at = rng.randrange(len(data))
    if op == 0:
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(len(data))] = rng.randrange(256)
    elif op == 1:
        data = data[:at]
    elif op == 2:
        del data[at : at + rng.randint(1, 200)]
    else:
        data[at:at] = rng.randbytes(rng.randint(1, 50))
    return bytes(data)


# `calibgraph simulate flight` switches that leave the aiding sensors out: an IMU + GPS flight
NO_AIDING = [f"{name}.enabled=false" for name in ("baro", "range", "laser", "mag")]
