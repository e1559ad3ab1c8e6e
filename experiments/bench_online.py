"""Online operation: the fixed-lag smoother fed through a localhost socket, its per-sample
latency, and its memory over a long run fed sample block by sample block.

    python experiments/bench_online.py [--quick] [--seed 3] [--hours H]

1. Simulates the paper scenario (``paper-nav-grade.toml``) for 60 min (``--quick``: 10 min),
   replays it as fast as possible (``gravnav_fg.live.replay``, one protocol line per sample)
   into a :class:`gravnav_fg.live.LiveRun` of the fixed-lag smoother listening on
   127.0.0.1, and measures the wall time from the connection to the last estimate written:
   ``figure: live_realtime_ratio`` (stream duration over that time) and
   ``figure: live_p99_latency_ms`` (99th percentile over the samples of the time from a
   line's arrival to its push returning, estimates written; queueing in the socket is not
   counted). The run must write the file runner's estimates (checked; exit 1 otherwise).
2. Simulates the paper scenario for 24 h (``--quick``: 3 h; ``--hours`` sets it) and pushes it, in the blocks of
   :func:`gravnav_fg.online.stream_samples`, into the fixed-lag smoother while the process's
   peak resident set is measured (``gravnav_fg.study.tasks.measured``):
   ``figure: fixedlag_24h_peak_rss_mb`` (the stream held in memory is part of it; with
   ``--quick`` the figure holds the 3-h value) and ``fixedlag_24h_realtime_ratio``.

Exits 1 when a figure could not be measured.
"""

import io
import queue
import sys
import threading
import time

import numpy as np
from _common import PAPER_SCENARIO, argument_parser, print_figure

from gravnav_fg.estimators import run_estimator
from gravnav_fg.live import LiveRun, replay, serve
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import simulate
from gravnav_fg.start import estimator_scenario
from gravnav_fg.study.tasks import measured


def live_figures(stream, map_db):
    """(realtime ratio, p99 latency ms, estimates equal to the file runner's)."""
    out, bound = io.StringIO(), queue.Queue()
    run = LiveRun("fixed-lag", estimator_scenario(stream), map_db, out, flush_s=np.inf)
    server = threading.Thread(target=serve, args=(run, ("127.0.0.1", 0)), kwargs={"on_listening": bound.put})
    server.start()
    address = bound.get(timeout=60)
    started = time.perf_counter()
    replay(stream, address)
    server.join()
    wall = time.perf_counter() - started
    duration = float(stream.imu_t[-1] - stream.nav_init.t0)
    want = run_estimator("fixed-lag", stream, map_db).tracks["lagged"]
    rows = [line.split(",") for line in out.getvalue().splitlines()[1:] if line.startswith("lagged,")]
    got_t = np.array([float(r[1]) for r in rows])
    got_lat = np.array([float(r[2]) for r in rows])
    equal = np.array_equal(got_t, want.t) and np.array_equal(got_lat, np.rad2deg(want.lat))
    return duration / wall, 1e3 * float(np.percentile(run.latency_s, 99)), equal


def long_run(stream, map_db):
    """(peak RSS MB, realtime ratio) of the fixed-lag smoother fed the whole stream."""
    from gravnav_fg.graph.modes import OnlineSmoother
    from gravnav_fg.online import run_pushed

    def feed():
        smoother = OnlineSmoother(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db,
                                  estimator_scenario(stream), "fixed-lag")
        return run_pushed(smoother, stream, progress="fixed-lag")

    _, cost = measured(feed)
    return cost["peak_rss_mb"], float(stream.imu_t[-1] - stream.nav_init.t0) / cost["wall_s"]


def main(argv=None):
    parser = argument_parser(__doc__, "10-min live replay, 3-h long run", seed=3)
    parser.add_argument("--hours", type=float, help="length of the long run (default 24, --quick 3)")
    args = parser.parse_args(argv)
    text = PAPER_SCENARIO.read_text()
    live_s, long_s = (600.0, 3 * 3600.0) if args.quick else (3600.0, 24 * 3600.0)
    if args.hours is not None:
        long_s = args.hours * 3600.0
    stream, map_db = simulate(parse_scenario(with_duration(text, live_s, str(PAPER_SCENARIO))), seed=args.seed)
    ratio, p99, equal = live_figures(stream, map_db)
    ok = print_figure("live_realtime_ratio", ratio, "x")
    ok &= print_figure("live_p99_latency_ms", p99, "ms")
    print(f"live estimates equal to the file runner's: {equal}")
    ok &= bool(equal)
    del stream
    stream, map_db = simulate(parse_scenario(with_duration(text, long_s, str(PAPER_SCENARIO))), seed=args.seed)
    rss, long_ratio = long_run(stream, map_db)
    ok &= print_figure("fixedlag_24h_peak_rss_mb", rss, "MB")
    ok &= print_figure("fixedlag_24h_realtime_ratio", long_ratio, "x")
    if long_s != 24 * 3600.0:
        print(f"(the long run is {long_s / 3600:g} h; the '24h' figures hold its values)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
