"""Magnetometer-to-IMU alignment: the rotation ``R_body_mag`` and the dip angle, from the static
poses of an accelerometer recorded with the magnetometer.

In every static pose ``i`` the accelerometer's specific force points up, along ``a_i`` (body
frame), and the calibrated field ``m_i = T K (raw_i - b)`` points along ``u_i`` (magnetometer
frame). Gravity and the local field keep one angle ``psi`` between them however the vehicle is
turned, so ``angle(a_i, R_body_mag u_i) = psi`` in every pose; the field's inclination (dip, down
positive) is ``psi - 90°``. One batched factor (:class:`DipFactor`) holds
``(angle(a_i, R u_i) - psi) / sigma_i`` for every pose, over a ``Rot3`` and ``psi``, and over the
magnetometer's calibration too: it joins the norm factor of :mod:`.mag_calibration` in one graph,
so the uncertainty of the calibration enters that of the rotation.

What is observable: with ``R' = R exp(phi)`` the angle stays the same in pose ``i`` only where
``(C_i phi) . (h x g) = 0`` (``C_i`` the pose's attitude, ``h`` and ``g`` the world's field and
gravity): a rotation of the magnetometer frame about any axis is seen once the poses turn that
axis out of the plane of gravity and the field, i.e. with poses varied about all axes. Poses that
differ only in heading leave the rotation about the (body) vertical undetermined; the marginal
covariance then says so. The accelerometer's own errors enter ``R_body_mag``: calibrate it first
(``imu_intrinsics``) and give that ``calibration.yaml`` as ``alignment.accel_calibration``.

With ``magnetometer.structure: general`` the rotation is not a separate variable: the general
``T`` (6 terms) maps the magnetometer's axes into the body frame, its 3 rotational terms fixed
by this factor; ``R_body_mag`` is then the identity by construction.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
import yaml

from calibgraph.dataset import Stream
from calibgraph.errors import InputError, ObservabilityError
from calibgraph.factors import Binding
from calibgraph.factors.robust import RowKernel
from calibgraph.factors.triad_norm import TriadNormFactor
from calibgraph.pipelines.stages.accel_calibration import free_mask, initial_guess
from calibgraph.pipelines.stages.mag_calibration import (
    VARIABLE, MagResult, robust_scale, split_general,
)
from calibgraph.pipelines.stages.static_detection import StaticDetector, StaticIntervals
from calibgraph.rotation import exp_so3
from calibgraph.graph import Graph
from calibgraph.triad import TriadModel

log = logging.getLogger(__name__)

GRAVITY = 9.80665


class DipFactor:
    """Constant dip: ``r_i = (angle(a_i, R u_i) - psi) / sigma_i``, one row per static pose.

    ``u_i`` is the direction of ``T K (x_i - b)`` for the pose's mean (prescaled) magnetometer
    reading ``x_i``, ``a_i`` the unit specific force, ``R`` (``Rot3``, optional: the identity when
    absent) turns the magnetometer frame into the body frame, ``psi`` (``Vector1``, radians) the
    angle between gravity's reaction and the field. Jacobians are analytic: with
    ``c = a . R u = cos(angle)``, ``d angle = -dc / sin(angle)``, ``dc/dtheta = a^T R du/dtheta``,
    and for ``R exp(delta)``, ``dc/ddelta = -(R^T a) x u``.
    """

    def __init__(self, theta_key: int, rot_key: int | None, psi_key: int, means: np.ndarray, a: np.ndarray,
                 sigma: np.ndarray, *, model: TriadModel, free: np.ndarray, fixed: np.ndarray,
                 kernel: RowKernel = RowKernel()):
        self.theta_key, self.rot_key, self.psi_key = theta_key, rot_key, psi_key
        self.means = np.ascontiguousarray(means, float)
        self.a = np.asarray(a, float)
        self.inv_sigma = 1.0 / np.asarray(sigma, float)
        self.model, self.free, self.fixed, self.kernel = model, np.asarray(free, bool), np.asarray(fixed, float), kernel

    @property
    def dim(self) -> int:
        return len(self.means)

    def angles(self, theta: np.ndarray, R: np.ndarray) -> np.ndarray:
        u = self.model.apply(theta, self.means)
        v = (u / np.linalg.norm(u, axis=1, keepdims=True)) @ R.T
        return np.arctan2(np.linalg.norm(np.cross(self.a, v), axis=1), np.sum(self.a * v, axis=1))

    def evaluate(self, state: np.ndarray, R: np.ndarray, psi: float, jacobian: bool = True):
        """Robust whitened residuals and, if asked, Jacobians over [state, (delta R), psi]."""
        theta = self.fixed.copy()
        theta[self.free] = state
        u, du = self.model.direction_jacobian(theta, self.means)
        v = u @ R.T
        cross = np.cross(self.a, v)
        s = np.linalg.norm(cross, axis=1)
        c = np.sum(self.a * v, axis=1)
        angle = np.arctan2(s, c)
        r = (angle - psi) * self.inv_sigma
        if not jacobian:
            return self.kernel.apply(r, None)[0], None
        k = -self.inv_sigma / np.maximum(s, 1e-12)  # d r / d c
        blocks = [k[:, None] * np.einsum("ni,ij,njp->np", self.a, R, du)[:, self.free]]
        if self.rot_key is not None:
            p = self.a @ R  # rows R^T a_i
            blocks.append(k[:, None] * -np.cross(p, u))
        blocks.append(-self.inv_sigma[:, None])
        jac = np.hstack(blocks)
        e, jac = self.kernel.apply(r, jac)
        sizes = np.cumsum([b.shape[1] for b in blocks])[:-1]
        return e, np.split(jac, sizes, axis=1)

    def keys(self) -> list[int]:
        return [self.theta_key] + ([self.rot_key] if self.rot_key is not None else []) + [self.psi_key]

    def gtsam_factor(self) -> gtsam.CustomFactor:
        def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
            R = values.atRot3(self.rot_key).matrix() if self.rot_key is not None else np.eye(3)
            e, jacs = self.evaluate(values.atVector(self.theta_key), R, float(values.atVector(self.psi_key)[0]),
                                    jacobians is not None)
            if jacobians is not None:
                for i, jac in enumerate(jacs):
                    jacobians[i] = np.ascontiguousarray(jac)
            return e

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(self.dim), self.keys(), error)


@dataclass
class Poses:
    intervals: StaticIntervals
    means: np.ndarray  # mean prescaled magnetometer reading per pose
    a: np.ndarray  # unit specific force per pose (body frame)
    sigma: np.ndarray  # rad, per pose
    t: np.ndarray  # mid time per pose
    dropped: int  # intervals without magnetometer samples


@dataclass
class AlignResult:
    R: np.ndarray  # body <- magnetometer (calibrated) frame
    cov_R: np.ndarray  # 3x3, of delta in R exp(delta), rad^2
    rpy_deg: np.ndarray  # roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll))
    rpy_sigma_deg: np.ndarray
    psi_deg: float  # angle between the specific force (up) and the field
    psi_sigma_deg: float
    poses: Poses
    multiplier: float
    angles_before_deg: np.ndarray  # per pose, angle(a, u) with R = I
    angles_after_deg: np.ndarray
    variance_factor: float
    accel_source: str
    iterations: int
    converged: bool
    in_T: bool  # general structure: the rotation is inside T, R is the identity

    @property
    def dip_deg(self) -> float:
        """Inclination of the field below the horizontal."""
        return self.psi_deg - 90.0

    @property
    def residual_rms_deg(self) -> float:
        return float(np.sqrt(np.mean((self.angles_after_deg - self.psi_deg) ** 2)))

    @property
    def residual_rms_deg_before(self) -> float:
        d = self.angles_before_deg - np.mean(self.angles_before_deg)
        return float(np.sqrt(np.mean(d**2)))


def rpy(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in radians of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    return np.asarray(gtsam.Rot3(R).rpy())


def rpy_covariance(R: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Covariance of roll, pitch, yaw from that of delta in ``R exp(delta)`` (first order)."""
    h, base = 1e-7, rpy(R)
    J = np.column_stack([(rpy(R @ exp_so3(h * e)) - base) / h for e in np.eye(3)])
    J = (J + np.pi) % (2 * np.pi) - np.pi  # wrap-around safe
    return J @ cov @ J.T


