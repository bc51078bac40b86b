"""Gyroscope self-calibration from gyroscope-accelerometer consistency (Tedaldi et al., Sec. IV-C).

Between consecutive static poses the calibrated rate ``T_g K_g (raw - b_g)`` is integrated
(RK4 on the quaternion) and must turn the gravity direction that the calibrated accelerometer
saw in one pose into the direction it sees in the next. Still poses add that the calibrated
rate is zero there, which fixes the bias. As for the accelerometer, no initial guess is asked
for: the data are first mapped to rad/s by one scale found from the data (a 1-D search on the
same residuals) and the mean of the initial still period (the *prescale*).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np

from calibgraph import _core
from calibgraph.dataset import Stream
from calibgraph.errors import InputError, ObservabilityError
from calibgraph.factors import Binding
from calibgraph.factors.gyro_gravity import GyroGravityFactor
from calibgraph.factors.zero_rate import ZeroRateFactor
from calibgraph.graph import Graph
from calibgraph.pipelines.stages.accel_calibration import AccelResult, free_mask
from calibgraph.statistics import global_test
from calibgraph.triad import CalibratedTriad, TriadModel

log = logging.getLogger(__name__)

VARIABLE = "gyro.intrinsics"
MODEL = TriadModel("general")


@dataclass(frozen=True)
class GyroPrescale:
    """``w~ = s (raw - b0)`` in rad/s: one scale for the three axes and the still-period mean."""

    s: float
    b0: np.ndarray
    units: str  # "rad/s", "deg/s", "mrad/s" or "counts"

    def apply(self, raw: np.ndarray) -> np.ndarray:
        return (raw - self.b0) * self.s

    def affine(self) -> tuple[np.ndarray, np.ndarray]:
        """physical theta = offset + scale * theta over the prescaled rate (see compose)."""
        m = MODEL.m
        return (np.concatenate([np.ones(m), np.full(3, self.s), np.full(3, 1.0 / self.s)]),
                np.concatenate([np.zeros(m + 3), self.b0]))

    def compose(self, theta: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Physical parameters of raw: T K (s (raw - b0) - b) = T (K s) (raw - (b0 + b / s))."""
        scale, offset = self.affine()
        return offset + scale * theta, cov * np.outer(scale, scale)


@dataclass
class Pairs:
    """Consecutive static poses, as gyro sample ranges and accelerometer interval indices."""

    begin: np.ndarray  # gyro index of the last sample of pose i
    end: np.ndarray  # gyro index of the first sample of pose i+1
    index: np.ndarray  # i, into the accelerometer's intervals
    dropped: list[str]
    span_first: np.ndarray | None = None  # the poses' spans (in-pose motion carried): first sample of pose i
    span_last: np.ndarray | None = None  # and last sample of pose i+1; None: each pose's ends taken as its mean


@dataclass
class GyroResult(CalibratedTriad):
    model = MODEL
    theta: np.ndarray  # physical [t_xy, t_xz, t_yx, t_yz, t_zx, t_zy, K_x, K_y, K_z, b_x, b_y, b_z]
    cov: np.ndarray
    prescale: GyroPrescale
    pairs: Pairs
    angles_before_deg: np.ndarray
    angles_after_deg: np.ndarray
    noise_sigma: float  # rad/s per sample
    variance_factor: float
    iterations: int
    converged: bool
    state: np.ndarray
    mask: np.ndarray
    factor_inputs: dict  # what the joint graph needs to rebuild this stage's factors

    @property
    def residual_rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.angles_after_deg**2)))



def _units_of(s: float) -> str:
    for name, nominal in (("rad/s", 1.0), ("deg/s", np.pi / 180.0), ("mrad/s", 1e-3)):
        if 0.8 < s / nominal < 1.25:
            return name
    return "counts"


