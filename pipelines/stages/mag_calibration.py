"""Magnetometer self-calibration: soft iron T_m K_m and hard iron b_m from the field's constant norm.

However the vehicle is turned, the local magnetic field has one strength, so every calibrated
reading ``m = T K (raw - b)`` has the same norm ``F`` (1, or the local field strength when the
config gives one). One batched factor (:class:`~calibgraph.factors.triad_norm.TriadNormFactor`)
holds ``F - ||m||`` for every sample, each row through a robust kernel (Cauchy by default:
hand-rotated recordings hold spikes from motors, cables and steel nearby).

``T`` is symmetric with unit diagonal (``t_xy, t_xz, t_yz``) and ``K`` diagonal: 6 soft-iron
terms, the classic ellipsoid, and 3 hard-iron terms ``b``. The norm constrains ``(T K)^T (T K)``
only, which has 6 degrees of freedom: a rotation of the calibrated frame is invisible to it. The
symmetric ``T`` is what fixes that gauge. A general ``T`` (6 terms) adds the 3 rotational terms,
which only the direction of gravity can tell (see :mod:`.mag_alignment`); it needs the
accelerometer stream.

No initial guess is asked for: a closed-form algebraic fit of a general quadric (10 coefficients,
the smallest right singular vector of the design matrix) gives the ellipsoid's centre ``c`` and
shape ``M`` with ``(x - c)^T M (x - c) = 1``; then ``(T K)^T (T K) = F^2 M`` is split into a
symmetric unit-diagonal ``T`` times a diagonal ``K`` by a fixed-point iteration on
``T = sqrtm(K^-1 P K^-1)``. The solver then minimises the geometric norm error. As in the
accelerometer stage the solver's variable is the calibration of the *prescaled* reading
``x~ = K0 (raw - c)`` (K0 isotropic), composed back into the physical result.

Before any fitting the samples are checked for coverage of the sphere of directions
(:mod:`calibgraph.sphere`): a rotation about one axis only, or directions never seen, leave the
soft iron undetermined and are refused with the directions that are missing; ``fallback:
hard_iron`` then keeps ``T = I``, ``K`` isotropic and estimates ``b`` only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import gtsam
import numpy as np

from calibgraph.dataset import Stream
from calibgraph.errors import InputError, ObservabilityError
from calibgraph.exports import GAUSS_PER
from calibgraph.factors import Binding
from calibgraph.factors.robust import RowKernel
from calibgraph.factors.triad_norm import TriadNormFactor
from calibgraph.pipelines.stages.accel_calibration import Prescale, free_mask
from calibgraph.statistics import global_test, interval_variance_factor
from calibgraph.graph import Graph
from calibgraph.sphere import Coverage, coverage, missing_text
from calibgraph.triad import CalibratedTriad, TriadModel

log = logging.getLogger(__name__)

VARIABLE = "mag.intrinsics"

UNIT_ALIASES = {"g": "gauss", "gs": "gauss", "mg": "mgauss", "milligauss": "mgauss", "ut": "uT", "µt": "uT",
                "microtesla": "uT", "nt": "nT", "t": "tesla"}
# Earth's field is 0.22-0.67 gauss; a vehicle's own field and the soft iron widen what a sensor sees.
EARTH_GAUSS = (0.22, 0.67)
PLAUSIBLE_GAUSS = (0.12, 1.2)
# samples spreading less than this (smallest / largest standard deviation) lie in one plane
MIN_SPREAD = 0.1


def unit_name(units: str) -> str:
    """Canonical name of a magnetic unit (``uT``, ``gauss``, ...), or the text as given."""
    text = units.strip()
    return text if text in GAUSS_PER else UNIT_ALIASES.get(text.lower(), text)


def guess_units(radius: float) -> str:
    """The magnetic unit in which a field of ``radius`` looks like Earth's, else ``counts``."""
    for name, gauss in GAUSS_PER.items():
        if PLAUSIBLE_GAUSS[0] <= radius * gauss <= PLAUSIBLE_GAUSS[1]:
            return name
    return "counts"


