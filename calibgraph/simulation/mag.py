"""Simulated magnetometer sessions with known hard and soft iron (and IMU alignment): the truth
for the magnetometer's accuracy tests.

Two kinds of motion:

- ``hand``: the vehicle is turned continuously by hand, along geodesics between orientations
  drawn uniformly from SO(3), one every ``turn_seconds`` (or about one body axis only, with
  ``planar_axis``, the case the calibration must refuse);
- ``poses``: still for ``init_duration``, then held still in ``poses`` orientations with turns
  between them (the accelerometer's static poses give gravity's direction for the alignment);
- ``heading_poses``: as ``poses`` but level, in headings only (the case the alignment must
  refuse), followed by ``samples`` hand-turned samples for the magnetometer.

The world field (NED) has strength ``field_gauss`` and inclination ``dip_deg`` (down positive).
In the body frame (FRD) the accelerometer reads ``f = -R^T g`` and the field is ``h = R^T h_w``;
the magnetometer's frame is ``R_body_mag`` from the body: ``h_mag = R_body_mag^T h``. Raw readings
invert the model ``m = T K (raw - b)`` with ``||m|| = 1``: ``raw = b + (T K)^-1 (h_mag / |h| +
noise)``, with white noise of ``noise_sigma`` per axis (in field units); a share ``outliers`` of
the samples gets a spike of 0.2-1 field added. With ``structure: general`` T also holds the
rotation into the body frame, so ``R_body_mag`` must then be the identity. The truth's K and b are
in the raw units: ``K = scale / |h|_raw``, ``b = hard_iron x |h|_raw`` (hard iron in field units).

``realism`` adds what real hand-turned sessions have beyond that model (all off by default):

- ``turn_wobble``: each hand turn's axis changes during the turn,
  ``R(tau) = R_i Exp(s(tau) phi) Exp(c(tau) psi)`` with ``psi`` perpendicular to ``phi``,
  ``|psi| = turn_wobble |phi|``, ``s = (1 - cos(pi tau)) / 2`` and ``c = sin(pi tau)``, zero at
  both ends (so the turn still ends on ``R_(i+1)``);
- ``tremor_deg``: hand tremor, ``R(t) <- R(t) Exp(delta(t))`` with ``delta`` Gaussian noise
  band-limited to ``tremor_hz`` (4-12 Hz), ``tremor_deg`` RMS per axis;
- ``bias_walk``: the hard iron walks, ``b(t_k) = b + sum_j w_j``, ``w_j ~ N(0, bias_walk^2 dt)``
  (field units per sqrt(s)); the truth written is its time mean, which ``b`` is set to;
- ``quantum``: raw readings rounded to this step of the raw units (an LSB: 0.0015 gauss =
  0.15 uT); counts are rounded to integers in any case.
- ``accel_rate_hz``, ``accel_phase_s``: the accelerometer on its own clock (poses motions),
  sampling at ``accel_rate_hz`` from ``accel_phase_s`` after the magnetometer's first sample, the
  orientation between the magnetometer's samples along the geodesic
  ``R_i Exp(u Log(R_i^T R_(i+1)))``; ``accel.txt`` then has its own times, and the tlog gives each
  sensor its own HIGHRES_IMU messages (``fields_updated``), as autopilots log them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
from pydantic import Field, field_validator, model_validator

from calibgraph.config import Strict, load_raw, validate
from calibgraph.errors import ConfigError
from calibgraph.exports import GAUSS_PER
from calibgraph.output import atomic_directory, dump_yaml
from calibgraph.rotation import exp_so3, exp_so3_batch, log_so3, random_rotation
from calibgraph.simulation.imu import TrueTriad, pose_path, true_triad
from calibgraph.simulation.motion import check_band



class MagTruth(Strict):
    structure: Literal["symmetric", "general"] = "symmetric"
    misalignment: list[float] = Field(default_factory=lambda: [0.045, -0.06, 0.035])
    scale: list[float] = Field(default_factory=lambda: [1.08, 0.92, 1.03], min_length=3, max_length=3)
    hard_iron: list[float] = Field(default_factory=lambda: [2.1, -1.7, 1.2], min_length=3, max_length=3)
    noise_sigma: float = Field(0.004, ge=0)
    outliers: float = Field(0.02, ge=0, le=0.5)


class MagRealism(Strict):
    """What real sessions have beyond the calibration's model (0: off)."""

    turn_wobble: float = Field(0.0, ge=0, le=1)  # the second axis of a hand turn, a share of its angle
    tremor_deg: float = Field(0.0, ge=0, le=1)  # RMS per axis (hands: 0.02-0.1)
    tremor_hz: tuple[float, float] = (4.0, 12.0)  # its band
    bias_walk: float = Field(0.0, ge=0)  # hard iron random walk, field units per sqrt(s)
    quantum: float = Field(0.0, ge=0)  # raw readings rounded to this step (raw units; 0: not rounded)
    accel_rate_hz: float | None = Field(None, gt=0)  # the accelerometer's own rate (None: the magnetometer's clock)
    accel_phase_s: float = Field(0.0, ge=0, le=1)  # its first sample after the magnetometer's

    _band = field_validator("tremor_hz")(classmethod(lambda cls, v: check_band(v)))


