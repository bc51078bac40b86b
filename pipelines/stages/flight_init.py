"""Start values of the flight graph, from the data alone (no user guess).

- Roll and pitch from the first still period (the accelerometer measures ``-R^T g`` there), the
  gyroscope bias from its mean rate there.
- The attitude in between by integrating the gyroscope (RK4, :func:`calibgraph._core.integrate_attitude`).
- Yaw, and the slow drift of that integration, from the GPS: over each second the mean specific
  force turned into the world, ``mean(R f)``, equals the change of velocity minus gravity,
  ``Δv - g``; in windows where the vehicle accelerates horizontally, the rotation that best maps
  one onto the other (Wahba's problem, by SVD) corrects the integrated attitude. Without such
  windows the log's own attitude estimate gives the yaw, else the error names what is missing.
- Positions from the fixes, velocities from the GPS velocity or differences of the fixes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibgraph import _core
from calibgraph.errors import ObservabilityError
from calibgraph.rotation import exp_so3, log_so3, quat_to_matrix
from calibgraph.triad import TriadModel
from calibgraph.pipelines.stages.flight_data import FlightData, interp_rows, interval_mean

_GENERAL = TriadModel("general")
MIN_HORIZONTAL_ACCEL = 0.15  # m/s^2 RMS over a window: enough to align the yaw to a few degrees


@dataclass
class StillPeriod:
    start: float
    end: float
    accel_mean: np.ndarray
    gyro_mean: np.ndarray


@dataclass
class Start:
    keyframes: np.ndarray  # times (s)
    R: np.ndarray  # (K, 3, 3) body -> NED
    p: np.ndarray  # (K, 3)
    v: np.ndarray  # (K, 3)
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    still: StillPeriod | None
    yaw_source: str
    fix_keyframe: np.ndarray  # keyframe index of each GPS fix
    notes: list[str]
    R_body_odom: np.ndarray | None = None  # the odometer's frame into the body's, from the data


def find_still(data: FlightData, *, window_s: float, accel_std: float, gyro_std: float,
               min_duration_s: float) -> StillPeriod | None:
    """The first period of at least ``min_duration_s`` in which every window of ``window_s`` has
    per-axis standard deviations under the thresholds."""
    t, a, w = data.t, data.accel, data.gyro
    edges = np.arange(t[0], t[-1], window_s)
    idx = np.searchsorted(t, edges)
    still = []
    for i0, i1 in zip(idx[:-1], idx[1:]):
        if i1 - i0 < 2:
            still.append(False)
            continue
        still.append(bool(a[i0:i1].std(axis=0).max() < accel_std and w[i0:i1].std(axis=0).max() < gyro_std))
    run_start = None
    for k, s in enumerate(still + [False]):
        if s and run_start is None:
            run_start = k
        if not s and run_start is not None:
            if (k - run_start) * window_s >= min_duration_s:
                lo, hi = idx[run_start], idx[k]
                return StillPeriod(float(t[lo]), float(t[hi - 1]), a[lo:hi].mean(axis=0), w[lo:hi].mean(axis=0))
            run_start = None
    return None


def level_rotation(f_mean: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """Body -> NED rotation whose roll and pitch make the still specific force ``f_mean`` point up
    (``f = R^T [0, 0, -g]``), with the given yaw."""
    ax, ay, az = -f_mean / np.linalg.norm(f_mean)  # gravity's direction in the body frame
    roll = np.arctan2(ay, az)
    pitch = np.arctan2(-ax, np.hypot(ay, az))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def integrate_gyro(data: FlightData, bias: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation of each IMU sample's body into the first sample's body."""
    theta = _GENERAL.identity().copy()
    theta[-3:] = bias
    q = _core.integrate_attitude(np.ascontiguousarray(data.t), np.ascontiguousarray(data.gyro),
                                 np.ascontiguousarray(theta), _GENERAL.basis)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def gps_velocity_at(data: FlightData, t: np.ndarray) -> np.ndarray:
    """NED velocity at times ``t``: the receiver's where it gives it, else differences of the fixes."""
    if data.gps_vel is not None and len(data.gps_vel_t) >= 2 and np.isfinite(data.gps_vel[:, 2]).all():
        return interp_rows(t, data.gps_vel_t, data.gps_vel)
    gt, p = data.gps_t, data.gps_ned
    v = np.gradient(p, gt, axis=0) if len(gt) > 2 else np.zeros_like(p)
    if data.gps_vel is not None and len(data.gps_vel_t) >= 2:  # horizontal from the receiver, vertical here
        for i in range(2):
            v[:, i] = np.interp(gt, data.gps_vel_t, data.gps_vel[:, i])
    return interp_rows(t, gt, v)


