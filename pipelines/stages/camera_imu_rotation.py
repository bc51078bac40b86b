"""Targetless camera-IMU calibration (``target.type: none``): the camera-IMU rotation and the time
offset from the camera's attitudes (structure from motion on natural images) and the gyroscope.

1. Camera attitudes ``R_cw,k`` at the image times ``t_k`` (camera clock) from
   :func:`calibgraph.vision.sfm.reconstruct` (intrinsics from ``--prior camera`` or refined by it);
   their world frame and scale are arbitrary, which the rotations between images do not see.
2. Start values as the target pipeline's (:mod:`camera_imu_init`): the camera's rotation rate
   ``Log(R_wc,k^T R_wc,k+1) / Δt`` cross-correlated in norm with the gyro's over ``±init.max_time_offset_s``
   (the peak refined by a parabola), then hand–eye on the rates (Kabsch) for ``R_bc`` and ``b_g``.
3. One graph: a :class:`~calibgraph.factors.camera_rotation.CameraRotationFactor` per consecutive
   pair of registered images (no more than ``targetless.max_pair_gap_s`` apart, turning under 90°),
   variables ``R_bc`` (Rot3), the offset ``δ`` (Vector1, ``t_imu = t_cam + δ``) and the gyro bias
   (one, or a random-walk chain of one per pair); priors on the bias (its turn-on sigma) and the
   offset (weak). Levenberg–Marquardt (:func:`calibgraph.solver.levenberg_marquardt`); with
   ``targetless.sigma_deg: auto`` the rotation measurement's sigma is the residuals' own (robust
   scatter, less the gyro's white noise over the interval) and the graph is solved again while it
   changes by more than 10 %.
4. Sigmas: the marginal covariance of the last linearisation. Consecutive pairs share an image, so
   an attitude's error enters two residuals with opposite signs (lag-one correlation ``−½`` for
   errors independent image to image); the covariance is corrected for the residuals' measured
   lag-one correlation (a sandwich ``A⁻¹ B A⁻¹`` with ``B`` the information under the banded
   residual covariance, Newey & West 1987 with one lag and uniform weight), never made smaller than
   a tenth of the uncorrected one's variance.

The camera's translation on the IMU is not determined without a target or a metric scale: it is
reported as such.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import gtsam
import numpy as np

from calibgraph.errors import ObservabilityError
from calibgraph.factors.camera_rotation import CameraRotationFactor
from calibgraph.pipelines.stages import camera_imu_init
from calibgraph.pipelines.stages.camera_imu_data import ImuData
from calibgraph.pipelines.stages.flight_data import interval_mean
from calibgraph.solver import SolveResult, levenberg_marquardt

log = logging.getLogger("calibgraph")

ROTATION, OFFSET = gtsam.symbol("r", 0), gtsam.symbol("d", 0)
TRANSLATION_NOTE = "not determined without a target (rotation and time offset only)"


def _bias_key(k: int) -> int:
    return gtsam.symbol("g", k)


@dataclass
class Attitudes:
    """Camera attitudes at image times: what the rotation graph needs from SfM (or any source)."""

    t: np.ndarray  # (F,) camera clock, s, increasing
    R_cw: np.ndarray  # (F, 3, 3) camera from world (any world)
    frames: np.ndarray  # (F,) frame indices of the stream
    source: str = "structure from motion"


@dataclass
class RotationStart:
    time_offset: float
    R_bc: np.ndarray
    gyro_bias: np.ndarray
    correlation: tuple[np.ndarray, np.ndarray]
    rate_span: np.ndarray  # (M, 2) camera-clock intervals of the camera rates
    rate_cam: np.ndarray  # (M, 3) camera rotation rate, camera frame
    singular_values: np.ndarray


@dataclass
class RotationSolution:
    R_bc: np.ndarray  # camera in the IMU frame
    R_bc_cov: np.ndarray  # 3x3, right perturbation of R_bc, rad²
    time_offset: float  # t_imu = t_cam + time_offset
    time_offset_sigma: float
    gyro_bias: np.ndarray  # (K, 3): one row (constant) or one per pair
    sigma_rad: float  # the rotation measurement's sigma (camera part)
    pairs: np.ndarray  # (M, 2) indices into the attitudes
    residuals: np.ndarray  # (M, 3) rad, unwhitened, at the solution
    lag1_correlation: float  # of consecutive residuals (mean over the axes)
    naive_cov: np.ndarray  # 4x4 [R_bc tangent, δ] before the correction for that correlation
    result: SolveResult
    passes: list[dict] = field(default_factory=list)
    image_sigma_deg: float = 0.0  # the residuals' part independent image to image (attitude error per image)
    pair_sigma_deg: float = 0.0  # and independent pair to pair (gyro noise, anything else)

    @property
    def R_cam_imu(self) -> np.ndarray:
        return self.R_bc.T

    @property
    def R_cam_imu_cov(self) -> np.ndarray:
        """Right perturbation of ``R_cam_imu = R_bc^T``: ``Exp(−φ) R_bc^T = R_bc^T Exp(−R_bc φ)``."""
        return self.R_bc @ self.R_bc_cov @ self.R_bc.T

    @property
    def rotation_sigma_deg(self) -> float:
        return float(np.degrees(np.sqrt(np.trace(self.R_bc_cov))))


# -- start values --------------------------------------------------------------------------------


def initialise(att: Attitudes, imu: ImuData, cfg) -> RotationStart:
    """Cross-correlation of the rotation rates' norms, then hand–eye (as the target pipeline's)."""
    R_wc = np.transpose(att.R_cw, (0, 2, 1))
    period = float(np.median(np.diff(att.t)))
    spans, rate_cam = camera_imu_init.camera_rates(att.t, R_wc, period)
    if len(rate_cam) < 10:
        raise ObservabilityError(f"only {len(rate_cam)} pairs of consecutive registered images; the camera's rotation "
                                 "rate needs images registered over consecutive frames")
    td0, curve = camera_imu_init.time_offset(imu, spans, rate_cam, cfg.init.max_time_offset_s,
                                             cfg.init.time_offset_step_s)
    inside = (spans[:, 0] + td0 >= imu.t[0]) & (spans[:, 1] + td0 <= imu.t[-1])
    rate_imu = interval_mean(imu.t, imu.gyro, spans[inside, 0] + td0, spans[inside, 1] + td0)
    R_bc, b_g, s = camera_imu_init.hand_eye(rate_imu, rate_cam[inside])
    if s[1] < 1e-3 * max(s[0], 1e-12):
        raise ObservabilityError("the rig turned about one axis only: the camera-IMU rotation is not determined; "
                                 "record again rotating about all three axes")
    log.info("  start: time offset %+.2f ms (correlation %.3f), camera-IMU rotation %s deg, gyro bias %s rad/s",
             td0 * 1e3, float(np.max(curve[1])), np.array2string(np.degrees(gtsam.Rot3(R_bc).xyz()), precision=2),
             np.array2string(b_g, precision=4))
    return RotationStart(td0, R_bc, b_g, curve, spans, rate_cam, s)


# -- the graph -----------------------------------------------------------------------------------


def pairs_of(att: Attitudes, max_gap_s: float, max_angle_deg: float = 90.0) -> np.ndarray:
    """Consecutive registered images no more than ``max_gap_s`` apart, turning less than ``max_angle_deg``."""
    out = []
    for k in range(len(att.t) - 1):
        if not 0 < att.t[k + 1] - att.t[k] <= max_gap_s:
            continue
        angle = np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(att.R_cw[k] @ att.R_cw[k + 1].T)))
        if np.degrees(angle) < max_angle_deg:
            out.append((k, k + 1))
    return np.asarray(out, int).reshape(-1, 2)


def _robust(base: gtsam.noiseModel.Base, robust) -> gtsam.noiseModel.Base:
    kinds = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
             "tukey": gtsam.noiseModel.mEstimator.Tukey, "geman_mcclure": gtsam.noiseModel.mEstimator.GemanMcClure}
    if robust.kernel == "none":
        return base
    return gtsam.noiseModel.Robust.Create(kinds[robust.kernel].Create(robust.k), base)


def _sigmas(dt: np.ndarray, sigma_c: float, gyro_density: float) -> np.ndarray:
    """Per pair: the camera part and the gyro's white noise integrated over the interval."""
    return np.sqrt(sigma_c ** 2 + gyro_density ** 2 * dt)


