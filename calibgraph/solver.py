"""Levenberg-Marquardt driven from Python, and marginal covariances from the linearised graph.

GTSAM's own optimizers copy the whole ``Values`` into every ``CustomFactor`` call, which makes an
iteration quadratic in the number of variables. ``NonlinearFactorGraph.linearize`` called from
Python stays linear, so each iteration here is: linearize, add the damping, solve the
``GaussianFactorGraph``, retract, and accept the step only if the nonlinear error went down.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from calibgraph.errors import ObservabilityError


@dataclass
class SolveResult:
    values: gtsam.Values
    iterations: int
    initial_error: float
    final_error: float
    converged: bool
    linearized: gtsam.GaussianFactorGraph  # at ``values``, undamped: the source of the marginals

    def covariance(self, key: int) -> np.ndarray:
        """Marginal covariance of one variable, from the final linearisation."""
        return marginal_covariance(self.linearized, self.values, key)


def levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph,
    initial: gtsam.Values,
    *,
    max_iterations: int = 100,
    relative_tolerance: float = 1e-10,
    absolute_tolerance: float = 1e-12,
    lambda_initial: float = 1e-5,
    lambda_max: float = 1e10,
    gauss_newton_below: float = 1e-6,
    ordering: gtsam.Ordering | None = None,
    progress: Callable[[int, float, float], None] | None = None,
) -> SolveResult:
    """Minimise ``graph.error`` from ``initial``; ``progress(iteration, error, lambda)`` if given.

    Once lambda has fallen below ``gauss_newton_below`` the step is the undamped Gauss-Newton one
    (the damping would change it by less than that, and building it costs a loop over every
    variable); a step that fails raises lambda and is damped again. ``ordering``: an elimination
    order (default COLAMD, computed once: the graph's structure does not change)."""
    values = gtsam.Values(initial)
    tangent = values.localCoordinates(values)
    dims = {key: tangent.at(key).size for key in values.keys()}
    error = graph.error(values)
    initial_error = error
    lam = lambda_initial
    units = {dim: gtsam.noiseModel.Unit.Create(dim) for dim in set(dims.values())}

    def damping(lam: float) -> gtsam.GaussianFactorGraph:
        """sqrt(lambda) I on every variable."""
        prior = gtsam.GaussianFactorGraph()
        root = np.sqrt(lam)
        for key, dim in dims.items():
            prior.add(key, root * np.eye(dim), np.zeros(dim), units[dim])
        return prior

    converged = False
    iteration = 0
    for iteration in range(1, max_iterations + 1):
        linear = graph.linearize(values)
        if ordering is None:
            ordering = gtsam.Ordering.ColamdGaussianFactorGraph(linear)
        improved = False
        while lam <= lambda_max:
            if lam < gauss_newton_below:
                system = linear
            else:
                system = linear.clone()
                system.push_back(damping(lam))
            try:
                delta = system.optimize(ordering)
            except RuntimeError:  # indeterminant even with this damping: damp more
                lam = max(lam * 10.0, gauss_newton_below)  # from a Gauss-Newton step: damp at once
                continue
            candidate = values.retract(delta)
            new_error = graph.error(candidate)
            if np.isfinite(new_error) and new_error <= error:
                improved = True
                decrease = error - new_error
                values, error = candidate, new_error
                lam = max(lam / 10.0, 1e-12)
                break
            lam = max(lam * 10.0, gauss_newton_below)
        if progress is not None:
            progress(iteration, error, lam)
        if not improved:
            converged = True  # no damped step lowers the error: at a minimum to working precision
            break
        if decrease <= absolute_tolerance or decrease <= relative_tolerance * max(error, 1e-300):
            converged = True
            break
    linearized = graph.linearize(values)
    return SolveResult(values, iteration, initial_error, error, converged, linearized)


def marginal_covariance(linear: gtsam.GaussianFactorGraph, values: gtsam.Values, key: int) -> np.ndarray:
    """Covariance of ``key`` from a linearised graph; a clear error where it is not determined."""
    try:
        cov = gtsam.Marginals(linear, values).marginalCovariance(key)
    except RuntimeError as exc:  # GTSAM raises IndeterminantLinearSystemException
        raise ObservabilityError(
            f"variable {gtsam.DefaultKeyFormatter(key)} is not determined by the data ({exc}); "
            "record more distinct orientations or fix parameters with 'free:' in the config"
        ) from None
    if not np.all(np.isfinite(cov)):
        raise ObservabilityError(f"variable {gtsam.DefaultKeyFormatter(key)}: covariance is not finite")
    return np.asarray(cov)
