"""calibgraph run flight on simulated flights with known truth (calibgraph.simulation.flight, an
independent physical simulation: analytic path, thrust-following attitude, averaged IMU samples,
bias random walks, GPS latency, lever arm, receiver bias and outliers)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.geodesy import Origin
from calibgraph.rotation import log_so3, quat_to_matrix
from calibgraph.runner import InputSpec, run
from helpers import NO_AIDING
from calibgraph.simulation.flight import simulate_flight_from_config

# The estimator told the simulator's noise figures (as a user would from a datasheet or Allan variance).
MATCHED = ["report.plots=false", "gps.sigma_h_m=0.15", "gps.sigma_v_m=0.3", "gps.velocity_sigma=0.05"]


def _simulate(root: Path, name: str, *sets: str) -> Path:
    out = root / name
    simulate_flight_from_config("simulate_flight", out, NO_AIDING + list(sets))  # IMU + GPS (test_flight_aiding)
    return out


def _truth_states(sim: Path, ctx) -> dict:
    """Truth at the keyframes, in the estimator's local frame (its origin is the first fix)."""
    truth = yaml.safe_load((sim / "truth.yaml").read_text())
    T = np.genfromtxt(sim / "truth.csv", delimiter=",", names=True)
    st = ctx.results["flight_states"]
    at = {c: np.interp(st.t, T["t"], T[c]) for c in T.dtype.names}
    o, to = ctx.results["flight"]["origin"], truth["origin"]
    shift = Origin(to["lat_deg"], to["lon_deg"], to["h_m"]).to_ned([[o["lat_deg"], o["lon_deg"], o["h_m"]]])[0]
    p = np.column_stack([at["px"], at["py"], at["pz"]]) - shift
    q = np.column_stack([at["qw"], at["qx"], at["qy"], at["qz"]])
    return {"truth": truth, "p": p, "q": q, "ba": np.column_stack([at[c] for c in ("bax", "bay", "baz")]),
            "bg": np.column_stack([at[c] for c in ("bgx", "bgy", "bgz")]), "st": st}


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    root = tmp_path_factory.mktemp("flight")
    sim = _simulate(root, "sim", "seed=11", "duration_s=180")
    ctx = run("flight", [InputSpec(sim / "session.tlog")], root / "out", MATCHED)
    return sim, ctx, root / "out"


def test_lever_arm_and_time_offset_within_three_sigma(flight):
    sim, ctx, _ = flight
    truth = yaml.safe_load((sim / "truth.yaml").read_text())
    g = ctx.results["flight"]["gps"]
    lever, sigma, est = np.array(g["lever_arm"]), np.array(g["lever_arm_sigma"]), np.array(g["lever_arm_estimated"])
    assert est[:2].all(), g.get("lever_arm_note")  # the horizontal axes are always excited by the turns
    err = np.abs(lever - truth["lever_arm"])[est]
    assert (err < 3 * sigma[est]).all(), (lever, sigma, truth["lever_arm"])
    assert (err < 0.02 * np.where(est[est] & (np.arange(3)[est] < 2), 1, 2.5)).all()  # 2 cm (5 cm vertical)
    dt = abs(g["time_offset_s"] - truth["time_offset_s"])
    assert dt < 3 * g["time_offset_sigma_s"] and dt < 0.010, g


def test_attitude_position_and_biases_against_truth(flight):
    sim, ctx, _ = flight
    t = _truth_states(sim, ctx)
    st = t["st"]
    att = np.degrees([np.linalg.norm(log_so3(quat_to_matrix(a).T @ quat_to_matrix(b))) for a, b in zip(t["q"], st.q)])
    assert np.sqrt(np.mean(att ** 2)) < 0.5
    perr = np.linalg.norm(st.p - t["p"], axis=1)
    assert np.sqrt(np.mean(perr ** 2)) < 0.3
    # position errors agree with the reported sigmas (the receiver bias' wander is what limits them)
    z = (st.p - t["p"]) / st.sigma[:, 0:3]
    assert np.sqrt(np.mean(z ** 2)) < 2.0
    for est, tru, cols in ((st.ba, t["ba"], slice(10, 13)), (st.bg, t["bg"], slice(13, 16))):
        inside = np.abs(est - tru) < 2 * st.sigma[:, cols]
        assert inside.mean() > 0.85, inside.mean(axis=0)


