"""A simulated multicopter flight with known truth: IMU and GPS (lever arm, latency, bias, outliers),
barometer, downward range finder, 2D laser scanner, magnetometer (with the motors' current
interference) and battery current.

This is the reference the flight estimator is tested against, so its physics is written here on
its own: nothing from the estimator (calibgraph.factors, graph, GTSAM preintegration) is used.

Frames and conventions
----------------------
World NED (x north, y east, z down), a local tangent plane at ``origin`` (WGS84); body FRD.
``R`` (= R_wb) takes body vectors to the world; quaternions are Hamilton ``[w, x, y, z]``, body to
world. Gravity in the world is ``g_w = [0, 0, +g]``. Time is seconds (float64) on the log clock,
which is the IMU's clock and the truth's time; the simulation starts at t = 0.

Trajectory (analytic, so every derivative is exact)
---------------------------------------------------
``p(t) = p0 - h s(t) e_z + S(tau(t)) - S(t0)``: ``s`` is a degree-9 smooth step from 0 to 1 over
``[t0, t0 + takeoff_s]`` (t0 = ``still_s``; its first four derivatives vanish at both ends, so p is
C4), ``h`` the climb (``altitude_m``), ``S`` a sum of sinusoids (a figure-eight, a circle and four
shorter waves in the horizontal, scaled so that |S'| <= max_speed and |S''| <= max_accel; two small
vertical waves), and ``tau(t) = t0 + integral_t0^t s`` the path's own time (``tau' = s``: the path
starts from rest and gathers pace during the take-off). Velocity, acceleration and jerk follow by
the chain rule. Before t0 the vehicle is still and level on the ground at p0 = 0. Yaw:
``psi(t) = psi0 + Y(tau) - Y(t0)``, ``Y`` a constant turn rate (``yaw_rate_deg_s``, either way)
plus two sinusoids, so the heading goes round the full circle.

Attitude follows the thrust (differential flatness): the specific force ``f_w = a_w - g_w`` lies
along body -z, ``b3 = -f_w / |f_w|``; ``b1 = (y_c x b3) / |y_c x b3|`` with ``y_c = [-sin psi,
cos psi, 0]`` (so psi is the ZYX yaw), ``b2 = b3 x b1``, ``R = [b1 b2 b3]``. The body rate follows
analytically from the jerk and the yaw rate: ``[omega]x = R^T dR/dt``, i.e. ``omega = [b3 . b2',
b1 . b3', b2 . b1']``.

Sensors
-------
IMU (at the body origin), sample k stamped ``t_k``: ``accel_k = q(f_k + b_a(t_k) + n_a)``,
``gyro_k = q(w_k + b_g(t_k) + n_g)``, where ``f = R^T (a_w - g_w)`` (at rest ``[0, 0, -g]``) and
``w`` is the body rate; with ``imu.sample: average`` (default) ``f_k, w_k`` are the means of the
true signals over ``[t_k, t_{k+1}]`` (the interval a preintegrator applies sample k over), with
``point`` their values at ``t_k``. ``n`` is white, sigma = density * sqrt(rate_hz) per sample and
axis; ``b`` a random walk from ``*_bias_start`` (increment sigma = random_walk * sqrt(dt)); ``q``
rounds to a multiple of the LSB. Jitter: the sample instants deviate from the nominal grid by
N(0, jitter_s) (clipped to a quarter period); the stamps are the true instants (to 1 µs).

GPS, a fix stamped ``t`` (its own 10 Hz grid with a random phase, to 1 µs) measures at the true
time ``tau = t - dt`` (dt = ``time_offset_s``, positive: the GPS is late):
``p_fix = p(tau) + R(tau) r + b_p(tau) + n``, ``v_fix = v(tau) + R(tau) (omega(tau) x r) + n_v``,
``r`` the lever arm (body, m), ``b_p`` a 3-D random walk from 0 (``bias_random_walk`` m/sqrt(s),
piecewise linear between 100 Hz knots), ``n`` white (sigma_h_m north and east each, sigma_v_m
down); a share ``outlier_fraction`` of fixes jumps by ``outlier_m`` in a uniformly random
direction. Fixes go to WGS84 with pymap3d ``ned2geodetic`` about the origin: the altitude is the
ellipsoidal height.

The other sensors each have their own clock: ``rate_hz`` on a grid with a random phase (barometer and
range finder stamps whole ms, as MAVLink's ``time_boot_ms`` carries them; laser and magnetometer
whole µs; battery whole ms), kept where the stamp t and the measured instant tau = t - dt (dt = the
sensor's ``time_offset_s``; the battery has none) lie in the flight. Each draws from its own random
stream (SeedSequence children 4-7, after the four above, so adding them changed none of the IMU's
and GPS's numbers; the battery's is child 8, after those). Mounting
rotations are ``rpy_deg`` (roll, pitch, yaw), sensor frame to body, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

Barometer (at the IMU): the ISA troposphere ``P = P0 (1 - L h / T0)^(g0 M / (R L))`` (P0 101325 Pa,
T0 288.15 K, L 0.0065 K/m, M 0.0289644 kg/mol, R 8.31446 J/(mol K), g0 9.80665 m/s^2 whatever the
config's gravity) of the measured height ``h = origin.h_m - p_z(tau) + b_baro(t) + n``: origin.h_m
is taken as the altitude of p_z = 0; ``b_baro`` a random walk from ``bias_start_m`` (m/sqrt(s),
piecewise linear between 100 Hz knots), n white (``sigma_m``); a share ``spike_fraction`` of the
samples gets +-``spike_pa``; the pressure is rounded to ``lsb_pa``; the temperature is
``temperature_c`` plus noise.

The scene: the ground is the plane z = ``range.ground_z_m`` (NED): the vehicle stands on it at rest
with the IMU (p = 0) that far above it; ``range.obstacles`` are boxes [north, east, size, height]
standing on it (a square footprint of side size centred at north, east). Ray casting is exact
(plane: t = (z_g - o_z) / d_z for d_z > 0; boxes: the slab method).

Range finder: boresight the sensor's +z, ``d(tau) = R(tau) R_bs e_z`` from ``o = p(tau) + R(tau) r``;
the distance to the first surface, + noise; a share ``outlier_fraction`` replaced by a uniform
spurious short reading in [min_m, distance]; rounded to ``lsb_m``; then REP 117: below ``min_m``
-inf, beyond ``max_m`` (or no return) +inf.

Laser scanner (2D): beam j's direction ``[cos psi_j, sin psi_j, 0]`` in the scanner frame, psi_j
from -fov/2 to +fov/2 in beams - 1 equal steps; in the world ``R(tau) R_bl u_j`` from ``p(tau) +
R(tau) r``; every beam of a scan at the scan's tau (no sweep); + noise; +inf beyond max_m (no
return), -inf below min_m. The default ``rpy_deg`` [-90, -90, 0] gives ``R_bl = [[0, 1, 0], [0, 0,
1], [1, 0, 0]]``: the scanner's x is the body's down (psi = 0 looks straight down), its y the
body's forward (psi > 0 towards the nose), its z the body's right: the scan plane is the body's x-z
plane.

Battery current (the vehicle's, A): ``I(t) = idle_a + k(t) hover_a (|f(t)| / g)^1.5``, ``f = a_w - g_w``
the specific force (|f| = g in hover and at rest), ``k = 0`` before the take-off starts (t < t0: on
the ground with the motors off, only the avionics' ``idle_a``) and 1 from t0 on. The exponent is
momentum theory's: a rotor's power goes as its thrust^1.5, and at a constant battery voltage the
current as the power; so ``hover_a`` is the motors' draw at hover, on top of ``idle_a``, and the
current follows the manoeuvres (more in a climb or a hard turn, less in a descent). ``I`` is the
truth (analytic, at any time); the battery sensor reads ``q(I(t) + n)`` at its stamps (n white,
``sigma_a``; rounded to ``lsb_a``; clipped at 0).

Raw GNSS (``gnss_raw.enabled``): the pseudoranges, carrier phases, Doppler and C/N0 of the GPS
antenna ``p + R r`` (the GPS lever arm r) at a u-blox receiver's epochs, by
:func:`calibgraph.simulation.gnss.simulate` (its receiver clock, ionosphere, troposphere, noise,
outliers and loss of lock) from the orbits and clocks of a broadcast navigation file. Two clocks
besides the receiver's: GPS time of log-clock time t is ``gps_start + t (1 + log_clock_drift_ppm
1e-6)``, ``gps_start`` from ``log_start_unix`` (UTC) and the leap seconds; by default 00:10 GPST of
the navigation file's day. The antenna's NED path goes to ECEF with pymap3d ``ned2ecef`` about the
origin (which must be where the file's satellites were seen). Epoch k's time tag T_k (GRXH week and
rcvTime) is the receiver clock's reading, every 1 / rate_hz s; its true reception time is
``t_k = T_k - b_k / c`` (b the receiver clock bias); GRXH and GRXS carry TimeUS = the log-clock
time of t_k + ``time_offset_s``. The carrier's integer ambiguity of each arc is moved so that the
phase starts near the pseudorange, as u-blox does; the lock time counts from the arc's start.
The truth: ``truth_gnss.csv`` per epoch and truth.yaml's ``gnss_raw``; in memory
:class:`GnssRawData` (``session.gnss``). The GPS fixes' GWk/GMS are ``gps_time`` of their stamps.

Magnetometer: ``m = R_bm^T R(tau)^T m_e + b(t) + c I(tau) + n``, rounded to ``lsb``; m_e =
``field_ned_gauss``, ``b`` the hard iron in the magnetometer frame (a random walk from
``bias_start``), ``c`` = ``motor_c`` (gauss per ampere, magnetometer frame) the field of the power
wiring and motors, proportional to the true current I at the measured instant tau = t - dt (the
motors draw it whether or not the battery sensor is enabled: ``motor_c`` [0, 0, 0] for none); a
share ``nan_fraction`` of the samples is NaN (as drivers that publish NaN between updates).
"""

from __future__ import annotations

import csv
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np
from pydantic import Field, model_validator

from calibgraph.config import Strict, load_raw, validate
from calibgraph.output import atomic_directory, dump_yaml

LOG_START_UNIX = 1.7e9  # s: tlog record times, ROS header stamps and the bin's GPS week/time are this + t
GPS_EPOCH_UNIX = 315964800.0  # 1980-01-06T00:00:00Z
GPS_LEAP_S = 18.0  # GPS - UTC since 2017
# GPS - UTC (s) from the UTC instant (unix s) each value took effect (IERS Bulletin C).
GPS_UTC_LEAPS = ((820454400, 11), (867715200, 12), (915148800, 13), (1136073600, 14), (1230768000, 15),
                 (1341100800, 16), (1435708800, 17), (1483228800, 18))
ALIAS = "simulate_flight"  # the packaged config `calibgraph simulate flight` names
TRUTH_CSV_HEADER = ("t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,bax,bay,baz,bgx,bgy,bgz,gps_bn,gps_be,gps_bd,"
                    "baro_bias,bmx,bmy,bmz,current")
GPS_BIAS_KNOT_HZ = 100.0
_GAUSS_NODES = 5  # Gauss-Legendre nodes per IMU interval for the averages (exact to degree 9)

Vec3 = tuple[float, float, float]


# -- config ---------------------------------------------------------------------------------------


class FlightImuConfig(Strict):
    rate_hz: float = Field(200.0, gt=0)
    jitter_s: float = Field(2e-5, ge=0, description="std of the sample instants about the nominal grid")
    sample: Literal["average", "point"] = "average"
    accel_noise_density: float = Field(2e-3, ge=0, description="m/s^2/sqrt(Hz)")
    gyro_noise_density: float = Field(2e-4, ge=0, description="rad/s/sqrt(Hz)")
    accel_random_walk: float = Field(3e-4, ge=0, description="m/s^2/s/sqrt(Hz) = m/s^2/sqrt(s)")
    gyro_random_walk: float = Field(2e-5, ge=0, description="rad/s/s/sqrt(Hz) = rad/s/sqrt(s)")
    accel_bias_start: Vec3 = (0.05, -0.04, 0.08)
    gyro_bias_start: Vec3 = (0.003, -0.002, 0.001)
    accel_lsb: float = Field(0.0024, ge=0, description="m/s^2; 0 = no quantisation")
    gyro_lsb: float = Field(0.00107, ge=0, description="rad/s; 0 = no quantisation")


class FlightGpsConfig(Strict):
    rate_hz: float = Field(10.0, gt=0, le=100)
    lever_arm: Vec3 = (0.10, -0.05, -0.25)
    time_offset_s: float = Field(0.06, ge=-1.0, le=1.0)
    sigma_h_m: float = Field(0.15, ge=0)
    sigma_v_m: float = Field(0.3, ge=0)
    bias_random_walk: float = Field(0.02, ge=0, description="m/sqrt(s)")
    velocity_sigma: float = Field(0.05, ge=0, description="m/s per axis")
    outlier_fraction: float = Field(0.005, ge=0, le=0.5)
    outlier_m: float = Field(5.0, ge=0)


class FlightBaroConfig(Strict):
    enabled: bool = True
    rate_hz: float = Field(50.0, gt=0, le=1000)
    time_offset_s: float = Field(0.02, ge=-1.0, le=1.0, description="s, latency: a sample stamped t measures at t - dt")
    sigma_m: float = Field(0.1, ge=0, description="m, white noise on the height")
    bias_start_m: float = Field(1.5, description="m, the height bias at t = 0")
    bias_random_walk: float = Field(0.05, ge=0, description="m/sqrt(s)")
    lsb_pa: float = Field(1.0, ge=0, description="Pa; 0 = no quantisation")
    spike_fraction: float = Field(0.002, ge=0, le=0.5)
    spike_pa: float = Field(300.0, ge=0)
    temperature_c: float = Field(20.0, ge=-60, le=80)
    temperature_sigma_c: float = Field(0.1, ge=0)


Obstacle = tuple[float, float, float, float]  # north m, east m, size m (square footprint), height m


class FlightRangeConfig(Strict):
    enabled: bool = True
    rate_hz: float = Field(20.0, gt=0, le=1000)
    lever_arm: Vec3 = (0.05, 0.02, 0.08)
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    time_offset_s: float = Field(0.01, ge=-1.0, le=1.0)
    sigma_m: float = Field(0.02, ge=0)
    lsb_m: float = Field(0.01, ge=0)
    min_m: float = Field(0.05, ge=0)
    max_m: float = Field(40.0, gt=0)
    fov_deg: float = Field(3.0, gt=0, lt=180)
    outlier_fraction: float = Field(0.01, ge=0, le=0.5)
    ground_z_m: float = Field(0.15, ge=0, le=10)
    obstacles: list[Obstacle] = Field(default_factory=lambda: [(8.0, 6.0, 5.0, 2.5)])

    @model_validator(mode="after")
    def _sound(self):
        if self.min_m >= self.max_m:
            raise ValueError(f"min_m ({self.min_m}) must be below max_m ({self.max_m})")
        for i, (n, e, size, height) in enumerate(self.obstacles):
            if size <= 0 or height <= 0:
                raise ValueError(f"obstacles[{i}]: size_m and height_m must be positive")
            if abs(n) < size / 2 and abs(e) < size / 2:
                raise ValueError(f"obstacles[{i}] covers the take-off point (north 0, east 0)")
        return self


class FlightLaserConfig(Strict):
    enabled: bool = True
    rate_hz: float = Field(10.0, gt=0, le=100)
    beams: int = Field(180, ge=2, le=4096)
    fov_deg: float = Field(180.0, gt=0, le=360)
    rpy_deg: Vec3 = (-90.0, -90.0, 0.0)
    lever_arm: Vec3 = (-0.05, 0.0, 0.1)
    time_offset_s: float = Field(0.0, ge=-1.0, le=1.0)
    min_m: float = Field(0.02, ge=0)
    max_m: float = Field(30.0, gt=0)
    sigma_m: float = Field(0.01, ge=0)

    @model_validator(mode="after")
    def _sound(self):
        if self.min_m >= self.max_m:
            raise ValueError(f"min_m ({self.min_m}) must be below max_m ({self.max_m})")
        return self


