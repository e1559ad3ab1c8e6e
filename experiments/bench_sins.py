"""Benchmark of the strapdown mechanization (issue 2): 300 min at 100 Hz, free inertial.

The increments are the paper-nav-grade trajectory's ideal increments corrupted by the
scenario's IMU error model (seeded); height comes from the true depth. Prints

    figure: sins_realtime_ratio = X x             (one call over the whole run)
    figure: sins_blocked_realtime_ratio = X x     (1-s blocks, as the EKF calls it)
    figure: sins_block_overhead_us = X us         (extra cost per blocked call)
    figure: sins_free_inertial_error_km = X km    (horizontal error at the end)

Wall times are the best of ``--repeat`` runs after a warm-up (JIT compile excluded; numba
caches it on disk). ``--quick`` mechanizes the first 30 min only.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from gravnav_fg import earth, sins
from gravnav_fg.scenario import load_scenario
from gravnav_fg.sensors.imu import corrupt_imu
from gravnav_fg.trajectory import generate_truth

SCENARIO = Path(__file__).resolve().parents[1] / "data" / "scenarios" / "paper-nav-grade.toml"


def best_time(fn, repeat):
    """Minimum wall time (s) of ``repeat`` calls of ``fn`` and its last result."""
    times = []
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
    truth = generate_truth(scenario)
    dt = 1.0 / truth.imu_rate_hz
    n = truth.dtheta.shape[0]
    if args.quick:
        n = min(n, int(round(1800.0 / dt)))
    dtheta, dv, _ = corrupt_imu(truth.dtheta[:n], truth.dv[:n], scenario.imu,
                                np.random.default_rng(args.seed))
    heights = np.ascontiguousarray(truth.h[:n + 1])
    state0 = sins.SinsState(q_bn=truth.q_bn[0].copy(), v_enu=truth.v_enu[0].copy(),
                            lat=float(truth.lat[0]), lon=float(truth.lon[0]),
                            h=float(truth.h[0]), t=float(truth.t[0]))
    sins.mechanize(state0, dtheta[:10], dv[:10], heights[:11], dt)  # compile / load cache

    duration = n * dt
    t_one, (final, _) = best_time(
        lambda: sins.mechanize(state0, dtheta, dv, heights, dt), args.repeat)

    block = int(round(1.0 / dt))

    def blocked():
        state = state0
        for i in range(0, n, block):
            j = min(i + block, n)
            state, _ = sins.mechanize(state, dtheta[i:j], dv[i:j], heights[i:j + 1], dt)
        return state

    t_blocked, final_blocked = best_time(blocked, args.repeat)
    n_blocks = -(-n // block)
    if not np.array_equal(final_blocked.q_bn, final.q_bn):
        print("blocked and single-call runs differ", file=sys.stderr)
        return 1

    r_m, r_n = earth.radii(truth.lat[n])
    err_km = np.hypot((final.lat - truth.lat[n]) * r_m,
                      (final.lon - truth.lon[n]) * r_n * np.cos(truth.lat[n])) / 1e3
    print(f"run: {duration / 60:.0f} min at {truth.imu_rate_hz:g} Hz = {n} samples; "
          f"one call {t_one:.3f} s ({t_one / n * 1e9:.0f} ns/sample); "
          f"{n_blocks} blocks of {block} samples {t_blocked:.3f} s")
    print(f"figure: sins_realtime_ratio = {duration / t_one:.0f} x")
    print(f"figure: sins_blocked_realtime_ratio = {duration / t_blocked:.0f} x")
    print(f"figure: sins_block_overhead_us = {(t_blocked - t_one) / n_blocks * 1e6:.1f} us")
    print(f"figure: sins_free_inertial_error_km = {err_km:.3f} km")
    return 0


if __name__ == "__main__":
    sys.exit(main())
