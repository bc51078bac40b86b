"""2D laser scan over flat ground: one ray–plane row a beam."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph.factors.barometer import config_slot, rows, sigmas
from calibgraph.factors.gps_position import Slot
from calibgraph.factors.range_finder import RangeFinderFactor
from calibgraph.factors.registry import Binding


def beam_directions(angles, R_scanner) -> np.ndarray:
    """The beams' unit directions in the body (M, 3): ``R_s [cos ψ_j, sin ψ_j, 0]``."""
    psi = rows(angles)
    local = np.column_stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)])
    return np.ascontiguousarray(local @ np.asarray(R_scanner, dtype=float).T)


def lecture_height(angles, ranges, psi_max: float) -> float:
    """The lecture's averaged laser height ``(1/M') Σ d_j cos ψ_j`` over the ``M'`` beams with
    ``|ψ_j| <= psi_max`` (``ψ`` from the beam along the scanner's x axis, mounted pointing
    down). Its model compares this with ``-p_z / (cos θ cos φ)``, a
    :class:`~calibgraph.factors.range_finder.RangeFinderFactor` with ``u = e_z``."""
    psi, d = rows(angles), rows(ranges)
    keep = np.abs(psi) <= psi_max
    if not keep.any():
        raise ValueError(f"no beam within |psi| <= {psi_max}")
    return float(np.mean(d[keep] * np.cos(psi[keep])))


class LaserScanFactor(RangeFinderFactor):
    """Laser scan, one row a beam: ``e_j = (z_g - s_z(τ)) / (R(τ) u_j)_z - d_j``, ``u_j = R_s [cos ψ_j, sin ψ_j, 0]``.

    A 2D laser scanner sweeps beams at angles ``ψ_j`` in its own x-y plane. The scanner frame is
    defined so that ``ψ = 0`` is its x axis, the beam pointing straight down when it is mounted
    looking down (``R_s e_x = e_z``, ``R_s`` the scanner-to-body rotation, data): the beam's
    direction is ``[cos ψ_j, sin ψ_j, 0]`` in the scanner frame and ``u_j = R_s [cos ψ_j,
    sin ψ_j, 0]`` in the body. Each beam is a ray–plane row of
    :class:`~calibgraph.factors.range_finder.RangeFinderFactor` (the same C++ kernel,
    ``cpp/src/height.cpp``) with the sensor at ``s = p(τ) + R(τ) r`` and the ground plane at NED
    ``z = z_g``; all beams of a scan share one stamp, ``τ = (t_s - t_k) - δt``.

    The lecture averages the near-vertical beams instead, ``d̄ = (1/M') Σ_{|ψ_j| <= ψ_max} d_j cos ψ_j``
    (:func:`lecture_height`), and compares ``d̄`` with ``-p_z / (cos θ cos φ)``: exact when the
    vehicle is level or tilts about an axis in the scan plane, biased when it tilts across it
    (roll ``φ`` about the normal of a scan plane gives ``d_j cos ψ_j = h cos ψ_j / cos(ψ_j - φ)``,
    whose mean is not ``h / cos φ``). This per-beam model has no such bias. Beams with
    ``(R(τ) u_j)_z < 0.05`` are zero rows.
    """

    name = "laser_scan"

    def __init__(self, pose: int, velocity: int, lever_arm: Slot, ground: Slot, time_offset: Slot, tau0: float, angles,
                 ranges, R_scanner, omega, f, gravity: float, noise: gtsam.noiseModel.Base):
        self.angles = rows(angles)
        self.R_scanner = np.asarray(R_scanner, dtype=float).reshape(3, 3)
        m = len(self.angles)
        super().__init__(pose, velocity, lever_arm, ground, time_offset, np.full(m, float(tau0)), rows(ranges, m),
                         beam_directions(self.angles, self.R_scanner), omega, f, gravity, noise)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "LaserScanFactor":
        slot = config_slot(bindings, params)
        angles = rows(params["angles"])
        return cls(bindings["pose"].key, bindings["velocity"].key, slot("lever_arm", np.zeros(3)),
                   slot("ground", [0.0]), slot("time_offset", [0.0]), float(params.get("tau0", 0.0)), angles,
                   params["ranges"], params.get("R_scanner", [[0, 0, -1], [0, 1, 0], [1, 0, 0]]),
                   params.get("omega", np.zeros(3)), params.get("f", [0, 0, -9.80665]),
                   params.get("gravity", 9.80665), sigmas(params, len(angles)))
