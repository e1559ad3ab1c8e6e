"""The ``gravnav`` command line.

Subcommands: ``simulate`` (scenario -> stream file), ``run`` (stream -> solution file with
one estimator), ``evaluate`` (a solution's metrics against the truth), ``plot`` (its track
on the map and its errors), ``export`` (a solution's track as CSV), ``compare`` (Monte Carlo study of several estimators on identical
streams, with a report), ``import`` (recorded CSV files -> stream file), ``live`` (an online
estimator on a feed of protocol lines) and ``replay`` (a stream file as that feed), ``map``
(gravity map tools). User errors print one line naming the file, key and value, and exit with status 2
(no traceback); Ctrl-C exits with status 130.
"""

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import warnings
from pathlib import Path

from . import __version__
from .errors import InputError, check_output_directory, check_output_file, check_positive_seconds
from .estimators import ESTIMATORS

ESTIMATOR_HELP = ("free-inertial: SINS alone, height from depth (reference); ekf: the paper's 10-state EKF; "
                  "ekf-map: the EKF with the map-error state; ekf-full: the EKF with the factor graph's model "
                  "(gyro and accelerometer bias random walks, map error); isam2: factor graph, iSAM2 over the whole run "
                  "(smoothed); fixed-lag: factor graph, fixed-lag smoother (estimate at the lag); batch: "
                  "factor graph, Gauss-Newton over the whole run; pmf: point-mass filter over the horizontal position "
                  "offset of the log-aided SINS (map matching); pmf-ekf, pmf-isam2, pmf-fixed-lag: the point-mass filter "
                  "handing over to the EKF or an online smoother once its posterior is unimodal and compact")


def _cmd_simulate(args):
    from tqdm import tqdm

    from .scenario import load_scenario
    from .simulation import simulate
    from .stream import write_stream

    check_output_file(args.out)
    if args.map_out:
        check_output_file(args.map_out, "--map-out")
    if args.duration is not None:
        check_positive_seconds(args.duration, "--duration")
    scenario = load_scenario(args.scenario, args.duration)
    stages = ["trajectory", "gravity field", "imu", "aiding sensors"]
    with tqdm(total=len(stages) + 1, desc=f"simulate {scenario.name}", unit="stage", disable=args.quiet) as bar:
        def advance(stage):
            bar.set_postfix_str(stage)
            bar.update(0 if stage == stages[0] else 1)
        stream, map_db = simulate(scenario, args.seed, progress=advance)
        bar.set_postfix_str("writing")
        bar.update(1)
        write_stream(stream, args.out)
        if args.map_out:
            from .gravity.io import write_grid
            write_grid(map_db, args.map_out)
        bar.update(1)
    print(f"wrote {args.out}: {len(stream.imu_t)} IMU samples, {len(stream.grav_t)} gravimeter, "
          f"{len(stream.log_t)} log samples, map {map_db.identity}")
    return 0


def load_map_for_stream(stream, map_path=None):
    """The map database a stream was made with: read from ``map_path`` or rebuilt from the
    stream's scenario text (deterministic); its identity must match the stream's."""
    from .scenario import parse_scenario
    from .simulation import build_field_and_map, check_map_can_be_rebuilt, check_map_identity

    if map_path:
        from .gravity.io import read_grid
        map_db = read_grid(map_path)
    else:
        check_map_can_be_rebuilt(stream)
        scenario = parse_scenario(stream.scenario_text, source=stream.source)
        _, map_db = build_field_and_map(scenario)
    return check_map_identity(stream, map_db)


def _cmd_run(args):
    from .estimators import run_estimator
    from .solution import write_solution
    from .start import read_estimator_config
    from .stream import read_stream, stream_hash

    check_output_file(args.out)
    if args.lag is not None:
        check_positive_seconds(args.lag, "--lag")
    config = read_estimator_config(args.config) if args.config else None
    stream = read_stream(args.stream)
    map_db = load_map_for_stream(stream, args.map)
    if args.duration is not None:
        from .stream import stream_head
        check_positive_seconds(args.duration, "--duration")
        stream = stream_head(stream, args.duration)
    solution = run_estimator(args.estimator, stream, map_db, lag_s=args.lag, progress=not args.quiet, config=config)
    solution.stream_hash = stream_hash(args.stream)
    write_solution(solution, args.out)
    print(f"wrote {args.out}: {args.estimator}, {solution.wall_time_s:.1f} s wall, counters {solution.counters}")
    return 0


