"""GPS position with antenna lever arm, time offset and a random-walk position bias."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.factors.registry import Binding, Factor, Variable


@dataclass(frozen=True)
class Slot:
    """A factor input that is either a graph variable (``key``) or held at ``value``."""

    key: int | None
    value: np.ndarray

    @classmethod
    def of(cls, key: int | None, value) -> "Slot":
        return cls(key, np.atleast_1d(np.asarray(value, dtype=float)).copy())

    def read(self, values: gtsam.Values) -> np.ndarray:
        return self.value if self.key is None else np.ascontiguousarray(values.atVector(self.key), dtype=float)


def measurement_data(z, omega, f, tau0: float, gravity: float, df=None) -> np.ndarray:
    """The constant part of one GPS factor: ``[z (3), ω (3), f (3), tau0, g, c (3)]`` with
    ``c = ω × f + ḟ`` (``df``: the specific force's rate of change in the body, measured; None:
    zero, a force fixed in the body as a multicopter's thrust)."""
    omega, f = np.asarray(omega, float), np.asarray(f, float)
    c = np.cross(omega, f) + (np.zeros(3) if df is None else np.asarray(df, float))
    return np.ascontiguousarray(np.r_[np.asarray(z, float), omega, f, float(tau0), float(gravity), c])


def config_parts(bindings: Mapping[str, Binding], params: Mapping[str, Any]):
    """What a GPS factor's config entry gives: a slot per optional role (its variable, or the
    value in ``params``), the measurement data and the noise model."""
    def slot(role: str, default) -> Slot:
        b = bindings.get(role)
        return Slot.of(b.key, b.value) if b is not None else Slot.of(None, params.get(role, default))

    data = measurement_data(params["z"], params.get("omega", np.zeros(3)), params.get("f", [0, 0, -9.80665]),
                            params.get("tau0", 0.0), params.get("gravity", 9.80665))
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.broadcast_to(np.asarray(params["sigma"], float), (3,)).copy())
    return slot, data, noise


def slot_factor(noise, fixed: list[tuple[int, slice]], optional: list[tuple["Slot", slice]], evaluate):
    """A CustomFactor on the ``fixed`` keys and each ``optional`` slot that is a variable, each with
    its columns of ``evaluate(values)``'s output (column 0: the error)."""
    keys_cols = list(fixed) + [(slot.key, cols) for slot, cols in optional if slot.key is not None]
    keys = [k for k, _ in keys_cols]
    cols = [c for _, c in keys_cols]

    def error(this, values, jacobians):
        out = evaluate(values)
        if jacobians is not None:
            for i, c in enumerate(cols):
                jacobians[i] = out[:, c]
        return out[:, 0].copy()

    return gtsam.CustomFactor(noise, keys, error)


def _custom(noise, pose: int, velocity: int, optional: list[tuple[Slot, slice]], evaluate):
    """A CustomFactor on the pose (columns 1-6 of the C++ output), the velocity (7-9) and each
    optional slot that is a variable, with its columns."""
    return slot_factor(noise, [(pose, slice(1, 7)), (velocity, slice(7, 10))], optional, evaluate)


class GpsPositionFactor(Factor):
    """GPS antenna position: ``e = p(τ) + R(τ) r + b - z``, ``τ = (t_s - t_k) - δt``.

    A fix stamped ``t_s`` on the log's clock measures the antenna at true time ``t_s - δt``
    (``δt`` the receiver's latency against the IMU clock, estimated; positive when the GPS is
    late), so the keyframe state at ``t_k`` is carried over ``τ`` with the rate ``ω`` and the
    specific force ``f`` the IMU measured there (body frame, bias-corrected):

        R(τ) = R Exp(ω τ),   p(τ) = p + v τ + ½ τ² (R f + g) + ⅙ τ³ R c,   g = [0, 0, g] (NED)

    with ``c = ω × f + ḟ`` the world acceleration's rate of change seen in the body, from the
    IMU around the keyframe (a multicopter's thrust turns with the body: holding the world
    acceleration fixed over ``τ`` would look like a vertical lever-arm error of ``-½ g τ²``)

    ``r`` is the antenna's lever arm in the body frame (FRD) and ``b`` the receiver's position
    bias (NED), a random walk ``ḃ = n_b`` held by between-factors on consecutive bias states.
    The lecture's model ``p_gps = p + b_p + n`` is the case ``r = 0``, ``δt = 0``; with
    ``b = 0`` and ``δt = 0`` it is GTSAM's ``GPSFactorArm`` (Farrell, "Aided Navigation: GPS
    with High Rate Sensors", 2008, ch. 8). Lever arm, time offset and bias may each be a
    variable or held at a value. Error and Jacobians in C++ (``cpp/src/gps_arm.cpp``); the
    Jacobians are exact for the model, with ``ω`` and ``f`` as data.
    """

    name = "gps_position"
    variables = (
        Variable("pose", "Pose3", "body pose (FRD in NED) at the keyframe"),
        Variable("velocity", "Vector3", "body velocity in NED at the keyframe"),
        Variable("lever_arm", "Vector3", "antenna position in the body frame, m (optional)"),
        Variable("time_offset", "Vector1", "GPS latency δt, s (optional)"),
        Variable("bias", "Vector3", "receiver position bias, NED m (optional)"),
    )

    def __init__(self, pose: int, velocity: int, lever_arm: Slot, time_offset: Slot, bias: Slot,
                 data: np.ndarray, noise: gtsam.noiseModel.Base):
        self.pose, self.velocity = pose, velocity
        self.lever_arm, self.time_offset, self.bias = lever_arm, time_offset, bias
        self.data = np.ascontiguousarray(data, dtype=float)
        self.noise = noise

    def evaluate(self, values: gtsam.Values) -> np.ndarray:
        """The C++ output (3, 17): error, then d/dpose, d/dv, d/dr, d/dδt, d/db."""
        return _core.gps_position_arm(
            values.atPose3(self.pose).matrix(), np.ascontiguousarray(values.atVector(self.velocity)),
            self.lever_arm.read(values), float(self.time_offset.read(values)[0]), self.bias.read(values), self.data)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        return _custom(self.noise, self.pose, self.velocity, [
            (self.lever_arm, slice(10, 13)), (self.time_offset, slice(13, 14)), (self.bias, slice(14, 17))],
            self.evaluate)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "GpsPositionFactor":
        slot, data, noise = config_parts(bindings, params)
        return cls(bindings["pose"].key, bindings["velocity"].key, slot("lever_arm", np.zeros(3)),
                   slot("time_offset", [0.0]), slot("bias", np.zeros(3)), data, noise)
