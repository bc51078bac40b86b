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

from calibgraph import _core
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

    def add_extra(self, entries, bindings: dict, section: str, group: str = "extra") -> None:
        """The config's extra factors (``FactorEntry`` list) bound to this graph's variables."""
        for factor in extra_factors(entries, bindings, section):
            self.add(group, factor)

    def solve(self, *, max_iterations: int = 100, relative_tolerance: float = 1e-8, label: str | None = None,
              values: gtsam.Values | None = None, ordering: list[int] | None = None) -> SolveResult:
        """Levenberg-Marquardt from ``values`` (default: the start values); with a ``label``, a
        long solve shows its progress (an iteration line at most once a second) and every solve
        its outcome."""
        start = time.perf_counter()
        last = [start]

        def progress(iteration: int, error: float, lam: float) -> None:
            now = time.perf_counter()
            if now - last[0] >= 1.0:
                last[0] = now
                log.info("  %s: iteration %d, cost %.6g, lambda %.1e, %.1f s", label, iteration, error, lam,
                         now - start)

        result = levenberg_marquardt(self.graph, self.values if values is None else values,
                                     max_iterations=max_iterations, relative_tolerance=relative_tolerance,
                                     ordering=None if ordering is None else gtsam_ordering(ordering),
                                     progress=progress if label else None)
        if label:
            log.info("  %s: %s after %d iterations, cost %.6g -> %.6g (%.1f s)", label,
                     "converged" if result.converged else "stopped", result.iterations, result.initial_error,
                     result.final_error, time.perf_counter() - start)
        return result

    def residuals(self, group: str, values: gtsam.Values, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A group's unwhitened errors, one row per factor, and the sigmas of each factor's noise
        model (inside its robust kernel, if any): ``raw / sigmas`` are the whitened errors before
        any robust weight. ``width``: for batched factors (rows of ``width`` components each, any
        number a factor), one row per batched row instead, the factors' rows one after another."""
        raw, sigmas = [], []
        for i in self.groups.get(group, ()):
            factor = self.graph.at(i)
            noise = factor.noiseModel()
            base = noise.noise() if isinstance(noise, gtsam.noiseModel.Robust) else noise
            raw.append(np.asarray(factor.unwhitenedError(values)))
            sigmas.append(np.asarray(base.sigmas()))
        if not raw:
            return np.zeros((0, width or 0)), np.zeros((0, width or 0))
        if width is None:
            return np.array(raw), np.array(sigmas)
        return np.concatenate(raw).reshape(-1, width), np.concatenate(sigmas).reshape(-1, width)


def extra_factors(entries, bindings: dict, section: str) -> list[gtsam.NonlinearFactor]:
    """The config's extra factors, each role bound to a variable by name (default: the first)."""
    from calibgraph.errors import ConfigError
    from calibgraph.factors.registry import get_factor

    factors = []
    default = next(iter(bindings))
    for i, entry in enumerate(entries):
        cls = get_factor(entry.name)
        bound = {}
        for variable in cls.variables:
            target = entry.variables.get(variable.role, default)
            if target not in bindings:
                raise ConfigError(
                    f"{section}.factors[{i}].variables.{variable.role} = {target!r}: "
                    f"this stage has: {', '.join(bindings)}"
                )
            bound[variable.role] = bindings[target]
        try:
            factors.append(cls.from_config(bound, entry.params).gtsam_factor())
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{section}.factors[{i}] ({entry.name}): bad params {entry.params}: {exc}") from None
    return factors


class Covariances:
    """Marginal covariances of every variable from a solve's final linearisation.

    The linear graph is eliminated by QR (square-root information, so the conditioning is that of
    the Jacobian, not of its square) in a COLAMD order with the constants (``last``) eliminated
    last, and the covariance blocks on the filled pattern of ``R`` are recovered from the Bayes net
    by back-substitution (Kaess and Dellaert, "Covariance recovery from a square root information
    matrix for data association", RAS 2009): for each conditional ``R x_F + S x_S = d``, in
    reverse order, ``Σ_FS = -R⁻¹ S Σ_SS`` and ``Σ_FF = R⁻¹ (R⁻ᵀ - S Σ_SF)``. The cost is linear
    in the number of variables for a trajectory; GTSAM's ``Marginals`` (Cholesky) fails on the
    flight graph's dynamic range (bias random walks against metre-level GPS).
    """

    def __init__(self, result: SolveResult, last: list[int] = (), ordering: list[int] | None = None):
        """``ordering``: an elimination order of every key (the constants last); default COLAMD
        with ``last`` constrained to the end."""
        linear, values = result.linearized, result.values
        tangent = values.localCoordinates(values)
        size = {key: tangent.at(key).size for key in values.keys()}
        last = [k for k in last if k in size]
        try:
            if ordering is not None:
                ordering = gtsam_ordering(ordering)
            elif last:
                ordering = gtsam.Ordering.ColamdConstrainedLastGaussianFactorGraph(linear, gtsam.KeyVector(last))
            else:
                ordering = gtsam.Ordering.ColamdGaussianFactorGraph(linear)
            net = linear.eliminateSequential(ordering, gtsam.EliminateQR)
        except RuntimeError as exc:
            raise ObservabilityError(f"the graph is not determined by the data ({_short(exc)}); the log lacks "
                                     "motion or absolute measurements for some state") from None
        self._marginal: dict[int, np.ndarray] = {}
        n = net.size()
        keys = [list(net.at(i).keys()) for i in range(n)]
        position = {k[0]: i for i, k in enumerate(keys)}
        dims = np.array([size[k[0]] for k in keys], dtype=np.int64)
        parents = np.array([position[p] for k in keys for p in k[1:]], dtype=np.int64)
        parent_offsets = np.r_[0, np.cumsum([len(k) - 1 for k in keys])].astype(np.int64)
        # R and S of every conditional, whitened, into two flat arrays (filled in place: a long
        # flight's Bayes net is hundreds of MB, and each copy of it counts)
        R_offsets = np.r_[0, np.cumsum(dims * dims)].astype(np.int64)
        S_offsets = np.r_[0, np.cumsum([d * sum(size[p] for p in k[1:]) for d, k in zip(dims, keys)])].astype(np.int64)
        R_flat, S_flat = np.empty(R_offsets[-1]), np.empty(S_offsets[-1])
        for i, k in enumerate(keys):
            cond = net.at(i)
            R = np.asarray(cond.R())
            S = np.asarray(cond.S()) if len(k) > 1 else np.zeros((len(R), 0))
            model = cond.get_model()
            if model is not None and not model.isUnit():  # whiten: the recovery wants unit noise
                w = 1.0 / np.asarray(model.sigmas())
                R, S = w[:, None] * R, w[:, None] * S
            R_flat[R_offsets[i]:R_offsets[i + 1]] = R.ravel()
            S_flat[S_offsets[i]:S_offsets[i + 1]] = S.ravel()
        del net, cond
        try:
            flat = _core.recover_covariances(dims, parents, parent_offsets, R_flat, R_offsets, S_flat, S_offsets)
        except ValueError as exc:
            raise ObservabilityError(f"the graph is not determined by the data ({exc})") from None
        for i, k in enumerate(keys):
            d = dims[i]
            self._marginal[k[0]] = flat[R_offsets[i]:R_offsets[i + 1]].reshape(d, d)

    def of(self, key: int) -> np.ndarray:
        cov = self._marginal.get(key)
        if cov is None:
            raise ObservabilityError(f"variable {gtsam.DefaultKeyFormatter(key)} is not in the graph")
        if not np.all(np.isfinite(cov)):
            raise ObservabilityError(f"variable {gtsam.DefaultKeyFormatter(key)}: covariance is not finite")
        return cov

    def sigma(self, key: int) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.of(key)), 0.0, None))

def gtsam_ordering(keys: list[int]) -> gtsam.Ordering:
    """A ``gtsam.Ordering`` of ``keys``, in that order."""
    order = gtsam.Ordering()
    for key in keys:
        order.push_back(key)
    return order


def _short(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return text.split(" Thrown when")[0]