def _cmd_evaluate(args):
    from .evaluate import check_solution_of_stream, solution_metrics
    from .solution import read_solution
    from .stream import read_stream, stream_hash

    if args.json:
        check_output_file(args.json, "--json")
    solution = read_solution(args.solution)
    if args.truth is None:
        from .evaluate import innovation_metrics
        result = {"track": args.track or solution.primary, "counters": dict(solution.counters),
                  **innovation_metrics(solution)}
    else:
        check_solution_of_stream(solution, stream_hash(args.truth), args.truth)
        stream = read_stream(args.truth)
        if stream.truth is None:
            raise InputError(args.truth, "truth", "this stream carries no truth (recorded data): accuracy cannot be "
                                                  "evaluated; leave --truth out for the NIS alone")
        result, _ = solution_metrics(solution, stream, load_map_for_stream(stream, args.map), args.track)
    result = {"solution": str(args.solution), "estimator": solution.estimator, **result}
    for key, value in result.items():
        print(f"{key:>22}: {value:.6g}" if isinstance(value, float) else f"{key:>22}: {value}")
    if args.json:
        from .report.html import write_text_atomic
        write_text_atomic(json.dumps(result, indent=1, default=float) + "\n", args.json)
        print(f"wrote {args.json}")
    return 0


def _cmd_plot(args):
    from .evaluate import check_solution_of_stream, plot_solution
    from .solution import read_solution
    from .stream import read_stream, stream_hash

    check_output_directory(args.out)
    solution = read_solution(args.solution)
    if args.track and args.track not in solution.tracks:
        raise InputError(args.solution, "--track", f"no track {args.track!r}; the solution has "
                                                   f"{', '.join(sorted(solution.tracks))}")
    stream = map_db = None
    if args.truth is not None:
        check_solution_of_stream(solution, stream_hash(args.truth), args.truth)
        stream = read_stream(args.truth)
        map_db = load_map_for_stream(stream, args.map)
    elif args.map is not None:
        from .gravity.io import read_grid
        map_db = read_grid(args.map)
    else:
        raise InputError(args.solution, "--truth/--map", "give the stream it was computed from (--truth) or a map "
                                                         "(--map) to draw the track on")
    for path in plot_solution(solution, args.out, stream, map_db, args.track):
        print(f"wrote {path}")
    return 0


def _cmd_export(args):
    import csv
    import io

    from .evaluate import TRACK_COLUMNS, track_table
    from .report.html import write_text_atomic
    from .solution import read_solution

    check_output_file(args.out)
    solution = read_solution(args.solution)
    name = args.track or solution.primary
    if name not in solution.tracks:
        raise InputError(args.solution, "--track", f"no track {name!r}; the solution has "
                                                   f"{', '.join(sorted(solution.tracks))}")
    table = track_table(solution.tracks[name])
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(TRACK_COLUMNS)
    writer.writerows(zip(*(table[c] for c in TRACK_COLUMNS)))
    write_text_atomic(buf.getvalue(), args.out)
    print(f"wrote {args.out}: {len(table['t_s'])} epochs of track {name!r} ({solution.estimator})")
    return 0


def _cmd_compare(args):
    from .report.html import markdown_table
    from .report.tables import summary_tables
    from .study import QUICK_DURATION_S, run_study

    check_output_directory(args.out)
    check_positive_seconds(args.lag, "--lag")
    inputs = [Path(p) for p in args.inputs]
    streams = [p for p in inputs if p.suffix == ".nc"]
    if streams and len(streams) != len(inputs):
        raise InputError("gravnav compare", "inputs", "give one scenario TOML or stream files (.nc), not both")
    if not streams and len(inputs) != 1:
        raise InputError("gravnav compare", "inputs", "give exactly one scenario TOML file")
    if args.duration is not None:
        check_positive_seconds(args.duration, "--duration")
    duration = args.duration if args.duration is not None else QUICK_DURATION_S if args.quick else None
    study = run_study(args.out, args.estimators, scenario=None if streams else inputs[0], runs=args.runs,
                      seed=args.seed, streams=streams, map_path=args.map, lag_s=args.lag, duration_s=duration,
                      reference=not args.no_reference, executor=args.executor, workers=args.workers,
                      scheduler=args.scheduler, progress=not args.quiet, bounds=not args.no_bounds,
                      config=args.config)
    for title, header, rows in summary_tables(study.aggregate, study.bounds):
        print(f"\n{title}\n{markdown_table(header, rows)}")
    for p in study.paired:
        print(f"{p['first']} vs {p['second']}: {p['test']} test, p = {p['p_value']:.3g} -> {p['verdict']}")
    for f in study.failures:
        print(f"FAILED run {f['run']} {f['estimator']}: {f['error']}", file=sys.stderr)
    print(f"{len(study.executed)} task(s) computed, the rest reused; report: {study.report}")
    return 1 if study.failures else 0


