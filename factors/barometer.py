"""Barometric height, batched: the samples between two keyframes against the carried state."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.factors.gps_position import Slot, _custom
from calibgraph.factors.registry import Binding, Factor, Variable


def config_slot(bindings: Mapping[str, Binding], params: Mapping[str, Any]):
    """``slot(role, default)``: the role's graph variable if bound, else held at ``params[role]``
    (or ``default``)."""
    def slot(role: str, default) -> Slot:
        b = bindings.get(role)
        return Slot.of(b.key, b.value) if b is not None else Slot.of(None, params.get(role, default))

    return slot


def rows(a, n: int | None = None) -> np.ndarray:
    """A contiguous float vector (of length ``n``, a scalar broadcast)."""
    a = np.atleast_1d(np.asarray(a, dtype=float))
    return np.ascontiguousarray(a if n is None else np.broadcast_to(a, (n,)), dtype=float)


def sigmas(params: Mapping[str, Any], n: int) -> gtsam.noiseModel.Base:
    """A diagonal noise model of ``n`` rows from ``params["sigma"]`` (a scalar or one a row)."""
    return gtsam.noiseModel.Diagonal.Sigmas(rows(params["sigma"], n).copy())


class BarometerFactor(Factor):
    """Barometric height: ``e_i = -p_z(τ_i) + b - h_i``, ``τ_i = (t_i - t_k) - δt``, one row a sample.

    The lecture's barometer model ``d_baro = -p_z + b_baro + n`` (height up, NED ``p_z`` down,
    relative to a reference pressure: ``b`` absorbs the reference and the weather's drift). One
    factor holds the ``n`` samples around keyframe ``k``: a sample stamped ``t_i`` measures at
    true time ``t_i - δt`` (``δt`` the barometer's latency, estimated or held), at
    ``τ_i = τ0_i - δt`` from the keyframe, where the state is carried with the keyframe's rate
    ``ω`` and specific force ``f`` (body, bias-corrected, data):

        R(τ) = R Exp(ω τ),   p(τ) = p + v τ + ½ τ² (R f + g e_z)   (NED, g along +z)

    GTSAM's ``BarometricFactor`` (``gtsam/navigation/BarometricFactor.cpp``) is
    ``e = t_z + b - heightOut(P)``: ``t_z`` the pose translation's z taken as height *up*,
    ``heightOut`` the NASA standard atmosphere ``(288.08 (P/101.29)^(1/5.256) - 288.14) / -0.00649``
    of the pressure ``P`` in kPa, ``b`` a scalar (double) bias of the same sign as ours. With
    ``h = heightOut(P)``, ``τ = 0``, ``n = 1`` the two coincide for the pose expressed in a z-up
    world, ``t_z = -p_z`` (the NED pose premultiplied by ``diag(1, -1, -1)``); given our NED pose
    unchanged, GTSAM's factor would read depth for height. Bias and time offset may each be a
    variable or held. Error and Jacobians in C++ (``cpp/src/height.cpp``), exact for the model.
    """

    name = "barometer"
    variables = (
        Variable("pose", "Pose3", "body pose (FRD in NED) at the keyframe"),
        Variable("velocity", "Vector3", "body velocity in NED at the keyframe"),
        Variable("bias", "Vector1", "barometer height bias b, m (optional)"),
        Variable("time_offset", "Vector1", "barometer latency δt, s (optional)"),
    )

    def __init__(self, pose: int, velocity: int, bias: Slot, time_offset: Slot, tau0, height, omega, f,
                 gravity: float, noise: gtsam.noiseModel.Base):
        self.pose, self.velocity = pose, velocity
        self.bias, self.time_offset = bias, time_offset
        self.tau0 = rows(tau0)
        self.height = rows(height, len(self.tau0))
        self.omega, self.f = rows(omega, 3), rows(f, 3)
        self.gravity = float(gravity)
        self.noise = noise

    def evaluate(self, values: gtsam.Values) -> np.ndarray:
        """The C++ output (n, 12): error, then d/dpose, d/dv, d/db, d/dδt."""
        return _core.baro_height(
            values.atPose3(self.pose).matrix(), np.ascontiguousarray(values.atVector(self.velocity)),
            float(self.bias.read(values)[0]), float(self.time_offset.read(values)[0]), self.omega, self.f,
            self.gravity, self.tau0, self.height)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        return _custom(self.noise, self.pose, self.velocity,
                       [(self.bias, slice(10, 11)), (self.time_offset, slice(11, 12))], self.evaluate)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "BarometerFactor":
        slot = config_slot(bindings, params)
        tau0 = rows(params.get("tau0", 0.0))
        height = rows(params["height"])
        tau0 = rows(tau0, len(height))
        return cls(bindings["pose"].key, bindings["velocity"].key, slot("bias", [0.0]), slot("time_offset", [0.0]),
                   tau0, height, params.get("omega", np.zeros(3)), params.get("f", [0, 0, -9.80665]),
                   params.get("gravity", 9.80665), sigmas(params, len(height)))