def saturated(raw: np.ndarray, run: int = 3) -> np.ndarray:
    """Samples at an axis's extreme value where that value repeats ``run`` times in a row."""
    flags = np.zeros(len(raw), bool)
    for k in range(3):
        col = raw[:, k]
        for extreme in (col.max(), col.min()):
            at = col == extreme
            if at.sum() < run:
                continue
            # runs of `run` or more equal extreme samples
            c = np.convolve(at.astype(int), np.ones(run, int), mode="valid") == run
            hit = np.zeros(len(col), bool)
            for shift in range(run):
                hit[shift : shift + len(c)] |= c
            flags |= hit
    return flags


def make_pairs(gyro: Stream, accel: Stream, accel_result: AccelResult, min_gap: int = 2) -> tuple[Pairs, np.ndarray, np.ndarray]:
    """Pose pairs over the gyro's samples, and each accel interval's gyro range [gs, ge)."""
    iv = accel_result.intervals
    ta0, ta1 = accel.t[iv.starts], accel.t[iv.ends - 1]
    tg = gyro.t
    if tg[-1] < accel.t[0] or tg[0] > accel.t[-1]:
        raise InputError(
            gyro.path,
            f"the gyroscope's time ({tg[0]:.3f} to {tg[-1]:.3f} s) does not overlap the accelerometer's "
            f"({accel.t[0]:.3f} to {accel.t[-1]:.3f} s, {accel.path})",
            field="t", hint="give both sensors' time on one clock (the same log), in seconds",
        )
    gs = np.searchsorted(tg, ta0, side="left")
    ge = np.searchsorted(tg, ta1, side="right")
    sat = saturated(gyro.values)
    gap_limit = 10.0 * float(np.median(np.diff(tg)))
    begin, end, index, dropped = [], [], [], []
    for i in range(len(iv) - 1):
        b, e = ge[i] - 1, gs[i + 1]
        where = f"pair {i}->{i + 1} (t = {ta1[i]:.2f} to {ta0[i + 1]:.2f} s)"
        if gs[i] >= ge[i] or gs[i + 1] >= ge[i + 1] or b < 0 or e >= len(tg):
            dropped.append(f"{where}: no gyroscope samples in a pose (outside the gyroscope's recording)")
            continue
        if e - b < min_gap:
            dropped.append(f"{where}: only {e - b} gyroscope samples between the poses")
            continue
        if np.max(np.diff(tg[b : e + 1])) > gap_limit:
            dropped.append(f"{where}: a gap of {np.max(np.diff(tg[b:e + 1])):.3f} s in the gyroscope's samples")
            continue
        if sat[b : e + 1].any():
            first = tg[b + int(np.argmax(sat[b : e + 1]))]
            dropped.append(f"{where}: the gyroscope is saturated at t = {first:.2f} s")
            continue
        begin.append(b)
        end.append(e)
        index.append(i)
    for note in dropped:
        log.warning("gyroscope: dropped %s", note)
    return Pairs(np.array(begin, np.int64), np.array(end, np.int64), np.array(index, int), dropped), gs, ge


IN_POSE_SPREAD = 1.5  # rate spread in the poses over the still start's beyond which they are taken as moving


def in_pose_spread(rate: np.ndarray, gs: np.ndarray, ge: np.ndarray, noise: float) -> float:
    """The median over the poses of their rate's spread (mean of the axes' standard deviations)
    over the still start's: 1 for poses on a fixture, 10-30 for poses held by hand (tremor)."""
    spreads = [float(np.mean(np.std(rate[a:b], axis=0))) for a, b in zip(gs, ge) if b - a >= 3]
    return float(np.median(spreads)) / noise if spreads and noise > 0 else 1.0


def net_turn_variance(rate: np.ndarray, t: np.ndarray) -> float:
    """The variance of a moving pose's mean rate about the bias: ``2 delta^2 / T^2``, its net turn
    ``delta(end) - delta(start)`` over its length ``T``, ``delta`` its angle about its mean (the
    rate's integral, less its mean rate, the axes' mean variance)."""
    dt = np.diff(t, prepend=t[0])
    angle = np.cumsum((rate - rate.mean(axis=0)) * dt[:, None], axis=0)
    T = max(float(t[-1] - t[0]), float(np.median(np.diff(t))) if len(t) > 1 else 1.0)
    return float(2.0 * np.mean(np.var(angle, axis=0)) / T**2)