class MagSimulateConfig(Strict):
    simulate: Literal["magnetometer_session"] = "magnetometer_session"
    seed: int = 0
    motion: Literal["hand", "poses", "heading_poses"] = "hand"
    rate_hz: float = Field(50.0, gt=0)
    samples: int = Field(2000, ge=10)  # hand: how many
    turn_seconds: float = Field(1.0, gt=0)  # hand: time between the random orientations
    planar_axis: Literal["x", "y", "z"] | None = None  # hand: turn about this body axis only
    init_duration: float = Field(10.0, gt=0)  # poses
    poses: int = Field(30, ge=1)
    static_duration: tuple[float, float] = (2.0, 3.0)
    motion_duration: tuple[float, float] = (1.0, 1.5)
    field_gauss: float = Field(0.5, gt=0)
    dip_deg: float = Field(60.0, ge=-90, le=90)
    units: Literal["gauss", "mgauss", "uT", "nT", "tesla", "counts"] = "gauss"
    counts_per_gauss: float = Field(1090.0, gt=0)
    magnetometer: MagTruth = Field(default_factory=MagTruth)
    R_body_mag_rpy_deg: tuple[float, float, float] = (2.0, -1.5, 4.0)
    accel_noise: float = Field(0.01, ge=0)  # m/s^2 per axis; the accelerometer is ideal otherwise
    gravity: float = 9.80665
    outputs: list[Literal["table", "tlog"]] = Field(default_factory=lambda: ["table"])
    realism: MagRealism = Field(default_factory=MagRealism)

    @model_validator(mode="after")
    def _general_has_no_rotation(self):
        if self.magnetometer.structure == "general" and any(self.R_body_mag_rpy_deg):
            raise ValueError("with magnetometer.structure: general, T holds the rotation: set R_body_mag_rpy_deg: [0, 0, 0]")
        return self


@dataclass
class MagSession:
    t: np.ndarray
    mag: np.ndarray  # raw (N, 3) in the configured units
    accel: np.ndarray  # m/s^2 (N, 3)
    rotations: np.ndarray  # body -> world (N, 3, 3)
    outlier: np.ndarray  # (N,) bool
    static: list[tuple[float, float]]
    truth: dict
    t_accel: np.ndarray | None = None  # the accelerometer's own times (None: ``t``)

    @property
    def accel_t(self) -> np.ndarray:
        return self.t if self.t_accel is None else self.t_accel


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (aerospace ZYX), angles in radians."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _axis_rotation(axis: str, angle: float) -> np.ndarray:
    return exp_so3(angle * np.eye(3)["xyz".index(axis)])


