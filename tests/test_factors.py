"""Analytic Jacobians of the factors against numerical differentiation; the GTSAM wrapping."""

import re

import gtsam
import numpy as np
import pytest

from calibgraph import _core
from calibgraph.factors import available_factors, get_factor
from calibgraph.factors.robust import KERNELS, RowKernel
from calibgraph.factors.triad_norm import TriadNormFactor
from calibgraph.factors.vector_prior import VectorPriorFactor
from calibgraph.factors.registry import Binding
from calibgraph.errors import ConfigError
from calibgraph.triad import STRUCTURES, TriadModel
from helpers import numerical_jacobian

RNG = np.random.default_rng(7)


def _random_theta(model: TriadModel) -> np.ndarray:
    return model.pack(RNG.normal(scale=0.05, size=model.m), 1.0 + RNG.normal(scale=0.05, size=3),
                      RNG.normal(scale=0.3, size=3))


@pytest.mark.parametrize("structure", STRUCTURES)
def test_triad_norm_jacobian_matches_numerical(structure):
    model = TriadModel(structure)
    x = RNG.normal(scale=6.0, size=(50, 3))
    inv_sigma = RNG.uniform(0.5, 2.0, size=50)
    theta = _random_theta(model)
    r, jac = _core.triad_norm_residuals(x, theta, model.basis, 9.81, inv_sigma, True)
    num = numerical_jacobian(lambda th: _core.triad_norm_residuals(x, th, model.basis, 9.81, inv_sigma, False)[0], theta)
    assert jac.shape == (50, model.size)
    np.testing.assert_allclose(jac, num, rtol=1e-6, atol=1e-7)
    # and the residual is the model's: w (g - ||T K (x - b)||)
    np.testing.assert_allclose(r, inv_sigma * (9.81 - np.linalg.norm(model.apply(theta, x), axis=1)), rtol=1e-12)


@pytest.mark.parametrize("kind", KERNELS)
def test_robust_rows_jacobian_and_cost(kind):
    model = TriadModel("upper")
    x = RNG.normal(scale=6.0, size=(40, 3))
    kernel = RowKernel(kind, 1.5)
    fac = TriadNormFactor(1, x, 9.81, 0.5, model=model, kernel=kernel)
    theta = _random_theta(model)
    e, jac = fac.evaluate(theta)
    num = numerical_jacobian(lambda th: fac.evaluate(th, False)[0], theta, h=1e-7)
    np.testing.assert_allclose(jac, num, rtol=1e-5, atol=1e-6)
    # 0.5 e^2 is the robust cost rho of the whitened residual
    r, _ = fac.whitened(theta, False)
    np.testing.assert_allclose(0.5 * e**2, kernel.rho(r), rtol=1e-10, atol=1e-14)


def test_robust_kernels_agree_with_gtsam_mestimators():
    r = np.linspace(-6, 6, 41)
    k = 1.5
    m = gtsam.noiseModel.mEstimator
    pairs = {"huber": m.Huber.Create(k), "cauchy": m.Cauchy.Create(k), "tukey": m.Tukey.Create(k),
             "geman_mcclure": m.GemanMcClure.Create(k)}
    for kind, est in pairs.items():
        ours = RowKernel(kind, k)
        np.testing.assert_allclose(ours.rho(r), [est.loss(v) for v in r], rtol=1e-9, atol=1e-12, err_msg=kind)
        np.testing.assert_allclose(ours.weights(r), [est.weight(v) for v in r], rtol=1e-9, atol=1e-12, err_msg=kind)


def test_triad_norm_factor_through_gtsam_with_fixed_components():
    model = TriadModel("upper")
    x = RNG.normal(scale=6.0, size=(30, 3))
    free = np.array([True, False, True, True, True, True, False, True, True])
    fixed = _random_theta(model)
    fac = TriadNormFactor(gtsam.symbol("a", 0), x, 9.81, 0.1, model=model, free=free, fixed=fixed)
    state = fixed[free] + 0.01
    values = gtsam.Values()
    values.insert(fac.key, state)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(fac.gtsam_factor())
    A, b = graph.linearize(values).jacobian()
    e, jac = fac.evaluate(state)
    np.testing.assert_allclose(A, jac, rtol=1e-12)
    np.testing.assert_allclose(b, -e, rtol=1e-12)
    assert graph.error(values) == pytest.approx(0.5 * np.sum(e**2))
    # the fixed components are those of `fixed`
    theta = fac.full_theta(state)
    assert theta[1] == fixed[1] and theta[6] == fixed[6]


def test_registry_lists_builtins_with_models():
    factors = available_factors()
    assert {"triad_norm", "vector_prior"} <= set(factors)
    for name, cls in factors.items():
        assert cls.variables, name
        # the model as a formula (``... = ...``) in its docstring, as docs/writing-a-factor.md asks
        assert re.search(r"``[^`]*=[^`]*``", cls.model()), name
        assert cls.name == name and cls.summary() and cls.summary() in cls.model(), name
    with pytest.raises(ConfigError, match="triad_norm"):
        get_factor("no_such_factor")


def test_vector_prior_factor():
    names = ("a", "b", "c")
    fac = VectorPriorFactor.from_config({"variable": Binding(5, names, np.zeros(3))},
                                        {"components": ["c", "a"], "mean": [1.0, 2.0], "sigma": [0.5, 0.25]})
    values = gtsam.Values()
    values.insert(5, np.array([3.0, 0.0, 2.0]))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(fac.gtsam_factor())
    # r = ((2 - 1) / 0.5, (3 - 2) / 0.25) = (2, 4): error 0.5 (4 + 16)
    assert graph.error(values) == pytest.approx(10.0)
    with pytest.raises(ConfigError, match="allowed: a, b, c"):
        VectorPriorFactor.from_config({"variable": Binding(5, names, np.zeros(3))},
                                      {"components": ["z"], "mean": 0, "sigma": 1})
