"""The flight graph: keyframe states linked by GTSAM's IMU preintegration, bias random walks,
GPS position and velocity factors with the antenna lever arm, time offset and receiver bias.

States at each keyframe ``k``: pose ``x_k`` (Pose3, body FRD in NED), velocity ``v_k`` (NED),
IMU bias ``b_k`` (accelerometer and gyroscope, ``imuBias.ConstantBias``). Constants: the lever
arm ``l0`` (body frame), the GPS time offset ``d0``. Per GPS fix ``j``: the receiver's position
bias ``g_j``. Factors:

- ``ImuFactor(x_k, v_k, x_k+1, v_k+1, b_k)`` on the readings preintegrated between keyframes
  (Forster et al., "On-Manifold Preintegration for Real-Time Visual-Inertial Odometry", TRO 2017),
  each reading held over its segment at its value interpolated to the segment's midpoint;
- ``BetweenFactorConstantBias(b_k, b_k+1)``: ``ḃ = n_b``, sigma ``q sqrt(Δt)``;
- :class:`~calibgraph.factors.gps_position.GpsPositionFactor` at each fix (robust kernel),
  ``BetweenFactorPoint3(g_j, g_j+1)`` for the receiver bias random walk;
- :class:`~calibgraph.factors.gps_velocity.GpsVelocityFactor` where the receiver gives velocity;
- :class:`~calibgraph.factors.body_velocity.BodyVelocityFactor` for wheel odometry (ground robots);
- the aiding sensors (:mod:`.flight_sensors`), each batched per keyframe: the barometer
  (:class:`~calibgraph.factors.barometer.BarometerFactor`, its bias a random walk
  ``BetweenFactorVector`` chain over the keyframes), the downward range finder and the 2D laser
  (:class:`~calibgraph.factors.range_finder.RangeFinderFactor`,
  :class:`~calibgraph.factors.laser_scan.LaserScanFactor`: rays to a ground plane whose height is
  a random walk), the magnetometer (:class:`~calibgraph.factors.magnetometer_flight.MagnetometerFlightFactor`:
  the Earth field, the magnetometer-to-body rotation, the in-flight hard iron a random walk);
  each sensor's lever arm and time offset a constant as the GPS's are;
- priors: the first IMU bias, the lever arm and time offset (their config priors). The receiver
  bias at the first fix is zero by definition: a constant receiver error and the track's absolute
  position are one unknown, so the track is given in the receiver's frame at its first fix (its
  absolute error, which no flight observes, is the receiver's datasheet accuracy).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, D, G, L, O, V, X

from calibgraph.factors.barometer import BarometerFactor
from calibgraph.factors.body_velocity import BodyVelocityFactor
from calibgraph.factors.laser_scan import LaserScanFactor
from calibgraph.factors.magnetometer_flight import MagnetometerFlightFactor, RotSlot
from calibgraph.factors.range_finder import RangeFinderFactor
from calibgraph.factors.gps_position import GpsPositionFactor, Slot, measurement_data
from calibgraph.factors.gps_velocity import GpsVelocityFactor
from calibgraph.factors.pseudorange_arm import PseudorangeArmFactor
from calibgraph.factors.pseudorange_rate_arm import PseudorangeRateArmFactor
from calibgraph.gnss.smoothing import ClockStart
from calibgraph.factors.receiver_clock import ReceiverClockFactor
from calibgraph.factors.robust import RowKernel
from calibgraph.errors import ObservabilityError
from calibgraph.graph import Covariances, Graph, gtsam_ordering
from calibgraph.preintegration import per_interval, segments
from calibgraph.pipelines.stages.flight_data import FlightData, interval_mean
from calibgraph.pipelines.stages.flight_init import Start
from calibgraph.pipelines.stages.flight_sensors import Aiding, by_keyframe, nearest_keyframe
from calibgraph.solver import SolveResult

log = logging.getLogger("calibgraph")

LEVER, OFFSET, ODOM_ROT = L(0), D(0), O(0)


HELD_SIGMA = 1e-6  # prior sigma (m) that holds a lever-arm axis at its prior value
# The lever arm and time offset are one constant each, but a variable tied to every fix makes
# GTSAM's elimination tree walk the whole flight for each of those factors (its root search has
# no path compression), so the time per iteration grows faster than the flight. Each segment of
# SEGMENT_S seconds has its own copy, tied to the next by a between-factor a million times
# stiffer than anything the data say: the same constant, found in time linear in the flight.
SEGMENT_S = 30.0
TIE_LEVER = gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)  # m
TIE_OFFSET = gtsam.noiseModel.Isotropic.Sigma(1, 1e-7)  # s


# Per-keyframe random-walk states of the aiding sensors (symbol characters)
BARO_BIAS, MAG_BIAS, GROUND = "P", "M", "Z"
RAW_CLOCK = "K"  # the receiver clock at each raw GNSS epoch (flight.gnss: tight)


def sym(char: str, index: int) -> int:
    return gtsam.symbol(char, index)


@dataclass
class Free:
    lever_arm: bool = True
    time_offset: bool = True
    lever_axes: tuple[bool, bool, bool] = (True, True, True)  # with lever_arm: the axes estimated
    sensors: dict[str, tuple[bool, ...]] = field(default_factory=dict)  # aiding constant -> axes estimated


@dataclass
class Constant:
    """A calibration constant of an aiding sensor (lever arm, time offset, field, rotation), one
    tied copy per segment as the GPS's (see SEGMENT_S); held at its prior when not estimated."""

    name: str  # "range.lever_arm"
    char: str
    prior: np.ndarray  # a vector, or the 3x3 matrix of a rotation
    sigma: np.ndarray  # prior 1-sigma per axis (rad for a rotation)
    estimate: object = "auto"  # True, False or "auto": held when the flight leaves it undetermined
    max_sigma: float = np.inf
    per_axis: bool = False  # "auto" holds the weak axes only (lever arms)
    always_held: tuple[bool, ...] = ()  # axes held at the prior by design, and why
    held_why: str = ""

    @property
    def rotation(self) -> bool:
        return self.prior.shape == (3, 3)

    def key(self, segment: int = 0) -> int:
        return sym(self.char, segment)

    @property
    def dim(self) -> int:
        return 3 if self.rotation else len(self.prior)


