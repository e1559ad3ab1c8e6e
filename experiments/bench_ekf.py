"""Benchmark of the paper's EKF (issue 4): SINS at 100 Hz plus log and gravity updates over
the 300-min paper-nav-grade scenario.

    figure: ekf_realtime_ratio = X x        scenario duration / EKF wall time (best of --repeat)
    figure: ekf_update_p99_ms = X ms        99th percentile of the per-epoch cost

``--quick`` uses the first 30 min.
"""

import sys

import numpy as np
from _common import PAPER_SCENARIO, argument_parser, best_time, print_figure

from gravnav_fg.ekf.filter import run_ekf
from gravnav_fg.scenario import load_scenario, parse_scenario, with_duration
from gravnav_fg.simulation import simulate


def main(argv=None):
    parser = argument_parser(__doc__, "first 30 min only", seed=1)
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args(argv)
    scenario = load_scenario(PAPER_SCENARIO, duration_s=1800.0 if args.quick else None)
    stream, map_db = simulate(scenario, args.seed)
    short = parse_scenario(with_duration(scenario.text, 30.0), "warm-up")
    run_ekf(*simulate(short, 0))
    best, sol = best_time(lambda: run_ekf(stream, map_db), args.repeat)
    if not np.all(np.isfinite(sol.tracks["filtered"].lat)):
        print("could not measure: EKF diverged", file=sys.stderr)
        return 1
    print(f"scenario {scenario.name}: {scenario.duration_s / 60:.0f} min" + (" (--quick)" if args.quick else ""))
    print(f"counters: {sol.counters}")
    ok = print_figure("ekf_realtime_ratio", scenario.duration_s / best, "x", ".0f")
    ok &= print_figure("ekf_update_p99_ms", np.percentile(sol.update_latency_s, 99) * 1e3, "ms", ".3f")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