def _hand_path(cfg: MagSimulateConfig, rng) -> np.ndarray:
    per_turn = max(2, int(round(cfg.turn_seconds * cfg.rate_hz)))
    keys = cfg.samples // per_turn + 2
    if cfg.planar_axis is not None:
        base = random_rotation(rng)
        angles = np.cumsum(rng.uniform(0.5, 2.5, keys))
        targets = [base @ _axis_rotation(cfg.planar_axis, a) for a in angles]
    else:
        targets = [random_rotation(rng) for _ in range(keys)]
    out = []
    wobble = cfg.realism.turn_wobble if cfg.planar_axis is None else 0.0  # planar: about one axis only
    for R0, R1 in zip(targets[:-1], targets[1:]):
        phi = log_so3(R0.T @ R1)
        tau = np.arange(per_turn) / per_turn
        s = (1 - np.cos(np.pi * tau)) / 2
        psi = wobble * np.linalg.norm(phi) * _perpendicular(phi, rng) if wobble > 0 else np.zeros(3)
        # Exp(s phi) Exp(c psi): the rate's axis turns from phi towards psi and back; c(0) = c(1) = 0
        c = np.sin(np.pi * tau)
        out.extend(R0 @ exp_so3(si * phi) @ exp_so3(ci * psi) for si, ci in zip(s, c))
    return np.array(out[: cfg.samples])


def _perpendicular(v: np.ndarray, rng) -> np.ndarray:
    """A unit vector perpendicular to ``v``, at a random angle about it."""
    a = rng.normal(size=3)
    a -= v * (a @ v) / max(v @ v, 1e-300)
    return a / np.linalg.norm(a)


def tremor(rng, n: int, rate_hz: float, rms_deg: float, band_hz: tuple[float, float]) -> np.ndarray:
    """(n, 3) rotation vectors (rad) of hand tremor: white Gaussian noise whose spectrum is cut to
    ``band_hz`` (FFT), scaled to ``rms_deg`` RMS per axis."""
    if rms_deg == 0 or n < 4:
        return np.zeros((n, 3))
    spectrum = np.fft.rfft(rng.normal(size=(n, 3)), axis=0)
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    spectrum[(f < band_hz[0]) | (f > band_hz[1])] = 0.0
    x = np.fft.irfft(spectrum, n=n, axis=0)
    rms = np.sqrt(np.mean(x**2, axis=0))
    return x * np.radians(rms_deg) / np.where(rms > 0, rms, 1.0)


def _heading_path(cfg: MagSimulateConfig, rng) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Level poses that differ in heading only (the nose pitched up 35° on each turn, so that the
    accelerometer sees the turns), then ``samples`` hand-turned ones for the magnetometer."""
    dt = 1.0 / cfg.rate_hz
    rotations = [np.eye(3)] * int(round(cfg.init_duration / dt))
    static = [(0.0, (len(rotations) - 1) * dt)]
    yaw = 0.0
    for _ in range(cfg.poses - 1):
        target = rng.uniform(-np.pi, np.pi)
        n = max(2, int(round(rng.uniform(*cfg.motion_duration) / dt)))
        for s in (1 - np.cos(np.pi * np.arange(1, n + 1) / n)) / 2:
            rotations.append(_axis_rotation("z", yaw + s * (target - yaw)) @ _axis_rotation("y", 0.6 * np.sin(np.pi * s)))
        yaw = target
        start = len(rotations) * dt
        rotations.extend([_axis_rotation("z", yaw)] * int(round(rng.uniform(*cfg.static_duration) / dt)))
        static.append((start, (len(rotations) - 1) * dt))
    return np.concatenate([np.array(rotations), _hand_path(cfg, rng)]), static


def field_raw(cfg: MagSimulateConfig) -> float:
    """The field's strength in the raw units."""
    return cfg.field_gauss * (cfg.counts_per_gauss if cfg.units == "counts" else 1.0 / GAUSS_PER[cfg.units])