@dataclass
class FlightSolution:
    graph: Graph
    result: SolveResult
    covariances: Covariances
    free: Free
    keyframes: np.ndarray
    fix_keyframe: np.ndarray
    held: dict[str, str] = field(default_factory=dict)  # parameter -> why it was held at its prior
    residuals: dict[str, dict] = field(default_factory=dict)  # group -> flight_results.residuals()
    builder: "FlightGraphBuilder | None" = None  # the aiding sensors' data and constants


def preintegrate(data: FlightData, keyframes: np.ndarray, params: gtsam.PreintegrationParams,
                 bias: gtsam.imuBias.ConstantBias) -> list[gtsam.PreintegratedImuMeasurements]:
    """One preintegration per keyframe interval; segment boundaries are the IMU sample times and
    the keyframe times, each segment integrates the readings interpolated at its midpoint.

    For readings that average the interval after their stamp, the midpoint value leads by half a
    sample, and GTSAM's first-order step (the specific force rotated by the attitude at the
    segment's start) lags by as much: on a noise-free simulated flight the GPS time offset comes
    out within 0.4 ms of the truth, against 2.9 ms with each reading held over its own interval."""
    seg = segments(data.t, keyframes)
    acc, gyr = data.imu_at(seg.mid)
    return per_interval(lambda: gtsam.PreintegratedImuMeasurements(params, bias), seg, acc, gyr)


def force_rate(data: FlightData, t: np.ndarray, half: float = 0.1) -> np.ndarray:
    """The specific force's rate of change in the body at times ``t``: the difference of its means
    over the ``half`` seconds after and before, divided by ``half`` (smooths noise and vibration)."""
    lo, hi = np.maximum(t - half, data.t[0]), np.minimum(t + half, data.t[-1])
    after, before = interval_mean(data.t, data.accel, t, hi), interval_mean(data.t, data.accel, lo, t)
    width = 0.5 * ((hi - t) + (t - lo))
    rate = (after - before) / np.maximum(width, 1e-3)[:, None]
    rate[(hi - t < 1e-6) | (t - lo < 1e-6)] = 0.0
    return rate


