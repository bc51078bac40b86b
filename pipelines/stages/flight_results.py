"""What the flight graph found, as files: ``calibration.yaml``'s ``flight`` section,
``states.csv`` and ``states_sigma.csv`` (one row per keyframe), ``trajectory.tum``."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, G, V, X

from calibgraph.pipelines.stages.flight_data import FlightData, interp_rows
from calibgraph.pipelines.stages.flight_graph import LEVER, ODOM_ROT, OFFSET, FlightSolution

STATE_COLUMNS = ("t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,bax,bay,baz,bgx,bgy,bgz,gps_bn,gps_be,gps_bd").split(",")


@dataclass
class States:
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    q: np.ndarray  # w, x, y, z body -> NED
    ba: np.ndarray
    bg: np.ndarray
    gps_bias: np.ndarray
    sigma: np.ndarray  # (K, 19): the 1-sigma of each column after t

    def table(self) -> np.ndarray:
        return np.column_stack([self.t, self.p, self.v, self.q, self.ba, self.bg, self.gps_bias])


def _quat_sigma(q: np.ndarray, cov_rot: np.ndarray) -> np.ndarray:
    """1-sigma of q's components for a body-frame rotation error of covariance ``cov_rot``:
    q' = q ⊗ [1, δθ/2], so dq/dδθ = ½ [[-x, -y, -z], [w, -z, y], [z, w, -x], [-y, x, w]]."""
    w, x, y, z = q
    J = 0.5 * np.array([[-x, -y, -z], [w, -z, y], [z, w, -x], [-y, x, w]])
    return np.sqrt(np.clip(np.diag(J @ cov_rot @ J.T), 0, None))


def states(sol: FlightSolution, data: FlightData, *, with_sigma: bool = True) -> States:
    values, cov = sol.result.values, sol.covariances
    kt = sol.keyframes
    n = len(kt)
    p, v, q = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
    ba, bg = np.empty((n, 3)), np.empty((n, 3))
    sigma = np.full((n, 19), np.nan)
    for k in range(n):
        pose = values.atPose3(X(k))
        R = pose.rotation().matrix()
        p[k] = pose.translation()
        v[k] = values.atVector(V(k))
        quat = pose.rotation().toQuaternion()
        q[k] = [quat.w(), quat.x(), quat.y(), quat.z()]
        if q[k, 0] < 0:
            q[k] = -q[k]
        bias = values.atConstantBias(B(k))
        ba[k], bg[k] = bias.accelerometer(), bias.gyroscope()
        if with_sigma:
            cx = cov.of(X(k))
            sigma[k, 0:3] = np.sqrt(np.clip(np.diag(R @ cx[3:, 3:] @ R.T), 0, None))
            sigma[k, 3:6] = cov.sigma(V(k))
            sigma[k, 6:10] = _quat_sigma(q[k], cx[:3, :3])
            sigma[k, 10:16] = cov.sigma(B(k))
    gb = np.zeros((n, 3))
    if values.exists(G(1)):
        m = len(data.gps_t)
        fix_bias = np.array([np.zeros(3)] + [values.atVector(G(j)) for j in range(1, m)])
        fix_sigma = np.array([np.zeros(3)] + [cov.sigma(G(j)) for j in range(1, m)]) if with_sigma else None
        gb = interp_rows(kt, data.gps_t, fix_bias)
        if with_sigma:
            sigma[:, 16:] = interp_rows(kt, data.gps_t, fix_sigma)
    else:
        sigma[:, 16:] = 0.0
    return States(kt, p, v, q, ba, bg, gb, sigma)


def write_states(out, st: States) -> None:
    header = ",".join(STATE_COLUMNS)
    fmt = ["%.6f"] + ["%.9g"] * 19
    np.savetxt(out / "states.csv", st.table(), delimiter=",", header=header, comments="", fmt=fmt)
    np.savetxt(out / "states_sigma.csv", np.column_stack([st.t, st.sigma]), delimiter=",", header=header,
               comments="", fmt=fmt)
    tum = np.column_stack([st.t, st.p, st.q[:, 1:], st.q[:, :1]])
    np.savetxt(out / "trajectory.tum", tum, fmt=["%.6f"] + ["%.9g"] * 7,
               header="t x y z qx qy qz qw  (NED metres from the origin in calibration.yaml; body FRD to NED)")


