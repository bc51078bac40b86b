"""The statistical tests the estimators share: chi-square quantiles, the global test of an
adjustment's a-posteriori variance factor, and the variance factor of per-interval means.

The chi-square quantile is Wilson and Hilferty's (1931) cube-root normal approximation,
``k (1 − 2/(9k) + z √(2/(9k)))³`` with ``z`` the normal quantile (from the standard library's
:class:`statistics.NormalDist`): against SciPy's exact quantile (``tests/test_statistics.py``) within
1.4 % for ``k ≥ 3`` from the 10th to the 99th percentile and 1.8 % at the 99.9th, within 0.6 % for
``k ≥ 10``. SciPy's exact ``chi2.ppf`` would cost 0.3–0.4 s of
import in every run, more than a whole IMU calibration.
"""

from __future__ import annotations

from statistics import NormalDist
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:  # the tests themselves need no factor machinery (GNSS imports this without GTSAM)
    from calibgraph.factors.robust import RowKernel


def normal_quantile(p: float) -> float:
    """The standard normal distribution's ``p`` quantile."""
    return NormalDist().inv_cdf(p)


def chi2_quantile(p: float, dof):
    """The chi-square distribution's ``p`` quantile for ``dof`` degrees of freedom (a number or an
    array; dof below 1 is taken as 1), by Wilson–Hilferty."""
    return chi2_quantile_z(normal_quantile(p), dof)


def chi2_quantile_z(z: float, dof):
    """Wilson–Hilferty's chi-square quantile at the normal quantile ``z`` (3.09 for 99.9 %)."""
    k = np.maximum(np.asarray(dof, float), 1.0)
    out = k * (1.0 - 2.0 / (9.0 * k) + z * np.sqrt(2.0 / (9.0 * k))) ** 3
    return float(out) if out.ndim == 0 else out


def global_test(tests: Sequence[tuple[float, int]], p: float = 0.99) -> float:
    """The factor to scale a covariance by: the largest a-posteriori variance factor among
    ``(factor, dof)`` pairs that the chi-square test at ``p`` rejects, else 1."""
    scale = 1.0
    for factor, k in tests:
        if k > 0 and factor * k > chi2_quantile(p, k):
            scale = max(scale, factor)
    return scale


def interval_variance_factor(
    residuals: np.ndarray, sigma: np.ndarray, group: np.ndarray, params: int, kernel: RowKernel
) -> float:
    """A-posteriori variance factor of the per-interval mean residuals.

    Per-sample residuals can be white within a pose while the poses disagree with each other
    (noise that is not white, temperature, nonlinearity): then the interval means scatter more
    than sigma / sqrt(n) and the per-sample covariance would claim too much. With a robust
    kernel the means are weighted by the kernel's weights, so rejected rows do not count.
    """
    w = kernel.weights(residuals / sigma) / sigma**2
    wsum = np.bincount(group, weights=w)
    weighted = np.bincount(group, weights=w * residuals)
    kept = wsum > 0  # a pose whose every row the kernel rejects (Tukey) carries nothing
    if kept.sum() <= params:
        return 1.0
    mean = weighted[kept] / wsum[kept]
    return float(np.sum(mean**2 * wsum[kept]) / (kept.sum() - params))
