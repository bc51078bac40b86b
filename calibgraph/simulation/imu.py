"""Simulated multi-pose static IMU sessions with known calibration: the truth for accuracy tests.

The sensor starts still (on a table) for ``init_duration``, then is turned into ``poses``
orientations drawn uniformly from SO(3), holding each still: by a fixture, or by hand with its
tremor (``realism.tremor_deg``, ``realism.tremor_accel``). The motion is continuous in time
(:mod:`calibgraph.simulation.motion`: turns whose axis changes, ``realism.turn_wobble``), and each
sensor samples it on its own clock (``rate_hz``, ``phase_s``; its stamps ``latency_s`` late).

Readings are made from the truth by inverting the model ``calibrated = T K (raw - b)``:
``raw = b(t) + (T K)^-1 (true + noise)``, with white noise of ``noise_sigma`` per axis in calibrated
units, a bias ``b(t)`` that walks (``bias_walk`` per sqrt(s) from ``b``; the truth written is its
time mean over the still poses), and the raw reading rounded to ``quantum`` (counts: to
integers). Frames: world NED, body FRD; a still, level sensor reads specific force (0, 0, -g).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
from pydantic import Field, field_validator

from calibgraph.config import Strict, load_raw, validate
from calibgraph.errors import ConfigError
from calibgraph.output import atomic_directory, dump_yaml
from calibgraph.rotation import exp_so3, log_so3, random_rotation
from calibgraph.simulation.flight import quantise, random_walk
from calibgraph.simulation.motion import check_band, draw_motion


class TriadTruth(Strict):
    misalignment: list[float]
    K: list[float] = Field(min_length=3, max_length=3)
    b: list[float] = Field(min_length=3, max_length=3)
    noise_sigma: float = Field(ge=0)
    bias_walk: float = Field(0.0, ge=0, description="the bias's random walk, raw units per sqrt(s)")
    quantum: float = Field(0.0, ge=0, description="raw readings rounded to this step (si units; 0: not rounded; "
                                                  "counts are rounded to integers)")
    rate_hz: float | None = Field(None, gt=0, description="this sensor's sample rate (null: the session's rate_hz)")
    phase_s: float = Field(0.0, ge=0, description="its first sample this long after the session's start")
    latency_s: float = Field(0.0, description="its time stamps this much later than the instants it samples")


def _default_accel() -> TriadTruth:
    return TriadTruth(misalignment=[0.004, -0.007, 0.011], K=[1.021, 0.984, 1.012], b=[0.21, -0.14, 0.33],
                      noise_sigma=0.01, bias_walk=3e-5, quantum=0.0024)


def _default_gyro() -> TriadTruth:
    return TriadTruth(misalignment=[0.006, -0.004, 0.009, 0.003, -0.008, 0.005], K=[0.97, 1.03, 1.015],
                      b=[0.011, -0.007, 0.004], noise_sigma=0.002, bias_walk=3e-6, quantum=0.00053)


class Realism(Strict):
    """What real sessions have beyond the estimator's model."""

    turn_wobble: float = Field(0.3, ge=0, le=1, description="each turn's second axis (perpendicular to the first) "
                                                           "as a share of its angle: the rate's axis changes")
    tremor_deg: float = Field(0.0, ge=0, le=1, description="hand tremor, RMS angle per axis in the held poses "
                                                          "(0: held by a fixture; hands: 0.02-0.1)")
    tremor_accel: float = Field(0.0, ge=0, le=1, description="hand tremor, RMS linear acceleration per axis, m/s^2 "
                                                            "(hands: 0.01-0.05)")
    tremor_hz: tuple[float, float] = Field((4.0, 12.0), description="the tremor's band, Hz (hands: 4-12)")
    pivot_m: float = Field(0.1, ge=0, le=1, description="the sensor is turned about a point this far from it, m "
                                                        "(a wrist: 0.05-0.15; 0: about its own origin)")

    _band = field_validator("tremor_hz")(classmethod(lambda cls, v: check_band(v)))


class SimulateConfig(Strict):
    simulate: Literal["imu_static_session"] = "imu_static_session"
    seed: int = 0
    rate_hz: float = Field(100.0, gt=0)
    gravity: float = Field(9.80665, ge=9.7, le=9.9)
    init_duration: float = Field(30.0, gt=0)
    poses: int = Field(36, ge=1)
    static_duration: tuple[float, float] = (2.0, 4.0)
    motion_duration: tuple[float, float] = (1.0, 2.0)
    units: Literal["si", "counts"] = "si"
    accelerometer: TriadTruth = Field(default_factory=_default_accel)
    gyroscope: TriadTruth = Field(default_factory=_default_gyro)
    realism: Realism = Field(default_factory=Realism)
    outputs: list[Literal["tlog", "table"]] = Field(default_factory=lambda: ["tlog", "table"])