def load_accel_calibration(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """T, K, b of the accelerometer from an ``imu_intrinsics`` calibration.yaml, and its sha256."""
    import hashlib

    try:
        text = Path(path).read_bytes()
        data = yaml.safe_load(text)
        acc = data["accelerometer"]
        T, K, b = np.array(acc["T"], float), np.array(acc["K"], float), np.array(acc["b"], float)
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror})", field="alignment.accel_calibration") from None
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"is not a calibration.yaml with accelerometer T, K, b ({exc})",
                         field="alignment.accel_calibration") from None
    if T.shape != (3, 3) or K.shape != (3,) or b.shape != (3,):
        raise InputError(path, "accelerometer T must be 3x3, K and b 3 values", field="alignment.accel_calibration")
    return T, K, b, hashlib.sha256(text).hexdigest()


def _poses(intervals: StaticIntervals, accel_t: np.ndarray, accel: np.ndarray, mag_t: np.ndarray,
           mag_rows: np.ndarray, mag: MagResult, min_mag: int = 3) -> Poses:
    """Mean magnetometer row and unit specific force of each static interval, and their noise.

    Within a still pose the calibrated field is one vector: samples more than 5 sigma from the
    pose's median (spikes that the norm cannot see, being across the field) are left out.
    """
    noise = mag.noise_sigma * np.sqrt(mag.variance_factor)
    theta = mag.theta_prescaled
    means, a, sigma, t = [], [], [], []
    dropped = 0
    for s, e in zip(intervals.starts, intervals.ends):
        lo = np.searchsorted(mag_t, accel_t[s], "left")
        hi = np.searchsorted(mag_t, accel_t[e - 1], "right")
        rows = mag_rows[lo:hi]
        if len(rows):
            m = mag.model.apply(theta, rows)
            rows = rows[np.linalg.norm(m - np.median(m, axis=0), axis=1) <= 5.0 * noise]
        if len(rows) < min_mag:
            dropped += 1
            continue
        f = accel[s:e]
        fm = f.mean(axis=0)
        g = np.linalg.norm(fm)
        sa = np.sqrt(np.mean(f.var(axis=0))) / g / np.sqrt(e - s)
        means.append(rows.mean(axis=0))
        a.append(fm / g)
        sigma.append(np.hypot(sa, noise / mag.field_norm / np.sqrt(len(rows))))
        t.append(0.5 * (accel_t[s] + accel_t[e - 1]))
    return Poses(intervals, np.array(means).reshape(-1, 3), np.array(a).reshape(-1, 3), np.array(sigma),
                 np.array(t), dropped)