def _cmd_import(args):
    from .importer import import_csv
    from .stream import write_stream

    check_output_file(args.out)
    files = {name: getattr(args, name) for name in ("imu", "log", "gravimeter", "depth", "initial")}
    map_identity = ""
    if args.map:
        from .gravity.io import read_grid
        map_identity = read_grid(args.map).identity
    stream = import_csv(files, args.scenario.read_text(), str(args.scenario), map_identity=map_identity)
    write_stream(stream, args.out)
    print(f"wrote {args.out}: {len(stream.imu_t)} IMU samples, {len(stream.grav_t)} gravimeter, "
          f"{len(stream.log_t)} log, {len(stream.depth_t)} depth samples (no truth)")
    return 0


def _cmd_live(args):
    from .live import LiveRun, check_listening, parse_address, resume, run_identity, serve
    from .scenario import load_scenario

    address = parse_address(args.from_, "--from")
    check_listening(address, args.allow_remote)
    check_positive_seconds(args.flush_s, "--flush-s", zero=True)
    check_positive_seconds(args.status_s, "--status-s")
    check_output_file(args.out)
    if args.solution:
        check_output_file(args.solution, "--solution")
    scenario = load_scenario(args.scenario)
    if args.map:
        from .gravity.io import read_grid
        map_db = read_grid(args.map)
    else:
        from .simulation import build_field_and_map
        map_db = build_field_and_map(scenario)[1]
    tty = sys.stderr.isatty()

    def status(line):
        print(("\r" if tty else "") + line, end="" if tty else "\n", file=sys.stderr, flush=True)

    def listening(where):
        print(f"gravnav live: {args.estimator} listening on tcp://{where[0]}:{where[1]}", file=sys.stderr, flush=True)

    def make_run(out, journal=None, present=None):
        return LiveRun(args.estimator, scenario, map_db, out, args.flush_s, journal, present)

    if args.checkpoint:
        run, files = resume(args.checkpoint, args.out, make_run, run_identity(args.estimator, scenario, map_db))
        if run.lines:
            print(f"gravnav live: resumed from {args.checkpoint} after {run.lines} lines"
                  + (" (standard input cannot be asked to skip them: lines it repeats are refused as out of order)"
                     if address is None else ""), file=sys.stderr)
    else:
        files = (open(args.out, "w"),)
        run = make_run(files[0])
    try:
        if run.ended:                   # the journal holds the whole run
            solution = run.finish()
        else:
            solution = serve(run, address, args.allow_remote, None if args.quiet else status, args.status_s,
                             listening)
    finally:
        for f in files:
            f.close()
    if tty and not args.quiet:
        print(file=sys.stderr)
    if run.rejected:
        print("gravnav live: refused " + ", ".join(f"{k} {v}" for k, v in sorted(run.rejected.items())),
              file=sys.stderr)
    if solution is not None and args.solution:
        from .solution import write_solution
        write_solution(solution, args.solution)
    print(f"wrote {args.out}: {run.epochs} estimates from {run.samples} samples"
          + ("" if run.ended else " (the input ended without 'end')"))
    return 0


def _cmd_replay(args):
    from .live import parse_address, replay
    from .stream import read_stream

    address = parse_address(args.to, "--to")
    if not args.speed >= 0:         # NaN too
        raise InputError("--speed", args.speed, "must be >= 0 (0: as fast as possible)")
    stream = read_stream(args.stream)
    try:
        sent = replay(stream, address, args.speed, out=sys.stdout.buffer)
    except BrokenPipeError:             # the reader of standard output stopped
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # nothing more to flush at exit
        raise InputError("--to", "-", "standard output was closed before the stream was sent "
                                      "(the receiver stopped)") from None
    if address is not None:
        print(f"replayed {args.stream}: {sent} lines", file=sys.stderr)
    return 0


def _import_description():
    """``gravnav import --help``: the CSV layout, from the importer's own documentation."""
    from . import importer

    return importer.__doc__.replace("``", "")