def build(att: Attitudes, pairs: np.ndarray, imu: ImuData, start_values: dict, sigma_c: float, cfg):
    tcfg = cfg.targetless
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    values.insert(ROTATION, gtsam.Rot3(start_values["R_bc"]))
    values.insert(OFFSET, np.array([start_values["time_offset"]]))
    chain = tcfg.gyro_bias == "random_walk"
    bias = np.atleast_2d(start_values["gyro_bias"])
    n_bias = len(pairs) if chain else 1
    for k in range(n_bias):
        values.insert(_bias_key(k), np.asarray(bias[min(k, len(bias) - 1)], float).copy())
    dt = att.t[pairs[:, 1]] - att.t[pairs[:, 0]]
    sig = _sigmas(dt, sigma_c, imu.gyro_density)
    factors = []
    for m, (i, j) in enumerate(pairs):
        noise = _robust(gtsam.noiseModel.Isotropic.Sigma(3, float(sig[m])), tcfg.robust)
        f = CameraRotationFactor(ROTATION, OFFSET, _bias_key(m if chain else 0), att.t[i], att.t[j],
                                 att.R_cw[i] @ att.R_cw[j].T, imu.t, imu.gyro, noise, cfg.imu.sample)
        factors.append(f)
        graph.add(f.gtsam_factor())
    graph.add(gtsam.PriorFactorVector(_bias_key(0), np.zeros(3),
                                      gtsam.noiseModel.Isotropic.Sigma(3, cfg.imu.gyro_bias_sigma)))
    if chain:
        mid = 0.5 * (att.t[pairs[:, 0]] + att.t[pairs[:, 1]])
        for m in range(n_bias - 1):
            s = max(imu.gyro_random_walk * np.sqrt(mid[m + 1] - mid[m]), 1e-9)
            graph.add(gtsam.BetweenFactorVector(_bias_key(m), _bias_key(m + 1), np.zeros(3),
                                                gtsam.noiseModel.Isotropic.Sigma(3, s)))
    graph.add(gtsam.PriorFactorVector(OFFSET, np.array([cfg.time_offset.prior_s]),
                                      gtsam.noiseModel.Isotropic.Sigma(1, cfg.time_offset.prior_sigma_s)))
    return graph, values, factors, sig