class FlightGraphBuilder:
    """Builds the graph from the data, its start values and the config; rebuilds it with some
    constants held (observability) without preintegrating again."""

    def __init__(self, data: FlightData, start: Start, cfg, aid: Aiding | None = None):
        self.data, self.start, self.cfg = data, start, cfg
        self.aid = aid or Aiding()
        imu = cfg.imu
        params = gtsam.PreintegrationParams.MakeSharedD(data.gravity)
        params.setAccelerometerCovariance(np.diag(data.accel_density ** 2))
        params.setGyroscopeCovariance(np.diag(data.gyro_density ** 2))
        params.setIntegrationCovariance(np.eye(3) * 1e-8)
        self.bias0 = gtsam.imuBias.ConstantBias(start.accel_bias, start.gyro_bias)
        log.info("  preintegrating %d IMU samples over %d keyframes", len(data.t), len(start.keyframes))
        self.pims = preintegrate(data, start.keyframes, params, self.bias0)
        kt = start.keyframes
        a, w = data.imu_at(kt)
        self.f_k = a - start.accel_bias
        self.w_k = w - start.gyro_bias
        self.segment = ((kt - kt[0]) // SEGMENT_S).astype(int)  # each keyframe's segment
        self.df_k = force_rate(data, kt)
        self.constants = aiding_constants(self.aid, cfg)
        # the aiding sensors' random-walk states (barometer and magnetometer bias, ground height)
        # live on knots: a bias moves less than its sensor's noise in a second, and one state a
        # keyframe would triple the graph's variables for nothing the data can tell
        self.knot = ((kt - kt[0]) // cfg.keyframes.aiding_knot_s).astype(int)  # each keyframe's knot
        self.knot_t = kt[np.searchsorted(self.knot, np.arange(self.knot[-1] + 1))]
        self.chains = [c for c, on in ((BARO_BIAS, self.aid.baro is not None), (MAG_BIAS, self.aid.mag is not None),
                                       (GROUND, self._ground_walk)) if on]
        self._starts = self._chain_starts()

    @property
    def _ground_walk(self) -> bool:
        return (self.aid.range is not None or self.aid.laser is not None) and self.cfg.range.ground.model == "random_walk"

    def _chain_starts(self) -> dict[str, np.ndarray]:
        """Start values of the aiding sensors' random-walk states from the start trajectory."""
        aid, kt, start = self.aid, self.start.keyframes, self.start
        out: dict[str, np.ndarray] = {}
        pz = lambda t: np.interp(t, kt, start.p[:, 2])  # noqa: E731
        if aid.baro is not None:
            out["baro"] = np.array([np.median(aid.baro.height + pz(aid.baro.t))])
        grounds = []
        Rz = lambda t: start.R[np.clip(np.searchsorted(kt, t), 0, len(kt) - 1)][:, 2, :]  # noqa: E731  (R's row z)
        if aid.range is not None:
            c = self.constants["range.lever_arm"].prior
            rz = Rz(aid.range.t)
            grounds.append(pz(aid.range.t) + rz @ c + aid.range.distance * (rz @ aid.range.direction))
        if aid.laser is not None:
            c = self.constants["laser.lever_arm"].prior
            u = aid.laser.R_s @ np.array([1.0, 0.0, 0.0])
            rz = Rz(aid.laser.t)
            grounds.append(pz(aid.laser.t) + rz @ c + aid.laser.mean * (rz @ u))
        if grounds:
            out["ground"] = np.array([np.median(np.concatenate(grounds))])
        return out

    def build(self, free: Free, values: gtsam.Values | None = None) -> Graph:
        data, start, cfg = self.data, self.start, self.cfg
        kt = start.keyframes
        graph = Graph()
        n = len(kt)
        for k in range(n):
            if values is not None:
                graph.insert(X(k), values.atPose3(X(k)))
                graph.insert(V(k), values.atVector(V(k)))
                graph.insert(B(k), values.atConstantBias(B(k)))
            else:
                graph.insert(X(k), gtsam.Pose3(gtsam.Rot3(start.R[k]), start.p[k]))
                graph.insert(V(k), start.v[k].copy())
                graph.insert(B(k), self.bias0)
        imu = cfg.imu
        # the turn-on bias (config) and, with a bench calibration, how well the bench knew b
        sa, sg = np.full(3, imu.accel_bias_sigma), np.full(3, imu.gyro_bias_sigma)
        if data.calibration.accel_bias_sigma is not None:
            sa = np.hypot(sa, data.calibration.accel_bias_sigma)
        if data.calibration.gyro_bias_sigma is not None:
            sg = np.hypot(sg, data.calibration.gyro_bias_sigma)
        graph.add("prior", gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                                         gtsam.noiseModel.Diagonal.Sigmas(np.r_[sa, sg])))
        graph.add("prior", gtsam.PriorFactorPose3(X(0), gtsam.Pose3(gtsam.Rot3(start.R[0]), start.p[0]),
                                                  gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.ones(3), 1e3 * np.ones(3)])))
        for k in range(n - 1):
            graph.add("imu", gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), self.pims[k]))
            dt = kt[k + 1] - kt[k]
            sig = np.r_[data.accel_walk, data.gyro_walk] * np.sqrt(dt)  # per axis (flight_data.noise_model)
            graph.add("bias_walk", gtsam.BetweenFactorConstantBias(
                B(k), B(k + 1), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(sig)))

        gcfg = cfg.gps
        lever_prior = np.asarray(gcfg.lever_arm.prior, float)
        d0 = np.array([gcfg.time_offset.prior_s])
        segments = int(self.segment[-1]) + 1
        for s in range(segments):  # one copy of each constant per segment, tied (see SEGMENT_S)
            if free.lever_arm:
                graph.insert(L(s), _held_at_prior(_start(values, L(s), lever_prior), lever_prior, free.lever_axes))
                if s:
                    graph.add("tie", gtsam.BetweenFactorPoint3(L(s - 1), L(s), np.zeros(3), TIE_LEVER))
            if free.time_offset:
                graph.insert(D(s), _start(values, D(s), d0))
                if s:
                    graph.add("tie", gtsam.BetweenFactorVector(D(s - 1), D(s), np.zeros(1), TIE_OFFSET))
        if free.lever_arm:
            sig = np.where(free.lever_axes, gcfg.lever_arm.prior_sigma_m, HELD_SIGMA)
            graph.add("prior", gtsam.PriorFactorPoint3(LEVER, lever_prior, gtsam.noiseModel.Diagonal.Sigmas(sig)))
        if free.time_offset:
            graph.add("prior", gtsam.PriorFactorVector(OFFSET, d0, gtsam.noiseModel.Isotropic.Sigma(
                1, gcfg.time_offset.prior_sigma_s)))
        levers = [Slot.of(L(s) if free.lever_arm else None, lever_prior) for s in range(segments)]
        offsets = [Slot.of(D(s) if free.time_offset else None, d0) for s in range(segments)]
        use_bias = gcfg.bias.model == "random_walk"
        kernel = gcfg.robust
        if self.aid.gnss is not None:  # tight: the pseudoranges instead of the fixes
            self._add_raw_gnss(graph, levers, offsets, values)
        for j, (tj, z) in enumerate(zip(data.gps_t, data.gps_ned) if self.aid.gnss is None else ()):
            k = int(start.fix_keyframe[j])
            if use_bias and j > 0:  # b_0 = 0: the track is in the receiver's frame at the first fix
                graph.insert(G(j), values.atVector(G(j)) if values is not None else np.zeros(3))
                sigma = gcfg.bias.random_walk * np.sqrt(max(tj - data.gps_t[j - 1], 1e-3))
                noise = gtsam.noiseModel.Isotropic.Sigma(3, sigma)
                graph.add("gps_bias_walk", gtsam.PriorFactorPoint3(G(1), np.zeros(3), noise) if j == 1 else
                          gtsam.BetweenFactorPoint3(G(j - 1), G(j), np.zeros(3), noise))
            bias = Slot.of(G(j) if use_bias and j > 0 else None, np.zeros(3))
            noise = _robust(gtsam.noiseModel.Diagonal.Sigmas(data.gps_sigma[j].copy()), kernel)
            md = measurement_data(z, self.w_k[k], self.f_k[k], tj - kt[k], data.gravity, self.df_k[k])
            seg = int(self.segment[k])
            graph.add("gps", GpsPositionFactor(X(k), V(k), levers[seg], offsets[seg], bias, md, noise).gtsam_factor())
        if data.gps_vel is not None and self.aid.gnss is None:  # tight: the receiver's solution is not used
            tol = 0.5 / cfg.keyframes.rate_hz
            for tj, z in zip(data.gps_vel_t, data.gps_vel):
                k = int(np.argmin(np.abs(kt - tj)))
                if abs(kt[k] - tj) > tol:
                    continue
                sig = np.full(3, gcfg.velocity_sigma)
                zz = z.copy()
                missing = ~np.isfinite(zz)
                zz[missing], sig[missing] = 0.0, 1e4
                noise = _robust(gtsam.noiseModel.Diagonal.Sigmas(sig), kernel)
                md = measurement_data(zz, self.w_k[k], self.f_k[k], tj - kt[k], data.gravity, self.df_k[k])
                seg = int(self.segment[k])
                graph.add("gps_velocity", GpsVelocityFactor(X(k), V(k), levers[seg], offsets[seg], md,
                                                            noise).gtsam_factor())
        if data.odom_t is not None and cfg.odometry.use is not False:
            ocfg = cfg.odometry
            A0 = start.R_body_odom
            rot_key = None
            if ocfg.rotation.estimate:
                rot_key = graph.insert(ODOM_ROT, values.atRot3(ODOM_ROT) if values is not None and values.exists(
                    ODOM_ROT) else gtsam.Rot3(A0))
                sig = np.radians([ocfg.rotation.tilt_sigma_deg, ocfg.rotation.tilt_sigma_deg,
                                  ocfg.rotation.yaw_sigma_deg])
                graph.add("prior", gtsam.PriorFactorRot3(ODOM_ROT, gtsam.Rot3(A0), gtsam.noiseModel.Diagonal.Sigmas(sig)))
            tol = 0.5 / cfg.keyframes.rate_hz
            noise = _robust(gtsam.noiseModel.Diagonal.Sigmas(np.asarray(ocfg.sigma, float)), ocfg.robust)
            for tj, z in zip(data.odom_t, data.odom_vel):
                k = int(np.argmin(np.abs(kt - tj)))
                if abs(kt[k] - tj) > tol:
                    continue
                graph.add("odometry", BodyVelocityFactor(X(k), V(k), z, self.w_k[k], self.f_k[k], tj - kt[k],
                                                         data.gravity, noise, rot_key, A0).gtsam_factor())
        self._add_aiding(graph, free, values)
        return graph

    # -- raw GNSS (flight.gnss: tight) ------------------------------------------------------------

    def raw_epochs(self) -> tuple[np.ndarray, np.ndarray]:
        """Each raw epoch's keyframe (nearest on the log clock) and whether the flight spans it."""
        kt, raw = self.start.keyframes, self.aid.gnss
        k = nearest_keyframe(raw.log_t, kt)
        inside = (raw.log_t >= kt[0] - 0.5) & (raw.log_t <= kt[-1] + 0.5)
        return k, inside

    def _add_raw_gnss(self, graph: Graph, levers: list, offsets: list, values) -> None:
        raw, cfg, kt = self.aid.gnss, self.cfg, self.start.keyframes
        sol, rows = raw.solution, raw.solution.rows
        S = len(rows.systems)
        rcfg = cfg.gnss_raw
        kernel = RowKernel(rcfg.robust.kernel, rcfg.robust.k)
        use = rows.in_mask & ~rows.excluded & np.isfinite(rows.rho_c)
        epoch_k, inside = self.raw_epochs()
        clock = ClockStart.of(sol)
        has_doppler = bool(np.any(rows.with_doppler))
        if rcfg.doppler.use is True and not has_doppler:
            raise ObservabilityError("gnss_raw.doppler.use = true: the raw GNSS measurements have no Doppler; "
                                     "set it to auto or false")
        doppler = rcfg.doppler.use is not False and has_doppler
        epochs = [j for j in np.flatnonzero(inside) if np.any(use & (rows.epoch == j))]
        self.raw_used = epochs
        self.raw_factors: list[tuple[PseudorangeArmFactor, np.ndarray]] = []
        for n, j in enumerate(epochs):
            key = sym(RAW_CLOCK, int(j))
            graph.insert(key, values.atVector(key) if values is not None and values.exists(key)
                         else np.r_[clock.clock[j], clock.drift[j]])
            if n:
                i = epochs[n - 1]
                if clock.jump(i, j) <= rcfg.clock.jump_m:
                    graph.add("gnss_clock", ReceiverClockFactor(sym(RAW_CLOCK, int(i)), key, S + 1,
                                                               sol.times[j] - sol.times[i], rcfg.clock.q_bias,
                                                               rcfg.clock.q_drift).gtsam_factor())
            here = np.flatnonzero(use & (rows.epoch == j))
            k = int(epoch_k[j])
            md = measurement_data(np.zeros(3), self.w_k[k], self.f_k[k], raw.log_t[j] - kt[k], self.data.gravity,
                                  self.df_k[k])
            seg = int(self.segment[k])
            factor = PseudorangeArmFactor(X(k), V(k), key, levers[seg], offsets[seg], md, raw.ecef_T_nav,
                                          rows.sat_pos[here], rows.rho_c[here], rows.sys_index[here], rows.sigma[here],
                                          kernel)
            self.raw_factors.append((factor, here))
            graph.add("pseudorange", factor.gtsam_factor())
            dh = here[rows.with_doppler[here]] if doppler else here[:0]
            if len(dh):
                graph.add("doppler", PseudorangeRateArmFactor(
                    X(k), V(k), key, levers[seg], offsets[seg], md, raw.ecef_T_nav, rows.sat_pos[dh], rows.sat_vel[dh],
                    rows.range_rate(dh), rcfg.doppler.sigma, kernel).gtsam_factor())

    # -- aiding sensors -------------------------------------------------------------------------

    def _constant_slots(self, graph: Graph, free: Free, values) -> dict[str, list]:
        """Each aiding constant's per-segment slots (variables tied, or the prior held)."""
        segments = int(self.segment[-1]) + 1
        slots: dict[str, list] = {}
        for c in self.constants.values():
            axes = free.sensors.get(c.name, ())
            held = not any(axes)
            if held:
                slots[c.name] = [RotSlot.of(None, c.prior) if c.rotation else Slot.of(None, c.prior)] * segments
                continue
            tie = c.sigma * 1e-6
            for s_ in range(segments):
                key = c.key(s_)
                if c.rotation:
                    graph.insert(key, values.atRot3(key) if values is not None and values.exists(key)
                                 else gtsam.Rot3(c.prior))
                    if s_:
                        graph.add("tie", gtsam.BetweenFactorRot3(c.key(s_ - 1), key, gtsam.Rot3(),
                                                                 gtsam.noiseModel.Diagonal.Sigmas(tie)))
                else:
                    graph.insert(key, _held_at_prior(_start(values, key, c.prior.copy()), c.prior, axes))
                    if s_:
                        graph.add("tie", gtsam.BetweenFactorVector(c.key(s_ - 1), key, np.zeros(c.dim),
                                                                   gtsam.noiseModel.Diagonal.Sigmas(tie)))
            sig = np.where(axes, c.sigma, c.sigma * 1e-6)
            noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
            graph.add("prior", gtsam.PriorFactorRot3(c.key(0), gtsam.Rot3(c.prior), noise) if c.rotation else
                      gtsam.PriorFactorVector(c.key(0), c.prior.copy(), noise))
            slots[c.name] = [RotSlot.of(c.key(s_), c.prior) if c.rotation else Slot.of(c.key(s_), c.prior)
                             for s_ in range(segments)]
        return slots

    def _chain(self, graph: Graph, char: str, start_value: np.ndarray, prior_sigma: float, walk: float, values,
               group: str) -> None:
        """A random-walk state per knot (``keyframes.aiding_knot_s`` apart; the keyframes between
        two knots share the earlier one): prior on the first, ``BetweenFactorVector`` with sigma
        ``walk sqrt(dt)`` between consecutive knots."""
        knot_t = self.knot_t
        dim = len(start_value)
        for j in range(len(knot_t)):
            graph.insert(sym(char, j), _start(values, sym(char, j), start_value.copy()))
        graph.add("prior", gtsam.PriorFactorVector(sym(char, 0), start_value.copy(),
                                                   gtsam.noiseModel.Isotropic.Sigma(dim, prior_sigma)))
        for j in range(len(knot_t) - 1):
            sigma = walk * np.sqrt(max(knot_t[j + 1] - knot_t[j], 1e-4))
            graph.add(group, gtsam.BetweenFactorVector(sym(char, j), sym(char, j + 1), np.zeros(dim),
                                                       gtsam.noiseModel.Isotropic.Sigma(dim, sigma)))

    def _add_aiding(self, graph: Graph, free: Free, values) -> None:
        aid, cfg, kt, data = self.aid, self.cfg, self.start.keyframes, self.data
        self.sample_t: dict[str, list[np.ndarray]] = {"baro": [], "range": [], "laser": [], "mag": []}
        if aid.baro is None and aid.range is None and aid.laser is None and aid.mag is None:
            return
        slots = self._constant_slots(graph, free, values)
        seg = self.segment
        g = data.gravity
        if aid.baro is not None:
            b = aid.baro
            self._chain(graph, BARO_BIAS, self._starts["baro"], cfg.baro.bias.prior_sigma_m, cfg.baro.bias.random_walk,
                        values, "baro_bias_walk")
            for k, rows in by_keyframe(b.t, kt):
                self.sample_t["baro"].append(b.t[rows])
                noise = _robust(gtsam.noiseModel.Isotropic.Sigma(len(rows), b.sigma), cfg.baro.robust)
                graph.add("baro", BarometerFactor(
                    X(k), V(k), Slot.of(sym(BARO_BIAS, self.knot[k]), [0.0]), slots["baro.time_offset"][seg[k]],
                    b.t[rows] - kt[k], b.height[rows], self.w_k[k], self.f_k[k], g, noise).gtsam_factor())
        ground = None
        if aid.range is not None or aid.laser is not None:
            gcfg = cfg.range.ground
            if gcfg.model == "random_walk":
                self._chain(graph, GROUND, self._starts["ground"], gcfg.prior_sigma_m, gcfg.random_walk, values,
                            "ground_walk")
                ground = lambda k: Slot.of(sym(GROUND, self.knot[k]), [0.0])  # noqa: E731
            else:
                ground = lambda k: slots["range.ground"][seg[k]]  # noqa: E731
        if aid.range is not None:
            r = aid.range
            for k, rows in by_keyframe(r.t, kt):
                self.sample_t["range"].append(r.t[rows])
                noise = _robust(gtsam.noiseModel.Isotropic.Sigma(len(rows), cfg.range.sigma_m), cfg.range.robust)
                graph.add("range", RangeFinderFactor(
                    X(k), V(k), slots["range.lever_arm"][seg[k]], ground(k), slots["range.time_offset"][seg[k]],
                    r.t[rows] - kt[k], r.distance[rows], np.tile(r.direction, (len(rows), 1)), self.w_k[k],
                    self.f_k[k], g, noise).gtsam_factor())
        if aid.laser is not None:
            sc, lcfg = aid.laser, cfg.laser
            ks = nearest_keyframe(sc.t, kt)
            boresight = sc.R_s @ np.array([1.0, 0.0, 0.0])
            for i, k in enumerate(ks):
                self.sample_t["laser"].append(np.full(len(sc.angles[i]) if lcfg.model == "beams" else 1, sc.t[i]))
                if lcfg.model == "beams":
                    noise = _robust(gtsam.noiseModel.Isotropic.Sigma(len(sc.angles[i]), lcfg.sigma_m), lcfg.robust)
                    graph.add("laser", LaserScanFactor(
                        X(k), V(k), slots["laser.lever_arm"][seg[k]], ground(k), slots["laser.time_offset"][seg[k]],
                        float(sc.t[i] - kt[k]), sc.angles[i], sc.ranges[i], sc.R_s, self.w_k[k], self.f_k[k], g,
                        noise).gtsam_factor())
                else:  # the lecture's: the beams' mean height along the boresight
                    noise = _robust(gtsam.noiseModel.Isotropic.Sigma(1, lcfg.sigma_m), lcfg.robust)
                    graph.add("laser", RangeFinderFactor(
                        X(k), V(k), slots["laser.lever_arm"][seg[k]], ground(k), slots["laser.time_offset"][seg[k]],
                        np.array([sc.t[i] - kt[k]]), np.array([sc.mean[i]]), boresight[None, :], self.w_k[k],
                        self.f_k[k], g, noise).gtsam_factor())
        if aid.mag is not None:
            m, mcfg = aid.mag, cfg.mag
            self._chain(graph, MAG_BIAS, np.zeros(3), mcfg.bias.prior_sigma, mcfg.bias.random_walk, values, "mag_bias_walk")
            for k, rows in by_keyframe(m.t, kt):
                self.sample_t["mag"].append(m.t[rows])
                noise = _robust(gtsam.noiseModel.Isotropic.Sigma(3 * len(rows), m.sigma), mcfg.robust)
                motor = {} if m.current is None else {"motor": slots["mag.motor"][seg[k]], "current": m.current[rows]}
                graph.add("mag", MagnetometerFlightFactor(
                    X(k), slots["mag.field"][seg[k]], Slot.of(sym(MAG_BIAS, self.knot[k]), np.zeros(3)),
                    slots["mag.rotation"][seg[k]], slots["mag.time_offset"][seg[k]], m.t[rows] - kt[k], m.m[rows],
                    self.w_k[k], noise, **motor).gtsam_factor())