def _wahba(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The rotation C minimising sum |a_j - C u_j|^2."""
    U, _, Vt = np.linalg.svd(a.T @ u)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _euler_zyx(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1),
    ], 1)


def log_attitude_at(stream, t: np.ndarray, frame: str) -> np.ndarray:
    """(K, 3, 3) body FRD -> NED from a logged attitude (roll, pitch, yaw ZYX; for ROS's FLU body
    in ENU, turned into FRD in NED), nearest sample to each time."""
    ok = np.isfinite(stream.values[:, :3]).all(axis=1)
    ts, rpy = stream.t[ok], stream.values[ok, :3]
    idx = np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)
    idx = np.where(np.abs(ts[idx - 1] - t) < np.abs(ts[idx] - t), idx - 1, idx)
    R = _euler_zyx(rpy[idx, 0], rpy[idx, 1], rpy[idx, 2])
    if frame == "FLU":
        R = np.einsum("ij,njk,kl->nil", ENU_TO_NED, R, np.diag([1.0, -1.0, -1.0]))
    return R


def keyframe_times(data: FlightData, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Keyframes at every GPS fix, plus a regular grid at ``rate_hz`` where fixes are sparser;
    returns the times and each fix's keyframe index."""
    t0, t1 = data.gps_t[0], data.gps_t[-1]
    grid = np.arange(t0, t1, 1.0 / rate_hz)
    near = np.searchsorted(data.gps_t, grid)
    lo = np.abs(grid - data.gps_t[np.clip(near - 1, 0, None)])
    hi = np.abs(grid - data.gps_t[np.clip(near, None, len(data.gps_t) - 1)])
    extra = grid[np.minimum(lo, hi) > 0.5 / rate_hz]
    times = np.unique(np.r_[data.gps_t, extra])
    return times, np.searchsorted(times, data.gps_t)


def initialise(data: FlightData, *, rate_hz: float, still_cfg, attitude_stream=None, frame: str = "FRD") -> Start:
    start = _initialise(data, rate_hz=rate_hz, still_cfg=still_cfg, attitude_stream=attitude_stream, frame=frame)
    if data.odom_t is not None and len(data.odom_t) >= 10:
        start.R_body_odom = odometer_rotation(data, start)
        rpy = np.degrees(_rpy(start.R_body_odom))
        start.notes.append("odometer frame into the body's, from the data: roll, pitch, yaw "
                           f"{rpy[0]:.1f}, {rpy[1]:.1f}, {rpy[2]:.1f} deg")
    return start


def _rpy(R: np.ndarray) -> np.ndarray:
    return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(np.clip(R[2, 0], -1, 1)), np.arctan2(R[1, 0], R[0, 0])])


def odometer_rotation(data: FlightData, start: "Start") -> np.ndarray:
    """``A = R_body_odom`` from the IMU alone: the odometer's z axis (down) along gravity in the body
    frame, and its forward axis along the accelerations the odometer sees, ``a_o = (dv/dt, v ω_z, 0)``
    (speed changes forward, centripetal to the side), against the accelerometer's ``a_b = f + g d``
    (``d`` gravity's direction in the body; the vehicle about level). No heading source is needed,
    so a magnetometer's error does not enter."""
    t, vx = data.odom_t, data.odom_vel[:, 0]
    down = -data.accel.mean(axis=0)
    down /= np.linalg.norm(down)
    grid = np.arange(t[0] + 0.5, t[-1] - 0.5, 0.5)
    v = np.interp(grid, t, vx)
    dv = (np.interp(grid + 0.5, t, vx) - np.interp(grid - 0.5, t, vx))
    # body-frame mean acceleration over each second, and the yaw rate about gravity
    f = interval_mean(data.t, data.accel, grid - 0.5, grid + 0.5)
    yaw_rate = interval_mean(data.t, data.gyro, grid - 0.5, grid + 0.5) @ down  # about down: + turns right
    a_b = f + data.gravity * down
    a_o = np.column_stack([dv, v * yaw_rate, np.zeros_like(v)])
    strong = np.linalg.norm(a_o, axis=1) > 0.05
    if strong.sum() < 10:  # no accelerations: forward along the body velocities of the start values
        kt = start.keyframes
        z = interp_rows(kt, t, data.odom_vel)
        u = np.einsum("nji,nj->ni", start.R, start.v)
        strong = (np.linalg.norm(z, axis=1) > 0.2) & (np.linalg.norm(u, axis=1) > 0.2)
        a_b, a_o = u, z
    weight = max(float(np.sum(np.linalg.norm(a_o[strong], axis=1) ** 2)), 1.0)
    U = np.vstack([a_b[strong], np.sqrt(weight) * down[None]])
    Z = np.vstack([a_o[strong], np.sqrt(weight) * np.array([[0.0, 0.0, 1.0]])])
    return _wahba(U, Z)