def robust_sigma(residuals: np.ndarray) -> float:
    comp = residuals.ravel()
    comp = comp[np.isfinite(comp)]
    return max(float(1.4826 * np.median(np.abs(comp - np.median(comp)))), 1e-7)


def noise_split(residuals: np.ndarray, pairs: np.ndarray, sig: np.ndarray) -> tuple[float, float, float]:
    """The whitened residuals' scatter split into a part per image and a part per pair.

    An attitude error ``n_k`` independent image to image enters pair ``k`` as ``n_k+1 − n_k``:
    lag-0 variance ``2 s_f²``, lag-1 ``−s_f²`` between pairs that share an image; the gyro's noise
    and any error of the pair alone add ``s_p²`` at lag 0. From the measured lag-0 and lag-1
    covariances ``c0, c1`` (per axis, whitened): ``s_f² = clip(−c1, 0, c0/2)``, ``s_p² = c0 − 2 s_f²``.
    Returns ``(s_f², s_p², ρ = c1 / c0)``."""
    w = residuals / sig[:, None]
    adjacent = np.flatnonzero(pairs[1:, 0] == pairs[:-1, 1])
    c0 = float(np.mean(w * w))
    c1 = float(np.mean(w[adjacent + 1] * w[adjacent])) if len(adjacent) else 0.0
    s_f2 = float(np.clip(-c1, 0.0, c0 / 2))
    return s_f2, c0 - 2 * s_f2, c1 / max(c0, 1e-300)


