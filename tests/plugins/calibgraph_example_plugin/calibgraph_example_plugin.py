"""An example calibgraph factor plugin (the worked example of docs/writing-a-factor.md).

It is registered in this package's ``pyproject.toml`` under the ``calibgraph.factors``
entry-point group; once installed, ``calibgraph factors`` lists it and configs can name it.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import gtsam
import numpy as np

from calibgraph.errors import ConfigError
from calibgraph.factors import Binding, Factor, Variable

__all__ = ["EqualScalesFactor"]

SCALES = ("K_x", "K_y", "K_z")


class EqualScalesFactor(Factor):
    """Equal axis scales: ``r_j = (K_j - mean(K)) / sigma`` for j in x, y, z.

    ``K = (K_x, K_y, K_z)`` are the physical scale factors of the triad model ``T K (raw - b)``
    (the variable's ``offset + scale * x``, see ``Binding``) and
    ``mean(K) = (K_x + K_y + K_z) / 3``. The three residuals pull the scales towards their common
    mean and leave the mean itself to the data; ``sigma`` is how far a scale may differ from it
    (1e-6: the scales are equal). The residuals sum to zero, so they constrain two directions.
    Jacobian: ``dr_j / dx_i = (delta_ij - 1/3) scale_i / sigma``, zero for every other component.

    Config entry (``accelerometer.factors``)::

        - {name: example.equal_scales, params: {sigma: 1.0e-6}}
    """

    name = "example.equal_scales"
    variables = (Variable("intrinsics", "Vector", "the triad calibration; K_x, K_y and K_z must be free"),)

    def __init__(self, key: int, index: Sequence[int], sigma: float, scale: Sequence[float] = (1.0, 1.0, 1.0)):
        self.key = key
        self.index = np.asarray(index, dtype=int)  # where K_x, K_y, K_z sit in the variable
        self.sigma = float(sigma)
        self.scale = np.asarray(scale, dtype=float)  # physical K = scale * x (no offset for scales)
        self._d = (np.eye(3) - 1.0 / 3.0) * self.scale[None, :] / self.sigma  # dr/dx, constant: linear model

    def residuals(self, x: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Whitened residuals (3,) at the variable's value ``x`` and, if asked, dr/dx (3, x.size)."""
        k = self.scale * np.asarray(x, dtype=float)[self.index]
        r = (k - k.mean()) / self.sigma
        if not jacobian:
            return r, None
        jac = np.zeros((3, len(x)))
        jac[:, self.index] = self._d
        return r, jac

    def gtsam_factor(self) -> gtsam.CustomFactor:
        def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
            r, jac = self.residuals(values.atVector(self.key), jacobians is not None)
            if jacobians is not None:
                jacobians[0] = jac
            return r

        # The residuals are already whitened (divided by sigma): a unit noise model.
        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(3), [self.key], error)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "EqualScalesFactor":
        binding = bindings["intrinsics"]
        missing = [n for n in SCALES if n not in binding.names]
        if missing:
            raise ConfigError(
                f"{cls.name}: {', '.join(missing)} not free in this variable (free: {', '.join(binding.names)}); "
                "add K to accelerometer.free"
            )
        unknown = sorted(set(params) - {"sigma"})
        if unknown:
            raise ValueError(f"unknown params {unknown}; allowed: sigma")
        if "sigma" not in params:
            raise ValueError("params.sigma is required (how far a scale may differ from the mean, e.g. 1.0e-6)")
        sigma = float(params["sigma"])
        if not sigma > 0:  # also refuses NaN
            raise ValueError(f"sigma = {params['sigma']!r}: must be > 0")
        index = [binding.names.index(n) for n in SCALES]
        scale, _ = binding.affine()
        return cls(binding.key, index, sigma, scale[index])
