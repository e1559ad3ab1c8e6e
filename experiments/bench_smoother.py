"""Benchmark of the GTSAM smoother modes on the paper scenario (issue 5).

Simulates one seeded ``paper-nav-grade`` stream (300 min; ``--quick``: 30 min), runs the
fixed-lag (``--lag`` s), isam2 and batch modes, each in its own process (so its peak memory is
its own), and prints per mode: wall time and ratio to real time, per-update latency median and
p99, peak resident memory, final graph size and the horizontal position RMS against the truth.
Targets (issue 5): isam2 >= 100x real time, fixed-lag >= 300x with p99 < 50 ms, batch <= 120 s.

``--proof`` also runs the preintegration proof: error-free increments of the manoeuvre scenario
chained keyframe to keyframe (open loop, gravitation at the depth sensor's height) over the full
300 min, and 60 s windows predicted from the truth.

Figures: ``figure: NAME = VALUE UNIT`` lines; exit status 1 if a mode could not be measured.
"""

import multiprocessing as mp
import resource
import sys
import time

import numpy as np
from _common import PAPER_SCENARIO, SCENARIOS, argument_parser, print_figure


def horizontal_rms(track, truth):
    """RMS horizontal position error (m) of a track against the stream's truth."""
    from gravnav_fg import metrics
    return float(metrics.rms(metrics.track_errors(track, truth).horizontal_m))


def make_stream(duration_s, seed):
    from gravnav_fg.scenario import load_scenario
    from gravnav_fg.simulation import simulate
    return simulate(load_scenario(PAPER_SCENARIO, duration_s=duration_s), seed=seed)


def _run_mode(args):
    """Child process: run one mode, return its figures."""
    mode, duration_s, seed, lag_s = args
    from gravnav_fg.graph import modes
    from gravnav_fg.graph.builder import graph_config_from_scenario
    from gravnav_fg.scenario import parse_scenario
    stream, map_db = make_stream(duration_s, seed)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if mode == "ekf":
        from gravnav_fg.ekf.filter import run_ekf
        sol = run_ekf(stream, map_db)
    else:
        scenario = parse_scenario(stream.scenario_text)
        sol = modes.run(stream, map_db, graph_config_from_scenario(scenario, lag_s=lag_s), mode=mode)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    lat = np.asarray(sol.update_latency_s)
    return {
        "wall_s": sol.wall_time_s,
        "median_ms": float(np.median(lat) * 1e3) if lat.size else float("nan"),
        "p99_ms": float(np.percentile(lat, 99) * 1e3) if lat.size else float("nan"),
        "peak_mb": peak / 1024.0, "stream_mb": base / 1024.0,
        "rms": {name: horizontal_rms(tr, stream.truth) for name, tr in sol.tracks.items()},
        "meta": sol.meta,
    }


def proof():
    """Preintegration proof on error-free manoeuvre increments (see module docstring)."""
    from gravnav_fg import noise
    from gravnav_fg.graph import preintegration as pre
    from gravnav_fg.graph.builder import GraphConfig
    from gravnav_fg.scenario import load_scenario
    from gravnav_fg.trajectory import generate_truth
    sc = load_scenario(SCENARIOS / "manoeuvre.toml")
    tr = generate_truth(sc)
    imu = noise.imu_noise(sc.imu)
    dt, step = 1.0 / tr.imu_rate_hz, int(round(tr.imu_rate_hz))
    imu_step = GraphConfig().imu_step_samples(tr.imu_rate_hz)          # as the graph feeds it

    def true_state(k):
        return pre.navstate_from_geodetic(tr.lat[k], tr.lon[k], tr.h[k], tr.v_enu[k], tr.q_bn[k])

    def chain(k0, n_kf, depth):
        state, errors = true_state(k0), []
        for j in range(n_kf):
            a, b = k0 + j * step, k0 + (j + 1) * step
            params = pre.interval_params(imu, np.zeros(3))
            pim = pre.preintegrate_increments(params, tr.dtheta[a:b], tr.dv[a:b], dt, imu_step)
            state = pre.predict_interval(state, params, pim, height=tr.h[(a + b) // 2] if depth else None)
            if (j + 1) % 600 == 0 or j + 1 == n_kf:
                errors.append(np.linalg.norm(state.position() - true_state(b).position()))
        return errors

    worst60 = max(chain(int(t0 * tr.imu_rate_hz), 60, depth=False)[-1]
                  for t0 in (0.0, 740.0, 830.0, 2894.0, 13970.0, 14100.0))
    ok = print_figure("preint_60s_worst_window_error_m", worst60, "m")
    tick = time.perf_counter()
    errors = chain(0, int(tr.t[-1]), depth=True)
    ok &= print_figure("preint_chain_300min_error_m", errors[-1], "m")
    ok &= print_figure("preint_chain_300min_max_error_m", max(errors), "m")
    ok &= print_figure("preint_chain_wall_s", time.perf_counter() - tick, "s")
    return ok


def main(argv=None):
    ap = argument_parser(__doc__, "30-min stream instead of 300 min", seed=1)
    ap.add_argument("--lag", type=float, default=60.0, help="fixed-lag window (s)")
    ap.add_argument("--modes", default="fixed-lag,isam2,batch,ekf")
    ap.add_argument("--proof", action="store_true", help="also run the preintegration proof")
    args = ap.parse_args(argv)
    duration = 1800.0 if args.quick else 18000.0
    ok = proof() if args.proof else True
    ctx = mp.get_context("spawn")
    for mode in args.modes.split(","):
        with ctx.Pool(1) as pool:
            try:
                r = pool.apply(_run_mode, ((mode, duration, args.seed, args.lag),))
            except Exception as exc:       # report and continue with the next mode
                print(f"{mode}: failed: {exc!r}", file=sys.stderr)
                ok = False
                continue
        key = mode.replace("-", "")
        ratio = duration / r["wall_s"]
        print(f"{mode}: wall {r['wall_s']:.1f} s, {ratio:.0f}x real time, update median {r['median_ms']:.2f} ms,"
              f" p99 {r['p99_ms']:.2f} ms, peak RSS {r['peak_mb']:.0f} MB (stream loaded: {r['stream_mb']:.0f} MB),"
              f" graph {r['meta'].get('graph_variables', '-')} variables / {r['meta'].get('graph_factors', '-')}"
              f" factors, horizontal RMS {', '.join(f'{k} {v:.1f} m' for k, v in r['rms'].items())}", flush=True)
        for name, value, unit in ((f"{key}_realtime_ratio", ratio, "x"), (f"{key}_wall_s", r["wall_s"], "s"),
                                  (f"{key}_median_ms", r["median_ms"], "ms"), (f"{key}_p99_ms", r["p99_ms"], "ms"),
                                  (f"{key}_peak_rss_mb", r["peak_mb"], "MB"),
                                  *((f"{key}_{n}_horizontal_rms_m", v, "m") for n, v in r["rms"].items())):
            ok &= print_figure(name, value, unit)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