def sandwich_covariance(graph, n_rotation_factors: int, values: gtsam.Values, pairs: np.ndarray, s_f2: float,
                        s_p2: float) -> np.ndarray:
    """``A⁻¹ B A⁻¹`` of [R_bc tangent, δ] (4x4), over every variable (dense: a few hundred at most).

    ``A = J^T J`` of the whitened linearisation; ``B`` the same with the rotation factors' rows
    under their banded covariance (``s_p² + 2 s_f²`` on the diagonal, ``−s_f²`` between pairs that
    share an image: positive semi-definite by construction)."""
    linear = graph.linearize(values)
    ordering = gtsam.Ordering()
    keys = [ROTATION, OFFSET] + [k for k in values.keys() if k not in (ROTATION, OFFSET)]
    for k in keys:
        ordering.push_back(k)
    A_all, _ = linear.jacobian(ordering)
    info = A_all.T @ A_all
    J = A_all[:3 * n_rotation_factors].reshape(n_rotation_factors, 3, -1)  # the rotation factors come first
    JtJ = np.einsum("mia,mib->ab", J, J)
    B = info + (s_p2 + 2 * s_f2 - 1.0) * JtJ
    adjacent = np.flatnonzero(pairs[1:, 0] == pairs[:-1, 1])
    if len(adjacent) and s_f2 > 0:
        cross = np.einsum("mia,mib->ab", J[adjacent + 1], J[adjacent])
        B -= s_f2 * (cross + cross.T)
    P = np.linalg.inv(info)
    return (P @ B @ P)[:4, :4]


def solve(att: Attitudes, start: RotationStart, imu: ImuData, cfg) -> RotationSolution:
    tcfg = cfg.targetless
    pairs = pairs_of(att, tcfg.max_pair_gap_s)
    if len(pairs) < tcfg.min_pairs:
        raise ObservabilityError(f"{len(pairs)} pairs of consecutive registered images; the targetless camera-IMU "
                                 f"calibration needs at least {tcfg.min_pairs}: record longer, or register more images")
    auto = tcfg.sigma_deg == "auto"
    sigma_c = np.radians(0.1 if auto else float(tcfg.sigma_deg))
    current = {"R_bc": start.R_bc, "time_offset": start.time_offset, "gyro_bias": start.gyro_bias}
    passes: list[dict] = []
    for attempt in range(tcfg.max_passes):
        graph, values, factors, sig = build(att, pairs, imu, current, sigma_c, cfg)
        result = levenberg_marquardt(graph, values, max_iterations=tcfg.max_iterations)
        res = np.array([f.residual(result.values) for f in factors])
        total = robust_sigma(res)
        dt = float(np.median(att.t[pairs[:, 1]] - att.t[pairs[:, 0]]))
        sigma_hat = float(np.sqrt(max(total ** 2 - imu.gyro_density ** 2 * dt, (0.05 * total) ** 2)))
        td = float(result.values.atVector(OFFSET)[0])
        passes.append({"time_offset_s": td, "sigma_deg": float(np.degrees(sigma_c)),
                       "residual_sigma_deg": float(np.degrees(sigma_hat)), "iterations": result.iterations,
                       "error": result.final_error})
        log.info("  pass %d: time offset %+.3f ms, rotation sigma %.4f -> %.4f deg, %d iterations", attempt + 1,
                 td * 1e3, np.degrees(sigma_c), np.degrees(sigma_hat), result.iterations)
        n_bias = len(pairs) if tcfg.gyro_bias == "random_walk" else 1
        current = {"R_bc": result.values.atRot3(ROTATION).matrix(), "time_offset": td,
                   "gyro_bias": np.array([result.values.atVector(_bias_key(k)) for k in range(n_bias)])}
        if not auto or abs(sigma_hat / sigma_c - 1.0) <= 0.1 or attempt == tcfg.max_passes - 1:
            break
        sigma_c = sigma_hat
    values = result.values
    naive = _joint_covariance(result, [ROTATION, OFFSET])
    s_f2, s_p2, rho = noise_split(res, pairs, sig)
    cov = sandwich_covariance(graph, len(factors), values, pairs, s_f2, s_p2) if tcfg.correlation_correction \
        else naive
    sol = RotationSolution(values.atRot3(ROTATION).matrix(), cov[:3, :3], float(values.atVector(OFFSET)[0]),
                           float(np.sqrt(cov[3, 3])), current["gyro_bias"], sigma_c, pairs, res, rho, naive, result,
                           passes, float(np.degrees(np.sqrt(s_f2)) * np.median(sig)),
                           float(np.degrees(np.sqrt(s_p2)) * np.median(sig)))
    log.info("  residuals' lag-one correlation %.2f (error per image %.4f deg, per pair %.4f deg); sigmas %s "
             "(rotation %.4f -> %.4f deg, offset %.3f -> %.3f ms)", rho, sol.image_sigma_deg, sol.pair_sigma_deg,
             "corrected for it" if tcfg.correlation_correction else "not corrected for it",
             np.degrees(np.sqrt(np.trace(naive[:3, :3]))), sol.rotation_sigma_deg, np.sqrt(naive[3, 3]) * 1e3,
             sol.time_offset_sigma * 1e3)
    check_sigmas(sol, cfg)
    return sol