def build_parser():
    """The argparse parser of ``gravnav``."""
    parser = argparse.ArgumentParser(prog="gravnav", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"gravnav_fg {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate a scenario into a stream file")
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--seed", type=int, required=True, help="run seed (sensor noise, initial error)")
    p.add_argument("--out", type=Path, required=True, help="stream file to write (NetCDF)")
    p.add_argument("--map-out", type=Path, help="also write the map database (NetCDF)")
    p.add_argument("--duration", type=float, help="cut the scenario to this many seconds")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("run", help="run one estimator on a stream file")
    p.add_argument("stream", type=Path, help="stream file")
    p.add_argument("--estimator", required=True, choices=ESTIMATORS, metavar="NAME",
                   help=f"one of {', '.join(ESTIMATORS)}. {ESTIMATOR_HELP}")
    p.add_argument("--lag", type=float, help="fixed-lag window, s (default: the configuration's, else 60)")
    p.add_argument("--config", type=Path, help="estimator configuration: a TOML file of [estimator.ekf], "
                                               "[estimator.graph] and [estimator.map_error] tables whose keys "
                                               "override the stream's scenario (recorded in the solution)")
    p.add_argument("--map", type=Path, help="map database file (default: rebuilt from the stream's scenario)")
    p.add_argument("--duration", type=float, help="use only the stream's first this many seconds")
    p.add_argument("--out", type=Path, required=True, help="solution file to write")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("evaluate", help="a solution's metrics against the truth (printed, optionally JSON)",
                       description="Errors against the truth of the stream the solution was computed from "
                                   "(attitude, velocity, position RMS, CEP, NEES), and NIS of its innovations: "
                                   "the per-run metrics of 'compare'. Without --truth: NIS and counters only.")
    p.add_argument("solution", type=Path, help="solution file (gravnav run)")
    p.add_argument("--truth", type=Path, help="the stream file it was computed from (simulated, with truth)")
    p.add_argument("--map", type=Path, help="map database (for errors in map cells; default: from the stream)")
    p.add_argument("--track", help="track to evaluate (default the solution's primary one)")
    p.add_argument("--json", type=Path, help="also write the metrics as JSON to this file")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("plot", help="a solution's track on the map and, with --truth, its errors (PNG)")
    p.add_argument("solution", type=Path, help="solution file (gravnav run)")
    p.add_argument("--truth", type=Path, help="the stream file it was computed from (errors need its truth)")
    p.add_argument("--map", type=Path, help="map database (default: from the stream)")
    p.add_argument("--track", help="track to draw (default the solution's primary one)")
    p.add_argument("--out", type=Path, required=True, help="directory for the PNG files (created)")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("export", help="a solution's track as CSV (seconds, degrees, metres)")
    p.add_argument("solution", type=Path, help="solution file (gravnav run)")
    p.add_argument("--format", choices=["csv"], default="csv", help="output format (csv)")
    p.add_argument("--track", help="track to export (default the solution's primary one)")
    p.add_argument("--out", type=Path, required=True, help="CSV file to write")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("compare", help="Monte Carlo comparison of estimators on identical streams, with a report")
    p.add_argument("inputs", nargs="+", help="scenario TOML file, or stream files (.nc) to reprocess")
    p.add_argument("--runs", type=int, default=10, help="Monte Carlo runs (default 10)")
    p.add_argument("--estimators", default="ekf,isam2,fixed-lag,batch",
                   help=f"comma-separated estimators (default ekf,isam2,fixed-lag,batch; free-inertial is added). "
                        f"{ESTIMATOR_HELP}")
    p.add_argument("--seed", type=int, default=0, help="study seed (run seeds derive from it)")
    p.add_argument("--out", type=Path, required=True, help="study directory")
    p.add_argument("--lag", type=float, default=60.0, help="fixed-lag window, s (default 60; also the fixed-lag "
                                                           "bound's)")
    p.add_argument("--config", type=Path, help="estimator configuration (as for 'run'), for every run and bound")
    p.add_argument("--map", type=Path, help="map database for stream inputs (default: from their scenario)")
    p.add_argument("--duration", type=float, help="cut the scenario to this many seconds")
    p.add_argument("--quick", action="store_true", help="cut the scenario to 600 s")
    p.add_argument("--no-reference", action="store_true", help="leave out the free-inertial reference row")
    p.add_argument("--no-bounds", action="store_true",
                   help="leave out the posterior Cramer-Rao bounds and efficiencies (simulated studies)")
    p.add_argument("--executor", choices=["local", "dask"], default="local",
                   help="local: a process pool on this machine (default); dask: an existing dask.distributed "
                        "cluster (--scheduler; workers must see the study directory)")
    p.add_argument("--scheduler", help="dask scheduler address, tcp://HOST:PORT (with --executor dask)")
    p.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("import", help="build a stream file (no truth) from recorded CSV files",
                       description=_import_description(), formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in ("imu", "log", "gravimeter", "depth", "initial"):
        p.add_argument(f"--{name}", type=Path, required=True, help=f"{name}.csv (columns above)")
    p.add_argument("--scenario", type=Path, required=True, help="scenario TOML with the sensor specifications")
    p.add_argument("--map", type=Path, help="map database the data will be processed with (records its identity)")
    p.add_argument("--out", type=Path, required=True, help="stream file to write")
    p.set_defaults(func=_cmd_import)
    _add_live_parsers(sub)

    from .gravity.commands import add_map_commands
    add_map_commands(sub)
    return parser


def _add_live_parsers(sub):
    from .live import ONLINE_ESTIMATORS

    p = sub.add_parser("live", help="run an online estimator on a live feed (line protocol over TCP or stdin)",
                       description="Run an online estimator on samples arriving as protocol lines (see "
                                   "gravnav_fg.live: init, imu, log, grav, depth, end) and append each estimate "
                                   "to a CSV file as it is made. Malformed, oversized or out-of-order lines are "
                                   "refused and counted.")
    p.add_argument("--from", dest="from_", required=True, metavar="ADDRESS",
                   help="tcp://HOST:PORT to listen on (one connection; the loopback only unless "
                        "--allow-remote; port 0 picks a free one), or - for standard input")
    p.add_argument("--scenario", type=Path, required=True,
                   help="scenario TOML: sensor specifications, initial uncertainty, [estimator.*] settings")
    p.add_argument("--map", type=Path, help="map database file (default: built from the scenario)")
    p.add_argument("--estimator", default="fixed-lag", choices=ONLINE_ESTIMATORS,
                   help="the online estimator (default fixed-lag; the CSV holds its causal and lagged tracks)")
    p.add_argument("--out", type=Path, required=True, help="CSV file of the estimates")
    p.add_argument("--solution", type=Path, help="also write the final solution file (NetCDF)")
    p.add_argument("--flush-s", type=float, default=1.0, help="flush the CSV file at most this often (s)")
    p.add_argument("--checkpoint", type=Path,
                   help="directory journaling every line received; a restart with the same --checkpoint and "
                        "--out continues the run (the journal fed again, the sender asked to resume after it)")
    p.add_argument("--status-s", type=float, default=1.0, help="status line interval (s)")
    p.add_argument("--allow-remote", action="store_true", help="allow listening on a non-loopback interface")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.set_defaults(func=_cmd_live)

    p = sub.add_parser("replay", help="send a stream file as protocol lines to a live estimator")
    p.add_argument("stream", type=Path, help="stream file")
    p.add_argument("--to", required=True, metavar="ADDRESS", help="tcp://HOST:PORT, or - for standard output")
    p.add_argument("--speed", type=float, default=0.0, help="times real time (default 0: as fast as possible)")
    p.set_defaults(func=_cmd_replay)


def _interrupted(command):
    """The SIGINT handler of the command line: kill this process's worker processes, say so and
    exit with status 130 at once. Exiting from the handler itself (not by raising
    KeyboardInterrupt) is safe wherever the signal lands, also inside numba's compiler, where a
    KeyboardInterrupt cannot unwind and the process would crash; every file is written
    atomically, so none is left half-written. The study's fork server goes first: one caught
    while this process was asking it for a worker would print a traceback of the half-sent
    request as it ends."""
    import multiprocessing
    from multiprocessing import forkserver

    def handler(signum, frame):
        server = getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)  # CPython's own
        if server:
            with contextlib.suppress(OSError):
                os.kill(server, signal.SIGKILL)
        for child in multiprocessing.active_children():
            child.kill()
        sys.stdout.flush()
        print(f"gravnav {command}: interrupted; files already written are complete "
              "(a rerun of compare resumes)", file=sys.stderr, flush=True)
        os._exit(130)

    return handler


def _show_warning(message, category, filename, lineno, file=None, line=None, _python=warnings.showwarning):
    """The package's own warnings (e.g. a map-error budget measured for another map) as one
    line, as its errors are; any other as Python shows it."""
    if issubclass(category, UserWarning) and "gravnav_fg" in Path(filename).parts:
        print(f"gravnav: warning: {message}", file=sys.stderr)
    else:
        _python(message, category, filename, lineno, file, line)


def main(argv=None):
    """Entry point: returns the exit status (2 for user errors; Ctrl-C exits with 130)."""
    args = build_parser().parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, _interrupted(args.command)) if main_thread else None
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return args.func(args)
    except InputError as exc:
        print(f"gravnav: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"gravnav: error: {exc.filename or exc}: no such file", file=sys.stderr)
        return 2
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)  # main() may be called from Python (tests, notebooks)


if __name__ == "__main__":
    sys.exit(main())