def test_outliers_found_and_residuals_match_the_noise(flight):
    sim, ctx, _ = flight
    truth = yaml.safe_load((sim / "truth.yaml").read_text())
    g = ctx.results["flight"]["gps"]
    from calibgraph.pipelines.stages.flight_results import residuals

    flagged = ctx.results["flight_data"].gps_t[residuals(ctx.results["flight_solution"], "gps")["chi2"] > 16.27]
    stamps = np.array(truth["gps"]["outlier_stamps"])
    assert len(stamps) >= 3
    assert all(np.min(np.abs(flagged - s)) < 1e-3 for s in stamps)  # every jump is found ...
    assert len(flagged) - len(stamps) <= max(3, 0.003 * g["fixes"])  # ... with few false alarms
    assert g["outliers"] == len(flagged)
    rms = np.array(g["residual_rms_m"])
    np.testing.assert_allclose(rms, [0.15, 0.15, 0.3], rtol=0.2)
    assert 0.8 < g["normalised_chi2_per_dof"] < 1.2


def test_result_files(flight):
    _, ctx, out = flight
    header = (out / "states.csv").read_text().splitlines()[0]
    assert header == "t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,bax,bay,baz,bgx,bgy,bgz,gps_bn,gps_be,gps_bd"
    assert (out / "states_sigma.csv").read_text().splitlines()[0] == header
    states = np.loadtxt(out / "states.csv", delimiter=",", skiprows=1)
    sigma = np.loadtxt(out / "states_sigma.csv", delimiter=",", skiprows=1)
    assert states.shape == sigma.shape and states.shape[1] == 20
    assert np.all(np.diff(states[:, 0]) > 0)
    np.testing.assert_allclose(np.linalg.norm(states[:, 7:11], axis=1), 1.0, atol=1e-9)
    assert np.all(sigma[:, 1:17] > 0) and np.all(np.isfinite(sigma))
    tum = np.loadtxt(out / "trajectory.tum")
    np.testing.assert_allclose(tum[:, :4], states[:, :4])
    np.testing.assert_allclose(tum[:, 4:], states[:, [8, 9, 10, 7]])
    cal = yaml.safe_load((out / "calibration.yaml").read_text())
    f = cal["flight"]
    for key in ("origin", "duration_s", "keyframes", "gps", "imu", "converged", "iterations", "units"):
        assert key in f
    for key in ("lever_arm", "lever_arm_sigma", "time_offset_s", "time_offset_sigma_s", "bias_start", "residual_rms_m"):
        assert key in f["gps"]
    for key in ("accel_bias_start", "accel_bias_sigma", "gyro_bias_start", "gyro_bias_sigma"):
        assert key in f["imu"]
    assert f["converged"] and f["keyframes"] == len(states)
    assert cal["inputs"][0]["sha256"] and cal["model"] and "NED" in cal["frames"]


def test_normalised_errors_have_the_spread_the_covariance_claims(tmp_path):
    """Over 14 seeds of one-minute flights the lever arm's and time offset's squared normalised
    errors add up to a chi-square of 56 degrees of freedom (two-sided 99% bounds)."""
    from calibgraph.statistics import chi2_quantile

    d2 = []
    logging.getLogger("calibgraph").setLevel(logging.WARNING)
    seeds = 14
    for seed in range(seeds):
        sim = _simulate(tmp_path, f"s{seed}", f"seed={100 + seed}", "duration_s=60", "outputs=[tlog]")
        ctx = run("flight", [InputSpec(sim / "session.tlog")], tmp_path / f"o{seed}",
                  MATCHED + ["gps.lever_arm.estimate=true", "gps.time_offset.estimate=true"])
        truth = yaml.safe_load((sim / "truth.yaml").read_text())
        g = ctx.results["flight"]["gps"]
        z = np.r_[(np.array(g["lever_arm"]) - truth["lever_arm"]) / np.array(g["lever_arm_sigma"]),
                  (g["time_offset_s"] - truth["time_offset_s"]) / g["time_offset_sigma_s"]]
        d2.append(z ** 2)
    total, dof = float(np.sum(d2)), 4 * seeds
    assert chi2_quantile(0.005, dof) < total < chi2_quantile(0.995, dof), (total, np.round(np.array(d2), 2))


def test_ros_bag_of_the_same_flight_gives_the_same_answer(flight, tmp_path):
    """The simulator's ROS bag holds the same flight in REP 103's frames (IMU in FLU, velocity in
    ENU): read and turned into FRD/NED, it gives the tlog's answer."""
    sim, ctx, _ = flight
    bag = run("flight", [InputSpec(sim / "session.bag")], tmp_path / "bag", MATCHED)
    a, b = ctx.results["flight"]["gps"], bag.results["flight"]["gps"]
    assert any("FLU" in n for n in bag.dataset.notes)
    # the bag's receiver gives vertical velocity too, which the tlog's GPS_RAW_INT has not
    assert (np.abs(np.subtract(b["lever_arm"], a["lever_arm"])) < 0.5 * np.array(a["lever_arm_sigma"])).all()
    assert abs(b["time_offset_s"] - a["time_offset_s"]) < 0.5 * a["time_offset_sigma_s"]
    np.testing.assert_allclose(bag.results["flight_states"].q, ctx.results["flight_states"].q, atol=2e-3)
