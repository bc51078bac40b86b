"""Accelerometer self-calibration: T_a, K_a, b_a from the gravity norm in every static pose.

Tedaldi, Pretto, Menegatti, ICRA 2014, Sec. IV-B. With ``a = T K (raw - b)`` the calibrated
specific force, every static sample satisfies ``||a|| = g``; one batched factor holds the
residuals ``g - ||a||`` of all static samples (or of the interval means). The static detector's
threshold multiplier is swept and the set with the lowest cost *per residual* is kept (an
unnormalised cost would favour the multipliers that find fewer intervals).

No initial guess is asked for: the data are first mapped to m/s^2 by an axis-aligned ellipsoid
fit of the interval means (the *prescale* ``x~ = K0 (raw - b0)``); the solver's variable is the
calibration of ``x~``, which is composed with the prescale into the physical result.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Sequence

import gtsam
import numpy as np

from calibgraph.dataset import Stream
from calibgraph.errors import ConfigError, ObservabilityError
from calibgraph.factors import Binding, get_factor
from calibgraph.factors.robust import RowKernel
from calibgraph.statistics import chi2_quantile, interval_variance_factor
from calibgraph.factors.triad_norm import TriadNormFactor
from calibgraph.graph import Graph
from calibgraph.solver import SolveResult
from calibgraph.sphere import pose_faces
from calibgraph.triad import CalibratedTriad, TriadModel
from calibgraph.pipelines.stages.static_detection import StaticDetector, StaticIntervals

log = logging.getLogger(__name__)

VARIABLE = "accel.intrinsics"
MODEL = TriadModel("upper")


@dataclass(frozen=True)
class Prescale:
    """``x~ = K0 (raw - b0)`` in m/s^2: the starting point found from the data."""

    K0: np.ndarray
    b0: np.ndarray
    units: str  # what the raw readings look like: "m/s^2", "g", "mg" or "counts"

    def apply(self, raw: np.ndarray) -> np.ndarray:
        return (raw - self.b0) * self.K0

    def affine(self, m: int = 3) -> tuple[np.ndarray, np.ndarray]:
        """physical theta = offset + scale * theta over the prescaled reading (see compose), for
        a T of ``m`` misalignment terms."""
        return np.concatenate([np.ones(m), self.K0, 1.0 / self.K0]), np.concatenate([np.zeros(m + 3), self.b0])

    def compose(self, theta: np.ndarray, cov: np.ndarray, m: int = 3) -> tuple[np.ndarray, np.ndarray]:
        """Physical parameters of raw: T K (K0 (raw - b0) - b) = T (K K0) (raw - (b0 + b / K0))."""
        scale, offset = self.affine(m)
        return offset + scale * theta, cov * np.outer(scale, scale)


def _units_of(scale: np.ndarray) -> str:
    s = float(np.median(scale))
    for name, nominal in (("m/s^2", 1.0), ("g", 9.80665), ("mg", 9.80665e-3)):
        if 0.8 < s / nominal < 1.25:
            return name
    return "counts"


def initial_guess(means: np.ndarray, g: float) -> Prescale:
    """Axis-aligned ellipsoid ``sum_j K0_j^2 (x_j - b0_j)^2 = g^2`` through the interval means.

    Linear least squares on ``sum_j p_j x_j^2 + q_j x_j = 1`` (data centred and scaled first);
    falls back to per-axis (max + min) / 2 and (max - min) / 2 where the fit is not an ellipsoid.
    """
    centre, spread = means.mean(axis=0), means.std(axis=0) + 1e-300
    z = (means - centre) / spread
    A = np.hstack([z * z, z])
    sol, *_ = np.linalg.lstsq(A, np.ones(len(z)), rcond=None)
    p, q = sol[:3], sol[3:]
    if np.all(p > 0):
        c = -q / (2.0 * p)
        G = 1.0 + np.sum(p * c * c)
        if G > 0:
            b0 = centre + c * spread
            K0 = g * np.sqrt(p / G) / spread
            return Prescale(K0, b0, _units_of(K0))
    lo, hi = means.min(axis=0), means.max(axis=0)
    b0, K0 = (hi + lo) / 2.0, 2.0 * g / np.maximum(hi - lo, 1e-300)
    return Prescale(K0, b0, _units_of(K0))


def check_directions(means: np.ndarray, path: Any) -> None:
    """Refuse when the poses leave a direction unexplored (its scale and bias are not observable).

    Static means on a sphere (or ellipsoid) spread in all three directions; poses that only turn
    about one axis put them on a circle, flat in one direction.
    """
    w, v = np.linalg.eigh(np.cov((means - means.mean(axis=0)).T))
    if w[0] < 0.01 * w[-1]:
        axis = v[:, 0] * np.sign(v[np.argmax(np.abs(v[:, 0])), 0])
        raise ObservabilityError(
            f"{path}: the static poses do not spread along [{axis[0]:+.2f}, {axis[1]:+.2f}, {axis[2]:+.2f}] "
            f"(spread {np.sqrt(w[0] / w[-1]):.3f} of the largest, 0.1 needed): the scale and bias of that axis are not "
            "observable; hold the sensor with each face up and down, 30-50 orientations in all"
        )


@dataclass
class SweepEntry:
    multiplier: float
    intervals: int
    residuals: int
    cost_per_residual: float | None  # None: skipped (too few intervals)
    rms: float | None
    variance_factor: float | None = None  # the a-posteriori factor its covariance is scaled by
    log_det: float | None = None  # log det of its covariance at the factor the 99 % test gives: the least is kept
    faces: int | None = None  # faces of the sensor (+-x, +-y, +-z) its poses put up


@dataclass
class AccelResult(CalibratedTriad):
    model = MODEL
    theta: np.ndarray  # physical [alpha_yz, alpha_zy, alpha_zx, K_x, K_y, K_z, b_x, b_y, b_z]
    cov: np.ndarray  # its covariance (zeros on fixed components)
    prescale: Prescale
    intervals: StaticIntervals
    residual_rms: float  # m/s^2, over the residuals of the solve
    residual_rms_before: float
    noise_sigma: float  # m/s^2 per sample
    variance_factor: float  # applied to the covariance: 1, or the a-posteriori factor where the 99% global test rejects
    sweep: list[SweepEntry]
    iterations: int
    converged: bool
    residual_mode: str
    gravity: float
    detector: StaticDetector
    state: np.ndarray  # the solver's variable: free components of theta over the prescaled reading
    mask: np.ndarray  # which components of theta are free
    rows: np.ndarray  # the factor's rows (prescaled) and their sigmas, for a joint graph
    row_sigma: np.ndarray
    kernel: RowKernel
    gravity_sigma: float = 0.0  # m/s^2, 1-sigma of the gravity value used (its part is in cov)
    gravity_source: str = ""
    sample_factor: float = 1.0  # the per-sample residuals' variance over the noise model's (not applied)

    def gravity_share(self) -> np.ndarray:
        """The share of each K's variance that the gravity value's uncertainty makes."""
        m = self.model.m
        total = np.diag(self.cov)[m : m + 3]
        part = (self.theta[m : m + 3] * self.gravity_sigma / self.gravity) ** 2
        return np.divide(part, total, out=np.zeros(3), where=total > 0)


def free_mask(model: TriadModel, free: Sequence[str], section: str) -> np.ndarray:
    mask = model.group_mask(free)
    if not mask.any():
        raise ConfigError(f"{section}.free is empty: name at least one of T, K, b")
    return mask


def _solve(rows: np.ndarray, sigma: np.ndarray, g: float, cfg: Any, solver: Any, mask: np.ndarray,
           prescale: Prescale) -> tuple[SolveResult, int]:
    key = gtsam.symbol("a", 0)
    fixed = MODEL.identity()
    kernel = RowKernel(cfg.robust.kernel, cfg.robust.k)
    if cfg.factor == TriadNormFactor.name:
        factor = TriadNormFactor(key, rows, g, sigma, model=MODEL, free=mask, fixed=fixed, kernel=kernel)
    else:  # a plugin's norm factor, built from the same parameters
        binding = Binding.free_part(key, MODEL.names, fixed, mask)
        factor = get_factor(cfg.factor).from_config(
            {"intrinsics": binding},
            {"samples": rows, "norm": g, "sigma": sigma, "structure": MODEL.structure,
             "robust": {"kind": kernel.kind, "k": kernel.k}},
        )
    graph = Graph()
    graph.insert(key, fixed[mask])
    graph.add("norm", factor.gtsam_factor())
    graph.add_extra(cfg.factors, {VARIABLE: Binding.free_part(key, MODEL.names, fixed, mask, *prescale.affine())},
                    "accelerometer")
    result = graph.solve(max_iterations=solver.max_iterations, relative_tolerance=solver.relative_tolerance)
    return result, key


def _rows(x: np.ndarray, intervals: StaticIntervals, mode: str, per_interval: int | None, sigma: float):
    """Rows of the factor, their sigmas, and the interval each row belongs to."""
    if mode == "interval_mean":
        return intervals.means(x), sigma / np.sqrt(intervals.lengths()), np.arange(len(intervals))
    index = intervals.central(per_interval)
    group = np.concatenate([np.full(len(i), k) for k, i in enumerate(index)])
    rows = x[np.concatenate(index)]
    return rows, np.full(len(rows), sigma), group


def gravity_covariance(theta: np.ndarray, gravity: float, sigma: float, mask: np.ndarray, m: int = 3) -> np.ndarray:
    """The covariance the gravity value's uncertainty adds to theta: ``||T K (raw - b)|| = g`` holds
    for ``K`` scaled with ``g`` and ``T``, ``b`` unchanged, so ``dK/dg = K / g``, the same error on all
    three scales (fully correlated). Zero where ``K`` is held fixed."""
    J = np.zeros(len(theta))
    J[m : m + 3] = theta[m : m + 3] / gravity
    J[~mask] = 0.0
    return np.outer(J, J) * sigma**2


def faces_up(force: np.ndarray, group: np.ndarray) -> int:
    """How many of the six faces (+-x, +-y, +-z) the poses turn up: a pose's face is the axis
    nearest its mean specific force (up: the force a still sensor reads points up)."""
    total = np.stack([np.bincount(group, weights=force[:, j]) for j in range(3)], axis=1)
    return len(np.unique(pose_faces(total)))


def dropped_summary(candidates: list[tuple[float, StaticIntervals]], kept: StaticIntervals, static: Any) -> str:
    """One line on the still periods the kept detection leaves out, and why; '' if none."""
    short = kept.too_short
    most = max(len(iv) for _, iv in candidates)
    parts = []
    if short:
        spans = ", ".join(f"{t:.1f}" for t, _ in short[:6]) + (", ..." if len(short) > 6 else "")
        lengths = [d for _, d in short]
        span = f"{min(lengths):.2f}-{max(lengths):.2f} s" if len(short) > 1 else f"{lengths[0]:.2f} s"
        parts.append(f"{len(short)} still period{'s' if len(short) > 1 else ''} shorter than static.min_duration = "
                     f"{static.min_duration:g} s ({span}, at t = {spans} s) not used as poses")
    if most > len(kept):
        parts.append(f"{most - len(kept)} more the detector finds at another threshold would leave the result less "
                     "well determined (static.multipliers)")
    return "; ".join(parts)


@dataclass
class _Candidate:
    """One detection of the sweep, solved and assessed."""

    intervals: StaticIntervals
    result: SolveResult
    key: int
    rows: np.ndarray
    row_sigma: np.ndarray  # at the calibrated noise
    theta: np.ndarray
    noise_sigma: float  # m/s^2 per sample, calibrated
    poses_factor: float  # the poses' means' variance factor, as estimated
    poses_dof: int
    cov: np.ndarray  # the free components' covariance at the noise model, before any factor
    entry: SweepEntry

    @property
    def variance_factor(self) -> float:
        return max(1.0, self.poses_factor)

    @property
    def cov_free(self) -> np.ndarray:
        return self.cov * self.variance_factor


def choose(done: list[_Candidate]) -> _Candidate:
    """The detection that determines the calibration best: the least log det of its covariance,
    each at a common variance factor (the least any detection shows) unless the 99 % test says
    its own is larger (it took in motion, say). Estimated from some 20 dof, the factor scatters by
    +-30 %: comparing the estimates themselves would prefer a detection whose factor came out
    low by chance (or one with fewer poses, whose test is laxer) over one with more poses."""
    common = max(1.0, min(c.poses_factor for c in done))
    for c in done:
        own = c.poses_factor * c.poses_dof > chi2_quantile(0.99, c.poses_dof) * common if c.poses_dof > 0 else False
        sign, log_det = np.linalg.slogdet(c.cov * (c.variance_factor if own else common))
        c.entry.log_det = float(log_det) if sign > 0 else float("inf")
    return min(done, key=lambda c: c.entry.log_det)


def _assess(m: float, intervals: StaticIntervals, result: SolveResult, key: int, rows: np.ndarray,
            row_sigma: np.ndarray, ratio: float, noise_sigma: float, group: np.ndarray, theta: np.ndarray,
            params: int, gravity: float, accel: Any, kernel: RowKernel) -> _Candidate:
    """How well a detection determines the calibration; ``ratio``: the calibrated noise over the
    ``row_sigma`` (and ``noise_sigma``) the solve used.

    In ``sample`` mode the variance factor is the poses' means' (each pose's mean residual against
    ``sigma / sqrt(n)``, with ``len(intervals) - params`` dof), applied wherever it exceeds 1: hand
    tremor and vibration make single samples scatter more than the still start did, and they
    average out within a pose only in part (a 4 Hz tremor over 1 s leaves a mean about its own
    size); only the poses' means determine the calibration, and their scatter says how well. With
    some 20 dof a 99 % test would pass factors up to 1.8, so the factor is not left to the test.
    The single samples' factor is kept for the summary (``SweepEntry.cost_per_residual``).
    """
    sigma = row_sigma * ratio
    residuals = gravity - np.linalg.norm(MODEL.apply(theta, rows), axis=1)
    dof = len(rows) - params
    sample_factor = 2.0 * float(np.sum(kernel.rho(residuals / sigma))) / dof if dof > 0 else 1.0
    if accel.residual == "sample":
        poses, poses_dof = interval_variance_factor(residuals, sigma, group, params, kernel), len(intervals) - params
    else:  # the rows are the poses' means
        poses, poses_dof = sample_factor, dof
    entry = SweepEntry(m, len(intervals), len(rows), sample_factor, float(np.sqrt(np.mean(residuals**2))),
                       max(1.0, poses), None, faces_up(MODEL.apply(theta, rows), group))
    return _Candidate(intervals, result, key, rows, sigma, theta, noise_sigma * ratio, poses, poses_dof,
                      result.covariance(key) * ratio**2, entry)


def calibrate(stream: Stream, *, gravity: float, static: Any, accel: Any, solver: Any, gravity_sigma: float = 0.0,
              gravity_source: str = "") -> AccelResult:
    """Calibrate the accelerometer ``stream`` (raw readings in any units); ``gravity_sigma``: the
    1-sigma of ``gravity`` (m/s^2), added to the scales' covariance."""
    detector = StaticDetector.from_stream(stream, static.init_duration, static.window)
    raw = np.ascontiguousarray(stream.values, dtype=float)
    candidates = [(m, detector.intervals(m, static.min_duration)) for m in static.multipliers]
    usable = [(m, iv) for m, iv in candidates if len(iv) >= static.min_intervals]
    if not usable:
        best_m, best_iv = max(candidates, key=lambda c: len(c[1]))
        raise ObservabilityError(
            f"{stream.path}: found at most {len(best_iv)} static interval{'' if len(best_iv) == 1 else 's'} (threshold multiplier {best_m:g}); "
            f"{static.min_intervals} are needed to determine the 9 accelerometer parameters "
            f"(static.min_intervals): hold the sensor still in 30-50 orientations, {static.min_duration:g} s or more each, "
            "or check static.window and static.init_duration"
        )
    # Starting point from the intervals of the first usable multiplier.
    first_m, first_iv = usable[0]
    raw_means = first_iv.means(raw)
    check_directions(raw_means, stream.path)
    prescale = initial_guess(raw_means, gravity)
    if prescale.units == "m/s^2":  # already SI: calibrate the reading itself
        prescale = Prescale(np.ones(3), np.zeros(3), "m/s^2")
    x = np.ascontiguousarray(prescale.apply(raw))

    init_norm = np.linalg.norm(x[: detector.init_end], axis=1)
    sigma = float(accel.noise_sigma) if accel.noise_sigma != "auto" else float(np.std(init_norm, ddof=1))
    mask = free_mask(MODEL, accel.free, "accelerometer")
    log.info("accelerometer: %d samples, raw units look like %s; noise %.3g m/s^2 per sample",
             stream.count, prescale.units, sigma)

    auto = accel.noise_sigma == "auto"
    kernel = RowKernel(accel.robust.kernel, accel.robust.k)
    params = int(mask.sum())
    sweep: list[SweepEntry] = []
    done: list[_Candidate] = []
    for m, intervals in candidates:
        if len(intervals) < static.min_intervals:
            sweep.append(SweepEntry(m, len(intervals), 0, None, None))
            continue
        rows, row_sigma, group = _rows(x, intervals, accel.residual, static.samples_per_interval, sigma)
        result, key = _solve(rows, row_sigma, gravity, accel, solver, mask, prescale)
        theta = MODEL.identity()
        theta[mask] = result.values.atVector(key)
        # noise_sigma auto is the still start's spread of |raw|; the residuals are in calibrated
        # units, so take it again through this calibration (K is 1 +- a few %: chi-square 4 % off)
        ratio = (float(np.std(np.linalg.norm(MODEL.apply(theta, x[: detector.init_end]), axis=1), ddof=1)) / sigma
                 if auto else 1.0)
        c = _assess(m, intervals, result, key, rows, row_sigma, ratio, sigma, group, theta, params, gravity, accel,
                    kernel)
        sweep.append(c.entry)
        done.append(c)
    best = choose(done)
    for e in sweep:
        if e.log_det is None:
            log.info("  multiplier %4.1f: %2d intervals, too few", e.multiplier, e.intervals)
        else:
            log.info("  multiplier %4.1f: %2d intervals, %5d residuals, cost/residual %.4g, rms %.3g m/s^2, variance "
                     "factor %.3g, log det %.2f", e.multiplier, e.intervals, e.residuals, e.cost_per_residual, e.rms,
                     e.variance_factor, e.log_det)
    m, intervals, result, key = best.entry.multiplier, best.intervals, best.result, best.key
    rows, theta = best.rows, best.theta
    row_sigma, variance_factor, sigma = best.row_sigma, best.variance_factor, best.noise_sigma
    if len(rows) - params <= 0:
        raise ObservabilityError(f"{stream.path}: {len(rows)} residuals for {params} parameters")
    cov = np.zeros((MODEL.size, MODEL.size))
    cov[np.ix_(mask, mask)] = best.cov_free
    phys, phys_cov = prescale.compose(theta, cov)
    phys_cov = phys_cov + gravity_covariance(phys, gravity, gravity_sigma, mask)
    before = float(np.sqrt(np.mean((gravity - np.linalg.norm(rows, axis=1)) ** 2)))
    after = float(np.sqrt(np.mean((gravity - np.linalg.norm(MODEL.apply(theta, rows), axis=1)) ** 2)))
    log.info("accelerometer: kept multiplier %g (%d intervals, the best determined); rms %.3g -> %.3g m/s^2",
             m, len(intervals), before, after)
    summary = dropped_summary(candidates, intervals, static)
    if summary:
        log.warning("accelerometer: %s", summary)
    sample_factor = best.entry.cost_per_residual
    if sample_factor > 2.0 and variance_factor < sample_factor:
        log.info("accelerometer: the residuals of single samples are %.3g x the still start's noise (tremor or "
                 "vibration in the poses), while the poses' means agree with the noise model (factor %.3g): the "
                 "covariance is from the poses' means", sample_factor, variance_factor)
    return AccelResult(
        phys, phys_cov, prescale, intervals, after, before, sigma, variance_factor, sweep,
        result.iterations, result.converged, accel.residual, gravity, detector,
        theta[mask], mask, rows, row_sigma, kernel, gravity_sigma, gravity_source, sample_factor,
    )
