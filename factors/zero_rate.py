"""Zero rate in still poses: what determines the gyroscope's bias."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph.factors.registry import Binding, Factor, Variable
from calibgraph.triad import TriadModel


class ZeroRateFactor(Factor):
    """Still poses do not turn: ``r_i = T_g K_g (mean_i - b_g) / sigma_i`` (3 rows per interval).

    ``mean_i`` is the raw gyroscope's mean over static interval i and ``sigma_i`` its standard
    error (the noise over the square root of the sample count). This is what determines the
    bias; Earth's rotation (7.3e-5 rad/s) is neglected. Batched over all intervals.
    """

    name = "zero_rate"
    variables = (Variable("gyro", "Vector", "free components of the gyroscope's theta"),)

    def __init__(self, key: int, means: np.ndarray, sigma: np.ndarray, *, model: TriadModel = TriadModel("general"),
                 free: np.ndarray | None = None, fixed: np.ndarray | None = None):
        self.key = key
        self.means = np.asarray(means, float)
        self.inv_sigma = np.broadcast_to(1.0 / np.asarray(sigma, float), (len(self.means),)).copy()
        self.model = model
        self.free = np.ones(model.size, bool) if free is None else np.asarray(free, bool)
        self.fixed = model.identity() if fixed is None else np.asarray(fixed, float).copy()

    def evaluate(self, state: np.ndarray, jacobian: bool = True):
        theta = self.fixed.copy()
        theta[self.free] = state
        w = self.inv_sigma[:, None]
        if not jacobian:
            return (self.model.apply(theta, self.means) * w).ravel(), None
        v, jac = self.model.apply_jacobian(theta, self.means)
        e = (v * w).ravel()
        return e, (jac * w[:, :, None])[:, :, self.free].reshape(len(e), -1)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        def error(this, values, jacobians):
            e, jac = self.evaluate(values.atVector(self.key), jacobians is not None)
            if jacobians is not None:
                jacobians[0] = jac
            return e

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(3 * len(self.means)), [self.key], error)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "ZeroRateFactor":
        return cls(bindings["gyro"].key, np.asarray(params["means"]), np.asarray(params["sigma"]))
