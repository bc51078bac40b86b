"""A simulated camera calibration session with known truth: a hand-held camera (or stereo rig) with an
IMU waved in front of a calibration target, written as an EuRoC/ASL folder.

This is the reference the camera and camera-IMU estimators are tested against, so its geometry is
written here on its own: nothing from the estimator (calibgraph.vision.camera_model, the factors,
the C++ core) is used; the camera models below are plain numpy.

Frames and conventions
----------------------
World NED (x north, y east, z down), gravity ``g_w = [0, 0, +g]``; the IMU frame is the body, FRD;
cameras are optical frames (x right, y down, z forward). ``T_a_b`` maps points from frame b into
frame a: ``p_a = R_a_b p_b + t_a_b`` (Kalibr's and GTSAM's convention). So ``T_cam_imu`` takes IMU
points into the camera (Kalibr camchain-imucam ``T_cam_imu``), EuRoC's ``T_BS`` is its inverse
``T_imu_cam`` (body from sensor), ``T_cam1_cam0`` takes cam0 points into cam1 (Kalibr ``T_cn_cnm1``).
Quaternions are Hamilton ``[w, x, y, z]``, body to world.

Time: truth time is the IMU clock, from 0 at ``start_ns``. An image stamped ``t_cam`` (camera clock)
was exposed at IMU-clock time ``t_imu = t_cam + time_offset_s`` (Kalibr's ``timeshift_cam_imu``); with
a rolling shutter (``line_delay_s``) image row r at ``t_cam + time_offset_s + r line_delay_s`` (the
stamp is the first row's).

Motion (analytic, so every derivative is exact)
------------------------------------------------
``p_w_imu(t) = p0 + R_w_c0 S(t)`` and ``R_w_imu(t) = R_w_c0 Exp(psi(t)) R_cam_imu``: ``R_w_c0`` the
nominal camera attitude (looking north at the target, image upright), ``S`` a sum of sinusoids in the
nominal camera's axes (``motion.translation_m`` amplitude per axis), ``psi = L S + W``: the camera's
rotation vector, a look-at part ``L S = [S_y / d, -S_x / d, 0]`` (turning towards the target as the
rig moves sideways, d = ``target.distance_m``) and sinusoids ``W`` (``motion.rotation_deg`` per
camera axis). Then ``R_w_imu = R0 Exp(phi)``, ``R0 = R_w_c0 R_cam_imu``, ``phi = R_imu_cam psi``.
IMU body rate ``omega = J_r(phi) phi'`` (``J_r`` SO(3)'s right Jacobian, exact), specific force
``f = R_w_imu^T (a_w - g_w)``, ``a_w = R_w_c0 S''``. The camera: ``T_w_cam = T_w_imu T_imu_cam``.

IMU (as calibgraph.simulation.flight's): sample k at ``t_k = k / rate_hz``: ``accel_k = q(f_k + b_a +
n_a)``, ``gyro_k = q(omega_k + b_g + n_g)``, ``f_k, omega_k`` the means over ``[t_k, t_k+1]``
(``imu.sample: average``, Gauss-Legendre) or the values at ``t_k`` (``point``); n white with sigma
= density sqrt(rate_hz), b a random walk from ``*_bias_start`` (random_walk sqrt(dt) per step), q
rounding to the LSB.

Images: a target texture (chessboard, Kalibr AprilGrid of DICT_APRILTAG_36h11 tags from
``cv2.aruco.generateImageMarker``) rendered by ray casting: every (2x2 supersampled) pixel is
unprojected through the true model, its ray intersected with the target plane (a homography of the
bearing) and the texture sampled (``cv2.remap``, bilinear, the texture itself area-antialiased); off
the board a plain background. Then the 2x2 box average, a Gaussian blur, vignetting ``1 - v (r /
r_corner)^2``, white noise and 8-bit rounding. Target layouts (target frame, z = 0):

- chessboard ``cols x rows`` INNER corners, corner (i, j) (row i, column j) at ``(j s, i s)``, id ``i
  cols + j`` (OpenCV's and Kalibr's); the print's x right, y DOWN, seen from the target's -z side;
- aprilgrid ``cols x rows`` tags of side s (the black border's outer edge), gap ``g = spacing s``:
  tag (i, j) (id ``i cols + j``) spans ``[j (s + g), j (s + g) + s] x [i (s + g), i (s + g) + s]``,
  its corners k = 0..3 at (0, 0), (s, 0), (s, s), (0, s) from there (corner id 4 id + k); the print's
  x right, y UP (tag 0 bottom left, as Kalibr's kalibr_create_target_pdf draws it), seen from the +z
  side; each tag turned by 180 degrees against OpenCV's marker image, as Kalibr prints it, with
  ``border_bits`` black cells (Kalibr: 2), black squares of side g in the gaps' crossings.

Camera models (intrinsics ``[fx, fy, cx, cy, *distortion]``; pixel centres at integers):
pinhole; radtan ``k1 k2 p1 p2 [k3]`` (OpenCV); equidistant ``k1..k4`` (OpenCV fisheye, Kalibr
equidistant; theta = atan2(|xy|, z)); double_sphere ``xi alpha`` (Usenko et al., 2018).
"""

from __future__ import annotations

import csv
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
from pydantic import Field, model_validator

from calibgraph.config import Strict, load_raw, validate
from calibgraph.errors import ConfigError
from calibgraph.output import atomic_directory, dump_yaml
from calibgraph.simulation.flight import Sinusoids, imu_readings, matrix_to_quat, rpy_matrix

ALIAS = "simulate_camera"
START_NS = 1_700_000_000_000_000_000  # IMU-clock ns of t = 0 (2023-11-14)
MODELS = ("pinhole", "radtan", "equidistant", "double_sphere")
N_DISTORTION = {"pinhole": (0,), "radtan": (4, 5), "equidistant": (4,), "double_sphere": (2,)}
_GAUSS_NODES = 5
_FAR = -1.0e6  # a texture coordinate off every texture (background)

Vec3 = tuple[float, float, float]


# -- config ---------------------------------------------------------------------------------------


class CameraSimConfig(Strict):
    model: Literal["pinhole", "radtan", "equidistant", "double_sphere"] = "radtan"
    width: int = Field(640, ge=16, le=8192)
    height: int = Field(480, ge=16, le=8192)
    intrinsics: list[float] = Field(
        default_factory=lambda: [458.0, 457.0, 321.5, 242.0, -0.28, 0.074, 0.0002, -0.0001],
        description="[fx, fy, cx, cy, *distortion] (px)")
    rate_hz: float = Field(20.0, gt=0, le=200)
    line_delay_s: float = Field(0.0, ge=0, le=1e-3, description="rolling shutter: row r exposed r * this later")

    @model_validator(mode="after")
    def _count(self):
        n = len(self.intrinsics) - 4
        if n not in N_DISTORTION[self.model]:
            raise ValueError(f"intrinsics: {self.model} takes [fx, fy, cx, cy] and "
                             f"{' or '.join(map(str, N_DISTORTION[self.model]))} distortion values, not {n}")
        if min(self.intrinsics[:2]) <= 0:
            raise ValueError("intrinsics: fx and fy must be positive")
        return self


class CameraImuConfig(Strict):
    """The camera's mounting on the IMU: R_imu_cam = Rz(yaw) Ry(pitch) Rx(roll) (camera axes to IMU
    axes, as simulate_flight's sensors), the camera's optical centre in the IMU frame (FRD, m)."""

    rpy_deg: Vec3 = (90.8, -1.3, 89.4)  # about (90, 0, 90): looking forward, image x to the right
    lever_arm_m: Vec3 = (0.045, -0.02, 0.012)


class StereoConfig(Strict):
    """cam1: centre at (baseline_m, 0, 0) in cam0, axes R_cam0_cam1 = rpy(rpy_deg); same model."""

    enabled: bool = False
    baseline_m: float = Field(0.11, ge=-2, le=2)
    rpy_deg: Vec3 = (0.4, -0.6, 0.25)
    intrinsics: list[float] | None = Field(None, description="null: cam0's, fx and fy 0.5 % larger, cx + 3 px")


class TargetSimConfig(Strict):
    kind: Literal["chessboard", "aprilgrid"] = "aprilgrid"
    cols: int = Field(6, ge=2, le=40, description="chessboard: inner corners; aprilgrid: tags")
    rows: int = Field(6, ge=2, le=40)
    square_m: float = Field(0.03, gt=0, le=1)
    tag_m: float = Field(0.04, gt=0, le=1)
    spacing: float = Field(0.3, gt=0, le=2, description="aprilgrid gap / tag_m (Kalibr tagSpacing)")
    border_bits: int = Field(2, ge=1, le=3, description="black border cells of each tag (Kalibr 2, OpenCV 1)")
    corner_squares: bool = True
    margin_m: float | None = Field(None, ge=0, description="white paper round the pattern; null: a square or tag")
    distance_m: float = Field(0.6, gt=0.05, le=20, description="nominal camera-target distance")
    pixels_per_m: float | None = Field(None, gt=0, description="texture resolution; null: from fx and distance")

    @model_validator(mode="after")
    def _tags_exist(self):
        if self.kind == "aprilgrid" and self.cols * self.rows > 587:
            raise ValueError(f"an aprilgrid of {self.cols} x {self.rows} = {self.cols * self.rows} tags: "
                             "DICT_APRILTAG_36h11 has 587; lower target.cols or target.rows")
        return self


