"""Norm constraint of a calibrated sensor triad: accelerometer (gravity) or magnetometer (field)."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.factors.registry import Binding, Factor, Variable
from calibgraph.factors.robust import RowKernel
from calibgraph.triad import TriadModel


class TriadNormFactor(Factor):
    """Calibrated triad norm: ``r_i = (g - ||T K (x_i - b)||) / sigma_i``, one row per sample.

    In every static pose an accelerometer measures specific force of norm ``g`` (local gravity);
    a magnetometer measures a field of constant norm in every orientation. With the calibration
    ``theta = [p, K, b]`` of ``T K (raw - b)`` (see :mod:`calibgraph.triad`), each row compares
    that norm with the calibrated reading's. Tedaldi, Pretto, Menegatti, "A Robust and Easy to
    Implement Method for IMU Calibration without External Equipments", ICRA 2014, eq. 10.

    Batched: one factor holds all N rows (about 0.1 us a row, against ~10 us for a Python factor
    a sample). Residuals and analytic Jacobians are computed in C++ (``cpp/src/triad_norm.cpp``);
    a robust kernel, if any, is applied to each row (:mod:`calibgraph.factors.robust`).
    Components of ``theta`` outside ``free`` are held at their values in ``fixed`` and are not
    part of the graph variable, which then holds only the free components.
    """

    name = "triad_norm"
    variables = (Variable("intrinsics", "Vector", "free components of theta = [p (m), K (3), b (3)]"),)

    def __init__(
        self,
        key: int,
        samples: np.ndarray,
        norm: float,
        sigma: float | np.ndarray,
        *,
        model: TriadModel = TriadModel("upper"),
        free: np.ndarray | None = None,
        fixed: np.ndarray | None = None,
        kernel: RowKernel = RowKernel(),
    ):
        self.key = key
        self.samples = np.ascontiguousarray(samples, dtype=float)
        if self.samples.ndim != 2 or self.samples.shape[1] != 3:
            raise ValueError("samples must have shape (N, 3)")
        n = len(self.samples)
        self.norm = float(norm)
        self.inv_sigma = np.ascontiguousarray(np.broadcast_to(1.0 / np.asarray(sigma, float), (n,)))
        self.model = model
        self.free = np.ones(model.size, bool) if free is None else np.asarray(free, bool)
        self.fixed = model.identity() if fixed is None else np.asarray(fixed, float).copy()
        self.kernel = kernel

    @property
    def dim(self) -> int:
        return len(self.samples)

    def full_theta(self, state: np.ndarray) -> np.ndarray:
        theta = self.fixed.copy()
        theta[self.free] = state
        return np.ascontiguousarray(theta)

    def whitened(self, theta: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Whitened residuals over the full theta and, if asked, their Jacobian (N, m + 6)."""
        return _core.triad_norm_residuals(
            self.samples, np.ascontiguousarray(theta, float), self.model.basis, self.norm, self.inv_sigma, jacobian
        )

    def evaluate(self, state: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Robust whitened residuals over the free state, with the Jacobian over it."""
        r, jac = self.whitened(self.full_theta(state), jacobian)
        if jac is not None:
            jac = jac[:, self.free]
        return self.kernel.apply(r, jac)

    def gtsam_factor(self) -> gtsam.CustomFactor:
        def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
            e, jac = self.evaluate(values.atVector(self.key), jacobians is not None)
            if jacobians is not None:
                jacobians[0] = jac
            return e

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(self.dim), [self.key], error)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "TriadNormFactor":
        binding = bindings["intrinsics"]
        return cls(
            binding.key,
            np.asarray(params["samples"], float),
            float(params["norm"]),
            params.get("sigma", 1.0),
            model=TriadModel(params.get("structure", "upper")),
            kernel=RowKernel(**params.get("robust", {})),
        )
