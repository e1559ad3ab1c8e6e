"""The smoothers' keyframe interval: what longer keyframes buy (study time, memory) and what
they cost (accuracy), paired on identical streams of ``paper-nav-grade``.

Runs the headline study (``experiments/ekf_vs_smoother.py``'s: every aided estimator, the
free-inertial reference and the bounds) once per keyframe interval (``[estimator.graph]
dt_kf_s``, nothing else changed), on the same seeded runs: the streams do not depend on the
interval, so every study simulates the same ones (checked: the stream hashes must agree). For
each interval it prints the study's wall time from simulation to report on all cores and the
largest peak resident set of its estimators' workers; for each smoother, its position and
velocity RMS over the runs against the first interval's, with a paired Wilcoxon test over the
runs (:func:`gravnav_fg.metrics.paired_test`). The estimators without keyframes (the EKFs, the
point-mass filter and its EKF handover, the free-inertial reference) must give the same
numbers at every interval (checked).

What else changes with the interval, as a user setting ``dt_kf_s`` gets it: the smoothers'
covariances and log innovations are recorded every ``covariance_stride`` keyframes (10: every
10 s at 1-s keyframes, every 50 s at 5-s), part of the time saved; the fixed-lag smoother
reports a keyframe's estimate ``floor(lag_s / dt_kf_s) - 1`` keyframes after it (59 s at 1 s,
55 s at 5 s); the bounds are evaluated on the keyframes.

Numba's kernels are compiled first (:func:`_common.compile_kernels`), so that no study pays for
it (not with ``--quick``, whose first study then includes it on a fresh checkout). A rerun in the
same ``--study-dir`` resumes its studies: their wall times are then not measured (``nan``, exit
1); give a new directory to measure them.

Writes ``keyframe_sweep.md`` to ``--out`` (default ``experiments/results``; ``--quick``:
``experiments/results/quick``).

Usage::

    python experiments/keyframe_sweep.py              # 1 and 5 s, 20 runs of 300 min (27 min on 2 cores)
    python experiments/keyframe_sweep.py --quick      # 2 runs of 10 min
    python experiments/keyframe_sweep.py --intervals 1 2 5 --runs 10
"""

import re
import sys
import time
from pathlib import Path

import numpy as np
from _common import (PAPER_SCENARIO, RESULTS, add_study_options, argument_parser, compile_kernels,
                     keyframes_config, print_figure)

from gravnav_fg import metrics
from gravnav_fg.errors import InputError
from gravnav_fg.estimators import AIDED
from gravnav_fg.report.console import figure_key
from gravnav_fg.report.html import markdown_table, write_text_atomic
from gravnav_fg.study import QUICK_DURATION_S, run_study

#: The estimators whose cost and accuracy depend on the keyframe interval.
SMOOTHERS = ("isam2", "fixed-lag", "batch", "pmf-isam2", "pmf-fixed-lag")


def keyframe_study(args, interval_s, runs, duration_s):
    """(study, wall s) of the headline study with keyframes every ``interval_s``."""
    directory = args.study_dir / f"keyframes_{interval_s:g}s" / ("quick" if args.quick else "full")
    directory.mkdir(parents=True, exist_ok=True)
    config = keyframes_config(interval_s, directory.parent)
    started = time.perf_counter()
    study = run_study(directory, estimators=args.estimators, scenario=PAPER_SCENARIO, runs=runs, seed=args.seed,
                      duration_s=duration_s, workers=args.workers, config=config, progress=not args.quick)
    return study, time.perf_counter() - started


def tag(interval_s):
    """A keyframe interval as figure names spell it: ``5s``, ``2p5s``."""
    return f"{interval_s:g}s".replace(".", "p")


def per_run(study, name, key):
    """{run: the run's ``key``} of estimator ``name``."""
    return {s["run"]: s[key] for s in study.summaries if s["estimator"] == name}


def main(argv=None):
    parser = argument_parser(__doc__, "2 runs of 10 min", seed=3)
    add_study_options(parser, "keyframe_sweep", runs=20, estimators=",".join(AIDED))
    parser.add_argument("--intervals", type=float, nargs="+", default=[1.0, 5.0],
                        help="keyframe intervals, s (the first is the reference; default 1 5)")
    parser.add_argument("--out", type=Path, help="directory of keyframe_sweep.md (default experiments/results, "
                                                 "with --quick experiments/results/quick)")
    args = parser.parse_args(argv)
    tags = [tag(interval) for interval in args.intervals]
    if len(args.intervals) < 2 or min(args.intervals) <= 0 or len(set(tags)) < len(tags) or \
            not all(re.fullmatch(r"[0-9p]+s", t) for t in tags):
        parser.error(f"--intervals: need two or more distinct positive intervals written as plain decimals, "
                     f"got {args.intervals}")
    try:
        return sweep(args)
    except InputError as exc:
        print(f"keyframe_sweep.py: {exc}", file=sys.stderr)
        return 2


