"""Joint refinement of the accelerometer and gyroscope calibrations in one graph.

After the two sequential stages, the accelerometer's norm factor, the gyroscope's pair factor
in its joint form (the gravity directions are functions of the accelerometer's calibration)
and the zero-rate factor share one graph; its marginals give the uncertainty of all 21
parameters, including what the gyroscope's data say about the accelerometer.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import gtsam
import numpy as np


from calibgraph.factors import Binding
from calibgraph.factors.gyro_gravity import GyroGravityFactor
from calibgraph.factors.triad_norm import TriadNormFactor
from calibgraph.statistics import global_test
from calibgraph.factors.zero_rate import ZeroRateFactor
from calibgraph.pipelines.stages import accel_calibration as acc
from calibgraph.pipelines.stages import gyro_calibration as gyr
from calibgraph.graph import Graph

log = logging.getLogger(__name__)


@dataclass
class JointResult:
    accel: acc.AccelResult
    gyro: gyr.GyroResult
    differs: list[str]  # parameters where joint and sequential differ by more than their sigmas
    iterations: int
    variance_factor: float


def _differs(names, joint, seq, sj, ss, sensor: str) -> list[str]:
    out = []
    for n, a, b, x, y in zip(names, joint, seq, sj, ss):
        if abs(a - b) > max(x, y) > 0:
            out.append(f"{sensor}.{n}: joint {a:.6g} ± {x:.2g}, sequential {b:.6g} ± {y:.2g}")
    return out


def refine(accel_stream, accel_result: acc.AccelResult, gyro_result: gyr.GyroResult, *, solver,
           extra: tuple = ((), ())) -> JointResult:
    """``extra``: the config's extra factors of the accelerometer and of the gyroscope stage."""
    ka, kg = gtsam.symbol("a", 0), gtsam.symbol("g", 0)
    am, gm = accel_result.mask, gyro_result.mask
    a_fixed, g_fixed = acc.MODEL.identity(), gyr.MODEL.identity()
    graph = Graph()
    graph.insert(ka, accel_result.state)
    graph.insert(kg, gyro_result.state)
    graph.add("accel_norm", TriadNormFactor(ka, accel_result.rows, accel_result.gravity, accel_result.row_sigma,
                              model=acc.MODEL, free=am, fixed=a_fixed, kernel=accel_result.kernel).gtsam_factor())
    inputs = gyro_result.factor_inputs
    pairs = gyro_result.pairs
    means = accel_result.intervals.means(accel_result.prescale.apply(accel_stream.values))
    pair_factor = GyroGravityFactor(kg, inputs["t"], inputs["rate"], pairs.begin, pairs.end, inputs["pair_sigma"],
                                    pairs.index, gyro_model=gyr.MODEL, gyro_free=gm, gyro_fixed=g_fixed,
                                    accel_key=ka, accel_means=means, accel_model=acc.MODEL, accel_free=am,
                                    accel_fixed=a_fixed, span_first=pairs.span_first, span_last=pairs.span_last)
    graph.add("gyro_pairs", pair_factor.gtsam_factor())
    gyro_rows = 2 * len(pairs.begin)
    zero = None
    if inputs["zero_means"] is not None:
        zero = ZeroRateFactor(kg, inputs["zero_means"], inputs["zero_sigma"], model=gyr.MODEL, free=gm, fixed=g_fixed)
        graph.add("zero_rate", zero.gtsam_factor())
        gyro_rows += 3 * len(inputs["zero_means"])
    bindings = {}
    for name, key, model, mask, prescale in ((acc.VARIABLE, ka, acc.MODEL, am, accel_result.prescale),
                                             (gyr.VARIABLE, kg, gyr.MODEL, gm, gyro_result.prescale)):
        bindings[name] = Binding.free_part(key, model.names, model.identity(), mask, *prescale.affine())
    for section, entries, first in (("accelerometer", extra[0], acc.VARIABLE), ("gyroscope", extra[1], gyr.VARIABLE)):
        ordered = {first: bindings[first], **bindings}
        graph.add_extra(entries, ordered, section)
    result = graph.solve(max_iterations=solver.max_iterations, relative_tolerance=solver.relative_tolerance)
    # Each sensor's rows tested on their own: the accelerometer's single samples carry a hand's
    # tremor that averages out within a pose (its stage tests the poses' means, and that factor is
    # kept); the gyroscope's pair and zero-rate rows at the joint solution.
    a_state, g_state = result.values.atVector(ka), result.values.atVector(kg)
    chi2 = float(np.sum(pair_factor.evaluate(g_state, a_state, jacobian=False)[0] ** 2))
    if zero is not None:
        chi2 += float(np.sum(zero.evaluate(g_state, jacobian=False)[0] ** 2))
    dof = gyro_rows - int(gm.sum())
    vf = global_test([(chi2 / dof, dof)]) if dof > 0 else 1.0
    a_scale = accel_result.variance_factor
    g_scale = max(vf, gyro_result.variance_factor)

    def physical(model, mask, state, cov_free, prescale):
        theta, cov = model.identity(), np.zeros((model.size, model.size))
        theta[mask] = state
        cov[np.ix_(mask, mask)] = cov_free
        return prescale.compose(theta, cov)

    a_theta, a_cov = physical(acc.MODEL, am, a_state, result.covariance(ka) * a_scale, accel_result.prescale)
    a_cov = a_cov + acc.gravity_covariance(a_theta, accel_result.gravity, accel_result.gravity_sigma, am)
    g_theta, g_cov = physical(gyr.MODEL, gm, g_state, result.covariance(kg) * g_scale, gyro_result.prescale)
    a_full = acc.MODEL.identity()
    a_full[am] = a_state
    norm = np.linalg.norm(acc.MODEL.apply(a_full, accel_result.rows), axis=1)
    joint_accel = dataclasses.replace(
        accel_result, theta=a_theta, cov=a_cov, state=a_state, variance_factor=a_scale,
        residual_rms=float(np.sqrt(np.mean((accel_result.gravity - norm) ** 2))),
    )
    joint_gyro = dataclasses.replace(
        gyro_result, theta=g_theta, cov=g_cov, state=g_state, variance_factor=g_scale,
        angles_after_deg=pair_factor.angles_deg(g_state, a_state),
    )
    differs = _differs(acc.MODEL.names, a_theta, accel_result.theta, joint_accel.sigma, accel_result.sigma,
                       "accelerometer")
    differs += _differs(gyr.MODEL.names, g_theta, gyro_result.theta, joint_gyro.sigma, gyro_result.sigma, "gyroscope")
    log.info("joint: %d iterations; gravity-direction error RMS %.3f deg; %d parameters moved by more than 1 sigma",
             result.iterations, joint_gyro.residual_rms_deg, len(differs))
    return JointResult(joint_accel, joint_gyro, differs, result.iterations, vf)
