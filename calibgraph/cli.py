"""The ``calibgraph`` command.

    calibgraph run CONFIG --input [SENSOR=]PATH ... --out DIR [--set dotted.key=value ...]
    calibgraph simulate CONFIG --out DIR [--set dotted.key=value ...]
    calibgraph factors [--json]

Errors a user can fix print one line, ``calibgraph: error: ...``, and exit non-zero.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

from calibgraph import __version__
from calibgraph.errors import CalibgraphError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="calibgraph", description="Calibrate sensors from real logs with GTSAM.")
    parser.add_argument("--version", action="version", version=f"calibgraph {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run a calibration pipeline on recorded data")
    run.add_argument("config", help="config file, or the name of a packaged config (imu_intrinsics)")
    run.add_argument("--input", "-i", action="append", default=[], metavar="[SENSOR=]PATH",
                     help="a log or table; SENSOR=PATH names the sensor of a one-sensor table (repeatable)")
    run.add_argument("--out", "-o", required=True, type=Path, help="results folder (written atomically)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                     help="override a config key, e.g. --set static.init_duration=50 (repeatable)")
    run.add_argument("--reference", type=Path, help="an earlier calibration.yaml to compare with in the table")
    run.add_argument("--quiet", "-q", action="store_true", help="print only the result table")

    sim = sub.add_parser("simulate", help="write a simulated recording with known truth")
    sim.add_argument("config", nargs="?", default="simulate_imu", help="simulation config (default: simulate_imu)")
    sim.add_argument("--out", "-o", required=True, type=Path, help="folder for session.tlog, session.txt, truth.yaml")
    sim.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides")
    sim.add_argument("--quiet", "-q", action="store_true")

    fac = sub.add_parser("factors", help="list the registered factors (built in and plugins)")
    fac.add_argument("--json", action="store_true", help="machine-readable output")
    return parser


def _setup_logging(quiet: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("calibgraph")
    root.handlers[:] = [handler]
    root.setLevel(logging.WARNING if quiet else logging.INFO)
    root.propagate = False


def _print_table(title: str, rows, reference: bool) -> None:
    header = (title, "value", "1-sigma") + (("reference",) if reference else ())
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)).rstrip())
    for row in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(row[: len(header)], widths)).rstrip())


def _cmd_run(args) -> int:
    from calibgraph.runner import InputSpec, run
    from calibgraph.pipelines.stages.report import gyro_parameter_rows, parameter_rows

    ctx = run(args.config, [InputSpec.parse(s) for s in args.input], args.out, args.overrides, args.reference)
    accel = ctx.results["accelerometer"]
    has_ref = ctx.reference is not None
    _print_table("accelerometer", parameter_rows(accel, ctx.reference), has_ref)
    print(f"static intervals: {len(accel.intervals)}   gravity-norm residual RMS: {accel.residual_rms:.4g} m/s^2 "
          f"(before {accel.residual_rms_before:.4g})\n")
    if "gyroscope" in ctx.results:
        gyro = ctx.results["gyroscope"]
        stream = ctx.results["gyro_stream"]
        units = stream.units if stream.units != "as recorded" else gyro.prescale.units
        _print_table("gyroscope", gyro_parameter_rows(gyro, ctx.reference, units), has_ref)
        print(f"pose pairs: {len(gyro.pairs.begin)}   gravity-direction residual RMS: {gyro.residual_rms_deg:.3f} deg "
              f"(before {np.sqrt(np.mean(gyro.angles_before_deg ** 2)):.3f})"
              + ("   estimate: joint" if "joint" in ctx.results else "") + "\n")
    print(f"results: {args.out / 'calibration.yaml'}   report: {args.out / 'report.html'}")
    return 0


def _cmd_simulate(args) -> int:
    from calibgraph.simulate import simulate_from_config

    files = simulate_from_config(args.config, args.out, args.overrides)
    for f in files:
        print(f)
    return 0


def _cmd_factors(args) -> int:
    from calibgraph.factors import available_factors

    factors = available_factors()
    if args.json:
        print(json.dumps([
            {"name": n, "class": f"{c.__module__}.{c.__qualname__}",
             "variables": [{"role": v.role, "kind": v.kind, "doc": v.doc} for v in c.variables], "model": c.model()}
            for n, c in factors.items()
        ], indent=2))
        return 0
    for name, cls in factors.items():
        variables = ", ".join(f"{v.role}: {v.kind}" for v in cls.variables)
        print(f"{name}  ({variables})  [{cls.__module__}]")
        print(f"    {cls.summary()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _setup_logging(getattr(args, "quiet", False))
    commands = {"run": _cmd_run, "simulate": _cmd_simulate, "factors": _cmd_factors}
    try:
        return commands[args.command](args)
    except CalibgraphError as exc:
        print(f"calibgraph: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # output piped into `head` and closed
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("calibgraph: interrupted; nothing was written", file=sys.stderr)
        return 130