def sweep(args):
    runs, duration = (2, QUICK_DURATION_S) if args.quick else (args.runs, None)
    if not args.quick:
        compile_kernels(args.seed)
    studies, ok = {}, True
    for interval in args.intervals:
        study, wall = keyframe_study(args, interval, runs, duration)
        if study.failures:
            print(f"keyframes {interval:g} s: failed tasks {study.failures}", file=sys.stderr)
            return 1
        tasks = study.spec.n_runs * (len(study.spec.estimators) + study.spec.bounds)
        if len(study.executed) < tasks:
            print(f"keyframes {interval:g} s: {tasks - len(study.executed)} of {tasks} tasks resumed from "
                  f"{study.spec.out}: the wall time is not measured")
            wall = float("nan")
        studies[interval] = study
        peak = max(a["peak_rss_mb"] for a in study.aggregate.values())
        ok &= print_figure(f"keyframes_{tag(interval)}_study_wall_s", wall, "s", ".1f")
        ok &= print_figure(f"keyframes_{tag(interval)}_worker_peak_rss_mb", peak, "MB", ".1f")
    first, reference = args.intervals[0], studies[args.intervals[0]]
    hashes = {interval: sorted(per_run(study, study.spec.estimators[0], "stream_sha256").items())
              for interval, study in studies.items()}
    if any(h != hashes[first] for h in hashes.values()):
        print("the studies' streams differ: no paired comparison", file=sys.stderr)
        return 1
    rows = []
    for name in [n for n in reference.spec.estimators if n in reference.aggregate]:
        for interval in args.intervals[1:]:
            study = studies[interval]
            row = [name, f"{interval:g} vs {first:g}"]
            for key in ("pos_rms_m", "vel_rms_m_s"):
                a, b = per_run(reference, name, key), per_run(study, name, key)
                common = sorted(set(a) & set(b))
                test = metrics.paired_test([b[r] for r in common], [a[r] for r in common])
                change = 100.0 * (study.aggregate[name][key] / reference.aggregate[name][key] - 1.0)
                verdict = ("identical" if all(a[r] == b[r] for r in common) else
                           test["verdict"].replace("first", f"{interval:g} s").replace("second", f"{first:g} s"))
                row += [reference.aggregate[name][key], study.aggregate[name][key], change, f"{test['p_value']:.2g}",
                        verdict]
                if name in SMOOTHERS:
                    ok &= print_figure(f"keyframes_{tag(interval)}_{figure_key(name)}_{key.split('_')[0]}_rms_change",
                                       change, "%", "+.2f")
            row += [reference.aggregate[name]["wall_s"], study.aggregate[name]["wall_s"],
                    reference.aggregate[name]["peak_rss_mb"], study.aggregate[name]["peak_rss_mb"]]
            rows.append(row)
    for row in rows:                     # the estimators without keyframes: the same numbers
        if row[0] not in SMOOTHERS and (row[2] != row[3] or row[7] != row[8]):
            print(f"{row[0]} changed with the smoothers' keyframes: {row}", file=sys.stderr)
            ok = False
    at = f"{first:g} s"
    header = ["estimator", "keyframes [s]", f"pos RMS, {at} [m]", "pos RMS [m]", "change [%]", "paired p", "verdict",
              f"vel RMS, {at} [m/s]", "vel RMS [m/s]", "change [%]", "paired p", "verdict", f"wall per run, {at} [s]",
              "wall per run [s]", f"peak RSS, {at} [MB]", "peak RSS [MB]"]
    minutes = reference.summaries[0]["duration_s"] / 60.0
    text = (f"# Keyframe interval sweep\n\n{runs} runs of {minutes:g} min of paper-nav-grade, "
            f"seed {args.seed}, the headline study at each interval; each pair of columns: the first interval's, "
            f"then the row's; paired p: Wilcoxon over the runs (sign test with fewer than "
            f"{metrics.WILCOXON_MIN_PAIRS} non-zero pairs).\n\n"
            + markdown_table(header, [[c if isinstance(c, str) else float(np.round(c, 4)) for c in row]
                                      for row in rows]) + "\n")
    out = args.out or (RESULTS / "quick" if args.quick else RESULTS)   # --quick leaves the committed results alone
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(text, out / "keyframe_sweep.md")
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