class FlightMagConfig(Strict):
    enabled: bool = True
    rate_hz: float = Field(50.0, gt=0, le=1000)
    field_ned_gauss: Vec3 = (0.215, 0.014, 0.433)
    rpy_deg: Vec3 = (0.5, -1.0, 2.0)
    bias_start: Vec3 = (0.05, -0.03, 0.02)
    bias_random_walk: float = Field(2e-4, ge=0, description="gauss/sqrt(s)")
    sigma: float = Field(0.002, ge=0, description="gauss per axis")
    time_offset_s: float = Field(0.0, ge=-1.0, le=1.0)
    nan_fraction: float = Field(0.0, ge=0, le=0.5)
    lsb: float = Field(0.0015, ge=0, description="gauss; 0 = no quantisation")
    motor_c: Vec3 = Field((0.0006, -0.0004, 0.0010),
                          description="gauss per ampere, magnetometer frame: the reading adds motor_c * I(t - "
                                      "time_offset_s), I the true battery current; [0, 0, 0] = no interference")


class FlightBatteryConfig(Strict):
    enabled: bool = True
    rate_hz: float = Field(10.0, gt=0, le=1000)
    idle_a: float = Field(1.0, ge=0, le=1000, description="A, the avionics' draw: all of it before the take-off "
                                                            "(motors off), the constant part in flight")
    hover_a: float = Field(20.0, ge=0, le=1000, description="A, the motors' draw at hover (|f| = g), on top of idle_a; "
                                                              "in flight they draw hover_a (|f| / g)^1.5")
    sigma_a: float = Field(0.3, ge=0, description="A, white noise on the reading")
    lsb_a: float = Field(0.01, ge=0, description="A; 0 = no quantisation (MAVLink's current_battery is in cA)")


class OriginConfig(Strict):
    lat_deg: float = Field(47.397742, ge=-89.9, le=89.9)
    lon_deg: float = Field(8.545594, ge=-180, le=180)
    h_m: float = Field(488.0, ge=-500, le=10000, description="ellipsoidal height")


class TrajectoryConfig(Strict):
    altitude_m: float = Field(10.0, ge=0)
    takeoff_s: float = Field(8.0, gt=0)
    max_speed: float = Field(6.0, gt=0, le=20)
    max_accel: float = Field(3.0, gt=0, le=6)
    yaw_rate_deg_s: float = Field(15.0, ge=0, le=90)


class FlightGnssClockConfig(Strict):
    """The GNSS receiver's clock (:class:`calibgraph.simulation.gnss.ReceiverClock`)."""

    bias_m: float = Field(2.0e4, ge=-1.5e5, le=1.5e5, description="m, c dt_r at the first epoch")
    drift_mps: float = Field(0.3, ge=-100, le=100, description="m/s, the clock's drift at the first epoch")
    q_bias: float = Field(0.01, ge=0, description="m^2/s, white frequency noise")
    q_drift: float = Field(0.04, ge=0, description="m^2/s^3, random-walk frequency noise")
    jump_at_s: float | None = Field(None, description="s on the log clock from which the receiver clock is jump_s "
                                                      "ahead (a clock-steering receiver's reset); null: none")
    jump_s: float = Field(1.0e-3, ge=-1e-2, le=1e-2)


class FlightGnssRawConfig(Strict):
    """Raw GNSS measurements of the GPS antenna (GRXH/GRXS in session.bin), simulated by
    :mod:`calibgraph.simulation.gnss` from a broadcast navigation file."""

    enabled: bool = False
    navigation: str | None = Field(None, description="path of the broadcast navigation file (RINEX) the "
                                                     "satellites' orbits and clocks come from")
    rate_hz: float = Field(1.0, gt=0, le=20, description="epochs per second on the receiver clock")
    systems: list[Literal["G", "E", "C", "J", "R"]] = Field(default_factory=lambda: ["G"])
    time_offset_s: float = Field(0.0, ge=-1.0, le=1.0, description="s, latency of the log stamps: an epoch "
                                 "received at log time t is logged with TimeUS = t + time_offset_s")
    log_clock_drift_ppm: float = Field(0.0, ge=-1000, le=1000, description="the log clock's rate error: GPS time "
                                       "= gps_start + t (1 + ppm 1e-6)")
    noise_scale: float = Field(1.0, ge=0, description="times the receiver noise sqrt(0.3^2 + 0.3^2 / sin^2 el) m")
    sisre_m: float = Field(0.0, ge=0, description="m, a constant range error per satellite (orbit and clock)")
    outliers: int = Field(0, ge=0, description="epochs with one outlier on a satellite above 15 deg")
    outlier_m: tuple[float, float] = Field((30.0, 100.0), description="m, the outliers' range (uniform)")
    mask_deg: float = Field(5.0, ge=0, le=60, description="deg, satellites below are not tracked")
    ionosphere: bool = True
    troposphere: bool = True
    doppler: bool = True
    doppler_sigma: float = Field(0.05, ge=0, description="m/s, white noise on the range rate")
    lli_probability: float = Field(0.0, ge=0, le=1, description="share of measurements with a loss of lock")
    clock: FlightGnssClockConfig = Field(default_factory=FlightGnssClockConfig)

    @model_validator(mode="after")
    def _sound(self):
        if self.enabled and not self.navigation:
            raise ValueError("navigation: a broadcast navigation file (RINEX .n / .rnx) is needed with enabled: true")
        period_ms = 1e3 / self.rate_hz
        if abs(period_ms - round(period_ms)) > 1e-9:
            raise ValueError(f"rate_hz ({self.rate_hz:g}) must give whole milliseconds between epochs")
        if not self.outlier_m[0] <= self.outlier_m[1]:
            raise ValueError("outlier_m: [low, high] with low <= high")
        return self


class FlightSimulateConfig(Strict):
    simulate: Literal["flight"] = "flight"
    seed: int = 0
    duration_s: float = Field(120.0, gt=0)
    log_start_unix: float | None = Field(None, ge=315964800.0, le=4.1e9,
                                         description="UTC (unix s) of t = 0 on the log clock; null: 1.7e9, or "
                                                     "with gnss_raw 00:10 GPST of its navigation file's day")
    still_s: float = Field(5.0, ge=0)
    gravity: float = Field(9.80665, ge=9.7, le=9.9)
    imu: FlightImuConfig = Field(default_factory=FlightImuConfig)
    gps: FlightGpsConfig = Field(default_factory=FlightGpsConfig)
    origin: OriginConfig = Field(default_factory=OriginConfig)
    trajectory: TrajectoryConfig = Field(default_factory=TrajectoryConfig)
    baro: FlightBaroConfig = Field(default_factory=FlightBaroConfig)
    range: FlightRangeConfig = Field(default_factory=FlightRangeConfig)
    laser: FlightLaserConfig = Field(default_factory=FlightLaserConfig)
    mag: FlightMagConfig = Field(default_factory=FlightMagConfig)
    battery: FlightBatteryConfig = Field(default_factory=FlightBatteryConfig)
    gnss_raw: FlightGnssRawConfig = Field(default_factory=FlightGnssRawConfig)
    outputs: list[Literal["tlog", "bag", "bin"]] = Field(default_factory=lambda: ["tlog", "bag"])

    @model_validator(mode="after")
    def _flight_fits(self):
        if self.still_s + self.trajectory.takeoff_s >= self.duration_s:
            raise ValueError(f"duration_s ({self.duration_s}) must exceed still_s + trajectory.takeoff_s "
                             f"({self.still_s + self.trajectory.takeoff_s})")
        for name in ("gps", "baro", "range", "laser", "mag"):
            if abs(getattr(self, name).time_offset_s) >= self.duration_s / 2:
                raise ValueError(f"{name}.time_offset_s must be well inside the flight's duration")
        ground = self.range.ground_z_m
        for name in ("range", "laser"):
            sensor = getattr(self, name)
            if sensor.enabled and sensor.lever_arm[2] >= ground:
                raise ValueError(f"{name}.lever_arm z ({sensor.lever_arm[2]}) must be above the ground at rest: less "
                                 f"than range.ground_z_m ({ground}), the ground's NED z when the IMU is at z = 0")
        return self


# -- the analytic path ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Sinusoids:
    """``x(t) = sum_k amp_k sin(omega_k t + phase_k)``; ``amp`` (K, d)."""

    amp: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def __call__(self, t: np.ndarray, n: int = 0) -> np.ndarray:
        """The n-th time derivative at ``t`` (T,): (T, d). d^n/dt^n sin(wt + f) = w^n sin(wt + f + n pi/2)."""
        arg = np.multiply.outer(t, self.omega) + self.phase + n * np.pi / 2
        return (np.sin(arg) * self.omega ** n) @ self.amp

    def scaled(self, factor: float) -> "Sinusoids":
        return Sinusoids(self.amp * factor, self.omega, self.phase)


# s(x) = 126 x^5 - 420 x^6 + 540 x^7 - 315 x^8 + 70 x^9: 0 -> 1, derivatives 1..4 zero at both ends.
_STEP = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
_STEP_DERIVS = [_STEP.deriv(n) for n in range(4)]
_STEP_INTEGRAL = _STEP.integ()  # from 0; 1/2 at x = 1


def smooth_step(t: np.ndarray, t0: float, width: float, n: int = 0) -> np.ndarray:
    """The n-th time derivative of the step from 0 (t <= t0) to 1 (t >= t0 + width)."""
    x = (np.asarray(t, dtype=np.float64) - t0) / width
    inside = (x > 0) & (x < 1)
    out = np.where(x >= 1, 1.0 if n == 0 else 0.0, 0.0)
    out[inside] = _STEP_DERIVS[n](x[inside]) / width ** n
    return out


@dataclass(frozen=True)
class PathState:
    """The truth at times ``t`` (T,): position, velocity, acceleration, jerk (world, (T, 3)),
    R (T, 3, 3) body to world, omega (T, 3) body rate, f_b (T, 3) specific force in the body, yaw (T,)."""

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    jerk: np.ndarray
    R: np.ndarray
    omega: np.ndarray
    f_b: np.ndarray
    yaw: np.ndarray


