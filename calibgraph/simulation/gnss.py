"""Raw GNSS measurements of a known receiver, simulated independently of the estimator.

What :func:`simulate` makes is an :class:`~calibgraph.gnss.observations.Observations` (with the
:class:`~calibgraph.gnss.observations.Navigation` to solve it with) and a :class:`Truth`: the
receiver's positions and clocks and every delay that went into each pseudorange. It exists to
test :mod:`calibgraph.gnss.positioning` and :mod:`calibgraph.gnss.smoothing` against a truth, so
its physical models are written here, on their own, and differ on purpose from the estimator's
(:mod:`calibgraph.gnss.corrections`, the C++ pseudorange rows): no function of those is called.

The one piece shared with the estimator is the satellite orbit and clock from the broadcast
ephemeris, :func:`calibgraph.gnss.ephemeris.satellite_states` (Kepler/GLONASS orbits, the
broadcast clock polynomial with the relativistic term and the group delay). It is the truth of
where a satellite is by definition of the navigation message, and it is tested on its own against
Google's published satellite positions (``tests/test_gnss_models.py``, the Pixel 4 log's derived file), so it
is not what these simulations test.

Models (all in ECEF WGS84, GPS time; ``c`` = 299 792 458 m/s, ``ω_E`` = 7.2921151467e-5 rad/s):

- Receiver truth: a static point (:func:`static`) or a path (:func:`drive`): segments of speed
  ramps, turn rates and climb rates integrated in a local east-north-up frame at a stated
  geodetic origin, to ECEF by pymap3d, sampled at each epoch's true reception time.
- Receiver clock (:class:`ReceiverClock`): two states, bias ``b = c δt`` (m) and drift (m/s),
  propagated exactly between epochs with white frequency noise ``q_bias`` (m²/s) and random-walk
  frequency noise ``q_drift`` (m²/s³): ``Q = [[q_b Δt + q_d Δt³/3, q_d Δt²/2], [q_d Δt²/2, q_d Δt]]``;
  optionally a jump of 1 ms at a given time (a clock-steering receiver); a constant inter-system
  bias per constellation beyond GPS. The epochs' time tags are the receiver clock's readings
  (whole seconds); the true reception time is ``t = T - b/c``.
- Light time: per satellite and epoch the transmit time ``t_tx = t - τ`` is iterated until the
  satellite's position at ``t_tx`` (ECEF of ``t_tx``), rotated into the ECEF frame of ``t`` by the
  exact rotation ``x' = R3(ω_E τ) x`` (``R3(a) = [[cos a, sin a, 0], [-sin a, cos a, 0], [0, 0, 1]]``),
  is ``c τ`` from the receiver (to < 1 µm). The atmospheric delays are left out of ``τ``
  (the satellite moves < 0.2 mm in 70 ns).
- Satellite clock: ``pseudorange -= c dt_s`` with the broadcast ``dt_s`` (group delay included).
- Ionosphere (:class:`Ionosphere`): a thin shell at 350 km; the vertical TEC at the pierce point
  follows a day-night profile (a floor plus a cos² bump centred on 14 h local time), or any
  callable ``vertical_tec(t, lat, lon)``; mapped by ``1 / sqrt(1 - (R cos el / (R + h))²)`` and
  turned to metres by ``40.3 TEC / f²`` (so ``(f_L1/f)²`` times the L1 delay).
- Troposphere (:class:`Troposphere`): zenith delays ``2.3 m e^{-h/8 km}`` (hydrostatic) and
  ``0.1 m e^{-h/2 km}`` (wet), mapped by Herring's continued fraction with Niell's mid-latitude
  mean coefficients (not the estimator's DO-229 function).
- Noise: Gaussian, ``σ = scale sqrt(a² + b²/sin² el)`` (the receiver-noise part of the
  estimator's weights, a = b = 0.3 m), optionally a constant range error per satellite (orbit and
  clock error, ``sisre_m``); outliers of +30..+100 m on chosen rows (multipath/NLOS); values
  rounded to RINEX's resolution (1 mm, 0.001 cycle, 0.001 Hz). C/N0 from elevation; loss-of-lock
  bit 0 where an arc starts and at random; visible above a 5° mask.
- Faults: unhealthy satellites (their records flagged ``health = 1`` in a copy of the Navigation,
  the measurements still made from the unflagged orbits), a dropout (epochs with only the three
  highest satellites).

:func:`synthetic_constellation` makes extra satellites of another system from the GPS records
(mean anomaly and node shifted), for tests of several constellations where the navigation file has
too few of them; :func:`write_rinex3` writes the observations as a RINEX 3.04 observation file.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pymap3d

from calibgraph.errors import ConfigError
from calibgraph.gnss.ephemeris import satellite_states
from calibgraph.gnss.observations import Navigation, Observations, carrier_frequency

C = 299792458.0
OMEGA_E = 7.2921151467e-5
F_L1 = 1575.42e6
R_SHELL_EARTH = 6371.0e3
DEFAULT_SIGNAL = {"G": "1C", "E": "1C", "C": "2I", "J": "1C", "R": "1C"}


# --------------------------------------------------------------------------- receiver truth


@dataclass
class Trajectory:
    """Receiver positions: ECEF (m) at GPS times by linear interpolation of a fine table."""

    t: np.ndarray  # (K,)
    ecef: np.ndarray  # (K, 3)
    enu: np.ndarray | None = None  # (K, 3) in the origin's frame
    origin_llh_deg: tuple[float, float, float] | None = None

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))
        if len(self.t) == 1:
            return np.tile(self.ecef[0], (len(t), 1))
        return np.column_stack([np.interp(t, self.t, self.ecef[:, i]) for i in range(3)])

    def velocity(self, t: np.ndarray) -> np.ndarray:
        h = 0.05
        return (self.position(np.asarray(t) + h) - self.position(np.asarray(t) - h)) / (2 * h)


def static(ecef: np.ndarray) -> Trajectory:
    ecef = np.asarray(ecef, float).reshape(1, 3)
    return Trajectory(np.zeros(1), ecef)


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h: float) -> np.ndarray:
    return np.array(pymap3d.geodetic2ecef(lat_deg, lon_deg, h))


def drive(origin_llh_deg: tuple[float, float, float], t0: float,
          segments: list[tuple[float, float, float, float]], heading_deg: float = 0.0,
          speed0: float = 0.0, step: float = 0.05) -> Trajectory:
    """A path from ``origin`` (lat, lon deg, h m) starting at GPS time ``t0``: each segment
    ``(duration s, speed at its end m/s, turn rate deg/s, climb m/s)``, the speed ramping linearly
    over the segment, the heading (clockwise from north) turning at the rate."""
    ts, speeds, turns, climbs = [], [], [], []
    t, v = 0.0, speed0
    for duration, v_end, turn, climb in segments:
        n = max(1, int(round(duration / step)))
        tt = t + step * np.arange(n)
        speeds.append(v + (v_end - v) * (tt - t) / duration)
        turns.append(np.full(n, turn))
        climbs.append(np.full(n, climb))
        ts.append(tt)
        t, v = t + n * step, v_end
    tt = np.r_[np.concatenate(ts), t]
    speed = np.r_[np.concatenate(speeds), v]
    turn = np.r_[np.concatenate(turns), 0.0]
    climb = np.r_[np.concatenate(climbs), 0.0]
    heading = np.deg2rad(heading_deg) + np.r_[0.0, np.cumsum(np.deg2rad(turn[:-1]) * step)]
    ve, vn = speed * np.sin(heading), speed * np.cos(heading)
    # trapezoid integration of the velocity
    e = np.r_[0.0, np.cumsum(0.5 * (ve[1:] + ve[:-1]) * step)]
    nn = np.r_[0.0, np.cumsum(0.5 * (vn[1:] + vn[:-1]) * step)]
    u = np.r_[0.0, np.cumsum(0.5 * (climb[1:] + climb[:-1]) * step)]
    lat0, lon0, h0 = origin_llh_deg
    x, y, z = pymap3d.enu2ecef(e, nn, u, lat0, lon0, h0)
    return Trajectory(t0 + tt, np.column_stack([x, y, z]), np.column_stack([e, nn, u]), tuple(origin_llh_deg))


def _llh(p: np.ndarray) -> np.ndarray:
    lat, lon, h = pymap3d.ecef2geodetic(p[:, 0], p[:, 1], p[:, 2], deg=False)
    return np.column_stack([lat, lon, h])


def _look(receiver: np.ndarray, sat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Azimuth, elevation (rad) and the receiver's llh (rad, m), rows of ECEF (N, 3)."""
    llh = _llh(receiver)
    lat, lon = llh[:, 0], llh[:, 1]
    d = sat - receiver
    e = -np.sin(lon) * d[:, 0] + np.cos(lon) * d[:, 1]
    n = -np.sin(lat) * np.cos(lon) * d[:, 0] - np.sin(lat) * np.sin(lon) * d[:, 1] + np.cos(lat) * d[:, 2]
    u = np.cos(lat) * np.cos(lon) * d[:, 0] + np.cos(lat) * np.sin(lon) * d[:, 1] + np.sin(lat) * d[:, 2]
    return np.mod(np.arctan2(e, n), 2 * np.pi), np.arctan2(u, np.hypot(e, n)), llh


