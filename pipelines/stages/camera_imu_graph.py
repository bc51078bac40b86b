"""The camera-IMU graph: keyframes at the images linked by IMU preintegration, the target's
corners in every image, one camera-IMU pose and one time offset.

States at each used image ``k`` (keyframe at ``t_cam,k + δ0`` on the IMU clock): pose ``X_k``
(Pose3, IMU in the world), velocity ``V_k``, IMU bias ``B_k``. Constants: ``world_T_target``
(``T0``), ``body_T_cam`` (``C0``), the offset's correction ``δ`` (``D0``) and, with
``solver.intrinsics: estimate``, the camera's intrinsics (``K0``: determined by the same corners,
so their uncertainty is in the extrinsics' sigmas). Factors:

- ``CombinedImuFactor(X_k, V_k, X_k+1, V_k+1, B_k, B_k+1)``: the readings between keyframes
  preintegrated (Forster et al., TRO 2017), the bias random walk inside the factor;
- :class:`~calibgraph.factors.camera_imu_projection.CameraImuProjectionFactor` per image;
- priors: the first bias (its turn-on sigma), ``body_T_cam``'s translation (weak), the offset
  (weak), and the gauge: the first keyframe's position and its rotation about gravity only
  (a Gaussian whose information on rotation lies along ``R_0^T e_z``; roll and pitch are seen
  through gravity and left free).

Solved by Levenberg–Marquardt from Python (:mod:`calibgraph.solver`). When ``|δ|`` exceeds
``solver.relinearize_offset_s`` the keyframes move to ``t_cam + δ0 + δ``, the readings are
preintegrated again and the graph solved again (``δ`` enters the factor to first order only);
with ``solver.sigma_px: auto`` the pixel sigma is the residuals' own (robust scatter) and the
graph is solved again while it changes by more than 10 %.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from calibgraph.errors import ObservabilityError
from calibgraph.factors.camera_imu_projection import CameraImuProjectionFactor
from calibgraph.factors.robust import RowKernel
from calibgraph.pipelines.stages.camera_calibration import View
from calibgraph.pipelines.stages.camera_imu_data import ImuData
from calibgraph.pipelines.stages.camera_imu_init import Start
from calibgraph.preintegration import per_interval, segments
from calibgraph.solver import SolveResult, levenberg_marquardt

log = logging.getLogger("calibgraph")

TARGET, EXTRINSIC, OFFSET = gtsam.symbol("t", 0), gtsam.symbol("c", 0), gtsam.symbol("d", 0)
INTRINSICS = gtsam.symbol("k", 0)
LINE_DELAY = gtsam.symbol("l", 0)


@dataclass
class States:
    R: np.ndarray  # (K,3,3) body in world
    p: np.ndarray  # (K,3)
    v: np.ndarray  # (K,3)
    bias: np.ndarray  # (K,6) accel, gyro
    T_wt: gtsam.Pose3
    T_bc: gtsam.Pose3


@dataclass
class Solution:
    views: list[View]
    keyframes: np.ndarray  # IMU-clock times of the final pass
    states: States
    time_offset: float  # s, t_imu = t_cam + time_offset
    time_offset_sigma: float
    body_T_cam: gtsam.Pose3
    body_T_cam_cov: np.ndarray  # 6x6 GTSAM tangent [rotation, translation]
    T_cam_imu: np.ndarray  # 4x4, maps IMU-frame points into the camera frame
    cam_imu_cov: np.ndarray  # 6x6 tangent of cam_T_imu (right perturbation)
    sigma_px: float
    residuals: list[np.ndarray]  # per view (N,2) model − measured, px
    result: SolveResult
    passes: list[dict] = field(default_factory=list)
    camera: object = None  # the CameraModel at the solution (estimated or held)
    intrinsics_cov: np.ndarray | None = None  # when estimated
    line_delay: float | None = None  # s a row, when a rolling shutter is modelled
    line_delay_sigma: float | None = None

    @property
    def cam_imu_sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cam_imu_cov))


def imu_params(imu: ImuData) -> gtsam.PreintegrationCombinedParams:
    params = gtsam.PreintegrationCombinedParams.MakeSharedD(imu.gravity)
    params.setAccelerometerCovariance(np.eye(3) * imu.accel_density ** 2)
    params.setGyroscopeCovariance(np.eye(3) * imu.gyro_density ** 2)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    params.setBiasAccCovariance(np.eye(3) * imu.accel_random_walk ** 2)
    params.setBiasOmegaCovariance(np.eye(3) * imu.gyro_random_walk ** 2)
    return params


def preintegrate(imu: ImuData, keyframes: np.ndarray, params, bias: gtsam.imuBias.ConstantBias,
                 sample: str = "average"):
    """One combined preintegration per keyframe interval; segment bounds at the IMU samples and the
    keyframes, each segment integrating the mean rate ``ω̄`` and specific force ``f̄`` over it.
    ``sample: average`` (a reading is the mean over the interval after its stamp, as MEMS IMUs'
    internal filters and calibgraph's simulators give it): the reading whose interval holds the
    segment; ``point`` (instantaneous samples): the readings interpolated at the segment's midpoint.

    GTSAM's step ``Δv += ΔR_i f dt`` turns the force by the rotation at the segment's start; the
    mean force acts at its middle, so it is fed turned by half the segment's rotation,
    ``f̄ + (ω̄ dt/2) × f̄`` (the midpoint rule, second order). Without it, a rig turning at 1 rad/s
    under 10 m/s² gathers 1.3 mm/s of velocity error per 50 ms at 200 Hz, three times the noise;
    interpolating averaged readings to the midpoint instead (the flight graph's
    :func:`~calibgraph.pipelines.stages.flight_graph.preintegrate`) would make the gyro lead by half
    a sample and bias the time offset by as much."""
    seg = segments(imu.t, keyframes)
    if sample == "average":
        k = np.clip(np.searchsorted(imu.t, seg.mid, side="right") - 1, 0, len(imu.t) - 1)
        acc, gyr = imu.accel[k], imu.gyro[k]
    else:
        acc, gyr = imu.at(seg.mid)
    acc = acc + np.cross(0.5 * (gyr - bias.gyroscope()) * seg.dt[:, None], acc - bias.accelerometer())
    return per_interval(lambda: gtsam.PreintegratedCombinedMeasurements(params, bias), seg, acc, gyr)


def states_from_start(start: Start, cfg) -> States:
    R_tc = np.array([p.rotation().matrix().T for p in start.camera_T_target])
    p_tc = np.array([-p.rotation().matrix().T @ p.translation() for p in start.camera_T_target])
    t_bc = np.asarray(cfg.extrinsic.translation_prior, float)
    R_tb = R_tc @ start.R_bc.T
    p_tb = p_tc - R_tb @ t_bc
    R = start.R_wt @ R_tb
    p = p_tb @ start.R_wt.T
    kt = np.array([v.t for v in start.views]) + start.time_offset
    v = np.gradient(p, kt, axis=0)
    bias = np.tile(np.r_[np.zeros(3), start.gyro_bias], (len(kt), 1))
    return States(R, p, v, bias, gtsam.Pose3(gtsam.Rot3(start.R_wt), np.zeros(3)),
                  gtsam.Pose3(gtsam.Rot3(start.R_bc), t_bc))


def _gauge(R0: np.ndarray, p0: np.ndarray, sigma_rad: float, sigma_m: float) -> gtsam.PriorFactorPose3:
    """The first keyframe's position and its rotation about gravity (world z) only."""
    a = R0.T @ np.array([0.0, 0.0, 1.0])  # R0 Exp(a θ) = Exp(e_z θ) R0
    sqrt_info = np.zeros((6, 6))
    sqrt_info[0, :3] = a / sigma_rad
    sqrt_info[3:, 3:] = np.eye(3) / sigma_m
    return gtsam.PriorFactorPose3(X(0), gtsam.Pose3(gtsam.Rot3(R0), p0),
                                  gtsam.noiseModel.Gaussian.SqrtInformation(sqrt_info))


def _omega(imu: ImuData, kt: np.ndarray, states: States) -> np.ndarray:
    return imu.at(kt)[1] - states.bias[:, 3:]


def build(views, kt, states: States, imu: ImuData, camera, points, sigma_px: float, td: float, cfg):
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    n = len(kt)
    params = imu_params(imu)
    bias_lin = gtsam.imuBias.ConstantBias(states.bias[0, :3], states.bias[0, 3:])
    pims = preintegrate(imu, kt, params, bias_lin, cfg.imu.sample)
    for k in range(n):
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3(states.R[k]), states.p[k]))
        values.insert(V(k), states.v[k].copy())
        values.insert(B(k), gtsam.imuBias.ConstantBias(states.bias[k, :3], states.bias[k, 3:]))
    values.insert(TARGET, states.T_wt)
    values.insert(EXTRINSIC, states.T_bc)
    values.insert(OFFSET, np.zeros(1))
    estimate = cfg.solver.intrinsics == "estimate"
    if estimate:
        values.insert(INTRINSICS, np.asarray(camera.intrinsics, float).copy())
    rolling = rolling_shutter(cfg)
    if rolling:
        lcfg = cfg.line_delay
        values.insert(LINE_DELAY, np.array([lcfg.start_s]))
        graph.add(gtsam.PriorFactorVector(LINE_DELAY, np.array([lcfg.start_s]), gtsam.noiseModel.Isotropic.Sigma(
            1, lcfg.prior_sigma_s if lcfg.estimate else 1e-12)))
    for k in range(n - 1):
        graph.add(gtsam.CombinedImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), B(k + 1), pims[k]))
    icfg = cfg.imu
    graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(
        np.r_[np.full(3, icfg.accel_bias_sigma), np.full(3, icfg.gyro_bias_sigma)])))
    graph.add(_gauge(states.R[0], states.p[0], 1e-2, 1e-2))
    ecfg = cfg.extrinsic
    graph.add(gtsam.PriorFactorPose3(EXTRINSIC, gtsam.Pose3(states.T_bc.rotation(),
                                                            np.asarray(ecfg.translation_prior, float)),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 10.0),
                                                                            np.full(3, ecfg.translation_prior_sigma_m)])))
    graph.add(gtsam.PriorFactorVector(OFFSET, np.array([cfg.time_offset.prior_s - td]),
                                      gtsam.noiseModel.Isotropic.Sigma(1, cfg.time_offset.prior_sigma_s)))
    omega = _omega(imu, kt, states)
    kernel = RowKernel(cfg.solver.robust.kernel, cfg.solver.robust.k)
    factors = []
    for k, view in enumerate(views):
        f = CameraImuProjectionFactor(X(k), V(k), TARGET, EXTRINSIC, OFFSET, omega[k], camera, points[view.ids],
                                      view.pixels, sigma_px, kernel, INTRINSICS if estimate else None,
                                      LINE_DELAY if rolling else None)
        factors.append(f)
        graph.add(f.gtsam_factor())
    return graph, values, factors


