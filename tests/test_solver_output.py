"""The Python-driven Levenberg-Marquardt, marginals from the linearised graph, atomic output."""

import gtsam
import numpy as np
import pytest

from calibgraph.errors import CalibgraphError, ObservabilityError
from calibgraph.output import atomic_directory
from calibgraph.solver import levenberg_marquardt, marginal_covariance


def test_lm_solves_a_nonlinear_fit_and_matches_gtsam():
    """Exponential decay y = a exp(-k t) + noise, fitted from a far start."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 4, 60)
    y = 2.5 * np.exp(-1.3 * t) + rng.normal(scale=0.01, size=t.size)
    key = gtsam.symbol("x", 0)

    def error(this, values, jacobians):
        a, k = values.atVector(key)
        model = a * np.exp(-k * t)
        if jacobians is not None:
            jacobians[0] = np.column_stack([np.exp(-k * t), -t * model])
        return model - y

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(t.size, 0.01), [key], error))
    start = gtsam.Values()
    start.insert(key, np.array([1.0, 0.2]))
    ours = levenberg_marquardt(graph, start)
    theirs = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize()
    assert ours.converged and ours.final_error < ours.initial_error
    np.testing.assert_allclose(ours.values.atVector(key), theirs.atVector(key), rtol=1e-7)
    np.testing.assert_allclose(ours.values.atVector(key), [2.5, 1.3], atol=0.03)
    # marginals from the linearised graph equal GTSAM's Marginals on the nonlinear graph
    np.testing.assert_allclose(ours.covariance(key), gtsam.Marginals(graph, theirs).marginalCovariance(key), rtol=1e-6)


def test_lm_with_pose_variables():
    key = gtsam.symbol("p", 0)
    target = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.3, -0.2, 0.5), np.array([1.0, 2.0, 3.0]))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(key, target, gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    start = gtsam.Values()
    start.insert(key, gtsam.Pose3())
    result = levenberg_marquardt(graph, start)
    assert result.values.atPose3(key).equals(target, 1e-8)
    np.testing.assert_allclose(result.covariance(key), 0.01 * np.eye(6), rtol=1e-6, atol=1e-12)


def test_unobservable_variable_gives_a_clear_error():
    key = gtsam.symbol("x", 0)
    graph = gtsam.NonlinearFactorGraph()
    # only the sum of the two components is observed
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [key],
                                 lambda this, v, H: (H.__setitem__(0, np.array([[1.0, 1.0]])) if H is not None else None)
                                 or np.array([v.atVector(key).sum() - 1.0])))
    values = gtsam.Values()
    values.insert(key, np.zeros(2))
    with pytest.raises(ObservabilityError, match="not determined by the data"):
        marginal_covariance(graph.linearize(values), values, key)


def test_atomic_directory(tmp_path):
    target = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic_directory(target) as tmp:
            (tmp / "calibration.yaml").write_text("half")
            raise RuntimeError("stage failed")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_directory(target) as tmp:
        (tmp / "calibration.yaml").write_text("one")
    assert (target / "calibration.yaml").read_text() == "one"
    with atomic_directory(target) as tmp:  # an earlier result is replaced whole
        (tmp / "calibration.yaml").write_text("two")
    assert (target / "calibration.yaml").read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(CalibgraphError, match="not empty and holds no earlier result"):
        with atomic_directory(mine):
            pass
    assert (mine / "thesis.tex").read_text() == "precious"


def test_an_existing_result_is_replaced_in_place(tmp_path):
    """--out on an existing folder (a mount point, say: it cannot be renamed) is never renamed: the
    new result moves into it, the earlier one is gone, nothing temporary is left inside or beside
    it; a failing run leaves the earlier result as it was."""
    import os

    target = tmp_path / "out"
    with atomic_directory(target) as tmp:
        (tmp / "calibration.yaml").write_text("one")
        (tmp / "old_only.csv").write_text("x")
    inode = os.stat(target).st_ino
    with atomic_directory(target) as tmp:
        (tmp / "calibration.yaml").write_text("two")
        (tmp / "report").mkdir()
    assert os.stat(target).st_ino == inode  # the same folder: not renamed
    assert sorted(p.name for p in target.iterdir()) == ["calibration.yaml", "report"]
    assert (target / "calibration.yaml").read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(target) as tmp:
            (tmp / "calibration.yaml").write_text("three, half")
            raise KeyboardInterrupt  # Ctrl-C, or SIGTERM through terminate_as_interrupt
    assert (target / "calibration.yaml").read_text() == "two"
    assert sorted(p.name for p in target.iterdir()) == ["calibration.yaml", "report"]