def true_calibration(cfg: MagSimulateConfig) -> TrueTriad:
    """The true calibration of the raw readings, for ``field_norm: 1``."""
    truth = cfg.magnetometer
    h = field_raw(cfg)
    return true_triad(truth.structure, truth.misalignment, np.asarray(truth.scale) / h,
                      np.asarray(truth.hard_iron) * h, "magnetometer")


def truth_theta(cfg: MagSimulateConfig) -> tuple[TrueTriad, np.ndarray]:
    """The true calibration and its ``[misalignment, K, b]`` (the order results list them in)."""
    true = true_calibration(cfg)
    return true, true.theta


def simulate_mag_session(cfg: MagSimulateConfig) -> MagSession:
    rng = np.random.default_rng(cfg.seed)
    if cfg.motion == "hand":
        Rs, static = _hand_path(cfg, rng), []
    elif cfg.motion == "heading_poses":
        Rs, static = _heading_path(cfg, rng)
    else:
        Rs, _, static = pose_path(rng, cfg.rate_hz, cfg.init_duration, cfg.poses, cfg.static_duration,
                                  cfg.motion_duration)
    n = len(Rs)
    t = np.arange(n) / cfg.rate_hz
    real = cfg.realism
    if real.tremor_deg > 0:
        Rs = np.einsum("nij,njk->nik", Rs, np.array([exp_so3(d) for d in tremor(rng, n, cfg.rate_hz, real.tremor_deg,
                                                                                   real.tremor_hz)]))
    dip = np.radians(cfg.dip_deg)
    h_world = np.array([np.cos(dip), 0.0, np.sin(dip)])  # unit, NED
    g_world = np.array([0.0, 0.0, cfg.gravity])
    R_bm = rpy_matrix(*np.radians(cfg.R_body_mag_rpy_deg))
    h_body = np.einsum("nji,j->ni", Rs, h_world)
    h_mag = h_body @ R_bm  # R_bm^T h for each row
    t_accel, R_accel = None, Rs
    if real.accel_rate_hz is not None:
        t_accel, R_accel = _own_clock(t, Rs, real.accel_rate_hz, real.accel_phase_s)
    accel = -np.einsum("nji,j->ni", R_accel, g_world) + rng.normal(scale=cfg.accel_noise, size=(len(R_accel), 3))
    true = true_calibration(cfg)
    noisy = h_mag + rng.normal(scale=cfg.magnetometer.noise_sigma, size=(n, 3))
    outlier = rng.random(n) < cfg.magnetometer.outliers
    spikes = rng.normal(size=(n, 3))
    spikes *= (rng.uniform(0.2, 1.0, n) / np.linalg.norm(spikes, axis=1))[:, None]
    noisy[outlier] += spikes[outlier]
    raw = true.raw(noisy)
    walk = np.zeros((n, 3))
    if real.bias_walk > 0:  # in field units, about the walk's time mean (the truth's b)
        walk = np.cumsum(rng.normal(scale=real.bias_walk / np.sqrt(cfg.rate_hz), size=(n, 3)), axis=0)
        walk -= walk.mean(axis=0)
        raw = raw + walk * field_raw(cfg)
    if cfg.units == "counts":
        raw = np.round(raw)
    elif real.quantum > 0:
        raw = np.round(raw / real.quantum) * real.quantum
    truth = {
        "model": "calibrated = T K (raw - b), norm 1; raw readings are b + (T K)^-1 (h_mag / |h| + noise)",
        "seed": cfg.seed,
        "units": cfg.units,
        "field_gauss": cfg.field_gauss,
        "dip_deg": cfg.dip_deg,
        "magnetometer": {
            "structure": true.structure,
            **true.yaml(cfg.magnetometer.noise_sigma),
            "outliers": int(outlier.sum()),
        },
        "R_body_mag": R_bm.tolist(),
        "R_body_mag_rpy_deg": list(cfg.R_body_mag_rpy_deg),
        "static_intervals": [[float(a), float(b)] for a, b in static],
        "hard_iron_drift": float(np.max(np.linalg.norm(walk, axis=1))),  # field units, largest from the mean
    }
    if t_accel is not None:
        truth["accel_clock"] = {"rate_hz": real.accel_rate_hz, "phase_s": real.accel_phase_s, "samples": len(t_accel)}
    return MagSession(t, raw, accel, Rs, outlier, static, truth, t_accel)