class MotionConfig(Strict):
    translation_m: Vec3 = (0.15, 0.12, 0.1)  # peak of the sum per axis of the nominal camera (x right, y down, z fwd)
    translation_hz: tuple[float, float] = (0.3, 1.2)
    rotation_deg: Vec3 = (15.0, 15.0, 25.0)  # peak of the wiggle about the camera axes, on top of the look-at
    rotation_hz: tuple[float, float] = (0.3, 1.4)
    terms: int = Field(3, ge=1, le=10, description="sinusoids per axis")
    look_at: bool = True
    look_aways: int = Field(2, ge=0, le=50, description="turns away from the target (pan, tilt, ...), evenly spaced")
    look_away_deg: float = Field(60.0, ge=0, le=170)
    look_away_s: float = Field(0.6, gt=0, description="the turn's Gaussian width")
    height_m: float = Field(1.5, ge=0, description="nominal IMU height above the origin (world z = -height)")


class ImageSimConfig(Strict):
    supersample: int = Field(2, ge=1, le=4)
    blur_sigma_px: float = Field(0.5, ge=0, le=5)
    vignetting: float = Field(0.25, ge=0, lt=1, description="brightness lost at the image corners")
    noise_sigma: float = Field(2.0, ge=0, description="grey levels, white")
    black: float = Field(25.0, ge=0, le=255)
    white: float = Field(215.0, ge=0, le=255)
    background: float = Field(105.0, ge=0, le=255)
    png_compression: int = Field(1, ge=0, le=9)


class ImuSimConfig(Strict):
    rate_hz: float = Field(200.0, gt=0, le=2000)
    sample: Literal["average", "point"] = "average"
    accel_noise_density: float = Field(2.0e-3, ge=0, description="m/s^2/sqrt(Hz)")
    gyro_noise_density: float = Field(1.7e-4, ge=0, description="rad/s/sqrt(Hz)")
    accel_random_walk: float = Field(3.0e-3, ge=0, description="m/s^3/sqrt(Hz)")
    gyro_random_walk: float = Field(1.9e-5, ge=0, description="rad/s^2/sqrt(Hz)")
    accel_bias_start: Vec3 = (0.06, -0.09, 0.11)
    gyro_bias_start: Vec3 = (0.004, -0.003, 0.0025)
    accel_lsb: float = Field(0.0024, ge=0, description="m/s^2; 0 = none")
    gyro_lsb: float = Field(0.000698, ge=0, description="rad/s; 0 = none (ADIS16448: 0.04 deg/s)")


class RoomSimConfig(Strict):
    """``scene: room``: an axis-aligned box (world NED) round the rig, each of its 6 faces a random
    high-contrast texture (multi-scale noise, rectangles, blobs) seeded from ``seed``."""

    size_m: Vec3 = (5.0, 4.0, 3.0)  # north, east, down extent
    centre_m: Vec3 = (0.6, 0.3, -0.3)  # the box's centre from the nominal camera centre (NED, m)
    with_target: bool = False
    pixels_per_m: float = Field(400.0, gt=10, le=2000, description="texture resolution of the faces")
    rectangles: int = Field(120, ge=0, le=5000, description="random rectangles per face")
    blobs: int = Field(120, ge=0, le=5000, description="random discs per face")


class CameraSimulateConfig(Strict):
    simulate: Literal["camera"] = "camera"
    seed: int = 0
    scene: Literal["target", "room"] = Field("target", description="target: the target before a plain background; "
                                             "room: a textured box room round the rig (room.with_target: and the target)")
    room: RoomSimConfig = Field(default_factory=RoomSimConfig)
    duration_s: float = Field(20.0, gt=1, le=3600)
    start_ns: int = Field(START_NS, ge=0, description="IMU-clock ns of t = 0")
    gravity: float = Field(9.80665, ge=9.7, le=9.9)
    time_offset_s: float = Field(0.0125, ge=-0.5, le=0.5, description="t_imu = t_cam + time_offset_s")
    camera: CameraSimConfig = Field(default_factory=CameraSimConfig)
    camera_imu: CameraImuConfig = Field(default_factory=CameraImuConfig)
    stereo: StereoConfig = Field(default_factory=StereoConfig)
    target: TargetSimConfig = Field(default_factory=TargetSimConfig)
    motion: MotionConfig = Field(default_factory=MotionConfig)
    image: ImageSimConfig = Field(default_factory=ImageSimConfig)
    imu: ImuSimConfig = Field(default_factory=ImuSimConfig)
    threads: int = Field(0, ge=0, le=64, description="render threads; 0: the CPU count (at most 4)")

    @model_validator(mode="after")
    def _sound(self):
        if self.stereo.intrinsics is not None:
            CameraSimConfig(model=self.camera.model, intrinsics=self.stereo.intrinsics)
        if abs(self.time_offset_s) >= self.duration_s / 4:
            raise ValueError("time_offset_s must be well inside the session")
        if self.scene == "room":
            half = np.asarray(self.room.size_m, dtype=float) / 2 - np.abs(np.asarray(self.room.centre_m, dtype=float))
            if np.any(half < 0.5 + np.max(self.motion.translation_m)):
                raise ValueError("room: the nominal camera must be inside the box, its walls at least 0.5 m beyond "
                                 "the motion (room.size_m larger or room.centre_m nearer 0)")
        return self


# -- camera models (numpy, independent of calibgraph.vision) ------------------------------------


