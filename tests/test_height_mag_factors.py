"""Barometer, range finder, laser scan and in-flight magnetometer factors: Jacobians against
numerical ones, the lecture's models as special cases, GTSAM's BarometricFactor where the models
coincide, and each model checked against an independently simulated motion."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from calibgraph.factors import Binding, get_factor
from calibgraph.factors.barometer import BarometerFactor
from calibgraph.factors.gps_position import Slot
from calibgraph.factors.laser_scan import LaserScanFactor, beam_directions, lecture_height
from calibgraph.factors.magnetometer_flight import MagnetometerFlightFactor, RotSlot
from calibgraph.factors.range_finder import RangeFinderFactor

X, V, B, D, L, Z, M, H, A = 1, 2, 3, 4, 5, 6, 7, 8, 9  # pose, velocity, bias, δt, lever arm, ground, field, hard iron, R_bm
C = 10  # motor interference per ampere
G = 9.80665
DOWN = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # scanner x -> body z, scanner y -> body y


def rodrigues(axis, angle: float) -> np.ndarray:
    """The rotation by ``angle`` about ``axis`` (written here, independent of the library)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def _tilted(rng, max_tilt=0.35) -> np.ndarray:
    """A random yaw with a random tilt of up to ``max_tilt`` rad."""
    axis = np.r_[rng.normal(size=2), 0.0]
    return rodrigues([0, 0, 1], rng.uniform(-np.pi, np.pi)) @ rodrigues(axis, rng.uniform(0.05, max_tilt))


def _values(rng) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(_tilted(rng)), np.r_[rng.normal(size=2) * 10, -rng.uniform(5, 30)]))
    values.insert(V, rng.normal(size=3) * 3)
    values.insert(B, np.array([rng.normal()]))
    values.insert(D, np.array([rng.uniform(0.01, 0.06)]))
    values.insert(L, rng.normal(size=3) * 0.3)
    values.insert(Z, np.array([rng.uniform(-2, 2)]))
    values.insert(M, np.array([0.2, 0.02, 0.45]) + rng.normal(size=3) * 0.05)
    values.insert(H, rng.normal(size=3) * 0.1)
    values.insert(A, gtsam.Rot3.Expmap(rng.normal(size=3)))
    return values


def _dims(values: gtsam.Values) -> dict[int, int]:
    return {k: values.localCoordinates(values).at(k).size for k in values.keys()}


def _numerical(factor: gtsam.NonlinearFactor, values: gtsam.Values, key: int, eps=1e-6) -> np.ndarray:
    """Central differences of the unwhitened error along ``key``'s tangent space."""
    dims = _dims(values)

    def at(step: np.ndarray) -> np.ndarray:
        delta = gtsam.VectorValues()
        for k, dim in dims.items():
            delta.insert(k, step if k == key else np.zeros(dim))
        return factor.unwhitenedError(values.retract(delta))

    cols = []
    for j in range(dims[key]):
        step = np.zeros(dims[key])
        step[j] = eps
        cols.append((at(step) - at(-step)) / (2 * eps))
    return np.column_stack(cols)


def _blocks(linear, dims: dict[int, int]) -> dict[int, np.ndarray]:
    """Each key's block of a linearised factor's Jacobian (whitened; unit noise here)."""
    A_, _ = linear.jacobian()
    A_, out, col = np.asarray(A_), {}, 0
    for key in linear.keys():
        out[key] = A_[:, col:col + dims[key]]
        col += dims[key]
    assert col == A_.shape[1]
    return out


def _check_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values, keys) -> None:
    assert list(factor.keys()) == list(keys)
    blocks = _blocks(factor.linearize(values), _dims(values))
    for key in keys:
        numerical = _numerical(factor, values, key)
        assert np.abs(numerical).max() > 0 or key == X  # the test would see a wrong block
        np.testing.assert_allclose(blocks[key], numerical, atol=1e-6, rtol=1e-6, err_msg=f"key {key}")


def _carry(rng):
    """Keyframe rate and specific force (body), and stamps about the keyframe."""
    return rng.normal(size=3), rng.normal(size=3) + [0, 0, -G], rng.uniform(-0.1, 0.1, size=6)


