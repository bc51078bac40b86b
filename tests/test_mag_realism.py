"""Issue 13: the magnetometer simulator's realism (turns whose axis changes, hand tremor, a
drifting hard iron, quantisation) and what the calibration makes of it.

On realistic sessions (wobble 0.3, tremor 0.05° in 4-12 Hz, an LSB of 0.0015 gauss, the hard iron
walking 1e-4 field per sqrt(s), about 0.001 field over the 40 s) the sigmas cover the truth, the
drifting bias's truth being its time mean. Where the drift is far beyond the sigma (1e-3 per
sqrt(s): 0.008 field against a sigma of 0.0002) the sigmas cannot cover it (sum 268 against 180);
the test asserts the pipeline says so: the block test's variance factor is > 1 and applied in
every session. With the accelerometer on its own clock (its own rate and phase, as autopilots log
them), the alignment still recovers ``R_body_mag`` within its sigmas, from tables and from a tlog."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from calibgraph.rotation import log_so3
from calibgraph.runner import InputSpec, run
from calibgraph.simulation.mag import MagSimulateConfig, simulate_from_config, simulate_mag_session, tremor
from calibgraph.statistics import chi2_quantile
from test_magnetometer import _calibrate  # noqa: E402 (tests/ is on the path)

REAL = {"turn_wobble": 0.3, "tremor_deg": 0.05, "quantum": 0.0015}


def _sessions(walk: float, seeds: int = 20):
    for seed in range(seeds):
        yield _calibrate(MagSimulateConfig(seed=3000 + seed, realism={**REAL, "bias_walk": walk}))


def test_realistic_sessions_meet_their_sigmas():
    d2 = [float((r.theta - t) @ np.linalg.solve(r.cov, r.theta - t)) for r, t, _ in _sessions(1e-4)]
    k = 9 * len(d2)
    assert chi2_quantile(0.001, k) < np.sum(d2) < chi2_quantile(0.999, k), np.sum(d2)


def test_a_drift_beyond_the_sigma_is_flagged_by_the_variance_factor():
    results = list(_sessions(1e-3, 10))
    assert all(s.truth["hard_iron_drift"] > 10 * r.sigma[-3:].max() / s.truth["field_gauss"]
               for r, _, s in results)
    assert all(r.variance_factor > 1.0 for r, _, _ in results), [r.variance_factor for r, _, _ in results]


def _turn_axes(wobble: float) -> np.ndarray:
    s = simulate_mag_session(MagSimulateConfig(seed=1, samples=200, realism={"turn_wobble": wobble}))
    steps = np.einsum("nji,njk->nik", s.rotations[:-1], s.rotations[1:])  # R_k^T R_(k+1)
    axis = np.stack([steps[:, 2, 1] - steps[:, 1, 2], steps[:, 0, 2] - steps[:, 2, 0],
                     steps[:, 1, 0] - steps[:, 0, 1]], axis=1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(axis[1:40] * axis[2:41], axis=1), -1, 1)))  # within the first turn


@pytest.mark.parametrize("wobble, turns", [(0.0, False), (0.3, True)])
def test_the_turns_axis_changes_only_with_wobble(wobble, turns):
    change = np.sum(_turn_axes(wobble))
    assert (change > 10.0) if turns else (change < 1e-3), change


def test_tremor_is_in_its_band_at_its_size():
    x = tremor(np.random.default_rng(0), 5000, 50.0, 0.05, (4.0, 12.0))
    assert np.allclose(np.degrees(np.sqrt(np.mean(x**2, axis=0))), 0.05)
    power = np.abs(np.fft.rfft(x[:, 0])) ** 2
    f = np.fft.rfftfreq(len(x), 1 / 50.0)
    assert 4.0 <= f[np.argmax(power)] <= 12.0
    assert power[(f < 3.5) | (f > 12.5)].sum() < 1e-12 * power.sum()


def test_readings_are_multiples_of_the_lsb():
    s = simulate_mag_session(MagSimulateConfig(seed=2, realism={"quantum": 0.0015}))
    steps = s.mag / 0.0015
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    assert len(np.unique(np.round(steps[:, 0]))) > 100  # and not all one value


ACCEL_CLOCK = ["motion=poses", "poses=20", "realism.accel_rate_hz=104", "realism.accel_phase_s=0.0037",
               "outputs=[table, tlog]"]


def test_the_accelerometer_on_its_own_clock_is_sampled_on_the_motion(tmp_path):
    """Its times are its own; its readings are gravity in the orientation at those times (the
    geodesic between the magnetometer's samples), not the magnetometer's samples held."""
    s = simulate_mag_session(MagSimulateConfig(seed=2, motion="poses", poses=6, accel_noise=0.0,
                                               realism={"accel_rate_hz": 104.0, "accel_phase_s": 0.0037}))
    assert np.allclose(np.diff(s.accel_t), 1 / 104.0) and s.accel_t[0] == pytest.approx(0.0037)
    assert s.accel_t[-1] <= s.t[-1] and len(s.accel_t) == pytest.approx(len(s.t) * 104 / 50, abs=3)
    # an independent check: interpolate gravity's direction in the body linearly between the
    # magnetometer's orientations (good to second order in the step's angle)
    down = s.rotations[:, 2, :]  # R^T e_z per magnetometer sample
    expect = np.stack([np.interp(s.accel_t, s.t, down[:, j]) for j in range(3)], axis=1) * -9.80665
    assert np.max(np.linalg.norm(s.accel - expect, axis=1)) < 5e-3
    held = -9.80665 * down[np.searchsorted(s.t, s.accel_t, side="right") - 1]
    assert np.max(np.linalg.norm(s.accel - held, axis=1)) > 0.05  # during the turns they differ


@pytest.mark.parametrize("seed", [21, 22])
def test_alignment_with_the_accelerometer_on_its_own_clock(tmp_path, seed):
    sim = tmp_path / "sim"
    simulate_from_config("simulate_mag", sim, [f"seed={seed}", *ACCEL_CLOCK])
    truth = np.array(yaml.safe_load((sim / "truth.yaml").read_text())["R_body_mag"])
    for name, inputs in [("tables", [f"accel={sim / 'accel.txt'}", f"mag={sim / 'mag.txt'}"]),
                         ("tlog", [str(sim / "session.tlog")])]:
        ctx = run("magnetometer", [InputSpec.parse(i) for i in inputs], tmp_path / name, ["report.plots=false"])
        accel, align = ctx.results["accel_stream"], ctx.results["alignment"]
        assert np.median(np.diff(accel.t)) == pytest.approx(1 / 104.0, rel=1e-3), name
        assert len(accel.t) != len(ctx.results["mag_stream"].t)
        d = log_so3(truth.T @ align.R)
        z = np.linalg.solve(np.linalg.cholesky(align.cov_R), d)
        assert np.all(np.abs(z) < 3.0), (name, z)



def _aligned_poses(realism: dict, seeds: range):
    """(d², alignment) of each session of poses held still (20 poses) that the calibration accepts."""
    from calibgraph.errors import ObservabilityError
    from calibgraph.pipelines.stages.mag_alignment import align
    from calibgraph.pipelines.stages.mag_calibration import calibrate
    from test_magnetometer import _config, _stream

    cfg = _config()
    for seed in seeds:
        s = simulate_mag_session(MagSimulateConfig(seed=seed, motion="poses", poses=20, realism=realism))
        mag, acc = _stream("mag", s.t, s.mag), _stream("accel", s.accel_t, s.accel, "m/s^2")
        try:
            alone = calibrate(mag, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)
        except ObservabilityError:  # a session whose poses leave a face of the sphere unseen
            yield None, None
            continue
        result, _ = align(alone, mag, acc, cfg=cfg.alignment, mag_cfg=cfg.magnetometer, solver=cfg.solver)
        d = log_so3(np.array(s.truth["R_body_mag"]).T @ result.R)
        yield float(d @ np.linalg.solve(result.cov_R, d)), result


def test_alignment_on_realistic_poses_meets_its_sigmas():
    """Poses held by hand (tremor 0.05°), rounding to 0.0015 gauss and the accelerometer on its own
    clock (104 Hz, 3.7 ms after the magnetometer): over 40 sessions the rotation's errors agree
    with its covariance."""
    real = {"tremor_deg": 0.05, "quantum": 0.0015, "accel_rate_hz": 104.0, "accel_phase_s": 0.0037}
    runs = list(_aligned_poses(real, range(700, 740)))
    d2 = [d for d, _ in runs if d is not None]
    assert len(d2) >= 37
    assert chi2_quantile(0.001, 3 * len(d2)) < np.sum(d2) < chi2_quantile(0.999, 3 * len(d2)), np.sum(d2)


def test_a_walking_hard_iron_scales_the_alignments_sigmas():
    """The hard iron walking 1e-4 field per sqrt(s) moves each pose's field by more than its noise,
    and the calibration's tests rarely see it in poses held still. The poses' variance factor, now
    applied wherever it exceeds 1, lifts the sigmas in most sessions: on these 20 the rotation's
    errors sum to 74 against 60 (a 99 % test had applied it in 5 and let 94 through). The walk is
    not modelled: what the fit of R absorbs of it no factor sees (40 sessions with the accelerometer
    on its own clock too: 171 against 114, beyond the 99.9 % bound; said in the closing note)."""
    runs = [(d, r) for d, r in _aligned_poses({"bias_walk": 1e-4}, range(700, 720)) if d is not None]
    assert sum(r.variance_factor > 1.0 for _, r in runs) >= 10
    assert np.sum([d for d, _ in runs]) < chi2_quantile(0.999, 3 * len(runs))


def test_a_planar_session_stays_planar_with_wobble():
    """``planar_axis`` turns about one body axis only (the session the calibration must refuse):
    ``turn_wobble`` does not tilt it out of that axis."""
    s = simulate_mag_session(MagSimulateConfig(seed=1, samples=300, planar_axis="z", realism={"turn_wobble": 0.3}))
    rel = np.array([log_so3(s.rotations[0].T @ R) for R in s.rotations])
    assert np.max(np.abs(rel[:, :2])) < 1e-9 and np.ptp(rel[:, 2]) > 1.0


def test_counts_into_a_tlog_are_refused_in_one_line(run_calibgraph, tmp_path):
    done = run_calibgraph(["simulate", "simulate_mag", "--out", str(tmp_path / "sim"), "--set", "units=counts",
                           "--set", "outputs=[tlog]"], tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        "calibgraph: error: simulate_mag: units: counts cannot go into a tlog (HIGHRES_IMU holds gauss); "
        "use units: gauss (or mgauss, uT, nT, tesla), or outputs: [table]"]
    assert not (tmp_path / "sim").exists()
