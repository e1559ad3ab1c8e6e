"""Headline comparison: the paper's EKF against the factor-graph smoother modes on identical
streams of the 300-min ``paper-nav-grade`` scenario (issue 6).

Estimators: ``ekf`` (the paper's 10 states, white V_g), ``ekf-map`` (the EKF with the
scenario's map-error state, 11 states), ``ekf-full`` (the EKF with the factor graph's model:
gyro and accelerometer bias random walks and the map error, 14 states), and the smoother modes
(which carry the same biases and map-error state, ``[estimator.map_error]``), so that the
smoothers are compared both with the paper's filter and with a filter of the same model.

Runs :func:`gravnav_fg.study.run_study` (Monte Carlo, paired tests, report) and copies the
report, summary, metrics and figures into ``experiments/results/ekf_vs_smoother/``
(``--quick``: ``experiments/results/ekf_vs_smoother_quick/``). The study
directory (streams, solutions; ~120 MB per 300-min run) goes to ``--study-dir``; re-running
resumes it.

Usage::

    python experiments/ekf_vs_smoother.py                 # 20 runs, 300 min, all estimators
    python experiments/ekf_vs_smoother.py --quick         # 3 runs of 10 min
    python experiments/ekf_vs_smoother.py --config k1.toml --out k1_report   # e.g. [estimator.graph] dt_kf_s = 1.0

The smoothers run at the scenario's 5-s keyframes (its ``[estimator.graph]`` table); a
configuration file with ``dt_kf_s = 1.0``, as above, runs them at the package default.

Prints per estimator ``figure: <estimator>_pos_rms_m``, velocity and attitude RMS, the NEES
fractions of each state group (biases where the estimator has them) and the cost, and the paired tests' p-values
``<smoother>_vs_<filter>[_vel|_att]_p_value`` (position, velocity, heading RMS); exits 1 when an
estimator could not be measured.
"""

import math
import sys

from _common import (PAPER_SCENARIO, RESULTS, add_study_options, argument_parser, parse, print_figure, report_line,
                     study_script)

from gravnav_fg.estimators import AIDED
from gravnav_fg.report.console import figure_key, print_bounds, print_pairs

OUT = RESULTS / "ekf_vs_smoother"
#: Where ``--quick`` writes (so that it leaves the full study's report alone).
OUT_QUICK = RESULTS / "ekf_vs_smoother_quick"


def main(argv=None):
    parser = argument_parser(__doc__, "3 runs of 10 min", seed=2026)
    add_study_options(parser, "ekf_vs_smoother", runs=20, estimators=",".join(AIDED), lag=True, out=OUT,
                      out_quick=OUT_QUICK, config=True)
    args = parse(parser, argv, OUT, OUT_QUICK)
    study, ok, complete = study_script(args, PAPER_SCENARIO)
    for name, agg in complete.items():
        for metric, unit, fmt in (("pos_rms_m", "m", ".1f"), ("pos_cep95_m", "m", ".1f"),
                                  ("vel_rms_m_s", "m/s", ".4f"), ("att_rms_deg_U", "deg", ".4f"),
                                  ("att_rms_deg_E", "deg", ".4f"), ("nees_pos_inside", "fraction", ".3f"),
                                  ("nees_vel_inside", "fraction", ".3f"), ("nees_att_inside", "fraction", ".3f"),
                                  ("nees_gyro_bias_inside", "fraction", ".3f"),
                                  ("nees_accel_bias_inside", "fraction", ".3f"),
                                  ("realtime_ratio", "x", ".1f"),
                                  ("wall_s", "s", ".2f"), ("peak_increase_mb", "MB", ".0f"),
                                  ("latency_p99_ms", "ms", ".2f")):
            if math.isfinite(agg[metric]):  # the free-inertial reference has no NEES or latency, ekf no accel bias
                print_figure(f"{figure_key(name)}_{metric}", agg[metric], unit, fmt)
    print_pairs(study, ("batch", "fixed-lag", "isam2"), ("ekf", "ekf-map", "ekf-full"))
    ok &= print_bounds(study)
    report_line(study, args.out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
