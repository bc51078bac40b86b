"""Body-frame velocity (wheel odometry): the vehicle's velocity seen in the odometer's axes."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph.factors.registry import Binding, Factor, Variable
from calibgraph.rotation import skew


class BodyVelocityFactor(Factor):
    """Odometer velocity: ``e = Aᵀ R(τ)ᵀ v(τ) - z``, carried from the keyframe over ``τ = t_s - t_k``.

    Wheel odometry (``nav_msgs/Odometry``'s twist) measures the velocity in its own frame, whose
    rotation into the body (IMU) frame is ``A = R_body_odom`` (estimated, or held). With the
    keyframe's velocity ``v`` (NED), attitude ``R``, rate ``ω`` and specific force ``f`` (body,
    measured there): ``v(τ) = v + τ (R f + g)`` and ``R(τ)ᵀ ≈ (I - τ [ω]ₓ) Rᵀ`` to first order in
    ``τ`` (under half a keyframe interval). The odometer is taken to sit at the IMU (a lever arm
    adds ``ω × r``, centimetres per second for a robot turning slowly). With ``u = R(τ)ᵀ v(τ)``:
    ``∂e/∂δθ = Aᵀ (I - τ[ω]ₓ)([u₀]ₓ - τ [f]ₓ)`` (``u₀ = Rᵀ v(τ)``, right perturbation ``R Exp(δθ)``),
    ``∂e/∂v = Aᵀ (I - τ[ω]ₓ) Rᵀ``, ``∂e/∂δφ = [Aᵀ u]ₓ`` (``A Exp(δφ)``).
    """

    name = "body_velocity"
    variables = (
        Variable("pose", "Pose3", "body pose (FRD in NED) at the keyframe"),
        Variable("velocity", "Vector3", "velocity in NED at the keyframe"),
        Variable("rotation", "Rot3", "odometer frame to body frame, R_body_odom (optional)"),
    )

    def __init__(self, pose: int, velocity: int, z, omega, f, tau0: float, gravity: float,
                 noise: gtsam.noiseModel.Base, rotation: int | None = None, fixed_rotation=None):
        self.pose, self.velocity, self.rotation = pose, velocity, rotation
        self.z, self.omega, self.f = (np.asarray(a, float) for a in (z, omega, f))
        self.tau0, self.g = float(tau0), np.array([0.0, 0.0, float(gravity)])
        self.A = np.eye(3) if fixed_rotation is None else np.asarray(fixed_rotation, float)
        self.noise = noise

    def evaluate(self, R: np.ndarray, v: np.ndarray, A: np.ndarray):
        """Error, d/dpose (3 x 6), d/dv (3 x 3) and d/drotation (3 x 3)."""
        tau = self.tau0
        vt = v + tau * (R @ self.f + self.g)
        body = R.T @ vt
        turn = np.eye(3) - tau * skew(self.omega)
        u = turn @ body
        e = A.T @ u - self.z
        d_theta = A.T @ turn @ (skew(body) - tau * skew(self.f))
        return e, np.hstack([d_theta, np.zeros((3, 3))]), A.T @ turn @ R.T, skew(A.T @ u)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        keys = [self.pose, self.velocity] + ([self.rotation] if self.rotation is not None else [])

        def error(this, values, jacobians):
            A = values.atRot3(self.rotation).matrix() if self.rotation is not None else self.A
            e, J_pose, J_v, J_rot = self.evaluate(values.atPose3(self.pose).rotation().matrix(),
                                                  values.atVector(self.velocity), A)
            if jacobians is not None:
                jacobians[0] = J_pose
                jacobians[1] = J_v
                if self.rotation is not None:
                    jacobians[2] = J_rot
            return e

        return gtsam.CustomFactor(self.noise, keys, error)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "BodyVelocityFactor":
        sigma = np.broadcast_to(np.asarray(params.get("sigma", 0.1), float), (3,)).copy()
        rotation = bindings.get("rotation")
        return cls(bindings["pose"].key, bindings["velocity"].key, params["z"], params.get("omega", np.zeros(3)),
                   params.get("f", [0, 0, -9.80665]), params.get("tau0", 0.0), params.get("gravity", 9.80665),
                   gtsam.noiseModel.Diagonal.Sigmas(sigma), rotation.key if rotation is not None else None,
                   params.get("R_body_odom"))