@dataclass
class Session:
    t: np.ndarray  # the accelerometer's time stamps (N,)
    accel: np.ndarray  # raw (N, 3)
    gyro: np.ndarray  # raw (M, 3)
    static: list[tuple[float, float]]  # true still periods [t_start, t_end]
    truth: dict
    t_gyro: np.ndarray | None = None  # the gyroscope's time stamps (M,); None: the accelerometer's
    force: np.ndarray | None = None  # the true specific force at the accelerometer's samples (N, 3)
    rate: np.ndarray | None = None  # the true body rate at the gyroscope's samples (M, 3)

    @property
    def tg(self) -> np.ndarray:
        return self.t if self.t_gyro is None else self.t_gyro

    @property
    def one_clock(self) -> bool:
        return self.t_gyro is None


# The misalignment matrices as the lecture and Tedaldi et al. write them, built here from their
# entries (not by the estimator's parameter layout): unit diagonal, and
#   upper:     [[1, -a_yz, a_zy], [0, 1, -a_zx], [0, 0, 1]]      (the accelerometer: its axes are the body's)
#   symmetric: [[1, t_xy, t_xz], [t_xy, 1, t_yz], [t_xz, t_yz, 1]]  (the magnetometer's soft iron)
#   general:   every off-diagonal entry t_ij free                 (the gyroscope)
MISALIGNMENT_NAMES = {"upper": ("alpha_yz", "alpha_zy", "alpha_zx"), "symmetric": ("t_xy", "t_xz", "t_yz"),
                      "general": ("t_xy", "t_xz", "t_yx", "t_yz", "t_zx", "t_zy")}


@dataclass(frozen=True)
class TrueTriad:
    """A simulated sensor's true calibration: ``calibrated = T K (raw - b)``."""

    structure: str
    misalignment: tuple[float, ...]
    K: np.ndarray
    b: np.ndarray

    @property
    def T(self) -> np.ndarray:
        m = self.misalignment
        if self.structure == "upper":
            return np.array([[1.0, -m[0], m[1]], [0.0, 1.0, -m[2]], [0.0, 0.0, 1.0]])
        if self.structure == "symmetric":
            return np.array([[1.0, m[0], m[1]], [m[0], 1.0, m[2]], [m[1], m[2], 1.0]])
        return np.array([[1.0, m[0], m[1]], [m[2], 1.0, m[3]], [m[4], m[5], 1.0]])

    @property
    def theta(self) -> np.ndarray:
        """``[misalignment, K, b]``: the order calibration results list them in."""
        return np.concatenate([np.asarray(self.misalignment, float), self.K, self.b])

    def raw(self, true: np.ndarray) -> np.ndarray:
        """The raw readings ``b + (T K)^-1 true`` of true values (N, 3)."""
        return true @ np.linalg.inv(self.T * self.K[None, :]).T + self.b

    def yaml(self, sigma: float) -> dict:
        return {"T": [[float(v) for v in row] for row in self.T], "K": [float(v) for v in self.K],
                "b": [float(v) for v in self.b],
                "misalignment": {n: float(v) for n, v in zip(MISALIGNMENT_NAMES[self.structure], self.misalignment)},
                "noise_sigma": float(sigma)}


def true_triad(structure: str, misalignment, K, b, what: str) -> TrueTriad:
    need = len(MISALIGNMENT_NAMES[structure])
    if len(misalignment) != need:
        raise ConfigError(f"{what}.misalignment: {need} values needed for a '{structure}' T, got {len(misalignment)}")
    return TrueTriad(structure, tuple(float(v) for v in misalignment), np.asarray(K, float), np.asarray(b, float))