def _unit_and_rate(c: np.ndarray, c_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u = c/|c| and du/dt = (c' - u (u . c')) / |c|."""
    norm = np.linalg.norm(c, axis=-1, keepdims=True)
    u = c / norm
    return u, (c_dot - u * np.sum(u * c_dot, axis=-1, keepdims=True)) / norm


def flat_attitude(f_w: np.ndarray, f_w_dot: np.ndarray, yaw: np.ndarray, yaw_rate: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """R (T, 3, 3) and the body rate omega (T, 3) of a vehicle whose specific force ``f_w`` (world)
    lies along body -z, with ZYX yaw ``yaw``; ``f_w_dot`` (the jerk) and ``yaw_rate`` give omega."""
    b3, b3_dot = _unit_and_rate(-f_w, -f_w_dot)
    zero = np.zeros_like(yaw)
    y_c = np.stack([-np.sin(yaw), np.cos(yaw), zero], axis=-1)
    y_c_dot = yaw_rate[:, None] * np.stack([-np.cos(yaw), -np.sin(yaw), zero], axis=-1)
    b1, b1_dot = _unit_and_rate(np.cross(y_c, b3), np.cross(y_c_dot, b3) + np.cross(y_c, b3_dot))
    b2 = np.cross(b3, b1)
    b2_dot = np.cross(b3_dot, b1) + np.cross(b3, b1_dot)
    R = np.stack([b1, b2, b3], axis=-1)  # columns: the body axes in the world
    omega = np.stack([np.sum(b3 * b2_dot, axis=-1), np.sum(b1 * b3_dot, axis=-1),
                      np.sum(b2 * b1_dot, axis=-1)], axis=-1)
    return R, omega


@dataclass(frozen=True)
class FlightPath:
    """The analytic flight: see the module docstring for the formulas."""

    t0: float
    takeoff_s: float
    p0: np.ndarray
    climb: float
    motion: Sinusoids  # S(t), 3-D
    yaw0: float
    yaw_rate: float  # rad/s, the constant part of Y
    yaw_wave: Sinusoids  # the sinusoids of Y, 1-D
    gravity: float

    def step(self, t: np.ndarray, n: int) -> np.ndarray:
        return smooth_step(t, self.t0, self.takeoff_s, n)

    def warp(self, t: np.ndarray) -> np.ndarray:
        """The path's own time tau(t) = t0 + integral of s from t0 to t: tau' = s, so the path starts
        from rest and reaches its full pace when the take-off ends."""
        t = np.asarray(t, dtype=np.float64)
        x = np.clip((t - self.t0) / self.takeoff_s, 0.0, 1.0)
        return self.t0 + self.takeoff_s * _STEP_INTEGRAL(x) + np.maximum(t - self.t0 - self.takeoff_s, 0.0)

    def position_derivatives(self, t: np.ndarray) -> list[np.ndarray]:
        """[p, v, a, jerk] at ``t``, by the chain rule on p = p0 - h s(t) e_z + S(tau(t)) - S(t0)
        (tau' = s, tau'' = s', tau''' = s'')."""
        t = np.asarray(t, dtype=np.float64)
        s0, s1, s2, s3 = (self.step(t, n)[:, None] for n in range(4))
        tau = self.warp(t)
        S0, S1, S2, S3 = (self.motion(tau, n) for n in range(4))
        ez = np.array([0.0, 0.0, self.climb])
        p = np.where(t[:, None] <= self.t0, self.p0, self.p0 + S0 - self.motion(np.array([self.t0])) - s0 * ez)
        v = S1 * s0 - s1 * ez
        a = S2 * s0 ** 2 + S1 * s1 - s2 * ez
        jerk = S3 * s0 ** 3 + 3 * S2 * s0 * s1 + S1 * s2 - s3 * ez
        return [p, v, a, jerk]

    def yaw(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """psi = psi0 + Y(tau) - Y(t0) and d psi / dt = Y'(tau) tau'."""
        t = np.asarray(t, dtype=np.float64)
        tau = self.warp(t)
        Y = self.yaw_rate * (tau - self.t0) + self.yaw_wave(tau)[:, 0] - self.yaw_wave(np.array([self.t0]))[0, 0]
        Y_dot = self.yaw_rate + self.yaw_wave(tau, 1)[:, 0]
        return np.where(t <= self.t0, self.yaw0, self.yaw0 + Y), Y_dot * self.step(t, 0)

    def state(self, t: np.ndarray) -> PathState:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        p, v, a, jerk = self.position_derivatives(t)
        psi, psi_dot = self.yaw(t)
        f_w = a - np.array([0.0, 0.0, self.gravity])
        R, omega = flat_attitude(f_w, jerk, psi, psi_dot)
        f_b = np.einsum("nji,nj->ni", R, f_w)  # R^T (a - g)
        return PathState(t, p, v, a, jerk, R, omega, f_b, psi)


def random_path(rng: np.random.Generator, cfg: FlightSimulateConfig) -> FlightPath:
    """A random flight: a figure-eight, a circle and shorter waves, scaled to the limits."""
    tr = cfg.trajectory
    waves: list[tuple[np.ndarray, float, float]] = []  # (amp 3-vector, omega, phase)

    def horizontal(angle: float) -> np.ndarray:
        return np.array([math.cos(angle), math.sin(angle), 0.0])

    # figure-eight: u A sin(w t + f) + u_perp B sin(2 w t + 2 f)
    w8, f8, a8 = 2 * np.pi / rng.uniform(20, 30), rng.uniform(0, 2 * np.pi), rng.uniform(0, np.pi)
    waves += [(25.0 * horizontal(a8), w8, f8), (10.0 * horizontal(a8 + np.pi / 2), 2 * w8, 2 * f8)]
    # a circle, turning either way
    wc, fc, turn = 2 * np.pi / rng.uniform(35, 60), rng.uniform(0, 2 * np.pi), rng.choice([-1.0, 1.0])
    waves += [(20.0 * horizontal(0.0), wc, fc + np.pi / 2), (20.0 * turn * horizontal(np.pi / 2), wc, fc)]
    # shorter waves along random horizontal directions
    for _ in range(4):
        waves.append((rng.uniform(0.5, 1.5) * horizontal(rng.uniform(0, 2 * np.pi)),
                      2 * np.pi / rng.uniform(4, 10), rng.uniform(0, 2 * np.pi)))
    horiz = Sinusoids(np.array([w[0] for w in waves]), np.array([w[1] for w in waves]),
                      np.array([w[2] for w in waves]))
    grid = np.arange(cfg.still_s, cfg.duration_s + 0.05, 0.05)
    speed = np.linalg.norm(horiz(grid, 1), axis=1).max()
    accel = np.linalg.norm(horiz(grid, 2), axis=1).max()
    horiz = horiz.scaled(min(tr.max_speed / speed, tr.max_accel / accel))
    vert = Sinusoids(np.array([[0, 0, 1.0], [0, 0, 0.5]]), 2 * np.pi / rng.uniform(10, 25, 2),
                     rng.uniform(0, 2 * np.pi, 2))
    motion = Sinusoids(np.vstack([horiz.amp, vert.amp]), np.concatenate([horiz.omega, vert.omega]),
                       np.concatenate([horiz.phase, vert.phase]))
    yaw_wave = Sinusoids(np.array([[0.6], [0.3]]), 2 * np.pi / rng.uniform(8, 20, 2), rng.uniform(0, 2 * np.pi, 2))
    return FlightPath(t0=cfg.still_s, takeoff_s=tr.takeoff_s, p0=np.zeros(3), climb=tr.altitude_m, motion=motion,
                      yaw0=float(rng.uniform(-np.pi, np.pi)),
                      yaw_rate=float(rng.choice([-1.0, 1.0]) * np.radians(tr.yaw_rate_deg_s)),
                      yaw_wave=yaw_wave, gravity=cfg.gravity)


# -- rotations (own helpers: a shared mistake must not pass) --------------------------------------


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Hamilton [w, x, y, z] of rotation matrices (T, 3, 3), sign-continuous along T, w >= 0 first."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    which = np.argmax(diag, axis=1)
    q = np.empty((len(R), 4))
    for i in range(4):  # Shepperd: divide by the largest component
        m = which == i
        if not m.any():
            continue
        r = R[m]
        if i == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack([s / 4, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                             (r[:, 1, 0] - r[:, 0, 1]) / s], axis=1)
        else:
            j, k = (i % 3), ((i + 1) % 3)  # the other two axes, cyclic after axis i-1
            a = i - 1
            s = 2.0 * np.sqrt(1.0 + 2 * r[:, a, a] - tr[m])
            comp = np.empty((m.sum(), 4))
            comp[:, 0] = (r[:, k, j] - r[:, j, k]) / s
            comp[:, 1 + a] = s / 4
            comp[:, 1 + j] = (r[:, j, a] + r[:, a, j]) / s
            comp[:, 1 + k] = (r[:, k, a] + r[:, a, k]) / s
            q[m] = comp
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if q[0, 0] < 0:
        q[0] = -q[0]
    flips = np.concatenate([[1.0], np.sign(np.sum(q[1:] * q[:-1], axis=1))])
    flips[flips == 0] = 1.0
    return q * np.cumprod(flips)[:, None]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (T, 3, 3) of Hamilton quaternions [w, x, y, z] (T, 4)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def euler_zyx(R: np.ndarray) -> np.ndarray:
    """(T, 3) roll, pitch, yaw (rad) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]), -np.arcsin(np.clip(R[:, 2, 0], -1, 1)),
                     np.arctan2(R[:, 1, 0], R[:, 0, 0])], axis=1)


# -- sensors --------------------------------------------------------------------------------------


def imu_instants(rng: np.random.Generator, rate_hz: float, duration_s: float, jitter_s: float) -> np.ndarray:
    """N + 1 sample instants (s, whole µs): ``k / rate + e_k``, e_k ~ N(0, jitter) clipped to a quarter
    period, e_0 = 0. The last one only closes the last sample's interval."""
    n = int(math.floor(duration_s * rate_hz + 1e-9)) + 1
    e = np.clip(rng.normal(0.0, jitter_s, n + 1), -0.25 / rate_hz, 0.25 / rate_hz) if jitter_s > 0 else np.zeros(n + 1)
    e[0] = 0.0
    return np.round((np.arange(n + 1) / rate_hz + e) * 1e6) / 1e6


def interval_means(path: FlightPath, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Means of the specific force f_b and the body rate over [t_k, t_{k+1}] (N = len(t) - 1),
    by Gauss-Legendre quadrature on the analytic path."""
    x, w = np.polynomial.legendre.leggauss(_GAUSS_NODES)
    h = np.diff(t)
    nodes = (t[:-1, None] + h[:, None] * (x + 1.0) / 2.0).reshape(-1)
    st = path.state(nodes)
    weights = (w / 2.0)[None, :, None]
    f = np.sum(st.f_b.reshape(len(h), _GAUSS_NODES, 3) * weights, axis=1)
    om = np.sum(st.omega.reshape(len(h), _GAUSS_NODES, 3) * weights, axis=1)
    return f, om


def random_walk(rng: np.random.Generator, start: Sequence[float], strength: float, dt: np.ndarray) -> np.ndarray:
    """b_0 = start, b_{k+1} = b_k + strength sqrt(dt_k) N(0, I): (len(dt) + 1, 3)."""
    steps = rng.normal(size=(len(dt), 3)) * (strength * np.sqrt(dt))[:, None]
    return np.asarray(start, dtype=np.float64) + np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)])


def quantise(x: np.ndarray, lsb: float) -> np.ndarray:
    return x if lsb <= 0 else np.round(x / lsb) * lsb


def imu_readings(rng: np.random.Generator, t: np.ndarray, force: np.ndarray, rate: np.ndarray, imu: Any
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An IMU's readings of the true specific force and body rate at its samples ``t``:
    ``accel = q(f + b_a(t) + n_a)``, ``gyro = q(omega + b_g(t) + n_g)``, the biases random walks
    from ``imu.*_bias_start`` (``*_random_walk`` per sqrt(s)), the noise white of ``*_noise_density``
    sqrt(rate_hz), q the rounding to ``*_lsb``. Returns accel, gyro, b_a, b_g."""
    dt = np.diff(t)
    b_a = random_walk(rng, imu.accel_bias_start, imu.accel_random_walk, dt)
    b_g = random_walk(rng, imu.gyro_bias_start, imu.gyro_random_walk, dt)
    n_a = rng.normal(size=(len(t), 3)) * imu.accel_noise_density * math.sqrt(imu.rate_hz)
    n_g = rng.normal(size=(len(t), 3)) * imu.gyro_noise_density * math.sqrt(imu.rate_hz)
    return quantise(force + b_a + n_a, imu.accel_lsb), quantise(rate + b_g + n_g, imu.gyro_lsb), b_a, b_g


@dataclass(frozen=True)
class BiasTrack:
    """A bias process b(t): a random walk at knots, piecewise linear between (the GPS position bias
    from 0, the barometer's height bias, the magnetometer's hard iron). ``knots`` (K, d); b(t) (T, d)."""

    knots_t: np.ndarray
    knots: np.ndarray  # (K, d)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return np.stack([np.interp(t, self.knots_t, self.knots[:, i]) for i in range(self.knots.shape[1])], axis=1)


GpsBias = BiasTrack  # the GPS position bias b_p(t): 3-D, from 0


def bias_track(rng: np.random.Generator, start: Sequence[float], strength: float, duration_s: float) -> BiasTrack:
    """A random walk from ``start`` (d values) at GPS_BIAS_KNOT_HZ knots over [0, duration_s]."""
    knots_t = np.arange(int(math.ceil(duration_s * GPS_BIAS_KNOT_HZ)) + 2) / GPS_BIAS_KNOT_HZ
    dims = len(start)
    steps = rng.normal(size=(len(knots_t) - 1, dims)) * (strength * np.sqrt(np.diff(knots_t)))[:, None]
    return BiasTrack(knots_t, np.asarray(start, dtype=np.float64) + np.vstack([np.zeros((1, dims)),
                                                                               np.cumsum(steps, axis=0)]))


def gps_stamps(rng: np.random.Generator, rate_hz: float, duration_s: float, offset_s: float) -> np.ndarray:
    """Fix stamps (whole µs) on the GPS's own grid, a random phase against the IMU's, kept where both
    the stamp and the measured instant (stamp - offset) lie inside [0, duration]."""
    phase = rng.uniform(0.0, 1.0 / rate_hz)
    t = np.round((phase + np.arange(int(duration_s * rate_hz) + 2) / rate_hz) * 1e6) / 1e6
    lo, hi = max(0.0, offset_s), min(duration_s, duration_s + offset_s)
    return t[(t >= lo) & (t <= hi)]


def ned_to_enu(x: np.ndarray) -> np.ndarray:
    return np.column_stack([x[:, 1], x[:, 0], -x[:, 2]])


def frd_to_flu(x: np.ndarray) -> np.ndarray:
    return np.column_stack([x[:, 0], -x[:, 1], -x[:, 2]])


# -- the new sensors: clocks, the atmosphere, rays, rotations -------------------------------------

ISA_P0 = 101325.0  # Pa, sea-level pressure
ISA_T0 = 288.15  # K, sea-level temperature
ISA_L = 0.0065  # K/m, the troposphere's lapse rate
ISA_M = 0.0289644  # kg/mol, molar mass of dry air
ISA_R = 8.31446  # J/(mol K), the gas constant
ISA_G = 9.80665  # m/s^2, the standard gravity of the ISA (not the config's gravity)
ISA_EXPONENT = ISA_G * ISA_M / (ISA_R * ISA_L)  # 5.2559


def isa_pressure(h: np.ndarray) -> np.ndarray:
    """ISA troposphere pressure (Pa) at altitude h (m above MSL): P0 (1 - L h / T0)^(g M / (R L))."""
    return ISA_P0 * (1.0 - ISA_L * np.asarray(h, dtype=np.float64) / ISA_T0) ** ISA_EXPONENT


def isa_altitude(p: np.ndarray) -> np.ndarray:
    """The inverse of :func:`isa_pressure`: altitude (m above MSL) of pressure p (Pa)."""
    return ISA_T0 / ISA_L * (1.0 - (np.asarray(p, dtype=np.float64) / ISA_P0) ** (1.0 / ISA_EXPONENT))


def rpy_matrix(rpy_deg: Sequence[float]) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) of (roll, pitch, yaw) in degrees: sensor frame to body."""
    r, p, y = np.radians(np.asarray(rpy_deg, dtype=np.float64))
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def sensor_stamps(rng: np.random.Generator, rate_hz: float, duration_s: float, offset_s: float,
                  ticks_per_s: float = 1e6) -> np.ndarray:
    """Stamps on a sensor's own grid ``phase + k / rate`` (a random phase, drawn first from ``rng``),
    rounded to the clock's tick (1e6: whole µs; 1e3: whole ms, as MAVLink's time_boot_ms carries
    them), kept where the stamp and the measured instant (stamp - offset) lie inside [0, duration]."""
    phase = rng.uniform(0.0, 1.0 / rate_hz)
    t = np.round((phase + np.arange(int(duration_s * rate_hz) + 2) / rate_hz) * ticks_per_s) / ticks_per_s
    lo, hi = max(0.0, offset_s), min(duration_s, duration_s + offset_s)
    return t[(t >= lo) & (t <= hi)]


def obstacle_boxes(obstacles: Sequence[Sequence[float]], ground_z: float) -> np.ndarray:
    """(K, 2, 3) NED corners lo, hi of the boxes [north, east, size, height] standing on the ground."""
    out = np.zeros((len(obstacles), 2, 3))
    for k, (n, e, size, height) in enumerate(obstacles):
        out[k, 0] = (n - size / 2, e - size / 2, ground_z - height)
        out[k, 1] = (n + size / 2, e + size / 2, ground_z)
    return out


RAY_CHUNK = 1 << 18


def cast_rays(origin: np.ndarray, direction: np.ndarray, ground_z: float, boxes: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Exact distances along unit rays (N, 3) from ``origin`` (N, 3), NED, to the first surface: the
    horizontal ground plane z = ground_z (hit only going down, d_z > 0) or a box (slab method; a ray
    starting inside a box reads 0). Returns the distance (inf: nothing hit) and what was hit (-1
    nothing, 0 the ground, k + 1 box k)."""
    n = len(origin)
    dist = np.full(n, np.inf)
    what = np.full(n, -1, dtype=np.int64)
    for a in range(0, n, RAY_CHUNK):
        o, d = origin[a:a + RAY_CHUNK], direction[a:a + RAY_CHUNK]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = (ground_z - o[:, 2]) / d[:, 2]
        best = np.where((d[:, 2] > 0) & (t_ground >= 0), t_ground, np.inf)
        hit = np.where(np.isfinite(best), 0, -1)
        if len(boxes):
            lo, hi = boxes[None, :, 0, :], boxes[None, :, 1, :]  # (1, K, 3)
            oo, dd = o[:, None, :], d[:, None, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (lo - oo) / dd, (hi - oo) / dd
            parallel = dd == 0
            inside = (oo >= lo) & (oo <= hi)
            t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=2)
            t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=2)
            met = (t_near <= t_far) & (t_far >= 0)
            t_box = np.where(met, np.maximum(t_near, 0.0), np.inf)  # (n, K)
            k = np.argmin(t_box, axis=1)
            t_k = t_box[np.arange(len(o)), k]
            closer = t_k < best
            best = np.where(closer, t_k, best)
            hit = np.where(closer, k + 1, hit)
        dist[a:a + RAY_CHUNK], what[a:a + RAY_CHUNK] = best, hit
    return dist, what


def true_current(path: FlightPath, c: FlightBatteryConfig, t: np.ndarray) -> np.ndarray:
    """The battery current I(t) (A): ``idle_a``, plus from the take-off's start (t >= t0; before it
    the motors are off) the motors' ``hover_a (|f| / g)^1.5``, f = a_w - g_w the specific force."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    a = path.position_derivatives(t)[2]
    thrust = np.linalg.norm(a - np.array([0.0, 0.0, path.gravity]), axis=1) / path.gravity  # |f| / g
    return c.idle_a + np.where(t >= path.t0, c.hover_a * thrust ** 1.5, 0.0)


def out_of_range(d: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """REP 117: readings below ``lo`` become -inf (too close), above ``hi`` or no return +inf."""
    return np.where(d > hi, np.inf, np.where(d < lo, -np.inf, d))


# -- the session ----------------------------------------------------------------------------------


@dataclass
class TruthState:
    """The truth at times ``t`` (T,); see :meth:`FlightSession.truth_at`."""

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    q: np.ndarray
    R: np.ndarray
    omega: np.ndarray
    f_b: np.ndarray
    accel_bias: np.ndarray
    gyro_bias: np.ndarray
    gps_bias: np.ndarray
    baro_bias: np.ndarray  # (T,) m; NaN when the barometer is disabled
    mag_bias: np.ndarray  # (T, 3) gauss, magnetometer frame; NaN when disabled
    current: np.ndarray  # (T,) A, the true battery current I(t) (whether or not the battery sensor is enabled)


@dataclass
class FlightTruth:
    """Truth at the IMU stamps (t = imu_t) and per fix."""

    t: np.ndarray  # (N,) = imu_t
    p: np.ndarray  # (N, 3) IMU position, NED, m
    v: np.ndarray  # (N, 3) m/s
    q: np.ndarray  # (N, 4) body to world, [w, x, y, z]
    omega: np.ndarray  # (N, 3) body rate at t_k (rad/s)
    accel_bias: np.ndarray  # (N, 3) b_a(t_k)
    gyro_bias: np.ndarray  # (N, 3) b_g(t_k)
    gps_bias: np.ndarray  # (M, 3) b_p(gps_t - time_offset_s)
    gps_antenna: np.ndarray  # (M, 3) p(tau) + R(tau) r, tau = gps_t - time_offset_s
    gps_antenna_vel: np.ndarray  # (M, 3) v(tau) + R(tau) (omega(tau) x r)
    gps_outlier: np.ndarray  # (M,) bool


@dataclass
class BaroData:
    """Barometer samples (stamps on their own 50 Hz grid, whole ms) and their truth."""

    t: np.ndarray  # (B,) stamps, s; sample k measures at t_k - time_offset_s
    pressure_pa: np.ndarray  # (B,) measured static pressure, Pa (ISA of the measured height, spikes, rounded)
    temperature_c: np.ndarray  # (B,) degC
    altitude_true: np.ndarray  # (B,) origin.h_m - p_z(t_k - dt): the IMU's true altitude, m
    bias: np.ndarray  # (B,) b_baro(t_k), m
    spike: np.ndarray  # (B,) bool: the sample carries a pressure spike of +-spike_pa
    time_offset_s: float


@dataclass
class RangeData:
    """The downward range finder's readings (REP 117: -inf too close, +inf beyond max_m or no return)."""

    t: np.ndarray  # (R,) stamps, s (whole ms)
    distance_m: np.ndarray  # (R,) measured, quantised; +-inf out of range
    true_m: np.ndarray  # (R,) the exact distance along the boresight at t - dt (inf: nothing hit)
    hit: np.ndarray  # (R,) int: -1 nothing, 0 the ground, k + 1 obstacle k
    outlier: np.ndarray  # (R,) bool: a spurious short reading
    lever_arm: np.ndarray  # (3,) body FRD, m
    R_bs: np.ndarray  # (3, 3) sensor to body (the boresight is the sensor's +z)
    time_offset_s: float


@dataclass
class LaserData:
    """2D laser scans: beam j at angle psi_j about the scanner's z axis, direction [cos, sin, 0]."""

    t: np.ndarray  # (S,) stamps, s (whole µs); every beam of scan k measures at t_k - dt
    angles: np.ndarray  # (M,) rad, from -fov/2 to +fov/2
    ranges: np.ndarray  # (S, M) m; +inf no return within max_m, -inf closer than min_m
    true_m: np.ndarray  # (S, M) the exact distances (inf: nothing hit)
    hit: np.ndarray  # (S, M) int: -1 nothing, 0 the ground, k + 1 obstacle k
    lever_arm: np.ndarray
    R_bl: np.ndarray  # (3, 3) scanner to body
    time_offset_s: float


@dataclass
class MagData:
    """Magnetometer samples in the magnetometer's own frame (FRD-like, R_bm takes it to the body), gauss."""

    t: np.ndarray  # (G,) stamps, s (whole µs)
    values: np.ndarray  # (G, 3) measured; NaN rows where the driver gave none
    true: np.ndarray  # (G, 3) R_bm^T R(t - dt)^T m_e: no bias, noise or rounding
    bias: np.ndarray  # (G, 3) the hard-iron bias b(t_k), magnetometer frame
    nan: np.ndarray  # (G,) bool
    R_bm: np.ndarray  # (3, 3) magnetometer to body
    field_ned: np.ndarray  # (3,) m_e, gauss
    time_offset_s: float
    current: np.ndarray | None = None  # (G,) the true battery current I(t_k - dt), A
    interference: np.ndarray | None = None  # (G, 3) motor_c * current, gauss, magnetometer frame
    motor_c: np.ndarray | None = None  # (3,) gauss per ampere


@dataclass
class BatteryData:
    """Battery current readings (stamps on their own grid, whole ms; no latency) and their truth."""

    t: np.ndarray  # (C,) stamps, s
    current_a: np.ndarray  # (C,) measured: I(t_k) + noise, rounded to lsb_a, clipped at 0
    true_a: np.ndarray  # (C,) I(t_k)


@dataclass
class FlightSession:
    """A simulated flight. IMU in body FRD, SI units; GPS in local NED about ``origin`` and WGS84."""

    imu_t: np.ndarray  # (N,) s
    accel: np.ndarray  # (N, 3) measured specific force, m/s^2
    gyro: np.ndarray  # (N, 3) measured rate, rad/s
    accel_true: np.ndarray  # (N, 3) the sample's true specific force (no bias, noise, quantisation)
    gyro_true: np.ndarray  # (N, 3) the sample's true body rate
    gps_t: np.ndarray  # (M,) fix stamps, s (the fix measures at gps_t - time_offset_s)
    gps_llh: np.ndarray  # (M, 3) lat deg, lon deg, ellipsoidal height m
    gps_ned: np.ndarray  # (M, 3) the noisy fix in local NED, m
    gps_vel_ned: np.ndarray  # (M, 3) m/s
    truth: FlightTruth
    lever_arm: np.ndarray  # (3,) body FRD, m, IMU -> antenna
    time_offset_s: float
    origin: tuple[float, float, float]  # lat deg, lon deg, ellipsoidal height m
    gravity: float
    path: FlightPath
    config: FlightSimulateConfig
    gps_bias_fn: GpsBias = field(repr=False)  # b_p(t) at any t
    imu_interval_end: float = 0.0  # t_N: the end of the last sample's interval
    baro: BaroData | None = None  # None: the sensor is disabled
    range: RangeData | None = None
    laser: LaserData | None = None
    mag: MagData | None = None
    battery: BatteryData | None = None
    baro_bias_fn: BiasTrack | None = field(default=None, repr=False)  # b_baro(t) (T, 1), m
    mag_bias_fn: BiasTrack | None = field(default=None, repr=False)  # b_mag(t) (T, 3), gauss
    log_start_unix: float = LOG_START_UNIX  # UTC (unix s) of t = 0: tlog record times, bag stamps
    gps_start: float = LOG_START_UNIX - GPS_EPOCH_UNIX + GPS_LEAP_S  # GPS seconds (since 1980-01-06) at t = 0
    log_clock_ppm: float = 0.0  # GPS time = gps_start + t (1 + ppm 1e-6)
    gnss: "GnssRawData | None" = None  # raw GNSS (gnss_raw.enabled), else None

    def gps_time(self, t: float | np.ndarray) -> np.ndarray:
        """GPS time (s since the GPS epoch) of log-clock times ``t``: ``gps_start + t (1 + ppm 1e-6)``."""
        return self.gps_start + np.asarray(t, dtype=np.float64) * (1.0 + self.log_clock_ppm * 1e-6)

    def log_time(self, gps: float | np.ndarray) -> np.ndarray:
        """The inverse of :meth:`gps_time`: the log-clock time of GPS times ``gps``."""
        return (np.asarray(gps, dtype=np.float64) - self.gps_start) / (1.0 + self.log_clock_ppm * 1e-6)

    def truth_at(self, t: float | np.ndarray) -> TruthState:
        """The truth at arbitrary times: p, v, a, R, q, omega, f_b exact from the analytic path; the
        IMU biases linear between the IMU stamps; the GPS, barometer and magnetometer biases their
        piecewise-linear processes (NaN for a disabled sensor); the battery current exact."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        st = self.path.state(t)
        tr = self.truth
        lin = lambda b: np.stack([np.interp(t, tr.t, b[:, i]) for i in range(3)], axis=1)  # noqa: E731
        q = matrix_to_quat(st.R)
        near = tr.q[np.clip(np.searchsorted(tr.t, t), 0, len(tr.t) - 1)]
        q *= np.where(np.sum(q * near, axis=1) < 0, -1.0, 1.0)[:, None]  # the sign of truth.q's
        baro = self.baro_bias_fn(t)[:, 0] if self.baro_bias_fn is not None else np.full(len(t), np.nan)
        mag = self.mag_bias_fn(t) if self.mag_bias_fn is not None else np.full((len(t), 3), np.nan)
        return TruthState(t, st.p, st.v, st.a, q, st.R, st.omega, st.f_b,
                          lin(tr.accel_bias), lin(tr.gyro_bias), self.gps_bias_fn(t), baro, mag,
                          self.current_at(t))

    def current_at(self, t: float | np.ndarray) -> np.ndarray:
        """The true battery current I(t) (A) at times ``t``."""
        return true_current(self.path, self.config.battery, t)

    def antenna_at(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The antenna's true position p + R r and velocity v + R (omega x r) at times ``t``."""
        st = self.path.state(np.atleast_1d(np.asarray(t, dtype=np.float64)))
        r = self.lever_arm
        return (st.p + np.einsum("nij,j->ni", st.R, r),
                st.v + np.einsum("nij,nj->ni", st.R, np.cross(st.omega, r)))


def simulate_flight(cfg: FlightSimulateConfig | None = None) -> FlightSession:
    """Simulate the flight of ``cfg`` (default config if None). Deterministic in ``cfg.seed``; the
    trajectory, the clocks, the IMU errors and the GPS errors draw from separate streams, so turning
    a noise off leaves the rest unchanged."""
    cfg = cfg or FlightSimulateConfig()
    # New streams go at the end of the spawn list: the first four (and so the IMU and GPS) do not change,
    # nor (child 8, the battery) the other sensors' four.
    # (child 9, raw GNSS, after those: spawn(10)'s first nine are spawn(9)'s)
    rng_path, rng_clock, rng_imu, rng_gps, rng_baro, rng_range, rng_laser, rng_mag, rng_battery, rng_gnss = (
        np.random.default_rng(s) for s in np.random.SeedSequence(cfg.seed).spawn(10))
    nav = load_navigation(cfg.gnss_raw.navigation) if cfg.gnss_raw.enabled else None
    log_start_unix, gps_start = time_base(cfg, nav)
    path = random_path(rng_path, cfg)
    imu, gps = cfg.imu, cfg.gps

    instants = imu_instants(rng_clock, imu.rate_hz, cfg.duration_s, imu.jitter_s)
    t = instants[:-1]
    st = path.state(t)
    if imu.sample == "average":
        f_true, w_true = interval_means(path, instants)
    else:
        f_true, w_true = st.f_b.copy(), st.omega.copy()
    accel, gyro, b_a, b_g = imu_readings(rng_imu, t, f_true, w_true, imu)

    gps_t = gps_stamps(rng_clock, gps.rate_hz, cfg.duration_s, gps.time_offset_s)
    tau = gps_t - gps.time_offset_s
    knots_t = np.arange(int(math.ceil(cfg.duration_s * GPS_BIAS_KNOT_HZ)) + 2) / GPS_BIAS_KNOT_HZ
    bias_fn = GpsBias(knots_t, random_walk(rng_gps, (0.0, 0.0, 0.0), gps.bias_random_walk, np.diff(knots_t)))
    g_st = path.state(tau)
    r = np.asarray(gps.lever_arm, dtype=np.float64)
    antenna = g_st.p + np.einsum("nij,j->ni", g_st.R, r)
    antenna_vel = g_st.v + np.einsum("nij,nj->ni", g_st.R, np.cross(g_st.omega, r))
    b_p = bias_fn(tau)
    noise = rng_gps.normal(size=(len(tau), 3)) * np.array([gps.sigma_h_m, gps.sigma_h_m, gps.sigma_v_m])
    outlier = rng_gps.uniform(size=len(tau)) < gps.outlier_fraction
    direction = rng_gps.normal(size=(len(tau), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    jumps = np.where(outlier[:, None], gps.outlier_m * direction, 0.0)
    vel_noise = rng_gps.normal(size=(len(tau), 3)) * gps.velocity_sigma
    gps_ned = antenna + b_p + noise + jumps
    gps_vel = antenna_vel + vel_noise
    gps_llh = ned_to_llh(gps_ned, cfg.origin)

    baro, baro_fn = simulate_baro(rng_baro, path, cfg) if cfg.baro.enabled else (None, None)
    rng_data = simulate_range(rng_range, path, cfg) if cfg.range.enabled else None
    laser = simulate_laser(rng_laser, path, cfg) if cfg.laser.enabled else None
    mag, mag_fn = simulate_mag(rng_mag, path, cfg) if cfg.mag.enabled else (None, None)
    battery = simulate_battery(rng_battery, path, cfg) if cfg.battery.enabled else None

    truth = FlightTruth(t=t, p=st.p, v=st.v, q=matrix_to_quat(st.R), omega=st.omega, accel_bias=b_a, gyro_bias=b_g,
                        gps_bias=b_p, gps_antenna=antenna, gps_antenna_vel=antenna_vel, gps_outlier=outlier)
    session = FlightSession(imu_t=t, accel=accel, gyro=gyro, accel_true=f_true, gyro_true=w_true, gps_t=gps_t,
                         gps_llh=gps_llh, gps_ned=gps_ned, gps_vel_ned=gps_vel, truth=truth, lever_arm=r,
                         time_offset_s=float(gps.time_offset_s),
                         origin=(cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.h_m), gravity=cfg.gravity,
                         path=path, config=cfg, imu_interval_end=float(instants[-1]), gps_bias_fn=bias_fn,
                         baro=baro, range=rng_data, laser=laser, mag=mag, battery=battery, baro_bias_fn=baro_fn,
                         mag_bias_fn=mag_fn, log_start_unix=log_start_unix, gps_start=gps_start,
                         log_clock_ppm=cfg.gnss_raw.log_clock_drift_ppm if cfg.gnss_raw.enabled else 0.0)
    if nav is not None:
        session.gnss = simulate_gnss_raw(rng_gnss, session, nav)
    return session


def simulate_baro(rng: np.random.Generator, path: FlightPath, cfg: FlightSimulateConfig) -> tuple[BaroData, BiasTrack]:
    """Pressure of the ISA troposphere at the measured height origin.h_m - p_z(t - dt) + b(t) + n."""
    b = cfg.baro
    t = sensor_stamps(rng, b.rate_hz, cfg.duration_s, b.time_offset_s, ticks_per_s=1e3)
    track = bias_track(rng, (b.bias_start_m,), b.bias_random_walk, cfg.duration_s)
    altitude = cfg.origin.h_m - path.position_derivatives(t - b.time_offset_s)[0][:, 2]
    bias = track(t)[:, 0]
    height = altitude + bias + rng.normal(size=len(t)) * b.sigma_m
    spike = rng.uniform(size=len(t)) < b.spike_fraction
    sign = np.where(rng.uniform(size=len(t)) < 0.5, -1.0, 1.0)
    pressure = quantise(isa_pressure(height) + np.where(spike, sign * b.spike_pa, 0.0), b.lsb_pa)
    temperature = b.temperature_c + rng.normal(size=len(t)) * b.temperature_sigma_c
    return BaroData(t, pressure, temperature, altitude, bias, spike, float(b.time_offset_s)), track


def simulate_range(rng: np.random.Generator, path: FlightPath, cfg: FlightSimulateConfig) -> RangeData:
    """The exact distance along the boresight R(tau) R_bs e_z from p(tau) + R(tau) r to the ground or
    a box, tau = t - dt; noise, spurious short readings, rounding, then REP 117's out-of-range marks."""
    c = cfg.range
    t = sensor_stamps(rng, c.rate_hz, cfg.duration_s, c.time_offset_s, ticks_per_s=1e3)
    st = path.state(t - c.time_offset_s)
    R_bs, r = rpy_matrix(c.rpy_deg), np.asarray(c.lever_arm, dtype=np.float64)
    origin = st.p + st.R @ r
    direction = st.R @ R_bs[:, 2]
    true, hit = cast_rays(origin, direction, c.ground_z_m, obstacle_boxes(c.obstacles, c.ground_z_m))
    noisy = true + rng.normal(size=len(t)) * c.sigma_m
    outlier = rng.uniform(size=len(t)) < c.outlier_fraction
    spurious = c.min_m + rng.uniform(size=len(t)) * (np.minimum(true, c.max_m) - c.min_m)
    measured = quantise(np.where(outlier, spurious, noisy), c.lsb_m)
    return RangeData(t, out_of_range(measured, c.min_m, c.max_m), true, hit, outlier, r, R_bs, float(c.time_offset_s))


def laser_angles(c: FlightLaserConfig) -> np.ndarray:
    """Beam angles (rad): -fov/2 to +fov/2 in beams - 1 equal steps."""
    return np.radians(np.linspace(-c.fov_deg / 2, c.fov_deg / 2, c.beams))


def simulate_laser(rng: np.random.Generator, path: FlightPath, cfg: FlightSimulateConfig) -> LaserData:
    """Every beam of a scan from p(tau) + R(tau) r along R(tau) R_bl [cos psi_j, sin psi_j, 0]."""
    c = cfg.laser
    t = sensor_stamps(rng, c.rate_hz, cfg.duration_s, c.time_offset_s)
    st = path.state(t - c.time_offset_s)
    R_bl, r = rpy_matrix(c.rpy_deg), np.asarray(c.lever_arm, dtype=np.float64)
    psi = laser_angles(c)
    beams_b = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1) @ R_bl.T  # (M, 3) body
    origin = st.p + st.R @ r
    direction = np.einsum("sij,mj->smi", st.R, beams_b).reshape(-1, 3)
    ground = cfg.range.ground_z_m
    true, hit = cast_rays(np.repeat(origin, len(psi), axis=0), direction, ground,
                          obstacle_boxes(cfg.range.obstacles, ground))
    shape = (len(t), len(psi))
    noisy = true + rng.normal(size=len(true)) * c.sigma_m
    return LaserData(t, psi, out_of_range(noisy, c.min_m, c.max_m).reshape(shape), true.reshape(shape),
                     hit.reshape(shape), r, R_bl, float(c.time_offset_s))


def simulate_mag(rng: np.random.Generator, path: FlightPath, cfg: FlightSimulateConfig) -> tuple[MagData, BiasTrack]:
    """m = R_bm^T R(tau)^T m_e + b(t) + c I(tau) + n, rounded; a share nan_fraction of the samples NaN.
    The motor term adds no random draws: the stream's numbers are those of a magnetometer without it."""
    c = cfg.mag
    t = sensor_stamps(rng, c.rate_hz, cfg.duration_s, c.time_offset_s)
    track = bias_track(rng, c.bias_start, c.bias_random_walk, cfg.duration_s)
    st = path.state(t - c.time_offset_s)
    R_bm, m_e = rpy_matrix(c.rpy_deg), np.asarray(c.field_ned_gauss, dtype=np.float64)
    true = np.einsum("nji,j->ni", st.R, m_e) @ R_bm  # rows: R_bm^T (R^T m_e)
    bias = track(t)
    motor_c = np.asarray(c.motor_c, dtype=np.float64)
    current = true_current(path, cfg.battery, t - c.time_offset_s)
    interference = current[:, None] * motor_c
    values = quantise(true + bias + interference + rng.normal(size=(len(t), 3)) * c.sigma, c.lsb)
    nan = rng.uniform(size=len(t)) < c.nan_fraction
    values[nan] = np.nan
    return MagData(t, values, true, bias, nan, R_bm, m_e, float(c.time_offset_s), current, interference,
                   motor_c), track


def simulate_battery(rng: np.random.Generator, path: FlightPath, cfg: FlightSimulateConfig) -> BatteryData:
    """The current sensor: I(t) + n at its stamps (whole ms), rounded to lsb_a, clipped at 0."""
    c = cfg.battery
    t = sensor_stamps(rng, c.rate_hz, cfg.duration_s, 0.0, ticks_per_s=1e3)
    true = true_current(path, c, t)
    measured = np.maximum(quantise(true + rng.normal(size=len(t)) * c.sigma_a, c.lsb_a), 0.0)
    return BatteryData(t, measured, true)


# -- raw GNSS (GRXH/GRXS) -------------------------------------------------------------------------

GNSS_IDS = {"G": 0, "S": 1, "E": 2, "C": 3, "J": 5, "R": 6}  # u-blox gnssId
GNSS_START_OF_DAY_S = 600.0  # the derived start: 00:10 GPST of the navigation file's day
GNSS_TRAJECTORY_STEP_S = 0.01  # the antenna's ECEF table (linear between: < 0.1 mm off the path)
GNSS_TRACKING = 1 | 2 | 4  # trkStat: prValid, cpValid, halfCyc (the phase's half-cycle ambiguity resolved)
LOCK_MAX_MS = 64500  # RXM-RAWX locktime saturates here


def gps_minus_utc(unix_utc: float) -> int:
    """GPS - UTC (leap seconds) at a UTC instant (unix s); 11 before 1996."""
    return next((n for since, n in reversed(GPS_UTC_LEAPS) if unix_utc >= since), GPS_UTC_LEAPS[0][1])


def load_navigation(spec: str | Path):
    """The broadcast navigation file of ``gnss_raw.navigation`` (calibgraph.readers.rinex)."""
    from calibgraph.errors import ConfigError
    from calibgraph.readers.rinex import read_navigation

    nav_path = Path(spec).expanduser()
    if not nav_path.is_file():
        raise ConfigError(f"gnss_raw.navigation: {nav_path}: no such file (a broadcast navigation file, RINEX)")
    nav = read_navigation(nav_path)
    if not len(nav.kepler) and not len(nav.glonass):
        raise ConfigError(f"gnss_raw.navigation: {nav_path} holds no ephemeris")
    return nav


def time_base(cfg: FlightSimulateConfig, nav) -> tuple[float, float]:
    """(UTC unix s, GPS s) of t = 0 on the log clock: ``log_start_unix`` where given; else with a
    navigation file 00:10 GPST of its day (the GPS day of its median ephemeris reference time);
    else :data:`LOG_START_UNIX`. GPS = UTC + leap seconds (:func:`gps_minus_utc`)."""
    if cfg.log_start_unix is not None:
        unix = float(cfg.log_start_unix)
    elif nav is not None:
        refs = np.concatenate([nav.kepler["toe"], nav.glonass["toc"]])
        gps = math.floor(float(np.median(refs)) / 86400.0) * 86400.0 + GNSS_START_OF_DAY_S
        leap = GPS_LEAP_S
        for _ in range(2):
            leap = gps_minus_utc(GPS_EPOCH_UNIX + gps - leap)
        unix = GPS_EPOCH_UNIX + gps - leap
    else:
        unix = LOG_START_UNIX
    return unix, unix - GPS_EPOCH_UNIX + gps_minus_utc(unix)


@dataclass
class GnssRawData:
    """Raw GNSS of the GPS antenna: ``sim`` (:class:`calibgraph.simulation.gnss.Simulation`: the
    Observations, one row per satellite and epoch, time = the receiver clock's reading; the
    Navigation; the Truth with each epoch's true reception time, ECEF position, receiver clock bias
    and drift, and every delay of every row) and what ties it to the log."""

    sim: object  # calibgraph.simulation.gnss.Simulation
    navigation: Path  # the navigation file the orbits came from
    time_us: np.ndarray  # (E,) the epochs' TimeUS in the log, s (whole µs): log time of reception + latency
    rx_log_t: np.ndarray  # (E,) the true reception instant on the log clock, s
    antenna_ned: np.ndarray  # (E, 3) the antenna p + R r at the reception instant, NED about the origin, m
    lock_ms: np.ndarray  # (N,) RXM-RAWX locktime of each row, ms
    clock_reset: np.ndarray  # (E,) bool: the epoch's receiver clock jumped (recStat clkReset)
    carrier_shift: np.ndarray  # (N,) cycles taken off simulate_gnss's carrier (u-blox's phase start)
    time_offset_s: float  # gnss_raw.time_offset_s
    leap_s: int  # GPS - UTC


def simulate_gnss_raw(rng: np.random.Generator, s: FlightSession, nav) -> GnssRawData:
    """Pseudoranges (carrier phase, Doppler, C/N0) of the antenna ``p + R r`` (the GPS lever arm)
    by :func:`calibgraph.simulation.gnss.simulate`: the antenna's ECEF path (pymap3d ned2ecef about the
    origin) tabulated against GPS time ``gps_time(t)``; epochs every 1 / rate_hz s of the receiver
    clock within the flight; each epoch's true reception time ``t = T - b / c`` mapped back to the log
    clock for its TimeUS (+ time_offset_s)."""
    import pymap3d

    from calibgraph.simulation import gnss as sg
    from calibgraph.errors import ConfigError

    g, cfg = s.config.gnss_raw, s.config
    c = g.clock
    lat0, lon0, h0 = s.origin
    # the antenna's path: a fine table in GPS time, a little beyond the flight for the Doppler's differences
    t_tab = np.arange(-0.2, cfg.duration_s + 0.2 + GNSS_TRAJECTORY_STEP_S / 2, GNSS_TRAJECTORY_STEP_S)
    antenna = s.antenna_at(t_tab)[0]  # the analytic path: still before 0, flying on after the end
    x, y, z = pymap3d.ned2ecef(antenna[:, 0], antenna[:, 1], antenna[:, 2], lat0, lon0, h0)
    trajectory = sg.Trajectory(s.gps_time(t_tab), np.column_stack([x, y, z]), None, (lat0, lon0, h0))
    period = 1.0 / g.rate_hz
    margin = 2e-3 + abs(g.time_offset_s) + abs(c.bias_m) / sg.C + abs(c.jump_s)
    first = math.ceil(round(float(s.gps_time(margin)) * g.rate_hz, 6)) / g.rate_hz
    last = float(s.gps_time(cfg.duration_s - margin))
    n_epochs = int(math.floor((last - first) * g.rate_hz + 1e-9)) + 1
    if n_epochs < 1:
        raise ConfigError("gnss_raw: the flight is too short for one raw GNSS epoch")
    span = nav.span
    if span is not None and (first < span[0] - 4 * 3600 or last > span[1] + 4 * 3600):
        raise ConfigError(f"gnss_raw: the flight (GPS {first:.0f} to {last:.0f} s) is outside the navigation file's "
                          f"ephemerides ({span[0]:.0f} to {span[1]:.0f}); leave log_start_unix null (00:10 GPST of "
                          "its day) or set it within that day")
    clock = sg.ReceiverClock(bias_m=c.bias_m, drift_mps=c.drift_mps, q_bias=c.q_bias, q_drift=c.q_drift,
                             jump_time=None if c.jump_at_s is None else float(s.gps_time(c.jump_at_s)),
                             jump_s=c.jump_s)
    sim = sg.simulate(nav, trajectory, first, n_epochs, period, systems=tuple(g.systems), clock=clock,
                      ionosphere=None if g.ionosphere else 0, troposphere=None if g.troposphere else 0,
                      noise_scale=g.noise_scale, sisre_m=g.sisre_m, mask_deg=g.mask_deg, outlier_epochs=g.outliers,
                      outlier_range=tuple(g.outlier_m), lli_probability=g.lli_probability, doppler=g.doppler,
                      doppler_sigma=g.doppler_sigma, seed=int(rng.integers(2**31)), path="session.bin")
    obs, truth = sim.obs, sim.truth
    if not len(obs):
        raise ConfigError(f"gnss_raw: no satellite of {g.systems} above {g.mask_deg:g} deg at the origin "
                          f"({lat0:.4f}, {lon0:.4f}) in the navigation file's orbits")
    per_epoch = np.bincount(truth.epoch, minlength=n_epochs)
    if np.median(per_epoch) < 5:
        raise ConfigError(f"gnss_raw: the origin ({lat0:.4f}, {lon0:.4f}) sees only {int(np.median(per_epoch))} "
                          f"satellites of the navigation file: set origin.lat_deg, lon_deg, h_m to where its "
                          "receiver was (GEONET 0759: 35.16087504, 139.61383725, 70.15)")
    rx_log = s.log_time(truth.t)
    time_us = np.round((rx_log + g.time_offset_s) * 1e6) / 1e6
    st = s.antenna_at(rx_log)[0]
    # lock time per row: ms since the row's arc started (bit 0 of the simulated LLI: an arc's start or a slip)
    tags = truth.tags
    names = np.char.add(obs.system.astype(str), obs.prn.astype(str))
    lock = np.zeros(len(obs), np.int64)
    shift = np.zeros(len(obs))
    lam = sg.C / np.array([sg.carrier_frequency(sy, sig[:1], int(k))
                           for sy, sig, k in zip(obs.system, obs.signal, obs.glonass_channel)])
    for name in np.unique(names):
        mine = np.flatnonzero(names == name)
        arc = np.maximum.accumulate(np.where(obs.lli[mine] & 1, np.arange(len(mine)), 0))
        start = mine[arc]
        lock[mine] = np.minimum(np.round((tags[truth.epoch[mine]] - tags[truth.epoch[start]]) * 1e3), LOCK_MAX_MS)
        # u-blox starts the carrier phase near the pseudorange: each arc's (integer) ambiguity moved so
        shift[mine] = np.round(obs.carrier[start] - obs.pseudorange[start] / lam[start])
    obs.carrier = np.round(obs.carrier - shift, 3)
    jumps = np.zeros(n_epochs, bool)
    if clock.jump_time is not None:
        after = np.flatnonzero(tags >= clock.jump_time)
        if len(after) and after[0] > 0:
            jumps[after[0]] = True
    return GnssRawData(sim, Path(nav.path), time_us, rx_log, st, lock, jumps, shift, float(g.time_offset_s),
                       gps_minus_utc(s.log_start_unix))


def ned_to_llh(ned: np.ndarray, origin: OriginConfig) -> np.ndarray:
    """Local NED (m) about ``origin`` -> lat deg, lon deg, ellipsoidal height m (pymap3d, WGS84)."""
    import pymap3d

    lat, lon, h = pymap3d.ned2geodetic(ned[:, 0], ned[:, 1], ned[:, 2], origin.lat_deg, origin.lon_deg, origin.h_m)
    return np.column_stack([lat, lon, h])


def flight_stats(session: FlightSession) -> dict:
    """Figures of the motion (for truth.yaml and the tests)."""
    tr = session.truth
    st = session.path.state(tr.t)
    rpy = euler_zyx(st.R)
    yaw = np.unwrap(rpy[:, 2])
    return {
        "max_speed_m_s": float(np.linalg.norm(tr.v, axis=1).max()),
        "max_accel_m_s2": float(np.linalg.norm(st.a, axis=1).max()),
        "max_rate_deg_s": float(np.degrees(np.linalg.norm(tr.omega, axis=1).max())),
        "max_tilt_deg": float(np.degrees(np.arccos(np.clip(st.R[:, 2, 2], -1, 1))).max()),
        "max_abs_roll_deg": float(np.degrees(np.abs(rpy[:, 0]).max())),
        "max_abs_pitch_deg": float(np.degrees(np.abs(rpy[:, 1]).max())),
        "yaw_span_deg": float(np.degrees(yaw.max() - yaw.min())),
        "max_height_m": float(-tr.p[:, 2].min()),
        "gps_outliers": int(tr.gps_outlier.sum()),
    }


# -- files ----------------------------------------------------------------------------------------


def _usec(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t) * 1e6).astype(np.int64)


# The battery the writers describe (plausible figures for the messages' other fields; only the current
# is simulated truth): a 4S LiPo of 5 Ah, 20 mOhm.
BATTERY_CELLS = 4
BATTERY_CAPACITY_AH = 5.0
BATTERY_R_OHM = 0.02


@dataclass(frozen=True)
class BatteryFields:
    """What the battery messages carry besides the current, per reading (C,)."""

    voltage_v: np.ndarray  # at the terminals: the resting voltage less R I
    resting_v: np.ndarray  # open-circuit: 3.7 V + 0.45 V * the charge left, per cell
    consumed_ah: np.ndarray  # the measured current integrated (trapezoids) from the first reading
    energy_wh: np.ndarray  # voltage * current integrated
    remaining: np.ndarray  # 1 - consumed / capacity, in [0, 1]


def battery_fields(b: BatteryData) -> BatteryFields:
    dt = np.diff(b.t)
    consumed = np.concatenate([[0.0], np.cumsum(dt * (b.current_a[1:] + b.current_a[:-1]) / 2)]) / 3600.0
    remaining = np.clip(1.0 - consumed / BATTERY_CAPACITY_AH, 0.0, 1.0)
    resting = BATTERY_CELLS * (3.7 + 0.45 * remaining)
    voltage = resting - BATTERY_R_OHM * b.current_a
    power = voltage * b.current_a
    energy = np.concatenate([[0.0], np.cumsum(dt * (power[1:] + power[:-1]) / 2)]) / 3600.0
    return BatteryFields(voltage, resting, consumed, energy, remaining)


def write_tlog(path: Path, s: FlightSession) -> int:
    """HIGHRES_IMU per IMU sample (FRD, SI, time_usec = t, fields_updated: accel and gyro) and GPS_RAW_INT
    per fix (time_usec = stamp); with the sensors enabled, SCALED_PRESSURE per barometer sample
    (time_boot_ms, press_abs hPa, temperature cdegC), DISTANCE_SENSOR per range reading (cm, id 0,
    orientation 25 = PITCH_270, down; out of range: max_distance + 1 cm beyond, min_distance - 1 cm
    too close), a HIGHRES_IMU per magnetometer sample whose fields_updated flags only xmag, ymag,
    zmag (gauss, the magnetometer frame; NaN kept) and a BATTERY_STATUS per battery reading (id 0,
    current_battery cA; cell voltages mV, current_consumed mAh, energy_consumed hJ, battery_remaining
    %: see :func:`battery_fields`). Each record logged at log_start_unix (the session's; LOG_START_UNIX
    by default) + its time, in time order.
    BATTERY_STATUS has no time field: calibgraph's reader puts a record's timestamp on the sender's
    boot clock by the last SCALED_PRESSURE or DISTANCE_SENSOR before it (time_boot_ms = its stamp,
    logged at log_start_unix + that stamp: so the reading's own time again); readings before the
    first such message, or all of them with the barometer and range finder disabled, it drops, with
    a note. The laser scanner has no MAVLink form: it is left out."""
    from calibgraph.mavlink_writer import imu_messages, new_mav, write_tlog as write

    mav = new_mav()
    imu_msgs = imu_messages(mav, s.imu_t, s.accel, s.gyro, message="HIGHRES_IMU")
    g = s.config.gps
    lat, lon, h = _int(s.gps_llh[:, 0] * 1e7), _int(s.gps_llh[:, 1] * 1e7), _int(s.gps_llh[:, 2] * 1e3)
    vn, ve = s.gps_vel_ned[:, 0], s.gps_vel_ned[:, 1]
    speed = _int(np.hypot(vn, ve) * 100)
    cog = _int(np.degrees(np.arctan2(ve, vn)) % 360.0 * 100) % 36000
    gps_msgs = [mav.gps_raw_int_encode(int(u), 3, int(lat[i]), int(lon[i]), int(h[i]), 80, 120, int(speed[i]),
                                       int(cog[i]), 14, int(h[i]), int(round(g.sigma_h_m * 1e3)),
                                       int(round(g.sigma_v_m * 1e3)), int(round(g.velocity_sigma * 1e3)), 0, 0)
                for i, u in enumerate(_usec(s.gps_t))]
    records = [(t, 0, m) for t, m in zip(s.imu_t.tolist(), imu_msgs)] + [
        (t, 1, m) for t, m in zip(s.gps_t.tolist(), gps_msgs)]
    if s.baro is not None:
        ms = _int(s.baro.t * 1e3).tolist()
        hpa = (s.baro.pressure_pa / 100.0).tolist()
        cdeg = _int(s.baro.temperature_c * 100).tolist()
        records += [(t, 2, mav.scaled_pressure_encode(ms[i], hpa[i], 0.0, cdeg[i], 0))
                    for i, t in enumerate(s.baro.t.tolist())]
    if s.range is not None:
        c = s.config.range
        lo, hi = int(round(c.min_m * 100)), int(round(c.max_m * 100))
        d = s.range.distance_m
        cm = np.where(d == np.inf, hi + 1, np.where(d == -np.inf, max(lo - 1, 0), np.rint(np.where(
            np.isfinite(d), d, 0.0) * 100))).astype(np.int64).tolist()
        ms = _int(s.range.t * 1e3).tolist()
        fov = math.radians(c.fov_deg)
        cov = min(int(round((c.sigma_m * 100) ** 2)), 254)
        records += [(t, 3, mav.distance_sensor_encode(ms[i], lo, hi, cm[i], 0, 0, 25, cov, fov, fov, (0, 0, 0, 0), 0))
                    for i, t in enumerate(s.range.t.tolist())]
    if s.mag is not None:
        us = _usec(s.mag.t).tolist()
        values = s.mag.values.tolist()
        mag_only = 0b111000000  # fields_updated: xmag, ymag, zmag (bits 6-8)
        records += [(t, 4, mav.highres_imu_encode(us[i], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *values[i], 0.0, 0.0, 0.0,
                                                  0.0, mag_only, 0)) for i, t in enumerate(s.mag.t.tolist())]
    if s.battery is not None:
        bf = battery_fields(s.battery)
        ca = np.clip(_int(s.battery.current_a * 100), 0, 0x7FFF).tolist()  # cA, int16 (-1: not measured)
        cell_mv = _int(bf.voltage_v / BATTERY_CELLS * 1e3).tolist()
        mah, hj = _int(bf.consumed_ah * 1e3).tolist(), _int(bf.energy_wh * 36.0).tolist()  # 1 hJ = 1/36 Wh
        pct = _int(bf.remaining * 100).tolist()
        unused = [0xFFFF] * (10 - BATTERY_CELLS)
        # battery_function 1 ALL, type 1 LIPO, temperature INT16_MAX (unknown), charge_state 1 OK
        records += [(t, 5, mav.battery_status_encode(0, 1, 1, 0x7FFF, [cell_mv[i]] * BATTERY_CELLS + unused, ca[i],
                                                     mah[i], hj[i], pct[i], 0, 1))
                    for i, t in enumerate(s.battery.t.tolist())]
    records.sort(key=lambda r: (r[0], r[1]))
    return write(path, ((s.log_start_unix + t, m) for t, _, m in records), mav=mav)


def _int(x: np.ndarray) -> np.ndarray:
    return np.rint(x).astype(np.int64)


def write_bag(path: Path, s: FlightSession) -> int:
    """A ROS 1 bag (REP-103 frames): sensor_msgs/Imu on /imu/data in body FLU, sensor_msgs/NavSatFix on
    /fix (ellipsoidal altitude, ENU covariance), geometry_msgs/TwistStamped on /fix_velocity (ENU);
    with the sensors enabled sensor_msgs/FluidPressure on /baro (Pa), sensor_msgs/Range on /range (m,
    frame 'range', INFRARED; REP 117: -inf too close, +inf beyond max_range), sensor_msgs/LaserScan on
    /scan (frame 'laser'; +inf no return, -inf too close) and sensor_msgs/MagneticField on /mag (tesla,
    the magnetometer frame's FLU version (x, -y, -z); NaN samples NaN) and sensor_msgs/BatteryState
    on /battery (current in A, NEGATIVE while discharging, as the message defines it: -I; voltage,
    charge, capacity, percentage, cell voltages from :func:`battery_fields`; DISCHARGING, LIPO).
    Header stamps and receive times are log_start_unix (the session's; LOG_START_UNIX by default) + t."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    start_ns = int(round(s.log_start_unix * 1e6)) * 1000
    g = s.config.gps
    imu_cfg = s.config.imu
    acc_var = (imu_cfg.accel_noise_density ** 2 * imu_cfg.rate_hz) or 1e-12
    gyr_var = (imu_cfg.gyro_noise_density ** 2 * imu_cfg.rate_hz) or 1e-12

    def header(ns: int, frame: str):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    def v3(v) -> object:
        return T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    no_orientation = np.zeros(9)
    no_orientation[0] = -1.0  # REP 145 / sensor_msgs: orientation not provided
    acc_cov, gyr_cov = np.diag([acc_var] * 3).reshape(-1), np.diag([gyr_var] * 3).reshape(-1)
    pos_cov = np.diag([g.sigma_h_m ** 2, g.sigma_h_m ** 2, g.sigma_v_m ** 2]).reshape(-1)
    acc, gyr = frd_to_flu(s.accel), frd_to_flu(s.gyro)
    vel = ned_to_enu(s.gps_vel_ned)
    quat = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    records = []
    for i, u in enumerate(_usec(s.imu_t).tolist()):
        ns = start_ns + u * 1000
        records.append((ns, 0, T["sensor_msgs/msg/Imu"](
            header=header(ns, "imu_link"), orientation=quat, orientation_covariance=no_orientation,
            angular_velocity=v3(gyr[i]), angular_velocity_covariance=gyr_cov,
            linear_acceleration=v3(acc[i]), linear_acceleration_covariance=acc_cov)))
    status = T["sensor_msgs/msg/NavSatStatus"](status=0, service=1)
    zero3 = v3((0.0, 0.0, 0.0))
    for i, u in enumerate(_usec(s.gps_t).tolist()):
        ns = start_ns + u * 1000
        lat, lon, h = s.gps_llh[i].tolist()
        records.append((ns, 1, T["sensor_msgs/msg/NavSatFix"](
            header=header(ns, "gps_antenna"), status=status, latitude=lat, longitude=lon, altitude=h,
            position_covariance=pos_cov, position_covariance_type=2)))
        records.append((ns, 2, T["geometry_msgs/msg/TwistStamped"](
            header=header(ns, "enu"), twist=T["geometry_msgs/msg/Twist"](linear=v3(vel[i]), angular=zero3))))
    topics = [("/imu/data", "sensor_msgs/msg/Imu"), ("/fix", "sensor_msgs/msg/NavSatFix"),
              ("/fix_velocity", "geometry_msgs/msg/TwistStamped")]
    if s.baro is not None:
        k = len(topics)
        topics.append(("/baro", "sensor_msgs/msg/FluidPressure"))
        b = s.config.baro
        # sigma_m as a pressure: |dP/dh| = P g M / (R T) of the ISA at the origin's altitude
        h0 = s.origin[2]
        dp_dh = isa_pressure(np.array([h0]))[0] * ISA_G * ISA_M / (ISA_R * (ISA_T0 - ISA_L * h0))
        variance = (b.sigma_m * dp_dh) ** 2
        Fluid = T["sensor_msgs/msg/FluidPressure"]
        for u, pa in zip(_usec(s.baro.t).tolist(), s.baro.pressure_pa.tolist()):
            ns = start_ns + u * 1000
            records.append((ns, k, Fluid(header=header(ns, "baro"), fluid_pressure=pa, variance=variance)))
    if s.range is not None:
        k = len(topics)
        topics.append(("/range", "sensor_msgs/msg/Range"))
        c = s.config.range
        Range = T["sensor_msgs/msg/Range"]
        fov = math.radians(c.fov_deg)
        for u, d in zip(_usec(s.range.t).tolist(), s.range.distance_m.tolist()):
            ns = start_ns + u * 1000
            records.append((ns, k, Range(header=header(ns, "range"), radiation_type=1, field_of_view=fov,
                                         min_range=c.min_m, max_range=c.max_m, range=d)))
    if s.laser is not None:
        k = len(topics)
        topics.append(("/scan", "sensor_msgs/msg/LaserScan"))
        c = s.config.laser
        Scan = T["sensor_msgs/msg/LaserScan"]
        psi = s.laser.angles
        step = float(psi[1] - psi[0])
        ranges = s.laser.ranges.astype(np.float32)
        empty = np.zeros(0, dtype=np.float32)
        for i, u in enumerate(_usec(s.laser.t).tolist()):
            ns = start_ns + u * 1000
            records.append((ns, k, Scan(header=header(ns, "laser"), angle_min=float(psi[0]), angle_max=float(psi[-1]),
                                        angle_increment=step, time_increment=0.0, scan_time=1.0 / c.rate_hz,
                                        range_min=c.min_m, range_max=c.max_m, ranges=ranges[i], intensities=empty)))
    if s.mag is not None:
        k = len(topics)
        topics.append(("/mag", "sensor_msgs/msg/MagneticField"))
        Mag = T["sensor_msgs/msg/MagneticField"]
        tesla = frd_to_flu(s.mag.values) * 1e-4  # gauss -> T, the magnetometer frame's FLU version
        mag_cov = np.diag([(s.config.mag.sigma * 1e-4) ** 2] * 3).reshape(-1)
        for i, u in enumerate(_usec(s.mag.t).tolist()):
            ns = start_ns + u * 1000
            records.append((ns, k, Mag(header=header(ns, "mag"), magnetic_field=v3(tesla[i]),
                                       magnetic_field_covariance=mag_cov)))
    if s.battery is not None:
        k = len(topics)
        topics.append(("/battery", "sensor_msgs/msg/BatteryState"))
        Battery = T["sensor_msgs/msg/BatteryState"]
        bf = battery_fields(s.battery)
        no_temperature = np.zeros(0, dtype=np.float32)
        for i, u in enumerate(_usec(s.battery.t).tolist()):
            ns = start_ns + u * 1000
            cells = np.full(BATTERY_CELLS, bf.voltage_v[i] / BATTERY_CELLS, dtype=np.float32)
            records.append((ns, k, Battery(
                header=header(ns, "battery"), voltage=float(bf.voltage_v[i]), temperature=math.nan,
                current=0.0 - float(s.battery.current_a[i]),  # negative: discharging (BatteryState's sign)
                charge=float(BATTERY_CAPACITY_AH * bf.remaining[i]), capacity=BATTERY_CAPACITY_AH,
                design_capacity=BATTERY_CAPACITY_AH, percentage=float(bf.remaining[i]), power_supply_status=2,
                power_supply_health=1, power_supply_technology=3, present=True, cell_voltage=cells,
                cell_temperature=no_temperature, location="main", serial_number="")))
    records.sort(key=lambda r: (r[0], r[1]))
    with Writer(path) as writer:
        conns = [writer.add_connection(name, msgtype, typestore=ts) for name, msgtype in topics]
        for ns, k, msg in records:
            writer.write(conns[k], ns, ts.serialize_ros1(msg, topics[k][1]))
    return len(records)


def write_bin(path: Path, s: FlightSession, *, vertical_velocity: bool = True) -> int:
    """An ArduPilot DataFlash log (current firmware's formats, with FMTU units): IMU per IMU sample
    (TimeUS = t, GyrX.. rad/s, AccX.. m/s^2, body FRD, float32), GPS per fix (TimeUS = stamp, Status 3,
    GMS/GWk the GPS time of the stamp, ``session.gps_time(t)`` (log_start_unix + t + leap seconds),
    Lat/Lng 1e-7 deg, Alt cm (the ellipsoidal height: Und 0),
    Spd m/s, GCrs deg, VZ m/s positive down) and the GPA logged with it (HAcc, VAcc, SAcc: the
    simulated 1-sigma figures; VV 1: vertical velocity given, or 0 with ``vertical_velocity=False``,
    a receiver without it, which readers take as no vd, as in the tlog); with the sensors enabled BARO
    (Press Pa, Temp degC, Alt m: the ISA altitude above that of the first second's median pressure,
    ArduPilot's ground calibration), RFND (Dist m, Stat 4 good; out of range Dist 0 with Stat 2 too
    close or 3 too far; Orient 25, down), MAG (MagX.. milligauss int16, the magnetometer frame;
    NaN samples are not logged) and BAT (Instance 0, Curr A, Volt, VoltR, CurrTot mAh, EnrgTot Wh,
    Res Ohm: see :func:`battery_fields`; :data:`DATAFLASH_BAT`, with the UNIT and MULT entries it
    uses), with raw GNSS (``gnss_raw.enabled``) GRXH + GRXS per epoch (:func:`gnss_raw_records`), in
    time order. The laser scanner has no DataFlash form. Returns the
    records written (FMT and unit records included)."""
    from calibgraph.mavlink_writer import DATAFLASH_FORMATS, write_dataflash

    g, rate = s.config.gps, int(round(s.config.imu.rate_hz))
    imu_us = _usec(s.imu_t).tolist()
    records: list[tuple[int, int, tuple[str, tuple]]] = [
        (u, 0, ("IMU", (u, 0, *gy, *ac, 0, 0, 25.0, 1, 1, rate, rate)))
        for u, gy, ac in zip(imu_us, s.gyro.tolist(), s.accel.tolist())]
    vn, ve, vd = s.gps_vel_ned.T
    speed = np.hypot(vn, ve)
    course = np.degrees(np.arctan2(ve, vn)) % 360.0
    gps_s = s.gps_time(s.gps_t)  # the GPS time of the stamp (log_start_unix + t with the leap seconds, as ever)
    week = np.floor(gps_s / 604800.0)
    tow_ms = _int((gps_s - week * 604800.0) * 1e3)
    delta_ms = int(round(1e3 / g.rate_hz))
    for i, u in enumerate(_usec(s.gps_t).tolist()):
        lat, lon, h = s.gps_llh[i].tolist()
        records.append((u, 1, ("GPS", (u, 0, 3, int(tow_ms[i]), int(week[i]), 14, 0.8, lat, lon, h,
                                       float(speed[i]), float(course[i]), float(vd[i]), 0.0, 1))))
        records.append((u, 2, ("GPA", (u, 0, 1.2, g.sigma_h_m, g.sigma_v_m, g.velocity_sigma, 0.0,
                                       int(vertical_velocity), u // 1000, delta_ms, 0.0, 0))))
    if s.baro is not None:
        press = s.baro.pressure_pa
        first = press[s.baro.t <= s.baro.t[0] + 1.0]
        alt = isa_altitude(press) - isa_altitude(np.array([np.median(first)]))[0]  # above the ground calibration
        temp = s.baro.temperature_c.tolist()
        for i, u in enumerate(_usec(s.baro.t).tolist()):
            records.append((u, 3, ("BARO", (u, 0, float(alt[i]), float(press[i]), temp[i], 0.0, u // 1000, 0.0,
                                            s.config.baro.temperature_c, 1))))
    if s.range is not None:
        d = s.range.distance_m
        stat = np.where(d == np.inf, 3, np.where(d == -np.inf, 2, 4)).tolist()  # OutOfRangeHigh, Low, Good
        dist = np.where(np.isfinite(d), d, 0.0).tolist()
        for i, u in enumerate(_usec(s.range.t).tolist()):
            records.append((u, 4, ("RFND", (u, 0, dist[i], stat[i], 25))))
    if s.mag is not None:
        mg = np.rint(np.nan_to_num(s.mag.values) * 1e3).astype(np.int64).tolist()  # milligauss (int16)
        for i, u in enumerate(_usec(s.mag.t).tolist()):
            if not s.mag.nan[i]:  # DataFlash has no NaN for an int16: the sample is not logged
                records.append((u, 5, ("MAG", (u, 0, *mg[i], 0, 0, 0, 0, 0, 0, 1, u))))
    if s.gnss is not None:
        records += gnss_raw_records(s)
    head: list[tuple[str, tuple]] = []
    formats = None
    if s.battery is not None:
        bf = battery_fields(s.battery)
        cur, volt, rest = s.battery.current_a.tolist(), bf.voltage_v.tolist(), bf.resting_v.tolist()
        mah, wh = (bf.consumed_ah * 1e3).tolist(), bf.energy_wh.tolist()
        for i, u in enumerate(_usec(s.battery.t).tolist()):
            records.append((u, 6, ("BAT", (u, 0, volt[i], rest[i], cur[i], mah[i], wh[i], 25.0, BATTERY_R_OHM))))
        formats = {**DATAFLASH_FORMATS, "BAT": DATAFLASH_BAT}
        head = [("UNIT", (0, ord(uid), label)) for uid, label in DATAFLASH_BAT_UNITS.items()]
        head += [("MULT", (0, ord(mid), mult)) for mid, mult in DATAFLASH_BAT_MULTS.items()]
    records.sort(key=lambda r: (r[0], r[1]))
    return write_dataflash(path, [*head, *(m for _, _, m in records)], formats=formats)


def gnss_raw_records(s: FlightSession) -> list[tuple[int, int, tuple[str, tuple]]]:
    """GRXH + GRXS per raw GNSS epoch, as ArduPilot's AP_GPS_UBLOX logs RXM-RAWX (GPS_RAW_DATA=1): both with
    the epoch's TimeUS; GRXH rcvTime = the receiver clock's time of week (its reading T of the true
    reception time t: T = t + b/c), week, leapS, numMeas, recStat (bit 0 leap seconds valid, bit 1
    clkReset at a clock jump); a GRXS per satellite: prMes m, cpMes cycles, doMes Hz (float32), gnss id
    (u-blox gnssId), sv, freq (GLONASS k + 7, else 0), lock ms, cno dB-Hz, prD/cpD/doD (u-blox's
    standard-deviation codes: 0.01 m 2^n, 0.004 cycles n, 0.002 Hz 2^n) and trkStat 7 (prValid,
    cpValid, halfCyc)."""
    from calibgraph.simulation import gnss as sg

    gn = s.gnss
    obs, truth, g = gn.sim.obs, gn.sim.truth, s.config.gnss_raw
    tags = truth.tags
    week = np.floor(tags / 604800.0)
    tow = tags - week * 604800.0
    sigma_pr = g.noise_scale * np.sqrt(0.3 ** 2 + 0.3 ** 2 / np.sin(truth.elevation) ** 2)
    pr_code = np.clip(np.ceil(np.log2(np.maximum(sigma_pr, 1e-3) / 0.01)), 0, 15).astype(int)
    cp_code = 1  # 0.004 cycles: the simulated phase noise is 0.002 cycles
    lam = sg.C / np.array([sg.carrier_frequency(sy, sig[:1], int(k))
                           for sy, sig, k in zip(obs.system, obs.signal, obs.glonass_channel)])
    do_code = np.clip(np.ceil(np.log2(np.maximum(g.doppler_sigma / lam, 1e-4) / 0.002)), 0, 15).astype(int)
    doppler = np.where(np.isfinite(obs.doppler), obs.doppler, 0.0)
    us = _usec(gn.time_us)
    bounds = np.r_[0, np.cumsum(np.bincount(truth.epoch, minlength=len(tags)))]
    out: list[tuple[int, int, tuple[str, tuple]]] = []
    for k in range(len(tags)):
        u = int(us[k])
        rows = range(bounds[k], bounds[k + 1])
        out.append((u, 7, ("GRXH", (u, float(tow[k]), int(week[k]), gn.leap_s, len(rows),
                                    1 | (2 if gn.clock_reset[k] else 0)))))
        for r in rows:
            system = str(obs.system[r])
            prn = int(obs.prn[r])
            out.append((u, 8, ("GRXS", (u, float(obs.pseudorange[r]), float(obs.carrier[r]), float(doppler[r]),
                                        GNSS_IDS[system], prn + 100 if system == "S" else prn,
                                        int(obs.glonass_channel[r]) + 7 if system == "R" else 0, int(gn.lock_ms[r]),
                                        int(np.clip(np.round(obs.cn0[r]), 0, 255)), int(pr_code[r]), cp_code,
                                        int(do_code[r]), GNSS_TRACKING))))
    return out


# ArduPilot's BAT (AP_BattMonitor/LogStructure.h): CurrTot mAh (A.s × 3.6), EnrgTot Wh (W.s × 3600),
# Temp cdegC; and the UNIT and MULT entries it needs beyond calibgraph.mavlink_writer's tables.
DATAFLASH_BAT = ("QBfffffcf", "TimeUS,Instance,Volt,VoltR,Curr,CurrTot,EnrgTot,Temp,Res", "s#vvAiJOw", "F-000!/?0")
DATAFLASH_BAT_UNITS = {"v": "V", "A": "A", "i": "A.s", "J": "W.s", "w": "Ohm"}
DATAFLASH_BAT_MULTS = {"!": 3.6, "/": 3600.0}


def write_truth_csv(path: Path, s: FlightSession) -> int:
    """One row per GPS stamp t: the state at t (IMU position, velocity, attitude, IMU biases), the
    GPS bias process b_p at t, the barometer's height bias and the magnetometer's hard-iron bias at t
    (empty where the sensor is disabled), then the true battery current I(t) (A; always: the motors
    draw it whether or not the battery sensor is enabled)."""
    st = s.truth_at(s.gps_t)
    rows = np.column_stack([s.gps_t, st.p, st.v, st.q, st.accel_bias, st.gyro_bias, st.gps_bias, st.baro_bias,
                            st.mag_bias, st.current]) + 0.0  # no -0
    with open(path, "w", newline="", encoding="utf-8") as handle:
        handle.write(TRUTH_CSV_HEADER + "\n")
        writer = csv.writer(handle)
        for row in rows:
            writer.writerow([f"{row[0]:.6f}"] + [f"{x:.9g}" if np.isfinite(x) else "" for x in row[1:]])
    return len(rows)


CONVENTIONS = {
    "world": "NED (x north, y east, z down), the local tangent plane at origin (WGS84); gravity g_w = [0, 0, +g]",
    "body": "FRD (x forward, y right, z down); the IMU is at the body origin",
    "quaternion": "Hamilton [w, x, y, z], body to world (p_world = R p_body)",
    "time": "seconds on the log clock = the IMU clock = the truth's time, starting at 0",
    "accelerometer": "f_b = R^T (a_w - g_w) + b_a + n_a (at rest, level: [0, 0, -g]); multicopter: f_b is along -z",
    "gyroscope": "omega_m = omega_b + b_g + n_g (body rate, FRD)",
    "imu_sample": "average: sample k is the mean of the true signal over [t_k, t_k+1] (the next stamp); "
                  "point: its value at t_k; biases at t_k; then white noise, then rounding to the LSB",
    "imu_jitter": "the sample instants deviate from k / rate_hz by N(0, jitter_s); the stamps are the true instants",
    "biases": "random walks: over dt the increment has sigma random_walk * sqrt(dt); IMU biases start at *_bias_start, "
              "the GPS bias at 0",
    "gps_fix": "a fix stamped t measures at the true time t - time_offset_s (positive: the GPS is late): "
               "p_fix(t) = p(t - dt) + R(t - dt) lever_arm + b_p(t - dt) + n; n: sigma_h_m north and east each, "
               "sigma_v_m down; outliers: a jump of outlier_m in a random direction",
    "gps_velocity": "v_fix(t) = v(t - dt) + R(t - dt) (omega_b(t - dt) x lever_arm) + n_v (NED)",
    "geodetic": "fixes converted with pymap3d.ned2geodetic about origin; the altitude is the WGS84 ellipsoidal height "
                "(also in GPS_RAW_INT.alt, which MAVLink defines as MSL, and alt_ellipsoid)",
    "sensor_clocks": "each sensor has its own grid, rate_hz with a random phase; barometer and range finder stamps "
                     "whole ms (MAVLink's time_boot_ms carries them), laser and magnetometer whole µs; a sample "
                     "stamped t measures at t - time_offset_s",
    "barometer": "at the IMU (no lever arm); the ISA troposphere P = P0 (1 - L h / T0)^(g0 M / (R L)), P0 101325 Pa, "
                 "T0 288.15 K, L 0.0065 K/m, M 0.0289644 kg/mol, R 8.31446 J/(mol K), g0 9.80665 m/s^2, of the "
                 "measured height h = origin.h_m - p_z(t - dt) + b_baro(t) + n (origin.h_m is the altitude of "
                 "p_z = 0); b_baro a random walk from bias_start_m; spikes of +-spike_pa; rounded to lsb_pa; "
                 "temperature temperature_c + noise",
    "scene": "the ground is the horizontal plane z = range.ground_z_m (NED, down): the vehicle stands on it at rest "
             "with the IMU at z = 0, ground_z_m above it; obstacles are boxes [north, east, size, height] standing "
             "on the ground (square footprint of side size centred at north, east); range finder and laser see "
             "the same scene; distances are exact ray intersections",
    "range_finder": "sensor frame to body by rpy_deg (R = Rz(yaw) Ry(pitch) Rx(roll)), boresight the sensor's +z "
                    "(rpy 0: body down); a reading stamped t is the distance from p(tau) + R(tau) lever_arm along "
                    "R(tau) R_bs e_z to the first surface, tau = t - dt, + noise, a share outlier_fraction replaced "
                    "by a uniform short reading in [min_m, distance], rounded to lsb_m; below min_m: -inf, beyond "
                    "max_m or no return: +inf (REP 117)",
    "laser": "2D scanner, frame to body by rpy_deg; beam j direction [cos psi_j, sin psi_j, 0] in the scanner frame, "
             "psi from -fov/2 to +fov/2 in beams - 1 steps (angle_min + j angle_increment); the default rpy "
             "[-90, -90, 0] gives R_bl = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]: scanner x = body down (psi = 0 looks "
             "straight down), scanner y = body forward (psi > 0 towards the nose), scanner z = body right, so the "
             "scan plane is the body's x-z plane; every beam of a scan measures at t - dt (no sweep within a "
             "scan); + noise; +inf no return within max_m, -inf closer than min_m; bag only (no MAVLink or "
             "DataFlash form)",
    "magnetometer": "m = R_bm^T R(tau)^T m_e + b(t) + c I(tau) + n, rounded to lsb, tau = t - dt; R_bm magnetometer "
                    "frame to body by rpy_deg, m_e = field_ned_gauss (NED, gauss), b the hard iron in the "
                    "magnetometer frame (random walk from bias_start), c = motor_c (gauss per ampere, magnetometer "
                    "frame) times the true battery current I at tau (the motors' interference; there whether or "
                    "not the battery sensor is enabled); a share nan_fraction of the samples NaN",
    "battery": "the true current I(t) = idle_a + k hover_a (|f| / g)^1.5 (A), f = a_w - g_w the specific force, k = 0 "
               "before the take-off starts (t < still_s: motors off), 1 from then on (rotor power ~ thrust^1.5, "
               "current ~ power at a constant voltage); the sensor reads I(t) + n at its stamps t (whole ms, its "
               "own grid, no latency), rounded to lsb_a, clipped at 0. The messages' other fields (voltage, "
               "consumed charge and energy, remaining) describe a plausible 4S 5 Ah LiPo: not truth",
    "tlog": "HIGHRES_IMU (FRD, m/s^2, rad/s, time_usec = t * 1e6, fields_updated 0b111111: accel, gyro) and "
            "GPS_RAW_INT (time_usec = stamp * 1e6, fix_type 3, lat/lon 1e-7 deg, alt mm ellipsoidal, vel = "
            "horizontal speed cm/s, cog cdeg; no vertical velocity); SCALED_PRESSURE (time_boot_ms, press_abs "
            "hPa, temperature cdegC); DISTANCE_SENSOR (time_boot_ms, current_distance cm, min/max_distance cm, "
            "id 0, orientation 25 = PITCH_270 down; out of range: max_distance + 1 or min_distance - 1); the "
            "magnetometer as HIGHRES_IMU messages of its own (time_usec = stamp, xmag.. gauss in the "
            "magnetometer frame, NaN kept, fields_updated 0b111000000: only the mag), which the reader gives "
            "as mag[0]; BATTERY_STATUS (id 0, current_battery cA; no time field: calibgraph's reader times it "
            "by the last SCALED_PRESSURE / DISTANCE_SENSOR, which gives the reading's own stamp, and drops "
            "readings before the first of those); record times log_start_unix + t",
    "bag": "ROS 1, REP-103: /imu/data sensor_msgs/Imu in body FLU (x forward, y left, z up: FRD with y and z "
           "negated; at rest z reads +g), /fix sensor_msgs/NavSatFix (ellipsoidal altitude, ENU covariance), "
           "/fix_velocity geometry_msgs/TwistStamped (ENU: east, north, up), /baro sensor_msgs/FluidPressure "
           "(Pa), /range sensor_msgs/Range (m, frame 'range', INFRARED, REP 117 +-inf), /scan "
           "sensor_msgs/LaserScan (m, frame 'laser', +inf no return), /mag sensor_msgs/MagneticField (tesla, the "
           "magnetometer frame's FLU version: (x, -y, -z) of its FRD reading; NaN kept), /battery "
           "sensor_msgs/BatteryState (current A, negative while discharging as the message defines: -I; "
           "calibgraph's reader gives +I); header stamps log_start_unix + t",
    "bin": "ArduPilot DataFlash: IMU (FRD, GyrX.. rad/s, AccX.. m/s^2, float32, TimeUS = t * 1e6), GPS (TimeUS = "
           "stamp * 1e6, Status 3, Lat/Lng 1e-7 deg, Alt cm ellipsoidal (in the MSL field; Und 0), Spd m/s, GCrs deg, "
           "VZ m/s positive down) and GPA (HAcc, VAcc, SAcc the simulated 1-sigma, VV 1) with each fix; BARO "
           "(Press Pa, Temp degC, Alt m above the first second's pressure); RFND (Dist m, Stat 4 good, out of "
           "range Dist 0 with Stat 2 too close or 3 too far, Orient 25); MAG (MagX.. milligauss, the magnetometer "
           "frame; NaN samples not logged); BAT (Instance 0, Curr A)",
    "truth_csv": "one row per GPS stamp t: the IMU's state at t (p NED, v NED, q body to world, IMU biases), the "
                 "GPS bias b_p(t) (n, e, d), the barometer's height bias b_baro(t) (m) and the magnetometer's hard "
                 "iron b(t) (gauss, magnetometer frame), empty for a disabled sensor; then current, the true "
                 "battery current I(t) (A; always given)",
}


def truth_yaml(s: FlightSession) -> dict:
    cfg = s.config
    return {
        "simulate": "flight",
        "seed": cfg.seed,
        "conventions": CONVENTIONS,
        "log_start_unix": s.log_start_unix,
        "gps_start_s": s.gps_start,
        "gravity": cfg.gravity,
        "origin": {"lat_deg": s.origin[0], "lon_deg": s.origin[1], "h_m": s.origin[2], "height": "WGS84 ellipsoidal"},
        "lever_arm": [float(x) for x in s.lever_arm],
        "time_offset_s": s.time_offset_s,
        "imu": {
            "rate_hz": cfg.imu.rate_hz, "samples": int(len(s.imu_t)), "sample": cfg.imu.sample,
            "jitter_s": cfg.imu.jitter_s,
            "accel_noise_sigma_per_sample": cfg.imu.accel_noise_density * math.sqrt(cfg.imu.rate_hz),
            "gyro_noise_sigma_per_sample": cfg.imu.gyro_noise_density * math.sqrt(cfg.imu.rate_hz),
            "accel_bias_start": list(cfg.imu.accel_bias_start), "gyro_bias_start": list(cfg.imu.gyro_bias_start),
            "accel_bias_end": [float(x) for x in s.truth.accel_bias[-1]],
            "gyro_bias_end": [float(x) for x in s.truth.gyro_bias[-1]],
        },
        "gps": {"fixes": int(len(s.gps_t)), "outliers": int(s.truth.gps_outlier.sum()),
                "outlier_stamps": [float(x) for x in s.gps_t[s.truth.gps_outlier]]},
        "still_s": cfg.still_s,
        "motion": flight_stats(s),
        **sensor_truth(s),
        **gnss_truth(s),
        "config": cfg.model_dump(mode="json"),
    }


def _floats(x) -> list[float]:
    return [float(v) + 0.0 for v in np.asarray(x, dtype=np.float64).reshape(-1)]


def _matrix(R: np.ndarray) -> list[list[float]]:
    return [_floats(row) for row in np.where(np.abs(R) < 1e-15, 0.0, R)]


def sensor_truth(s: FlightSession) -> dict:
    """truth.yaml's sections of the barometer, range finder, laser, magnetometer and battery (absent
    when disabled)."""
    cfg = s.config
    out: dict = {}
    if s.range is not None or s.laser is not None:
        out["scene"] = {"ground_z_m": cfg.range.ground_z_m,
                        "obstacles": [dict(zip(("north_m", "east_m", "size_m", "height_m"), _floats(o)))
                                      for o in cfg.range.obstacles]}
    if s.baro is not None:
        b = s.baro
        ends = s.baro_bias_fn(np.array([0.0, cfg.duration_s]))  # b_baro at t = 0 and at the end
        out["baro"] = {
            "samples": int(len(b.t)), "rate_hz": cfg.baro.rate_hz, "time_offset_s": b.time_offset_s,
            "altitude_of_p_z_0_m": s.origin[2], "bias_start_m": float(ends[0, 0]), "bias_end_m": float(ends[1, 0]),
            "bias_track_m": {"min": float(b.bias.min()), "max": float(b.bias.max()), "mean": float(b.bias.mean()),
                             "std": float(b.bias.std())},
            "spikes": int(b.spike.sum()), "sigma_m": cfg.baro.sigma_m,
        }
    if s.range is not None:
        r = s.range
        out["range"] = {
            "samples": int(len(r.t)), "lever_arm": _floats(r.lever_arm), "rpy_deg": list(cfg.range.rpy_deg),
            "R_bs": _matrix(r.R_bs), "time_offset_s": r.time_offset_s,
            "out_of_range_low": int(np.sum(r.distance_m == -np.inf)),
            "out_of_range_high": int(np.sum(r.distance_m == np.inf)), "outliers": int(r.outlier.sum()),
            "obstacle_hits": int(np.sum(r.hit > 0)),
        }
    if s.laser is not None:
        l = s.laser
        out["laser"] = {
            "scans": int(len(l.t)), "beams": int(len(l.angles)), "angle_min_rad": float(l.angles[0]),
            "angle_increment_rad": float(l.angles[1] - l.angles[0]), "lever_arm": _floats(l.lever_arm),
            "rpy_deg": list(cfg.laser.rpy_deg), "R_bl": _matrix(l.R_bl), "time_offset_s": l.time_offset_s,
            "no_return_share": float(np.mean(l.ranges == np.inf)), "obstacle_hit_share": float(np.mean(l.hit > 0)),
        }
    if s.mag is not None:
        m = s.mag
        ends = s.mag_bias_fn(np.array([0.0, cfg.duration_s]))
        out["mag"] = {
            "samples": int(len(m.t)), "field_ned_gauss": _floats(m.field_ned), "rpy_deg": list(cfg.mag.rpy_deg),
            "R_bm": _matrix(m.R_bm), "time_offset_s": m.time_offset_s, "bias_start": _floats(ends[0]),
            "bias_end": _floats(ends[1]), "sigma": cfg.mag.sigma, "nan_samples": int(m.nan.sum()),
            "motor_c": _floats(m.motor_c), "motor_c_units": "gauss per ampere, magnetometer frame",
            "interference_gauss": {"min": _floats(m.interference.min(axis=0)),
                                   "max": _floats(m.interference.max(axis=0))},
        }
    if s.battery is not None:
        b, c = s.battery, cfg.battery
        flying = b.t >= cfg.still_s
        stats = lambda x: {"min": float(x.min()), "max": float(x.max()), "mean": float(x.mean())}  # noqa: E731
        out["battery"] = {
            "samples": int(len(b.t)), "rate_hz": c.rate_hz, "idle_a": c.idle_a, "hover_a": c.hover_a,
            "hover_current_a": c.idle_a + c.hover_a, "sigma_a": c.sigma_a, "lsb_a": c.lsb_a,
            "current_a": stats(b.true_a), "flight_current_a": stats(b.true_a[flying]) if flying.any() else None,
            "measured_a": stats(b.current_a),
        }
    return out


GNSS_TRUTH_CSV = "truth_gnss.csv"
GNSS_TRUTH_CSV_HEADER = ("time_us,rx_log_t,tag_gps,t_gps,clock_bias_m,clock_drift_mps,x,y,z,n,e,d,satellites")


def gnss_truth(s: FlightSession) -> dict:
    """truth.yaml's ``gnss_raw`` section (absent without raw GNSS): the clocks and how they relate."""
    if s.gnss is None:
        return {}
    gn, g = s.gnss, s.config.gnss_raw
    tr, obs = gn.sim.truth, gn.sim.obs
    bias = tr.clock_bias
    out_rows = np.flatnonzero(tr.outlier)
    return {"gnss_raw": {
        "navigation": gn.navigation.name,
        "epochs": int(len(tr.tags)), "measurements": int(len(obs)), "rate_hz": g.rate_hz,
        "satellites": sorted({f"{a}{int(b):02d}" for a, b in zip(obs.system, obs.prn)}),
        "first_tag_gps_s": float(tr.tags[0]), "last_tag_gps_s": float(tr.tags[-1]),
        "week": int(np.floor(tr.tags[0] / 604800.0)), "leap_seconds": gn.leap_s,
        "gps_start_s": s.gps_start, "log_clock_drift_ppm": s.log_clock_ppm, "time_offset_s": gn.time_offset_s,
        "clock_bias_m": {"first": float(bias[0]), "last": float(bias[-1]), "min": float(bias.min()),
                         "max": float(bias.max())},
        "clock_drift_mps": {"first": float(tr.clock_drift[0]), "last": float(tr.clock_drift[-1])},
        "clock_resets_tag_gps_s": [float(x) for x in tr.tags[gn.clock_reset]],
        "outliers": [{"tag_gps_s": float(obs.t[r]), "satellite": f"{obs.system[r]}{int(obs.prn[r]):02d}",
                      "m": float(tr.outlier[r])} for r in out_rows],
        "per_epoch": GNSS_TRUTH_CSV,
        "clocks": ("GPS time of log-clock time t (s): gps = gps_start_s + t (1 + log_clock_drift_ppm 1e-6); an "
                   "epoch's receiver time tag T (GRXH week, rcvTime: the receiver clock's reading) is the true "
                   "reception time t_gps plus the receiver clock bias: T = t_gps + clock_bias_m / c; its TimeUS "
                   "(GRXH and GRXS) is the log-clock time of t_gps + time_offset_s, rounded to 1 us. "
                   f"{GNSS_TRUTH_CSV} per epoch: time_us (TimeUS s), rx_log_t (the log-clock time of t_gps), "
                   "tag_gps (T), t_gps, clock_bias_m (c dt_r, GPS), clock_drift_mps, x y z (the antenna p + R "
                   "lever_arm at t_gps, ECEF m, WGS84), n e d (the same, NED about origin), satellites"),
        "pseudorange": ("simulate_gnss: geometric range (light time, Earth rotation) + clock_bias_m - c dt_sat "
                        "(broadcast, with TGD) + ionosphere (thin shell, not Klobuchar) + troposphere + noise "
                        "(noise_scale sqrt(0.3^2 + 0.3^2 / sin^2 el) m) + sisre + outliers, of the antenna; carrier "
                        "phase its own model with each arc's ambiguity moved so that the phase starts near the "
                        "pseudorange (u-blox's convention); Doppler positive approaching; lock time ms since the "
                        "arc's start; trkStat 7 (prValid, cpValid, halfCyc)"),
    }}


def write_gnss_truth_csv(path: Path, s: FlightSession) -> int:
    """One row per raw GNSS epoch: see :func:`gnss_truth`'s ``clocks``."""
    gn = s.gnss
    tr = gn.sim.truth
    count = np.bincount(tr.epoch, minlength=len(tr.tags))
    with open(path, "w", newline="", encoding="utf-8") as handle:
        handle.write(GNSS_TRUTH_CSV_HEADER + "\n")
        writer = csv.writer(handle)
        for k in range(len(tr.tags)):
            writer.writerow([f"{gn.time_us[k]:.6f}", f"{gn.rx_log_t[k]:.9f}", f"{tr.tags[k]:.6f}", f"{tr.t[k]:.9f}",
                             f"{tr.clock_bias[k]:.4f}", f"{tr.clock_drift[k]:.6f}",
                             *(f"{x:.4f}" for x in tr.position[k]), *(f"{x + 0.0:.4f}" for x in gn.antenna_ned[k]),
                             int(count[k])])
    return len(tr.tags)


def load_config(spec: str | Path = ALIAS, overrides: Sequence[str] = ()) -> FlightSimulateConfig:
    """A config file or packaged name (``flight`` means ``simulate_flight``) with ``--set`` overrides."""
    spec = ALIAS if str(spec) == "flight" and not Path(spec).is_file() else spec
    raw, source = load_raw(spec, list(overrides))
    return validate(FlightSimulateConfig, raw, str(source), overrides)  # type: ignore[return-value]


def simulate_flight_from_config(spec: str | Path | dict, out: Path, overrides: Sequence[str] = ()) -> list[Path]:
    """Write ``session.tlog``, ``session.bag``, ``session.bin`` (per ``outputs``), ``truth.csv`` and
    ``truth.yaml`` into the folder ``out``, atomically; with ``gnss_raw.enabled`` also ``session.bin``
    (whatever ``outputs`` says: the raw GNSS is in it), a copy of the navigation file and
    ``truth_gnss.csv``. Returns the paths written."""
    cfg = FlightSimulateConfig.model_validate(spec) if isinstance(spec, dict) else load_config(spec, overrides)
    session = simulate_flight(cfg)
    names = []
    with atomic_directory(out, marker="truth.yaml") as tmp:
        if "tlog" in cfg.outputs:
            write_tlog(tmp / "session.tlog", session)
            names.append("session.tlog")
        if "bag" in cfg.outputs:
            write_bag(tmp / "session.bag", session)
            names.append("session.bag")
        if "bin" in cfg.outputs or session.gnss is not None:  # raw GNSS is in the DataFlash log only
            write_bin(tmp / "session.bin", session)
            names.append("session.bin")
        if session.gnss is not None:  # the navigation file beside the log, for `--input session.bin --input NAV`
            nav_name = session.gnss.navigation.name
            shutil.copyfile(session.gnss.navigation, tmp / nav_name)
            write_gnss_truth_csv(tmp / GNSS_TRUTH_CSV, session)
            names += [nav_name, GNSS_TRUTH_CSV]
        write_truth_csv(tmp / "truth.csv", session)
        (tmp / "truth.yaml").write_text(dump_yaml(truth_yaml(session)), encoding="utf-8")
        names += ["truth.csv", "truth.yaml"]
    return [Path(out) / n for n in names]


__all__ = ["FlightSimulateConfig", "FlightSession", "FlightTruth", "TruthState", "FlightPath", "simulate_flight",
           "simulate_flight_from_config", "load_config", "truth_yaml", "flight_stats", "matrix_to_quat",
           "quat_to_matrix", "LOG_START_UNIX", "TRUTH_CSV_HEADER", "BaroData", "RangeData", "LaserData", "MagData",
           "BatteryData", "true_current", "battery_fields", "GnssRawData", "simulate_gnss_raw", "gnss_raw_records",
           "gnss_truth", "write_gnss_truth_csv", "time_base", "gps_minus_utc",
           "BiasTrack", "isa_pressure", "isa_altitude", "rpy_matrix", "cast_rays", "write_tlog", "write_bag",
           "write_bin", "write_truth_csv", "sensor_truth"]