def residuals(sol: FlightSolution, group: str) -> dict:
    """Unwhitened residuals (m or m/s, NED) and whitened squared norms of a factor group at the
    solution, computed once per group (the results and the report both read them). Components a
    receiver did not give carry a huge sigma and count neither in ``chi2`` nor in ``dof``."""
    if group not in sol.residuals:
        raw, sigmas = sol.graph.residuals(group, sol.result.values)
        if raw.size == 0:
            sol.residuals[group] = {}
        else:
            given = sigmas < 1e3
            chi2 = np.where(given, (raw / sigmas) ** 2, 0.0).sum(axis=1)
            sol.residuals[group] = {"raw": raw, "chi2": chi2, "dof": given.sum(axis=1), "given": given}
    return sol.residuals[group]


def reference_overlap(st: States, data: FlightData):
    """The autopilot's own track (``reference``: px, py, pz NED in its own local frame) where it is
    finite, and where the keyframes lie within it: ``(t, p, inside, p at the inside keyframes)``,
    or None when they hardly overlap."""
    ref = data.reference
    if ref is None or ref.count < 5 or ref.values.shape[1] < 3:
        return None
    ok = np.isfinite(ref.values[:, :3]).all(axis=1)
    rt, rp = ref.t[ok], ref.values[ok, :3]
    if len(rt) < 5:
        return None
    inside = (st.t >= rt[0]) & (st.t <= rt[-1])
    if inside.sum() < 5:
        return None
    return rt, rp, inside, interp_rows(st.t[inside], rt, rp)


def reference_comparison(st: States, data: FlightData) -> dict | None:
    """The track against the autopilot's own estimate, after removing the mean offset between
    the two local frames."""
    overlap = reference_overlap(st, data)
    if overlap is None:
        return None
    _, _, inside, theirs = overlap
    diff = st.p[inside] - theirs
    diff -= diff.mean(axis=0)
    horizontal = np.hypot(diff[:, 0], diff[:, 1])
    return {
        "source": data.reference.source,
        "keyframes_compared": int(inside.sum()),
        "horizontal_rms_m": float(np.sqrt(np.mean(horizontal ** 2))),
        "horizontal_max_m": float(horizontal.max()),
        "vertical_rms_m": float(np.sqrt(np.mean(diff[:, 2] ** 2))),
        "vertical_max_m": float(np.abs(diff[:, 2]).max()),
        "note": "after removing the mean offset between the two local frames",
    }