# --- Jacobians ---------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(5))
def test_barometer_jacobians_match_numerical(seed):
    rng = np.random.default_rng(seed)
    values = _values(rng)
    omega, f, tau0 = _carry(rng)
    height = rng.normal(size=len(tau0)) + 15
    factor = BarometerFactor(X, V, Slot.of(B, 0), Slot.of(D, 0), tau0, height, omega, f, G,
                             gtsam.noiseModel.Unit.Create(len(tau0))).gtsam_factor()
    _check_jacobians(factor, values, (X, V, B, D))
    held = BarometerFactor(X, V, Slot.of(None, 0.3), Slot.of(None, 0.02), tau0, height, omega, f, G,
                           gtsam.noiseModel.Unit.Create(len(tau0))).gtsam_factor()
    _check_jacobians(held, values, (X, V))


@pytest.mark.parametrize("seed", range(5))
def test_range_finder_jacobians_match_numerical(seed):
    rng = np.random.default_rng(10 + seed)
    values = _values(rng)
    omega, f, tau0 = _carry(rng)
    u = np.array([0.0, 0.0, 1.0]) + rng.normal(size=(len(tau0), 3)) * 0.3  # rays about the body's down axis
    factor = RangeFinderFactor(X, V, Slot.of(L, 0), Slot.of(Z, 0), Slot.of(D, 0), tau0,
                               rng.uniform(5, 30, size=len(tau0)), u, omega, f, G,
                               gtsam.noiseModel.Unit.Create(len(tau0)))
    out = factor.evaluate(values)
    assert out.shape == (len(tau0), 15) and np.all(out[:, 13] != 0)  # no row guarded
    _check_jacobians(factor.gtsam_factor(), values, (X, V, L, Z, D))


@pytest.mark.parametrize("seed", range(5))
def test_laser_scan_jacobians_match_numerical(seed):
    rng = np.random.default_rng(20 + seed)
    values = _values(rng)
    omega, f, _ = _carry(rng)
    angles = np.linspace(-0.6, 0.6, 9)
    mount = DOWN @ rodrigues(rng.normal(size=3), 0.1)
    factor = LaserScanFactor(X, V, Slot.of(L, 0), Slot.of(Z, 0), Slot.of(D, 0), rng.uniform(-0.05, 0.05), angles,
                             rng.uniform(5, 30, size=9), mount, omega, f, G, gtsam.noiseModel.Unit.Create(9))
    np.testing.assert_allclose(factor.direction, beam_directions(angles, mount))
    assert np.all(factor.evaluate(values)[:, 13] != 0)
    _check_jacobians(factor.gtsam_factor(), values, (X, V, L, Z, D))


@pytest.mark.parametrize("seed", range(5))
def test_magnetometer_flight_jacobians_match_numerical(seed):
    rng = np.random.default_rng(30 + seed)
    values = _values(rng)
    omega, _, tau0 = _carry(rng)
    m = rng.normal(size=(len(tau0), 3)) * 0.5
    factor = MagnetometerFlightFactor(X, Slot.of(M, 0), Slot.of(H, 0), RotSlot.of(A), Slot.of(D, 0), tau0, m, omega,
                                      gtsam.noiseModel.Unit.Create(3 * len(tau0)))
    out = factor.evaluate(values)
    assert out.shape == (3 * len(tau0), 17)
    assert np.all(out[:, 4:7] == 0)  # the translation does not enter
    _check_jacobians(factor.gtsam_factor(), values, (X, M, H, A, D))
    held = MagnetometerFlightFactor(X, Slot.of(None, [0.2, 0, 0.4]), Slot.of(None, np.zeros(3)),
                                    RotSlot.of(None, values.atRot3(A).matrix()), Slot.of(D, 0), tau0, m, omega,
                                    gtsam.noiseModel.Unit.Create(3 * len(tau0))).gtsam_factor()
    _check_jacobians(held, values, (X, D))


