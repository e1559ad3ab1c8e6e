"""How good can it be: every estimator against the posterior Cramer-Rao bounds (issue 16).

Runs :func:`gravnav_fg.study.run_study` on seeded 300-min ``paper-nav-grade`` streams with
every estimator; the study computes each run's filtering, fixed-lag (the fixed-lag mode's lag)
and smoothing bounds of the model ``ekf-full`` and the smoothers carry
(:mod:`gravnav_fg.bounds`, along the true trajectory) and each estimator's efficiency, its
position RMS over the matching bound's (filters: filtering bound; ``fixed-lag``: fixed-lag
bound; ``isam2`` and ``batch``: smoothing bound), with a paired bootstrap 95 % interval over
the runs. It also evaluates, on run 0's stream, the expected-information variant of the bound
(the gravity information averaged over the prior position uncertainty) and says how far it is
from the conditional one.

Usage::

    python experiments/bounds.py              # 10 runs x 300 min, every estimator
    python experiments/bounds.py --quick      # 3 runs x 10 min

Writes the study report to ``experiments/results/bounds/`` (``--quick``:
``experiments/results/quick/bounds/``) and prints ``figure: bound_filter_pos_rms_m``,
``bound_fixedlag_pos_rms_m``, ``bound_smoother_pos_rms_m`` (RMS over runs and epochs of the
bound's horizontal DRMS), ``bound_filter_expected_pos_rms_m`` and
``bound_expected_vs_conditional_pct``, and per estimator ``<name>_efficiency`` with
``<name>_efficiency_ci_low`` / ``_ci_high`` (``<name>`` without hyphens: ekf, ekfmap,
ekffull, isam2, fixedlag, batch). Exits 1 when an estimator or a bound could not be measured.
"""

import argparse
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gravnav_fg.bounds import KINDS, posterior_bounds  # noqa: E402
from gravnav_fg.report.console import print_bounds, print_study  # noqa: E402
from gravnav_fg.report.study import publish_report  # noqa: E402
from gravnav_fg.study import QUICK_DURATION_S, run_study, study_stream  # noqa: E402

SCENARIO = ROOT / "data" / "scenarios" / "paper-nav-grade.toml"
RESULTS = ROOT / "experiments" / "results" / "bounds"
RESULTS_QUICK = ROOT / "experiments" / "results" / "quick" / "bounds"
ESTIMATORS = "ekf,ekf-map,ekf-full,isam2,fixed-lag,batch"


def figure(name, value, unit):
    """Print one ``figure:`` line; returns whether the value is finite."""
    print(f"figure: {name} = {value:.4g} {unit}")
    return math.isfinite(value)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--estimators", default=ESTIMATORS)
    parser.add_argument("--lag", type=float, default=60.0)
    parser.add_argument("--quick", action="store_true", help="3 runs of 10 min")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--study-dir", type=Path, default=Path(tempfile.gettempdir()) / "gravnav_bounds")
    parser.add_argument("--out", type=Path, help=f"report directory (default {RESULTS.relative_to(ROOT)}, "
                                                 f"with --quick {RESULTS_QUICK.relative_to(ROOT)})")
    args = parser.parse_args(argv)
    out = args.out or (RESULTS_QUICK if args.quick else RESULTS)
    runs = 3 if args.quick else args.runs
    study_dir = args.study_dir / ("quick" if args.quick else "full")
    study = run_study(study_dir, args.estimators, scenario=SCENARIO, runs=runs, seed=args.seed, lag_s=args.lag,
                      duration_s=QUICK_DURATION_S if args.quick else None, workers=args.workers)
    publish_report(study_dir, out)
    ok, complete = print_study(study, runs)
    ok = ok and set(study.bounds) == set(KINDS) and all(b["runs"] >= runs for b in study.bounds.values())
    ok &= print_bounds(study)
    expected = posterior_bounds(*study_stream(study.spec, 0), args.lag, expected=True)["filter"].pos_rms_m
    conditional = study.bounds["filter"]["per_run"][0] if "filter" in study.bounds else float("nan")
    ok &= figure("bound_filter_expected_pos_rms_m", expected, "m")
    ok &= figure("bound_expected_vs_conditional_pct", 100.0 * (expected / conditional - 1.0), "%")
    missing = [n for n in args.estimators.split(",") if n not in complete or "efficiency" not in complete[n]]
    if missing:
        print(f"no efficiency for {', '.join(missing)}", file=sys.stderr)
    print(f"report: {out / 'report.html'} (study directory {study_dir})")
    return 0 if ok and not missing else 1


if __name__ == "__main__":
    sys.exit(main())
