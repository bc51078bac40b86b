"""Issue 13: the magnetometer simulator's realism (turns whose axis changes, hand tremor, a
drifting hard iron, quantisation) and what the calibration makes of it.

On realistic sessions (wobble 0.3, tremor 0.05° in 4-12 Hz, an LSB of 0.0015 gauss, the hard iron
walking 1e-4 field per sqrt(s), about 0.001 field over the 40 s) the sigmas cover the truth, the
drifting bias's truth being its time mean. Where the drift is far beyond the sigma (1e-3 per
sqrt(s): 0.008 field against a sigma of 0.0002) the sigmas cannot cover it (sum 268 against 180);
the test asserts the pipeline says so: the block test's variance factor is > 1 and applied in
every session."""

from __future__ import annotations

import numpy as np
import pytest

from calibgraph.simulation.mag import MagSimulateConfig, simulate_mag_session, tremor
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
