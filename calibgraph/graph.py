"""One estimation problem: named variables, factors in groups, the solve and the marginals.

Every pipeline builds its graph here: it inserts variables with their start values, adds factors
under a group name (``"imu"``, ``"gps"``, ...) so that residuals can be reported per sensor,
solves with the Python-driven Levenberg-Marquardt of :mod:`calibgraph.solver` (linear cost per
iteration in the number of factors), and reads marginal covariances from the final
linearisation. A group's residuals are the factors' whitened errors, so ``chi2`` of a group can
be compared with its degrees of freedom.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from calibgraph.errors import ObservabilityError
from calibgraph.solver import SolveResult, levenberg_marquardt

log = logging.getLogger("calibgraph")


@dataclass
class Graph:
    graph: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    values: gtsam.Values = field(default_factory=gtsam.Values)
    groups: dict[str, list[int]] = field(default_factory=dict)  # group -> factor indices

    def insert(self, key: int, value) -> int:
        self.values.insert(key, value)
        return key

    def add(self, group: str, factor: gtsam.NonlinearFactor) -> int:
        index = self.graph.size()
        self.graph.add(factor)
        self.groups.setdefault(group, []).append(index)
        return index

    def count(self, group: str) -> int:
        return len(self.groups.get(group, ()))

    def solve(self, *, max_iterations: int = 100, relative_tolerance: float = 1e-8, label: str = "solve",
              values: gtsam.Values | None = None) -> SolveResult:
        """Levenberg-Marquardt from ``values`` (default: the start values), logging each iteration."""
        start = time.perf_counter()

        def progress(iteration: int, error: float, lam: float) -> None:
            log.info("  %s: iteration %d, cost %.6g, lambda %.1e, %.1f s", label, iteration, error, lam,
                     time.perf_counter() - start)

        result = levenberg_marquardt(self.graph, self.values if values is None else values,
                                     max_iterations=max_iterations, relative_tolerance=relative_tolerance,
                                     progress=progress)
        log.info("  %s: %s after %d iterations, cost %.6g -> %.6g (%.1f s)", label,
                 "converged" if result.converged else "stopped", result.iterations, result.initial_error,
                 result.final_error, time.perf_counter() - start)
        return result

    def whitened(self, group: str, values: gtsam.Values) -> np.ndarray:
        """Whitened errors of a group's factors, one row per factor (before any robust weight)."""
        rows = []
        for i in self.groups.get(group, ()):
            factor = self.graph.at(i)
            noise = factor.noiseModel()
            base = noise.noise() if isinstance(noise, gtsam.noiseModel.Robust) else noise
            rows.append(base.whiten(factor.unwhitenedError(values)))
        return np.array(rows) if rows else np.zeros((0, 0))

    def unwhitened(self, group: str, values: gtsam.Values) -> np.ndarray:
        rows = [self.graph.at(i).unwhitenedError(values) for i in self.groups.get(group, ())]
        return np.array(rows) if rows else np.zeros((0, 0))


class Covariances:
    """Marginal covariances from a solve's final linearisation, computed once for all keys."""

    def __init__(self, result: SolveResult):
        try:
            self._marginals = gtsam.Marginals(result.linearized, result.values)
        except RuntimeError as exc:
            raise ObservabilityError(f"the graph is not determined by the data ({exc}); the log lacks motion or "
                                     "absolute measurements for some state") from None

    def of(self, key: int) -> np.ndarray:
        try:
            cov = np.asarray(self._marginals.marginalCovariance(key))
        except RuntimeError as exc:
            raise ObservabilityError(f"variable {gtsam.DefaultKeyFormatter(key)} is not determined by the data "
                                     f"({exc})") from None
        if not np.all(np.isfinite(cov)):
            raise ObservabilityError(f"variable {gtsam.DefaultKeyFormatter(key)}: covariance is not finite")
        return cov

    def sigma(self, key: int) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.of(key)), 0.0, None))

    def joint(self, keys: list[int]) -> np.ndarray:
        """The joint marginal covariance of several variables, in the order given."""
        return np.asarray(self._marginals.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix())
