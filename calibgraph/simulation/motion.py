"""Continuous-time motion of a multi-pose session: still poses joined by turns whose axis changes,
and a hand's tremor, evaluated at any instant (each sensor samples it on its own clock).

The orientation (body FRD to world NED) is

    R(t) = P(t) Exp(delta(t))

- ``P(t)``: still at pose ``R_i``, or in a turn from ``R_i`` to ``R_{i+1}`` over ``[t0, t0 + D]``,
  ``P = R_i Exp(s(tau) phi) Exp(c(tau) psi)``, ``tau = (t - t0) / D``, with ``phi = Log(R_i^T R_{i+1})``,
  ``psi`` perpendicular to ``phi`` (``|psi| = wobble |phi|``), ``s = tau - sin(2 pi tau) / (2 pi)`` and
  ``c = sin^4(pi tau)``: the turn starts and ends at rest, with no jump in its angular
  acceleration (a hand starts a turn smoothly), and its rate's axis swings from ``phi``
  towards ``psi`` and back (the axes do not commute, so no single axis carries the turn).
- ``delta(t)``: the hand's tremor after the still start (on a table), a sum of sinusoids per axis
  at frequencies drawn in ``tremor_hz`` with random phases, of RMS ``tremor_deg`` per axis, faded
  in over 0.5 s as the hand picks the sensor up.

The body rate is ``omega = vee(R^T dR/dt)``, taken by a central difference over 1 us of the exact
``R(t)`` (error ~1e-9 of the rate), so the simulator needs no rate formula of its own that an
estimator could share. The sensor is turned about a pivot (a hand's wrist) at ``pivot`` in the
body frame, so it moves: ``p(t) = -P(t) pivot`` (a fixed pivot in the world), and its acceleration
``p''(t)`` is taken by a central second difference over 0.1 ms (error ~1e-8 m/s^2). The linear
tremor (world, m/s^2) is a sum of sinusoids in the tremor's band, of RMS ``tremor_accel`` per axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibgraph.rotation import exp_so3, exp_so3_batch, log_so3, random_rotation

_FADE_S = 0.5  # s over which the tremor fades in when the hand picks the sensor up
_TONES = 6  # sinusoids per axis of the tremor


def check_band(band: tuple[float, float]) -> tuple[float, float]:
    """A tremor band ``[low, high]`` in Hz, ``0 < low < high`` (a config validator's check)."""
    if not 0 < band[0] < band[1]:
        raise ValueError("tremor_hz: give [low, high] with 0 < low < high")
    return band


@dataclass(frozen=True)
class Tremor:
    """Sums of sinusoids per axis: ``x_j(t) = sum_k A_jk sin(2 pi f_jk t + p_jk)``, on after ``start``."""

    freq: np.ndarray  # (3, K) Hz
    phase: np.ndarray  # (3, K)
    amplitude: np.ndarray  # (3, K)
    start: float

    @classmethod
    def draw(cls, rng: np.random.Generator, rms: float, band: tuple[float, float], start: float) -> "Tremor":
        freq = rng.uniform(band[0], band[1], size=(3, _TONES))
        phase = rng.uniform(0.0, 2.0 * np.pi, size=(3, _TONES))
        weight = rng.uniform(0.5, 1.0, size=(3, _TONES))
        # a sinusoid of amplitude A has RMS A / sqrt(2): scale each axis to the RMS asked
        amplitude = weight * rms * np.sqrt(2.0) / np.sqrt(np.sum(weight**2, axis=1, keepdims=True))
        return cls(freq, phase, amplitude, start)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """The tremor at times ``t`` (N,) -> (N, 3)."""
        arg = 2.0 * np.pi * self.freq[None] * t[:, None, None] + self.phase[None]
        x = np.sum(self.amplitude[None] * np.sin(arg), axis=2)
        u = np.clip((t - self.start) / _FADE_S, 0.0, 1.0)
        return x * (u * u * (3.0 - 2.0 * u))[:, None]  # smoothstep fade-in


@dataclass(frozen=True)
class PoseMotion:
    """A multi-pose session's motion: segments ``k`` from ``t_start[k]`` for ``duration[k]`` s,
    still (``turn[k]`` False) at ``R[k]``, or turning from ``R[k]`` by ``phi[k]`` and ``psi[k]``."""

    t_start: np.ndarray
    duration: np.ndarray
    turn: np.ndarray
    R: np.ndarray  # (S, 3, 3) the pose a segment starts from
    phi: np.ndarray  # (S, 3)
    psi: np.ndarray  # (S, 3)
    tremor_angle: Tremor | None
    tremor_accel: Tremor | None
    pivot: np.ndarray  # (3,) body frame, m: the point the hand turns the sensor about

    @property
    def end(self) -> float:
        return float(self.t_start[-1] + self.duration[-1])

    def still_periods(self) -> list[tuple[float, float]]:
        return [(float(a), float(a + d)) for a, d, m in zip(self.t_start, self.duration, self.turn) if not m]

    def path(self, t: np.ndarray) -> np.ndarray:
        """``P(t)``: the poses and turns without tremor, (N, 3, 3)."""
        t = np.asarray(t, float)
        k = np.clip(np.searchsorted(self.t_start, t, side="right") - 1, 0, len(self.t_start) - 1)
        tau = np.clip((t - self.t_start[k]) / self.duration[k], 0.0, 1.0)
        moving = self.turn[k]
        s = np.where(moving, tau - np.sin(2.0 * np.pi * tau) / (2.0 * np.pi), 0.0)
        c = np.where(moving, np.sin(np.pi * tau) ** 4, 0.0)
        return self.R[k] @ exp_so3_batch(s[:, None] * self.phi[k]) @ exp_so3_batch(c[:, None] * self.psi[k])

    def orientation(self, t: np.ndarray) -> np.ndarray:
        """``R(t) = P(t) Exp(delta(t))``, body to world, (N, 3, 3)."""
        t = np.asarray(t, float)
        R = self.path(t)
        if self.tremor_angle is None:
            return R
        return R @ exp_so3_batch(self.tremor_angle(t))

    def body_rate(self, t: np.ndarray, h: float = 5e-7) -> np.ndarray:
        """``omega(t) = vee(R^T dR/dt)`` in the body frame (rad/s), (N, 3)."""
        t = np.asarray(t, float)
        D = np.einsum("nji,njk->nik", self.orientation(t - h), self.orientation(t + h))
        # the rotation vector of the small rotation D (angle ~ 1e-6 rad): its skew part
        w = np.stack([D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]], axis=1) / 2.0
        return w / (2.0 * h)

    def specific_force(self, t: np.ndarray, gravity: float) -> np.ndarray:
        """``f = R^T (a - g)`` in the body frame, NED gravity ``(0, 0, g)``, (N, 3)."""
        t = np.asarray(t, float)
        a = -np.array([0.0, 0.0, gravity])[None, :].repeat(len(t), axis=0)
        if np.any(self.pivot):
            h = 1e-4
            p = [-self.path(t + d) @ self.pivot for d in (-h, 0.0, h)]
            a = a + (p[0] - 2.0 * p[1] + p[2]) / h**2
        if self.tremor_accel is not None:
            a = a + self.tremor_accel(t)
        return np.einsum("nji,nj->ni", self.orientation(t), a)


