"""Gyroscope-accelerometer consistency between consecutive static poses."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.errors import ConfigError
from calibgraph.factors.registry import Binding, Factor, Variable
from calibgraph.triad import TriadModel


class GyroGravityFactor(Factor):
    """Gravity direction predicted by the integrated gyroscope, one 3-row block per pose pair.

    ``r_p = (R(q_p)^T u_i - u_{i+1}) / sigma_p`` where ``q_p`` integrates the calibrated rate
    ``w = T_g K_g (raw - b_g)`` from the end of static interval i to the start of interval i+1
    (RK4 on ``q' = 1/2 q (x) (0, w)``, Hamilton, each step's middle rate from the cubic through
    four samples), and ``u_i`` is the direction of the calibrated accelerometer's mean over
    interval i. Tedaldi, Pretto, Menegatti, ICRA 2014, Sec. IV-C, eq. 18.

    Poses held by hand move within themselves (tremor), so their orientation at the gap's ends is
    not the one their mean direction belongs to. Given the poses' spans (``span_first[p]`` ..
    ``begin[p]`` and ``end[p]`` .. ``span_last[p]``), ``R(q_p)^T`` becomes the map between the mean
    directions: integrating from ``span_first`` (``Q_k = R(span_first -> k)``),
    ``M_p = mean_{l in pose i+1} Q_l^T (mean_{k in pose i} Q_k^T)^-1``, and ``r_p = (M_p u_i -
    u_{i+1}) / sigma_p``.

    Pair p joins poses ``first[p]`` and ``first[p] + 1`` (pairs that were dropped leave holes).
    Sequential form: the ``u_i`` are fixed (from the accelerometer stage) and the factor has one
    variable, the gyroscope's. Joint form: ``u_i = T_a K_a (m_i - b_a) / |...|`` from the interval
    means ``m_i`` of the raw accelerometer, so the factor also connects the accelerometer's
    variable and couples the two calibrations. The integration and its exact Jacobian (dual
    numbers) are C++ (``cpp/src/gyro_integration.cpp``); the accelerometer chain rule is analytic.
    """

    name = "gyro_gravity"
    variables = (
        Variable("gyro", "Vector", "free components of the gyroscope's theta = [p (6), K (3), b (3)]"),
        Variable("accel", "Vector", "free components of the accelerometer's theta (joint form only)"),
    )

    def __init__(
        self,
        gyro_key: int,
        t: np.ndarray,
        rate: np.ndarray,
        begin: np.ndarray,
        end: np.ndarray,
        sigma: np.ndarray,
        first: np.ndarray,
        *,
        gyro_model: TriadModel = TriadModel("general"),
        gyro_free: np.ndarray | None = None,
        gyro_fixed: np.ndarray | None = None,
        directions: np.ndarray | None = None,
        accel_key: int | None = None,
        accel_means: np.ndarray | None = None,
        accel_model: TriadModel = TriadModel("upper"),
        accel_free: np.ndarray | None = None,
        accel_fixed: np.ndarray | None = None,
        span_first: np.ndarray | None = None,
        span_last: np.ndarray | None = None,
    ):
        self.gyro_key, self.accel_key = gyro_key, accel_key
        if (span_first is None) != (span_last is None):
            raise ValueError("give both span_first and span_last, or neither")
        self.span_first = None if span_first is None else np.ascontiguousarray(span_first, np.int64)
        self.span_last = None if span_last is None else np.ascontiguousarray(span_last, np.int64)
        self.t = np.ascontiguousarray(t, float)
        self.rate = np.ascontiguousarray(rate, float)
        self.begin = np.ascontiguousarray(begin, np.int64)
        self.end = np.ascontiguousarray(end, np.int64)
        self.pairs = len(self.begin)
        self.first = np.asarray(first, int)
        if len(self.first) != self.pairs or len(self.end) != self.pairs:
            raise ValueError("begin, end and first must have one entry per pair")
        self.inv_sigma = np.broadcast_to(1.0 / np.asarray(sigma, float), (self.pairs,)).copy()
        self.gyro_model = gyro_model
        self.gyro_free = np.ones(gyro_model.size, bool) if gyro_free is None else np.asarray(gyro_free, bool)
        self.gyro_fixed = gyro_model.identity() if gyro_fixed is None else np.asarray(gyro_fixed, float).copy()
        if (directions is None) == (accel_key is None):
            raise ValueError("give either fixed directions (sequential) or accel_key and accel_means (joint)")
        self.directions = None if directions is None else np.ascontiguousarray(directions, float)
        self.accel_means = None if accel_means is None else np.ascontiguousarray(accel_means, float)
        self.accel_model = accel_model
        self.accel_free = np.ones(accel_model.size, bool) if accel_free is None else np.asarray(accel_free, bool)
        self.accel_fixed = accel_model.identity() if accel_fixed is None else np.asarray(accel_fixed, float).copy()

    @property
    def dim(self) -> int:
        return 3 * self.pairs

    def keys(self) -> list[int]:
        return [self.gyro_key] + ([] if self.accel_key is None else [self.accel_key])

    def _full(self, fixed: np.ndarray, free: np.ndarray, state: np.ndarray) -> np.ndarray:
        theta = fixed.copy()
        theta[free] = state
        return np.ascontiguousarray(theta)

    def evaluate(self, gyro_state: np.ndarray, accel_state: np.ndarray | None = None, jacobian: bool = True):
        """Whitened residuals (3P,), and the Jacobians over the free gyro (and accel) states."""
        theta_g = self._full(self.gyro_fixed, self.gyro_free, gyro_state)
        du = None
        if self.accel_key is None:
            u = self.directions
        else:
            theta_a = self._full(self.accel_fixed, self.accel_free, accel_state)
            u, du = self.accel_model.direction_jacobian(theta_a, self.accel_means)
        i0, i1 = self.first, self.first + 1
        u0, u1 = np.ascontiguousarray(u[i0]), np.ascontiguousarray(u[i1])
        r, jac, rot = _core.gyro_pair_residuals(self.t, self.rate, self.begin, self.end, u0, u1, theta_g,
                                                self.gyro_model.basis, jacobian, self.span_first, self.span_last)
        w = self.inv_sigma[:, None]
        e = (r * w).ravel()
        if not jacobian:
            return e, None, None
        jg = (jac * w[:, :, None])[:, :, self.gyro_free].reshape(self.dim, -1)
        ja = None
        if du is not None:
            ja = np.einsum("pji,pjk->pik", rot, du[i0]) - du[i1]  # M du_i - du_{i+1} (rot = M^T)
            ja = (ja * w[:, :, None])[:, :, self.accel_free].reshape(self.dim, -1)
        return e, jg, ja

    def angles_deg(self, gyro_state: np.ndarray, accel_state: np.ndarray | None = None) -> np.ndarray:
        """Angle between predicted and measured gravity direction of each pair, degrees."""
        e, _, _ = self.evaluate(gyro_state, accel_state, jacobian=False)
        chord = np.linalg.norm(e.reshape(-1, 3) / self.inv_sigma[:, None], axis=1)
        return np.degrees(2.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0)))

    def gtsam_factor(self) -> gtsam.CustomFactor:
        joint = self.accel_key is not None

        def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
            accel_state = values.atVector(self.accel_key) if joint else None
            e, jg, ja = self.evaluate(values.atVector(self.gyro_key), accel_state, jacobians is not None)
            if jacobians is not None:
                jacobians[0] = jg
                if joint:
                    jacobians[1] = ja
            return e

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(self.dim), self.keys(), error)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "GyroGravityFactor":
        try:
            return cls(bindings["gyro"].key, params["t"], params["rate"], params["begin"], params["end"],
                       params["sigma"], params["first"], directions=params["directions"])
        except KeyError as exc:
            raise ConfigError(f"gyro_gravity: parameter {exc} is required") from None