@pytest.mark.parametrize("seed", range(5))
def test_magnetometer_flight_motor_jacobians_match_numerical(seed):
    """The motor term ``c I_i``: d/dc = I_i 1 after the 17 columns, which stay where they were."""
    rng = np.random.default_rng(35 + seed)
    values = _values(rng)
    values.insert(C, rng.normal(size=3) * 1e-3)
    omega, _, tau0 = _carry(rng)
    m = rng.normal(size=(len(tau0), 3)) * 0.5
    current = rng.uniform(2.0, 40.0, size=len(tau0))
    noise = gtsam.noiseModel.Unit.Create(3 * len(tau0))
    args = (X, Slot.of(M, 0), Slot.of(H, 0), RotSlot.of(A), Slot.of(D, 0), tau0, m, omega, noise)
    factor = MagnetometerFlightFactor(*args, motor=Slot.of(C, 0), current=current)
    out, plain = factor.evaluate(values), MagnetometerFlightFactor(*args).evaluate(values)
    assert out.shape == (3 * len(tau0), 20) and plain.shape == (3 * len(tau0), 17)
    np.testing.assert_allclose(out[:, 1:17], plain[:, 1:17], atol=0)
    np.testing.assert_allclose(out[:, 0] - plain[:, 0], np.outer(current, values.atVector(C)).ravel(), atol=1e-15)
    np.testing.assert_allclose(out[:, 17:20], np.kron(current[:, None], np.eye(3)), atol=0)
    _check_jacobians(factor.gtsam_factor(), values, (X, M, H, A, D, C))
    held = MagnetometerFlightFactor(X, Slot.of(None, [0.2, 0, 0.4]), Slot.of(None, np.zeros(3)), RotSlot.of(A),
                                    Slot.of(None, 0.0), tau0, m, omega, noise, motor=Slot.of(C, 0), current=current)
    _check_jacobians(held.gtsam_factor(), values, (X, A, C))
    fixed_c = MagnetometerFlightFactor(*args, motor=Slot.of(None, [1e-3, 0, 0]), current=current).gtsam_factor()
    _check_jacobians(fixed_c, values, (X, M, H, A, D))


def test_magnetometer_flight_motor_needs_both_parts():
    tau0, m = np.zeros(2), np.zeros((2, 3))
    args = (X, Slot.of(M, 0), Slot.of(H, 0), RotSlot.of(None), Slot.of(None, 0.0), tau0, m, np.zeros(3),
            gtsam.noiseModel.Unit.Create(6))
    with pytest.raises(ValueError, match="both"):
        MagnetometerFlightFactor(*args, motor=Slot.of(None, np.zeros(3)))
    with pytest.raises(ValueError, match="both"):
        MagnetometerFlightFactor(*args, current=np.ones(2))
    with pytest.raises(ValueError, match="3 entries for 2 samples"):
        MagnetometerFlightFactor(*args, motor=Slot.of(None, np.zeros(3)), current=np.ones(3))


# --- the barometer -----------------------------------------------------------------------------

