"""Issue 5 acceptance check: on 60-min seeded paper-nav-grade streams, is the batch smoother's
position RMS <= the EKF's, and the fixed-lag estimate at the lag <= the EKF's?

    python experiments/smoother_vs_ekf_60min.py [--seeds 2024 2025 ...] [--vary-map] [--quick]
        [--exact-map] [--gravimeter-mgal SIGMA] [--white]

All seeds of one scenario fly over the same true field and map, so they share one realization of
the map's error; ``--vary-map`` also sets the field and map seeds from the run seed, so that each
run has its own map error (an independent sample of the comparison). ``--exact-map`` makes the
map database as fine as the true field (0.005 deg) without production error, and
``--gravimeter-mgal`` replaces the paper's 5 mGal gravimeter noise: together they show what the
smoothers do with informative gravity data.

The smoothers use the scenario's map-error model (``[estimator.map_error]``); ``ekf`` is the
paper's 10-state filter and ``ekf-map`` the EKF with the same map-error state (11 states).
``--white`` removes the map-error model (every estimator then has the paper's white V_g and
``ekf-map`` is not run).

Prints per seed and ``figure: <estimator>_60min_pos_rms_m`` (mean over seeds) plus
``figure: batch_le_ekf_fraction`` / ``fixedlag_le_ekf_fraction`` (fraction of seeds where the
smoother is at least as accurate as the paper's EKF) and the same against ``ekf-map``
(``..._le_ekfmap_fraction``). ``--quick`` uses one seed of 20 min. Exits 1 when a run
could not be measured (non-finite result).
"""

import sys

import numpy as np
from _common import PAPER_SCENARIO, argument_parser, print_figure

from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.report.console import figure_key
from gravnav_fg.scenario import parse_scenario, with_duration, with_value
from gravnav_fg.simulation import simulate
ESTIMATORS = ("ekf", "ekf-map", "fixed-lag", "batch")


def main(argv=None):
    parser = argument_parser(__doc__, "one seed, 20 min")
    parser.add_argument("--seeds", type=int, nargs="+", default=[2024, 2025, 2026])
    parser.add_argument("--vary-map", action="store_true", help="a new true field and map per seed")
    parser.add_argument("--exact-map", action="store_true", help="map as fine as the field, no map error")
    parser.add_argument("--gravimeter-mgal", type=float, help="gravimeter white noise (paper: 5 mGal)")
    parser.add_argument("--white", action="store_true", help="no map-error model (the paper's white V_g)")
    args = parser.parse_args(argv)
    estimators = tuple(n for n in ESTIMATORS if not (args.white and n == "ekf-map"))
    duration = 1200.0 if args.quick else 3600.0
    seeds = args.seeds[:1] if args.quick else args.seeds
    base = with_duration(PAPER_SCENARIO.read_text(), duration)
    if args.exact_map:
        base = with_value(with_value(base, "map", "resolution_deg", 0.005), "map", "white_error_mgal", 0.0)
    if args.gravimeter_mgal is not None:
        base = with_value(base, "gravimeter", "white_mgal", args.gravimeter_mgal)
    if args.white:
        base = with_value(base, "estimator.map_error", "sigma_mgal", 0.0)
    rms = {name: [] for name in estimators}
    final = {name: [] for name in estimators}
    for seed in seeds:
        text = base
        if args.vary_map:
            text = with_value(with_value(text, "field", "seed", seed), "map", "seed", seed)
        stream, map_db = simulate(parse_scenario(text, f"paper-nav-grade-{duration:.0f}s.toml"), seed)
        for name in estimators:
            sol = run_estimator(name, stream, map_db, lag_s=60.0)
            horizontal = metrics.track_errors(sol.tracks[sol.primary], stream.truth).horizontal_m
            rms[name].append(float(metrics.rms(horizontal)))
            final[name].append(float(horizontal[-1]))
        print(f"seed {seed}: RMS " + ", ".join(f"{n} {rms[n][-1]:.1f} m" for n in estimators)
              + "; final " + ", ".join(f"{n} {final[n][-1]:.1f} m" for n in estimators), flush=True)
    values = np.array([rms[n] for n in estimators])
    if not np.all(np.isfinite(values)):
        print("could not measure: non-finite position RMS", file=sys.stderr)
        return 1
    print(f"{len(seeds)} seed(s), {duration / 60:.0f} min" + (" (--quick)" if args.quick else "")
          + (", a new map per seed" if args.vary_map else ", one shared map")
          + (", exact map" if args.exact_map else "")
          + (f", gravimeter {args.gravimeter_mgal} mGal" if args.gravimeter_mgal is not None else "")
          + (", white V_g (no map-error model)" if args.white else ""))
    ok = True
    for name in estimators:
        ok &= print_figure(f"{figure_key(name)}_60min_pos_rms_m", np.mean(rms[name]), "m", ".1f")
    for name in ("batch", "fixed-lag"):
        for ekf in (n for n in ("ekf", "ekf-map") if n in estimators):
            frac = float(np.mean(np.array(rms[name]) <= np.array(rms[ekf])))
            ok &= print_figure(f"{figure_key(name)}_le_{figure_key(ekf)}_fraction", frac, "", ".2f")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