def _joint_covariance(result: SolveResult, keys: list[int]) -> np.ndarray:
    try:
        marg = gtsam.Marginals(result.linearized, result.values)
        cov = marg.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()
    except RuntimeError as exc:
        raise ObservabilityError(f"the camera-IMU rotation and time offset are not determined by the data ({exc}); "
                                 "record again rotating the rig about all three axes") from None
    return np.asarray(cov)


def check_sigmas(sol: RotationSolution, cfg) -> None:
    ocfg = cfg.observability
    bad = []
    if sol.rotation_sigma_deg > ocfg.max_rotation_sigma_deg:
        bad.append(f"rotation sigma {sol.rotation_sigma_deg:.2g} deg > {ocfg.max_rotation_sigma_deg:g}")
    if sol.time_offset_sigma > ocfg.max_time_offset_sigma_s:
        bad.append(f"time offset sigma {sol.time_offset_sigma * 1e3:.2g} ms > {ocfg.max_time_offset_sigma_s * 1e3:g}")
    if bad:
        raise ObservabilityError("the recording does not determine the camera-IMU rotation and time offset ("
                                 + "; ".join(bad) + "): record again rotating the rig briskly about all three axes")


# -- the pipeline's stages (target.type: none) ---------------------------------------------------


def _frame_indices(stream, max_frames: int) -> np.ndarray:
    """Every n-th frame of the stream, n the smallest giving at most ``max_frames``."""
    values = np.asarray(stream.values)[:, 0].astype(int)
    step = max(1, int(np.ceil(len(values) / max_frames)))
    return values[::step]


def _prior_intrinsics(ctx, stream, name: str):
    from calibgraph.pipelines.stages import camera_imu_data as data
    from calibgraph.vision import frames

    prior = ctx.priors.get("camera")
    if prior is None:
        return None
    first = int(np.asarray(stream.values)[0, 0])
    _, image = next(iter(frames.load(stream, [first])))
    return data.prior_camera(prior, name, (image.shape[1], image.shape[0]))


class SfmStage:
    name = "camera attitudes (structure from motion)"

    def run(self, ctx) -> None:
        import tempfile
        from pathlib import Path

        from calibgraph.pipelines.stages.camera_imu_data import Intrinsics
        from calibgraph.pipelines.stages.camera_targets import camera_streams
        from calibgraph.vision import sfm

        cfg = ctx.config
        stream = camera_streams(ctx.dataset, None if cfg.input.camera is None else [cfg.input.camera])[0]
        name = f"cam{stream.instance}"
        prior = _prior_intrinsics(ctx, stream, name)
        refine = cfg.targetless.refine_intrinsics
        refine = prior is None if refine == "auto" else bool(refine)
        indices = _frame_indices(stream, cfg.targetless.max_frames)
        with tempfile.TemporaryDirectory(prefix="calibgraph-sfm-") as work:
            rec = sfm.reconstruct(stream, indices, None if prior is None else prior.camera, cfg.camera.model, refine,
                                  Path(work) / "sfm")
        for note in rec.notes:
            log.info("  %s", note)
        if prior is None:
            intr = Intrinsics(rec.camera, "refined by structure from motion on the same images", rec.sigma_px, None,
                              None if rec.covariance is None else np.sqrt(np.diag(rec.covariance)))
        elif refine:
            intr = Intrinsics(rec.camera, f"refined by structure from motion, starting from {prior.source}",
                              rec.sigma_px, None, None if rec.covariance is None else np.sqrt(np.diag(rec.covariance)))
        else:
            intr = prior
        order = np.argsort(rec.t)
        ctx.results["camera_imu_sfm"] = rec
        ctx.results["camera_imu_camera_name"] = name
        ctx.results["camera_imu_intrinsics"] = intr
        ctx.results["camera_imu_attitudes"] = Attitudes(np.asarray(rec.t, float)[order], np.asarray(rec.R_cw)[order],
                                                        np.asarray(rec.frames)[order])


