"""Benchmark of the paper's EKF (issue 4): SINS at 100 Hz plus log and gravity updates over
the 300-min paper-nav-grade scenario.

    figure: ekf_realtime_ratio = X x        scenario duration / EKF wall time (best of --repeat)
    figure: ekf_update_p99_ms = X ms        99th percentile of the per-epoch cost

``--quick`` uses the first 30 min.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gravnav_fg.ekf.filter import run_ekf  # noqa: E402
from gravnav_fg.scenario import load_scenario, parse_scenario, with_duration  # noqa: E402
from gravnav_fg.simulation import simulate  # noqa: E402

SCENARIO = ROOT / "data" / "scenarios" / "paper-nav-grade.toml"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="first 30 min only")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    scenario = load_scenario(SCENARIO)
    if args.quick:
        scenario = parse_scenario(with_duration(scenario.text, 1800.0), str(SCENARIO))
    stream, map_db = simulate(scenario, args.seed)
    short = parse_scenario(with_duration(scenario.text, 30.0), "warm-up")
    run_ekf(*simulate(short, 0))
    best = None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        sol = run_ekf(stream, map_db)
        wall = time.perf_counter() - t0
        best = wall if best is None else min(best, wall)
    if not np.all(np.isfinite(sol.tracks["filtered"].lat)):
        print("could not measure: EKF diverged", file=sys.stderr)
        return 1
    print(f"scenario {scenario.name}: {scenario.duration_s / 60:.0f} min" + (" (--quick)" if args.quick else ""))
    print(f"counters: {sol.counters}")
    print(f"figure: ekf_realtime_ratio = {scenario.duration_s / best:.0f} x")
    print(f"figure: ekf_update_p99_ms = {np.percentile(sol.update_latency_s, 99) * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
