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

from calibgraph.factors.body_velocity import BodyVelocityFactor
from calibgraph.factors.gps_position import GpsPositionFactor, Slot, measurement_data
from calibgraph.factors.gps_velocity import GpsVelocityFactor
from calibgraph.graph import Covariances, Graph
from calibgraph.pipelines.stages.flight_data import FlightData, interval_mean
from calibgraph.pipelines.stages.flight_init import Start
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


@dataclass
class Free:
    lever_arm: bool = True
    time_offset: bool = True
    lever_axes: tuple[bool, bool, bool] = (True, True, True)  # with lever_arm: the axes estimated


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


def preintegrate(data: FlightData, keyframes: np.ndarray, params: gtsam.PreintegrationParams,
                 bias: gtsam.imuBias.ConstantBias) -> list[gtsam.PreintegratedImuMeasurements]:
    """One preintegration per keyframe interval; segment boundaries are the IMU sample times and
    the keyframe times, each segment integrates the readings interpolated at its midpoint.

    For readings that average the interval after their stamp, the midpoint value leads by half a
    sample, and GTSAM's first-order step (the specific force rotated by the attitude at the
    segment's start) lags by as much: on a noise-free simulated flight the GPS time offset comes
    out within 0.4 ms of the truth, against 2.9 ms with each reading held over its own interval."""
    bounds = np.unique(np.r_[data.t[(data.t > keyframes[0]) & (data.t < keyframes[-1])], keyframes])
    mid = 0.5 * (bounds[1:] + bounds[:-1])
    acc, gyr = data.imu_at(mid)
    dts = np.diff(bounds)
    cut = np.searchsorted(bounds, keyframes)
    pims = []
    for k in range(len(keyframes) - 1):
        pim = gtsam.PreintegratedImuMeasurements(params, bias)
        for s in range(cut[k], cut[k + 1]):
            pim.integrateMeasurement(acc[s], gyr[s], dts[s])
        pims.append(pim)
    return pims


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

    def __init__(self, data: FlightData, start: Start, cfg):
        self.data, self.start, self.cfg = data, start, cfg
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
            sig = np.r_[np.full(3, imu.accel_random_walk), np.full(3, imu.gyro_random_walk)] * np.sqrt(dt)
            graph.add("bias_walk", gtsam.BetweenFactorConstantBias(
                B(k), B(k + 1), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(sig)))

        gcfg = cfg.gps
        lever_prior = np.asarray(gcfg.lever_arm.prior, float)
        d0 = np.array([gcfg.time_offset.prior_s])
        segments = int(self.segment[-1]) + 1
        for s in range(segments):  # one copy of each constant per segment, tied (see SEGMENT_S)
            if free.lever_arm:
                graph.insert(L(s), _start(values, L(s), lever_prior))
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
        for j, (tj, z) in enumerate(zip(data.gps_t, data.gps_ned)):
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
        if data.gps_vel is not None:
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
        return graph


def chronological(graph: Graph, fix_keyframe: np.ndarray, segment: np.ndarray) -> list[int]:
    """An elimination order for the flight graph: keyframe by keyframe (pose, velocity, bias, then
    the receiver biases of its fixes), each segment's copies of the constants after its last
    keyframe, the odometer's rotation last. It fills in no more than COLAMD's and costs nothing
    to compute, where COLAMD's time grows faster than the flight."""
    present = graph.values
    by_keyframe: dict[int, list[int]] = {}
    for j, k in enumerate(fix_keyframe):
        if present.exists(G(j)):
            by_keyframe.setdefault(int(k), []).append(G(j))
    order: list[int] = []
    for k in range(len(segment)):
        order += [X(k), V(k), B(k)] + by_keyframe.get(k, [])
        if k + 1 == len(segment) or segment[k + 1] != segment[k]:
            order += [c for c in (L(int(segment[k])), D(int(segment[k]))) if present.exists(c)]
    order += [ODOM_ROT] if present.exists(ODOM_ROT) else []
    if len(order) != present.size():
        raise AssertionError("the chronological order misses variables of the flight graph")
    return order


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


def solve(data: FlightData, start: Start, cfg) -> FlightSolution:
    """Solve; where the flight leaves the lever arm or the time offset undetermined (sigma above
    its ``max_sigma``) and the config says ``auto``, hold it at its prior and solve again."""
    builder = FlightGraphBuilder(data, start, cfg)
    gcfg = cfg.gps
    free = Free(_wanted(gcfg.lever_arm.estimate), _wanted(gcfg.time_offset.estimate))

    def solve_once(free: Free, values: gtsam.Values | None, label: str):
        graph = builder.build(free, values)
        if values is None:
            log.info("  graph: %d keyframes, %d factors (%s)", len(start.keyframes), graph.graph.size(),
                     ", ".join(f"{g} {len(i)}" for g, i in graph.groups.items()))
        order = chronological(graph, start.fix_keyframe, builder.segment)
        result = graph.solve(max_iterations=cfg.solver.max_iterations,
                             relative_tolerance=cfg.solver.relative_tolerance, label=label, ordering=order)
        return graph, result, Covariances(result, ordering=order)

    graph, result, cov = solve_once(free, None, "flight graph")
    held: dict[str, str] = {}
    if free.lever_arm:
        s = cov.sigma(LEVER)
        weak = s > gcfg.lever_arm.max_sigma_m
        if gcfg.lever_arm.estimate == "auto" and weak.any():
            axes = ", ".join("xyz"[i] for i in np.flatnonzero(weak))
            held["lever_arm"] = (f"{axes} not observable in this flight (sigma {np.array2string(s, precision=3)} m, "
                                 f"above {gcfg.lever_arm.max_sigma_m:g} m: too few turns and tilts); held at the prior")
            free.lever_axes = tuple(bool(x) for x in ~weak)
    if free.time_offset:
        s = cov.sigma(OFFSET)
        if gcfg.time_offset.estimate == "auto" and s.max() > gcfg.time_offset.max_sigma_s:
            held["time_offset"] = (f"not observable in this flight (sigma {s[0]:.3g} s above "
                                   f"{gcfg.time_offset.max_sigma_s:g} s: too little speed and acceleration); held at "
                                   "its prior")
    if held:
        for name, why in held.items():
            log.warning("calibgraph: warning: gps.%s %s", name, why)
        free = Free(free.lever_arm and any(free.lever_axes), free.time_offset and "time_offset" not in held,
                    free.lever_axes)
        graph, result, cov = solve_once(free, result.values, "flight graph, held")
    return FlightSolution(graph, result, cov, free, start.keyframes, start.fix_keyframe, held)
