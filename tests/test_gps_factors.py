"""GPS position and velocity factors: Jacobians against numerical ones, agreement with GTSAM's
GPSFactorArm where the models coincide, and the model checked against an independent motion."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from calibgraph.factors.gps_position import GpsPositionFactor, Slot, measurement_data
from calibgraph.factors.gps_velocity import GpsVelocityFactor

X, V, L, D, B, O = 1, 2, 3, 4, 5, 6
G = 9.80665


def _values(rng) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3) * 10))
    values.insert(V, rng.normal(size=3) * 3)
    values.insert(L, rng.normal(size=3) * 0.3)
    values.insert(D, np.array([0.07]))
    values.insert(B, rng.normal(size=3))
    return values


def _numerical(factor: gtsam.NonlinearFactor, values: gtsam.Values, key: int, eps=1e-6) -> np.ndarray:
    """Central differences of the unwhitened error along ``key``'s tangent space."""
    dims = {k: values.localCoordinates(values).at(k).size for k in values.keys()}

    def at(step: np.ndarray) -> np.ndarray:
        delta = gtsam.VectorValues()
        for k, dim in dims.items():
            delta.insert(k, step if k == key else np.zeros(dim))
        return factor.unwhitenedError(values.retract(delta))

    jac = np.zeros((3, dims[key]))
    for j in range(dims[key]):
        step = np.zeros(dims[key])
        step[j] = eps
        jac[:, j] = (at(step) - at(-step)) / (2 * eps)
    return jac


def _blocks(linear) -> dict[int, np.ndarray]:
    """Each key's block of a linearised factor's Jacobian (whitened)."""
    A, _ = linear.jacobian()
    A, out, col = np.asarray(A), {}, 0
    for key in linear.keys():
        dim = 6 if key == X else {V: 3, L: 3, D: 1, B: 3, O: 3}[key]
        out[key] = A[:, col:col + dim]
        col += dim
    assert col == A.shape[1]
    return out


@pytest.mark.parametrize("seed", range(5))
def test_position_jacobians_match_numerical(seed):
    rng = np.random.default_rng(seed)
    values = _values(rng)
    data = measurement_data(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) + [0, 0, -G],
                            rng.uniform(-0.05, 0.05), G)
    factor = GpsPositionFactor(X, V, Slot.of(L, 0), Slot.of(D, 0), Slot.of(B, 0), data,
                               gtsam.noiseModel.Unit.Create(3)).gtsam_factor()
    blocks = _blocks(factor.linearize(values))
    for key in (X, V, L, D, B):
        np.testing.assert_allclose(blocks[key], _numerical(factor, values, key), atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_velocity_jacobians_match_numerical(seed):
    rng = np.random.default_rng(100 + seed)
    values = _values(rng)
    data = measurement_data(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) + [0, 0, -G],
                            rng.uniform(-0.05, 0.05), G)
    factor = GpsVelocityFactor(X, V, Slot.of(L, 0), Slot.of(D, 0), data,
                               gtsam.noiseModel.Unit.Create(3)).gtsam_factor()
    blocks = _blocks(factor.linearize(values))
    for key in (X, V, L, D):
        np.testing.assert_allclose(blocks[key], _numerical(factor, values, key), atol=1e-6, rtol=1e-6)


def test_agrees_with_gtsam_gps_factor_arm():
    """No bias, no time offset: the model is GTSAM's GPSFactorArm; errors and pose Jacobians agree."""
    rng = np.random.default_rng(7)
    for _ in range(10):
        values = _values(rng)
        z, arm = rng.normal(size=3) * 10, rng.normal(size=3) * 0.5
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.5, 0.5, 1.2]))
        ours = GpsPositionFactor(X, V, Slot.of(None, arm), Slot.of(None, 0.0), Slot.of(None, np.zeros(3)),
                                 measurement_data(z, rng.normal(size=3), [0, 0, -G], 0.0, G), noise).gtsam_factor()
        theirs = gtsam.GPSFactorArm(X, z, arm, noise)
        np.testing.assert_allclose(ours.unwhitenedError(values), theirs.unwhitenedError(values), atol=1e-12)
        assert ours.error(values) == pytest.approx(theirs.error(values), rel=1e-12)
        np.testing.assert_allclose(_blocks(ours.linearize(values))[X], _blocks(theirs.linearize(values))[X],
                                   atol=1e-10)


def test_time_offset_against_an_independent_motion():
    """A body turning at a constant rate about a tilted axis while accelerating: the fix taken at
    true time t - δt is predicted from the state at t to the order of the neglected jerk."""
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    w, a_w, v0, arm, lag = 0.9, np.array([1.0, -0.5, 0.3]), np.array([4.0, 2.0, -1.0]), np.array([0.2, 0.1, -0.3]), 0.08

    def state(t):
        R = gtsam.Rot3.AxisAngle(axis, w * t).matrix()
        return R, v0 * t + 0.5 * a_w * t * t, v0 + a_w * t

    t = 3.0
    R_fix, p_fix, v_fix = state(t - lag)
    z = p_fix + R_fix @ arm
    R, p, v = state(t)
    f = R.T @ (a_w - np.array([0, 0, G]))
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(V, v)
    values.insert(D, np.array([lag]))
    # a constant world acceleration seen by a turning body: f changes as -ω × f in the body
    df = -np.cross(axis * w, f)
    data = measurement_data(z, axis * w, f, 0.0, G, df)
    factor = GpsPositionFactor(X, V, Slot.of(None, arm), Slot.of(D, 0), Slot.of(None, np.zeros(3)), data,
                               gtsam.noiseModel.Unit.Create(3)).gtsam_factor()
    assert np.abs(factor.unwhitenedError(values)).max() < 1e-9  # constant ω and a: the carry is exact
    wrong = gtsam.Values(values)
    wrong.update(D, np.array([-lag]))  # the opposite sign of the offset misses by 2 v δt
    assert np.linalg.norm(factor.unwhitenedError(wrong)) > 0.5
    vel = GpsVelocityFactor(X, V, Slot.of(None, arm), Slot.of(D, 0), measurement_data(
        v_fix + R_fix @ np.cross(axis * w, arm), axis * w, f, 0.0, G, df),
        gtsam.noiseModel.Unit.Create(3)).gtsam_factor()
    assert np.abs(vel.unwhitenedError(values)).max() < 1e-9