def aiding_constants(aid: Aiding, cfg) -> dict[str, Constant]:
    """The constants of the aiding sensors present, with their priors from the config."""
    out: dict[str, Constant] = {}

    def offset(name: str, char: str, ocfg) -> None:
        out[name] = Constant(name, char, np.array([ocfg.prior_s]), np.array([ocfg.prior_sigma_s]), ocfg.estimate,
                             ocfg.max_sigma_s)

    if aid.baro is not None:
        offset("baro.time_offset", "p", cfg.baro.time_offset)
    for sensor, char, present in (("range", "e", aid.range), ("laser", "s", aid.laser)):
        if present is None:
            continue
        scfg = getattr(cfg, sensor)
        lcfg = scfg.lever_arm
        out[f"{sensor}.lever_arm"] = Constant(
            f"{sensor}.lever_arm", char.upper(), np.asarray(lcfg.prior, float), np.full(3, lcfg.prior_sigma_m),
            lcfg.estimate, lcfg.max_sigma_m, per_axis=True, always_held=(False, False, True),
            held_why="z held at the prior: the sensor's height in the body and the ground's height are one unknown "
                     "(give it in lever_arm.prior)")
        offset(f"{sensor}.time_offset", char, scfg.time_offset)
    if (aid.range is not None or aid.laser is not None) and cfg.range.ground.model == "constant":
        out["range.ground"] = Constant("range.ground", "z", np.zeros(1), np.array([cfg.range.ground.prior_sigma_m]),
                                       True)
    if aid.mag is not None:
        mcfg = cfg.mag
        scale = np.linalg.norm(aid.mag.field_prior)
        sig = mcfg.field.prior_sigma if aid.mag.field_source.startswith("WMM") else scale
        out["mag.field"] = Constant("mag.field", "F", aid.mag.field_prior.copy(), np.full(3, sig), True)
        rcfg = mcfg.rotation
        out["mag.rotation"] = Constant("mag.rotation", "J", aid.mag.R_bm.copy(),
                                       np.full(3, np.radians(rcfg.prior_sigma_deg)), rcfg.estimate,
                                       np.radians(rcfg.max_sigma_deg))
        offset("mag.time_offset", "m", mcfg.time_offset)
        if aid.mag.current is not None:
            out["mag.motor"] = Constant("mag.motor", "c", np.zeros(3), np.full(3, mcfg.motor.prior_sigma),
                                        mcfg.motor.estimate, mcfg.motor.max_sigma)
    return out


