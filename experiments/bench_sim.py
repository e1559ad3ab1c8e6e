"""Benchmark of the simulation core (issue 2): paper-nav-grade, 300 min, 100 Hz IMU.

Prints, as ratios to the scenario's real time (best of ``--repeat`` runs after a warm-up that
loads numba's compile cache):

    figure: sim_realtime_ratio = X x           trajectory + true field + map + all sensors
    figure: sins_realtime_ratio = X x          free-inertial mechanization of the stream
    figure: sins_blocked_realtime_ratio = X x  the same in 1-s blocks, as the EKF calls it
    figure: sins_free_inertial_error_km = X km horizontal free-inertial error at the end

``--quick`` uses the first 30 min of the scenario.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gravnav_fg import metrics, sins  # noqa: E402
from gravnav_fg.free_inertial import initial_sins_state, run_free_inertial, stream_timeline  # noqa: E402
from gravnav_fg.scenario import load_scenario, parse_scenario, with_duration  # noqa: E402
from gravnav_fg.simulation import simulate  # noqa: E402

SCENARIO = ROOT / "data" / "scenarios" / "paper-nav-grade.toml"


def best_time(fn, repeat):
    """Minimum wall time (s) over ``repeat`` calls of ``fn`` and the last result."""
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="first 30 min only")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)

    scenario = load_scenario(SCENARIO)
    if args.quick:
        scenario = parse_scenario(with_duration(scenario.text, 1800.0), str(SCENARIO))
    simulate(parse_scenario(with_duration(scenario.text, 10.0), "warm-up"), 0)
    t_sim, (stream, _) = best_time(lambda: simulate(scenario, args.seed), args.repeat)
    duration = scenario.duration_s

    t_sins, free = best_time(lambda: run_free_inertial(stream), args.repeat)
    _, heights = stream_timeline(stream)
    dt = 1.0 / stream.imu_rate_hz
    block = int(round(stream.imu_rate_hz))

    def blocked():
        state = initial_sins_state(stream, heights[0])
        for i in range(0, len(stream.imu_t), block):
            j = min(i + block, len(stream.imu_t))
            state, _ = sins.mechanize(state, stream.imu_dtheta[i:j], stream.imu_dv[i:j], heights[i:j + 1], dt)
        return state

    t_blocked, final = best_time(blocked, args.repeat)
    err = metrics.track_errors(free.tracks["free"], stream.truth)
    if not np.isfinite(err.horizontal_m[-1]):
        print("could not measure: free-inertial solution is not finite", file=sys.stderr)
        return 1
    print(f"scenario {scenario.name}: {duration / 60:.0f} min, {len(stream.imu_t)} IMU samples"
          + (" (--quick)" if args.quick else ""))
    print(f"figure: sim_realtime_ratio = {duration / t_sim:.0f} x")
    print(f"figure: sins_realtime_ratio = {duration / t_sins:.0f} x")
    print(f"figure: sins_blocked_realtime_ratio = {duration / t_blocked:.0f} x")
    print(f"figure: sins_free_inertial_error_km = {err.horizontal_m[-1] / 1e3:.2f} km")
    return 0


if __name__ == "__main__":
    sys.exit(main())
