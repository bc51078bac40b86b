"""Time the flight calibration (`calibgraph run flight`) on simulated flights, beside GTSAM's own
C++ Levenberg-Marquardt on the same problem.

    .venv/bin/python bench/flight.py [--minutes 1 2 5 10] [--repeat 2] [--process-repeat 2] [--work DIR]

1. The whole process on the longest IMU + GPS flight, ``calibgraph run flight --input session.tlog --out DIR
   --set report.plots=false --set gps.sigma_h_m=0.15 --set gps.sigma_v_m=0.3``: wall time and peak
   memory of the child (``ru_maxrss`` from ``os.wait4``) against the targets, and the same run in
   process, stage by stage. 1b: the same on a flight with every aiding sensor (a ROS bag: barometer,
   range finder, laser scans, magnetometer, battery current).
2. Levenberg-Marquardt on the pipeline's graph (lever arm, time offset, receiver bias free) at each
   flight length: time per iteration split into linearize, damping, sparse solve, retract and error,
   and divided by the minutes flown (a constant column is linear growth); then the other parts of
   the solve stage by flight length.
3. Side by side, on the same keyframes, preintegrated measurements and start values (the pipeline's
   own stages give the data and start values): GTSAM's C++ ``LevenbergMarquardtOptimizer`` on a graph
   of GTSAM's C++ factors only (ImuFactor, BetweenFactorConstantBias, the same priors, GPSFactor on the
   poses, PriorFactorVector on the velocities for the GPS velocity), the model where calibgraph's
   coincides (lever arm and time offset held at 0, ``gps.bias.model none``), against
   ``calibgraph.solver.levenberg_marquardt`` on calibgraph's factors in that configuration (target:
   within 1.5x), on the C++ graph (the Python driver alone), and on the full model.
4. Where calibgraph's time goes on the longest flight: linearize and error by factor group, one GPS
   CustomFactor call taken apart, an LM iteration taken apart, the sparse solve, the covariance
   recovery (``calibgraph.graph.Covariances``), preintegration.

Simulating a flight is timed apart, when it is simulated (``--fresh``, or a new ``--work``): its
time and how many times faster than the flight it is. Flights are kept in ``--work`` and reused. Timings are the best of
``--repeat`` runs; other processes on the machine slow them (the load average is printed).
"""

from __future__ import annotations

import argparse
import copy
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections import defaultdict
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from time import perf_counter

import numpy as np

TARGET_PROCESS_S = 10.0  # the whole `calibgraph run flight` on a 10-minute flight (IMU + GPS)
TARGET_ALL_S = 15.0  # ... with every aiding sensor (50 Hz barometer, 20 Hz range finder, 10 Hz laser scans of
                     # 180 beams, 50 Hz magnetometer, 10 Hz battery current), from a ROS bag
TARGET_RSS_BYTES = 1e9  # ... in under 1 GB
TARGET_RATIO = 1.5  # calibgraph's solve within 1.5x of GTSAM's C++ LM where the models coincide
OVERRIDES = ["report.plots=false", "gps.sigma_h_m=0.15", "gps.sigma_v_m=0.3"]
# the simulator's aiding sensors off: sections 1-4 time the IMU + GPS graph
NO_AIDING = [f"{name}.enabled=false" for name in ("baro", "range", "laser", "mag", "battery")]
SAME = ["gps.bias.model=none"]  # with Free(False, False) and the default priors (0): calibgraph's model = GTSAM's


# ----------------------------------------------------------------------------------------------- output


