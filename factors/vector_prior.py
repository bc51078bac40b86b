"""Gaussian prior on named components of a vector variable."""

from __future__ import annotations

from typing import Any, Mapping

import gtsam
import numpy as np

from calibgraph.errors import ConfigError
from calibgraph.factors.registry import Binding, Factor, Variable


class VectorPriorFactor(Factor):
    """Prior on components: ``r_j = (p[c_j] - mean_j) / sigma_j`` for each named component c_j.

    ``p`` is the variable's physical value ``offset + scale * x`` (see
    :class:`~calibgraph.factors.registry.Binding`), so mean and sigma are in the units of the
    results file: K of raw counts in m/s^2 per count, b in counts. Use it to bring in what is known beforehand, such as a datasheet scale with its tolerance,
    where the data alone determine a parameter poorly. Config entry::

        - name: vector_prior
          variable: accel.intrinsics
          params: {components: [K_x, K_y], mean: [1.0, 1.0], sigma: [0.01, 0.01]}
    """

    name = "vector_prior"
    variables = (Variable("variable", "Vector", "the vector variable the prior acts on"),)

    def __init__(self, key: int, index: np.ndarray, mean: np.ndarray, sigma: np.ndarray,
                 scale: np.ndarray | None = None, offset: np.ndarray | None = None):
        self.key, self.index = key, np.asarray(index, int)
        self.mean, self.sigma = np.asarray(mean, float), np.asarray(sigma, float)
        n = len(self.index)
        self.scale = np.ones(n) if scale is None else np.asarray(scale, float)
        self.offset = np.zeros(n) if offset is None else np.asarray(offset, float)

    def gtsam_factor(self) -> gtsam.CustomFactor:

        def error(this, values, jacobians):
            x = values.atVector(self.key)
            if jacobians is not None:
                jac = np.zeros((len(self.index), x.size))
                jac[np.arange(len(self.index)), self.index] = self.scale
                jacobians[0] = jac
            return self.offset + self.scale * x[self.index] - self.mean

        return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(self.sigma), [self.key], error)

    @classmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "VectorPriorFactor":
        binding = bindings["variable"]
        components = list(params.get("components", binding.names))
        unknown = [c for c in components if c not in binding.names]
        if unknown:
            raise ConfigError(
                f"vector_prior: components {unknown} are not free components of this variable; "
                f"allowed: {', '.join(binding.names)}"
            )
        mean = np.broadcast_to(np.asarray(params["mean"], float), (len(components),))
        sigma = np.broadcast_to(np.asarray(params["sigma"], float), (len(components),))
        if not np.all(sigma > 0):
            raise ConfigError("vector_prior: every sigma must be > 0")
        index = np.array([binding.names.index(c) for c in components], int)
        scale, offset = binding.affine()
        return cls(binding.key, index, mean, sigma, scale[index], offset[index])
