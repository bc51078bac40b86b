"""Time the magnetometer calibration on 10 000 simulated samples, in process, beside a plain
algebraic ellipsoid fit.

    .venv/bin/python bench/magnetometer.py [--samples 10000] [--repeat 15] [--process-repeat 5]

Two sessions with known truth (hard iron 3x the field, soft iron +-10 %): one with 2 % outliers,
one clean. For each method: median and best wall time, the RMS norm error over all samples and
over the true inliers (in field units, field norm 1), and the largest parameter error in units
of calibgraph's 1-sigma. Simulating is not timed. Then the whole ``calibgraph run magnetometer``
process on a simulated session of 14 poses with an accelerometer (a tlog: the alignment and the dip
too), without plots and with its report (three SVG plots inline in report.html), and their ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_S = 0.050  # 10 000 samples in under 50 ms
REPORT_RATIO = 1.45  # the whole process with the report over without (the IMU pipeline's target)


def _time(fn, repeat: int) -> tuple[list[float], object]:
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return times, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--process-repeat", type=int, default=5, help="runs of the whole process (each way)")
    args = parser.parse_args()

    from calibgraph.dataset import Stream
    from calibgraph.pipelines.magnetometer import MagnetometerPipelineConfig
    from calibgraph.pipelines.stages.mag_calibration import calibrate, ellipsoid_fit, theta_from_matrix
    from calibgraph.simulation.mag import MagSimulateConfig, MagTruth, simulate_mag_session, truth_theta
    from calibgraph.triad import TriadModel

    cfg = MagnetometerPipelineConfig(pipeline="magnetometer")
    model = TriadModel("symmetric")
    print(f"{'session':22s} {'method':30s} {'median s':>9s} {'best s':>8s} {'rms all':>9s} {'rms inliers':>12s} "
          f"{'max |err|/sigma':>16s}")
    ok = True
    for label, outliers in (("2 % outliers", 0.02), ("clean", 0.0)):
        sim = MagSimulateConfig(seed=1, samples=args.samples, magnetometer=MagTruth(outliers=outliers))
        session = simulate_mag_session(sim)
        truth = truth_theta(sim)[1]
        stream = Stream("mag", 0, session.t, session.mag, "as recorded", "simulated", Path("sim"))
        inlier = ~session.outlier

        def ours():
            return calibrate(stream, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)

        def plain():
            fit = ellipsoid_fit(session.mag, trim=np.inf)
            return theta_from_matrix(model, fit.matrix(1.0), fit.centre)

        ours()  # warm up imports and caches
        t_ours, result = _time(ours, args.repeat)
        t_plain, theta_plain = _time(plain, args.repeat)
        for name, times, theta in (("calibgraph (robust, geometric)", t_ours, result.theta),
                                   ("plain algebraic ellipsoid fit", t_plain, theta_plain)):
            err = 1.0 - np.linalg.norm(model.apply(theta, session.mag), axis=1)
            worst = np.max(np.abs(theta - truth) / result.sigma)
            print(f"{label:22s} {name:30s} {statistics.median(times):9.4f} {min(times):8.4f} "
                  f"{np.sqrt(np.mean(err**2)):9.5f} {np.sqrt(np.mean(err[inlier] ** 2)):12.5f} {worst:16.1f}")
        ok &= statistics.median(t_ours) < TARGET_S
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\n{args.samples} samples; noise sigma {sim.magnetometer.noise_sigma} (field norm 1); "
          f"{os.cpu_count()} cores, load average {load:.2f} (other processes slow the timings)")
    print(f"target: calibgraph under {TARGET_S * 1e3:.0f} ms:", "met" if ok else "NOT met")
    whole = _whole_process(args.process_repeat)
    print(f"target: the whole process with the report at most {REPORT_RATIO}x without:",
          "met" if whole["with report"] <= REPORT_RATIO * whole["no plots"] else "NOT met")
    return 0


def _whole_process(repeat: int) -> dict[str, float]:
    """Median wall time of ``calibgraph run magnetometer`` without plots and with the report."""
    from calibgraph.simulation.mag import simulate_from_config

    exe = Path(sys.executable).parent / "calibgraph"
    whole = {}
    with tempfile.TemporaryDirectory() as tmp:
        simulate_from_config({"motion": "poses", "poses": 14, "seed": 12, "outputs": ["tlog"]}, Path(tmp) / "sim")
        cmd = [str(exe), "run", "magnetometer", "--input", str(Path(tmp) / "sim" / "session.tlog"), "--out",
               str(Path(tmp) / "out"), "-q", "--set", "field_norm={value: 50, units: uT}"]
        ways = {"no plots": ["--set", "report.plots=false"], "with report": []}
        times: dict[str, list[float]] = {name: [] for name in ways}
        for _ in range(repeat):  # interleaved: a change in the machine's load hits both ways alike
            for name, extra in ways.items():
                times[name] += _time(lambda: subprocess.run(cmd + extra, check=True, capture_output=True), 1)[0]
    print(f"\n{'whole calibgraph run magnetometer':36s} {'median s':>9s} {'best s':>8s}")
    for name, run_times in times.items():
        whole[name] = statistics.median(run_times)
        print(f"{name:36s} {whole[name]:9.4f} {min(run_times):8.4f}")
    print(f"with the report / without = {whole['with report'] / whole['no plots']:.2f}")
    return whole


if __name__ == "__main__":
    raise SystemExit(main())