class RotationInitStage:
    name = "start values (rotation-rate correlation, hand-eye)"

    def run(self, ctx) -> None:
        ctx.results["camera_imu_start"] = initialise(ctx.results["camera_imu_attitudes"],
                                                     ctx.results["camera_imu_data"], ctx.config)


class RotationSolveStage:
    name = "camera-IMU rotation graph"

    def run(self, ctx) -> None:
        ctx.results["camera_imu"] = solve(ctx.results["camera_imu_attitudes"], ctx.results["camera_imu_start"],
                                          ctx.results["camera_imu_data"], ctx.config)


MODEL_TEXT = (
    "Camera on an IMU without a target: the camera's attitudes R_cw,k at the images (structure from motion, any world "
    "frame and scale) and, per pair of consecutive registered images, the camera's rotation dR_c = R_cw,k R_cw,k+1^T "
    "against the gyro's over the same interval on the IMU clock, dR_imu = prod Exp((omega - b_g) dt) from t_k + d to "
    "t_k+1 + d: e = Log(dR_c^T R_bc^T dR_imu R_bc) (factors/camera_rotation.py), R_bc the camera's rotation in the "
    "IMU frame, d the time offset (t_imu = t_cam + time_offset_s, Kalibr's timeshift_cam_imu), b_g the gyro bias. "
    "R_cam_imu = R_bc^T maps IMU-frame vectors into the camera frame (Kalibr's T_cam_imu rotation). The translation "
    "is not determined. Sigmas: the marginal covariance with the residuals' own scatter, corrected for the lag-one "
    "correlation of pairs that share an image (attitude errors independent image to image).")
FRAMES = ("IMU frame: the IMU's own axes as logged; camera frame: x right, y down, z along the optical axis "
          "(OpenCV); world: the reconstruction's own (arbitrary), which the result does not depend on")


def _camera_section(intr) -> dict:
    from calibgraph.pipelines.stages.camera_results import intrinsics_keys, sigma_keys

    out = {**intrinsics_keys(intr.camera), "source": intr.source}
    if intr.sigma is not None and len(intr.sigma) == len(intr.camera.intrinsics):
        out["sigma"] = sigma_keys(intr.sigma)
    return out


def camera_imu_section(ctx) -> dict:
    from calibgraph.pipelines.stages.results import mat, vec

    sol: RotationSolution = ctx.results["camera_imu"]
    start: RotationStart = ctx.results["camera_imu_start"]
    imu = ctx.results["camera_imu_data"]
    cov = sol.R_cam_imu_cov
    return {
        "method": "targetless",
        "R_cam_imu": mat(sol.R_cam_imu),
        "T_cam_imu": None,
        "translation": TRANSLATION_NOTE,
        "rotation_sigma_deg": sol.rotation_sigma_deg,
        "translation_sigma_m": None,
        "time_offset_s": sol.time_offset,
        "time_offset_sigma_s": sol.time_offset_sigma,
        "time_offset_convention": "t_imu = t_cam + time_offset_s (Kalibr timeshift_cam_imu)",
        "sigma_tangent": vec(np.sqrt(np.diag(cov))),
        "sigma_tangent_order": ["rot_x", "rot_y", "rot_z"],
        "covariance": {"frame": "R_cam_imu, GTSAM Rot3 tangent (right perturbation), rad", "matrix": mat(cov)},
        "sigmas": ("corrected for the lag-one correlation of consecutive pairs"
                   if ctx.config.targetless.correlation_correction else "the marginal covariance, uncorrected"),
        "sigmas_exclude": "the intrinsics' uncertainty (SfM's attitudes taken as measured)",
        "rotation_measurement": {"sigma_deg": float(np.degrees(sol.sigma_rad)),
                                 "per_image_deg": sol.image_sigma_deg, "per_pair_deg": sol.pair_sigma_deg,
                                 "lag1_correlation": sol.lag1_correlation,
                                 "residual_rms_deg": float(np.degrees(np.sqrt(np.mean(sol.residuals ** 2))))},
        "pairs_used": int(len(sol.pairs)),
        "images_registered": int(len(ctx.results["camera_imu_attitudes"].t)),
        "rotation_during_images_deg": vec(ctx.results.get("camera_imu_excitation_deg", np.zeros(3))),
        "start": {"time_offset_s": float(start.time_offset), "R_cam_imu": mat(start.R_bc.T),
                  "correlation": float(np.max(start.correlation[1]))},
        "passes": sol.passes,
        "gyro_bias": {"model": ctx.config.targetless.gyro_bias, "mean": vec(sol.gyro_bias.mean(axis=0))},
        "imu": {"gyro_noise_density": imu.gyro_density, "gyro_random_walk": imu.gyro_random_walk,
                "noise_source": imu.noise_source, "calibration": imu.calibration},
        "kalibr_camchain_imucam": "not written: Kalibr's T_cam_imu needs the translation, which is not determined",
    }


