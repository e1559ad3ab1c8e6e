"""Long run (issue 7): a 24-hour paper-nav-grade stream through both online estimators, and the
fixed-lag smoother's memory after 2 h and after 24 h simulated.

    python experiments/long_run_memory.py [--quick] [--lag 60]

1. Simulates the paper scenario stretched to 24 h (``--quick``: 6 h) on one cruise leg.
2. Smoother memory: runs the fixed-lag smoother with track recorders that keep nothing and no
   innovations recorded (so the solution it hands back, which must grow with the run, is not
   counted) and reads the process's
   resident memory (``VmRSS``) before it starts and after 2 h and at the end of the run
   simulated. The smoother's memory is RSS minus the RSS before it started (stream, map and
   code already loaded).
3. Runs the EKF and the fixed-lag smoother to the end as users do (``run_estimator``) and
   reports wall time, ratio to real time, peak RSS and horizontal position RMS.

Figures: ``fixedlag_memory_2h_mb``, ``fixedlag_memory_end_mb``, ``fixedlag_memory_growth_pct``
(acceptance: < 20 %), ``fixedlag_graph_variables_end``, per estimator
``<name>_24h_realtime_ratio``, ``<name>_24h_pos_rms_m``, ``<name>_24h_peak_rss_mb``. Exits 1 when a
figure could not be measured.
"""

import sys
import time

from _common import PAPER_SCENARIO, argument_parser, print_figure

from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.graph import modes
from gravnav_fg.graph.builder import GraphBuilder, graph_config_from_scenario
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import simulate
from gravnav_fg.study.tasks import measured, proc_status_mb



class KeepLast:
    """Track recorder that keeps only its last keyframe (see module docstring, step 2)."""

    def add(self, *row):
        self.last = row

    def track(self):
        return None


def smoother_memory(stream, map_db, lag_s, probe_s):
    """Fixed-lag run with nothing recorded; returns (smoother MB at the keyframe nearest
    ``probe_s`` into the run, at the last keyframe, graph variables at the end)."""
    scenario = parse_scenario(stream.scenario_text)
    config = graph_config_from_scenario(scenario, lag_s=lag_s, innovations=False)
    builder = GraphBuilder(stream, map_db, scenario, config)
    probe_kf = int(round(probe_s / config.dt_kf_s))
    base = proc_status_mb("VmRSS")
    probes = {}

    def probe(k):
        if k in (probe_kf, builder.n_kf - 1):
            probes[k] = proc_status_mb("VmRSS") - base

    _, _, info = modes.run_fixed_lag(builder, progress=probe, recorder=KeepLast)
    return probes[probe_kf], probes[builder.n_kf - 1], info["graph_variables"]


def main(argv=None):
    ap = argument_parser(__doc__, "6 h instead of 24 h", seed=1)
    ap.add_argument("--hours", type=float, help="run length in hours (> 2; overrides --quick)")
    ap.add_argument("--lag", type=float, default=60.0, help="fixed-lag window (s)")
    args = ap.parse_args(argv)
    hours = args.hours or (6.0 if args.quick else 24.0)
    if hours <= 2.0:
        ap.error("--hours must exceed 2 (the first memory probe is at 2 h)")
    duration = hours * 3600.0
    tick = time.perf_counter()
    text = with_duration(PAPER_SCENARIO.read_text(encoding="utf-8"), duration, str(PAPER_SCENARIO))
    stream, map_db = simulate(parse_scenario(text, f"paper-nav-grade-{hours:g}h.toml"), args.seed)
    print(f"simulated {hours:g} h in {time.perf_counter() - tick:.0f} s; RSS {proc_status_mb('VmRSS'):.0f} MB",
          flush=True)
    m2, m_end, n_end = smoother_memory(stream, map_db, args.lag, probe_s=7200.0)
    print(f"fixed-lag smoother memory (RSS above the loaded stream): 2 h {m2:.1f} MB,"
          f" {hours:g} h {m_end:.1f} MB ({n_end} variables in the window at the end)", flush=True)
    ok = print_figure("fixedlag_memory_2h_mb", m2, "MB")
    ok &= print_figure("fixedlag_memory_end_mb", m_end, "MB")
    ok &= print_figure("fixedlag_memory_growth_pct", 100.0 * (m_end - m2) / m2 if m2 > 0 else float("nan"), "%")
    ok &= print_figure("fixedlag_graph_variables_end", n_end, "")
    for name in ("ekf", "fixed-lag"):
        sol, cost = measured(lambda: run_estimator(name, stream, map_db, lag_s=args.lag))
        horizontal = metrics.track_errors(sol.tracks[sol.primary], stream.truth).horizontal_m
        rms = float(metrics.rms(horizontal))
        key = name.replace("-", "")
        print(f"{name}: {hours:g} h in {cost['wall_s']:.0f} s, {duration / cost['wall_s']:.0f}x real time,"
              f" peak RSS {cost['peak_rss_mb']:.0f} MB, horizontal RMS {rms:.1f} m, final {horizontal[-1]:.1f} m,"
              f" {len(sol.tracks[sol.primary].t)} epochs", flush=True)
        ok &= print_figure(f"{key}_24h_realtime_ratio", duration / cost["wall_s"], "x")
        ok &= print_figure(f"{key}_24h_pos_rms_m", rms, "m")
        ok &= print_figure(f"{key}_24h_peak_rss_mb", cost["peak_rss_mb"], "MB")
    if hours != 24.0:
        print(f"({hours:g} h instead of 24 h: the '24h' figure names hold {hours:g}-h values)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