def test_barometer_agrees_with_gtsam_barometric_factor():
    """Constant bias, τ = 0, n = 1: GTSAM's ``e = t_z + b - heightOut(P)`` with ``t_z`` height up
    is ours, ``-p_z + b - h``, for the NED pose expressed in a z-up world (x, -y, -z)."""
    rng = np.random.default_rng(40)
    to_up = gtsam.Pose3(gtsam.Rot3(np.diag([1.0, -1.0, -1.0])), np.zeros(3))
    for _ in range(10):
        values = _values(rng)
        pressure = rng.uniform(85.0, 101.0)  # kPa
        bias, sigma = float(values.atVector(B)[0]), rng.uniform(0.2, 2.0)
        theirs = gtsam.BarometricFactor(X, B, pressure, gtsam.noiseModel.Isotropic.Sigma(1, sigma))
        # GTSAM's standard atmosphere, as its header writes it (NASA Glenn, troposphere)
        h = (288.08 * (pressure / 101.29) ** (1 / 5.256) - 273.1 - 15.04) / -0.00649
        assert theirs.measurementIn() == pytest.approx(h, rel=1e-12)
        up = gtsam.Values()
        up.insert(X, to_up.compose(values.atPose3(X)))
        up.insert(B, bias)  # GTSAM's bias is a double
        ours = BarometerFactor(X, V, Slot.of(B, 0), Slot.of(None, 0.0), [0.0], [h], rng.normal(size=3),
                               rng.normal(size=3), G, gtsam.noiseModel.Isotropic.Sigma(1, sigma)).gtsam_factor()
        np.testing.assert_allclose(ours.whitenedError(values), theirs.whitenedError(up), rtol=1e-12, atol=1e-12)
        assert ours.error(values) == pytest.approx(theirs.error(up), rel=1e-12)
        mine, gt = _blocks(ours.linearize(values), _dims(values)), theirs.linearize(up).jacobian()[0]
        np.testing.assert_allclose(np.hstack([mine[X], mine[B]]), gt, atol=1e-12)
        # the NED pose given to GTSAM unchanged reads depth for height: off by 2 p_z
        ned = gtsam.Values(up)
        ned.update(X, values.atPose3(X))
        p_z = values.atPose3(X).translation()[2]
        np.testing.assert_allclose(theirs.unwhitenedError(ned) - ours.unwhitenedError(values), 2 * p_z, rtol=1e-9)


def _motion(rng):
    """A body turning at a constant rate under a constant world acceleration, from its state at
    the keyframe: ``(R(t), p(t))`` at time ``t`` from the keyframe, and the rate, force, velocity."""
    R_k, p_k = _tilted(rng, 0.3), np.array([3.0, -2.0, -12.0])
    v_k, a_w = rng.normal(size=3) * 2, rng.normal(size=3)
    axis, w = rng.normal(size=3), rng.uniform(0.5, 1.5)

    def state(t):
        return R_k @ rodrigues(axis, w * t), p_k + v_k * t + 0.5 * a_w * t * t

    f = R_k.T @ (a_w - np.array([0.0, 0.0, G]))
    return state, w * axis / np.linalg.norm(axis), f, v_k


def _keyframe(state, v_k, lag) -> gtsam.Values:
    R, p = state(0.0)
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(V, v_k)
    values.insert(D, np.array([lag]))
    return values


def test_barometer_against_an_independent_motion():
    """Samples stamped t_i, measured at t_i - δt along an exactly known motion: zero error at the
    true latency, a wrong one misses by about v_z δt."""
    rng = np.random.default_rng(41)
    state, omega, f, v_k = _motion(rng)
    v_k[2] = 3.0  # climbing or sinking fast enough to see the latency
    lag, bias = 0.05, 1.7
    stamps = np.linspace(-0.1, 0.1, 7)
    height = np.array([-state(t - lag)[1][2] + bias for t in stamps])
    values = _keyframe(state, v_k, lag)
    factor = BarometerFactor(X, V, Slot.of(None, bias), Slot.of(D, 0), stamps, height, omega, f, G,
                             gtsam.noiseModel.Unit.Create(len(stamps))).gtsam_factor()
    assert np.abs(factor.unwhitenedError(values)).max() < 1e-9
    values.update(D, np.array([0.0]))
    assert np.abs(factor.unwhitenedError(values)).min() > 0.5 * 3.0 * lag


# --- the range finder --------------------------------------------------------------------------

def test_range_finder_is_the_lecture_model_for_a_down_ray():
    """r = 0, u = e_z, z_g = 0: the predicted distance is ``-p_z / (cos θ cos φ)``."""
    rng = np.random.default_rng(50)
    for _ in range(20):
        values = _values(rng)
        pose = values.atPose3(X)
        roll, pitch = pose.rotation().roll(), pose.rotation().pitch()
        factor = RangeFinderFactor(X, V, Slot.of(None, np.zeros(3)), Slot.of(None, 0.0), Slot.of(None, 0.0), [0.0],
                                   [0.0], [0.0, 0.0, 1.0], rng.normal(size=3), rng.normal(size=3), G,
                                   gtsam.noiseModel.Unit.Create(1))
        predicted = factor.evaluate(values)[0, 0]
        assert predicted == pytest.approx(-pose.translation()[2] / (np.cos(pitch) * np.cos(roll)), rel=1e-12)
        assert predicted > -pose.translation()[2]  # tilted: the slant range is longer


