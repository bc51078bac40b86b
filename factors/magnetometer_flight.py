"""In-flight magnetometer, batched: the Earth field along the carried attitude, with hard iron and,
optionally, the field of the motor current (ArduPilot's COMPASS_MOT)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.factors.barometer import config_slot, rows
from calibgraph.factors.gps_position import Slot, slot_factor
from calibgraph.factors.registry import Binding, Factor, Variable


@dataclass(frozen=True)
class RotSlot:
    """A rotation input that is either a Rot3 graph variable (``key``) or held at ``value`` (3x3)."""

    key: int | None
    value: np.ndarray

    @classmethod
    def of(cls, key: int | None, value=None) -> "RotSlot":
        value = np.eye(3) if value is None else value
        value = value.matrix() if isinstance(value, gtsam.Rot3) else value
        return cls(key, np.ascontiguousarray(np.asarray(value, dtype=float).reshape(3, 3)).copy())

    def read(self, values: gtsam.Values) -> np.ndarray:
        return self.value if self.key is None else np.ascontiguousarray(values.atRot3(self.key).matrix(), dtype=float)


class MagnetometerFlightFactor(Factor):
    """In-flight magnetometer: ``e_i = R_bmᵀ R(τ_i)ᵀ m_e + b [+ c I_i] - m_i``, ``τ_i = (t_i - t_k) - δt``, 3 rows a sample.

    The lecture's ``m_m = Rᵀ m_e + b_m + n_m`` with the magnetometer's own axes: ``m_i`` is the
    bench-calibrated reading (soft iron and scale removed) in the magnetometer frame, ``m_e`` the
    Earth field in NED, ``b`` the in-flight hard iron (magnetometer frame: the vehicle's own
    field, motors and wiring), ``R_bm`` the magnetometer-to-body rotation. One factor holds the
    ``n`` samples around keyframe ``k``; a sample stamped ``t_i`` measures at true time
    ``t_i - δt``, at ``τ_i = τ0_i - δt`` from the keyframe, where the attitude is carried with the
    keyframe's body rate ``ω`` (data): ``R(τ) = R Exp(ω τ)``. The error is sample-major
    ``[x_0, y_0, z_0, x_1, ...]`` (3n). The pose's translation does not enter (its Jacobian
    columns are zero) and there is no velocity. Field, hard iron and time offset may each be a
    variable or held (Vector3, Vector3, Vector1); ``R_bm`` a Rot3 variable (right perturbation
    ``R_bm Exp(δφ)``) or held. Error and Jacobians in C++ (``cpp/src/mag_flight.cpp``), exact.

    Motor interference (optional: ``motor`` and ``current`` together): the field the battery
    current ``I_i`` (data, A, one a sample) drives through the power wiring and motors, linear in
    the current, ``c I_i`` with ``c`` (Vector3, the reading's units per ampere: gauss/A for
    readings in gauss) in the magnetometer frame; ``d/dc = I_i 1``. Without them the model, the
    output (3n, 17) and the keys are as before; with them the C++ output is (3n, 20), d/dc last.

    ArduPilot's COMPASS_MOT_X/Y/Z with ``COMPASS_MOTCT = 2`` (current) is the same model with the
    opposite sign: ``AP_Compass_Backend::correct_field`` *adds* ``COMPASS_MOT × I`` (I: the
    battery monitor's ``current_amps``) to the field, after the offsets and the soft-iron matrix,
    in the rotated (body) frame, in milligauss; ArduCopter's ``compassmot`` learns it as minus
    the field change per ampere (``motor_compensation = 0.99 motor_compensation - 0.01 impact/I``
    over samples above 3 A), so the correction cancels the interference. Hence, for readings in
    gauss, ``COMPASS_MOT_XYZ = -1000 R_bm c`` (mGauss/A) and ``c = -R_bmᵀ COMPASS_MOT_XYZ / 1000``
    (``R_bm = 1`` when the readings are ArduPilot's own, already rotated, field).
    """

    name = "magnetometer_flight"
    variables = (
        Variable("pose", "Pose3", "body pose (FRD in NED) at the keyframe"),
        Variable("field", "Vector3", "Earth field m_e in NED, the reading's units (optional)"),
        Variable("bias", "Vector3", "in-flight hard iron b, magnetometer frame (optional)"),
        Variable("rotation", "Rot3", "magnetometer frame to body frame, R_bm (optional)"),
        Variable("time_offset", "Vector1", "magnetometer latency δt, s (optional)"),
        Variable("motor", "Vector3", "motor interference c per ampere of battery current, magnetometer frame, "
                                     "the reading's units per A (optional; with current)"),
    )

    def __init__(self, pose: int, field: Slot, bias: Slot, rotation: RotSlot, time_offset: Slot, tau0, m, omega,
                 noise: gtsam.noiseModel.Base, *, motor: Slot | None = None, current: np.ndarray | None = None):
        self.pose = pose
        self.field, self.bias, self.rotation, self.time_offset = field, bias, rotation, time_offset
        self.tau0 = rows(tau0)
        self.m = np.ascontiguousarray(np.asarray(m, dtype=float).reshape(len(self.tau0), 3))
        self.omega = rows(omega, 3)
        self.noise = noise
        if (motor is None) != (current is None):
            raise ValueError("the motor term needs both motor (c) and current (I_i), or neither")
        self.motor = motor
        self.current = None
        if current is not None:
            current = np.asarray(current, dtype=float).reshape(-1)
            if current.shape != self.tau0.shape:
                raise ValueError(f"current has {current.size} entries for {self.tau0.size} samples")
            if not np.all(np.isfinite(current)):
                raise ValueError("current must be finite (drop or interpolate unknown currents first)")
            self.current = np.ascontiguousarray(current)

    def evaluate(self, values: gtsam.Values) -> np.ndarray:
        """The C++ output (3n, 17): error, then d/dpose, d/dm_e, d/db, d/dR_bm, d/dδt; with the
        motor term (3n, 20), then d/dc."""
        motor = {} if self.motor is None else {"c": self.motor.read(values), "current": self.current}
        return _core.mag_field(
            values.atPose3(self.pose).matrix(), self.field.read(values), self.bias.read(values),
            self.rotation.read(values), float(self.time_offset.read(values)[0]), self.omega, self.tau0, self.m,
            **motor)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        optional = [(self.field, slice(7, 10)), (self.bias, slice(10, 13)), (self.rotation, slice(13, 16)),
                    (self.time_offset, slice(16, 17))]
        if self.motor is not None:
            optional.append((self.motor, slice(17, 20)))
        return slot_factor(self.noise, [(self.pose, slice(1, 7))], optional, self.evaluate)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "MagnetometerFlightFactor":
        slot = config_slot(bindings, params)
        m = np.asarray(params["m"], dtype=float).reshape(-1, 3)
        n = len(m)
        b = bindings.get("rotation")
        rotation = RotSlot.of(b.key, b.value) if b is not None else RotSlot.of(None, params.get("R_bm"))
        sigma = np.tile(np.broadcast_to(np.asarray(params["sigma"], float), (3,)), n)
        current = params.get("current")
        motor = None if current is None and "motor" not in bindings else slot("motor", np.zeros(3))
        return cls(bindings["pose"].key, slot("field", params.get("m_e", np.zeros(3))), slot("bias", np.zeros(3)),
                   rotation, slot("time_offset", [0.0]), rows(params.get("tau0", 0.0), n), m,
                   params.get("omega", np.zeros(3)), gtsam.noiseModel.Diagonal.Sigmas(sigma),
                   motor=motor, current=None if current is None else rows(current, n))
