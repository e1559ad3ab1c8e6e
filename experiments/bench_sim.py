"""Benchmark of the simulation core (issue 2): paper-nav-grade, 300 min, 100 Hz IMU.

Prints, as ratios to the scenario's real time (best of ``--repeat`` runs after a warm-up that
loads numba's compile cache):

    figure: sim_realtime_ratio = X x           trajectory + true field + map + all sensors
    figure: sins_realtime_ratio = X x          free-inertial mechanization of the stream
    figure: sins_blocked_realtime_ratio = X x  the same in 1-s blocks, as the EKF calls it
    figure: sins_free_inertial_error_km = X km horizontal free-inertial error at the end

``--quick`` uses the first 30 min of the scenario.
"""

import sys

import numpy as np
from _common import PAPER_SCENARIO, argument_parser, best_time, print_figure

from gravnav_fg import metrics, sins
from gravnav_fg.free_inertial import run_free_inertial
from gravnav_fg.scenario import load_scenario, parse_scenario, with_duration
from gravnav_fg.simulation import simulate
from gravnav_fg.start import initial_sins_state, stream_timeline


def main(argv=None):
    parser = argument_parser(__doc__, "first 30 min only", seed=1)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)

    scenario = load_scenario(PAPER_SCENARIO, duration_s=1800.0 if args.quick else None)
    simulate(parse_scenario(with_duration(scenario.text, 10.0), "warm-up"), 0)
    t_sim, (stream, _) = best_time(lambda: simulate(scenario, args.seed), args.repeat)
    duration = scenario.duration_s

    t_sins, free = best_time(lambda: run_free_inertial(stream), args.repeat)
    _, heights = stream_timeline(stream)
    dt = 1.0 / stream.imu_rate_hz
    block = int(round(stream.imu_rate_hz))

    def blocked():
        state = initial_sins_state(stream.nav_init, heights[0])
        for i in range(0, len(stream.imu_t), block):
            j = min(i + block, len(stream.imu_t))
            state, _ = sins.mechanize(state, stream.imu_dtheta[i:j], stream.imu_dv[i:j], heights[i:j + 1], dt)
        return state

    t_blocked, _ = best_time(blocked, args.repeat)
    err = metrics.track_errors(free.tracks["free"], stream.truth)
    if not np.isfinite(err.horizontal_m[-1]):
        print("could not measure: free-inertial solution is not finite", file=sys.stderr)
        return 1
    print(f"scenario {scenario.name}: {duration / 60:.0f} min, {len(stream.imu_t)} IMU samples"
          + (" (--quick)" if args.quick else ""))
    ok = print_figure("sim_realtime_ratio", duration / t_sim, "x", ".0f")
    ok &= print_figure("sins_realtime_ratio", duration / t_sins, "x", ".0f")
    ok &= print_figure("sins_blocked_realtime_ratio", duration / t_blocked, "x", ".0f")
    ok &= print_figure("sins_free_inertial_error_km", err.horizontal_m[-1] / 1e3, "km", ".2f")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