def test_range_finder_guard_zeroes_rays_that_miss_the_ground():
    rng = np.random.default_rng(51)
    values = _values(rng)
    values.update(X, gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, -10.0])))
    u = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.01], [0.0, 0.3, -1.0], [0.2, 0.0, 1.0]])
    factor = RangeFinderFactor(X, V, Slot.of(L, 0), Slot.of(Z, 0), Slot.of(D, 0), np.zeros(4), np.full(4, 10.0), u,
                               np.zeros(3), [0, 0, -G], G, gtsam.noiseModel.Unit.Create(4))
    out = factor.evaluate(values)
    assert np.all(out[1:3] == 0)  # near horizontal, pointing up
    assert np.all(out[[0, 3], 13] != 0) and np.all(out[[0, 3], 6] != 0)  # the rays that hit: d/dz_g, d/dp_z
    _check_jacobians(factor.gtsam_factor(), values, (X, V, L, Z, D))


def _hit(s: np.ndarray, ray_world: np.ndarray, z_g: float) -> float:
    """Distance along a world ray from s to the plane z = z_g, by stepping to it: a check on the
    closed form that does not use it (bisection on the height left along the ray)."""
    lo, hi = 0.0, 1.0
    while s[2] + hi * ray_world[2] < z_g:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if s[2] + mid * ray_world[2] < z_g else (lo, mid)
    return 0.5 * (lo + hi)


def test_range_finder_against_an_independent_motion():
    rng = np.random.default_rng(52)
    state, omega, f, v_k = _motion(rng)
    lag, arm, z_g = 0.04, np.array([0.1, -0.05, 0.2]), 1.5
    stamps = np.linspace(-0.1, 0.1, 5)
    u = np.array([0.0, 0.0, 1.0]) + rng.normal(size=(5, 3)) * 0.2
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    distance = []
    for t, ui in zip(stamps, u):
        R, p = state(t - lag)
        distance.append(_hit(p + R @ arm, R @ ui, z_g))
    values = _keyframe(state, v_k, lag)
    factor = RangeFinderFactor(X, V, Slot.of(None, arm), Slot.of(None, z_g), Slot.of(D, 0), stamps, distance, u,
                               omega, f, G, gtsam.noiseModel.Unit.Create(5)).gtsam_factor()
    assert np.abs(factor.unwhitenedError(values)).max() < 1e-9
    values.update(D, np.array([-lag]))
    assert np.abs(factor.unwhitenedError(values)).max() > 0.05


# --- the laser scan ----------------------------------------------------------------------------

def _scan(R: np.ndarray, p: np.ndarray, angles: np.ndarray, arm=np.zeros(3), z_g=0.0) -> np.ndarray:
    """Ranges of a scan over the plane z = z_g, each beam intersected in the world."""
    s = p + R @ arm
    rays = [R @ DOWN @ np.array([np.cos(a), np.sin(a), 0.0]) for a in angles]
    return np.array([_hit(s, r, z_g) for r in rays])


def _laser(angles, ranges, arm=np.zeros(3), z_g=0.0):
    return LaserScanFactor(X, V, Slot.of(None, arm), Slot.of(None, z_g), Slot.of(None, 0.0), 0.0, angles, ranges,
                           DOWN, np.zeros(3), [0, 0, -G], G, gtsam.noiseModel.Unit.Create(len(angles))).gtsam_factor()


def _lecture_prediction(values) -> float:
    """``-p_z / (cos θ cos φ)``: a range finder looking along e_z, predicted distance."""
    fac = RangeFinderFactor(X, V, Slot.of(None, np.zeros(3)), Slot.of(None, 0.0), Slot.of(None, 0.0), [0.0], [0.0],
                            [0, 0, 1.0], np.zeros(3), [0, 0, -G], G, gtsam.noiseModel.Unit.Create(1))
    return float(fac.evaluate(values)[0, 0])


def _pose(R, p) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(V, np.zeros(3))
    return values