def chronological(graph: Graph, fix_keyframe: np.ndarray, segment: np.ndarray, chains: list[str] = (),
                  constants: list[str] = (), knot: np.ndarray | None = None,
                  raw_keyframe: dict[int, list[int]] | None = None) -> list[int]:
    """An elimination order for the flight graph: keyframe by keyframe (pose, velocity, bias, the
    receiver biases of its fixes; after a knot's last keyframe, the aiding sensors' random-walk
    states ``chains`` of that ``knot``), each
    segment's copies of the constants (the GPS's, then the aiding sensors' ``constants``
    characters) after its last keyframe, the odometer's rotation last. It fills in no more than
    COLAMD's and costs nothing to compute, where COLAMD's time grows faster than the flight."""
    present = graph.values
    by_keyframe: dict[int, list[int]] = {}
    for j, k in enumerate(fix_keyframe):
        if present.exists(G(j)):
            by_keyframe.setdefault(int(k), []).append(G(j))
    order: list[int] = []
    for k in range(len(segment)):
        order += [X(k), V(k), B(k)] + by_keyframe.get(k, []) + (raw_keyframe or {}).get(k, [])
        if knot is not None and (k + 1 == len(segment) or knot[k + 1] != knot[k]):  # the knot's last keyframe
            order += [c for c in (sym(ch, int(knot[k])) for ch in chains) if present.exists(c)]
        if k + 1 == len(segment) or segment[k + 1] != segment[k]:
            s = int(segment[k])
            order += [c for c in [L(s), D(s)] + [sym(ch, s) for ch in constants] if present.exists(c)]
    order += [ODOM_ROT] if present.exists(ODOM_ROT) else []
    if len(order) != present.size():
        raise AssertionError("the chronological order misses variables of the flight graph")
    return order