def project(model: str, intrinsics: Sequence[float], points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) of camera-frame points (N, 3) and whether each projects (in front, inside the
    model's valid domain; not the image bounds)."""
    k = np.asarray(intrinsics, dtype=np.float64)
    fx, fy, cx, cy = k[:4]
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    X, Y, Z = P[:, 0], P[:, 1], P[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        if model in ("pinhole", "radtan"):
            valid = Z > 1e-12
            x, y = X / np.where(valid, Z, 1.0), Y / np.where(valid, Z, 1.0)
            if model == "radtan":
                (xd, yd), det = _radtan(k[4:], x, y, jacobian_det=True)
                valid &= det > 0  # beyond the radial fold the model folds back: not a projection
                x, y = xd, yd
        elif model == "equidistant":
            rho = np.hypot(X, Y)
            theta = np.arctan2(rho, Z)
            k1, k2, k3, k4 = k[4:8]
            t2 = theta * theta
            theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            small = rho < 1e-12
            scale = np.where(small, 1.0 / np.where(Z > 0, Z, 1.0), theta_d / np.where(small, 1.0, rho))
            x, y = X * scale, Y * scale
            valid = (slope > 0) & (theta < np.pi - 1e-9) & ~(small & (Z <= 0))
        elif model == "double_sphere":
            xi, alpha = k[4:6]
            d1 = np.sqrt(X * X + Y * Y + Z * Z)
            zs = xi * d1 + Z
            d2 = np.sqrt(X * X + Y * Y + zs * zs)
            den = alpha * d2 + (1 - alpha) * zs
            w1 = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
            w2 = (w1 + xi) / math.sqrt(2 * w1 * xi + xi * xi + 1)
            valid = (Z > -w2 * d1) & (den > 1e-12)
            x, y = X / np.where(valid, den, 1.0), Y / np.where(valid, den, 1.0)
        else:
            raise ValueError(f"unknown camera model {model!r}")
    uv = np.stack([fx * x + cx, fy * y + cy], axis=1)
    return np.where(valid[:, None], uv, np.nan), valid


def _radtan(d: np.ndarray, x: np.ndarray, y: np.ndarray, jacobian_det: bool = False):
    """OpenCV radial-tangential distortion of normalised coordinates; optionally its Jacobian's
    determinant. ``d`` = k1 k2 p1 p2 [k3]."""
    k1, k2, p1, p2 = d[:4]
    k3 = d[4] if len(d) > 4 else 0.0
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    if not jacobian_det:
        return xd, yd
    J = _radtan_jacobian(d, x, y)
    return (xd, yd), J[0] * J[3] - J[1] * J[2]


def _radtan_jacobian(d: np.ndarray, x: np.ndarray, y: np.ndarray):
    k1, k2, p1, p2 = d[:4]
    k3 = d[4] if len(d) > 4 else 0.0
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
    a = radial + 2 * x * x * dr + 2 * p1 * y + 6 * p2 * x
    b = 2 * x * y * dr + 2 * p1 * x + 2 * p2 * y
    c = radial + 2 * y * y * dr + 6 * p1 * y + 2 * p2 * x
    return a, b, b, c


def unproject(model: str, intrinsics: Sequence[float], uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit bearings (N, 3) of pixels (N, 2) and whether each has one. radtan and equidistant invert
    their distortion by Newton's method to a reprojection residual below 1e-9 px."""
    k = np.asarray(intrinsics, dtype=np.float64)
    fx, fy, cx, cy = k[:4]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    mx, my = (uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy
    valid = np.ones(len(uv), dtype=bool)
    if model == "pinhole":
        b = np.stack([mx, my, np.ones_like(mx)], axis=1)
    elif model == "radtan":
        d = k[4:]
        x, y = mx.copy(), my.copy()
        active = np.arange(len(x))  # Newton's method on the points not yet converged
        for _ in range(100):
            xa, ya = x[active], y[active]
            xd, yd = _radtan(d, xa, ya)
            ex, ey = xd - mx[active], yd - my[active]
            done = np.maximum(np.abs(ex), np.abs(ey)) * max(fx, fy) < 1e-11
            a, b_, c_, e = _radtan_jacobian(d, xa, ya)
            det = a * e - b_ * c_
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (e * ex - b_ * ey) / det
            dy = (-c_ * ex + a * ey) / det
            step = np.hypot(dx, dy)  # damped: at most 0.5 per step in normalised units
            sc = np.where(done, 0.0, np.minimum(1.0, 0.5 / np.maximum(step, 1e-300)))
            x[active] = xa - sc * dx
            y[active] = ya - sc * dy
            active = active[~done & np.isfinite(step)]
            if len(active) == 0:
                break
        (xd, yd), det = _radtan(d, x, y, jacobian_det=True)
        resid = np.hypot((xd - mx) * fx, (yd - my) * fy)
        valid = np.isfinite(resid) & (resid < 1e-9) & (det > 0)
        b = np.stack([x, y, np.ones_like(x)], axis=1)
    elif model == "equidistant":
        k1, k2, k3, k4 = k[4:8]
        theta_d = np.hypot(mx, my)
        theta = theta_d.copy()
        for _ in range(100):
            t2 = theta * theta
            g = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            if np.max(np.abs(g)) * max(fx, fy) < 1e-11:
                break
            slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            theta = theta - g / np.where(np.abs(slope) < 1e-12, 1e-12, slope)
        t2 = theta * theta
        g = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        valid = (np.abs(g) * max(fx, fy) < 1e-9) & (slope > 0) & (theta >= 0) & (theta < np.pi)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(theta_d > 1e-15, np.sin(theta) / np.where(theta_d > 1e-15, theta_d, 1.0), 1.0)
        b = np.stack([mx * scale, my * scale, np.cos(theta)], axis=1)
    elif model == "double_sphere":
        xi, alpha = k[4:6]
        r2 = mx * mx + my * my
        inside = 1 - (2 * alpha - 1) * r2
        valid = inside >= 0 if alpha > 0.5 else np.ones_like(r2, dtype=bool)
        with np.errstate(invalid="ignore"):
            mz = (1 - alpha * alpha * r2) / (alpha * np.sqrt(np.maximum(inside, 0.0)) + 1 - alpha)
            disc = mz * mz + (1 - xi * xi) * r2
            valid &= disc >= 0
            scale = (mz * xi + np.sqrt(np.maximum(disc, 0.0))) / (mz * mz + r2)
        b = np.stack([scale * mx, scale * my, scale * mz - xi], axis=1)
    else:
        raise ValueError(f"unknown camera model {model!r}")
    norm = np.linalg.norm(b, axis=1, keepdims=True)
    b = b / np.where(norm > 0, norm, 1.0)
    valid &= np.all(np.isfinite(b), axis=1)
    return np.where(valid[:, None], b, np.nan), valid


# -- rotations --------------------------------------------------------------------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    """(T, 3) -> (T, 3, 3)."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1), np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], axis=1)


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: (T, 3) rotation vectors -> (T, 3, 3)."""
    phi = np.atleast_2d(phi)
    th = np.linalg.norm(phi, axis=1)
    K = _skew(phi)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1 - th ** 2 / 6, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th ** 2 / 24, (1 - np.cos(ths)) / ths ** 2)
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_r(phi) = I - (1 - cos t) / t^2 [phi]x + (t - sin t) / t^3 [phi]x^2: d/dt Exp(phi) =
    Exp(phi) [J_r(phi) phi']x (Barfoot, State Estimation for Robotics, 7.1.5)."""
    th = np.linalg.norm(phi, axis=1)
    K = _skew(phi)
    small = th < 1e-5
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th ** 2 / 24, (1 - np.cos(ths)) / ths ** 2)
    b = np.where(small, 1 / 6 - th ** 2 / 120, (ths - np.sin(ths)) / ths ** 3)
    return np.eye(3) - a[:, None, None] * K + b[:, None, None] * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """(T, 3, 3) -> (T, 3), angles in [0, pi)."""
    R = np.asarray(R).reshape(-1, 3, 3)
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)
    th = np.arccos(c)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.sin(th)
    scale = np.where(th < 1e-8, 0.5, th / (2 * np.where(th < 1e-8, 1.0, s)))
    return w * scale[:, None]


def transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def inverse(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return transform(R.T, -R.T @ t)


# -- the target -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TargetLayout:
    """A target's corners and print in its own frame (z = 0). ``y_up``: the print's y runs up (the
    aprilgrid), seen from +z; else down (the chessboard), seen from -z."""

    kind: str
    points: np.ndarray  # (M, 3), index = corner id
    extent: tuple[float, float, float, float]  # x0, x1, y0, y1 of the paper (pattern + margin)
    y_up: bool
    config: TargetSimConfig

    @property
    def front_normal(self) -> np.ndarray:
        """The target-frame direction the print faces (towards a camera that sees it unmirrored)."""
        return np.array([0.0, 0.0, 1.0 if self.y_up else -1.0])

    @property
    def centre(self) -> np.ndarray:
        lo, hi = self.points.min(axis=0), self.points.max(axis=0)
        return (lo + hi) / 2


def target_layout(c: TargetSimConfig) -> TargetLayout:
    if c.kind == "chessboard":
        s = c.square_m
        j, i = np.meshgrid(np.arange(c.cols), np.arange(c.rows))
        pts = np.stack([j.ravel() * s, i.ravel() * s, np.zeros(j.size)], axis=1)
        m = s if c.margin_m is None else c.margin_m
        extent = (-s - m, c.cols * s + m, -s - m, c.rows * s + m)
        return TargetLayout("chessboard", pts, extent, False, c)
    s, g = c.tag_m, c.spacing * c.tag_m
    pts = []
    for i in range(c.rows):
        for j in range(c.cols):
            x0, y0 = j * (s + g), i * (s + g)
            pts += [(x0, y0, 0.0), (x0 + s, y0, 0.0), (x0 + s, y0 + s, 0.0), (x0, y0 + s, 0.0)]
    m = s if c.margin_m is None else c.margin_m
    lo = -g if c.corner_squares else 0.0
    extent = (lo - m, c.cols * (s + g) - g + (g if c.corner_squares else 0.0) + m, lo - m,
              c.rows * (s + g) - g + (g if c.corner_squares else 0.0) + m)
    return TargetLayout("aprilgrid", np.array(pts), extent, True, c)


def _marker_bits(c: TargetSimConfig) -> np.ndarray:
    """(cols rows, cells, cells) bool, True = black: OpenCV's DICT_APRILTAG_36h11 marker images
    (row 0 at the top), one cell per pixel, with ``border_bits`` black border cells."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    cells = 6 + 2 * c.border_bits
    n = c.cols * c.rows
    if n > 587:
        raise ValueError(f"an aprilgrid of {n} tags: DICT_APRILTAG_36h11 has 587")
    # Kalibr prints each tag turned by 180 degrees against OpenCV's marker image (kalibr_create_target_pdf
    # draws them with rotation=2), so the simulated print does too
    return np.stack([np.rot90(cv2.aruco.generateImageMarker(dictionary, k, cells, borderBits=c.border_bits), 2) < 128
                     for k in range(n)])


@dataclass(frozen=True)
class Texture:
    """The print as grey levels, float32 (H_t, W_t); a target point (x, y) is at texture pixel
    ``A @ [x, y, 1]`` (pixel centres at integers, as cv2.remap samples)."""

    image: np.ndarray
    A: np.ndarray  # 3x3 affine
    pixels_per_m: float


def _black_mask(layout: TargetLayout, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Whether the print is black at the target points of the grid X (W,) x Y (H,): (H, W)."""
    c = layout.config
    if layout.kind == "chessboard":
        s = c.square_m
        bx, by = np.floor(X / s).astype(np.int64) + 1, np.floor(Y / s).astype(np.int64) + 1  # square 0..cols
        inx, iny = (bx >= 0) & (bx <= c.cols), (by >= 0) & (by <= c.rows)
        return iny[:, None] & inx[None, :] & ((by[:, None] + bx[None, :]) % 2 == 0)
    s, g = c.tag_m, c.spacing * c.tag_m
    bits = _marker_bits(c)
    cells = bits.shape[1]

    def axis(v: np.ndarray, n: int):
        k = np.floor((v + g) / (s + g)).astype(np.int64)  # gap k lies before tag k (0..n)
        local = v + g - k * (s + g)  # [0, s + g): [0, g) the gap, [g, s + g) tag k
        gap = (local < g) & (k >= 0) & (k <= n)
        tag = np.where((local >= g) & (k >= 0) & (k < n), k, -1)
        cell = np.clip(np.floor((local - g) / (s / cells)).astype(np.int64), 0, cells - 1)
        return gap, tag, cell

    gx, tx, cx = axis(X, c.cols)
    gy, ty, cy = axis(Y, c.rows)
    cy = cells - 1 - cy  # y up: the marker image's row 0 is the tag's top (largest y)
    black = (gx[None, :] & gy[:, None]) if c.corner_squares else np.zeros((len(Y), len(X)), dtype=bool)
    tag = (ty[:, None] >= 0) & (tx[None, :] >= 0)
    tid = np.where(tag, ty[:, None] * c.cols + tx[None, :], 0)
    return black | (tag & bits[tid, cy[:, None], cx[None, :]])


def make_texture(layout: TargetLayout, pixels_per_m: float, black: float, white: float, oversample: int = 3
                 ) -> Texture:
    """The print at ``pixels_per_m``, each texel the area average of ``oversample``^2 point samples."""
    import cv2

    x0, x1, y0, y1 = layout.extent
    W, H = int(math.ceil((x1 - x0) * pixels_per_m)), int(math.ceil((y1 - y0) * pixels_per_m))
    if W * H > 6000 * 6000:
        raise ConfigError(f"target.pixels_per_m {pixels_per_m:g}: the target's texture would be {W} x {H} texels "
                          "(at most 6000 x 6000); lower target.pixels_per_m, or leave it null")
    o = oversample
    u = (np.arange(W * o) + 0.5) / o  # texel units from the left edge
    v = (np.arange(H * o) + 0.5) / o
    X = x0 + u / pixels_per_m
    Y = (y1 - v / pixels_per_m) if layout.y_up else (y0 + v / pixels_per_m)
    cover = _black_mask(layout, X, Y).astype(np.float32)
    cover = cv2.resize(cover, (W, H), interpolation=cv2.INTER_AREA) if o > 1 else cover
    image = (white - (white - black) * cover).astype(np.float32)
    if layout.y_up:  # u = (x - x0) ppm - 1/2, v = (y1 - y) ppm - 1/2
        A = np.array([[pixels_per_m, 0, -x0 * pixels_per_m - 0.5], [0, -pixels_per_m, y1 * pixels_per_m - 0.5],
                      [0, 0, 1]])
    else:
        A = np.array([[pixels_per_m, 0, -x0 * pixels_per_m - 0.5], [0, pixels_per_m, -y0 * pixels_per_m - 0.5],
                      [0, 0, 1]])
    return Texture(image, A, pixels_per_m)


# -- the motion -------------------------------------------------------------------------------------

# The nominal camera in the world (NED): x east, y down, z north (looking north, image upright).
R_W_C0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _waves(rng: np.random.Generator, amplitude: Sequence[float], hz: tuple[float, float], terms: int
           ) -> Sinusoids:
    """``terms`` sinusoids per axis, random frequencies in ``hz`` and phases; per axis the weights sum
    to that axis's ``amplitude`` (the sum's peak bound)."""
    amp, omega, phase = [], [], []
    for axis, a in enumerate(amplitude):
        w = rng.uniform(0.5, 1.0, terms)
        w = a * w / w.sum()
        for k in range(terms):
            row = np.zeros(3)
            row[axis] = w[k]
            amp.append(row)
        omega.extend(2 * np.pi * rng.uniform(hz[0], hz[1], terms))
        phase.extend(rng.uniform(0, 2 * np.pi, terms))
    return Sinusoids(np.array(amp), np.array(omega), np.array(phase))


@dataclass(frozen=True)
class Bumps:
    """``x(t) = sum_k amp_k exp(-u_k^2)``, ``u_k = (t - centre_k) / width_k``; ``amp`` (K, d). Its
    derivatives: ``g' = -2 u / w g``, ``g'' = (4 u^2 - 2) / w^2 g``."""

    amp: np.ndarray
    centre: np.ndarray
    width: np.ndarray

    def __call__(self, t: np.ndarray, n: int = 0) -> np.ndarray:
        u = (np.asarray(t, dtype=np.float64)[:, None] - self.centre) / self.width
        g = np.exp(-u * u)
        factor = {0: 1.0, 1: -2 * u / self.width, 2: (4 * u * u - 2) / self.width ** 2}[n]
        return (g * factor) @ self.amp


@dataclass(frozen=True)
class Signal:
    """Sinusoids plus Gaussian bumps (either may be empty): a vector signal of time with exact
    derivatives."""

    waves: Sinusoids
    bumps: Bumps | None = None

    def __call__(self, t: np.ndarray, n: int = 0) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        x = self.waves(t, n)
        return x + self.bumps(t, n) if self.bumps is not None else x

    def transformed(self, M: np.ndarray) -> "Signal":
        """The signal M x(t)."""
        w = Sinusoids(self.waves.amp @ M.T, self.waves.omega, self.waves.phase)
        b = None if self.bumps is None else Bumps(self.bumps.amp @ M.T, self.bumps.centre, self.bumps.width)
        return Signal(w, b)


@dataclass(frozen=True)
class RigPath:
    """R_w_imu(t) = R0 Exp(phi(t)), p_w_imu(t) = p0 + S_w(t) (module docstring)."""

    R0: np.ndarray
    p0: np.ndarray
    S_w: Signal  # world-frame position offset
    phi: Signal  # IMU-frame rotation vector
    gravity: float

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_w_imu (T, 3, 3), p_w_imu (T, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return self.R0 @ so3_exp(self.phi(t)), self.p0 + self.S_w(t)

    def imu(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Body rate omega (T, 3), specific force f (T, 3) (IMU frame), world velocity (T, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        phi, phi_dot = self.phi(t), self.phi(t, 1)
        R = self.R0 @ so3_exp(phi)
        omega = np.einsum("tij,tj->ti", so3_right_jacobian(phi), phi_dot)
        a = self.S_w(t, 2) - np.array([0.0, 0.0, self.gravity])
        return omega, np.einsum("tji,tj->ti", R, a), self.S_w(t, 1)


def rig_path(rng: np.random.Generator, cfg: CameraSimulateConfig, R_cam_imu: np.ndarray) -> RigPath:
    m = cfg.motion
    S = _waves(rng, m.translation_m, m.translation_hz, m.terms)  # nominal camera axes
    W = _waves(rng, np.radians(m.rotation_deg), m.rotation_hz, m.terms)
    d = cfg.target.distance_m
    L = np.array([[0, 1 / d, 0], [-1 / d, 0, 0], [0, 0, 0]]) if m.look_at else np.zeros((3, 3))
    psi_waves = Sinusoids(np.vstack([S.amp @ L.T, W.amp]), np.concatenate([S.omega, W.omega]),
                          np.concatenate([S.phase, W.phase]))
    bumps = None
    if m.look_aways > 0 and m.look_away_deg > 0:  # turns away from the target: pan, tilt, pan, ...
        k = np.arange(m.look_aways)
        amp = np.zeros((m.look_aways, 3))
        amp[k, np.where(k % 2 == 0, 1, 0)] = np.radians(m.look_away_deg) * np.where(rng.uniform(size=len(k)) < 0.5,
                                                                                   -1.0, 1.0)
        bumps = Bumps(amp, cfg.duration_s * (k + 1) / (m.look_aways + 1), np.full(m.look_aways, m.look_away_s))
    psi = Signal(psi_waves, bumps)
    phi = psi.transformed(R_cam_imu.T)  # phi = R_imu_cam psi
    S_w = Signal(S).transformed(R_W_C0)
    return RigPath(R_W_C0 @ R_cam_imu, np.array([0.0, 0.0, -m.height_m]), S_w, phi, cfg.gravity)


# -- the session ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimCamera:
    name: str
    model: str
    width: int
    height: int
    intrinsics: np.ndarray
    T_cam_imu: np.ndarray
    line_delay_s: float

    def project(self, points_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels and validity, the image bounds included (pixel centres at integers)."""
        uv, ok = project(self.model, self.intrinsics, points_c)
        with np.errstate(invalid="ignore"):
            ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] <= self.width - 0.5) & (uv[:, 1] >= -0.5) & \
                (uv[:, 1] <= self.height - 0.5)
        return uv, ok


@dataclass
class CameraSession:
    config: CameraSimulateConfig
    path: RigPath
    layout: TargetLayout
    T_w_target: np.ndarray
    cameras: list[SimCamera]
    imu_t: np.ndarray  # (N,) s, IMU clock
    gyro: np.ndarray
    accel: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    frame_ns: np.ndarray  # (F,) int64 camera-clock stamps, ns
    frame_t_imu: np.ndarray  # (F,) s: the first row's exposure on the IMU clock

    @property
    def T_cam1_cam0(self) -> np.ndarray | None:
        if len(self.cameras) < 2:
            return None
        return self.cameras[1].T_cam_imu @ inverse(self.cameras[0].T_cam_imu)

    def T_cam_target(self, cam: int, t_imu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_cam_target (T, 3, 3), t_cam_target (T, 3) at IMU-clock times ``t_imu``."""
        R_wi, p_wi = self.path.pose(t_imu)
        T_ci = self.cameras[cam].T_cam_imu
        R_wt, p_wt = self.T_w_target[:3, :3], self.T_w_target[:3, 3]
        R_it = np.einsum("tji,jk->tik", R_wi, R_wt)
        t_it = np.einsum("tji,tj->ti", R_wi, p_wt - p_wi)
        return T_ci[:3, :3] @ R_it, t_it @ T_ci[:3, :3].T + T_ci[:3, 3]

    def corners(self, cam: int, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """The target's corners (M, 2) in frame ``frame`` of camera ``cam`` and whether each is in the
        image; with a rolling shutter each at its own row's time (fixed-point iteration)."""
        c = self.cameras[cam]
        t0 = self.frame_t_imu[frame]
        R, t = self.T_cam_target(cam, np.array([t0]))
        uv, ok = c.project(self.layout.points @ R[0].T + t[0])
        if c.line_delay_s > 0:
            for _ in range(4):
                rows = np.clip(np.nan_to_num(uv[:, 1], nan=0.0), 0, c.height - 1)
                R, t = self.T_cam_target(cam, t0 + rows * c.line_delay_s)
                uv, ok = c.project(np.einsum("tij,tj->ti", R, self.layout.points) + t)
        return uv, ok


def _cameras(cfg: CameraSimulateConfig) -> list[SimCamera]:
    ci = cfg.camera_imu
    R_imu_cam = rpy_matrix(ci.rpy_deg)
    T_imu_cam = transform(R_imu_cam, np.asarray(ci.lever_arm_m, dtype=np.float64))
    c = cfg.camera
    cams = [SimCamera("cam0", c.model, c.width, c.height, np.asarray(c.intrinsics, dtype=np.float64),
                      inverse(T_imu_cam), c.line_delay_s)]
    if cfg.stereo.enabled:
        st = cfg.stereo
        k1 = np.asarray(st.intrinsics if st.intrinsics is not None else c.intrinsics, dtype=np.float64)
        if st.intrinsics is None:
            k1 = k1.copy()
            k1[:2] *= 1.005
            k1[2] += 3.0
        T_c0_c1 = transform(rpy_matrix(st.rpy_deg), np.array([st.baseline_m, 0.0, 0.0]))
        cams.append(SimCamera("cam1", c.model, c.width, c.height, k1, inverse(T_c0_c1) @ cams[0].T_cam_imu,
                              c.line_delay_s))
    return cams


def simulate_camera(cfg: CameraSimulateConfig | None = None) -> CameraSession:
    """The motion, the IMU samples and the frame times (the images are rendered by :func:`render`)."""
    cfg = cfg or CameraSimulateConfig()
    rng_path, rng_clock, rng_imu = (np.random.default_rng(s) for s in np.random.SeedSequence(cfg.seed).spawn(3))
    cams = _cameras(cfg)
    R_cam_imu = cams[0].T_cam_imu[:3, :3]
    path = rig_path(rng_path, cfg, R_cam_imu)

    layout = target_layout(cfg.target)
    R_w_t = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0 if layout.y_up else 1.0], [0.0, 0.0, 0.0]])
    R_w_t[:, 2] = np.cross(R_w_t[:, 0], R_w_t[:, 1])
    T_imu_cam0 = inverse(cams[0].T_cam_imu)
    cam_nominal = path.p0 + path.R0 @ T_imu_cam0[:3, 3]
    centre_w = cam_nominal + cfg.target.distance_m * R_W_C0[:, 2]
    T_w_target = transform(R_w_t, centre_w - R_w_t @ layout.centre)

    imu = cfg.imu
    n = int(math.floor(cfg.duration_s * imu.rate_hz + 1e-9)) + 1
    t = np.arange(n) / imu.rate_hz
    if imu.sample == "average":
        x, w = np.polynomial.legendre.leggauss(_GAUSS_NODES)
        h = 1.0 / imu.rate_hz
        nodes = (t[:, None] + h * (x + 1) / 2).reshape(-1)
        om, f, _ = path.imu(nodes)
        weights = (w / 2)[None, :, None]
        om = np.sum(om.reshape(n, _GAUSS_NODES, 3) * weights, axis=1)
        f = np.sum(f.reshape(n, _GAUSS_NODES, 3) * weights, axis=1)
    else:
        om, f, _ = path.imu(t)
    accel, gyro, b_a, b_g = imu_readings(rng_imu, t, f, om, imu)

    c = cfg.camera
    period_ns = int(round(1e9 / c.rate_hz))
    phase_ns = int(rng_clock.integers(0, period_ns))
    offset_ns = int(round(cfg.time_offset_s * 1e9))
    readout = (c.height - 1) * c.line_delay_s
    k = np.arange(int(cfg.duration_s * c.rate_hz) + 2, dtype=np.int64)
    cam_ns = phase_ns + k * period_ns - offset_ns  # camera-clock ns since start_ns: exposure - offset
    t_imu = (cam_ns * 1e-9) + cfg.time_offset_s
    keep = (t_imu >= 0.05) & (t_imu + readout <= t[-1] - 0.05)
    return CameraSession(cfg, path, layout, T_w_target, cams, t, gyro, accel, b_g, b_a,
                         cam_ns[keep] + cfg.start_ns, t_imu[keep])


# -- rendering --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _RayGrid:
    bearings: np.ndarray  # (Hs, Ws, 3) float64 unit bearings, zero where a subsample has no ray
    bearings32: np.ndarray  # the same, float32 (for cv2.transform)
    rows: np.ndarray  # (Hs,) the image row of each subsample row


def _ray_grid(cam: SimCamera, ss: int) -> _RayGrid:
    u = (np.arange(cam.width * ss) + 0.5) / ss - 0.5  # subsample centres, pixel centres at integers
    v = (np.arange(cam.height * ss) + 0.5) / ss - 0.5
    U, V = np.meshgrid(u, v)
    b, ok = unproject(cam.model, cam.intrinsics, np.stack([U.ravel(), V.ravel()], axis=1))
    b[~ok] = 0.0  # no ray: h = M b = 0 fails the in-front test below
    b = b.reshape(len(v), len(u), 3)
    return _RayGrid(b, np.ascontiguousarray(b, dtype=np.float32), np.repeat(np.arange(cam.height), ss))


def _texture_maps(grid: _RayGrid, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Texture coordinates of every subsample: h = M b (M one 3x3, or one per subsample row, a
    rolling shutter), (u, v) = (h_0, h_1) / h_2 where h_2 > 0 (the plane in front), else far off."""
    import cv2

    if M.ndim == 2:  # float32 is ample: |G^-1| is of order 1 / distance, the texture coordinates < 1e4
        h = cv2.transform(grid.bearings32, M.astype(np.float32))
        h0, h1, h2 = cv2.split(h)
    else:  # one M per subsample row: h_i = sum_j M[r, i, j] b_j, plane by plane
        m = M.astype(np.float32)[:, :, :, None]
        b = [grid.bearings32[..., j] for j in range(3)]
        h0, h1, h2 = (m[:, i, 0] * b[0] + m[:, i, 1] * b[1] + m[:, i, 2] * b[2] for i in range(3))
    front = h2 > 1e-9
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.divide(np.float32(1.0), h2, where=front, out=np.zeros_like(h2))
        mx, my = h0 * inv, h1 * inv
    off = ~front | ~(np.abs(mx) < 1e6) | ~(np.abs(my) < 1e6)
    mx[off] = _FAR
    my[off] = _FAR
    return mx, my


class Renderer:
    """Renders camera ``cam``'s frames of a session (see the module docstring)."""

    def __init__(self, session: CameraSession, cam: int, texture: Texture):
        import cv2

        self.s, self.cam, self.tex = session, cam, texture
        c = session.cameras[cam]
        self.c = c
        self.im = session.config.image
        self.grid = _ray_grid(c, self.im.supersample)
        u, v = np.meshgrid(np.arange(c.width), np.arange(c.height))
        cx, cy = c.intrinsics[2], c.intrinsics[3]
        r2 = (u - cx) ** 2 + (v - cy) ** 2
        corner = max((x - cx) ** 2 + (y - cy) ** 2 for x in (0, c.width - 1) for y in (0, c.height - 1))
        self.gain = (1.0 - self.im.vignetting * r2 / corner).astype(np.float32)
        self.cv2 = cv2

    def homographies(self, t_imu: np.ndarray) -> np.ndarray:
        """M = A G^-1 with G = [r1 r2 t] of T_cam_target: texture h = M bearing (T, 3, 3)."""
        R, t = self.s.T_cam_target(self.cam, t_imu)
        G = np.stack([R[:, :, 0], R[:, :, 1], t], axis=-1)
        return self.tex.A @ np.linalg.inv(G)

    def render(self, frame: int, rng: np.random.Generator) -> np.ndarray:
        cv2, c, im = self.cv2, self.c, self.im
        t0 = self.s.frame_t_imu[frame]
        if c.line_delay_s > 0:
            M = self.homographies(t0 + self.grid.rows * c.line_delay_s)
        else:
            M = self.homographies(np.array([t0]))[0]
        mx, my = _texture_maps(self.grid, M)
        sub = cv2.remap(self.tex.image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=float(im.background))
        return self._finish(sub, rng)

    def _finish(self, sub: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Subsamples to the image: box average, blur, vignetting, noise, 8 bits."""
        cv2, c, im = self.cv2, self.c, self.im
        img = cv2.resize(sub, (c.width, c.height), interpolation=cv2.INTER_AREA) if im.supersample > 1 else sub
        if im.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), im.blur_sigma_px)
        img = img * self.gain
        if im.noise_sigma > 0:
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(im.noise_sigma)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# -- the room (scene: room) -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Room:
    """An axis-aligned box ``lo <= p_w <= hi`` (world NED) seen from inside; face ``2 a + s`` is the one
    at ``hi[a]`` (s = 1) or ``lo[a]`` (s = 0) across axis a. Face coordinates: the two other axes
    (b, c) = ((a + 1) % 3, (a + 2) % 3), texel ``(u, v) = ((p_b - lo_b) ppm - 1/2, (p_c - lo_c) ppm - 1/2)``
    plus the face's row offset in the atlas (all faces stacked in one float32 image, so one
    ``cv2.remap`` samples every pixel)."""

    lo: np.ndarray
    hi: np.ndarray
    atlas: np.ndarray  # (H, W) float32 grey levels
    row0: np.ndarray  # (6,) each face's first atlas row
    pixels_per_m: float


def _face_texture(rng: np.random.Generator, width: int, height: int, c: RoomSimConfig, black: float,
                  white: float) -> np.ndarray:
    """Multi-scale value noise (octaves of 4 .. 256 texels, amplitude ~ scale^0.6), random
    rectangles and discs of random grey, stretched to [black, white]: corners and blobs at every
    scale for a feature detector."""
    import cv2

    img = np.zeros((height, width), np.float32)
    scale = 256
    while scale >= 4:
        gh, gw = max(2, height // scale + 2), max(2, width // scale + 2)
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        img += cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC) * np.float32(scale ** 0.6)
        scale //= 2
    img = (img - img.mean()) / (img.std() + 1e-9) * 0.18 + 0.5
    size = min(width, height)
    for _ in range(c.rectangles):
        w, h = (rng.uniform(0.01, 0.15, 2) * size).astype(int) + 2
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        cv2.rectangle(img, (x, y), (x + int(w), y + int(h)), float(rng.uniform(0, 1)), -1)
    for _ in range(c.blobs):
        r = int(rng.uniform(0.004, 0.06) * size) + 2
        cv2.circle(img, (int(rng.integers(0, width)), int(rng.integers(0, height))), r, float(rng.uniform(0, 1)), -1,
                   lineType=cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)  # no edge sharper than the texels
    lo, hi = np.percentile(img, [1, 99])
    return (black + (white - black) * np.clip((img - lo) / max(hi - lo, 1e-6), 0, 1)).astype(np.float32)


def room_for(session: CameraSession) -> Room:
    """The box round the nominal camera centre and its six textures (from the session's seed)."""
    cfg = session.config
    c = cfg.room
    centre = session.path.p0 + session.path.R0 @ inverse(session.cameras[0].T_cam_imu)[:3, 3] + np.asarray(c.centre_m)
    size = np.asarray(c.size_m, dtype=np.float64)
    lo, hi = centre - size / 2, centre + size / 2
    ppm = c.pixels_per_m
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 11]))
    faces, row0, row = [], [], 0
    for a in range(3):
        b, cc = (a + 1) % 3, (a + 2) % 3
        w, h = int(math.ceil(size[b] * ppm)) + 2, int(math.ceil(size[cc] * ppm)) + 2
        for _ in range(2):
            faces.append(_face_texture(rng, w, h, c, cfg.image.black, cfg.image.white))
            row0.append(row)
            row += h + 4  # 4 rows of gap: bilinear samples never mix faces
    width = max(f.shape[1] for f in faces)
    if row > 32000 or width > 32000:
        raise ConfigError(f"room.pixels_per_m: the room's textures would be {width} x {row} texels (at most "
                          "32000 on a side); lower room.pixels_per_m, or make the room smaller")
    atlas = np.full((row, width), cfg.image.background, np.float32)
    for f, r in zip(faces, row0):
        atlas[r:r + f.shape[0], :f.shape[1]] = f
    return Room(lo, hi, atlas, np.array(row0), ppm)


def room_maps(room: Room, R_w_c: np.ndarray, o_w: np.ndarray, bearings: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Atlas coordinates (mx, my) and the distance of the wall hit by every ray (camera-frame unit
    ``bearings`` (Hs, Ws, 3) float32; ``R_w_c`` (3, 3) and centre ``o_w`` (3,), or one per bearing row
    (Hs, 3, 3), (Hs, 3), a rolling shutter). From inside a box a ray leaves across the nearest of the
    three faces it heads for: ``t = min_a (bound_a - o_a) / d_a``, bound = hi where ``d_a > 0``.
    Plane by plane in float32 (mm at metres: ample)."""
    import cv2

    R = np.asarray(R_w_c, dtype=np.float32)
    if R.ndim == 2:
        d = cv2.split(cv2.transform(bearings, R))  # world directions, one plane per axis
        o = [np.float32(v) for v in np.asarray(o_w, dtype=np.float32)]
    else:
        d = [np.einsum("rj,rwj->rw", R[:, i], bearings) for i in range(3)]
        o = [np.asarray(o_w, dtype=np.float32)[:, i:i + 1] for i in range(3)]
    lo, hi = room.lo.astype(np.float32), room.hi.astype(np.float32)
    t, pos = [], []
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            up = d[a] > 0
            ta = (np.where(up, hi[a], lo[a]) - o[a]) / d[a]
            ta[~(ta > 0) | ~np.isfinite(ta)] = np.inf
            t.append(ta)
            pos.append(up)
    t_hit = np.minimum(np.minimum(t[0], t[1]), t[2])
    first = t[0] <= t_hit  # across axis 0 (north/south), else 1 (east/west), else 2 (down/up)
    second = ~first & (t[1] <= t_hit)
    third = ~first & ~second
    hit = np.isfinite(t_hit)
    t_safe = np.where(hit, t_hit, np.float32(0))
    ppm = np.float32(room.pixels_per_m)
    q = [(o[i] + t_safe * d[i] - lo[i]) * ppm + np.float32(0.5) for i in range(3)]  # texels (+1 margin, -1/2)
    mx = np.where(first, q[1], np.where(second, q[2], q[0]))  # face coordinates: axes (a + 1, a + 2) % 3
    my = np.where(first, q[2], np.where(second, q[0], q[1]))
    r0 = room.row0.astype(np.float32)
    my += np.where(first, np.where(pos[0], r0[1], r0[0]),
                   np.where(second, np.where(pos[1], r0[3], r0[2]), np.where(pos[2], r0[5], r0[4])))
    mx[~hit] = _FAR
    my[~hit] = _FAR
    return mx, my, t_hit


class RoomRenderer(Renderer):
    """``scene: room``: every subsample's ray to the nearest wall of the room, or to the target where
    ``room.with_target`` and the target is nearer (its distance ``1 / h_2``: with ``G = [r1 r2 t]``,
    ``G (x, y, 1) = λ b`` for the target point hit at distance λ along the unit bearing b)."""

    def __init__(self, session: CameraSession, cam: int, texture: Texture, room: Room):
        super().__init__(session, cam, texture)
        self.room = room

    def camera_poses(self, t_imu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_w_cam (T, 3, 3) and the camera centre in the world (T, 3)."""
        R_wi, p_wi = self.s.path.pose(t_imu)
        T_ic = inverse(self.c.T_cam_imu)
        return R_wi @ T_ic[:3, :3], p_wi + R_wi @ T_ic[:3, 3]

    def render(self, frame: int, rng: np.random.Generator) -> np.ndarray:
        cv2, c, im = self.cv2, self.c, self.im
        t0 = self.s.frame_t_imu[frame]
        rolling = c.line_delay_s > 0
        times = t0 + self.grid.rows * c.line_delay_s if rolling else np.array([t0])
        R, o = self.camera_poses(times)
        mx, my, dist = room_maps(self.room, R if rolling else R[0], o if rolling else o[0], self.grid.bearings32)
        sub = cv2.remap(self.room.atlas, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=float(im.background))
        if self.s.config.room.with_target:
            M = self.homographies(times) if rolling else self.homographies(times)[0]
            tx, ty = _texture_maps(self.grid, M)
            h, w = self.tex.image.shape
            on = (tx >= -0.5) & (tx <= w - 0.5) & (ty >= -0.5) & (ty <= h - 0.5)
            if M.ndim == 2:
                h2 = cv2.transform(self.grid.bearings32, M[2:3].astype(np.float32)).reshape(dist.shape)  # A: [0, 0, 1]
            else:
                h2 = np.einsum("rj,rwj->rw", M[:, 2].astype(np.float32), self.grid.bearings32)
            with np.errstate(divide="ignore"):
                on &= (h2 > 0) & (1.0 / np.where(h2 > 0, h2, 1.0) < dist)
            if on.any():
                tsub = cv2.remap(self.tex.image, tx, ty, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                sub = np.where(on, tsub, sub)
        return self._finish(sub, rng)


def texture_for(session: CameraSession) -> Texture:
    cfg = session.config
    ppm = cfg.target.pixels_per_m
    if ppm is None:  # a texel about the subsample's footprint at 0.7 of the nominal distance
        fx = float(max(c.intrinsics[0] for c in session.cameras))
        ppm = min(fx * cfg.image.supersample / (0.7 * cfg.target.distance_m), 8000.0)
    return make_texture(session.layout, ppm, cfg.image.black, cfg.image.white)


def renderer_for(session: CameraSession, cam: int, texture: Texture, room: Room | None = None) -> Renderer:
    """The renderer of the session's scene (``target``: :class:`Renderer`, ``room``: :class:`RoomRenderer`)."""
    if session.config.scene == "room":
        return RoomRenderer(session, cam, texture, room if room is not None else room_for(session))
    return Renderer(session, cam, texture)


def render_frames(session: CameraSession, cam: int, frames: Sequence[int] | None = None,
                  texture: Texture | None = None) -> list[np.ndarray]:
    """Rendered frames (uint8) of camera ``cam`` in memory (the tests' entry point)."""
    texture = texture or texture_for(session)
    r = renderer_for(session, cam, texture)
    frames = range(len(session.frame_ns)) if frames is None else frames
    return [r.render(k, _frame_rng(session, cam, k)) for k in frames]


def _frame_rng(session: CameraSession, cam: int, frame: int) -> np.random.Generator:
    """Each frame's noise from its own stream: the same whatever the threads' order."""
    return np.random.default_rng(np.random.SeedSequence([session.config.seed, 7, cam, frame]))


# -- writing ----------------------------------------------------------------------------------------


def _floats(x) -> list[float]:
    return [float(v) + 0.0 for v in np.asarray(x, dtype=np.float64).reshape(-1)]


def _matrix(T: np.ndarray) -> list[list[float]]:
    return [_floats(row) for row in np.where(np.abs(T) < 1e-15, 0.0, T)]


EUROC_MODEL = {"pinhole": ("pinhole", "none"), "radtan": ("pinhole", "radial-tangential"),
               "equidistant": ("pinhole", "equidistant"), "double_sphere": ("ds", "none")}


def _camera_sensor_yaml(cam: SimCamera, rate_hz: float) -> str:
    """EuRoC's cam sensor.yaml: T_BS = T_imu_cam (body = the IMU); Kalibr's ds order for double sphere."""
    T = inverse(cam.T_cam_imu)
    camera_model, dist_model = EUROC_MODEL[cam.model]
    k = cam.intrinsics
    intr = _floats(k[:4]) if cam.model != "double_sphere" else _floats([k[4], k[5], *k[:4]])
    dist = _floats(k[4:]) if cam.model in ("radtan", "equidistant") else []
    rows = [", ".join(repr(v) for v in _floats(T[r])) for r in range(4)]
    data = (",\n         ").join(rows)
    return (f"%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\n"
            f"comment: calibgraph simulate camera {cam.name} (truth)\n\n"
            f"# Sensor extrinsics wrt. the body-frame (the IMU): T_BS = T_imu_cam.\nT_BS:\n  cols: 4\n  rows: 4\n"
            f"  data: [{data}]\n\n# Camera specific definitions.\nrate_hz: {rate_hz:g}\n"
            f"resolution: [{cam.width}, {cam.height}]\ncamera_model: {camera_model}\n"
            f"intrinsics: [{', '.join(repr(v) for v in intr)}]"
            f"{'  #xi, alpha, fu, fv, cu, cv' if cam.model == 'double_sphere' else '  #fu, fv, cu, cv'}\n"
            f"distortion_model: {dist_model}\ndistortion_coefficients: [{', '.join(repr(v) for v in dist)}]\n\n")


def _imu_sensor_yaml(imu: ImuSimConfig) -> str:
    return ("%YAML:1.0\n#Default imu sensor yaml file\nsensor_type: imu\ncomment: calibgraph simulate camera IMU\n\n"
            "# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n"
            "  data: [1.0, 0.0, 0.0, 0.0,\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n"
            f"         0.0, 0.0, 0.0, 1.0]\nrate_hz: {imu.rate_hz:g}\n\n"
            "# inertial sensor noise model parameters (static)\n"
            f"gyroscope_noise_density: {imu.gyro_noise_density!r}     # [ rad / s / sqrt(Hz) ]\n"
            f"gyroscope_random_walk: {imu.gyro_random_walk!r}       # [ rad / s^2 / sqrt(Hz) ]\n"
            f"accelerometer_noise_density: {imu.accel_noise_density!r}  # [ m / s^2 / sqrt(Hz) ]\n"
            f"accelerometer_random_walk: {imu.accel_random_walk!r}  # [ m / s^3 / sqrt(Hz) ]\n\n")


def kalibr_target(c: TargetSimConfig) -> dict:
    if c.kind == "chessboard":
        return {"target_type": "checkerboard", "targetCols": c.cols, "targetRows": c.rows,
                "rowSpacingMeters": c.square_m, "colSpacingMeters": c.square_m}
    return {"target_type": "aprilgrid", "tagCols": c.cols, "tagRows": c.rows, "tagSize": c.tag_m,
            "tagSpacing": c.spacing}


def kalibr_camchain(s: CameraSession) -> dict:
    """The truth as Kalibr's camchain-imucam.yaml."""
    out = {}
    for i, cam in enumerate(s.cameras):
        kalibr_model = {"pinhole": "pinhole", "radtan": "pinhole", "equidistant": "pinhole",
                        "double_sphere": "ds"}[cam.model]
        k = cam.intrinsics
        entry = {
            "camera_model": kalibr_model,
            "intrinsics": _floats(k[:4]) if cam.model != "double_sphere" else _floats([k[4], k[5], *k[:4]]),
            "distortion_model": {"pinhole": "none", "radtan": "radtan", "equidistant": "equidistant",
                                 "double_sphere": "none"}[cam.model],
            "distortion_coeffs": _floats(k[4:]) if cam.model in ("radtan", "equidistant") else [],
            "resolution": [cam.width, cam.height],
            "T_cam_imu": _matrix(cam.T_cam_imu),
            "timeshift_cam_imu": s.config.time_offset_s,
            "rostopic": f"/{cam.name}/image_raw",
        }
        if cam.line_delay_s > 0:
            entry["line_delay"] = cam.line_delay_s
        if i > 0:
            entry["T_cn_cnm1"] = _matrix(cam.T_cam_imu @ inverse(s.cameras[i - 1].T_cam_imu))
        out[cam.name] = entry
    return out


def motion_stats(s: CameraSession) -> dict:
    t = np.linspace(0, s.imu_t[-1], int(s.imu_t[-1] * 200) + 1)
    om, f, v = s.path.imu(t)
    a_b = f + np.einsum("tji,j->ti", s.path.pose(t)[0], np.array([0, 0, s.config.gravity]))  # R^T a_w
    return {"gyro_peak_rad_s": _floats(np.abs(om).max(axis=0)), "gyro_rms_rad_s": _floats(np.sqrt((om ** 2).mean(0))),
            "rate_peak_norm_rad_s": float(np.linalg.norm(om, axis=1).max()),
            "accel_peak_m_s2": _floats(np.abs(a_b).max(axis=0)), "accel_rms_m_s2": _floats(np.sqrt((a_b ** 2).mean(0))),
            "speed_peak_m_s": float(np.linalg.norm(v, axis=1).max()),
            "note": "body-frame IMU rate and kinematic acceleration R^T a_w (gravity excluded), per axis"}


CONVENTIONS = {
    "frames": "world NED (gravity +z), IMU = body FRD, cameras optical (x right, y down, z forward), target "
              "frame z = 0 plane (layout in target)",
    "transforms": "T_a_b maps points of frame b into frame a: p_a = R_a_b p_b + t_a_b; T_cam_imu: IMU -> camera "
                  "(Kalibr T_cam_imu), EuRoC sensor.yaml T_BS = T_imu_cam, T_cam1_cam0: cam0 -> cam1 (Kalibr "
                  "T_cn_cnm1), T_world_target: target -> world",
    "time": "truth time = IMU clock, s since start_ns; image stamped t_cam (camera clock, data.csv) was exposed "
            "at t_imu = t_cam + time_offset_s (Kalibr timeshift_cam_imu); rolling shutter: row r at t_imu + r "
            "line_delay_s",
    "quaternions": "Hamilton [w, x, y, z], IMU (body) to world",
    "imu": "accel = q(mean of R^T (a_w - g_w) over [t_k, t_k+1] + b_a + n_a), gyro = q(mean body rate + b_g + n_g)",
    "intrinsics": "[fx, fy, cx, cy, *distortion]; radtan k1 k2 p1 p2 [k3] (OpenCV), equidistant k1..k4 (OpenCV "
                  "fisheye), double_sphere xi alpha; pixel centres at integer coordinates",
}


def truth_yaml(s: CameraSession, texture: Texture, frames_visible: dict) -> dict:
    cfg = s.config
    lay = s.layout
    cams = []
    for i, cam in enumerate(s.cameras):
        k = cam.intrinsics
        entry = {"name": cam.name, "model": cam.model, "width": cam.width, "height": cam.height,
                 "intrinsics": _floats(k), "fx": float(k[0]), "fy": float(k[1]), "cx": float(k[2]),
                 "cy": float(k[3]), "distortion": _floats(k[4:]), "rate_hz": cfg.camera.rate_hz,
                 "line_delay_s": cam.line_delay_s, "T_cam_imu": _matrix(cam.T_cam_imu),
                 "T_imu_cam": _matrix(inverse(cam.T_cam_imu)), "frames": int(len(s.frame_ns)),
                 **frames_visible.get(i, {})}
        if i > 0:
            entry["T_cam_cam0"] = _matrix(cam.T_cam_imu @ inverse(s.cameras[0].T_cam_imu))
        cams.append(entry)
    tc = cfg.target
    target = {"kind": tc.kind, "cols": tc.cols, "rows": tc.rows, "points": int(len(lay.points)),
              "T_world_target": _matrix(s.T_w_target), "extent_m": _floats(lay.extent),
              "print_faces": "+z" if lay.y_up else "-z", "texture_pixels_per_m": texture.pixels_per_m,
              "kalibr": kalibr_target(tc)}
    if tc.kind == "chessboard":
        target.update(square_m=tc.square_m,
                      layout="inner corner (i, j) at (j square_m, i square_m, 0), id i cols + j")
    else:
        target.update(tag_m=tc.tag_m, spacing=tc.spacing, gap_m=tc.spacing * tc.tag_m, border_bits=tc.border_bits,
                      dictionary="DICT_APRILTAG_36h11", corner_squares=tc.corner_squares,
                      layout="tag (i, j) id i cols + j at (j (s + g), i (s + g)); corner id 4 id + k, k = 0..3 at "
                             "(0, 0), (s, 0), (s, s), (0, s) from it; print y up, tag upright (marker image row 0 "
                             "at y = s): OpenCV aruco corners [0, 1, 2, 3] of a tag = k [3, 2, 1, 0]")
    imu = cfg.imu
    return {
        "simulate": "camera",
        "seed": cfg.seed,
        "conventions": CONVENTIONS,
        "start_ns": cfg.start_ns,
        "duration_s": float(s.imu_t[-1]),
        "gravity": cfg.gravity,
        "time_offset_s": cfg.time_offset_s,
        "T_cam_imu": _matrix(s.cameras[0].T_cam_imu),
        "T_cam1_cam0": _matrix(s.T_cam1_cam0) if s.T_cam1_cam0 is not None else None,
        "cameras": cams,
        "target": target,
        "imu": {"rate_hz": imu.rate_hz, "samples": int(len(s.imu_t)), "sample": imu.sample,
                "accel_noise_density": imu.accel_noise_density, "gyro_noise_density": imu.gyro_noise_density,
                "accel_random_walk": imu.accel_random_walk, "gyro_random_walk": imu.gyro_random_walk,
                "accel_noise_sigma_per_sample": imu.accel_noise_density * math.sqrt(imu.rate_hz),
                "gyro_noise_sigma_per_sample": imu.gyro_noise_density * math.sqrt(imu.rate_hz),
                "accel_lsb": imu.accel_lsb, "gyro_lsb": imu.gyro_lsb,
                "accel_bias_start": _floats(s.accel_bias[0]), "gyro_bias_start": _floats(s.gyro_bias[0]),
                "accel_bias_end": _floats(s.accel_bias[-1]), "gyro_bias_end": _floats(s.gyro_bias[-1]),
                "accel_bias_mean": _floats(s.accel_bias.mean(axis=0)),
                "gyro_bias_mean": _floats(s.gyro_bias.mean(axis=0)), "per_sample": "truth_imu.csv"},
        "motion": motion_stats(s),
        "files": {"truth_imu.csv": "per IMU sample: ns, t, IMU position (NED), velocity, quaternion wxyz body to "
                                   "world, accel bias, gyro bias (the values the sample carries)",
                  "truth_frames.csv": "per frame: camera-clock ns, t_cam, t_imu (exposure of row 0), T_cam0_target "
                                      "(quaternion wxyz target to cam0, translation), corners in cam0 [and cam1]",
                  "camchain-imucam.yaml": "the truth as Kalibr writes it", "target.yaml": "Kalibr target file"},
        "config": cfg.model_dump(mode="json"),
    }


def _write_imu(path: Path, s: CameraSession) -> None:
    ns = s.config.start_ns + np.round(s.imu_t * 1e9).astype(np.int64)
    with open(path, "w", newline="", encoding="utf-8") as h:
        h.write("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n")
        for k in range(len(ns)):
            h.write(f"{int(ns[k])}," + ",".join(f"{float(x):.10g}" for x in (*s.gyro[k], *s.accel[k])) + "\n")


def _write_truth_imu(path: Path, s: CameraSession) -> None:
    ns = s.config.start_ns + np.round(s.imu_t * 1e9).astype(np.int64)
    R, p = s.path.pose(s.imu_t)
    _, _, v = s.path.imu(s.imu_t)
    q = matrix_to_quat(R)
    with open(path, "w", newline="", encoding="utf-8") as h:
        h.write("timestamp_ns,t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,bax,bay,baz,bgx,bgy,bgz\n")
        w = csv.writer(h)
        for k in range(len(ns)):
            w.writerow([int(ns[k]), f"{s.imu_t[k]:.9f}", *(f"{x:.9f}" for x in p[k]), *(f"{x:.9f}" for x in v[k]),
                        *(f"{x:.12f}" for x in q[k]), *(f"{x:.9g}" for x in s.accel_bias[k]),
                        *(f"{x:.9g}" for x in s.gyro_bias[k])])


def _write_truth_frames(path: Path, s: CameraSession, visible: list[np.ndarray]) -> None:
    R, t = s.T_cam_target(0, s.frame_t_imu)
    q = matrix_to_quat(R)
    names = [f"corners_{c.name}" for c in s.cameras]
    with open(path, "w", newline="", encoding="utf-8") as h:
        h.write("timestamp_ns,t_cam,t_imu,qw,qx,qy,qz,tx,ty,tz," + ",".join(names) + "\n")
        w = csv.writer(h)
        for k in range(len(s.frame_ns)):
            w.writerow([int(s.frame_ns[k]), f"{(s.frame_ns[k] - s.config.start_ns) * 1e-9:.9f}",
                        f"{s.frame_t_imu[k]:.9f}", *(f"{x:.12f}" for x in q[k]), *(f"{x:.9f}" for x in t[k]),
                        *(int(v[k]) for v in visible)])


def write_session(out_dir: Path, s: CameraSession, *, log=None) -> tuple[list[Path], dict]:
    """Write the EuRoC folder and the truth into ``out_dir`` (an existing, empty folder). Returns the
    top-level paths written and timings."""
    import cv2

    cfg = s.config
    timings: dict = {}
    t_start = time.perf_counter()
    texture = texture_for(s)
    room = room_for(s) if cfg.scene == "room" else None
    timings["texture_s"] = time.perf_counter() - t_start
    mav = out_dir / "mav0"
    threads = cfg.threads or min(4, os.cpu_count() or 1)
    visible: list[np.ndarray] = []
    frames_visible: dict = {}
    for i, cam in enumerate(s.cameras):
        folder = mav / cam.name / "data"
        folder.mkdir(parents=True)
        t0 = time.perf_counter()
        r = renderer_for(s, i, texture, room)
        timings[f"{cam.name}_rays_s"] = time.perf_counter() - t0
        params = [cv2.IMWRITE_PNG_COMPRESSION, cfg.image.png_compression]

        def one(k: int, r=r, folder=folder, i=i) -> None:
            img = r.render(k, _frame_rng(s, i, k))
            if not cv2.imwrite(str(folder / f"{int(s.frame_ns[k])}.png"), img, params):
                raise OSError(f"cannot write {folder / f'{int(s.frame_ns[k])}.png'}")

        t0 = time.perf_counter()
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(one, range(len(s.frame_ns))))
        timings[f"{cam.name}_render_s"] = time.perf_counter() - t0
        with open(mav / cam.name / "data.csv", "w", encoding="utf-8") as h:
            h.write("#timestamp [ns],filename\n")
            for ns in s.frame_ns:
                h.write(f"{int(ns)},{int(ns)}.png\n")
        (mav / cam.name / "sensor.yaml").write_text(_camera_sensor_yaml(cam, cfg.camera.rate_hz), encoding="utf-8")
        counts = np.array([int(s.corners(i, k)[1].sum()) for k in range(len(s.frame_ns))])
        if cfg.scene == "room" and not cfg.room.with_target:
            counts[:] = 0  # no target in this room
        visible.append(counts)
        M = len(s.layout.points)
        frames_visible[i] = {"frames_all_corners_in_image": int(np.sum(counts == M)),
                             "frames_no_corner_in_image": int(np.sum(counts == 0))}
    (mav / "imu0").mkdir(parents=True)
    _write_imu(mav / "imu0" / "data.csv", s)
    (mav / "imu0" / "sensor.yaml").write_text(_imu_sensor_yaml(cfg.imu), encoding="utf-8")
    (mav / "body.yaml").write_text("%YAML:1.0\ncomment: calibgraph simulate camera (body = imu0)\n", encoding="utf-8")
    _write_truth_imu(out_dir / "truth_imu.csv", s)
    _write_truth_frames(out_dir / "truth_frames.csv", s, visible)
    (out_dir / "target.yaml").write_text(dump_yaml(kalibr_target(cfg.target)), encoding="utf-8")
    (out_dir / "camchain-imucam.yaml").write_text(dump_yaml(kalibr_camchain(s)), encoding="utf-8")
    truth = truth_yaml(s, texture, frames_visible)
    if room is not None:
        truth["scene"] = {"kind": "room", "box_lo_m": _floats(room.lo), "box_hi_m": _floats(room.hi),
                          "with_target": cfg.room.with_target, "texture_pixels_per_m": room.pixels_per_m,
                          "note": "an axis-aligned box in the world (NED), textured faces; truth_imu.csv and "
                                  "T_cam_imu give every camera pose in it"}
    timings["total_s"] = time.perf_counter() - t_start
    truth["render"] = {k: round(v, 3) for k, v in timings.items()}
    (out_dir / "truth.yaml").write_text(dump_yaml(truth), encoding="utf-8")
    names = ["mav0", "target.yaml", "camchain-imucam.yaml", "truth_imu.csv", "truth_frames.csv", "truth.yaml"]
    return [out_dir / n for n in names], timings


def load_config(spec: str | Path = ALIAS, overrides: Sequence[str] = ()) -> CameraSimulateConfig:
    spec = ALIAS if str(spec) == "camera" and not Path(spec).is_file() else spec
    raw, source = load_raw(spec, list(overrides))
    return validate(CameraSimulateConfig, raw, str(source), overrides)  # type: ignore[return-value]


def simulate_camera_from_config(spec: str | Path | dict | CameraSimulateConfig, out: Path,
                                overrides: Sequence[str] = ()) -> list[Path]:
    """Simulate and write the session into the folder ``out`` atomically (``truth.yaml`` marks it)."""
    if isinstance(spec, CameraSimulateConfig):
        cfg = spec
    elif isinstance(spec, dict):
        cfg = CameraSimulateConfig.model_validate(spec)
    else:
        cfg = load_config(spec, overrides)
    session = simulate_camera(cfg)
    with atomic_directory(out, marker="truth.yaml") as tmp:
        files, _ = write_session(tmp, session)
    return [Path(out) / f.name for f in files]


def next_commands(out: Path) -> list[str]:
    """The `calibgraph run` commands for a session written into ``out``: the intrinsics (camera), then
    the camera-IMU extrinsics and time offset from them (camera_imu)."""
    import yaml

    out = Path(out)
    truth = yaml.safe_load((out / "truth.yaml").read_text(encoding="utf-8"))
    scene = truth.get("scene") or {}
    if scene.get("kind") == "room" and not scene.get("with_target"):  # no target: intrinsics by structure from motion
        return [f"calibgraph run camera --input {out / 'mav0'} --set target.type=none "
                f"--set camera.model={truth['cameras'][0]['model']} --out {out}-camera"]
    common = f"--input {out / 'mav0'} --set target.kalibr_yaml={out / 'target.yaml'}"
    return [f"calibgraph run camera {common} --set camera.model={truth['cameras'][0]['model']} --out {out}-camera",
            f"calibgraph run camera_imu {common} --prior camera={out}-camera/calibration.yaml --out {out}-camera_imu"]


__all__ = ["next_commands", "CameraSimulateConfig", "CameraSession", "SimCamera", "RigPath", "TargetLayout", "Texture", "project",
           "unproject", "so3_exp", "so3_log", "so3_right_jacobian", "target_layout", "make_texture", "texture_for",
           "render_frames", "renderer_for", "Room", "RoomRenderer", "room_for", "room_maps", "simulate_camera", "simulate_camera_from_config", "write_session", "load_config",
           "kalibr_camchain", "kalibr_target", "truth_yaml", "START_NS", "MODELS"]
