"""GPS velocity with the antenna lever arm and time offset."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.factors.gps_position import Slot, _custom, config_parts
from calibgraph.factors.registry import Binding, Factor, Variable


class GpsVelocityFactor(Factor):
    """GPS antenna velocity: ``e = v(τ) + R(τ) (ω × r) - z``, ``τ = (t_s - t_k) - δt``.

    The receiver's velocity (NED, from Doppler) is the antenna's: the body velocity plus the
    lever arm ``r`` turning with the body rate ``ω``, at the same true time ``t_s - δt`` as the
    position fix (see :class:`~calibgraph.factors.gps_position.GpsPositionFactor`), with
    ``v(τ) = v + τ (R f + g) + ½ τ² R c`` (``c = ω × f + ḟ``) and ``R(τ) = R Exp(ω τ)``. Components the receiver does not give
    (a MAVLink GPS_RAW_INT has no vertical speed) are left out by the noise model. Error and
    Jacobians in C++ (``cpp/src/gps_arm.cpp``).
    """

    name = "gps_velocity"
    variables = (
        Variable("pose", "Pose3", "body pose (FRD in NED) at the keyframe"),
        Variable("velocity", "Vector3", "body velocity in NED at the keyframe"),
        Variable("lever_arm", "Vector3", "antenna position in the body frame, m (optional)"),
        Variable("time_offset", "Vector1", "GPS latency δt, s (optional)"),
    )

    def __init__(self, pose: int, velocity: int, lever_arm: Slot, time_offset: Slot, data: np.ndarray,
                 noise: gtsam.noiseModel.Base):
        self.pose, self.velocity = pose, velocity
        self.lever_arm, self.time_offset = lever_arm, time_offset
        self.data = np.ascontiguousarray(data, dtype=float)
        self.noise = noise

    def evaluate(self, values: gtsam.Values) -> np.ndarray:
        """The C++ output (3, 14): error, then d/dpose, d/dv, d/dr, d/dδt."""
        return _core.gps_velocity_arm(
            values.atPose3(self.pose).matrix(), np.ascontiguousarray(values.atVector(self.velocity)),
            self.lever_arm.read(values), float(self.time_offset.read(values)[0]), self.data)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        return _custom(self.noise, self.pose, self.velocity,
                       [(self.lever_arm, slice(10, 13)), (self.time_offset, slice(13, 14))], self.evaluate)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "GpsVelocityFactor":
        slot, data, noise = config_parts(bindings, params)
        return cls(bindings["pose"].key, bindings["velocity"].key, slot("lever_arm", np.zeros(3)),
                   slot("time_offset", [0.0]), data, noise)