def _pair_cost(t, raw, pairs: Pairs, u: np.ndarray, theta: np.ndarray) -> float:
    r, _, _ = _core.gyro_pair_residuals(t, raw, pairs.begin, pairs.end, np.ascontiguousarray(u[pairs.index]),
                                        np.ascontiguousarray(u[pairs.index + 1]), theta, MODEL.basis, False)
    return float(np.sum(r * r))


def initial_scale(t: np.ndarray, raw: np.ndarray, pairs: Pairs, u: np.ndarray, b0: np.ndarray) -> float:
    """One scale for the three axes: a log-spaced search on the pair residuals, then a parabola.

    The search starts from the ratio of the angle between the gravity directions to the
    integrated raw rate (a lower bound: turns about gravity are not seen)."""
    dt = np.diff(t)
    mag = np.linalg.norm(raw - b0, axis=1)
    path = np.array([np.sum(mag[b:e] * dt[b:e]) for b, e in zip(pairs.begin, pairs.end)])
    angle = np.arccos(np.clip(np.sum(u[pairs.index] * u[pairs.index + 1], axis=1), -1.0, 1.0))
    if np.sum(path) <= 0 or np.sum(angle) <= 0:
        raise ObservabilityError("gyroscope: the sensor does not turn between the static poses")
    ratio = float(np.sum(angle) / np.sum(path))

    def cost(log_s: float) -> float:
        theta = MODEL.pack(np.zeros(MODEL.m), np.full(3, np.exp(log_s)), b0)
        return _pair_cost(t, raw, pairs, u, theta)

    grid = np.log(ratio) + np.linspace(np.log(0.5), np.log(8.0), 13)
    costs = np.array([cost(g) for g in grid])
    k = int(np.clip(np.argmin(costs), 1, len(grid) - 2))
    # a parabola through the best point and its neighbours (in log scale); the solver refines it
    c0, c1, c2 = costs[k - 1 : k + 2]
    h = grid[1] - grid[0]
    curvature = c0 - 2.0 * c1 + c2
    step = 0.5 * h * (c0 - c2) / curvature if curvature > 0 else 0.0
    return float(np.exp(grid[k] + np.clip(step, -h, h)))


def accel_covariance(t, rate, pairs: Pairs, pair_sigma, mask, state, cov_free, accel: Stream,
                     accel_result: AccelResult) -> np.ndarray:
    """What the accelerometer's uncertainty adds to the gyroscope's covariance (free components,
    over the prescaled rate).

    The sequential solve takes the gravity directions ``u_i(theta_a)`` as exact. To first order its
    estimate moves with the accelerometer's by ``S = d theta_g / d theta_a = -H^-1 J_g^T J_a`` (H the
    gyroscope graph's information, J the whitened pair residuals' Jacobians over the two
    calibrations, the same joint form the joint refinement solves), so ``S C_a S^T`` is added."""
    am = accel_result.mask
    scale, _ = accel_result.prescale.affine()
    cov_a = (accel_result.cov / np.outer(scale, scale))[np.ix_(am, am)]  # over the prescaled reading
    means = accel_result.intervals.means(accel_result.prescale.apply(accel.values))
    joint = GyroGravityFactor(0, t, rate, pairs.begin, pairs.end, pair_sigma, pairs.index, gyro_model=MODEL,
                              gyro_free=mask, gyro_fixed=MODEL.identity(), accel_key=1, accel_means=means,
                              accel_model=accel_result.model, accel_free=am, accel_fixed=accel_result.model.identity(),
                              span_first=pairs.span_first, span_last=pairs.span_last)
    _, jg, ja = joint.evaluate(state, accel_result.state)
    S = -cov_free @ (jg.T @ ja)
    return S @ cov_a @ S.T