def closed_form(a: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, float]:
    """Rotation R and angle psi with ``a_i . R u_i = cos psi``, linear in [vec R, cos psi]
    (the smallest right singular vector), then projected onto SO(3)."""
    D = np.hstack([np.einsum("ni,nj->nij", a, u).reshape(len(a), 9), -np.ones((len(a), 1))])
    v = np.linalg.svd(D, full_matrices=False)[2][-1]
    M, c = v[:9].reshape(3, 3), v[9]
    if np.linalg.det(M) < 0:
        M, c = -M, -c
    U, s, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    cosines = np.sum(a * (u @ R.T), axis=1)
    return R, float(np.arccos(np.clip(np.mean(cosines), -1.0, 1.0)))


def _accel_values(accel: Stream, cfg: Any, intervals: StaticIntervals) -> tuple[np.ndarray, str]:
    raw = np.asarray(accel.values, float)
    if cfg.accel_calibration is not None:
        T, K, b, digest = load_accel_calibration(cfg.accel_calibration)
        return ((raw - b) * K) @ T.T, f"calibrated with {cfg.accel_calibration} (sha256 {digest[:16]}…)"
    if accel.units == "m/s^2":
        return raw, "as read (m/s^2), uncalibrated: its misalignment enters R_body_mag"
    pre = initial_guess(intervals.means(raw), GRAVITY)
    if pre.units == "m/s^2":
        return raw, "as recorded (looks like m/s^2), uncalibrated: its misalignment enters R_body_mag"
    if accel.units == "counts" or pre.units == "counts":
        # counts carry a bias and scale per axis, and a misalignment, that no fit of these poses
        # determines well enough: they would enter R_body_mag unseen by its covariance
        raise InputError(accel.path, "the accelerometer readings are raw counts, which need their calibration: run "
                         "imu_intrinsics on them and give its calibration.yaml as alignment.accel_calibration")
    return pre.apply(raw), (f"as recorded ({pre.units}), scaled and offset per axis by an ellipsoid fit of the poses; "
                            "uncalibrated otherwise: its misalignment enters R_body_mag")


