"""The IMU simulator's realism (issue 13) and the pipeline on realistic sessions.

The simulator's motion is continuous in time (turns whose axis swings, a wrist's lever arm, hand
tremor), each sensor samples it on its own clock, biases walk and readings are rounded. These
tests check the simulator's physics against independent computations, then that the pipeline
still meets the sigmas it reports, or says why not.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.readers import TableOptions, read_input
from calibgraph.rotation import exp_so3, log_so3
from calibgraph.runner import InputSpec, run
from calibgraph.simulation.imu import SimulateConfig, simulate_from_config, simulate_session
from calibgraph.simulation.motion import draw_motion
from calibgraph.statistics import chi2_quantile

REPO = Path(__file__).resolve().parents[1]
HAND = ["realism.tremor_deg=0.05", "realism.tremor_accel=0.02"]


def _turns(wobble: float):
    return draw_motion(np.random.default_rng(5), 2.0, 6, (1.0, 1.0), (1.0, 1.5), wobble=wobble,
                       extra=np.random.default_rng(6))


def test_a_turn_s_rate_axis_swings_only_with_wobble():
    for wobble, swings in ((0.0, False), (0.3, True)):
        m = _turns(wobble)
        k = int(np.flatnonzero(m.turn)[0])
        t = m.t_start[k] + m.duration[k] * np.array([0.2, 0.8])
        w = m.body_rate(t)
        angle = np.degrees(np.arccos(np.clip(w[0] @ w[1] / np.linalg.norm(w[0]) / np.linalg.norm(w[1]), -1, 1)))
        assert (angle > 10.0) == swings, angle
        # and the turn ends on the next pose whatever its path
        end = m.orientation(np.array([m.t_start[k] + m.duration[k]]))[0]
        np.testing.assert_allclose(end, m.R[k + 1], atol=1e-12)


def test_the_body_rate_integrates_to_the_orientation():
    """An independent integration (Rodrigues steps of the midpoint rate at 5 kHz) of the simulator's
    body rate carries its orientation through a turn with tremor to 1e-6 rad."""
    m = draw_motion(np.random.default_rng(1), 1.0, 2, (1.0, 1.0), (1.0, 1.0), wobble=0.3, tremor_deg=0.1,
                    pivot_m=0.1, extra=np.random.default_rng(2))
    h = 2e-4
    t = np.arange(0.8, 2.3, h)
    w = m.body_rate(t[:-1] + h / 2)
    R = m.orientation(t[:1])[0]
    for wk in w:
        R = R @ exp_so3(wk * h)
    assert np.linalg.norm(log_so3(R.T @ m.orientation(t[-1:])[0])) < 1e-6


def test_hand_tremor_is_in_its_band_after_the_still_start():
    s = simulate_session(SimulateConfig(seed=2, poses=8, init_duration=10, realism={"tremor_deg": 0.05},
                                        gyroscope={"misalignment": [0.0] * 6, "K": [1, 1, 1], "b": [0, 0, 0],
                                                   "noise_sigma": 0.0, "quantum": 0.0, "bias_walk": 0.0}))
    still = s.static
    # on the table: no rate at all; in a held pose: the tremor's rate
    table = (s.t > 1.0) & (s.t < still[0][1] - 0.5)
    assert np.abs(s.gyro[table]).max() < 1e-9
    a, b = still[3]
    pose = (s.t > a + 0.2) & (s.t < b - 0.2)
    x = s.gyro[pose, 0] - s.gyro[pose, 0].mean()
    f = np.fft.rfftfreq(len(x), s.t[1] - s.t[0])
    power = np.abs(np.fft.rfft(x)) ** 2
    band = (f >= 4.0) & (f <= 12.0)
    assert power[band].sum() > 0.95 * power.sum()
    # rate RMS of a 0.05 deg RMS tremor at 4-12 Hz: 2 pi f x 0.05 deg
    rms = np.degrees(np.sqrt(np.mean(x**2)))
    assert 2 * np.pi * 4 * 0.05 < rms < 2 * np.pi * 12 * 0.05


def test_readings_are_rounded_to_the_step_and_biases_walk():
    s = simulate_session(SimulateConfig(seed=4, poses=6, init_duration=10))
    for values, q in ((s.accel, 0.0024), (s.gyro, 0.00053)):
        steps = values / q
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    for sensor in ("accelerometer", "gyroscope"):
        assert np.all(np.asarray(s.truth[sensor]["bias_walk_span"]) > 0)
        assert not np.allclose(s.truth[sensor]["b"], s.truth[sensor]["b_start"], rtol=0, atol=1e-12)


def test_sensors_on_their_own_clocks_are_written_and_read_so(tmp_path):
    sets = ["poses=6", "init_duration=10", "accelerometer.rate_hz=125", "gyroscope.rate_hz=200",
            "gyroscope.phase_s=0.0013", "gyroscope.latency_s=0.002"]
    files = simulate_from_config(REPO / "configs" / "simulate_imu.yaml", tmp_path / "sim", sets)
    assert sorted(f.name for f in files) == ["accel.txt", "gyro.txt", "session.tlog", "truth.yaml"]
    tlog = read_input(tmp_path / "sim" / "session.tlog")
    a, g = tlog.get("accel"), tlog.get("gyro")
    assert abs(a.rate_hz - 125) < 0.5 and abs(g.rate_hz - 200) < 0.5
    assert abs(g.t[0] - a.t[0] - 0.0033) < 2e-6  # phase and latency on the one log clock
    table = read_input(tmp_path / "sim" / "gyro.txt", TableOptions(sensor="gyro")).get("gyro")
    np.testing.assert_allclose(table.t, g.t, atol=2e-6)


def _session(tmp_path: Path, seed: int, sets: list[str]) -> tuple[list[InputSpec], dict, Path]:
    out = tmp_path / f"sim{seed}"
    files = simulate_from_config(REPO / "configs" / "simulate_imu.yaml", out,
                                 [f"seed={seed}", "poses=30", "init_duration=20", "outputs=[table]", *sets])
    names = {f.name: f for f in files}
    inputs = ([InputSpec(names["session.txt"])] if "session.txt" in names else
              [InputSpec.parse(f"accel={names['accel.txt']}"), InputSpec.parse(f"gyro={names['gyro.txt']}")])
    return inputs, yaml.safe_load((out / "truth.yaml").read_text()), out


def _d2(result, truth: dict) -> float:
    true = np.concatenate([list(truth["misalignment"].values()), truth["K"], truth["b"]])
    e = result.theta - true
    return float(e @ np.linalg.solve(result.cov, e))


def test_realistic_sessions_meet_their_sigmas(tmp_path):
    """Swinging turns about a wrist, walking biases, 16-bit rounding, the accelerometer at 125 Hz
    and the gyroscope at 200 Hz on its own phase with 2 ms of latency: over 8 sessions the
    accelerometer's (9) and the gyroscope's (12) normalised errors are chi-square within 99.9 %."""
    clocks = ["accelerometer.rate_hz=125", "gyroscope.rate_hz=200", "gyroscope.phase_s=0.0013",
              "gyroscope.latency_s=0.002"]
    d2a, d2g = [], []
    for seed in range(8):
        inputs, truth, out = _session(tmp_path, 300 + seed, clocks)
        ctx = run("imu_intrinsics", inputs, out / "res", ["static.init_duration=20", "report.plots=false"])
        d2a.append(_d2(ctx.results["accelerometer"], truth["accelerometer"]))
        d2g.append(_d2(ctx.results["gyroscope"], truth["gyroscope"]))
    for d2, k in ((d2a, 9), (d2g, 12)):
        dof = len(d2) * k
        assert chi2_quantile(0.0005, dof) < sum(d2) < chi2_quantile(0.9995, dof), (sum(d2), dof)


def test_hand_held_sessions_keep_every_pose(tmp_path, caplog):
    """Poses held by hand after a still start on a table (tremor 0.05 deg and 0.02 m/s^2 at 4-12
    Hz): every pose is kept, the accelerometer bias is within 5e-3 m/s^2 and its errors within
    the sigmas; the still periods the detection drops are said in one line. The gyroscope sees
    the poses move (their rate spreads some 20x the still start's) and carries their motion
    through the pairs: its residuals then agree with the noise model (before, the orientation at
    a pose's ends was taken as its mean, and a variance factor of ~20 scaled the sigmas 4.5x)."""
    d2, d2g = [], []
    for seed in range(6):
        inputs, truth, out = _session(tmp_path, 400 + seed, HAND)
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="calibgraph"):
            ctx = run("imu_intrinsics", inputs, out / "res", ["static.init_duration=20", "report.plots=false"])
        acc, gyro = ctx.results["accelerometer"], ctx.results["gyroscope"]
        assert len(acc.intervals) >= 30, [(e.multiplier, e.intervals) for e in acc.sweep]
        assert np.all(np.abs(acc.b - truth["accelerometer"]["b"]) < 5e-3)
        d2.append(_d2(acc, truth["accelerometer"]))
        lines = [r.getMessage() for r in caplog.records if "still period" in r.getMessage()]
        assert len(lines) <= 1, lines
        assert acc.sample_factor > 2.0  # single samples carry the tremor; the poses' means far less
        assert gyro.factor_inputs["in_pose_carried"] and gyro.factor_inputs["in_pose_spread"] > 5.0
        assert any("carried through the pairs" in r.getMessage() for r in caplog.records)
        assert gyro.variance_factor < 2.0
        d2g.append(_d2(gyro, truth["gyroscope"]))
    assert chi2_quantile(0.0005, 54) < sum(d2) < chi2_quantile(0.9995, 54), sum(d2)
    assert chi2_quantile(0.0005, 72) < sum(d2g) < chi2_quantile(0.9995, 72), sum(d2g)


def test_poses_on_a_fixture_are_not_taken_as_moving(tmp_path):
    """Without tremor the poses' rate spreads as the still start's: the pairs take each pose's
    ends as its mean (the plain model of Tedaldi et al.)."""
    inputs, _, out = _session(tmp_path, 410, [])
    ctx = run("imu_intrinsics", inputs, out / "res", ["static.init_duration=20", "report.plots=false"])
    gyro = ctx.results["gyroscope"]
    assert not gyro.factor_inputs["in_pose_carried"] and gyro.factor_inputs["in_pose_spread"] < 1.2
    assert gyro.pairs.span_first is None


@pytest.mark.parametrize("multipliers", [[2, 3, 4, 5, 6]])
def test_a_threshold_too_low_for_the_tremor_is_said_in_one_line(tmp_path, caplog, multipliers):
    """With the sweep held below the tremor's level, still periods break up: the run says in one
    line how many it left out and why, instead of one warning each."""
    inputs, _, out = _session(tmp_path, 401, HAND)
    with caplog.at_level(logging.WARNING):
        ctx = run("imu_intrinsics", inputs, out / "res", ["static.init_duration=20", "report.plots=false",
                                                          f"static.multipliers={multipliers}", "static.min_intervals=9"])
    lines = [r.getMessage() for r in caplog.records if "still period" in r.getMessage()]
    assert len(lines) == 1 and "shorter than static.min_duration" in lines[0], lines
    assert len(ctx.results["accelerometer"].intervals) < 30


@pytest.mark.parametrize("config", ["simulate_imu", "simulate_mag"])
def test_a_tremor_band_that_is_not_one_is_refused(run_calibgraph, tmp_path, config):
    done = run_calibgraph(["simulate", config, "--out", str(tmp_path / "sim"), "--set", "realism.tremor_hz=[12,4]"],
                          tmp_path)
    assert done.returncode == 2 and "tremor_hz: give [low, high] with 0 < low < high" in done.stderr
    assert not (tmp_path / "sim").exists()