# --------------------------------------------------------------------------- models


@dataclass
class ReceiverClock:
    bias_m: float = 2.0e4  # c δt at the first epoch
    drift_mps: float = 0.3
    q_bias: float = 0.01  # m²/s, white frequency noise
    q_drift: float = 0.04  # m²/s³, random-walk frequency noise
    jump_time: float | None = None  # GPS seconds (time tag) from which the clock is 1 ms ahead
    jump_s: float = 1.0e-3
    isb_m: dict[str, float] = field(default_factory=dict)  # per system beyond GPS: its clock - GPS clock

    def sample(self, tags: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Bias (m, GPS) and drift (m/s) at each epoch (indexed by the time tags)."""
        n = len(tags)
        b, d = np.zeros(n), np.zeros(n)
        b[0], d[0] = self.bias_m, self.drift_mps
        for k in range(1, n):
            dt = tags[k] - tags[k - 1]
            q = np.array([[self.q_bias * dt + self.q_drift * dt**3 / 3, self.q_drift * dt**2 / 2],
                          [self.q_drift * dt**2 / 2, self.q_drift * dt]])
            vals, vecs = np.linalg.eigh(q)  # q may be singular (q_bias = 0 or q_drift = 0)
            w = vecs @ (np.sqrt(np.maximum(vals, 0.0)) * rng.standard_normal(2))
            b[k] = b[k - 1] + d[k - 1] * dt + w[0]
            d[k] = d[k - 1] + w[1]
        if self.jump_time is not None:
            b = b + np.where(tags >= self.jump_time, C * self.jump_s, 0.0)
        return b, d


def _cos2_day(t: np.ndarray, lat: np.ndarray, lon: np.ndarray, night: float, day: float, peak_h: float,
              width_h: float) -> np.ndarray:
    local_h = np.mod(np.mod(t, 86400.0) / 3600.0 + np.rad2deg(lon) / 15.0, 24.0)
    x = np.mod(local_h - peak_h + 12.0, 24.0) - 12.0  # hours from the peak, -12..12
    bump = np.where(np.abs(x) < width_h, np.cos(0.5 * np.pi * x / width_h) ** 2, 0.0)
    return night + day * bump


@dataclass
class Ionosphere:
    """Thin-shell ionosphere: vertical TEC (TECU) at the pierce point, ``night_tecu`` plus
    ``day_tecu cos²(π/2 · Δh / width_h)`` within ``width_h`` hours of ``peak_hour`` local time
    (``vertical_tec`` replaces that profile when given), mapped by the thin-shell obliquity."""

    night_tecu: float = 9.0
    day_tecu: float = 22.0
    peak_hour: float = 14.0
    width_h: float = 7.0
    shell_height_m: float = 350.0e3
    vertical_tec: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None

    def pierce_point(self, llh: np.ndarray, az: np.ndarray, el: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = R_SHELL_EARTH / (R_SHELL_EARTH + self.shell_height_m)
        psi = 0.5 * np.pi - el - np.arcsin(r * np.cos(el))  # Earth-central angle receiver - pierce point
        lat = np.arcsin(np.sin(llh[:, 0]) * np.cos(psi) + np.cos(llh[:, 0]) * np.sin(psi) * np.cos(az))
        lon = llh[:, 1] + np.arctan2(np.sin(psi) * np.sin(az) * np.cos(llh[:, 0]),
                                     np.cos(psi) - np.sin(llh[:, 0]) * np.sin(lat))
        return lat, lon

    def obliquity(self, el: np.ndarray) -> np.ndarray:
        r = R_SHELL_EARTH / (R_SHELL_EARTH + self.shell_height_m)
        return 1.0 / np.sqrt(1.0 - (r * np.cos(el)) ** 2)

    def vertical(self, t: np.ndarray, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        if self.vertical_tec is not None:
            return np.asarray(self.vertical_tec(t, lat, lon), float) * np.ones_like(lat)
        return _cos2_day(t, lat, lon, self.night_tecu, self.day_tecu, self.peak_hour, self.width_h)

    def slant_delay(self, t: np.ndarray, llh: np.ndarray, az: np.ndarray, el: np.ndarray,
                    freq: np.ndarray) -> np.ndarray:
        """Group delay (m) at each row's frequency (Hz)."""
        lat, lon = self.pierce_point(llh, az, el)
        tec = self.vertical(t, lat, lon) * self.obliquity(el) * 1e16
        return 40.3 * tec / freq**2


@dataclass
class Troposphere:
    hydro_zenith_m: float = 2.3
    wet_zenith_m: float = 0.1
    hydro_scale_m: float = 8000.0
    wet_scale_m: float = 2000.0

    @staticmethod
    def _herring(el: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
        s = np.sin(el)
        return (1 + a / (1 + b / (1 + c))) / (s + a / (s + b / (s + c)))

    def slant_delay(self, h: np.ndarray, el: np.ndarray) -> np.ndarray:
        zh = self.hydro_zenith_m * np.exp(-np.maximum(h, -500.0) / self.hydro_scale_m)
        zw = self.wet_zenith_m * np.exp(-np.maximum(h, -500.0) / self.wet_scale_m)
        # Niell (1996) coefficients, annual means at 45° latitude
        mh = self._herring(el, 1.2465397e-3, 2.9288445e-3, 62.837393e-3)
        mw = self._herring(el, 5.8021897e-4, 1.4275268e-3, 4.3472961e-2)
        return zh * mh + zw * mw


# --------------------------------------------------------------------------- truth record


@dataclass
class Truth:
    """What the simulation put in. Per epoch (index k, the order of ``Observations.epochs``):
    ``tags`` the time tags, ``t`` the true reception times, ``position``/``velocity`` ECEF,
    ``clock_bias`` (m, GPS) and ``clock_drift`` (m/s). Per observation row (the order of the
    returned Observations): ``epoch``, satellite ``elevation``/``azimuth`` (rad), ``range`` (the
    geometric range in the reception frame, m), ``sat_clock`` (s), ``iono``/``tropo`` (m),
    ``noise`` (m), ``sisre`` (m), ``outlier`` (m, 0 where none)."""

    tags: np.ndarray
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    clock_bias: np.ndarray
    clock_drift: np.ndarray
    isb_m: dict[str, float]
    epoch: np.ndarray
    elevation: np.ndarray
    azimuth: np.ndarray
    range: np.ndarray
    sat_clock: np.ndarray
    sat_position: np.ndarray
    iono: np.ndarray
    tropo: np.ndarray
    noise: np.ndarray
    sisre: np.ndarray
    outlier: np.ndarray
    unhealthy: tuple[str, ...] = ()
    dropout_epochs: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    trajectory: Trajectory | None = None

    def clock(self, systems: tuple[str, ...]) -> np.ndarray:
        """(E, S) receiver clock (m) per system, in the order of ``systems`` (a Solution's)."""
        return np.column_stack([self.clock_bias + self.isb_m.get(s, 0.0) for s in systems])


@dataclass
class Simulation:
    obs: Observations
    nav: Navigation
    truth: Truth


# --------------------------------------------------------------------------- geometry


def _names(system: np.ndarray, prn: np.ndarray) -> np.ndarray:
    if not len(system):
        return np.zeros(0, "<U3")
    return np.char.add(system.astype(str), np.char.zfill(prn.astype(str), 2))


def _rotate_z(p: np.ndarray, angle: np.ndarray) -> np.ndarray:
    ca, sa = np.cos(angle), np.sin(angle)
    return np.column_stack([ca * p[:, 0] + sa * p[:, 1], -sa * p[:, 0] + ca * p[:, 1], p[:, 2]])


def light_time(nav: Navigation, system: np.ndarray, prn: np.ndarray, signal: np.ndarray, t_rx: np.ndarray,
               receiver: np.ndarray, iterations: int = 10):
    """Per row: geometric range (m, the reception frame), the satellite's position in the reception
    frame, its clock (s, at the transmit time), the transmit time and whether it has an ephemeris."""
    n = len(t_rx)
    tau = np.full(n, 0.075)
    dts = np.zeros(n)
    for _ in range(iterations):
        t_tx = t_rx - tau
        # satellite_states evaluates the orbit at (t_receive - pr/c) - dt_s: with t_receive = t_tx
        # and pr = -c dt_s (the previous pass's clock) that is t_tx once the clock has settled
        st = satellite_states(nav, system, prn, signal, t_tx, -C * dts)
        ok = st.valid
        pos = np.where(ok[:, None], np.nan_to_num(st.position), 0.0)
        dts = np.where(ok, np.nan_to_num(st.clock), 0.0)
        rot = _rotate_z(pos, OMEGA_E * tau)
        new_tau = np.linalg.norm(rot - receiver, axis=1) / C
        moved = np.max(np.abs(new_tau - tau)[ok]) if np.any(ok) else 0.0
        tau = np.where(ok, new_tau, tau)
        if moved < 1e-15:
            break
    t_tx = t_rx - tau
    st = satellite_states(nav, system, prn, signal, t_tx, -C * dts)
    ok = st.valid
    if np.any(ok):
        assert np.max(np.abs(st.t_transmit[ok] - t_tx[ok])) < 1e-9, "transmit time did not settle"
    rot = _rotate_z(np.nan_to_num(st.position), OMEGA_E * tau)
    rng_m = np.linalg.norm(rot - receiver, axis=1)
    return rng_m, rot, np.nan_to_num(st.clock), t_tx, ok


def synthetic_constellation(nav: Navigation, system: str, m0_shift: float = 2.1, node_shift: float = 1.05,
                            prn_offset: int = 0) -> Navigation:
    """``nav`` plus a copy of its GPS records as satellites of ``system`` on orbits shifted in mean
    anomaly and node (rad): a constellation the estimator sees as another system's, for tests
    where the navigation file has too few of those."""
    gps = nav.kepler[nav.kepler["system"] == "G"].copy()
    gps["system"] = system
    gps["prn"] = gps["prn"] + prn_offset
    gps["m0"] = gps["m0"] + m0_shift
    gps["omega0"] = gps["omega0"] + node_shift
    gps["source_flags"] = 0
    out = dataclasses.replace(nav, kepler=np.concatenate([nav.kepler, gps]), notes=list(nav.notes))
    out.notes.append(f"synthetic {system} constellation from {len(set(gps['prn']))} GPS satellites")
    return out


# --------------------------------------------------------------------------- the simulation


def simulate(nav: Navigation, trajectory: Trajectory, t0: float, n_epochs: int, interval: float = 1.0, *,
             systems: tuple[str, ...] = ("G",), signals: dict[str, str] | None = None,
             clock: ReceiverClock | None = None, ionosphere: Ionosphere | float | None = None,
             troposphere: Troposphere | float | None = None, noise_scale: float = 1.0, a: float = 0.3,
             b: float = 0.3, sisre_m: float = 0.0, mask_deg: float = 5.0, outlier_epochs: int = 0,
             outlier_range: tuple[float, float] = (30.0, 100.0), outlier_min_elevation_deg: float = 15.0,
             unhealthy: tuple[str, ...] = (), dropout: tuple[float, float] | None = None, dropout_keep: int = 3,
             lli_probability: float = 0.0, doppler: bool = False, doppler_sigma: float = 0.05,
             approx_error_m: float = 100.0, seed: int = 0, path: Path | str = "simulated.obs") -> Simulation:
    """Simulate ``n_epochs`` epochs every ``interval`` s from the time tag ``t0`` (GPS seconds).

    ``ionosphere``/``troposphere``: a model, or 0 for none (default: :class:`Ionosphere` /
    :class:`Troposphere` with their defaults). ``outlier_epochs``: how many epochs get one outlier
    (+``outlier_range`` m) on a satellite above ``outlier_min_elevation_deg``. ``unhealthy``:
    satellites ("G05") flagged unhealthy in the returned Navigation. ``dropout``: time-tag span in
    which only the ``dropout_keep`` highest satellites are kept."""
    rng = np.random.default_rng(seed)
    signals = {**DEFAULT_SIGNAL, **(signals or {})}
    clock = clock or ReceiverClock()
    iono = Ionosphere() if ionosphere is None else (ionosphere if isinstance(ionosphere, Ionosphere) else None)
    tropo = Troposphere() if troposphere is None else (troposphere if isinstance(troposphere, Troposphere) else None)
    if ionosphere is not None and not isinstance(ionosphere, Ionosphere) and ionosphere != 0:
        raise ValueError("ionosphere: an Ionosphere or 0")
    if troposphere is not None and not isinstance(troposphere, Troposphere) and troposphere != 0:
        raise ValueError("troposphere: a Troposphere or 0")

    tags = t0 + interval * np.arange(n_epochs)
    bias, drift = clock.sample(tags, rng)
    t_true = tags - bias / C  # the receiver clock reads T = t + b/c
    rx = trajectory.position(t_true)

    sats = sorted({(str(s), int(p)) for s, p in zip(nav.kepler["system"], nav.kepler["prn"]) if s in systems}
                  | ({("R", int(p)) for p in nav.glonass["prn"]} if "R" in systems else set()))
    if not sats:
        raise ConfigError(f"gnss_raw.systems {list(systems)}: the navigation file has no satellite of these systems; "
                          f"give systems it holds, or a navigation file with them")
    ns = len(sats)
    epoch = np.repeat(np.arange(n_epochs), ns)
    sys_ = np.array([s for s, _ in sats] * n_epochs)
    prn = np.array([p for _, p in sats] * n_epochs, np.int16)
    sig = np.array([signals[s] for s in sys_])
    channel = np.zeros(len(sys_), np.int8)
    if "R" in systems and len(nav.glonass):
        chan = {int(p): int(c) for p, c in zip(nav.glonass["prn"], nav.glonass["channel"])}
        glo = sys_ == "R"
        channel[glo] = [chan.get(int(p), 0) for p in prn[glo]]
    freq = np.array([carrier_frequency(s, g[:1], int(k)) for s, g, k in zip(sys_, sig, channel)])

    rng_m, sat_pos, dts, t_tx, ok = light_time(nav, sys_, prn, sig, t_true[epoch], rx[epoch])
    az, el, llh = _look(rx[epoch], sat_pos)
    visible = ok & (el >= np.deg2rad(mask_deg))

    # dropout: only the highest few satellites in those epochs
    drop_epochs = np.zeros(0, int)
    if dropout is not None:
        drop_epochs = np.flatnonzero((tags >= dropout[0]) & (tags <= dropout[1]))
        for k in drop_epochs:
            here = np.flatnonzero(visible & (epoch == k))
            keep = here[np.argsort(-el[here])[:dropout_keep]]
            visible[np.setdiff1d(here, keep)] = False

    idx = np.flatnonzero(visible)
    epoch, sys_, prn, sig, channel, freq = epoch[idx], sys_[idx], prn[idx], sig[idx], channel[idx], freq[idx]
    rng_m, sat_pos, dts, t_tx, az, el, llh = rng_m[idx], sat_pos[idx], dts[idx], t_tx[idx], az[idx], el[idx], llh[idx]
    n = len(idx)

    isb = np.array([clock.isb_m.get(s, 0.0) for s in sys_]) if n else np.zeros(0)
    iono_m = iono.slant_delay(t_true[epoch], llh, az, el, freq) if iono is not None else np.zeros(n)
    tropo_m = tropo.slant_delay(llh[:, 2], el) if tropo is not None else np.zeros(n)
    sigma = noise_scale * np.sqrt(a * a + b * b / np.sin(el) ** 2)
    noise = sigma * rng.standard_normal(n)
    names = _names(sys_, prn)
    sisre = np.zeros(n)
    if sisre_m > 0:
        per_sat = {nm: sisre_m * rng.standard_normal() for nm in np.unique(names)}
        sisre = np.array([per_sat[nm] for nm in names])
    outlier = np.zeros(n)
    if outlier_epochs:
        candidates = [k for k in range(n_epochs) if np.any((epoch == k) & (el >= np.deg2rad(outlier_min_elevation_deg)))]
        chosen = rng.choice(candidates, size=min(outlier_epochs, len(candidates)), replace=False)
        for k in chosen:
            here = np.flatnonzero((epoch == k) & (el >= np.deg2rad(outlier_min_elevation_deg)))
            outlier[rng.choice(here)] = rng.uniform(*outlier_range)

    geometric = rng_m + bias[epoch] + isb - C * dts
    pseudorange = geometric + iono_m + tropo_m + noise + sisre + outlier
    lam = C / freq
    # carrier phase: the ionosphere advances it; an integer ambiguity per arc
    arc_start = np.ones(n, bool)
    for nm in np.unique(names):
        mine = np.flatnonzero(names == nm)
        arc_start[mine[1:]] = np.diff(epoch[mine]) > 1
    lli = (arc_start | (rng.random(n) < lli_probability)).astype(np.int8)
    ambiguity = np.round(rng.uniform(-1e6, 1e6, n))
    amb = np.zeros(n)
    for nm in np.unique(names):
        mine = np.flatnonzero(names == nm)
        amb[mine] = ambiguity[mine][np.maximum.accumulate(np.where(lli[mine] & 1, np.arange(len(mine)), 0))]
    carrier = (geometric - iono_m + tropo_m + sisre) / lam + amb + 0.002 * rng.standard_normal(n)
    cn0 = np.round(np.clip(32.0 + 16.0 * np.sin(el) + 1.0 * rng.standard_normal(n), 20, 55), 3)
    dop = np.full(n, np.nan)
    vel = trajectory.velocity(t_true)
    if doppler:
        h = 0.05
        rates = []
        for sgn in (+1, -1):
            r2, _, d2, _, _ = light_time(nav, sys_, prn, sig, t_true[epoch] + sgn * h,
                                         trajectory.position(t_true[epoch] + sgn * h))
            rates.append(r2 - C * d2)
        rate = (rates[0] - rates[1]) / (2 * h) + drift[epoch]
        dop = -(rate + doppler_sigma * rng.standard_normal(n)) / lam

    nav_out = nav
    if unhealthy:
        kep = nav.kepler.copy()
        kep["health"][np.isin(_names(kep["system"], kep["prn"]), list(unhealthy))] = 1.0
        glo = nav.glonass.copy()
        glo["health"][np.isin(_names(np.full(len(glo), "R"), glo["prn"]), list(unhealthy))] = 1.0
        nav_out = dataclasses.replace(nav, kepler=kep, glonass=glo, notes=list(nav.notes))

    approx = rx[0] + approx_error_m * rng.standard_normal(3) / np.sqrt(3)
    obs = Observations(
        t=tags[epoch], system=sys_.astype("<U1"), prn=prn, signal=sig.astype("<U2"),
        pseudorange=np.round(pseudorange, 3), carrier=np.round(carrier, 3),
        doppler=np.round(dop, 3), cn0=cn0, lli=lli, flag=np.zeros(n, np.int8), glonass_channel=channel,
        path=Path(path), source="calibgraph.simulation.gnss", approx_position=approx, interval_s=float(interval),
        marker="SIM", receiver="calibgraph.simulation.gnss",
        notes=[f"simulated: {n_epochs} epochs, {len(set(names))} satellites"])
    truth = Truth(tags, t_true, rx, vel, bias, drift, dict(clock.isb_m), epoch, el, az, rng_m, dts, sat_pos,
                  iono_m, tropo_m, noise, sisre, outlier, tuple(unhealthy), drop_epochs, trajectory)
    return Simulation(obs, nav_out, truth)


# --------------------------------------------------------------------------- RINEX 3 output


def _gps_to_calendar(t: float) -> tuple[int, int, int, int, int, float]:
    import datetime as _dt
    whole = np.floor(t)
    d = _dt.datetime(1980, 1, 6) + _dt.timedelta(seconds=float(whole))
    return d.year, d.month, d.day, d.hour, d.minute, d.second + float(t - whole)


def write_rinex3(obs: Observations, path: Path | str) -> Path:
    """The observations as a RINEX 3.04 observation file (C, L, D, S of each signal; GPS time)."""
    path = Path(path)
    systems = sorted(set(obs.system))
    codes = {s: sorted(set(obs.signal[obs.system == s])) for s in systems}
    types = {s: [k + c for c in codes[s] for k in "CLDS"] for s in systems}
    lines = []

    def head(text: str, label: str) -> None:
        lines.append(f"{text:<60}{label:<20}")

    head(f"{3.04:9.2f}{'':11}{'OBSERVATION DATA':<20}{'M' if len(systems) > 1 else systems[0]:<20}",
         "RINEX VERSION / TYPE")
    head(f"{'calibgraph':<20}{'simulate_gnss':<20}{'20240101 000000 UTC':<20}", "PGM / RUN BY / DATE")
    head(obs.marker or "SIM", "MARKER NAME")
    head(f"{'SIMULATED':<20}", "MARKER TYPE")
    head(f"{'calibgraph':<20}{'':<40}", "OBSERVER / AGENCY")
    head(f"{'0':<20}{'SIMULATED':<20}{'0':<20}", "REC # / TYPE / VERS")
    head(f"{'0':<20}{'SIMULATED':<20}", "ANT # / TYPE")
    p = obs.approx_position if obs.approx_position is not None else np.zeros(3)
    head(f"{p[0]:14.4f}{p[1]:14.4f}{p[2]:14.4f}", "APPROX POSITION XYZ")
    head(f"{0.0:14.4f}{0.0:14.4f}{0.0:14.4f}", "ANTENNA: DELTA H/E/N")
    for s in systems:
        ts = types[s]
        for i in range(0, len(ts), 13):
            chunk = "".join(f" {x:>3}" for x in ts[i:i + 13])
            head((f"{s}  {len(ts):3d}" if i == 0 else " " * 6) + chunk, "SYS / # / OBS TYPES")
    if obs.interval_s:
        head(f"{obs.interval_s:10.3f}", "INTERVAL")
    y, mo, d, h, mi, sec = _gps_to_calendar(float(obs.t[0]))
    head(f"{y:6d}{mo:6d}{d:6d}{h:6d}{mi:6d}{sec:13.7f}     GPS", "TIME OF FIRST OBS")
    if "R" in systems:
        chans = sorted({(int(p), int(c)) for p, c in zip(obs.prn[obs.system == "R"], obs.glonass_channel[obs.system == "R"])})
        head(f"{len(chans):3d} " + "".join(f"R{p:02d} {c:2d} " for p, c in chans[:8]), "GLONASS SLOT / FRQ #")
    head("", "END OF HEADER")
    times, start = np.unique(obs.t, return_index=True)
    bounds = np.r_[start, len(obs.t)]
    for k, t in enumerate(times):
        rows = np.arange(bounds[k], bounds[k + 1])
        rows = rows[np.lexsort((obs.prn[rows], obs.system[rows]))]
        y, mo, d, h, mi, sec = _gps_to_calendar(float(t))
        sats = sorted(set(zip(obs.system[rows], obs.prn[rows])))
        lines.append(f"> {y:4d} {mo:02d} {d:02d} {h:02d} {mi:02d}{sec:11.7f}  {int(obs.flag[rows[0]]):1d}{len(sats):3d}")
        for s, n in sats:
            mine = rows[(obs.system[rows] == s) & (obs.prn[rows] == n)]
            vals = {}
            for r in mine:
                c = obs.signal[r]
                lli = int(obs.lli[r])
                vals["C" + c] = (obs.pseudorange[r], "")
                vals["L" + c] = (obs.carrier[r], str(lli) if lli else "")
                vals["D" + c] = (obs.doppler[r], "")
                vals["S" + c] = (obs.cn0[r], "")
            out = f"{s}{n:02d}"
            for ty in types[s]:
                v, flag = vals.get(ty, (np.nan, ""))
                out += f"{v:14.3f}{flag:1}{'':1}" if np.isfinite(v) and abs(v) < 1e10 else " " * 16
            lines.append(out.rstrip())
    path.write_text("\n".join(lines) + "\n")
    return path
