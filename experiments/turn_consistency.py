"""Consistency through turns: every estimator on the shipped lawnmower survey (issue 15).

Each 90-degree turn of ``data/scenarios/survey.toml`` rotates the accelerometer bias in the
navigation frame. The paper's ``ekf`` (and ``ekf-map``) fold that bias into the level prior and
cannot follow it; ``ekf-full`` carries the factor graph's model (gyro and accelerometer bias
random walks, map error), the same model as ``isam2``, ``fixed-lag`` and ``batch``. This
script runs :func:`gravnav_fg.study.run_study` on seeded survey streams (every estimator
reads the same stream file) and reports, per estimator, accuracy and the NEES of attitude,
velocity, position and (where the estimator has them) the gyro and accelerometer biases: the
fraction of epochs where the run-averaged NEES is inside the M-run 95 % chi-square band. No estimator models the gyro scale factor (100 ppm) and
misalignment (10 arcsec) of the scenario, which turn the 90-degree turns into heading and level
errors of ~0.5 arcmin each: the attitude NEES of every estimator includes them (with both set
to zero the ``ekf-full`` attitude NEES is inside its band, measured on 6 runs x 45 min).

Usage::

    python experiments/turn_consistency.py              # 10 runs x 180 min, every estimator
    python experiments/turn_consistency.py --quick      # 3 runs x 45 min (two turns)

Writes the study report to ``experiments/results/turn_consistency/`` (``--quick``:
``experiments/results/quick/turn_consistency/``) and prints ``figure: <name>_vel_nees_inside``,
``<name>_att_nees_inside``, ``<name>_pos_nees_inside``, ``<name>_gyro_bias_nees_inside`` and
``<name>_accel_bias_nees_inside`` (estimators with those states), ``<name>_vel_rms_m_s``,
``<name>_att_rms_deg_U`` and ``<name>_pos_rms_m`` for every estimator (``<name>`` without
hyphens: ekf, ekfmap, ekffull, isam2, fixedlag, batch), and the paired tests of ekf-full
against each smoother on velocity and heading RMS. Exits 1 when an estimator could not be
measured.
"""

import math
import sys

from _common import (RESULTS, SCENARIOS, add_study_options, argument_parser, parse, print_figure, report_line,
                     study_script)

from gravnav_fg.estimators import AIDED, REFERENCE
from gravnav_fg.report.console import figure_key, print_bounds, print_pairs

OUT = RESULTS / "turn_consistency"
OUT_QUICK = RESULTS / "quick" / "turn_consistency"
#: (aggregate key, figure suffix, unit, format) printed for every estimator.
FIGURES = (("nees_vel_inside", "vel_nees_inside", "fraction", ".3f"),
           ("nees_att_inside", "att_nees_inside", "fraction", ".3f"),
           ("nees_pos_inside", "pos_nees_inside", "fraction", ".3f"),
           ("nees_gyro_bias_inside", "gyro_bias_nees_inside", "fraction", ".3f"),
           ("nees_accel_bias_inside", "accel_bias_nees_inside", "fraction", ".3f"),
           ("vel_rms_m_s", "vel_rms_m_s", "m/s", ".4f"), ("att_rms_deg_U", "att_rms_deg_U", "deg", ".4f"),
           ("pos_rms_m", "pos_rms_m", "m", ".1f"))
#: Figures an estimator lacks when it has no such states (the paper's EKF: no accelerometer bias).
STATE_FIGURES = ("nees_gyro_bias_inside", "nees_accel_bias_inside")


def main(argv=None):
    parser = argument_parser(__doc__, "3 runs of 45 min", seed=2027)
    add_study_options(parser, "turn_consistency", runs=10, estimators=",".join(AIDED), out=OUT, out_quick=OUT_QUICK)
    args = parse(parser, argv, OUT, OUT_QUICK)
    study, ok, complete = study_script(args, SCENARIOS / "survey.toml", quick_duration_s=2700.0)
    for name, agg in complete.items():
        for key, suffix, unit, fmt in FIGURES:
            value = agg.get(key, float("nan"))
            if not math.isfinite(value) and (name == REFERENCE or key in STATE_FIGURES):   # no covariance or state
                continue
            ok &= print_figure(f"{figure_key(name)}_{suffix}", value, unit, fmt)
    print_pairs(study, ("isam2", "fixed-lag", "batch"), ("ekf-full",), ("vel_rms_m_s", "att_rms_deg_U"))
    ok &= print_bounds(study)
    report_line(study, args.out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