ANGLES = np.deg2rad(np.arange(-40.0, 40.5, 2.5))
PSI_MAX = np.deg2rad(30.0)


def test_laser_scan_level_vehicle_both_models_give_the_height():
    rng = np.random.default_rng(60)
    h = rng.uniform(3, 20)
    R, p = rodrigues([0, 0, 1], rng.uniform(-3, 3)), np.array([4.0, 5.0, -h])
    ranges = _scan(R, p, ANGLES)
    assert ranges.max() > h * 1.2  # the outer beams are slanted
    values = _pose(R, p)
    assert lecture_height(ANGLES, ranges, PSI_MAX) == pytest.approx(h, rel=1e-12)
    assert _lecture_prediction(values) == pytest.approx(h, rel=1e-12)
    assert np.abs(_laser(ANGLES, ranges).unwhitenedError(values)).max() < 1e-9


@pytest.mark.parametrize("roll", [0.1, -0.2, 0.3])
def test_laser_scan_tilted_vehicle_per_beam_exact_average_biased(roll):
    """Rolled about the body x axis, the normal of the scan plane: beam ψ is ψ - φ off the
    vertical, so d cos ψ = h cos ψ / cos(ψ - φ), whose mean is not the lecture's h / cos φ."""
    rng = np.random.default_rng(61)
    h, yaw = rng.uniform(3, 20), rng.uniform(-3, 3)
    R, p = rodrigues([0, 0, 1], yaw) @ rodrigues([1, 0, 0], roll), np.array([1.0, -2.0, -h])
    ranges = _scan(R, p, ANGLES)
    values = _pose(R, p)
    assert np.abs(_laser(ANGLES, ranges).unwhitenedError(values)).max() < 1e-9
    averaged_error = lecture_height(ANGLES, ranges, PSI_MAX) - _lecture_prediction(values)
    keep = np.abs(ANGLES) <= PSI_MAX
    predicted = np.mean(h * np.cos(ANGLES[keep]) / np.cos(ANGLES[keep] - roll)) - h / np.cos(roll)
    assert averaged_error == pytest.approx(predicted, rel=1e-9)
    assert abs(averaged_error) > 1e-3 * h  # the bias is real: well above the per-beam model's


def test_laser_scan_pitch_in_the_scan_plane_leaves_the_average_exact():
    """Pitched about the body y axis, which lies in the scan plane: every beam's (R u)_z is
    cos θ cos ψ, so d cos ψ = h / cos θ for all beams and the lecture's average is exact."""
    h, pitch = 8.0, 0.25
    R, p = rodrigues([0, 1, 0], pitch), np.array([0.0, 0.0, -h])
    ranges = _scan(R, p, ANGLES)
    values = _pose(R, p)
    assert lecture_height(ANGLES, ranges, PSI_MAX) - _lecture_prediction(values) == pytest.approx(0.0, abs=1e-9)
    assert np.abs(_laser(ANGLES, ranges).unwhitenedError(values)).max() < 1e-9


def test_laser_scan_general_tilt_lever_arm_and_ground():
    rng = np.random.default_rng(62)
    for _ in range(5):
        R, p = _tilted(rng, 0.4), np.r_[rng.normal(size=2), -rng.uniform(3, 20)]
        arm, z_g = rng.normal(size=3) * 0.2, rng.uniform(-1, 1)
        ranges = _scan(R, p, ANGLES, arm, z_g)
        values = _pose(R, p)
        assert np.abs(_laser(ANGLES, ranges, arm, z_g).unwhitenedError(values)).max() < 1e-9
        assert np.abs(_laser(ANGLES, ranges, arm, z_g + 0.1).unwhitenedError(values)).min() > 0.09


# --- the in-flight magnetometer ----------------------------------------------------------------

