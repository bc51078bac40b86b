"""Noise identification (Allan variance): the overlapping Allan deviation against allantools, the
covariance the fit uses against NIST SP 1065's degrees of freedom, simulated white noise + bias
instability + rate random walk of known densities recovered within the sigmas the fit claims, the
pipeline's files (calibration.yaml ``noise:``, Kalibr imu.yaml, allan.csv, report) and counts
converted by ``--prior imu``, and the real Xsens MTi's still start against its datasheet."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from calibgraph import allan
from calibgraph.errors import CalibgraphError
from calibgraph.runner import InputSpec, run
from helpers import ROOT, XSENS_ACC, XSENS_FACTORY, XSENS_GYRO, check_no_matplotlib, check_svg_files

FS = 100.0


# --- an independent generator -----------------------------------------------------------------

def gauss_markov_avar(tau, q, T):
    """Allan variance of a first-order Gauss-Markov process of variance q and time constant T."""
    r = np.asarray(tau, float) / T
    return q * (T / tau) ** 2 * (2 * r - 3 + 4 * np.exp(-r) - np.exp(-2 * r))


def flicker_bank(B, t_min=0.01, t_max=1e5, per_decade=3):
    """Time constants and the common variance of Gauss-Markov processes whose sum has the two-sided
    spectrum B^2 / (2 pi f) between 1 / (2 pi t_max) and 1 / (2 pi t_min): with geometric steps of
    ratio r the sum of 2 q T / (1 + (2 pi f T)^2) is q / (2 f ln r), so q = B^2 ln r / pi."""
    T = np.logspace(math.log10(t_min), math.log10(t_max), int(round(math.log10(t_max / t_min) * per_decade)) + 1)
    return T, B * B * math.log(T[1] / T[0]) / math.pi


def simulate(rng, n, N, B, K):
    """Rate samples at FS: white noise of density N (sample sigma N sqrt(FS)), a rate random walk
    of K (steps of sigma K sqrt(dt)), and a bank of Gauss-Markov processes for the bias instability B."""
    from scipy.signal import lfilter

    dt = 1.0 / FS
    y = N * math.sqrt(FS) * rng.standard_normal(n)
    y += np.cumsum(K * math.sqrt(dt) * rng.standard_normal(n))
    T, q = flicker_bank(B)
    for tc in T:
        a = math.exp(-dt / tc)
        start = rng.standard_normal() * math.sqrt(q)
        y += lfilter([1.0], [1.0, -a], rng.standard_normal(n) * math.sqrt(q * (1 - a * a)), zi=[a * start])[0]
    return y


# a MEMS gyroscope: white noise to ~10 s, the bias floor to ~500 s, the random walk after
TRUE = {"white": 1.0e-4, "flicker": 4.76e-5, "random_walk": 2.45e-6}
HOURS = 2.0
TAU_MIN = 1.0  # s: the Gauss-Markov bank is flicker-like (within 1 %) from here to the longest tau


@pytest.fixture(scope="module")
def simulated():
    rng = np.random.default_rng(20240612)
    n = int(HOURS * 3600 * FS)
    y = np.column_stack([simulate(rng, n, TRUE["white"], TRUE["flicker"], TRUE["random_walk"]) for _ in range(3)])
    av = allan.overlapping_avar(y, FS)
    fits = [allan.fit_noise(av, j, tau_min=TAU_MIN) for j in range(3)]
    return y, av, fits


def test_the_generator_is_what_the_model_says():
    """The truth the fit is judged by: the bank's Allan variance (closed form) is the flicker floor
    (2 ln 2 / pi) B^2 within 1.2 % over the fitted taus."""
    T, q = flicker_bank(TRUE["flicker"])
    tau = np.logspace(0, math.log10(HOURS * 3600 / 4), 30)
    bank = sum(gauss_markov_avar(tau, q, tc) for tc in T)
    assert np.allclose(bank / (allan.FLICKER * TRUE["flicker"] ** 2), 1.0, atol=0.012)


def test_overlapping_avar_equals_allantools():
    import allantools
    rng = np.random.default_rng(3)
    n = 60_000
    y = np.column_stack([
        9.81 + 0.02 * rng.standard_normal(n),  # white on a large mean
        np.cumsum(rng.standard_normal(n)) * 1e-4 + 1e-3 * rng.standard_normal(n),  # random walk
        simulate(rng, n, 1e-3, 5e-4, 1e-5),
    ])
    av = allan.overlapping_avar(y, FS)
    assert av.m[0] == 1 and av.m[-1] <= n // 4 and len(av.m) == len(np.unique(av.m))
    for j in range(3):
        taus, adev, _, ns = allantools.oadev(y[:, j], rate=FS, data_type="freq", taus=av.tau)
        assert np.allclose(taus, av.tau, rtol=1e-12)
        np.testing.assert_array_equal(ns, av.count)
        np.testing.assert_allclose(av.adev[:, j], adev, rtol=1e-9, atol=0)


def test_estimate_covariance_agrees_with_the_handbook_degrees_of_freedom():
    """2 avar^2 / Var(avar) from the covariance the fit uses against NIST SP 1065 Table 5: white
    within 3 %, flicker and random-walk rate noise within 15 % (the Table's approximations)."""
    n = 5000
    m = allan.tau_factors(n, 10, 0.3)
    for theta, alpha, tol in (([1, 0, 0], 0, 0.03), ([0, 1, 0], -1, 0.15), ([0, 0, 1], -2, 0.15)):
        theta = np.array(theta, float)
        C = allan.avar_covariance(m, n, 1.0, theta)
        edf = 2 * allan.model_avar(m * 1.0, theta) ** 2 / np.diag(C)
        handbook = allan.edf_handbook(n + 1, m, np.full(len(m), alpha))
        keep = m >= 2  # the Table's flicker m = 1 is of discrete flicker, the covariance's of continuous
        np.testing.assert_allclose(edf[keep], handbook[keep], rtol=tol)
        # neighbouring taus share most of their data: the reason the fit cannot take them as independent
        R = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
        assert np.all(np.diag(R, 1)[5:] > 0.8)


def test_chi2_interval_brackets_and_narrows():
    lo, hi = allan.chi2_interval(np.array([1.0, 1.0, 1.0]), np.array([2.0, 20.0, 2000.0]))
    assert np.all(lo < 1.0) and np.all(hi > 1.0)
    assert np.all(np.diff(hi - lo) < 0)
    # 2000 degrees of freedom: +-1 sigma of a variance is about +-sqrt(2/2000)
    assert hi[2] - 1 == pytest.approx(math.sqrt(2 / 2000), rel=0.05)


def test_simulated_noise_recovered_within_the_claimed_sigmas(simulated):
    _, _, fits = simulated
    z = []
    for fit in fits:
        for term, true in TRUE.items():
            value, sigma = fit.values[term], fit.sigma[term]
            z.append((value - true) / sigma)
            assert abs(value - true) < 3.0 * sigma, (term, value, true, sigma)
        assert fit.resolved["white"] and fit.resolved["flicker"]
        # the sigmas say something: white to under 1 %, the bias floor to 15 %, the random walk to 70 %
        assert fit.sigma["white"] < 0.01 * TRUE["white"]
        assert fit.sigma["flicker"] < 0.15 * TRUE["flicker"]
        assert fit.sigma["random_walk"] < 0.7 * TRUE["random_walk"]
    # nine normalised errors: their sum of squares within chi-square(9) 99.9 %
    assert float(np.sum(np.square(z))) < 27.9


def test_point_intervals_cover_the_true_curve(simulated):
    """The 68.3 % bands of the points, from the Handbook's degrees of freedom, hold the true Allan
    deviation at about that rate (over three axes and the taus past 1 s)."""
    _, av, fits = simulated
    T, q = flicker_bank(TRUE["flicker"])
    tau = av.tau
    bank = sum(gauss_markov_avar(tau, q, tc) for tc in T)
    true = TRUE["white"] ** 2 / tau + bank + TRUE["random_walk"] ** 2 * tau / 3
    inside = []
    for j, fit in enumerate(fits):
        edf, lo, hi = allan.point_intervals(av, fit, j, 0.683)
        keep = tau >= TAU_MIN
        inside += list((lo[keep] <= np.sqrt(true[keep])) & (np.sqrt(true[keep]) <= hi[keep]))
    assert 0.45 < np.mean(inside) < 0.92  # neighbouring points share data: their misses come in runs


def test_a_term_the_log_cannot_hold_is_zero_and_not_resolved():
    rng = np.random.default_rng(9)
    y = 1e-3 * math.sqrt(FS) * rng.standard_normal((200_000, 1))  # white only
    av = allan.overlapping_avar(y, FS)
    fit = allan.fit_noise(av, 0)
    assert fit.N == pytest.approx(1e-3, rel=0.01)
    assert not fit.resolved["random_walk"] and not fit.resolved["flicker"]
    assert fit.sigma["random_walk"] > 0 and fit.sigma["flicker"] > 0


def test_an_hour_of_1khz_data():
    """An hour of 1 kHz three-axis white noise: the Allan deviation of the shortest tau is the
    noise's sigma on each axis, and the longest tau is still resolved (its speed is
    bench/noise.py's, against allantools)."""
    y = np.random.default_rng(1).standard_normal((3_600_000, 3))
    av = allan.overlapping_avar(y, 1000.0)
    assert av.adev[0] == pytest.approx(np.ones(3), rel=0.01)
    # white noise: adev(tau) = sigma / sqrt(tau * rate); at 10 s, 360 clusters scatter it some 4 %
    assert av.tau[-1] > 300.0
    i = int(np.argmin(np.abs(av.tau - 10.0)))
    np.testing.assert_allclose(av.adev[i], 1.0 / np.sqrt(av.tau[i] * 1000.0), rtol=0.15)


# --- the pipeline -----------------------------------------------------------------------------

COUNTS_PER_SI = np.array([400.0, 410.0, 420.0])  # accelerometer counts per m/s^2
GYRO_COUNTS_PER_SI = np.array([4000.0, 4100.0, 4200.0])
OFFSET = np.array([32768.0, 32500.0, 32000.0])


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A 20-min still IMU in raw counts, and its calibration (T, K, b) as imu_intrinsics writes it."""
    folder = tmp_path_factory.mktemp("noise_session")
    rng = np.random.default_rng(7)
    n = int(1200 * FS)
    accel = np.column_stack([simulate(rng, n, 2e-3, 5e-4, 3e-5) for _ in range(3)]) + [0.0, 0.0, 9.81]
    gyro = np.column_stack([simulate(rng, n, 1e-4, 4.76e-5, 2.45e-6) for _ in range(3)])
    t = np.arange(n) / FS
    table = np.column_stack([t, accel * COUNTS_PER_SI + OFFSET, gyro * GYRO_COUNTS_PER_SI + OFFSET])
    path = folder / "still.txt"
    np.savetxt(path, table, fmt="%.10g", header="t ax ay az gx gy gz", comments="")
    calibration = {
        "accelerometer": {"T": np.eye(3).tolist(), "K": (1 / COUNTS_PER_SI).tolist(), "b": OFFSET.tolist()},
        "gyroscope": {"T": np.eye(3).tolist(), "K": (1 / GYRO_COUNTS_PER_SI).tolist(), "b": OFFSET.tolist()},
    }
    prior = folder / "calibration.yaml"
    prior.write_text(yaml.safe_dump(calibration))
    return path, prior, accel, gyro


def test_pipeline_converts_counts_with_the_prior_and_writes_kalibr(session, tmp_path, capsys):
    path, prior, _, _ = session
    out = tmp_path / "out"
    ctx, pipeline = run("noise", [InputSpec(path)], out, priors=[f"imu={prior}"], with_pipeline=True)
    noise = yaml.safe_load((out / "calibration.yaml").read_text())["noise"]
    assert set(noise) == {"accel", "gyro"}
    for sensor, density in (("accel", 2e-3), ("gyro", 1e-4)):
        s = noise[sensor]
        assert s["units"]["noise_density"] == ("m/s^2/sqrt(Hz)" if sensor == "accel" else "rad/s/sqrt(Hz)")
        assert s["units"]["random_walk"] == ("m/s^3/sqrt(Hz)" if sensor == "accel" else "rad/s^2/sqrt(Hz)")
        assert "T K (raw - b)" in s["conversion"]
        for key in ("noise_density", "random_walk", "bias_instability"):
            assert len(s[key]) == 3 and len(s["sigma"][key]) == 3
        np.testing.assert_allclose(s["noise_density"], density, rtol=0.03)
    kalibr = yaml.safe_load((out / "imu.yaml").read_text())
    assert set(kalibr) == {"accelerometer_noise_density", "accelerometer_random_walk", "gyroscope_noise_density",
                           "gyroscope_random_walk", "update_rate", "rostopic"}
    assert kalibr["accelerometer_noise_density"] == max(noise["accel"]["noise_density"])
    assert kalibr["gyroscope_noise_density"] == max(noise["gyro"]["noise_density"])
    assert kalibr["update_rate"] == pytest.approx(FS)
    assert kalibr["rostopic"] == "/imu0"
    check_report(out, ctx, {"allan_accel.svg": "m/s²", "allan_gyro.svg": "rad/s"})
    rows = (out / "allan.csv").read_text().splitlines()
    assert rows[0].startswith("sensor,axis,tau_s,adev,adev_low,adev_high,edf")
    text = pipeline.summary(ctx)
    assert "noise_density_x [m/s^2/sqrt(Hz)]" in text and "Kalibr imu.yaml" in text


LEGEND = ("axis (points: measured)", "68.3 % interval", "sum of the fitted terms", "white noise N: slope −1/2",
          "bias instability: slope 0", "rate random walk: slope +1/2", "N at τ = 1 s, square",
          "K at τ = 3 s, triangle")


def check_report(out, ctx, expected: dict[str, str]) -> None:
    """Each expected ``allan_<sensor>.svg`` (name: its y unit) written, valid, with its axis labels
    and legend, and inline in report.html (the file's markup itself); no PNG, no <img>, no other
    SVG. The figures, built again from the results: log-log with decade ticks labelled, units on
    both axes, the legend right of the axes inside the figure, every point and band of every axis."""
    from calibgraph.pipelines.stages.noise_results import figure_allan

    check_svg_files(out, {name: (f"Allan deviation [{unit}]", "averaging time τ [s]", *LEGEND)
                          for name, unit in expected.items()}, 500_000)
    for sensor, r in ctx.results["noise"].items():
        assert f"allan_{sensor}.svg" in expected
        fig = figure_allan(r, 0.683)
        (ax,) = fig.axes
        assert ax.x.log and ax.y.log and ax.legend
        assert ax.xlabel.endswith("[s]") and ax.ylabel.endswith(f"[{expected[f'allan_{sensor}.svg']}]")
        for scale, (lo, hi) in ((ax.x, ax.xlim), (ax.y, ax.ylim)):
            ticks = scale.tick_values(lo, hi)
            assert len(ticks) >= 2 and np.all((lo <= ticks) & (ticks <= hi))
            assert any(np.isclose(np.log10(t), round(np.log10(t))) for t in ticks)  # a decade among them
        assert ax.xlim[0] < r.allan.tau[0] and r.allan.tau[-1] < ax.xlim[1]  # every point inside
        assert ax.ylim[0] < np.nanmin(r.low[r.low > 0]) and np.nanmax(r.high) < ax.ylim[1]
        left, top, width, height = ax.legend_box()
        assert left >= ax.box[0] + ax.box[2] and left + width <= fig.width and top + height <= fig.height
        points = [s for s in ax.series if s.kind == "dots" and s.label in r.axes]
        bands = [s for s in ax.series if s.kind == "band" and len(s.x)]
        assert [s.label for s in points] == list(r.axes) and len(bands) == len(r.axes)
        for j, (dots, band) in enumerate(zip(points, bands)):
            np.testing.assert_array_equal(dots.x, r.allan.tau)
            np.testing.assert_array_equal(dots.y, r.allan.adev[:, j])
            np.testing.assert_array_equal(band.y, np.column_stack([r.low[:, j], r.high[:, j]]))
        squares = [s for s in ax.series if s.kind == "dots" and s.style == "s-open"]
        assert sorted(float(s.y[0]) for s in squares) == sorted(f.N for f in r.fits if f.N > 0)


def test_log_axes_have_readable_decade_ticks():
    from calibgraph.pipelines.stages.noise_results import log_ticks

    assert [label for _, label in log_ticks(0.01 / 1.5, 250 * 1.5)] == ["0.01", "0.1", "1", "10", "100"]
    assert [label for _, label in log_ticks(3e-6, 2e-3)] == ["10⁻⁵", "10⁻⁴", "10⁻³"]
    narrow = log_ticks(1.7e-4, 0.04)  # two decades inside: 2 and 5 between
    assert [v for v, _ in narrow] == pytest.approx([2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2])
    assert [label for _, label in narrow][:3] == ["0.0002", "0.0005", "0.001"]
    assert [label for _, label in log_ticks(2e-7, 3e-6)] == ["2×10⁻⁷", "5×10⁻⁷", "10⁻⁶", "2×10⁻⁶"]


def test_the_noise_pipeline_does_not_import_matplotlib(session, tmp_path):
    path, prior, _, _ = session
    out = tmp_path / "out"
    check_no_matplotlib(f"run('noise', [InputSpec(Path({str(path)!r}))], Path({str(out)!r}), "
                        f"priors=[{f'imu={prior}'!r}])", tmp_path, out / "allan_gyro.svg")


def test_pipeline_without_a_prior_stays_in_counts_and_says_so(session, tmp_path):
    path, _, _, _ = session
    out = tmp_path / "out"
    run("noise", [InputSpec(path)], out, ["report.plots=false", "sensors=[gyro, accel]"])
    data = yaml.safe_load((out / "calibration.yaml").read_text())
    for sensor in ("accel", "gyro"):
        s = data["noise"][sensor]
        assert s["units"]["noise_density"] == "counts/sqrt(Hz)"
        assert "--prior imu" in s["note"]
        # the same noise, in counts: density x counts per SI unit
    np.testing.assert_allclose(data["noise"]["gyro"]["noise_density"], 1e-4 * GYRO_COUNTS_PER_SI, rtol=0.03)
    assert not (out / "imu.yaml").exists()  # Kalibr takes SI
    assert not (out / "report.html").exists() and not list(out.glob("*.png")) and not list(out.glob("*.svg"))
    assert any("Kalibr takes SI" in note for note in data["notes"])


def test_prior_name_is_checked(session, tmp_path):
    path, prior, _, _ = session
    with pytest.raises(CalibgraphError, match="takes imu"):
        run("noise", [InputSpec(path)], tmp_path / "out", priors=[f"mag={prior}"])


def test_noise_yaml_documents_every_default():
    from calibgraph.pipelines.noise import NoiseConfig

    def flatten(d, prefix=""):
        out = {}
        for k, v in d.items():
            if isinstance(v, dict) and v:
                out.update(flatten(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    raw = yaml.safe_load((ROOT / "configs" / "noise.yaml").read_text())
    assert flatten(raw) == flatten(NoiseConfig(pipeline="noise").model_dump(mode="json"))


def test_noise_is_a_packaged_pipeline():
    from calibgraph.pipelines import PIPELINE_MODULES
    from calibgraph.runner import PRIOR_NAMES

    assert PIPELINE_MODULES["noise"] == "calibgraph.pipelines.noise"
    assert PRIOR_NAMES["noise"] == ("imu",)


# --- real data --------------------------------------------------------------------------------

# Xsens MTi/MTx User Manual (MT0100P), table 1: rate of turn noise density 0.05 deg/s/sqrt(Hz)
# (+-300 deg/s, the MTi's default), acceleration 0.002 m/s^2/sqrt(Hz) (+-50 m/s^2): typical figures.
MTI_GYRO_DENSITY = 0.05 * math.pi / 180.0
MTI_ACCEL_DENSITY = 0.002


def test_xsens_still_start_within_its_datasheet(tmp_path):
    """The imu_tk Xsens session is still for its first ~50 s (then it is turned through poses): long
    enough for the white noise (taus 0.1-12 s), not for the bias instability or random walk, which come
    out not resolved. The counts converted by the unit's factory calibration (--prior imu)."""
    out = tmp_path / "xsens"
    ctx = run("noise", [InputSpec(XSENS_ACC, "accel"), InputSpec(XSENS_GYRO, "gyro")], out,
              ["input.end=48", "report.plots=false"], priors=[f"imu={XSENS_FACTORY}"])
    noise = yaml.safe_load((out / "calibration.yaml").read_text())["noise"]
    gyro = np.array(noise["gyro"]["noise_density"])
    accel = np.array(noise["accel"]["noise_density"])
    # measured: 0.034-0.035 deg/s/sqrt(Hz) and 0.00084-0.00090 m/s^2/sqrt(Hz), each to 2-5 %
    assert np.all((0.5 * MTI_GYRO_DENSITY < gyro) & (gyro < MTI_GYRO_DENSITY))
    assert np.all((0.3 * MTI_ACCEL_DENSITY < accel) & (accel < MTI_ACCEL_DENSITY))
    assert np.all(np.array(noise["gyro"]["sigma"]["noise_density"]) < 0.05 * gyro)
    assert not any(noise["gyro"]["resolved"]["bias_instability"])
    # the whole session moves: the check says so
    ctx = run("noise", [InputSpec(XSENS_ACC, "accel"), InputSpec(XSENS_GYRO, "gyro")], tmp_path / "all",
              ["report.plots=false"], priors=[f"imu={XSENS_FACTORY}"])
    assert any("moved" in note for note in ctx.dataset.notes)


def test_a_ros_bag_names_kalibr_its_topic_and_a_moving_log_is_flagged(tmp_path):
    from helpers import DATA

    out = tmp_path / "husky"
    ctx = run("noise", [InputSpec(DATA / "ros_husky_navsat" / "test1.bag")], out,
              ["report.plots=false", "input.end=120"])
    kalibr = yaml.safe_load((out / "imu.yaml").read_text())
    assert kalibr["rostopic"] == "/imu/data"
    assert kalibr["update_rate"] == pytest.approx(30.0, abs=0.1)
    assert any("moved" in note for note in ctx.dataset.notes)  # a driving robot: the check says so