def pose_path(rng: np.random.Generator, rate_hz: float, init_duration: float, poses: int,
              static_duration: tuple[float, float], motion_duration: tuple[float, float]
              ) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float]]]:
    """A multi-pose session: still for ``init_duration``, then turned into ``poses - 1`` more
    orientations drawn uniformly from SO(3), each held still. Returns the body-to-world rotations
    (N, 3, 3), the body rates (N, 3) and the still periods [t_start, t_end]."""
    dt = 1.0 / rate_hz
    rotations: list[np.ndarray] = []
    rates: list[np.ndarray] = []
    static: list[tuple[float, float]] = []
    R = random_rotation(rng)

    def hold(seconds: float) -> None:
        n = max(1, int(round(seconds / dt)))
        start = len(rotations) * dt
        rotations.extend([R] * n)
        rates.extend([np.zeros(3)] * n)
        static.append((start, (len(rotations) - 1) * dt))

    hold(init_duration)
    for _ in range(poses - 1):
        target = random_rotation(rng)
        phi = log_so3(R.T @ target)
        n = max(2, int(round(rng.uniform(*motion_duration) / dt)))
        # The turn about the fixed body axis phi: its rate, sampled at the n steps, is linear
        # between samples (what the calibration's integrator assumes), and the angle is the exact
        # integral of that rate, scaled so that the turn ends on the target.
        tau = np.arange(n + 1) / n
        sdot = np.sin(np.pi * tau)
        s_of_t = np.concatenate([[0.0], np.cumsum((sdot[1:] + sdot[:-1]) / 2.0)]) * dt
        sdot, s_of_t = sdot / s_of_t[-1], s_of_t / s_of_t[-1]
        for sk, sd in zip(s_of_t[1:], sdot[1:]):
            rotations.append(R @ exp_so3(sk * phi))
            rates.append(sd * phi)  # rotation about a fixed body axis: body rate = s' phi
        R = R @ exp_so3(phi)
        hold(rng.uniform(*static_duration))
    return np.array(rotations), np.array(rates), static


def _sample_times(sensor: TriadTruth, rate_hz: float, end: float) -> np.ndarray:
    """The instants a sensor samples at: from ``phase_s`` every ``1 / rate`` s up to ``end``."""
    rate = sensor.rate_hz or rate_hz
    return sensor.phase_s + np.arange(int(np.floor((end - sensor.phase_s) * rate)) + 1) / rate


def _read(true: TriadTruth, model: "TrueTriad", value: np.ndarray, bias: np.ndarray, noise: np.ndarray,
          counts: bool) -> np.ndarray:
    """Raw readings ``b(t) + (T K)^-1 (value + noise)``, rounded to the sensor's step (counts: 1)."""
    return quantise(model.raw(value + noise) - model.b + bias, 1.0 if counts else true.quantum)


def _still_mean(t: np.ndarray, bias: np.ndarray, still: list[tuple[float, float]]) -> np.ndarray:
    inside = np.zeros(len(t), bool)
    for a, b in still:
        inside |= (t >= a) & (t <= b)
    return bias[inside].mean(axis=0)


def simulate_session(cfg: SimulateConfig) -> Session:
    """A session drawn from ``cfg.seed``: the poses and the white noise from one stream (as the
    simulator's first version drew them), the turns' axes, tremor and bias walks from others."""
    rng = np.random.default_rng(cfg.seed)
    extra, walks = (np.random.default_rng(s) for s in np.random.SeedSequence([cfg.seed, 1]).spawn(2))
    r = cfg.realism
    motion = draw_motion(rng, cfg.init_duration, cfg.poses, cfg.static_duration, cfg.motion_duration,
                         wobble=r.turn_wobble, tremor_deg=r.tremor_deg, tremor_accel=r.tremor_accel,
                         tremor_hz=r.tremor_hz, pivot_m=r.pivot_m, extra=extra)
    a, g = cfg.accelerometer, cfg.gyroscope
    accel_true = true_triad("upper", a.misalignment, a.K, a.b, "accelerometer")
    gyro_true = true_triad("general", g.misalignment, g.K, g.b, "gyroscope")
    ta = _sample_times(a, cfg.rate_hz, motion.end)
    tg = _sample_times(g, cfg.rate_hz, motion.end)
    force = motion.specific_force(ta, cfg.gravity)
    omega = motion.body_rate(tg)
    counts = cfg.units == "counts"
    noise_a = rng.normal(scale=a.noise_sigma, size=force.shape)
    noise_g = rng.normal(scale=g.noise_sigma, size=omega.shape)
    bias_a = random_walk(walks, accel_true.b, a.bias_walk, np.diff(ta))
    bias_g = random_walk(walks, gyro_true.b, g.bias_walk, np.diff(tg))
    accel = _read(a, accel_true, force, bias_a, noise_a, counts)
    gyro = _read(g, gyro_true, omega, bias_g, noise_g, counts)
    still = motion.still_periods()
    # the constant bias an estimator should find: the walk's mean over the still poses it uses
    accel_truth = true_triad("upper", a.misalignment, a.K, _still_mean(ta, bias_a, still), "accelerometer")
    gyro_truth = true_triad("general", g.misalignment, g.K, _still_mean(tg, bias_g, still), "gyroscope")
    stamps_a, stamps_g = ta + a.latency_s, tg + g.latency_s
    one_clock = len(stamps_a) == len(stamps_g) and np.array_equal(stamps_a, stamps_g)
    truth = {
        "model": "calibrated = T K (raw - b); raw readings are made from the truth as b(t) + (T K)^-1 (true + noise), "
                 "rounded to the sensor's step; b is the walking bias b(t)'s mean over the still poses",
        "seed": cfg.seed,
        "gravity": cfg.gravity,
        "rate_hz": cfg.rate_hz,
        "units": {"raw": "counts" if counts else "m/s^2 and rad/s"},
        "accelerometer": {**accel_truth.yaml(a.noise_sigma), "b_start": [float(v) for v in a.b],
                          "bias_walk_span": [float(v) for v in np.ptp(bias_a, axis=0)]},
        "gyroscope": {**gyro_truth.yaml(g.noise_sigma), "b_start": [float(v) for v in g.b],
                      "bias_walk_span": [float(v) for v in np.ptp(bias_g, axis=0)]},
        "static_intervals": [[float(a), float(b)] for a, b in still],
        "max_rate_deg_s": float(np.degrees(np.max(np.linalg.norm(omega, axis=1)))),
        "clocks": {"accelerometer": {"rate_hz": a.rate_hz or cfg.rate_hz, "phase_s": a.phase_s, "latency_s": a.latency_s},
                   "gyroscope": {"rate_hz": g.rate_hz or cfg.rate_hz, "phase_s": g.phase_s, "latency_s": g.latency_s},
                   "note": "time stamps = sampling instants + latency_s, on the one log clock"},
        "realism": r.model_dump(mode="json"),
    }
    return Session(stamps_a, accel, gyro, still, truth, None if one_clock else stamps_g, force, omega)


