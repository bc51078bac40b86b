"""The calibrated-triad model shared by accelerometer, gyroscope and magnetometer:

    calibrated = T K (raw - b)

``T`` is the misalignment matrix with unit diagonal, in one of three structures, ``K`` the
diagonal scale and ``b`` the bias (offset), in the raw reading's units. The parameter vector is
``theta = [p (m), K_x, K_y, K_z, b_x, b_y, b_z]`` with ``T = I + sum_k p_k B_k``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


def _basis(entries: list[list[tuple[int, int, float]]]) -> np.ndarray:
    basis = np.zeros((len(entries), 3, 3))
    for k, cells in enumerate(entries):
        for i, j, sign in cells:
            basis[k, i, j] = sign
    return basis


# Upper triangular, as Tedaldi et al. (eq. 4): T = [[1, -a_yz, a_zy], [0, 1, -a_zx], [0, 0, 1]].
# The accelerometer's axes then define the body frame.
_STRUCTURES: dict[str, tuple[tuple[str, ...], np.ndarray]] = {
    "upper": (
        ("alpha_yz", "alpha_zy", "alpha_zx"),
        _basis([[(0, 1, -1.0)], [(0, 2, 1.0)], [(1, 2, -1.0)]]),
    ),
    # Symmetric with unit diagonal: the soft-iron form of the magnetometer.
    "symmetric": (
        ("t_xy", "t_xz", "t_yz"),
        _basis([[(0, 1, 1.0), (1, 0, 1.0)], [(0, 2, 1.0), (2, 0, 1.0)], [(1, 2, 1.0), (2, 1, 1.0)]]),
    ),
    # General with unit diagonal: six free off-diagonal entries T_ij.
    "general": (
        ("t_xy", "t_xz", "t_yx", "t_yz", "t_zx", "t_zy"),
        _basis([[(0, 1, 1.0)], [(0, 2, 1.0)], [(1, 0, 1.0)], [(1, 2, 1.0)], [(2, 0, 1.0)], [(2, 1, 1.0)]]),
    ),
}
STRUCTURES = tuple(_STRUCTURES)


@dataclass(frozen=True)
class TriadModel:
    """Parameter layout of ``T K (raw - b)`` for one misalignment structure."""

    structure: str = "upper"

    def __post_init__(self) -> None:
        if self.structure not in _STRUCTURES:
            raise ValueError(f"misalignment structure '{self.structure}' unknown; allowed: {', '.join(STRUCTURES)}")

    @cached_property
    def misalignment_names(self) -> tuple[str, ...]:
        return _STRUCTURES[self.structure][0]

    @cached_property
    def basis(self) -> np.ndarray:
        return np.ascontiguousarray(_STRUCTURES[self.structure][1])

    @property
    def m(self) -> int:
        return len(self.misalignment_names)

    @property
    def size(self) -> int:
        return self.m + 6

    @cached_property
    def names(self) -> tuple[str, ...]:
        return self.misalignment_names + ("K_x", "K_y", "K_z", "b_x", "b_y", "b_z")

    def group_mask(self, groups) -> np.ndarray:
        """Boolean mask of theta for parameter groups among "T", "K", "b"."""
        spans = {"T": (0, self.m), "K": (self.m, self.m + 3), "b": (self.m + 3, self.m + 6)}
        mask = np.zeros(self.size, bool)
        for group in groups:
            lo, hi = spans[group]
            mask[lo:hi] = True
        return mask

    def identity(self) -> np.ndarray:
        theta = np.zeros(self.size)
        theta[self.m : self.m + 3] = 1.0
        return theta

    def pack(self, p: np.ndarray, k: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(p, float), np.asarray(k, float), np.asarray(b, float)])

    def T(self, theta: np.ndarray) -> np.ndarray:
        return np.eye(3) + np.tensordot(theta[: self.m], self.basis, axes=1)

    def K(self, theta: np.ndarray) -> np.ndarray:
        return np.asarray(theta[self.m : self.m + 3])

    def b(self, theta: np.ndarray) -> np.ndarray:
        return np.asarray(theta[self.m + 3 : self.m + 6])

    def apply(self, theta: np.ndarray, raw: np.ndarray) -> np.ndarray:
        """Calibrated readings ``T K (raw - b)`` of raw (N, 3)."""
        return ((raw - self.b(theta)) * self.K(theta)) @ self.T(theta).T

    def apply_jacobian(self, theta: np.ndarray, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Calibrated readings v = T K (raw - b) (N, 3) and dv/dtheta (N, 3, m + 6)."""
        T, K = self.T(theta), self.K(theta)
        d = raw - self.b(theta)
        scaled = d * K
        jac = np.empty((len(d), 3, self.size))
        jac[:, :, : self.m] = np.einsum("kij,nj->nik", self.basis, scaled)
        jac[:, :, self.m : self.m + 3] = T[None, :, :] * d[:, None, :]
        jac[:, :, self.m + 3 :] = -T[None, :, :] * K[None, None, :]
        return scaled @ T.T, jac

    def direction_jacobian(self, theta: np.ndarray, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit vectors u = v / |v| of the calibrated readings v, and du/dtheta (N, 3, m + 6)."""
        v, dv = self.apply_jacobian(theta, raw)
        norm = np.linalg.norm(v, axis=1)
        u = v / norm[:, None]
        proj = (np.eye(3)[None] - u[:, :, None] * u[:, None, :]) / norm[:, None, None]
        return u, proj @ dv

    def misalignment_from_T(self, T: np.ndarray) -> np.ndarray:
        """The p of a T that has this structure (least squares over the basis)."""
        A = self.basis.reshape(self.m, 9).T
        p, *_ = np.linalg.lstsq(A, (T - np.eye(3)).ravel(), rcond=None)
        return p

    def sigma_T(self, sigma_p: np.ndarray) -> np.ndarray:
        """1-sigma of each entry of T from the 1-sigma of p (zero for fixed entries)."""
        return np.sqrt(np.tensordot(np.asarray(sigma_p) ** 2, np.abs(self.basis), axes=1))


class CalibratedTriad:
    """Accessors of an estimated calibration: ``theta`` (physical) and its covariance ``cov``,
    for result classes that set ``model`` (a :class:`TriadModel`) as a class attribute."""

    model: TriadModel
    theta: np.ndarray
    cov: np.ndarray

    @property
    def T(self) -> np.ndarray:
        return self.model.T(self.theta)

    @property
    def K(self) -> np.ndarray:
        return self.model.K(self.theta)

    @property
    def b(self) -> np.ndarray:
        return self.model.b(self.theta)

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    def sigma_T(self) -> np.ndarray:
        return self.model.sigma_T(self.sigma[: self.model.m])

    def apply(self, raw: np.ndarray) -> np.ndarray:
        """Calibrated readings of raw (N, 3)."""
        return self.model.apply(self.theta, raw)