def test_time_offset_with_a_thrust_that_turns_with_the_body():
    """A multicopter: the specific force is fixed in the body (thrust) while the body turns, so the
    world acceleration turns too. Integrated finely, the fix at t - δt is predicted from the state
    at t to the order of τ⁴; holding the world acceleration fixed instead misses by ½ τ² |ω × f| in
    velocity, which looks like a vertical lever-arm error."""
    axis = np.array([0.6, 0.2, 0.3]) / np.linalg.norm([0.6, 0.2, 0.3])
    w, f_b, arm, lag = 1.2, np.array([0.0, 0.0, -11.0]), np.array([0.1, -0.05, -0.25]), 0.08
    omega = axis * w
    R0, p0, v0 = gtsam.Rot3.AxisAngle(axis, 0.3).matrix(), np.array([1.0, 2.0, -10.0]), np.array([3.0, -1.0, 0.5])
    # integrate from the fix time (t - lag) forward to t, finely (RK-free: exact rotation, midpoint force)
    n = 20000
    h = lag / n
    R, p, v = R0.copy(), p0.copy(), v0.copy()
    g = np.array([0.0, 0.0, G])
    step = gtsam.Rot3.Expmap(omega * h).matrix()
    half = gtsam.Rot3.Expmap(omega * h / 2).matrix()
    for _ in range(n):
        a = (R @ half) @ f_b + g
        p = p + v * h + 0.5 * a * h * h
        v = v + a * h
        R = R @ step
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(V, v)
    values.insert(D, np.array([lag]))
    z, zv = p0 + R0 @ arm, v0 + R0 @ np.cross(omega, arm)
    unit = gtsam.noiseModel.Unit.Create(3)
    pos = GpsPositionFactor(X, V, Slot.of(None, arm), Slot.of(D, 0), Slot.of(None, np.zeros(3)),
                            measurement_data(z, omega, f_b, 0.0, G, np.zeros(3)), unit).gtsam_factor()
    vel = GpsVelocityFactor(X, V, Slot.of(None, arm), Slot.of(D, 0),
                            measurement_data(zv, omega, f_b, 0.0, G, np.zeros(3)), unit).gtsam_factor()
    assert np.linalg.norm(pos.unwhitenedError(values)) < 1e-4  # τ⁴ terms: ~1e-5 m
    assert np.linalg.norm(vel.unwhitenedError(values)) < 2e-3  # τ³ terms
    fixed_world = GpsVelocityFactor(X, V, Slot.of(None, arm), Slot.of(D, 0),
                                    measurement_data(zv, omega, f_b, 0.0, G, -np.cross(omega, f_b)), unit).gtsam_factor()
    assert np.linalg.norm(fixed_world.unwhitenedError(values)) > 0.02  # ½ τ² |ω × f| = 0.035 m/s


@pytest.mark.parametrize("seed", range(5))
def test_body_velocity_jacobians_match_numerical(seed):
    from calibgraph.factors.body_velocity import BodyVelocityFactor

    rng = np.random.default_rng(200 + seed)
    values = _values(rng)
    values.insert(O, gtsam.Rot3.Expmap(rng.normal(size=3)))
    factor = BodyVelocityFactor(X, V, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) + [0, 0, -G],
                                rng.uniform(-0.05, 0.05), G, gtsam.noiseModel.Unit.Create(3), O).gtsam_factor()
    blocks = _blocks(factor.linearize(values))
    for key in (X, V, O):
        np.testing.assert_allclose(blocks[key], _numerical(factor, values, key), atol=1e-6, rtol=1e-6)


def test_body_velocity_of_a_turning_body():
    """A body yawing at 0.5 rad/s while driving forward at 2 m/s sees (2, 0, 0) in its own axes."""
    from calibgraph.factors.body_velocity import BodyVelocityFactor

    yaw = 0.7
    R = gtsam.Rot3.Yaw(yaw).matrix()
    v = R @ np.array([2.0, 0.0, 0.0])
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R), np.zeros(3)))
    values.insert(V, v)
    f = R.T @ (np.array([0, 0, 0.0]) - [0, 0, G])  # no acceleration along the path at this instant ...
    f = f + np.array([0.0, 2.0 * 0.5, 0.0])  # ... but the centripetal one, to the right (FRD y)
    factor = BodyVelocityFactor(X, V, [2.0, 0.0, 0.0], [0, 0, 0.5], f, 0.0, G,
                                gtsam.noiseModel.Unit.Create(3)).gtsam_factor()
    np.testing.assert_allclose(factor.unwhitenedError(values), 0.0, atol=1e-12)
    ahead = BodyVelocityFactor(X, V, [2.0, 0.0, 0.0], [0, 0, 0.5], f, 0.02, G, gtsam.noiseModel.Unit.Create(3))
    # 20 ms later the body still sees 2 m/s forward: centripetal acceleration and turn cancel to first order
    np.testing.assert_allclose(ahead.gtsam_factor().unwhitenedError(values), 0.0, atol=2e-3)