def test_magnetometer_flight_against_a_rotating_body():
    """A body turning about a fixed axis reads the Earth field through a mounted magnetometer with
    hard iron; samples stamped t_i measured at t_i - δt. Zero error at the truth; ignoring the
    latency misses by about |ω| |m| δt."""
    rng = np.random.default_rng(70)
    axis, w = rng.normal(size=3), 1.3
    R0 = rodrigues(rng.normal(size=3), 0.7)
    m_e, hard, lag = np.array([0.21, -0.01, 0.43]), np.array([0.05, -0.02, 0.08]), 0.03
    R_bm = rodrigues(rng.normal(size=3), 0.4)
    t_k = 2.0
    stamps = t_k + np.linspace(-0.1, 0.1, 8)
    R_at = lambda t: R0 @ rodrigues(axis, w * t)  # noqa: E731
    m = np.array([R_bm.T @ R_at(t - lag).T @ m_e + hard for t in stamps])
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R_at(t_k)), rng.normal(size=3) * 100))
    values.insert(D, np.array([lag]))
    values.insert(A, gtsam.Rot3(R_bm))
    omega = w * axis / np.linalg.norm(axis)
    factor = MagnetometerFlightFactor(X, Slot.of(None, m_e), Slot.of(None, hard), RotSlot.of(A), Slot.of(D, 0),
                                      stamps - t_k, m, omega, gtsam.noiseModel.Unit.Create(3 * len(stamps)))
    e = factor.gtsam_factor().unwhitenedError(values)
    assert e.shape == (3 * len(stamps),) and np.abs(e).max() < 1e-12
    values.update(D, np.array([0.0]))
    miss = factor.gtsam_factor().unwhitenedError(values).reshape(-1, 3)  # sample-major rows
    expected = np.array([R_bm.T @ (R_at(t).T - R_at(t - lag).T) @ m_e for t in stamps])
    np.testing.assert_allclose(miss, expected, atol=1e-12)
    assert np.linalg.norm(miss, axis=1).min() > 0.5 * w * np.linalg.norm(m_e) * lag * 0.3


def test_magnetometer_flight_motor_current_against_a_rotating_body():
    """The same turning body, its battery current swinging between about 4 and 36 A, the motor
    field ``c I`` added in the magnetometer's axes. Zero error at the truth; a wrong ``c'`` misses
    by exactly ``(c' - c) I_i`` at sample i (the model is linear in c); ignoring the term misses by
    ``-c I_i``. ArduPilot's correction with ``COMPASS_MOT = -1000 R_bm c`` (mGauss/A), added to
    its rotated field in milligauss, leaves the interference-free field."""
    rng = np.random.default_rng(71)
    axis, w = rng.normal(size=3), 0.9
    R0 = rodrigues(rng.normal(size=3), 1.1)
    m_e, hard, lag = np.array([0.19, 0.02, 0.47]), np.array([-0.03, 0.04, 0.01]), 0.02
    c = np.array([0.8e-3, -1.5e-3, 2.4e-3])  # gauss per ampere: 2.9 mG/A, 0.1 G at 36 A
    R_bm = rodrigues(rng.normal(size=3), 0.6)
    t_k = 5.0
    stamps = t_k + np.linspace(-0.2, 0.2, 11)
    current = 20.0 + 16.0 * np.sin(7.0 * (stamps - t_k) + 0.4)  # amperes, at each sample
    R_at = lambda t: R0 @ rodrigues(axis, w * t)  # noqa: E731
    clean = np.array([R_bm.T @ R_at(t - lag).T @ m_e + hard for t in stamps])
    m = clean + current[:, None] * c
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R_at(t_k)), rng.normal(size=3)))
    values.insert(D, np.array([lag]))
    values.insert(A, gtsam.Rot3(R_bm))
    values.insert(C, c)
    omega = w * axis / np.linalg.norm(axis)
    factor = MagnetometerFlightFactor(X, Slot.of(None, m_e), Slot.of(None, hard), RotSlot.of(A), Slot.of(D, 0),
                                      stamps - t_k, m, omega, gtsam.noiseModel.Unit.Create(3 * len(stamps)),
                                      motor=Slot.of(C, 0), current=current).gtsam_factor()
    assert np.abs(factor.unwhitenedError(values)).max() < 1e-12
    wrong = c + np.array([1e-3, 0.5e-3, -2e-3])
    values.update(C, wrong)
    miss = factor.unwhitenedError(values).reshape(-1, 3)
    np.testing.assert_allclose(miss, current[:, None] * (wrong - c), atol=1e-12)
    assert np.linalg.norm(miss, axis=1).min() > 3.0 * np.linalg.norm(wrong - c)  # I_i > 3 A throughout
    plain = MagnetometerFlightFactor(X, Slot.of(None, m_e), Slot.of(None, hard), RotSlot.of(A), Slot.of(D, 0),
                                     stamps - t_k, m, omega, gtsam.noiseModel.Unit.Create(3 * len(stamps)))
    np.testing.assert_allclose(plain.gtsam_factor().unwhitenedError(values).reshape(-1, 3), -current[:, None] * c,
                               atol=1e-12)
    compass_mot = -1000.0 * R_bm @ c  # mGauss/A, body frame
    ardupilot_field = 1000.0 * m @ R_bm.T + current[:, None] * compass_mot  # correct_field: mag += mot * I
    np.testing.assert_allclose(ardupilot_field, 1000.0 * clean @ R_bm.T, atol=1e-9)


