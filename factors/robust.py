"""Robust kernels applied per residual row of a batched factor.

GTSAM's ``noiseModel.Robust`` weighs a factor's whole error vector by one weight, which for a
batched factor (one row a sample) would let one outlier down-weight every sample. Here each
row's whitened residual ``r`` is replaced by ``e = sign(r) sqrt(2 rho(r))`` so that the factor's
error ``0.5 sum e^2`` is exactly the robust cost ``sum rho(r)``, and the Jacobian row by
``(rho'(r) / e) dr/dtheta`` (the chain rule of that map). Kernels and thresholds follow GTSAM's
``noiseModel.mEstimator`` definitions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KERNELS = ("none", "huber", "cauchy", "tukey", "geman_mcclure")


@dataclass(frozen=True)
class RowKernel:
    kind: str = "none"
    k: float = 1.345

    def __post_init__(self) -> None:
        if self.kind not in KERNELS:
            raise ValueError(f"robust kernel '{self.kind}' unknown; allowed: {', '.join(KERNELS)}")
        if not self.k > 0:
            raise ValueError("robust kernel threshold k must be > 0")

    def rho(self, r: np.ndarray) -> np.ndarray:
        k, a = self.k, np.abs(r)
        if self.kind == "none":
            return 0.5 * r * r
        if self.kind == "huber":
            return np.where(a <= k, 0.5 * r * r, k * a - 0.5 * k * k)
        if self.kind == "cauchy":
            return 0.5 * k * k * np.log1p((r / k) ** 2)
        if self.kind == "tukey":
            inner = (k * k / 6.0) * (1.0 - (1.0 - (r / k) ** 2) ** 3)
            return np.where(a <= k, inner, k * k / 6.0)
        return 0.5 * k * k * r * r / (k * k + r * r)  # geman_mcclure

    def drho(self, r: np.ndarray) -> np.ndarray:
        k, a = self.k, np.abs(r)
        if self.kind == "none":
            return r
        if self.kind == "huber":
            return np.where(a <= k, r, k * np.sign(r))
        if self.kind == "cauchy":
            return r / (1.0 + (r / k) ** 2)
        if self.kind == "tukey":
            return np.where(a <= k, r * (1.0 - (r / k) ** 2) ** 2, 0.0)
        return k**4 * r / (k * k + r * r) ** 2  # geman_mcclure

    def apply(self, r: np.ndarray, jac: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """Map whitened residuals (and their Jacobian rows) to the robust ones."""
        if self.kind == "none":
            return r, jac
        e = np.sign(r) * np.sqrt(2.0 * self.rho(r))
        if jac is None:
            return e, None
        small = np.abs(r) < 1e-8
        scale = np.where(small, 1.0, self.drho(r) / np.where(small, 1.0, e))
        return e, jac * scale[:, None]

    def weights(self, r: np.ndarray) -> np.ndarray:
        """IRLS weight rho'(r)/r of each row (1 for inliers of Huber), for reports."""
        small = np.abs(r) < 1e-12
        return np.where(small, 1.0, self.drho(r) / np.where(small, 1.0, r))
