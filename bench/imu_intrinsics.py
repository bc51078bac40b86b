"""Time the IMU intrinsics calibration on the bundled Xsens recording, in process.

    .venv/bin/python bench/imu_intrinsics.py [--repeat 15] [--process-repeat 5]

Prints, for each stage, the median and best wall time, samples per second, and the ratio to the
C++/Ceres reference implementation of the same method (imu_tk) on a 2-core machine. Reading the
file is not timed (it is not part of the reference's step either). Then the whole ``calibgraph
run`` process, without plots and with its report (six SVG plots, inline in report.html): judged
against the reference's whole process, and, since the machine's load moves both, by their ratio
(with the report over without, at most 1.45: the issue's 1.5 x 0.56 s over the 0.58 s without).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ACC = ROOT / "tests" / "data" / "xsens" / "xsens_acc.mat.gz"
GYRO = ROOT / "tests" / "data" / "xsens" / "xsens_gyro.mat.gz"
GRAVITY = 9.81744
# imu_tk's accelerometer step (detection sweep included) on this recording, 2 cores
REFERENCE_S = {"accelerometer (sweep included)": 0.25, "gyroscope": 0.24, "both sensors": 0.5}  # both: the two stages and the joint refinement
REFERENCE_PROCESS_S = 0.6  # imu_tk's whole process on this recording
REPORT_RATIO = 1.45  # with the report over without, on one machine: 1.5 x 0.56 s / 0.58 s


def _time(fn, repeat: int) -> list[float]:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def main() -> int:
    import logging

    logging.getLogger("calibgraph").setLevel(logging.ERROR)  # the stages log their progress
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--process-repeat", type=int, default=5, help="runs of the whole process (each way)")
    args = parser.parse_args()

    from calibgraph.pipelines.imu_intrinsics import ImuIntrinsicsConfig
    from calibgraph.pipelines.stages import accel_calibration, gyro_calibration, imu_joint
    from calibgraph.readers import TableOptions, read_input

    stream = read_input(ACC, TableOptions(sensor="accel")).get("accel")
    gyro = read_input(GYRO, TableOptions(sensor="gyro")).get("gyro")
    cfg = ImuIntrinsicsConfig(pipeline="imu_intrinsics", gravity=GRAVITY, static={"init_duration": 50})

    def accel():
        return accel_calibration.calibrate(stream, gravity=GRAVITY, static=cfg.static, accel=cfg.accelerometer,
                                           solver=cfg.solver)

    accel_result = accel()  # also warms up imports and caches

    def gyro_stage():
        return gyro_calibration.calibrate(gyro, stream, accel_result, static=cfg.static, cfg=cfg.gyroscope,
                                          solver=cfg.solver)

    gyro_result = gyro_stage()

    def both() -> None:
        a = accel()
        g = gyro_calibration.calibrate(gyro, stream, a, static=cfg.static, cfg=cfg.gyroscope, solver=cfg.solver)
        imu_joint.refine(stream, a, g, solver=cfg.solver)

    del gyro_result
    stages = {"accelerometer (sweep included)": _time(accel, args.repeat), "gyroscope": _time(gyro_stage, args.repeat),
              "both sensors": _time(both, args.repeat)}
    print(f"Xsens MTi recording: {stream.count} samples, {len(cfg.static.multipliers)} detector multipliers\n")
    print(f"{'stage':34s} {'median s':>9s} {'best s':>8s} {'samples/s':>11s} {'reference s':>12s} {'ratio':>7s}")
    ok = True
    for name, times in stages.items():
        med, best = statistics.median(times), min(times)
        ref = REFERENCE_S[name]
        ok &= med <= ref / 2
        print(f"{name:34s} {med:9.4f} {best:8.4f} {stream.count / med:11.0f} {ref:12.3f} {med / ref:7.3f}")

    exe = Path(sys.executable).parent / "calibgraph"
    out = Path("/tmp") / "calibgraph-bench-out"
    cmd = [str(exe), "run", "imu_intrinsics", "--input", f"accel={ACC}", "--input", f"gyro={GYRO}", "--out", str(out), "-q",
           "--set", f"gravity={GRAVITY}", "--set", "static.init_duration=50"]
    ways = {"whole calibgraph run, no plots": ["--set", "report.plots=false"], "whole calibgraph run, with report": []}
    process: dict[str, list[float]] = {name: [] for name in ways}
    for _ in range(args.process_repeat):  # interleaved: a change in the machine's load hits both ways alike
        for name, extra in ways.items():
            process[name] += _time(lambda: subprocess.run(cmd + extra, check=True, capture_output=True), 1)
    whole = {}
    for name, times in process.items():
        whole[name] = med = statistics.median(times)
        print(f"{name:34s} {med:9.4f} {min(times):8.4f} {'':>11s} {REFERENCE_PROCESS_S:12.3f} "
              f"{med / REFERENCE_PROCESS_S:7.3f}")
    print("\ntarget: each stage at most half the reference (ratio <= 0.5):", "met" if ok else "NOT met")
    bare, full = whole["whole calibgraph run, no plots"], whole["whole calibgraph run, with report"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{os.cpu_count()} cores, load average {load:.2f} (other processes slow the timings)")
    print("target: the whole process no slower than the reference without plots, at most 1.5x it with the report:",
          "met" if bare <= REFERENCE_PROCESS_S and full <= 1.5 * REFERENCE_PROCESS_S else "NOT met")
    print(f"on this machine: with the report / without = {full / bare:.2f} (target {REPORT_RATIO}):",
          "met" if full <= REPORT_RATIO * bare else "NOT met")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
