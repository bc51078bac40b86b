"""The static detector: its C++ statistic and the intervals it finds on a signal with known ones."""

from pathlib import Path

import numpy as np
import pytest

from calibgraph import _core
from calibgraph.dataset import Stream
from calibgraph.errors import InputError
from calibgraph.pipelines.stages.static_detection import StaticDetector, runs


def _naive(x: np.ndarray, half: int) -> np.ndarray:
    out = np.empty(len(x))
    for i in range(len(x)):
        w = x[max(0, i - half) : i + half + 1]
        out[i] = np.linalg.norm(w.var(axis=0, ddof=1))
    return out


def test_windowed_variance_matches_naive_on_raw_counts():
    rng = np.random.default_rng(1)
    x = 32768 + np.cumsum(rng.normal(size=(700, 3)), axis=0) + rng.normal(scale=3, size=(700, 3))
    np.testing.assert_allclose(_core.windowed_variance_norm(x, 25), _naive(x, 25), rtol=1e-8)


def test_runs():
    s, e = runs(np.array([0, 1, 1, 0, 0, 1, 0, 1, 1, 1], bool))
    assert s.tolist() == [1, 5, 7] and e.tolist() == [3, 6, 10]


def _known_signal(rng):
    """Still segments at known sample ranges, with swings between them; 100 Hz."""
    rate, pieces, truth, level, n = 100.0, [], [], np.array([0.0, 0.0, -9.8]), 0
    for k, (still, move) in enumerate([(2000, 150), (300, 120), (450, 200), (250, 90), (600, 0)]):
        pieces.append(level + rng.normal(scale=0.01, size=(still, 3)))
        truth.append((n, n + still))
        n += still
        if move:
            s = np.sin(np.linspace(0, np.pi, move))[:, None]
            pieces.append(level + 4.0 * s * np.array([1.0, -0.5, 0.3]) + rng.normal(scale=0.01, size=(move, 3)))
            n += move
            level = level[[1, 2, 0]]
    x = np.vstack(pieces)
    return np.arange(len(x)) / rate, x, truth


def test_detector_finds_the_known_intervals():
    t, x, truth = _known_signal(np.random.default_rng(2))
    det = StaticDetector.from_stream(Stream("accel", 0, t, x, "m/s^2", "test", Path("known")), 20.0, 1.0)
    found = det.intervals(4.0, 1.0)
    assert len(found) == len(truth)
    for (s, e), fs, fe in zip(truth, found.starts, found.ends):
        # edges within one window (100 samples) of the truth, and never into the motion
        assert s <= fs <= s + 100 and e - 100 <= fe <= e
    # a stricter threshold keeps less of the signal as still, and never runs into the motion
    kept = {}
    for m in (1.1, 4.0, 50.0):
        iv = det.intervals(m, 1.0)
        kept[m] = int(sum(e - s for s, e in zip(iv.starts, iv.ends)))
        if m <= 4.0:
            for fs, fe in zip(iv.starts, iv.ends):
                assert any(s <= fs and fe <= e for s, e in truth), (m, fs, fe)
    assert kept[1.1] < kept[4.0] <= kept[50.0]
    assert len(det.intervals(50.0, 1.0)) <= len(truth)


def test_detector_refuses_a_moving_start():
    t, x, _ = _known_signal(np.random.default_rng(3))
    with pytest.raises(InputError, match="not still"):
        StaticDetector.from_stream(Stream("accel", 0, t, x, "m/s^2", "test", Path("moving")), 28.0, 1.0)
