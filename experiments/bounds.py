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
    python experiments/bounds.py --config my.toml --out my_report   # [estimator.*] tables over every run's

Writes the study report to ``experiments/results/bounds/`` (``--quick``:
``experiments/results/quick/bounds/``) and prints ``figure: bound_filter_pos_rms_m``,
``bound_fixedlag_pos_rms_m``, ``bound_smoother_pos_rms_m`` (RMS over runs and epochs of the
bound's horizontal DRMS), ``bound_filter_expected_pos_rms_m`` and
``bound_expected_vs_conditional_pct``, and per estimator ``<name>_efficiency`` with
``<name>_efficiency_ci_low`` / ``_ci_high`` (``<name>`` without hyphens: ekf, ekfmap,
ekffull, isam2, fixedlag, batch). Exits 1 when an estimator or a bound could not be measured.
"""

import sys

from _common import (PAPER_SCENARIO, RESULTS, add_study_options, argument_parser, parse, print_figure, report_line,
                     study_script)

from gravnav_fg.bounds import KINDS, posterior_bounds
from gravnav_fg.estimators import AIDED
from gravnav_fg.report.console import print_bounds
from gravnav_fg.start import estimator_scenario
from gravnav_fg.study import study_stream

OUT = RESULTS / "bounds"
OUT_QUICK = RESULTS / "quick" / "bounds"


def main(argv=None):
    parser = argument_parser(__doc__, "3 runs of 10 min", seed=2026)
    add_study_options(parser, "bounds", runs=10, estimators=",".join(AIDED), lag=True, out=OUT, out_quick=OUT_QUICK,
                      config=True)
    args = parse(parser, argv, OUT, OUT_QUICK)
    study, ok, complete = study_script(args, PAPER_SCENARIO)
    runs = study.spec.n_runs
    ok = ok and set(study.bounds) == set(KINDS) and all(b["runs"] >= runs for b in study.bounds.values())
    ok &= print_bounds(study)
    stream, map_db = study_stream(study.spec, 0)
    expected = posterior_bounds(stream, map_db, args.lag, expected=True,
                                scenario=estimator_scenario(stream, study.spec.estimator_tables))["filter"].pos_rms_m
    conditional = study.bounds["filter"]["per_run"][0] if "filter" in study.bounds else float("nan")
    ok &= print_figure("bound_filter_expected_pos_rms_m", expected, "m")
    ok &= print_figure("bound_expected_vs_conditional_pct", 100.0 * (expected / conditional - 1.0), "%")
    missing = [n for n in args.estimators.split(",") if n not in complete or "efficiency" not in complete[n]]
    if missing:
        print(f"no efficiency for {', '.join(missing)}", file=sys.stderr)
    report_line(study, args.out)
    return 0 if ok and not missing else 1


if __name__ == "__main__":
    sys.exit(main())