def rolling_shutter(cfg) -> bool:
    """Whether the graph carries each corner by its row's read-out time (``line_delay``)."""
    return bool(cfg.line_delay.estimate or cfg.line_delay.start_s != 0.0)


def _states(values: gtsam.Values, n: int, carry: float, omega: np.ndarray) -> States:
    """The solved states, each keyframe carried over ``carry`` seconds (to the corrected image time)."""
    R, p, v, b = [], [], [], []
    for k in range(n):
        pose = values.atPose3(X(k))
        vel = values.atVector(V(k))
        R.append(pose.rotation().matrix() @ gtsam.Rot3.Expmap(omega[k] * carry).matrix())
        p.append(pose.translation() + vel * carry)
        v.append(vel)
        bias = values.atConstantBias(B(k))
        b.append(np.r_[bias.accelerometer(), bias.gyroscope()])
    return States(np.array(R), np.array(p), np.array(v), np.array(b), values.atPose3(TARGET),
                  values.atPose3(EXTRINSIC))


def robust_sigma(residuals: list[np.ndarray]) -> float:
    comp = np.concatenate([r.ravel() for r in residuals])
    comp = comp[np.isfinite(comp)]
    return max(float(1.4826 * np.median(np.abs(comp - np.median(comp)))), 1e-3)