# --- the registry and configs ------------------------------------------------------------------

def test_registered_and_built_from_config():
    rng = np.random.default_rng(80)
    values = _values(rng)
    omega, f, tau0 = _carry(rng)

    def bind(key, value):
        return Binding(key, tuple(f"c{i}" for i in range(np.size(value))), np.atleast_1d(value))

    pv = {"pose": bind(X, np.zeros(6)), "velocity": bind(V, np.zeros(3))}
    common = {"omega": omega, "f": f, "gravity": G, "tau0": tau0, "sigma": 0.5}
    baro = get_factor("barometer").from_config({**pv, "bias": bind(B, [0.0])},
                                               {**common, "height": np.full(6, 12.0), "time_offset": [0.02]})
    direct = BarometerFactor(X, V, Slot.of(B, 0), Slot.of(None, 0.02), tau0, np.full(6, 12.0), omega, f, G,
                             gtsam.noiseModel.Isotropic.Sigma(6, 0.5))
    np.testing.assert_allclose(baro.evaluate(values), direct.evaluate(values))
    assert baro.gtsam_factor().error(values) == pytest.approx(direct.gtsam_factor().error(values))

    rf = get_factor("range_finder").from_config({**pv, "ground": bind(Z, [0.0])}, {**common, "distance": np.full(6, 9.0)})
    assert list(rf.gtsam_factor().keys()) == [X, V, Z]
    assert rf.evaluate(values).shape == (6, 15)

    ls = get_factor("laser_scan").from_config(pv, {**common, "tau0": 0.01, "angles": ANGLES,
                                                   "ranges": np.full(len(ANGLES), 9.0)})
    np.testing.assert_allclose(ls.direction[len(ANGLES) // 2], [0, 0, 1], atol=1e-12)  # ψ = 0 straight down
    assert ls.evaluate(values).shape == (len(ANGLES), 15)

    mag = get_factor("magnetometer_flight").from_config(
        {"pose": pv["pose"], "rotation": Binding(A, ("rx", "ry", "rz"), np.eye(3)), "field": bind(M, np.zeros(3))},
        {"m": rng.normal(size=(6, 3)), "tau0": tau0, "omega": omega, "sigma": [0.01, 0.01, 0.02]})
    assert list(mag.gtsam_factor().keys()) == [X, M, A]
    np.testing.assert_allclose(mag.noise.sigmas(), np.tile([0.01, 0.01, 0.02], 6))
    assert mag.evaluate(values).shape == (18, 17)
    values.insert(C, np.array([1e-3, 0.0, -1e-3]))
    motor = get_factor("magnetometer_flight").from_config(
        {"pose": pv["pose"], "motor": bind(C, np.zeros(3))},
        {"m": rng.normal(size=(6, 3)), "tau0": tau0, "sigma": 0.01, "current": np.linspace(5, 30, 6)})
    assert list(motor.gtsam_factor().keys()) == [X, C]
    np.testing.assert_allclose(motor.evaluate(values)[:, 17:20], np.kron(np.linspace(5, 30, 6)[:, None], np.eye(3)))