def write_table(path: Path, session: Session) -> None:
    """One table ``t ax ay az gx gy gz`` when both sensors share their time stamps, else
    ``accel.txt`` and ``gyro.txt`` (``t x y z`` each) beside ``path``."""
    if session.one_clock:
        data = np.column_stack([session.t, session.accel, session.gyro])
        np.savetxt(path, data, fmt="%.10g", header="t ax ay az gx gy gz  (calibgraph simulate)", comments="# ")
        return
    for name, t, values in (("accel.txt", session.t, session.accel), ("gyro.txt", session.tg, session.gyro)):
        np.savetxt(path.parent / name, np.column_stack([t, values]), fmt="%.10g",
                   header=f"t x y z  (calibgraph simulate, {name[:-4]}, its own clock)", comments="# ")


def table_files(session: Session) -> list[str]:
    return ["session.txt"] if session.one_clock else ["accel.txt", "gyro.txt"]



def write_tlog(path: Path, session: Session, units: str) -> None:
    """HIGHRES_IMU (si) or RAW_IMU (counts) messages; sensors on their own clocks get a message
    per sample with only their fields flagged (HIGHRES_IMU ``fields_updated``), in time order."""
    from calibgraph.mavlink_writer import highres_imu_own_clocks, imu_tlog

    if units == "counts":
        if not session.one_clock:
            raise ConfigError("simulate: RAW_IMU carries both sensors in one message; with counts on separate "
                              "clocks use outputs: [table]")
        if np.abs(session.accel).max() > 32767 or np.abs(session.gyro).max() > 32767:
            raise ConfigError("simulate: counts exceed int16, which RAW_IMU cannot carry; "
                              "use biases near 0 counts or units: si, or outputs: [table]")
        imu_tlog(path, session.t, session.accel, session.gyro, message="RAW_IMU")
    elif session.one_clock:
        imu_tlog(path, session.t, session.accel, session.gyro, message="HIGHRES_IMU")
    else:
        highres_imu_own_clocks(path, {"accel": (session.t, session.accel), "gyro": (session.tg, session.gyro)})


def simulate_from_config(spec: str | Path, out: Path, overrides: Sequence[str] = ()) -> list[Path]:
    raw, source = load_raw(spec, list(overrides))
    cfg: SimulateConfig = validate(SimulateConfig, raw, str(source), overrides)  # type: ignore[assignment]
    session = simulate_session(cfg)
    written = []
    with atomic_directory(out, marker="truth.yaml") as tmp:
        if "table" in cfg.outputs:
            write_table(tmp / "session.txt", session)
            written += [Path(out) / name for name in table_files(session)]
        if "tlog" in cfg.outputs:
            write_tlog(tmp / "session.tlog", session, cfg.units)
            written.append(Path(out) / "session.tlog")
        (tmp / "truth.yaml").write_text(dump_yaml({**session.truth, "config": cfg.model_dump(mode="json")}), encoding="utf-8")
        written.append(Path(out) / "truth.yaml")
    return written