def _select(mag: MagResult, mag_stream: Stream, accel: Stream, cfg: Any):
    """The detector multiplier whose poses agree best (closed-form fit), and those poses."""
    static = cfg.static
    detector = StaticDetector.from_stream(accel, static.init_duration, static.window)
    mag_t = np.asarray(mag_stream.t, float)[mag.index]
    best = None
    most = 0
    for m in static.multipliers:
        iv = detector.intervals(m, static.min_duration)
        if len(iv) < static.min_intervals:
            most = max(most, len(iv))
            continue
        values, source = _accel_values(accel, cfg, iv)
        poses = _poses(iv, np.asarray(accel.t, float), values, mag_t, mag.rows, mag)
        most = max(most, len(poses.a))
        if len(poses.a) < static.min_intervals:
            continue
        u = mag.model.apply(mag.theta_prescaled, poses.means)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        R, psi = closed_form(poses.a, u)
        angles = np.arccos(np.clip(np.sum(poses.a * (u @ R.T), axis=1), -1, 1))
        rms = float(np.sqrt(np.mean(((angles - psi) / poses.sigma) ** 2)))
        log.info("  alignment, multiplier %4.1f: %2d poses, rms %.3g sigma", m, len(poses.a), rms)
        if best is None or rms < best[0]:
            best = (rms, m, poses, R, psi, source)
    if best is None:
        raise ObservabilityError(
            f"{accel.path}: found at most {most} static poses with magnetometer samples; "
            f"{static.min_intervals} are needed to align the magnetometer (alignment.static.min_intervals): "
            "hold the vehicle still in 10-30 attitudes, a few seconds each"
        )
    return best