def sqrtm_spd(P: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(P)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


@dataclass(frozen=True)
class EllipsoidFit:
    """``(x - centre)^T shape (x - centre) = 1``: the algebraic fit of a general quadric."""

    centre: np.ndarray
    shape: np.ndarray  # symmetric positive definite
    used: np.ndarray  # which samples the fit used (the others were trimmed as outliers)

    @property
    def radius(self) -> float:
        """Geometric mean of the semi-axes."""
        return float(np.linalg.det(self.shape) ** (-1.0 / 6.0))

    def matrix(self, norm: float) -> np.ndarray:
        """The symmetric ``A`` with ``||A (x - centre)|| = norm`` on the ellipsoid (its polar form)."""
        return sqrtm_spd(norm * norm * self.shape)


def _quadric(x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre and shape of the least-squares quadric through ``x``, or None if not an ellipsoid."""
    mu = x.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((x - mu) ** 2, axis=1)))) or 1.0
    z = (x - mu) / s
    D = np.column_stack([z * z, 2 * z[:, 0] * z[:, 1], 2 * z[:, 0] * z[:, 2], 2 * z[:, 1] * z[:, 2],
                         2 * z, np.ones(len(z))])
    v = np.linalg.eigh(D.T @ D)[1][:, 0]  # the smallest right singular vector of D (data centred and scaled)
    A = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    g, d = v[6:9], v[9]
    try:
        c = -np.linalg.solve(A, g)
    except np.linalg.LinAlgError:
        return None
    k = float(c @ A @ c - d)
    if k == 0.0 or not np.isfinite(k):
        return None
    M = A / k
    if np.any(np.linalg.eigvalsh(M) <= 0):
        return None
    return mu + s * c, M / (s * s)


def ellipsoid_fit(x: np.ndarray, trim: float = 5.0) -> EllipsoidFit | None:
    """Algebraic ellipsoid fit, refitted once without the samples whose norm error is beyond
    ``trim`` robust sigmas (at most a fifth of them). None when the samples fit no ellipsoid."""
    first = _quadric(x)
    if first is None:
        return None
    centre, shape = first
    A = sqrtm_spd(shape)
    err = 1.0 - np.linalg.norm((x - centre) @ A, axis=1)
    scale = 1.4826 * np.median(np.abs(err - np.median(err)))
    used = np.abs(err) <= max(trim * scale, np.quantile(np.abs(err), 0.8))
    if used.sum() < len(x):
        second = _quadric(x[used])
        if second is not None:
            centre, shape = second
    return EllipsoidFit(centre, shape, used)


def sphere_fit(x: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Centre and radius of the least-squares sphere ``|x|^2 = 2 c.x + d`` (None when degenerate)."""
    mu = x.mean(axis=0)
    z = x - mu
    A = np.column_stack([2 * z, np.ones(len(z))])
    sol, _, rank, sv = np.linalg.lstsq(A, np.sum(z * z, axis=1), rcond=None)
    if rank < 4 or sv[-1] < 1e-6 * sv[0]:
        return None
    c, d = sol[:3], sol[3]
    r2 = d + c @ c
    if r2 <= 0:
        return None
    return mu + c, float(np.sqrt(r2))


def split_symmetric(P: np.ndarray, iterations: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric unit-diagonal ``T`` and diagonal ``K`` with ``(T K)^T (T K) = K T^2 K = P``."""
    k = np.sqrt(np.diag(P))
    T = np.eye(3)
    for _ in range(iterations):
        T = sqrtm_spd(P / np.outer(k, k))
        d = np.diag(T).copy()
        k = k * d
        if np.max(np.abs(d - 1.0)) < 1e-14:
            break
    return T / np.sqrt(np.outer(np.diag(T), np.diag(T))), k


def split_general(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit-diagonal ``T`` and diagonal ``K`` with ``T K = A`` (K = diag A)."""
    k = np.diag(A).copy()
    return A / k[None, :], k


def theta_from_matrix(model: TriadModel, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The theta of ``model`` whose ``T K`` best matches ``A``: for the symmetric structure, the
    one with the same ``(T K)^T (T K)`` (equal norms, frames differing by a rotation)."""
    if model.structure == "symmetric":
        T, k = split_symmetric(A.T @ A)
    else:
        T, k = split_general(A)
    return model.pack(model.misalignment_from_T(T), k, b)


@dataclass
class MagResult(CalibratedTriad):
    theta: np.ndarray  # physical [p (m), K_x, K_y, K_z, b_x, b_y, b_z]
    cov: np.ndarray
    model: TriadModel
    prescale: Prescale
    units: str  # raw units: gauss, mgauss, uT, nT, tesla or counts
    units_note: str  # how the units were found
    field_norm: float  # the calibrated norm
    field_units: str  # its unit ("1": normalised)
    residual_rms: float  # of the norm, in field units, over all samples
    residual_rms_inliers: float  # over the samples within 3 sigma
    residual_rms_initial: float  # the algebraic ellipsoid fit's, over every sample
    residual_rms_initial_inliers: float  # the algebraic fit's over the same samples as residual_rms_inliers
    initial_residuals: np.ndarray  # the algebraic fit's norm residual of each row
    residual_rms_raw: float  # the raw readings', uniformly scaled to the field norm
    noise_sigma: float  # field units per sample
    variance_factor: float
    outliers: int  # samples beyond 5 sigma
    coverage: Coverage
    mode: str  # "soft and hard iron" or "hard iron only (fallback)"
    iterations: int
    converged: bool
    initial_theta: np.ndarray  # physical theta of the algebraic fit (for comparisons)
    state: np.ndarray  # solver variable: free components over the prescaled reading
    mask: np.ndarray
    rows: np.ndarray  # prescaled samples (finite ones)
    row_sigma: np.ndarray
    kernel: RowKernel
    index: np.ndarray  # the stream samples the rows are (non-finite ones dropped)
    notes: list[str] = field(default_factory=list)
    estimation: str = "magnetometer alone"

    def norm_error(self, raw: np.ndarray) -> np.ndarray:
        return self.field_norm - np.linalg.norm(self.apply(raw), axis=1)

    @property
    def theta_prescaled(self) -> np.ndarray:
        theta = self.model.identity()
        theta[self.mask] = self.state
        return theta


def field_strength(field_norm: Any) -> tuple[float, str]:
    """(value, units) of the config's field_norm: a bare number is normalised (units '1')."""
    if isinstance(field_norm, (int, float)):
        return float(field_norm), "1"
    return float(field_norm.value), unit_name(field_norm.units)


def _units(stream: Stream, declared: str, radius: float) -> tuple[str, str]:
    """The raw readings' units and a sentence saying how they were found."""
    if declared != "auto":
        return declared, f"{declared}, as set by magnetometer.units"
    if stream.units not in ("as recorded", "counts"):
        name = unit_name(stream.units)
        g = radius * GAUSS_PER.get(name, np.nan)
        note = f"{name}, as the reader gives them ({stream.source}; {stream.conversion})"
        if np.isfinite(g) and not PLAUSIBLE_GAUSS[0] <= g <= PLAUSIBLE_GAUSS[1]:
            note += (f"; the field's radius is {g:.3g} gauss, outside Earth's {EARTH_GAUSS[0]}-{EARTH_GAUSS[1]} "
                     "gauss: a strong disturbance nearby, or the reader's units are wrong")
        return name, note
    if stream.units == "counts":
        return "counts", f"counts, as the reader gives them ({stream.source}); the exports need physical units"
    guess = guess_units(radius)
    if guess == "counts":
        return guess, (f"the field's radius is {radius:.4g} in the recorded units, which is Earth's field "
                       f"({EARTH_GAUSS[0]}-{EARTH_GAUSS[1]} gauss) in none of gauss, mgauss, uT, nT, tesla: "
                       "taken as raw counts; set magnetometer.units if they are not")
    return guess, (f"{guess}, guessed: the field's radius is {radius:.4g} in the recorded units, Earth's field "
                   f"({EARTH_GAUSS[0]}-{EARTH_GAUSS[1]} gauss) in {guess}; set magnetometer.units if not")


def check_planar(x: np.ndarray, path: Any) -> None:
    """Refuse samples that lie in one plane: the vehicle was turned about one axis only.

    The spread is measured again without the samples far off the first plane found, so that a
    few spikes do not pass for a second axis of rotation.
    """
    c = np.median(x, axis=0)
    w, v = np.linalg.eigh(np.cov((x - c).T))
    d = (x - c) @ v[:, 0]
    near = np.abs(d - np.median(d)) <= 5.0 * max(robust_scale(d), 1e-300)
    if 10 <= near.sum() < len(x):
        w, v = np.linalg.eigh(np.cov((x[near] - x[near].mean(axis=0)).T))
    if w[0] < MIN_SPREAD**2 * w[-1]:
        n = v[:, 0] * np.sign(v[np.argmax(np.abs(v[:, 0])), 0])
        axis = "xyz"[int(np.argmax(np.abs(n)))]
        raise ObservabilityError(
            f"{path}: the magnetometer samples lie in one plane (normal [{n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f}], "
            f"spread {np.sqrt(max(w[0], 0.0) / w[-1]):.3f} of the largest, {MIN_SPREAD} needed): the vehicle was turned "
            f"about body {axis} only, which leaves the soft and hard iron along it unobservable; also tilt it "
            "through every attitude: nose down and up, on each side and upside down"
        )


def _check_samples(stream: Stream, min_samples: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    raw = np.asarray(stream.values, float)
    if raw.ndim != 2 or raw.shape[1] != 3:
        raise InputError(stream.path, f"the {stream.sensor} stream has {raw.shape[1]} columns, not x y z")
    finite = np.all(np.isfinite(raw), axis=1)
    notes = []
    if not finite.all():  # drivers that publish NaN between updates: drop them, go on with the rest
        bad = int((~finite).sum())
        notes.append(f"{stream.path}: dropped {bad} of {len(raw)} magnetometer samples that were NaN or infinite")
        log.warning("magnetometer: %s", notes[-1])
    index = np.flatnonzero(finite)
    x = raw[index]
    if len(x) < min_samples:
        raise InputError(stream.path, f"only {len(x)} magnetometer samples; at least {min_samples} are needed "
                         "(magnetometer.min_samples)", hint="record 30-60 s while turning the vehicle through every attitude")
    spread = np.linalg.norm(x.std(axis=0))
    level = np.linalg.norm(np.median(np.abs(x), axis=0))
    if spread == 0.0 or spread < 1e-9 * max(level, 1e-300):
        what = "0 (no magnetometer data: the sensor is missing, disconnected or not logged)" if level == 0 else \
            f"the same value {x[0].tolist()} (a stuck sensor)"
        raise InputError(stream.path, f"every magnetometer sample is {what}", field=stream.source,
                         hint="check that the log holds magnetometer readings")
    return x, index, notes


def _solve(rows, sigma, norm, model, mask, theta0, kernel, cfg, solver, prescale, path):
    key = gtsam.symbol("m", 0)
    fixed = model.identity()
    factor = TriadNormFactor(key, rows, norm, sigma, model=model, free=mask, fixed=fixed, kernel=kernel)
    graph = Graph()
    graph.insert(key, theta0[mask])
    graph.add("norm", factor.gtsam_factor())
    graph.add_extra(cfg.factors, {VARIABLE: Binding.free_part(key, model.names, fixed, mask,
                                                              *prescale.affine(model.m))}, "magnetometer")
    # the solver damps a singular system rather than raising: an undetermined calibration shows in its
    # covariance, where calibrate() says so in this stage's words
    result = graph.solve(max_iterations=solver.max_iterations, relative_tolerance=solver.relative_tolerance)
    return result, key


def robust_scale(r: np.ndarray) -> float:
    """1.4826 x the median absolute deviation: the sigma of the Gaussian part of ``r``."""
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


# The large-sample variance of robust_scale over the sigma it estimates, times n, for Gaussian
# data: 1 / (4 n phi(q)^2 q^2) with q = Phi^-1(3/4) = 0.6745 (the median absolute deviation's
# asymptotic variance), 1.3605 / n; the sample standard deviation's is 0.5 / n.
MAD_SCALE_VARIANCE = 1.3605


def robust_variance_factor(z: np.ndarray, dof: int, p: float = 0.99) -> float:
    """The a-posteriori variance factor ``robust_scale(z)^2`` of the whitened residuals ``z`` where a
    one-sided test at ``p`` finds it above 1, else 1.

    The MAD's scale is not a sample variance: chi-square quantiles, which hold for one, would
    reject 2.7x too often (its spread is 1.65x a sample variance's; 4-8 % false alarms at a nominal
    1 %). It is tested against its own asymptotic distribution, normal with variance
    ``MAD_SCALE_VARIANCE / n`` about 1."""
    if dof <= 0:
        return 1.0
    scale = robust_scale(z)
    limit = 1.0 + NormalDist().inv_cdf(p) * np.sqrt(MAD_SCALE_VARIANCE / dof)
    return float(scale**2) if scale > limit else 1.0


def blocks(n: int, size: int) -> np.ndarray:
    """Group index of each of n consecutive rows, in blocks of ``size``."""
    return np.arange(n) // max(1, size)


# rows beyond this many sigma are left out of the block means (outliers, not the noise's colour)
BLOCK_CUT = 4.0


def block_variance_test(resid: np.ndarray, sigma: float, size: int, jacobian: np.ndarray) -> float:
    """The a-posteriori variance factor of the means of consecutive blocks of ``size`` rows where the
    99 % chi-square test rejects it, else 1:

        s^2 = sum_g n_g rbar_g^2 / sigma^2 / (G - tr(B H)),   H = J (J^T J)^-1 J^T,

    over the ``G`` blocks, ``rbar_g`` the plain mean of the block's rows within ``BLOCK_CUT``
    sigma, ``B`` the projector onto block means and ``J`` the residuals' Jacobian over the free
    parameters. ``tr(B H) = sum_g s_g^T (J^T J)^-1 s_g / n_g`` (``s_g`` the sum of the block's
    rows of ``J``) is what the fit takes out of the block means: ``params`` where ``J`` is constant
    within a block (a still pose), less for hand-turned samples, whose field direction moves
    within a block (``G - params`` there would bias the factor high: it rejected 0.5 % of 200
    white-noise sessions with ``G - tr(B H)``).

    Coloured noise makes ``rbar_g`` scatter more than ``sigma / sqrt(n_g)``. The means are not
    weighted by the robust kernel: its weights fall on the large residuals, which coloured noise
    makes in runs of one sign, and so hide the colour (AR(1) noise of rho 0.5 in blocks of 20:
    1.97 weighted by Cauchy k = 3 against 2.9 plain over 10 sessions; the covariance then claimed
    1.4x too little)."""
    keep = np.abs(resid) <= BLOCK_CUT * sigma
    _, group = np.unique(blocks(len(resid), size)[keep], return_inverse=True)
    r, J = resid[keep], jacobian[keep]
    count = np.bincount(group).astype(float)
    sums = np.zeros((len(count), J.shape[1]))
    np.add.at(sums, group, J)
    taken = float(np.sum(sums * np.linalg.solve(J.T @ J, sums.T).T, axis=1) @ (1.0 / count))
    dof = len(count) - taken
    if dof <= 0:
        return 1.0
    factor = float(np.sum(np.bincount(group, weights=r) ** 2 / count) / sigma**2 / dof)
    return global_test([(factor, dof)])


def calibrate(stream: Stream, *, field_norm: Any, cfg: Any, coverage_cfg: Any, solver: Any) -> MagResult:
    """Calibrate the magnetometer ``stream`` (raw readings in any units), with the symmetric ``T``.

    The general structure needs the dip factor: :func:`.mag_alignment.align` turns this result
    into it.
    """
    norm, norm_units = field_strength(field_norm)
    x, index, notes = _check_samples(stream, cfg.min_samples)
    check_planar(x, stream.path)
    fit = ellipsoid_fit(x)
    if fit is None and cfg.fallback == "hard_iron":  # a patch of the sphere may fit no ellipsoid, but a sphere
        sphere = sphere_fit(x)
        if sphere is not None:
            fit = EllipsoidFit(sphere[0], np.eye(3) / sphere[1] ** 2, np.ones(len(x), bool))
    if fit is None:
        raise ObservabilityError(
            f"{stream.path}: the magnetometer samples fit no ellipsoid (the quadric through them is not closed): "
            "turn the vehicle through every attitude, away from steel and running motors"
        )
    units, units_note = _units(stream, cfg.units, fit.radius)
    if norm_units != "1" and units in GAUSS_PER and norm_units in GAUSS_PER:
        seen = fit.radius * GAUSS_PER[units] / GAUSS_PER[norm_units]
        if not 0.5 < seen / norm < 2.0:
            notes.append(f"the field's radius is {seen:.4g} {norm_units} against field_norm {norm:g} {norm_units}: "
                         "a scale error over 2x (wrong units, or a disturbed field)")
            log.warning("magnetometer: %s", notes[-1])
    log.info("magnetometer: %d samples; raw units: %s", len(x), units_note)

    # Coverage, from the directions the algebraic fit calibrates the samples to.
    A0 = fit.matrix(1.0)
    u = (x - fit.centre) @ A0
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    cov_sphere = coverage(u[fit.used], coverage_cfg.cells)
    missing = cov_sphere.missing(coverage_cfg.cone_deg)
    poor = cov_sphere.share < coverage_cfg.min_share or bool(missing)
    log.info("magnetometer: the samples cover %.0f%% of the sphere's %d cells", 100 * cov_sphere.share, coverage_cfg.cells)
    model = TriadModel("symmetric")
    mode = "soft and hard iron"
    if poor:
        why = (f"the samples cover {100 * cov_sphere.share:.0f}% of the sphere of directions "
               f"({coverage_cfg.min_share * 100:.0f}% needed, coverage.min_share)"
               + (f"; {missing_text(missing, coverage_cfg.cone_deg)}" if missing else ""))
        if cfg.fallback != "hard_iron":
            raise ObservabilityError(
                f"{stream.path}: {why}: the soft-iron terms are not observable; turn the vehicle so that the field "
                "is seen along those directions, or set magnetometer.fallback: hard_iron to estimate the hard iron only"
            )
        mode = "hard iron only (fallback: coverage too poor for the soft iron)"
        notes.append(f"{stream.path}: {why}: estimated the hard iron only (magnetometer.fallback: hard_iron)")
        log.warning("magnetometer: %s", notes[-1])

    if mode.startswith("hard iron"):
        sphere = sphere_fit(x[fit.used])
        centre, radius = sphere if sphere is not None else (fit.centre, fit.radius)
        prescale = Prescale(np.full(3, norm / radius), centre, units)
        mask = model.group_mask(["b"])
        theta0 = model.identity()
    else:
        prescale = Prescale(np.full(3, norm / fit.radius), fit.centre, units)
        mask = free_mask(model, cfg.free, "magnetometer")
        A = fit.matrix(norm) / prescale.K0[0]
        theta0 = theta_from_matrix(model, A, np.zeros(3))
    rows = np.ascontiguousarray(prescale.apply(x))
    initial_theta, _ = prescale.compose(theta0, np.zeros((model.size, model.size)), model.m)
    init_err = norm - np.linalg.norm(model.apply(theta0, rows), axis=1)
    kernel = RowKernel(cfg.robust.kernel, cfg.robust.k)
    auto = cfg.noise_sigma == "auto"
    sigma = robust_scale(init_err) if auto else float(cfg.noise_sigma)
    sigma = max(sigma, 1e-12 * norm)

    result, key = _solve(rows, sigma, norm, model, mask, theta0, kernel, cfg, solver, prescale, stream.path)
    theta = model.identity()
    theta[mask] = result.values.atVector(key)
    resid = norm - np.linalg.norm(model.apply(theta, rows), axis=1)
    rescale = 1.0  # of the covariance, for a noise estimate that changed too little to solve again
    if auto:  # the start's residuals hold its model error: take the noise from the solution's
        new_sigma = max(robust_scale(resid), 1e-12 * norm)
        if abs(new_sigma / sigma - 1.0) > 0.02:
            result, key = _solve(rows, new_sigma, norm, model, mask, theta, kernel, cfg, solver, prescale,
                                 stream.path)
            theta[mask] = result.values.atVector(key)
            resid = norm - np.linalg.norm(model.apply(theta, rows), axis=1)
        else:
            rescale = (new_sigma / sigma) ** 2
        sigma = new_sigma
    row_sigma = np.full(len(rows), sigma)

    params = int(mask.sum())
    dof = len(rows) - params
    if dof <= 0:
        raise ObservabilityError(f"{stream.path}: {len(rows)} samples for {params} parameters")
    # Global test: the noise's robust scale (outliers do not count), and the scatter of the means
    # of consecutive blocks, which catches noise that is not white (filtered sensors, slow drifts).
    jacobian = TriadNormFactor(key, rows, norm, sigma, model=model, free=mask, fixed=model.identity()).evaluate(
        theta[mask])[1]
    variance_factor = max(robust_variance_factor(resid / sigma, dof),
                          block_variance_test(resid, sigma, cfg.block_samples, jacobian))
    try:
        cov_free = result.covariance(key) * (variance_factor * rescale)
    except ObservabilityError:
        raise ObservabilityError(
            f"{stream.path}: the magnetometer calibration is not determined by the samples (the solver's system is "
            "singular): turn the vehicle through every attitude, or fix parameters with magnetometer.free"
        ) from None
    cov = np.zeros((model.size, model.size))
    cov[np.ix_(mask, mask)] = cov_free
    phys, phys_cov = prescale.compose(theta, cov, model.m)
    inliers = np.abs(resid) <= 3.0 * sigma * np.sqrt(variance_factor)
    raw_norm = np.linalg.norm(x, axis=1)
    before_raw = norm - raw_norm * (norm / np.median(raw_norm))
    out = MagResult(
        theta=phys, cov=phys_cov, model=model, prescale=prescale, units=units, units_note=units_note,
        field_norm=norm, field_units=norm_units,
        residual_rms=float(np.sqrt(np.mean(resid**2))),
        residual_rms_inliers=float(np.sqrt(np.mean(resid[inliers] ** 2))),
        residual_rms_initial=float(np.sqrt(np.mean(init_err**2))),
        residual_rms_initial_inliers=float(np.sqrt(np.mean(init_err[inliers] ** 2))), initial_residuals=init_err,
        residual_rms_raw=float(np.sqrt(np.mean(before_raw**2))),
        noise_sigma=sigma, variance_factor=variance_factor,
        outliers=int(np.count_nonzero(np.abs(resid) > 5.0 * sigma)), coverage=cov_sphere, mode=mode,
        iterations=result.iterations, converged=result.converged, initial_theta=initial_theta,
        state=theta[mask].copy(), mask=mask, rows=rows, row_sigma=row_sigma, kernel=kernel, index=index, notes=notes,
    )
    log.info("magnetometer: %s; norm rms over the %d samples within 3 sigma %.3g (algebraic fit) -> %.3g %s (%d "
             "beyond 5 sigma)", mode, int(inliers.sum()), out.residual_rms_initial_inliers, out.residual_rms_inliers,
             norm_units if norm_units != "1" else "(normalised)", out.outliers)
    return out
