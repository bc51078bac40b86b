"""calibgraph.graph: the covariance recovery against GTSAM's Marginals where those work, and on
a graph where they fail."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, L, V, X

from calibgraph.graph import Covariances, Graph


def _chain(n: int, rng, stiff: float) -> Graph:
    """A pose chain with odometry, position fixes, a shared constant and a stiff bias chain."""
    g = Graph()
    for k in range(n):
        g.insert(X(k), gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3) * 0.1), rng.normal(size=3)))
        g.insert(B(k), rng.normal(size=3) * 0.01)
    g.insert(L(0), np.zeros(3))
    g.add("prior", gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    g.add("prior", gtsam.PriorFactorPoint3(L(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    g.add("prior", gtsam.PriorFactorPoint3(B(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    for k in range(n - 1):
        g.add("odo", gtsam.BetweenFactorPose3(X(k), X(k + 1), gtsam.Pose3(gtsam.Rot3(), [1, 0, 0]),
                                              gtsam.noiseModel.Isotropic.Sigma(6, 0.05)))
        g.add("walk", gtsam.BetweenFactorPoint3(B(k), B(k + 1), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, stiff)))
    for k in range(0, n, 3):
        g.add("fix", gtsam.GPSFactorArm(X(k), np.array([k, 0.0, 0.0]), np.array([0.1, 0.0, 0.2]),
                                        gtsam.noiseModel.Isotropic.Sigma(3, 0.5)))
        g.add("bias", gtsam.BetweenFactorPoint3(L(0), B(k), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.3)))
    return g


def test_covariances_agree_with_gtsam_marginals():
    rng = np.random.default_rng(3)
    g = _chain(60, rng, 0.01)
    result = g.solve(max_iterations=20)
    ours = Covariances(result, last=[L(0)])
    theirs = gtsam.Marginals(result.linearized, result.values)
    for key in (X(0), X(17), X(59), B(5), B(59), L(0)):
        np.testing.assert_allclose(ours.of(key), theirs.marginalCovariance(key), rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(ours.sigma(L(0)), np.sqrt(np.diag(theirs.marginalCovariance(L(0)))), rtol=1e-7)


def test_covariances_where_cholesky_fails():
    """A random walk of 1e-7 beside metre-level fixes: GTSAM's Marginals give up, the QR-based
    recovery returns the covariance, and it matches the dense inverse of the information."""
    rng = np.random.default_rng(4)
    g = _chain(40, rng, 1e-7)
    result = g.solve(max_iterations=20)
    with pytest.raises(RuntimeError):
        gtsam.Marginals(result.linearized, result.values).marginalCovariance(B(0))
    ours = Covariances(result, last=[L(0)])
    A, _ = result.linearized.jacobian()
    # the dense reference, by SVD of the whitened Jacobian (no normal equations)
    U, s, Vt = np.linalg.svd(np.asarray(A), full_matrices=False)
    dense = (Vt.T / s ** 2) @ Vt
    order = list(result.linearized.keys())
    dims = {k: result.values.localCoordinates(result.values).at(k).size for k in order}
    col = {}
    start = 0
    for k in order:
        col[k] = slice(start, start + dims[k])
        start += dims[k]
    for key in (X(10), B(20), L(0)):
        ref = dense[col[key], col[key]]
        np.testing.assert_allclose(ours.of(key), ref, rtol=1e-5, atol=1e-7 * np.abs(np.diag(ref)).max())