def align(mag: MagResult, mag_stream: Stream, accel: Stream, *, cfg: Any, mag_cfg: Any, solver: Any,
          structure: str = "symmetric") -> tuple[AlignResult, MagResult]:
    """Estimate ``R_body_mag`` and the dip jointly with the magnetometer calibration."""
    _, multiplier, poses, R0, psi0, source = _select(mag, mag_stream, accel, cfg)
    kernel = RowKernel(cfg.robust.kernel, cfg.robust.k)
    norm_sigma = mag.row_sigma * np.sqrt(mag.variance_factor)
    u = mag.model.apply(mag.theta_prescaled, poses.means)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    before = np.degrees(np.arccos(np.clip(np.sum(poses.a * u, axis=1), -1, 1)))

    def solve(model: TriadModel, mask: np.ndarray, state0: np.ndarray, R: np.ndarray | None, psi: float,
              dip_sigma: np.ndarray):
        mk, rk, dk = gtsam.symbol("m", 0), gtsam.symbol("r", 0), gtsam.symbol("d", 0)
        fixed = model.identity()
        graph = Graph()
        graph.insert(mk, state0)
        if R is not None:
            graph.insert(rk, gtsam.Rot3(R))
        graph.insert(dk, np.array([psi]))
        graph.add("norm", TriadNormFactor(mk, mag.rows, mag.field_norm, norm_sigma, model=model, free=mask,
                                          fixed=fixed, kernel=mag.kernel).gtsam_factor())
        dip = DipFactor(mk, rk if R is not None else None, dk, poses.means, poses.a, dip_sigma, model=model,
                        free=mask, fixed=fixed, kernel=kernel)
        graph.add("dip", dip.gtsam_factor())
        graph.add_extra(mag_cfg.factors, {VARIABLE: Binding.free_part(mk, model.names, fixed, mask,
                                                                      *mag.prescale.affine(model.m))}, "magnetometer")
        # the solver damps a singular system rather than raising; an undetermined rotation or dip shows in
        # covariance() below, which says so in this stage's words
        result = graph.solve(max_iterations=solver.max_iterations, relative_tolerance=solver.relative_tolerance)
        return result, dip, (mk, rk, dk)

    def run(model, mask, state0, R, psi):
        sigma = poses.sigma
        result, dip, keys = solve(model, mask, state0, R, psi, sigma)
        mk, rk, dk = keys
        Rv = result.values.atRot3(rk).matrix() if R is not None else np.eye(3)
        theta = model.identity()
        theta[mask] = result.values.atVector(mk)
        r = (dip.angles(theta, Rv) - result.values.atVector(dk)[0]) / sigma
        dof = len(r) - (4 if R is not None else 1)
        # The poses' variance factor (the robust scale's square, or the plain mean square without a
        # kernel, per degree of freedom) wherever it exceeds 1, as for the accelerometer's poses: a
        # 99 % test on ~20 poses misses a factor of 1.5, which a hard iron walking 1e-4 field per
        # sqrt(s) gives (the rotation's errors were then 1.56x its variance over 20 sessions).
        square = robust_scale(r) ** 2 if kernel.kind != "none" else float(np.mean(r**2))
        factor = max(1.0, square * len(r) / max(dof, 1))
        if factor > 1.0:  # the poses disagree more than their noise says: weigh them by what they show
            result, dip, keys = solve(model, mask, result.values.atVector(mk), Rv if R is not None else None,
                                      float(result.values.atVector(dk)[0]), sigma * np.sqrt(factor))
        return result, dip, keys, factor

    def covariance(result, key, what: str) -> np.ndarray:
        try:
            return result.covariance(key)
        except ObservabilityError:
            raise ObservabilityError(
                f"{accel.path}: {what} is not determined by the {len(poses.a)} static poses: they vary too little "
                "(turning only in heading leaves the rotation about the vertical unseen); hold the vehicle in "
                "attitudes tilted about all axes"
            ) from None

    if structure == "general":
        # the rotation goes into T: start from R T K of the symmetric solution
        model = TriadModel("general")
        A = R0 @ (mag.model.T(mag.theta_prescaled) * mag.model.K(mag.theta_prescaled)[None, :])
        T, k = split_general(A)
        theta0 = model.pack(model.misalignment_from_T(T), k, mag.model.b(mag.theta_prescaled))
        mask = free_mask(model, mag_cfg.free, "magnetometer")
        result, dip, (mk, rk, dk), factor = run(model, mask, theta0[mask], None, psi0)
        R = np.eye(3)
        cov_R = np.zeros((3, 3))
    else:
        model, mask = mag.model, mag.mask
        result, dip, (mk, rk, dk), factor = run(model, mask, mag.state, R0, psi0)
        R = result.values.atRot3(rk).matrix()
        cov_R = covariance(result, rk, "the rotation R_body_mag")
        w, v = np.linalg.eigh(cov_R)
        worst = float(np.degrees(np.sqrt(max(w[-1], 0.0))))
        if worst > cfg.max_sigma_deg:
            axis = R @ v[:, -1]
            axis *= np.sign(axis[np.argmax(np.abs(axis))])
            raise ObservabilityError(
                f"{accel.path}: the rotation R_body_mag about body axis [{axis[0]:+.2f}, {axis[1]:+.2f}, {axis[2]:+.2f}] "
                f"is not determined by the {len(poses.a)} static poses (1-sigma {worst:.3g} deg, "
                f"alignment.max_sigma_deg = {cfg.max_sigma_deg:g}): poses that differ only in heading leave the "
                "rotation about the vertical unseen; hold the vehicle in attitudes tilted about all axes"
            )
    theta = model.identity()
    theta[mask] = result.values.atVector(mk)
    psi = float(result.values.atVector(dk)[0])
    cov_psi = covariance(result, dk, "the dip angle")
    cov_free = covariance(result, mk, "the magnetometer calibration")
    cov = np.zeros((model.size, model.size))
    cov[np.ix_(mask, mask)] = cov_free
    phys, phys_cov = mag.prescale.compose(theta, cov, model.m)
    after = np.degrees(dip.angles(theta, R))
    rpy_cov = rpy_covariance(R, cov_R)
    out = AlignResult(
        R=R, cov_R=cov_R, rpy_deg=np.degrees(rpy(R)), rpy_sigma_deg=np.degrees(np.sqrt(np.clip(np.diag(rpy_cov), 0, None))),
        psi_deg=float(np.degrees(psi)), psi_sigma_deg=float(np.degrees(np.sqrt(cov_psi[0, 0]))), poses=poses,
        multiplier=multiplier, angles_before_deg=before, angles_after_deg=after, variance_factor=factor,
        accel_source=source, iterations=result.iterations, converged=result.converged, in_T=structure == "general",
    )
    resid = mag.field_norm - np.linalg.norm(model.apply(theta, mag.rows), axis=1)
    inl = np.abs(resid) <= 3.0 * norm_sigma
    joint = replace(mag, theta=phys, cov=phys_cov, model=model, state=theta[mask].copy(), mask=mask,
                    residual_rms=float(np.sqrt(np.mean(resid**2))),
                    residual_rms_inliers=float(np.sqrt(np.mean(resid[inl] ** 2))),
                    residual_rms_initial_inliers=float(np.sqrt(np.mean(mag.initial_residuals[inl] ** 2))),
                    iterations=result.iterations, converged=result.converged,
                    estimation="joint with the dip-angle factor of the static poses (one graph)")
    log.info("alignment: %d poses (multiplier %g); dip %.3f ± %.3f deg; R_body_mag rpy %s deg; "
             "angle spread %.3f -> %.3f deg", len(poses.a), multiplier, out.dip_deg, out.psi_sigma_deg,
             np.round(out.rpy_deg, 3).tolist(), out.residual_rms_deg_before, out.residual_rms_deg)
    return out, joint


__all__ = ["DipFactor", "AlignResult", "align", "closed_form", "rpy", "rpy_covariance"]
