"""The ``gravnav`` command line.

Subcommands: ``simulate`` (scenario -> stream file), ``run`` (stream -> solution file with
one estimator), ``map`` (gravity map tools). User errors print one line naming the file, key
and value, and exit with status 2 (no traceback).
"""

import argparse
import sys
from pathlib import Path

from .errors import InputError


def _cmd_simulate(args):
    from tqdm import tqdm

    from .scenario import load_scenario
    from .simulate import simulate
    from .stream import write_stream

    scenario = load_scenario(args.scenario)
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
    from .errors import StreamError
    from .scenario import parse_scenario
    from .simulate import build_field_and_map

    if map_path:
        from .gravity.io import read_grid
        map_db = read_grid(map_path)
    else:
        scenario = parse_scenario(stream.scenario_text, source=stream.meta.get("path", "<stream scenario>"))
        _, map_db = build_field_and_map(scenario)
    if stream.map_identity and map_db.identity != stream.map_identity:
        raise StreamError(stream.meta.get("path", "<stream>"), "map_identity",
                          f"stream was made with map {stream.map_identity}, but the map given is {map_db.identity}")
    return map_db


def _cmd_run(args):
    from .estimators import run_estimator
    from .solution import write_solution
    from .stream import read_stream, stream_hash

    stream = read_stream(args.stream)
    map_db = load_map_for_stream(stream, args.map)
    solution = run_estimator(args.estimator, stream, map_db, lag_s=args.lag, progress=not args.quiet)
    solution.stream_hash = stream_hash(args.stream)
    write_solution(solution, args.out)
    print(f"wrote {args.out}: {args.estimator}, {solution.wall_time_s:.1f} s wall, counters {solution.counters}")
    return 0


def build_parser():
    """The argparse parser of ``gravnav``."""
    parser = argparse.ArgumentParser(prog="gravnav", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate a scenario into a stream file")
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--seed", type=int, required=True, help="run seed (sensor noise, initial error)")
    p.add_argument("--out", type=Path, required=True, help="stream file to write (NetCDF)")
    p.add_argument("--map-out", type=Path, help="also write the map database (NetCDF)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("run", help="run one estimator on a stream file")
    p.add_argument("stream", type=Path, help="stream file")
    p.add_argument("--estimator", required=True, choices=["ekf", "isam2", "fixed-lag", "batch"])
    p.add_argument("--lag", type=float, default=60.0, help="fixed-lag window, s (default 60)")
    p.add_argument("--map", type=Path, help="map database file (default: rebuilt from the stream's scenario)")
    p.add_argument("--out", type=Path, required=True, help="solution file to write")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)

    from .gravity.commands import add_map_commands
    add_map_commands(sub)
    return parser


def main(argv=None):
    """Entry point: returns the exit status (2 for user errors)."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"gravnav: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"gravnav: error: {exc.filename}: no such file", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