def table(headers: list[str], rows: list[list], title: str = "") -> None:
    cells = [[c if isinstance(c, str) else f"{c}" for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    if title:
        print(f"\n{title}")
    print("  ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in enumerate(zip(headers, widths))))
    for r in cells:
        print("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))))
    sys.stdout.flush()


def f3(x: float) -> str:
    return f"{x:.3f}"


def ms(x: float) -> str:
    return f"{x * 1e3:.1f}"


def us(x: float) -> str:
    return f"{x * 1e6:.2f}"


def best_time(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = perf_counter()
        fn()
        times.append(perf_counter() - t0)
    return min(times)


def best_of(repeat: int, fn):
    """(best time, result of the best run) of ``repeat`` calls; ``fn`` returns (seconds, result)."""
    runs = [fn() for _ in range(repeat)]
    return min(runs, key=lambda r: r[0])


# ------------------------------------------------------------------------------------------ instrumented LM


class _Clock:
    """Times every call of the graph methods the solver uses: for the length of a ``with`` block,
    ``NonlinearFactorGraph.linearize`` and ``error`` and ``GaussianFactorGraph.clone``,
    ``push_back`` and ``optimize`` are replaced, on the classes, by timed wrappers of the same
    methods (the solver's own code runs unchanged, its arguments are the real GTSAM objects)."""

    PATCH = {"NonlinearFactorGraph": ("linearize", "error"), "GaussianFactorGraph": ("clone", "push_back", "optimize")}

    def __init__(self) -> None:
        self.events: list[tuple[str, float, float]] = []

    def __enter__(self):
        import gtsam

        self._saved = []
        for cls_name, methods in self.PATCH.items():
            cls = getattr(gtsam, cls_name)
            for name in methods:
                original = getattr(cls, name)
                self._saved.append((cls, name, original))
                setattr(cls, name, self._wrap(name, original))
        return self

    def __exit__(self, *exc) -> None:
        for cls, name, original in reversed(self._saved):
            setattr(cls, name, original)

    def _wrap(self, label, fn):
        events = self.events

        def timed(*args, **kwargs):
            t0 = perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                events.append((label, t0, perf_counter()))
        return timed


@dataclass
class LMRun:
    label: str
    total: float
    iterations: int
    solves: int
    initial_error: float
    final_error: float
    values: object
    parts: dict[str, float] = field(default_factory=dict)  # seconds summed over the run
    counts: dict[str, int] = field(default_factory=dict)
    result: object = None

    @property
    def per_iteration(self) -> float:
        return self.total / max(self.iterations, 1)


def calibgraph_lm(graph, values, cfg, label: str) -> tuple[float, LMRun]:
    """``calibgraph.solver.levenberg_marquardt`` with the arguments ``Graph.solve`` gives it; every
    call it makes on the graphs timed, and the gaps between them attributed: linearize -> clone is
    the ordering (where the solver computes one), clone -> push_back is building the damping
    (``damping(lam)``), optimize -> error is ``values.retract``."""
    from calibgraph.solver import levenberg_marquardt

    with _Clock() as clock:
        t0 = perf_counter()
        result = levenberg_marquardt(graph, values, max_iterations=cfg.solver.max_iterations,
                                     relative_tolerance=cfg.solver.relative_tolerance)
        total = perf_counter() - t0
    parts: dict[str, float] = defaultdict(float)
    counts: dict[str, int] = defaultdict(int)
    prev = None
    for name, a, b in clock.events:
        parts[name] += b - a
        counts[name] += 1
        if prev is not None:
            if prev[0] == "clone" and name == "push_back":
                parts["damping build"] += a - prev[2]
            elif prev[0] == "optimize" and name == "error":
                parts["retract"] += a - prev[2]
            elif prev[0] == "linearize" and name == "clone":
                parts["ordering"] += a - prev[2]
        prev = (name, a, b)
    parts["damping"] = parts["clone"] + parts["damping build"] + parts["push_back"]
    parts["other"] = total - sum(parts[k] for k in ("linearize", "ordering", "damping", "optimize", "retract", "error"))
    run = LMRun(label, total, result.iterations, counts["optimize"], result.initial_error, result.final_error,
                result.values, dict(parts), dict(counts), result)
    return total, run


def gtsam_lm(graph, values, cfg, label: str) -> tuple[float, LMRun]:
    """GTSAM's C++ LevenbergMarquardtOptimizer with calibgraph's settings (lambda from 1e-5, factor 10,
    bounds 1e-12 and 1e10, the pipeline's iterations and relative tolerance, multifrontal Cholesky in
    a COLAMD order: GTSAM's defaults). The constructor (it computes the ordering) is timed too."""
    import gtsam

    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(cfg.solver.max_iterations)
    p.setRelativeErrorTol(cfg.solver.relative_tolerance)
    p.setAbsoluteErrorTol(1e-12)
    p.setlambdaInitial(1e-5)
    p.setlambdaFactor(10.0)
    p.setlambdaLowerBound(1e-12)
    p.setlambdaUpperBound(1e10)
    initial_error = graph.error(values)
    t0 = perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, p)
    out = opt.optimize()
    total = perf_counter() - t0
    return total, LMRun(label, total, opt.iterations(), -1, initial_error, graph.error(out), out)


# --------------------------------------------------------------------------------------------- problems


@dataclass
class Problem:
    minutes: float
    cfg: object
    cfg_same: object
    data: object
    start: object
    builder: object  # FlightGraphBuilder for the full model
    same_builder: object  # the same preintegrations, the coinciding config
    times: dict[str, float]


def simulate(work: Path, minutes: float, fresh: bool, aiding: bool = False) -> Path:
    """The simulated flight's log, kept in ``work``: a tlog of IMU + GPS, or (``aiding``) a ROS bag
    with every sensor (the laser scanner exists in bags only)."""
    from calibgraph import __version__
    from calibgraph.simulation.flight import simulate_flight_from_config

    name = f"flight_{minutes:g}min" + ("_all" if aiding else "")
    folder, stamp = work / name, work / f"{name}.stamp"
    overrides = [f"duration_s={60 * minutes:g}"] + (["outputs=[bag]"] if aiding else ["outputs=[tlog]"] + NO_AIDING)
    want = f"{' '.join(overrides)} calibgraph {__version__}"
    log = folder / ("session.bag" if aiding else "session.tlog")
    if fresh or not log.exists() or not stamp.exists() or stamp.read_text() != want:
        t0 = perf_counter()
        simulate_flight_from_config("simulate_flight", folder, overrides)
        took = perf_counter() - t0
        print(f"simulated {name} ({log.name}, truth and files) in {took:.1f} s, "
              f"{60 * minutes / took:.0f}x faster than the flight")
        stamp.write_text(want)
    return log


def load_problem(tlog: Path, minutes: float) -> Problem:
    """The data and start values from the pipeline's own stages (DataStage, InitStage), then the
    graph builder (preintegration) as SolveStage makes it."""
    from calibgraph.pipelines.base import Context
    from calibgraph.pipelines.stages.flight_graph import FlightGraphBuilder
    from calibgraph.runner import InputSpec, load_config, read_inputs

    pipeline, cfg, source = load_config("flight", OVERRIDES)
    _, cfg_same, _ = load_config("flight", OVERRIDES + SAME)
    assert not any(cfg_same.gps.lever_arm.prior) and cfg_same.gps.time_offset.prior_s == 0.0
    times = {}
    t0 = perf_counter()
    dataset = read_inputs([InputSpec(tlog)], cfg, pipeline.sensors)
    times["read"] = perf_counter() - t0
    ctx = Context(config=cfg, config_source=source, dataset=dataset, out=Path(tempfile.gettempdir()))
    stages = {s.name: s for s in pipeline.stages}
    t0 = perf_counter()
    stages["flight data"].run(ctx)
    stages["start values"].run(ctx)
    times["data+start"] = perf_counter() - t0
    data, start = ctx.results["flight_data"], ctx.results["flight_start"]
    from calibgraph.pipelines.stages import flight_graph
    from calibgraph.preintegration import segments

    plain = flight_graph.preintegrate

    def timed_preintegrate(data, keyframes, *args, **kwargs):
        t0 = perf_counter()
        out = plain(data, keyframes, *args, **kwargs)
        times["preintegrate()"] = perf_counter() - t0
        times["segments"] = len(segments(data.t, keyframes).dt)
        return out

    with patched(flight_graph, "preintegrate", timed_preintegrate):
        t0 = perf_counter()
        builder = FlightGraphBuilder(data, start, cfg)
        times["preintegration"] = perf_counter() - t0
    same = copy.copy(builder)
    same.cfg = cfg_same
    return Problem(minutes, cfg, cfg_same, data, start, builder, same, times)


def cpp_graph(same, problem: Problem):
    """calibgraph's coinciding graph with its CustomFactors replaced by GTSAM's C++ factors of the
    same model: GPSFactor(x_k, z) for GpsPositionFactor (r = 0, dt = 0, no bias, keyframes at the
    fixes), PriorFactorVector(v_k, z) for GpsVelocityFactor; the same noise models (robust kernel
    included), the ImuFactors, bias walks and priors are the same objects, in the same order."""
    import gtsam

    group_of = {i: g for g, idx in same.groups.items() for i in idx}
    data, kt = problem.data, problem.start.keyframes
    vel = []
    if data.gps_vel is not None:  # FlightGraphBuilder.build's selection of the velocity fixes
        tol = 0.5 / problem.cfg.keyframes.rate_hz
        for tj, z in zip(data.gps_vel_t, data.gps_vel):
            k = int(np.argmin(np.abs(kt - tj)))
            if abs(kt[k] - tj) <= tol:
                zz = z.copy()
                zz[~np.isfinite(zz)] = 0.0
                vel.append(zz)
    out = gtsam.NonlinearFactorGraph()
    j_pos = j_vel = 0
    for i in range(same.graph.size()):
        f = same.graph.at(i)
        if group_of[i] == "gps":
            out.add(gtsam.GPSFactor(f.keys()[0], data.gps_ned[j_pos], f.noiseModel()))
            j_pos += 1
        elif group_of[i] == "gps_velocity":
            out.add(gtsam.PriorFactorVector(f.keys()[1], vel[j_vel], f.noiseModel()))
            j_vel += 1
        else:
            out.add(f)
    assert j_pos == len(data.gps_t) and j_vel == len(vel)
    return out


def damping_for(vals, lam: float = 1e-9):
    """sqrt(lam) I on every variable, as solver.py's damping(lam)."""
    import gtsam

    tangent = vals.localCoordinates(vals)
    prior = gtsam.GaussianFactorGraph()
    for key in vals.keys():
        dim = tangent.at(key).size
        prior.add(key, np.sqrt(lam) * np.eye(dim), np.zeros(dim), gtsam.noiseModel.Unit.Create(dim))
    return prior


def elimination_time(graph) -> float:
    """Multifrontal Cholesky of a Graph's damped linearization at its start values, COLAMD order given."""
    import gtsam

    damped = graph.graph.linearize(graph.values)
    damped.push_back(damping_for(graph.values))
    ordering = gtsam.Ordering.ColamdGaussianFactorGraph(damped)
    return best_time(lambda: damped.eliminateMultifrontal(ordering), 2)


def unknowns(values) -> int:
    return int(values.localCoordinates(values).size())


def max_diff(a, b, keyframes: int) -> tuple[float, float]:
    from gtsam.symbol_shorthand import V, X

    dp = max(np.linalg.norm(a.atPose3(X(k)).translation() - b.atPose3(X(k)).translation()) for k in range(keyframes))
    dv = max(np.linalg.norm(a.atVector(V(k)) - b.atVector(V(k))) for k in range(keyframes))
    return float(dp), float(dv)


# ------------------------------------------------------------------------------------------- whole process


@contextmanager
def patched(obj, name: str, value):
    had = name in vars(obj)
    old = vars(obj).get(name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        if had:
            setattr(obj, name, old)
        else:
            delattr(obj, name)


def run_process(tlog: Path, out: Path, overrides: list[str] = OVERRIDES) -> tuple[float, int]:
    """Wall time and peak resident memory (bytes) of one `calibgraph run flight` child."""
    exe = Path(sys.executable).parent / "calibgraph"
    cmd = [str(exe), "run", "flight", "--input", str(tlog), "--out", str(out)]
    for s in overrides:
        cmd += ["--set", s]
    with tempfile.TemporaryFile() as err:
        t0 = perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, cwd=out.parent)  # not the source tree
        _, status, usage = os.wait4(proc.pid, 0)
        wall = perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise SystemExit(f"calibgraph run flight failed ({proc.returncode}):\n{err.read().decode()}")
    return wall, usage.ru_maxrss * 1024  # Linux: kilobytes


def run_in_process(tlog: Path, out: Path, overrides: list[str] = OVERRIDES
                   ) -> tuple[float, dict[str, float], dict[str, int]]:
    """`calibgraph.runner.run` as the CLI calls it, with the stages and the parts of the solve stage
    timed (wrapped in place for this run only)."""
    from calibgraph import graph as graph_mod
    from calibgraph import runner
    from calibgraph.pipelines.flight import PIPELINE
    from calibgraph.pipelines.stages import flight_graph, flight_results

    spent: dict[str, float] = defaultdict(float)
    calls: dict[str, int] = defaultdict(int)

    def timed(label, fn):
        def inner(*args, **kwargs):
            t0 = perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[label] += perf_counter() - t0
                calls[label] += 1
        return inner

    patches = [(runner, "read_inputs", timed("read inputs", runner.read_inputs)),
               (flight_graph.FlightGraphBuilder, "__init__",
                timed("preintegration (FlightGraphBuilder)", flight_graph.FlightGraphBuilder.__init__)),
               (flight_graph.FlightGraphBuilder, "build", timed("graph build", flight_graph.FlightGraphBuilder.build)),
               (graph_mod.Graph, "solve", timed("LM solve (Graph.solve)", graph_mod.Graph.solve)),
               (flight_graph, "Covariances", timed("covariances (graph.Covariances)", flight_graph.Covariances)),
               (flight_results, "states", timed("states and sigmas (flight_results.states)", flight_results.states))]
    patches += [(stage, "run", timed(f"stage: {stage.name}", stage.run)) for stage in PIPELINE.stages]
    with ExitStack() as stack:
        for p in patches:
            stack.enter_context(patched(*p))
        t0 = perf_counter()
        runner.run("flight", [runner.InputSpec(tlog)], out, overrides)
        total = perf_counter() - t0
    return total, dict(spent), dict(calls)


def process_rows(spent: dict[str, float], calls: dict[str, int], wall: float, what: str) -> list[list]:
    """The in-process run's time by stage and by the parts of the solve stage, as table rows."""
    inner = {"stage: flight graph": ["preintegration (FlightGraphBuilder)", "graph build", "LM solve (Graph.solve)",
                                     "covariances (graph.Covariances)"],
             "stage: results": ["states and sigmas (flight_results.states)"]}
    rows = [[f"read inputs ({what})", f3(spent["read inputs"]), f"{spent['read inputs'] / wall:.0%}"]]
    for key in [k for k in spent if k.startswith("stage: ")]:
        rows.append([key, f3(spent[key]), f"{spent[key] / wall:.0%}"])
        sub = 0.0
        for part in inner.get(key, ()):
            if part in spent:
                n = calls[part]
                rows.append([f"  {part}" + (f" x{n}" if n > 1 else ""), f3(spent[part]), f"{spent[part] / wall:.0%}"])
                sub += spent[part]
        if key in inner:
            rows.append(["  rest of the stage", f3(spent[key] - sub), f"{(spent[key] - sub) / wall:.0%}"])
    return rows


def all_sensors(args, minutes: float) -> None:
    """1b. The whole process on a flight with every aiding sensor, against TARGET_ALL_S."""
    bag = simulate(args.work, minutes, args.fresh, aiding=True)
    walls, rss = [], []
    for i in range(args.process_repeat):
        out = args.work / f"out-all-{i}"
        wall, peak = run_process(bag, out)
        shutil.rmtree(out, ignore_errors=True)
        walls.append(wall)
        rss.append(peak)
    wall_med = statistics.median(walls)
    table(["what", "median", "best", "target", "met"],
          [["wall time, s", f3(wall_med), f3(min(walls)), f"< {TARGET_ALL_S:g}", "yes" if wall_med < TARGET_ALL_S else "NO"],
           ["peak memory (ru_maxrss), MB", f"{max(rss) / 1e6:.0f}", f"{min(rss) / 1e6:.0f}",
            f"< {TARGET_RSS_BYTES / 1e6:.0f}", "yes" if max(rss) < TARGET_RSS_BYTES else "NO"]],
          f"1b. Whole process with every aiding sensor: the {minutes:g}-minute flight as a ROS bag (50 Hz barometer, "
          "20 Hz range finder, 10 Hz laser scans of 180 beams, 50 Hz magnetometer, 10 Hz battery current; "
          f"{args.process_repeat} runs)")
    out = args.work / "out-all-inprocess"
    total, spent, calls = run_in_process(bag, out)
    shutil.rmtree(out, ignore_errors=True)
    rows = process_rows(spent, calls, wall_med, "the bag")
    rows.append(["in process, runner.run total", f3(total), f"{total / wall_med:.0%}"])
    table(["part", "s", "of process"], rows, "   the same run in process, by part (one run):")


# ------------------------------------------------------------------------------------------------- main


def main() -> int:
    import logging

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[1, 2, 5, 10])
    parser.add_argument("--repeat", type=int, default=2, help="solver runs per measurement (best taken)")
    parser.add_argument("--process-repeat", type=int, default=2, help="whole-process runs (median and best)")
    parser.add_argument("--gtsam-custom-minutes", type=float, default=1.0,
                        help="also run GTSAM's C++ LM on calibgraph's CustomFactors up to this flight length "
                             "(it copies the Values into every CustomFactor call: quadratic)")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "calibgraph-bench-flight")
    parser.add_argument("--fresh", action="store_true", help="simulate the flights again")
    parser.add_argument("--all-sensors-minutes", type=float, default=10.0,
                        help="the flight with every aiding sensor (section 1b; 0: skip it)")
    args = parser.parse_args()
    minutes = sorted(set(args.minutes))
    longest = minutes[-1]

    import gtsam
    from gtsam.symbol_shorthand import G, V, X
    from importlib.metadata import version

    from calibgraph import __version__, _core
    from calibgraph.factors.gps_position import GpsPositionFactor, Slot, measurement_data
    from calibgraph.graph import Covariances
    from calibgraph.pipelines.stages import flight_results
    from calibgraph.pipelines.stages import flight_graph
    from calibgraph.pipelines.stages.flight_graph import LEVER, OFFSET, FlightSolution, Free

    last_keys = [LEVER, OFFSET] + [getattr(flight_graph, n) for n in ("ODOM_ROT",) if hasattr(flight_graph, n)]

    logging.getLogger("calibgraph").setLevel(logging.ERROR)  # the stages log their progress
    args.work.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0]
    print(f"calibgraph {__version__}, gtsam {version('gtsam')}, {os.cpu_count()} cores, load average {load:.2f}"
          + (f", OPENBLAS_CORETYPE={os.environ['OPENBLAS_CORETYPE']}" if "OPENBLAS_CORETYPE" in os.environ else ""))
    print(f"simulated flights (simulate_flight defaults, 200 Hz IMU, 10 Hz GPS) in {args.work}: "
          + ", ".join(f"{m:g} min" for m in minutes))
    tlogs = {m: simulate(args.work, m, args.fresh) for m in minutes}
    bench_start = perf_counter()

    # 1. the whole process ---------------------------------------------------------------------------
    walls, rss = [], []
    for i in range(args.process_repeat):
        out = args.work / f"out-process-{i}"
        wall, peak = run_process(tlogs[longest], out)
        shutil.rmtree(out, ignore_errors=True)
        walls.append(wall)
        rss.append(peak)
    wall_med, wall_best, peak = statistics.median(walls), min(walls), max(rss)
    ok_wall, ok_rss = wall_med < TARGET_PROCESS_S, peak < TARGET_RSS_BYTES
    table(["what", "median", "best", "target", "met"],
          [["wall time, s", f3(wall_med), f3(wall_best), f"< {TARGET_PROCESS_S:g}", "yes" if ok_wall else "NO"],
           ["peak memory (ru_maxrss), MB", f"{peak / 1e6:.0f}", f"{min(rss) / 1e6:.0f}",
            f"< {TARGET_RSS_BYTES / 1e6:.0f}", "yes" if ok_rss else "NO"]],
          f"1. Whole process: calibgraph run flight on the {longest:g}-minute flight ({args.process_repeat} runs; "
          f"{' '.join('--set ' + s for s in OVERRIDES)})")

    out = args.work / "out-inprocess"
    total_in, spent, calls = run_in_process(tlogs[longest], out)
    shutil.rmtree(out, ignore_errors=True)
    imports = "import calibgraph.cli, calibgraph.runner, calibgraph.pipelines as p; p.available_pipelines()"
    t_imports = min(best_time(lambda: subprocess.run([sys.executable, "-c", imports], check=True,
                                                     cwd=args.work), 1)
                    for _ in range(3))
    rows = [["interpreter start and imports (python -c 'import calibgraph.runner ...')", f3(t_imports),
             f"{t_imports / wall_med:.0%}"]]
    rows += process_rows(spent, calls, wall_med, "the tlog")
    rows.append(["in process, runner.run total", f3(total_in), f"{total_in / wall_med:.0%}"])
    table(["part", "s", "of process"], rows, "   the same run in process, by part (one run):")

    if args.all_sensors_minutes > 0:
        all_sensors(args, args.all_sensors_minutes)

    # 2 and 3: per flight length ---------------------------------------------------------------------
    import inspect

    from calibgraph import solver

    once = "optimize(ordering" in inspect.getsource(solver.levenberg_marquardt)
    order_note = ("the installed solver.py orders once per solve: ordering s, per solve" if once else
                  "the installed solver.py calls optimize() without an ordering: COLAMD inside each solve s")
    scaling, rest, compare, elim = [], [], [], []
    keep = None
    for m in minutes:
        prob = load_problem(tlogs[m], m)
        n_kf = len(prob.start.keyframes)
        t0 = perf_counter()
        full = prob.builder.build(Free(True, True))
        prob.times["build"] = perf_counter() - t0
        same = prob.same_builder.build(Free(False, False))
        cpp = cpp_graph(same, prob)
        cfg = prob.cfg
        tau = float(np.max(np.abs(prob.data.gps_t - prob.start.keyframes[prob.start.fix_keyframe])))
        _, a = best_of(args.repeat, lambda: gtsam_lm(cpp, same.values, cfg, "GTSAM C++ LM, C++ factors"))
        _, b = best_of(args.repeat, lambda: calibgraph_lm(same.graph, same.values, cfg,
                                                            "calibgraph LM, calibgraph factors (coinciding)"))
        _, c = best_of(args.repeat, lambda: calibgraph_lm(cpp, same.values, cfg, "calibgraph LM, the C++ factors"))
        _, d = best_of(args.repeat, lambda: calibgraph_lm(full.graph, full.values, cfg,
                                                            "calibgraph LM, full model (r, dt, bias free)"))
        runs = [a, b, c, d]
        if m <= args.gtsam_custom_minutes:
            runs.append(gtsam_lm(same.graph, same.values, cfg, "GTSAM C++ LM, calibgraph factors (coinciding)")[1])
        t0 = perf_counter()
        cov = Covariances(d.result, last=last_keys)
        prob.times["covariances"] = perf_counter() - t0
        for r in runs:
            coincide = r is not d
            dp, dv = max_diff(r.values, a.values, n_kf) if coincide else (float("nan"), float("nan"))
            compare.append([f"{m:g}", r.label, r.iterations, r.solves if r.solves >= 0 else "", f3(r.total),
                            f3(r.per_iteration), f"{r.total / a.total:.2f}", f"{r.initial_error:.6g}",
                            f"{r.final_error:.8g}",
                            f"{(r.final_error - a.final_error) / a.final_error:+.1e}" if coincide else "",
                            f"{dp:.1e}" if coincide else "", f"{dv:.1e}" if coincide else ""])
        lin = d.result.linearized
        t0 = perf_counter()
        gtsam.Ordering.ColamdGaussianFactorGraph(lin)  # what each damped.optimize() computes first
        t_colamd = perf_counter() - t0
        p = d.parts
        it, sv = d.iterations, max(d.solves, 1)
        nl = d.counts["linearize"]
        scaling.append([f"{m:g}", n_kf, full.graph.size(), unknowns(full.values), it, d.solves, f3(d.total),
                        f3(d.per_iteration), f3(d.per_iteration / m), f3(p["linearize"] / nl), f3(p["damping"] / sv),
                        f3(p["optimize"] / sv), f3(t_colamd), f3(p.get("ordering", 0.0)), f3(p["error"] / d.counts["error"]),
                        f3(p["linearize"] / nl / m), f3(p["optimize"] / sv / m)])
        variants = [same, prob.builder.build(Free(False, False)), prob.same_builder.build(Free(True, False)), full]
        elim.append([f"{m:g}"] + [f"{t:.3f} ({t / m:.4f})" for t in map(elimination_time, variants)])
        tm = prob.times
        parts = [tm["read"], tm["data+start"], tm["preintegration"], tm["build"], d.total, tm["covariances"]]
        rest.append([f"{m:g}"] + [f3(x) for x in parts] + [f3(sum(parts)), f3(sum(parts) / m),
                                                            f3(tm["covariances"] / m)])
        if m == longest:
            keep = (prob, full, same, cpp, a, b, c, d, cov, tau)
        else:
            del prob, full, same, cpp, runs, variants, a, b, c, d, cov
    table(["min", "keyframes", "factors", "unknowns", "iter", "solves", "LM s", "s/iter", "s/iter/min",
           "linearize s", "damping s", "solve s", "COLAMD s", "ordering s", "error s", "lin s/min", "solve s/min"], scaling,
          "2. LM on the pipeline's graph (full model) by flight length: per iteration, and per call "
          f"(best of {args.repeat}; s/iter = LM total / iterations, the final linearize included; COLAMD: one ordering of "
          f"the graph; {order_note})")
    table(["min", "read s", "data+start s", "preint s", "build s", "LM s", "covariances s", "sum s", "sum s/min",
           "cov s/min"], rest, "   the pipeline's parts by flight length (in process, full model, one run each):")
    table(["min", "no constants, no bias (coinciding)", "receiver bias chain only", "lever arm only", "full model"],
          elim, "   sparse elimination alone (multifrontal Cholesky, COLAMD order given, best of 2): s (s per minute); "
          "which variables make it grow faster than the flight")
    table(["min", "solver", "iter", "solves", "total s", "s/iter", "ratio", "start error", "final error",
           "rel. diff", "max|dp| m", "max|dv| m/s"], compare,
          f"3. Side by side (best of {args.repeat}); ratio = total / GTSAM C++ LM on the C++ factors; rel. diff, "
          "dp, dv: final error and solution against it")
    prob, full, same, cpp, a, b, c, d, cov, tau = keep
    ratio = b.total / a.total
    print(f"   keyframes at the fixes: max |t_fix - t_keyframe| = {tau:.1e} s (0: the two models are one)")
    print(f"   target: calibgraph within {TARGET_RATIO:g}x of GTSAM on the {longest:g}-minute flight: "
          f"{ratio:.2f}x, {'met' if ratio <= TARGET_RATIO else 'NOT met'}")

    # 4. where the time goes, on the longest flight ---------------------------------------------------
    values = d.values
    kt, data = prob.start.keyframes, prob.data
    group_of_cpp = {"gps": "GPSFactor (C++)", "gps_velocity": "PriorFactorVector (C++)"}

    def sub_graph(graph, idx):
        g = gtsam.NonlinearFactorGraph()
        for i in idx:
            g.add(graph.at(i))
        return g

    rows, cpp_linearize = [], {}
    for name, idx in full.groups.items():
        g = sub_graph(full.graph, idx)
        kind = "CustomFactor" if isinstance(g.at(0), gtsam.CustomFactor) else type(g.at(0)).__name__
        tl, te = best_time(lambda: g.linearize(values)), best_time(lambda: g.error(values))
        rows.append([name, kind, len(idx), ms(tl), us(tl / len(idx)), ms(te), us(te / len(idx))])
    group_same = {i: gname for gname, idx in same.groups.items() for i in idx}
    for name, label in group_of_cpp.items():
        idx = [i for i in range(cpp.size()) if group_same[i] == name]
        g = sub_graph(cpp, idx)
        tl, te = best_time(lambda: g.linearize(a.values)), best_time(lambda: g.error(a.values))
        rows.append([f"{name}, coinciding, as", label, len(idx), ms(tl), us(tl / len(idx)), ms(te), us(te / len(idx))])
        cpp_linearize[name] = tl / len(idx)
    table(["group", "factor", "count", "linearize ms", "us/factor", "error ms", "us/factor"], rows,
          f"4. Where the time goes, {longest:g}-minute flight, full model at its solution\n"
          "4a. linearize and error by factor group (best of 3)")

    # 4b. one GpsPositionFactor call taken apart
    gcfg = prob.cfg.gps
    lever, offset = Slot.of(LEVER, gcfg.lever_arm.prior), Slot.of(OFFSET, [gcfg.time_offset.prior_s])
    factors = []
    for j, (tj, z) in enumerate(zip(data.gps_t, data.gps_ned)):  # as FlightGraphBuilder.build makes them
        k = int(prob.start.fix_keyframe[j])
        md = measurement_data(z, prob.builder.w_k[k], prob.builder.f_k[k], tj - kt[k], data.gravity)
        factors.append(GpsPositionFactor(X(k), V(k), lever, offset, Slot.of(G(j) if j > 0 else None, np.zeros(3)),
                                         md, None))
    n = len(factors)

    def reads():
        return [(values.atPose3(f.pose).matrix(), np.ascontiguousarray(values.atVector(f.velocity)),
                 f.lever_arm.read(values), float(f.time_offset.read(values)[0]), f.bias.read(values), f.data)
                for f in factors]

    inputs = reads()
    outs = [f.evaluate(values) for f in factors]
    cols = [slice(1, 7), slice(7, 10), slice(10, 13), slice(13, 14), slice(14, 17)]
    t_read = best_time(reads)
    t_bulk = best_time(lambda: (gtsam.utilities.extractPose3(values), gtsam.utilities.extractVectors(values, "v"),
                                gtsam.utilities.extractVectors(values, "g")))
    t_kernel = best_time(lambda: [_core.gps_position_arm(*x) for x in inputs])
    t_eval = best_time(lambda: [f.evaluate(values) for f in factors])
    t_slice = best_time(lambda: [([o[:, c] for c in cols], o[:, 0].copy()) for o in outs])
    gps_idx = full.groups["gps"]

    def floor_factor(f, out):  # a CustomFactor on the same keys and noise whose callback returns stored arrays
        keys = list(f.keys())  # pose, velocity, lever arm, time offset[, bias: not at the first fix]
        jac = [np.ascontiguousarray(out[:, cc]) for cc in cols[:len(keys)]]
        e = out[:, 0].copy()

        def error(this, v, H):
            if H is not None:
                for i, J in enumerate(jac):
                    H[i] = J
            return e
        return gtsam.CustomFactor(f.noiseModel(), keys, error)

    floor = gtsam.NonlinearFactorGraph()
    for i, o in zip(gps_idx, outs):
        floor.add(floor_factor(full.graph.at(i), o))
    real = sub_graph(full.graph, gps_idx)
    t_floor, t_real = best_time(lambda: floor.linearize(values)), best_time(lambda: real.linearize(values))
    t_floor_err, t_real_err = best_time(lambda: floor.error(values)), best_time(lambda: real.error(values))
    rows = [["read the inputs from Values (atPose3().matrix(), atVector, slots)", us(t_read / n)],
            ["  the same, all fixes at once (utilities.extractPose3, extractVectors 'v', 'g'), per fix", us(t_bulk / n)],
            ["C++ kernel _core.gps_position_arm alone (one call per fix)", us(t_kernel / n)],
            ["GpsPositionFactor.evaluate (reads + kernel)", us(t_eval / n)],
            ["slicing the Jacobians out of the (3, 17) array (_custom)", us(t_slice / n)],
            ["CustomFactor linearize, callback returning stored arrays (the floor)", us(t_floor / n)],
            ["CustomFactor linearize, the real factor", us(t_real / n)],
            ["  of which outside evaluate + slicing (pybind callback, Jacobians to Eigen, JacobianFactor, robust)",
             us((t_real - t_eval - t_slice) / n)],
            ["CustomFactor error, floor / the real factor", f"{us(t_floor_err / n)} / {us(t_real_err / n)}"],
            ["GTSAM's C++ GPSFactor linearize (4a)", us(cpp_linearize["gps"])]]
    table(["one GPS position factor (full model: 5 keys, Huber)", "us"], rows,
          f"4b. one GpsPositionFactor call taken apart ({n} factors, best of 3)")

    # 4c. an LM iteration taken apart
    def anatomy(r: LMRun) -> list:
        p, it = r.parts, max(r.iterations, 1)
        keys = ["linearize", "ordering", "damping", "optimize", "retract", "error", "other"]
        return [r.label, it, r.solves] + [f"{ms(p[k] / it)} ({p[k] / r.total:.0%})" for k in keys] + [ms(r.per_iteration)]

    rows = [anatomy(r) for r in (d, b, c)]
    rows.append([a.label, a.iterations, "", "", "", "", "", "", "", "", ms(a.per_iteration)])
    table(["solver", "iter", "solves", "linearize", "ordering", "damping", "solve", "retract", "error", "other", "total"],
          rows,
          "4c. an LM iteration taken apart, ms per iteration (share of the LM time); damping = clone + "
          "damping(lam) + push_back")
    p = d.parts
    print(f"   damping per solve: clone {ms(p['clone'] / d.solves)} ms, building sqrt(lambda) I on "
          f"{len(values.keys())} variables {ms(p['damping build'] / d.solves)} ms, push_back "
          f"{ms(p['push_back'] / d.solves)} ms (a new lambda every iteration: the cache in solver.py does not hit)")
    tangent = values.localCoordinates(values)
    dims = {key: tangent.at(key).size for key in values.keys()}
    eyes = {dim: np.eye(dim) for dim in set(dims.values())}
    zeros = {dim: np.zeros(dim) for dim in set(dims.values())}

    def damping_prebuilt(lam):  # the same factors, sqrt(lam) I as I with sigma 1/sqrt(lam), arrays made once
        models = {dim: gtsam.noiseModel.Isotropic.Sigma(dim, 1.0 / np.sqrt(lam)) for dim in eyes}
        prior = gtsam.GaussianFactorGraph()
        for key, dim in dims.items():
            prior.add(key, eyes[dim], zeros[dim], models[dim])
        return prior

    print(f"   the same damping with the arrays made once per solve and an Isotropic noise model per lambda: "
          f"{ms(best_time(lambda: damping_prebuilt(1e-5)))} ms")

    # 4d. the sparse solve
    systems = {"full model": (full.graph, d.result.linearized, values),
               "coinciding, calibgraph factors": (same.graph, same.graph.linearize(b.values), b.values),
               "coinciding, C++ factors": (cpp, cpp.linearize(a.values), a.values)}
    rows = []
    for name, (nonlinear, lin, vals) in systems.items():
        damped = lin.clone()
        damped.push_back(damping_for(vals))
        t_colamd = best_time(lambda: gtsam.Ordering.ColamdGaussianFactorGraph(damped))
        ordering = gtsam.Ordering.ColamdNonlinearFactorGraph(nonlinear)  # once per solve, as GTSAM's LM does
        t_opt, t_ord = [], []
        for _ in range(3):  # interleaved, best of 3
            t_opt.append(best_time(lambda: damped.optimize(), 1))
            t_ord.append(best_time(lambda: damped.optimize(ordering), 1))
        rows.append([name, ms(t_colamd), ms(min(t_opt)), ms(min(t_ord))])
    table(["damped system", "COLAMD ms", "optimize() ms (COLAMD inside)", "optimize(ordering computed once) ms"], rows,
          "4d. the sparse solve (multifrontal Cholesky, best of 3)")

    # 4e. covariances
    linear = d.result.linearized
    last = gtsam.KeyVector([k for k in last_keys if values.exists(k)])

    def eliminate_seq():
        ordering = gtsam.Ordering.ColamdConstrainedLastGaussianFactorGraph(linear, last)
        return linear.eliminateSequential(ordering, gtsam.EliminateQR)

    t_seq = best_time(eliminate_seq, 2)
    net_size = eliminate_seq().size()
    ordering = gtsam.Ordering.ColamdConstrainedLastGaussianFactorGraph(linear, last)
    t_mf = best_time(lambda: linear.eliminateMultifrontal(ordering, gtsam.EliminateQR), 2)
    cliques = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR).size()
    t_cov = best_time(lambda: Covariances(d.result, last=last_keys), 2)
    sol = FlightSolution(full, d.result, cov, Free(True, True), kt, prob.start.fix_keyframe)
    t_states = best_time(lambda: flight_results.states(sol, data), 2)
    rows = [["Covariances total (graph.py)", ms(t_cov), ""],
            ["  COLAMD (constants last) + eliminateSequential(EliminateQR)", ms(t_seq), f"{net_size} conditionals"],
            ["  back-substitution in Python (the rest)", ms(t_cov - t_seq), f"{us((t_cov - t_seq) / net_size)} us each"],
            ["eliminateMultifrontal(EliminateQR), same ordering (alternative)", ms(t_mf), f"{cliques} cliques"],
            ["flight_results.states (per-keyframe values and sigmas, results stage)", ms(t_states), f"{len(kt)} keyframes"]]
    table(["covariance recovery", "ms", ""], rows, "4e. covariances and what the results stage reads of them (best of 2)")

    # 4f. preintegration
    t_pre, segments = prob.times["preintegrate()"], prob.times["segments"]
    t_interp = best_time(lambda: data.imu_at(np.linspace(kt[0], kt[-1], int(segments))), 3)
    rows = [["FlightGraphBuilder construction (preintegration and keyframe IMU)", ms(prob.times["preintegration"]), ""],
            ["  preintegrate(): integrateMeasurement calls from Python", ms(t_pre),
             f"{us(t_pre / segments)} us x {segments:.0f}"],
            ["  of which imu_at interpolation at the segment midpoints", ms(t_interp), ""]]
    table(["preintegration", "ms", ""], rows, "4f. preintegration (best of 2)")
    print(f"\nbench time {perf_counter() - bench_start:.0f} s (simulation not counted); load average now "
          f"{os.getloadavg()[0]:.2f} (other processes slow the timings)")
    print(f"targets: process under {TARGET_PROCESS_S:g} s: {'met' if ok_wall else 'NOT met'}; under 1 GB: "
          f"{'met' if ok_rss else 'NOT met'}; calibgraph within {TARGET_RATIO:g}x of GTSAM: "
          f"{'met' if ratio <= TARGET_RATIO else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