def draw_motion(rng: np.random.Generator, init_duration: float, poses: int, static_duration: tuple[float, float],
                motion_duration: tuple[float, float], *, wobble: float = 0.0, tremor_deg: float = 0.0,
                tremor_accel: float = 0.0, tremor_hz: tuple[float, float] = (4.0, 12.0), pivot_m: float = 0.0,
                extra: np.random.Generator | None = None) -> PoseMotion:
    """A session still for ``init_duration``, then turned into ``poses - 1`` orientations drawn
    uniformly from SO(3), each held for a time drawn from ``static_duration``. ``rng`` draws the
    poses and durations (in the order :func:`calibgraph.simulation.imu.pose_path` draws them);
    ``extra`` (default: ``rng``) draws the turns' second axes, the tremor and the pivot's direction
    (``pivot_m`` from the sensor)."""
    extra = rng if extra is None else extra
    R = random_rotation(rng)
    starts, durations, turning, Rs, phis, psis = [0.0], [init_duration], [False], [R], [np.zeros(3)], [np.zeros(3)]
    t = init_duration
    for _ in range(poses - 1):
        target = random_rotation(rng)
        phi = log_so3(R.T @ target)
        move = float(rng.uniform(*motion_duration))
        hold = float(rng.uniform(*static_duration))
        side = np.cross(phi, extra.normal(size=3))
        psi = side / max(np.linalg.norm(side), 1e-300) * wobble * np.linalg.norm(phi)
        starts += [t, t + move]
        durations += [move, hold]
        turning += [True, False]
        Rs += [R, R @ exp_so3(phi)]
        phis += [phi, np.zeros(3)]
        psis += [psi, np.zeros(3)]
        R = R @ exp_so3(phi)
        t += move + hold
    angle = Tremor.draw(extra, np.radians(tremor_deg), tremor_hz, init_duration) if tremor_deg > 0 else None
    accel = Tremor.draw(extra, tremor_accel, tremor_hz, init_duration) if tremor_accel > 0 else None
    direction = extra.normal(size=3)
    pivot = direction / np.linalg.norm(direction) * pivot_m
    return PoseMotion(np.array(starts), np.array(durations), np.array(turning), np.array(Rs), np.array(phis),
                      np.array(psis), angle, accel, pivot)