def _own_clock(t: np.ndarray, Rs: np.ndarray, rate_hz: float, phase_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Times from ``t[0] + phase_s`` at ``rate_hz`` within ``t``, and the orientations there, along
    the geodesic between the neighbouring samples of ``Rs`` (at the times ``t``, evenly spaced)."""
    ta = t[0] + phase_s + np.arange(int(np.floor((t[-1] - t[0] - phase_s) * rate_hz)) + 1) / rate_hz
    step = t[1] - t[0]
    i = np.clip(np.floor((ta - t[0]) / step).astype(int), 0, len(t) - 2)
    u = (ta - t[i]) / step
    rel = np.einsum("nji,njk->nik", Rs[i], Rs[i + 1])  # R_i^T R_(i+1)
    return ta, np.einsum("nij,njk->nik", Rs[i], exp_so3_batch(u[:, None] * np.array([log_so3(r) for r in rel])))


def write_outputs(out: Path, session: MagSession, cfg: MagSimulateConfig) -> list[Path]:
    """``mag.txt`` (t x y z), ``accel.txt`` (poses only) and ``session.tlog`` (HIGHRES_IMU) in ``out``."""
    written = []
    if "table" in cfg.outputs:
        np.savetxt(out / "mag.txt", np.column_stack([session.t, session.mag]), fmt="%.10g",
                   header=f"t x y z  (calibgraph simulate_mag, {cfg.units})", comments="# ")
        written.append(out / "mag.txt")
        if cfg.motion != "hand":
            np.savetxt(out / "accel.txt", np.column_stack([session.accel_t, session.accel]), fmt="%.10g",
                       header="t x y z  (calibgraph simulate_mag, m/s^2)", comments="# ")
            written.append(out / "accel.txt")
    if "tlog" in cfg.outputs:
        from calibgraph.mavlink_writer import highres_imu_own_clocks, imu_tlog

        if cfg.units == "counts":
            raise ConfigError("simulate_mag: units: counts cannot go into a tlog (HIGHRES_IMU holds gauss); "
                              "use units: gauss (or mgauss, uT, nT, tesla), or outputs: [table]")
        gauss = session.mag * GAUSS_PER[cfg.units]
        if session.t_accel is None:
            imu_tlog(out / "session.tlog", session.t, session.accel, np.zeros_like(session.accel),
                     message="HIGHRES_IMU", mag=gauss)
        else:
            highres_imu_own_clocks(out / "session.tlog", {"accel": (session.t_accel, session.accel),
                                                          "mag": (session.t, gauss)})
        written.append(out / "session.tlog")
    return written


def simulate_from_config(spec: str | Path | dict, out: Path, overrides: Sequence[str] = ()) -> list[Path]:
    """Write a simulated session (and ``truth.yaml``) into the folder ``out``, atomically."""
    if isinstance(spec, dict):
        cfg = MagSimulateConfig.model_validate(spec)
    else:
        raw, source = load_raw(spec, list(overrides))
        cfg = validate(MagSimulateConfig, raw, str(source), overrides)  # type: ignore[assignment]
    session = simulate_mag_session(cfg)
    with atomic_directory(out, marker="truth.yaml") as tmp:
        files = write_outputs(tmp, session, cfg)
        (tmp / "truth.yaml").write_text(dump_yaml({**session.truth, "config": cfg.model_dump(mode="json")}),
                                        encoding="utf-8")
    return [Path(out) / f.name for f in files] + [Path(out) / "truth.yaml"]