def calibrate(gyro: Stream, accel: Stream, accel_result: AccelResult, *, static, cfg, solver) -> GyroResult:
    """Calibrate the gyroscope ``gyro`` against the calibrated accelerometer."""
    raw = np.ascontiguousarray(gyro.values, dtype=float)
    t = np.ascontiguousarray(gyro.t, dtype=float)
    if gyro.count < 10:
        raise InputError(gyro.path, f"only {gyro.count} gyroscope samples", hint="pass a complete recording")
    pairs, gs, ge = make_pairs(gyro, accel, accel_result)
    if len(pairs.begin) < cfg.min_pairs:
        raise ObservabilityError(
            f"{gyro.path}: {len(pairs.begin)} usable pairs of consecutive static poses "
            f"({len(pairs.dropped)} dropped), {cfg.min_pairs} needed (gyroscope.min_pairs) for the 12 gyroscope "
            "parameters: turn the sensor between 30-50 still poses without saturating it"
        )
    iv = accel_result.intervals
    g = accel_result.gravity
    u = accel_result.intervals.means(accel_result.apply(accel.values))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    turn = np.degrees(np.arccos(np.clip(np.sum(u[pairs.index] * u[pairs.index + 1], axis=1), -1, 1)))
    if np.max(turn) < 5.0:
        raise ObservabilityError(
            f"{gyro.path}: the gravity direction changes by at most {np.max(turn):.1f} deg between poses: there is "
            "no motion between the static poses to calibrate the gyroscope from; turn the sensor to a new face each time"
        )

    init = (t >= accel.t[0]) & (t < accel.t[0] + static.init_duration)
    if init.sum() < 10:
        raise InputError(gyro.path, "fewer than 10 gyroscope samples in the initial still period",
                         field="static.init_duration")
    b0 = raw[init].mean(axis=0)
    still_spread = float(np.linalg.norm(raw[init].std(axis=0)))
    moving = max(float(np.max(np.linalg.norm(raw[b : e + 1] - b0, axis=1))) for b, e in zip(pairs.begin, pairs.end))
    if moving < 20.0 * still_spread:
        raise ObservabilityError(
            f"{gyro.path}: the gyroscope shows no motion between the static poses (its largest rate there is "
            f"{moving / max(still_spread, 1e-300):.1f}x its still noise) while the accelerometer sees the poses "
            "change: check that this gyroscope belongs to the same sensor and recording"
        )
    s = initial_scale(t, raw, pairs, u, b0)
    units = gyro.units if gyro.units not in ("as recorded", "counts") else _units_of(s)
    if units == "rad/s":
        s = 1.0
    prescale = GyroPrescale(s, b0, units if gyro.units != "counts" else "counts")
    rate = np.ascontiguousarray(prescale.apply(raw))
    noise = float(cfg.noise_sigma) if cfg.noise_sigma != "auto" else float(np.mean(np.std(rate[init], axis=0, ddof=1)))
    log.info("gyroscope: %d samples, raw units look like %s; scale start %.6g rad/s per unit; noise %.3g rad/s",
             gyro.count, units, s, noise)

    # Noise of each pair: both gravity directions (accelerometer noise over the interval) and the
    # angle random walk of white rate noise over the gap. Each pair's residual is a difference of
    # unit vectors, three rows that span two dimensions (the tangent plane): its dof count two.
    # Pose i's direction is shared by pairs i-1 and i, which are taken as independent: on the
    # simulated sessions of test_gyro.py the directions make ~10 % of a pair's variance, and the
    # sandwich covariance with the shared directions' correlation changes the pair factor's sigmas by
    # -3.4 % to +2.7 % (mean +0.1 %, 50 seeds); the chi-square over those seeds holds (tests).
    n_acc = iv.lengths()
    sigma_u2 = (accel_result.noise_sigma / g) ** 2 / n_acc
    gap = t[pairs.end] - t[pairs.begin]
    dt = float(np.median(np.diff(t)))
    spread = in_pose_spread(rate, gs, ge, noise)
    carried = cfg.in_pose_motion is True or (cfg.in_pose_motion == "auto" and spread > IN_POSE_SPREAD)
    if carried:
        # the poses' own motion carried through (GyroGravityFactor's spans): the pair integrates from
        # every sample of pose i to every one of pose i+1, averaged: a third of each pose's angle
        # random walk is added to the gap's
        pairs.span_first, pairs.span_last = gs[pairs.index], ge[pairs.index + 1] - 1
        held = t[ge - 1] - t[gs]
        gap = gap + (held[pairs.index] + held[pairs.index + 1]) / 3.0
        log.info("gyroscope: the poses move within themselves (rate spread %.1fx the still start's: held by hand?): "
                 "their motion is carried through the pairs (gyroscope.in_pose_motion)", spread)
    pair_sigma = np.sqrt(sigma_u2[pairs.index] + sigma_u2[pairs.index + 1] + noise**2 * dt * gap)

    mask = free_mask(MODEL, cfg.free, "gyroscope")
    if cfg.bias == "init_mean":
        mask &= ~MODEL.group_mask(["b"])
    key = gtsam.symbol("g", 0)
    fixed = MODEL.identity()
    pair_factor = GyroGravityFactor(key, t, rate, pairs.begin, pairs.end, pair_sigma, pairs.index, gyro_model=MODEL,
                                    gyro_free=mask, gyro_fixed=fixed, directions=u,
                                    span_first=pairs.span_first, span_last=pairs.span_last)
    graph = Graph()
    graph.insert(key, fixed[mask])
    graph.add("pairs", pair_factor.gtsam_factor())
    zero = None
    if MODEL.group_mask(["b"])[mask].any():
        valid = (ge - gs) >= 2
        means = np.array([rate[a:b].mean(axis=0) for a, b in zip(gs[valid], ge[valid])])
        zero_sigma = noise / np.sqrt(ge[valid] - gs[valid])
        if carried:  # a moving pose's mean rate is its net turn over its length, not the bias alone
            zero_sigma = np.sqrt(zero_sigma**2 + np.array([net_turn_variance(rate[a:b], t[a:b]) for a, b in
                                                           zip(gs[valid], ge[valid])]))
        zero = ZeroRateFactor(key, means, zero_sigma, model=MODEL, free=mask, fixed=fixed)
        graph.add("zero_rate", zero.gtsam_factor())
    graph.add_extra(cfg.factors, {VARIABLE: Binding.free_part(key, MODEL.names, fixed, mask, *prescale.affine())},
                    "gyroscope")
    before = pair_factor.angles_deg(fixed[mask])
    result = graph.solve(max_iterations=solver.max_iterations, relative_tolerance=solver.relative_tolerance)
    state = result.values.atVector(key)
    after = pair_factor.angles_deg(state)
    params = int(mask.sum())
    rows = 2 * len(pairs.begin) + (0 if zero is None else 3 * len(zero.means))
    variance_factor = global_test([(2.0 * result.final_error / (rows - params), rows - params)])
    cov_free = result.covariance(key)
    cov = np.zeros((MODEL.size, MODEL.size))
    cov[np.ix_(mask, mask)] = cov_free * variance_factor + accel_covariance(
        t, rate, pairs, pair_sigma, mask, state, cov_free, accel, accel_result)
    theta = fixed.copy()
    theta[mask] = state
    phys, phys_cov = prescale.compose(theta, cov)
    log.info("gyroscope: %d pairs; gravity-direction error RMS %.3f -> %.3f deg", len(pairs.begin),
             np.sqrt(np.mean(before**2)), np.sqrt(np.mean(after**2)))
    if variance_factor > 1.0:
        log.info("gyroscope: the residuals are %.1fx the noise model's (a bias that drifts, or what the model leaves "
                 "out: g-sensitivity, scale nonlinearity, timing): the sigmas are scaled by it", np.sqrt(variance_factor))
    return GyroResult(
        phys, phys_cov, prescale, pairs, before, after, noise, variance_factor, result.iterations, result.converged,
        state, mask,
        {"t": t, "rate": rate, "pair_sigma": pair_sigma, "in_pose_spread": spread, "in_pose_carried": carried, "zero_means": None if zero is None else zero.means,
         "zero_sigma": None if zero is None else 1.0 / zero.inv_sigma},
    )