def _held_at_prior(value: np.ndarray, prior: np.ndarray, axes) -> np.ndarray:
    """A start value whose held axes are at the prior (a held axis has a stiff prior there)."""
    return np.where(np.asarray(axes, bool), value, prior)


def _start(values: gtsam.Values | None, key: int, default: np.ndarray) -> np.ndarray:
    return values.atVector(key) if values is not None and values.exists(key) else default


def _robust(noise, kernel):
    if kernel.kernel == "none":
        return noise
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
           "tukey": gtsam.noiseModel.mEstimator.Tukey,
           "geman_mcclure": gtsam.noiseModel.mEstimator.GemanMcClure}[kernel.kernel]
    return gtsam.noiseModel.Robust.Create(est.Create(kernel.k), noise)


def _wanted(setting) -> bool:
    return setting is not False


def constant_sigmas(result: SolveResult, ordering: list[int], keys: list[int]) -> dict[int, np.ndarray]:
    """1-sigma of a few variables (the constants' copies of the last segment, which the
    chronological order eliminates last) from a multifrontal QR elimination of the final
    linearisation: their marginals come from the root cliques, without the full covariance
    recovery."""
    order = gtsam_ordering(ordering)
    failure = "a marginal covariance is not finite"
    for qr in (False, True):  # GTSAM's default (Cholesky where it can): 3x faster; QR where it fails
        try:
            tree = (result.linearized.eliminateMultifrontal(order, gtsam.EliminateQR) if qr else
                    result.linearized.eliminateMultifrontal(order))
            out = {k: np.sqrt(np.clip(np.diag(tree.marginalCovariance(k)), 0.0, None)) for k in keys}
        except RuntimeError as exc:
            failure = " ".join(str(exc).split())[:200]
            continue
        if all(np.all(np.isfinite(v)) for v in out.values()):
            return out
    raise ObservabilityError(f"the flight graph is not determined by the data ({failure})")


