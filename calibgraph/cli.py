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

from calibgraph import __version__
from calibgraph.errors import CalibgraphError
from calibgraph.output import terminate_as_interrupt


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="calibgraph", description="Calibrate sensors from real logs with GTSAM.")
    parser.add_argument("--version", action="version", version=f"calibgraph {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run a calibration pipeline on recorded data")
    from calibgraph.pipelines import PIPELINE_MODULES  # names only: no pipeline is imported for the help

    run.add_argument("config", help="config file, or the name of a packaged config: " + ", ".join(PIPELINE_MODULES))
    run.add_argument("--input", "-i", action="append", default=[], metavar="[SENSOR=]PATH",
                     help="a log or table; SENSOR=PATH names the sensor of a one-sensor table (repeatable)")
    run.add_argument("--out", "-o", required=True, type=Path, help="results folder (written atomically)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                     help="override a config key, e.g. --set static.init_duration=50 (repeatable)")
    run.add_argument("--reference", type=Path, help="an earlier calibration.yaml to compare with in the table")
    run.add_argument("--prior", action="append", default=[], metavar="NAME=PATH",
                     help="an earlier result to start from, e.g. imu=DIR/calibration.yaml (repeatable)")
    run.add_argument("--quiet", "-q", action="store_true", help="print only the result table")

    sim = sub.add_parser("simulate", help="write a simulated recording with known truth")
    sim.add_argument("config", nargs="?", default="simulate_imu",
                     help="simulation config (default: simulate_imu; also simulate_mag, simulate_flight = flight)")
    sim.add_argument("--out", "-o", required=True, type=Path,
                     help="folder for the session and its truth: simulate_imu writes session.tlog, session.txt "
                          "(accel.txt, gyro.txt for sensors on their own clocks); "
                          "simulate_mag mag.txt; flight session.tlog, session.bag (session.bin), truth.csv; each "
                          "truth.yaml. The command to run on it is printed last")
    sim.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                     help="override a key of the simulation config, e.g. --set duration_s=300 (repeatable)")
    sim.add_argument("--quiet", "-q", action="store_true")

    fac = sub.add_parser("factors", help="list the registered factors (built in and plugins)")
    fac.add_argument("--json", action="store_true", help="machine-readable output")
    for module in _command_modules():
        module.add_parser(sub)
    return parser


# Further commands live in modules of their own, each with add_parser(subparsers) and run(args).
COMMAND_MODULES = ("calibgraph.inspect", "calibgraph.record", "calibgraph.check", "calibgraph.apply", "calibgraph.batch")


def _command_modules() -> list:
    import importlib

    modules = []
    for name in COMMAND_MODULES:
        try:
            modules.append(importlib.import_module(name))
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
    return modules


class _StderrHandler(logging.Handler):
    """Progress and warnings to whatever sys.stderr is at the time (tests swap it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            print(self.format(record), file=sys.stderr, flush=True)
        except (ValueError, OSError):  # stderr closed
            pass


def _setup_logging(quiet: bool) -> None:
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("calibgraph")
    root.handlers[:] = [handler]
    root.setLevel(logging.WARNING if quiet else logging.INFO)


def _cmd_run(args) -> int:
    from calibgraph.runner import InputSpec, run

    ctx, pipeline = run(args.config, [InputSpec.parse(s) for s in args.input], args.out, args.overrides,
                        args.reference, with_pipeline=True, priors=args.prior)
    print(pipeline.summary(ctx))
    print(f"results: {args.out / 'calibration.yaml'}   report: {args.out / 'report.html'}")
    return 0


def _cmd_simulate(args) -> int:
    from calibgraph.config import load_raw

    if str(args.config) == "flight" and not Path(args.config).is_file():
        args.config = "simulate_flight"  # `flight` alone names the pipeline config of `calibgraph run flight`
    raw, _ = load_raw(args.config, args.overrides)
    if raw.get("simulate") == "flight":
        from calibgraph.simulation.flight import simulate_flight_from_config

        files = simulate_flight_from_config(args.config, args.out, args.overrides)
        for f in files:
            print(f)
        nav = next((f for f in files if f.suffix[-1:] in ("n", "g", "p") and f.suffix[1:3].isdigit()
                    or f.suffix == ".rnx"), None)
        if nav is not None:  # raw GNSS simulated: the log with its navigation file, tightly coupled
            log = next((f for f in files if f.name == "session.bin"), None)
            print(f"next: calibgraph run flight --input {log} --input {nav} --set flight.gnss=tight "
                  f"--out {args.out}-out")
            return 0
        log = next((f for f in files if f.name in ("session.tlog", "session.bag", "session.bin")), None)
        if log is not None:
            print(f"next: calibgraph run flight --input {log} --out {args.out}-out")
        return 0
    if raw.get("simulate") == "camera":
        from calibgraph.simulation.camera import next_commands, simulate_camera_from_config

        for f in simulate_camera_from_config(args.config, args.out, args.overrides):
            print(f)
        for command in next_commands(args.out):
            print(f"next: {command}")
        return 0
    if raw.get("simulate") == "magnetometer_session":
        from calibgraph.simulation.mag import simulate_from_config
    else:
        from calibgraph.simulation.imu import simulate_from_config

    files = simulate_from_config(args.config, args.out, args.overrides)
    for f in files:
        print(f)
    if raw.get("simulate") == "magnetometer_session":
        print(f"next: {mag_next_command(files, args.out)}")
    else:
        print(f"next: {imu_next_command(files, args.out)}")
    return 0


def mag_next_command(files: list, out) -> str:
    """The ``calibgraph run magnetometer`` line for a simulated magnetometer session's files: its
    table, with the accelerometer's for the alignment where the motion has poses (else the tlog),
    and the still start of the alignment's detector."""
    return _next_run("magnetometer", files, out, ("accel", "mag"), "mag.txt", "alignment.static.init_duration", 10.0)


def imu_next_command(files: list, out) -> str:
    """The ``calibgraph run imu_intrinsics`` line for a simulated IMU session's files: its table
    (or tables, one per sensor on its own clock, else the tlog) and its still start."""
    return _next_run("imu_intrinsics", files, out, ("accel", "gyro"), "session.txt", "static.init_duration", 30.0)


def _next_run(pipeline: str, files: list, out, pair: tuple[str, str], table: str, still_key: str,
              default_still: float) -> str:
    """``calibgraph run PIPELINE`` on a simulation's files: a table per sensor of ``pair`` where it
    wrote them, else its one ``table``, else its tlog; ``--set still_key=`` for a still start other
    than the pipeline's default (none for hand-turned motion, which has none)."""
    import yaml

    names = {Path(f).name: f for f in files}
    if all(f"{sensor}.txt" in names for sensor in pair):
        inputs = " ".join(f"--input {sensor}={names[f'{sensor}.txt']}" for sensor in pair)
    elif table in names:
        inputs = f"--input {names[table]}"
    else:
        inputs = f"--input {names['session.tlog']}"
    config = yaml.safe_load(Path(names["truth.yaml"]).read_text(encoding="utf-8"))["config"]
    still = float(config["init_duration"])
    keep = config.get("motion") == "hand" or still == default_still
    return f"calibgraph run {pipeline} {inputs}{'' if keep else f' --set {still_key}={still:g}'} --out {out}-out"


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
    terminate_as_interrupt()
    commands = {"run": _cmd_run, "simulate": _cmd_simulate, "factors": _cmd_factors}
    try:
        if args.command not in commands:
            return getattr(args, "handler")(args)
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