def flight_section(sol: FlightSolution, data: FlightData, st: States, start, cfg) -> dict:
    values, cov = sol.result.values, sol.covariances
    gps_res = residuals(sol, "gps")
    raw = gps_res["raw"]
    axes = np.array(sol.free.lever_axes if sol.free.lever_arm else (False, False, False))
    lever = values.atVector(LEVER) if sol.free.lever_arm else np.asarray(cfg.gps.lever_arm.prior, float)
    lever_sigma = np.where(axes, cov.sigma(LEVER) if sol.free.lever_arm else 0.0, cfg.gps.lever_arm.prior_sigma_m)
    offset = float(values.atVector(OFFSET)[0]) if sol.free.time_offset else cfg.gps.time_offset.prior_s
    offset_sigma = float(cov.sigma(OFFSET)[0]) if sol.free.time_offset else cfg.gps.time_offset.prior_sigma_s
    inlier = gps_res["chi2"] < 16.27  # chi-square 3 dof, 0.999
    gps = {
        "lever_arm": [float(x) for x in lever],
        "lever_arm_sigma": [float(x) for x in lever_sigma],
        "lever_arm_estimated": [bool(a) for a in axes],
        "time_offset_s": offset,
        "time_offset_sigma_s": offset_sigma,
        "time_offset_estimated": sol.free.time_offset,
        "bias_start": [float(x) for x in st.gps_bias[0]],
        "bias_end": [float(x) for x in st.gps_bias[-1]],
        "bias_end_sigma": [float(x) for x in st.sigma[-1, 16:19]],
        "bias_note": "the receiver bias is zero at the first fix by definition (the track is in the receiver's "
                     "frame there); bias_end is how far it wandered",
        "residual_rms_m": [float(x) for x in np.sqrt(np.mean(raw[inlier] ** 2, axis=0))],
        "fixes": int(len(data.gps_t)),
        "outliers": int((~inlier).sum()),
        "normalised_chi2_per_dof": float(gps_res["chi2"][inlier].sum() / max(gps_res["dof"][inlier].sum(), 1)),
        "stream": data.streams.get("gps"),
    }
    for name, why in sol.held.items():
        gps[f"{name}_note"] = why
    vel = residuals(sol, "gps_velocity")
    if vel:
        given = vel["given"]
        gps["velocity_residual_rms_m_s"] = [float(np.sqrt(np.mean(vel["raw"][given[:, i], i] ** 2)))
                                            if given[:, i].any() else None for i in range(3)]
        gps["velocity_stream"] = data.streams.get("gps_vel")
    imu = {
        "accel_bias_start": [float(x) for x in st.ba[0]],
        "accel_bias_sigma": [float(x) for x in st.sigma[0, 10:13]],
        "gyro_bias_start": [float(x) for x in st.bg[0]],
        "gyro_bias_sigma": [float(x) for x in st.sigma[0, 13:16]],
        "accel_bias_end": [float(x) for x in st.ba[-1]],
        "gyro_bias_end": [float(x) for x in st.bg[-1]],
        "rate_hz": round(data.imu_rate_hz, 3),
        "calibration": data.calibration.source,
        "accel_stream": data.streams.get("accel"),
        "gyro_stream": data.streams.get("gyro"),
    }
    section = {
        "origin": data.origin.as_dict(),
        "duration_s": float(st.t[-1] - st.t[0]),
        "keyframes": int(len(st.t)),
        "gps": gps,
        "imu": imu,
        "initialisation": {"yaw_from": start.yaw_source,
                           "still": None if start.still is None else [start.still.start, start.still.end]},
        "converged": bool(sol.result.converged),
        "iterations": int(sol.result.iterations),
        "cost": {"initial": float(sol.result.initial_error), "final": float(sol.result.final_error)},
        "dropped": {k: int(v) for k, v in data.dropped.items()},
        "units": {"lever_arm": "m, body FRD", "time_offset_s": "s; a fix stamped t is the antenna at t - offset",
                  "bias_start": "m, NED", "bias_end": "m, NED", "accel_bias": "m/s^2", "gyro_bias": "rad/s", "origin": "deg, deg, m"},
    }
    odo = residuals(sol, "odometry")
    if odo:
        given = odo["given"]
        entry = {"samples": int(len(odo["raw"])),
                 "residual_rms_m_s": [float(np.sqrt(np.mean(odo["raw"][:, i] ** 2))) for i in range(3)],
                 "stream": data.streams.get("odometry")}
        if values.exists(ODOM_ROT):
            A = values.atRot3(ODOM_ROT)
            entry["R_body_odom"] = [[float(x) for x in row] for row in A.matrix()]
            entry["R_body_odom_rpy_deg"] = [float(x) for x in np.degrees(A.rpy())]
            entry["R_sigma_deg"] = [float(x) for x in np.degrees(cov.sigma(ODOM_ROT))]
            entry["R_note"] = ("sigma about the odometer's own axes (roll, pitch, yaw); roll and pitch come mostly "
                               "from gravity (the vehicle about level), the yaw from the accelerations and turns")
        elif start.R_body_odom is not None:
            entry["R_body_odom"] = [[float(x) for x in row] for row in start.R_body_odom]
        section["odometry"] = entry
    ref = reference_comparison(st, data)
    if ref is not None:
        section["reference"] = ref
    return section