class RotationResultsStage:
    name = "results"

    def run(self, ctx) -> None:
        from calibgraph.pipelines.stages.results import write_calibration
        from calibgraph.vision.calibration_files import CameraCalibration, write_kalibr_camchain

        intr = ctx.results["camera_imu_intrinsics"]
        rec = ctx.results.get("camera_imu_sfm")
        sections = {"camera_imu": camera_imu_section(ctx), "camera": _camera_section(intr),
                    "target": {"type": "none"}}
        if rec is not None:
            sections["sfm"] = {"registered": int(rec.registered), "tried": int(rec.tried),
                               "reprojection_rms_px": float(rec.reprojection_rms_px), "points": int(len(rec.points)),
                               "observations": int(rec.observations), "notes": list(rec.notes)}
        write_calibration(ctx, MODEL_TEXT, FRAMES, sections)
        name = ctx.results.get("camera_imu_camera_name", "cam0")
        # the intrinsics alone (Kalibr camchain.yaml); camchain-imucam.yaml would need T_cam_imu's translation
        write_kalibr_camchain(ctx.out / "camchain.yaml",
                              [CameraCalibration(name, intr.camera, None, None, None, ctx.out / "calibration.yaml")])
        log.info("  camchain-imucam.yaml not written: Kalibr's T_cam_imu needs the translation, not determined "
                 "without a target (camchain.yaml holds the intrinsics)")


class RotationReportStage:
    name = "report"

    def run(self, ctx) -> None:
        if ctx.config.report.plots:
            report(ctx)


def _rates(ctx):
    """The rates at the estimated offset, the (mean) gyro bias removed: ``rotation_rates``."""
    from calibgraph.pipelines.stages.camera_imu_results import figure_rates

    start: RotationStart = ctx.results["camera_imu_start"]
    sol: RotationSolution = ctx.results["camera_imu"]
    imu = ctx.results["camera_imu_data"]
    spans, td = start.rate_span, sol.time_offset
    inside = (spans[:, 0] + td >= imu.t[0]) & (spans[:, 1] + td <= imu.t[-1])
    spans = spans[inside]
    gyro = interval_mean(imu.t, imu.gyro, spans[:, 0] + td, spans[:, 1] + td) - sol.gyro_bias.mean(axis=0)
    cam = start.rate_cam[inside] @ sol.R_bc.T
    t = spans.mean(axis=1) + td - (spans[0, 0] + td)
    return figure_rates(t, gyro, cam, td, "SfM", "IMU time since the first image [s]")


