"""Range finder, batched: the ray from the sensor to a horizontal ground plane."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.factors.barometer import config_slot, rows, sigmas
from calibgraph.factors.gps_position import Slot, _custom
from calibgraph.factors.registry import Binding, Factor, Variable

MIN_VERTICAL = 0.05  # rows whose ray has (R(τ) u)_z below this are zeroed in C++ (cpp/src/height.h)


def directions(u, n: int) -> np.ndarray:
    """Ray directions (n, 3), body frame, each normalised (one (3,) direction: shared by all rows)."""
    u = np.asarray(u, dtype=float)
    u = np.broadcast_to(u, (n, 3)) if u.ndim == 1 else u.reshape(n, 3)
    return np.ascontiguousarray(u / np.linalg.norm(u, axis=1, keepdims=True))


class RangeFinderFactor(Factor):
    """Ray–plane range: ``e_i = (z_g - s_z(τ_i)) / (R(τ_i) u_i)_z - d_i``, ``s = p(τ) + R(τ) r``.

    A range finder at lever arm ``r`` (body, FRD) looks along the unit ray ``u_i`` (body frame;
    for a downward range finder ``R_s e_z`` with its mounting rotation ``R_s``, for a 2D laser
    one per beam) and hits the ground, a horizontal plane at NED ``z = z_g``, after the distance
    ``d_i``: the ray–plane intersection ``s + d R u`` with ``(s + d R u)_z = z_g``. With
    ``r = 0``, ``u = e_z`` and ``z_g = 0`` it is the lecture's ``d = -p_z / (cos θ cos φ)``
    (multicopter sensors, after Tedaldi et al.): ``(R e_z)_z = cos θ cos φ`` for roll ``φ``
    and pitch ``θ``. One factor holds the ``n`` samples around keyframe ``k``, each at
    ``τ_i = (t_i - t_k) - δt`` (``δt`` the sensor's latency), the state carried with the
    keyframe's rate ``ω`` and specific force ``f`` (body, data):

        R(τ) = R Exp(ω τ),   p(τ) = p + v τ + ½ τ² (R f + g e_z)   (NED, g along +z)

    A row whose ray is near horizontal or points up, ``(R(τ_i) u_i)_z < 0.05``, has error and
    Jacobians zero (it never meets the plane in front of it; the pipeline drops such rows
    before). Lever arm, ground height and time offset may each be a variable or held. Error and
    Jacobians in C++ (``cpp/src/height.cpp``), exact for the model.
    """

    name = "range_finder"
    variables = (
        Variable("pose", "Pose3", "body pose (FRD in NED) at the keyframe"),
        Variable("velocity", "Vector3", "body velocity in NED at the keyframe"),
        Variable("lever_arm", "Vector3", "sensor position in the body frame, m (optional)"),
        Variable("ground", "Vector1", "ground plane's NED z_g, m (optional)"),
        Variable("time_offset", "Vector1", "range finder latency δt, s (optional)"),
    )

    def __init__(self, pose: int, velocity: int, lever_arm: Slot, ground: Slot, time_offset: Slot, tau0, distance,
                 direction, omega, f, gravity: float, noise: gtsam.noiseModel.Base):
        self.pose, self.velocity = pose, velocity
        self.lever_arm, self.ground, self.time_offset = lever_arm, ground, time_offset
        self.tau0 = rows(tau0)
        n = len(self.tau0)
        self.distance = rows(distance, n)
        self.direction = directions(direction, n)
        self.omega, self.f = rows(omega, 3), rows(f, 3)
        self.gravity = float(gravity)
        self.noise = noise

    def evaluate(self, values: gtsam.Values) -> np.ndarray:
        """The C++ output (n, 15): error, then d/dpose, d/dv, d/dr, d/dz_g, d/dδt."""
        return _core.ray_plane(
            values.atPose3(self.pose).matrix(), np.ascontiguousarray(values.atVector(self.velocity)),
            self.lever_arm.read(values), float(self.ground.read(values)[0]), float(self.time_offset.read(values)[0]),
            self.omega, self.f, self.gravity, self.tau0, self.distance, self.direction)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        return _custom(self.noise, self.pose, self.velocity, [
            (self.lever_arm, slice(10, 13)), (self.ground, slice(13, 14)), (self.time_offset, slice(14, 15))],
            self.evaluate)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "RangeFinderFactor":
        slot = config_slot(bindings, params)
        distance = rows(params["distance"])
        n = len(distance)
        return cls(bindings["pose"].key, bindings["velocity"].key, slot("lever_arm", np.zeros(3)),
                   slot("ground", [0.0]), slot("time_offset", [0.0]), rows(params.get("tau0", 0.0), n), distance,
                   params.get("direction", [0.0, 0.0, 1.0]), params.get("omega", np.zeros(3)),
                   params.get("f", [0, 0, -9.80665]), params.get("gravity", 9.80665), sigmas(params, n))