def hold(graph: Graph, values: gtsam.Values, keys: list[int], prior, axes, sigma: np.ndarray) -> None:
    """Hold the ``axes`` (bool per axis) of a constant at ``prior``: each tied copy's value there
    reset, and a prior of ``sigma`` x 1e-6 on those axes of the first copy (the other axes free)."""
    axes = np.asarray(axes, bool)
    rotation = np.shape(prior) == (3, 3)
    for key in keys:
        if rotation:
            values.update(key, gtsam.Rot3(prior))
        else:
            values.update(key, np.where(axes, prior, values.atVector(key)))
    sig = np.where(axes, np.asarray(sigma, float) * 1e-6, 1e9)
    noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
    graph.add("hold", gtsam.PriorFactorRot3(keys[0], gtsam.Rot3(prior), noise) if rotation else
              gtsam.PriorFactorVector(keys[0], np.asarray(prior, float).copy(), noise))


def solve(data: FlightData, start: Start, cfg, aid: Aiding | None = None) -> FlightSolution:
    """Solve; where the flight leaves a lever arm, a time offset or another constant undetermined
    (sigma above its ``max_sigma``) and the config says ``auto``, hold it at its prior (a stiff
    prior on the held axes, their values reset) and solve again from the solution."""
    builder = FlightGraphBuilder(data, start, cfg, aid)
    gcfg = cfg.gps
    free = Free(_wanted(gcfg.lever_arm.estimate), _wanted(gcfg.time_offset.estimate))
    free.sensors = {c.name: tuple(_wanted(c.estimate) and not (c.always_held and c.always_held[i])
                                  for i in range(c.dim)) for c in builder.constants.values()}
    chars = [c.char for c in builder.constants.values()]
    graph = builder.build(free)
    log.info("  graph: %d keyframes, %d factors (%s)", len(start.keyframes), graph.graph.size(),
             ", ".join(f"{g} {len(i)}" for g, i in graph.groups.items()))
    raw_keyframe: dict[int, list[int]] = {}
    if builder.aid.gnss is not None:
        epoch_k, _ = builder.raw_epochs()
        for j in builder.raw_used:
            raw_keyframe.setdefault(int(epoch_k[j]), []).append(sym(RAW_CLOCK, int(j)))
        log.info("  tight GNSS: %d epochs of pseudoranges replace the %d fixes", len(builder.raw_used), len(data.gps_t))
    order = chronological(graph, start.fix_keyframe, builder.segment, builder.chains, chars, builder.knot,
                          raw_keyframe)

    def run(values: gtsam.Values | None, label: str) -> SolveResult:
        return graph.solve(max_iterations=cfg.solver.max_iterations, relative_tolerance=cfg.solver.relative_tolerance,
                           label=label, ordering=order, values=values)

    result = run(None, "flight graph")
    segments = int(builder.segment[-1]) + 1
    last = segments - 1
    checks: list[tuple[str, list[int], object, np.ndarray, float, bool, bool]] = []  # name, copies, prior, ...
    if free.lever_arm and gcfg.lever_arm.estimate == "auto":
        checks.append(("lever_arm", [L(s_) for s_ in range(segments)], np.asarray(gcfg.lever_arm.prior, float),
                       np.full(3, gcfg.lever_arm.prior_sigma_m), gcfg.lever_arm.max_sigma_m, True, False))
    if free.time_offset and gcfg.time_offset.estimate == "auto":
        checks.append(("time_offset", [D(s_) for s_ in range(segments)], np.array([gcfg.time_offset.prior_s]),
                       np.array([gcfg.time_offset.prior_sigma_s]), gcfg.time_offset.max_sigma_s, False, False))
    for c in builder.constants.values():
        if c.estimate == "auto" and any(free.sensors[c.name]):
            checks.append((c.name, [c.key(s_) for s_ in range(segments)], c.prior, c.sigma, c.max_sigma, c.per_axis,
                           c.rotation))
    sigmas = constant_sigmas(result, order, [copies[last] for _, copies, *_ in checks]) if checks else {}
    held: dict[str, str] = {}
    values = gtsam.Values(result.values)
    for name, copies, prior, prior_sigma, max_sigma, per_axis, rotation in checks:
        s = sigmas[copies[last]]
        estimated = np.asarray(free.sensors.get(name, (True,) * len(s)), bool)  # not the axes held by design
        weak = (s > max_sigma if per_axis else np.full(len(s), s[estimated].max() > max_sigma)) & estimated
        if not weak.any():
            continue
        unit, scale = ("deg", np.degrees(1.0)) if rotation else (("s", 1.0) if name.endswith("time_offset") else
                                                                   ("m", 1.0))
        what = (", ".join("xyz"[i] for i in np.flatnonzero(weak)) + " not observable" if per_axis and not weak.all()
                else "not observable")
        why = {"lever_arm": ": too few turns and tilts", "time_offset": ": too little speed and acceleration"}.get(name, "")
        shown = s[weak] if per_axis else s[estimated]
        held[name] = (f"{what} in this flight (sigma {', '.join(f'{x * scale:.3g}' for x in shown)} {unit}, above "
                      f"{max_sigma * scale:g} {unit}{why}); held at the prior")
        hold(graph, values, copies, prior, weak, prior_sigma)
        if name == "lever_arm":
            free.lever_axes = tuple(bool(x) for x in estimated & ~weak)
            free.lever_arm = any(free.lever_axes)
        elif name == "time_offset":
            free.time_offset = False
        else:
            free.sensors[name] = tuple(bool(x) for x in estimated & ~weak)
    if held:
        for name, why in held.items():
            log.warning("calibgraph: warning: %s %s", name if "." in name else f"gps.{name}", why)
        result = run(values, "flight graph, held")
    for c in builder.constants.values():  # the axes held by design say so too
        if c.held_why and _wanted(c.estimate):
            held[c.name] = (held[c.name] + "; " if c.name in held else "") + c.held_why
    cov = Covariances(result, ordering=order)
    return FlightSolution(graph, result, cov, free, start.keyframes, start.fix_keyframe, held, builder=builder)