def solve(start: Start, imu: ImuData, camera, points: np.ndarray, cfg, sigma_px0: float | None) -> Solution:
    views = start.views
    t_cam = np.array([v.t for v in views])
    scfg = cfg.solver
    auto = scfg.sigma_px == "auto"
    sigma = float(sigma_px0 if (auto and sigma_px0) else (1.0 if auto else scfg.sigma_px))
    td = start.time_offset
    states = states_from_start(start, cfg)
    passes: list[dict] = []
    for attempt in range(scfg.max_passes):
        kt = t_cam + td
        graph, values, factors = build(views, kt, states, imu, camera, points, sigma, td, cfg)
        result = levenberg_marquardt(graph, values, max_iterations=scfg.max_iterations)
        if scfg.intrinsics == "estimate":
            camera = camera.with_intrinsics(result.values.atVector(INTRINSICS))
        delta = float(result.values.atVector(OFFSET)[0])
        residuals = [f.residual_px(result.values) for f in factors]
        sigma_hat = robust_sigma(residuals)
        passes.append({"time_offset_s": td + delta, "delta_s": delta, "sigma_px": sigma, "residual_sigma_px": sigma_hat,
                       "iterations": result.iterations, "error": result.final_error})
        log.info("  pass %d: time offset %+.3f ms (correction %+.3f ms), pixel sigma %.3f -> %.3f px, %d iterations",
                 attempt + 1, (td + delta) * 1e3, delta * 1e3, sigma, sigma_hat, result.iterations)
        again_offset = abs(delta) > scfg.relinearize_offset_s
        again_sigma = auto and abs(sigma_hat / sigma - 1.0) > 0.1
        if not (again_offset or again_sigma) or attempt == scfg.max_passes - 1:
            break
        omega = _omega(imu, kt, _states(result.values, len(kt), 0.0, np.zeros((len(kt), 3))))
        carry = delta if again_offset else 0.0
        states = _states(result.values, len(kt), carry, omega)
        td += carry
        if auto:
            sigma = sigma_hat
    values = result.values
    cov_bc = result.covariance(EXTRINSIC)
    cov_d = result.covariance(OFFSET)
    T_bc = values.atPose3(EXTRINSIC)
    Ad = T_bc.AdjointMap()
    cov_ci = Ad @ cov_bc @ Ad.T
    cov_k = result.covariance(INTRINSICS) if scfg.intrinsics == "estimate" else None
    line = line_sigma = None
    if rolling_shutter(cfg):
        line = float(values.atVector(LINE_DELAY)[0])
        line_sigma = float(np.sqrt(result.covariance(LINE_DELAY)[0, 0])) if cfg.line_delay.estimate else 0.0
    solution = Solution(views, kt, _states(values, len(kt), 0.0, np.zeros((len(kt), 3))), td + delta,
                        float(np.sqrt(cov_d[0, 0])), T_bc, cov_bc, T_bc.inverse().matrix(), cov_ci, sigma, residuals,
                        result, passes, camera, cov_k, line, line_sigma)
    check_sigmas(solution, cfg)
    return solution


def check_sigmas(sol: Solution, cfg) -> None:
    """ObservabilityError when the marginal sigmas exceed the config's limits."""
    ocfg = cfg.observability
    sig = sol.cam_imu_sigma
    rot = float(np.degrees(np.linalg.norm(sig[:3])))
    trans = float(np.linalg.norm(sig[3:]))
    bad = []
    if rot > ocfg.max_rotation_sigma_deg:
        bad.append(f"rotation sigma {rot:.2g} deg > {ocfg.max_rotation_sigma_deg:g}")
    if trans > ocfg.max_translation_sigma_m:
        bad.append(f"translation sigma {trans:.2g} m > {ocfg.max_translation_sigma_m:g}")
    if sol.time_offset_sigma > ocfg.max_time_offset_sigma_s:
        bad.append(f"time offset sigma {sol.time_offset_sigma * 1e3:.2g} ms > {ocfg.max_time_offset_sigma_s * 1e3:g}")
    if bad:
        raise ObservabilityError("the recording does not determine the camera-IMU calibration (" + "; ".join(bad)
                                 + "): record again rotating and accelerating the rig about and along all three axes")