def _residuals(ctx):
    """Each pair's rotation residual (deg) per axis over time and ±3 sigma: ``rotation_residuals``."""
    from calibgraph import svgplot
    from calibgraph.pipelines.stages.camera_imu_results import XYZ

    sol: RotationSolution = ctx.results["camera_imu"]
    att: Attitudes = ctx.results["camera_imu_attitudes"]
    t = 0.5 * (att.t[sol.pairs[:, 0]] + att.t[sol.pairs[:, 1]]) - att.t[0]
    fig = svgplot.Figure(1100, 380, "rotation_residuals")
    ((ax,),) = fig.grid(left=85, right=60 + int(svgplot.text_width("±3 sigma", svgplot.FONT - 1)), top=45,
                        bottom=55)
    for i in range(3):
        ax.dots(t, np.degrees(sol.residuals[:, i]), color=XYZ[i], size=3.5, label="xyz"[i])
    three = 3 * np.degrees(sol.sigma_rad)
    ax.hline(three, color="#000", width=0.9, style="--", label="±3 sigma")
    ax.hline(-three, color="#000", width=0.9, style="--")
    ax.xlabel = "camera time since the first image [s]"
    ax.ylabel = "rotation residual [deg]"
    ax.title = (f"Camera against gyro rotation per pair of images (sigma {np.degrees(sol.sigma_rad):.4f} deg, "
                f"lag-one correlation {sol.lag1_correlation:+.2f})")
    ax.legend = True
    return fig


def report(ctx, figures: dict | None = None) -> None:
    """The plots (SVG, :mod:`calibgraph.svgplot`) and ``report.html`` into ``ctx.out``; the figures
    also into ``figures`` by file name, for a caller that reads them back."""
    import html

    from calibgraph.pipelines.base import ReportSection
    from calibgraph.pipelines.stages.camera_imu_results import figure_correlation, save
    from calibgraph.pipelines.stages.report import write_html

    for fig in (_rates(ctx), _residuals(ctx), figure_correlation(ctx)):
        save(fig, ctx.out, figures)
    sec = ctx.results["calibration"]["camera_imu"]
    rpy = np.degrees(gtsam.Rot3(np.asarray(sec["R_cam_imu"])).xyz())
    rows = "".join(f"<tr><td>{html.escape(n)}</td><td>{v}</td><td>{s}</td></tr>" for n, v, s in [
        ("R_cam_imu (x-y-z Euler) [deg]", " ".join(f"{x:+.4f}" for x in rpy), f"{sec['rotation_sigma_deg']:.3g}"),
        ("translation", html.escape(TRANSLATION_NOTE), ""),
        ("time offset [ms]", f"{sec['time_offset_s'] * 1e3:+.3f}", f"{sec['time_offset_sigma_s'] * 1e3:.3f}")])
    table = f"<table><tr><th>camera-IMU</th><th>value</th><th>1-sigma</th></tr>{rows}</table>"
    sections = [
        ReportSection("Camera–IMU (targetless)", table,
                      [("rotation_rates.svg", "Gyro and camera rotation rate after alignment"),
                       ("time_offset_correlation.svg", "Start value of the time offset")]),
        ReportSection("Residuals", "", [("rotation_residuals.svg", "Rotation residual per pair of images")]),
    ]
    write_html(ctx.out / "report.html", "calibgraph camera-IMU calibration (targetless)", ctx.results["calibration"],
               sections)


def summary(ctx) -> str:
    sol: RotationSolution = ctx.results["camera_imu"]
    sec = ctx.results["calibration"]["camera_imu"]
    rpy = np.degrees(gtsam.Rot3(np.asarray(sec["R_cam_imu"])).xyz())
    return "\n".join([
        f"camera-IMU, targetless ({sec['images_registered']} images registered, {len(sol.pairs)} pairs, rotation "
        f"residual sigma {np.degrees(sol.sigma_rad):.4f} deg):",
        "  R_cam_imu (x-y-z Euler, deg): " + " ".join(f"{v:+9.4f}" for v in rpy)
        + f"   1-sigma {sec['rotation_sigma_deg']:.3g} deg",
        f"  translation: {TRANSLATION_NOTE}",
        f"  time offset t_imu = t_cam + {sec['time_offset_s'] * 1e3:+.3f} ms (1-sigma "
        f"{sec['time_offset_sigma_s'] * 1e3:.3f} ms)",
    ])


STAGES = (SfmStage(), RotationInitStage(), RotationSolveStage(), RotationResultsStage(), RotationReportStage())