def _initialise(data: FlightData, *, rate_hz: float, still_cfg, attitude_stream=None, frame: str = "FRD") -> Start:
    notes: list[str] = []
    still = find_still(data, window_s=still_cfg.window_s, accel_std=still_cfg.accel_std,
                       gyro_std=still_cfg.gyro_std, min_duration_s=still_cfg.min_duration_s)
    if still is not None:
        gyro_bias = still.gyro_mean.copy()
        f0 = still.accel_mean
        i_ref = int(np.searchsorted(data.t, still.start))
        notes.append(f"still from {still.start:.2f} to {still.end:.2f} s: roll, pitch and the gyroscope bias "
                     "start there")
    else:
        gyro_bias = np.zeros(3)
        i_ref = 0
        f0 = data.accel[: max(10, int(data.imu_rate_hz))].mean(axis=0)
        notes.append("no still period found: roll and pitch start from the first second's mean specific force, "
                     "the gyroscope bias from zero")
    R_rel = integrate_gyro(data, gyro_bias)  # body_i -> body_0
    R_rel = np.einsum("ij,njk->nik", R_rel[i_ref].T, R_rel)  # body_i -> body_ref
    R_gyro = np.einsum("ij,njk->nik", level_rotation(f0), R_rel)  # body_i -> a level frame of unknown yaw

    # mean(R f) over one-second windows against the GPS's change of velocity minus gravity
    t = data.t
    fw = np.einsum("nij,nj->ni", R_gyro, data.accel)
    half = 0.5
    centres = np.arange(data.gps_t[0] + half, data.gps_t[-1] - half, 0.5)
    g = np.array([0.0, 0.0, data.gravity])
    if len(centres) >= 4:
        u = interval_mean(t, fw, centres - half, centres + half)
        dv = (gps_velocity_at(data, centres + half) - gps_velocity_at(data, centres - half)) / (2 * half)
        a = dv - g
        horizontal = np.linalg.norm(dv[:, :2] - dv[:, :2].mean(axis=0), axis=1)
    else:
        u = a = horizontal = np.zeros((0, 3))
    window = 20.0
    corrections: list[tuple[float, np.ndarray]] = []
    for w0 in np.arange(data.gps_t[0], data.gps_t[-1], window / 2):
        sel = (centres >= w0) & (centres < w0 + window)
        if sel.sum() < 8:
            continue
        if np.sqrt(np.mean(horizontal[sel] ** 2)) < MIN_HORIZONTAL_ACCEL:
            continue
        corrections.append((w0 + window / 2, _wahba(a[sel], u[sel])))
    if corrections:
        yaw_source = f"GPS accelerations against the integrated gyroscope ({len(corrections)} windows of {window:g} s)"
        times = np.array([c[0] for c in corrections])
        rots = [c[1] for c in corrections]

        def correction(tk: float) -> np.ndarray:
            j = int(np.searchsorted(times, tk))
            if j <= 0:
                return rots[0]
            if j >= len(times):
                return rots[-1]
            s = (tk - times[j - 1]) / (times[j] - times[j - 1])
            return rots[j - 1] @ exp_so3(s * log_so3(rots[j - 1].T @ rots[j]))
    elif attitude_stream is not None and attitude_stream.count:
        R_log = log_attitude_at(attitude_stream, np.array([t[i_ref]]), frame)[0]
        yaw0 = float(np.arctan2(R_log[1, 0], R_log[0, 0]))
        R_yaw = np.array([[np.cos(yaw0), -np.sin(yaw0), 0], [np.sin(yaw0), np.cos(yaw0), 0], [0, 0, 1]])
        yaw_source = f"the log's own attitude estimate ({attitude_stream.source}); the vehicle never accelerated " \
                     "horizontally enough to align the gyroscope with the GPS"

        def correction(tk: float) -> np.ndarray:
            return R_yaw
    else:
        raise ObservabilityError(
            f"yaw cannot be initialised: the vehicle never accelerates horizontally by {MIN_HORIZONTAL_ACCEL} m/s^2 "
            "(RMS over 20 s windows), and the log has no attitude estimate; fly turns and speed changes, or log "
            "the attitude")
    kt, fix_k = keyframe_times(data, rate_hz)
    if attitude_stream is not None and attitude_stream.count >= 2 and data.imu_rate_hz < 50:
        # A logged IMU this slow integrates poorly; the autopilot's own estimate (from its full-rate
        # IMU) is the better start.
        Rk = log_attitude_at(attitude_stream, kt, frame)
        yaw_source = f"the log's own attitude estimate ({attitude_stream.source}), the IMU being logged at " \
                     f"{data.imu_rate_hz:.0f} Hz"
        p = interp_rows(kt, data.gps_t, data.gps_ned)
        return Start(kt, Rk, p, gps_velocity_at(data, kt), gyro_bias, np.zeros(3), still, yaw_source, fix_k, notes)
    Rk_gyro = np.empty((len(kt), 3, 3))
    idx = np.clip(np.searchsorted(t, kt), 1, len(t) - 1)
    for k, (tk, i) in enumerate(zip(kt, idx)):
        j = i if abs(t[i] - tk) < abs(t[i - 1] - tk) else i - 1
        Rk_gyro[k] = correction(tk) @ R_gyro[j]
    # re-orthonormalise
    U, _, Vt = np.linalg.svd(Rk_gyro)
    Rk = U @ Vt
    p = interp_rows(kt, data.gps_t, data.gps_ned)
    v = gps_velocity_at(data, kt)
    return Start(kt, Rk, p, v, gyro_bias, np.zeros(3), still, yaw_source, fix_k, notes)
