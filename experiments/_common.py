"""What every experiment script shares: the checkout on ``sys.path``, its paths, the common
command-line options, best-of timing, the smoothers' keyframe interval as a configuration
file, numba's kernels compiled before a measured study, and ``figure:`` lines.

Import it before the package: ``from _common import ROOT, argument_parser, ...`` (the
script's own directory is on ``sys.path``), so that a script runs from a checkout whether or
not the package is installed.
"""

import argparse
import functools
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from gravnav_fg.estimators import AIDED  # noqa: E402
from gravnav_fg.report.console import print_figure, print_study  # noqa: E402
from gravnav_fg.report.study import publish_report  # noqa: E402
from gravnav_fg.study import QUICK_DURATION_S, run_study  # noqa: E402

#: The shipped scenarios.
SCENARIOS = ROOT / "data" / "scenarios"
#: The paper scenario with navigation-grade sensors, the scripts' default.
PAPER_SCENARIO = SCENARIOS / "paper-nav-grade.toml"
#: Where the scripts' committed results live.
RESULTS = ROOT / "experiments" / "results"

__all__ = ["PAPER_SCENARIO", "RESULTS", "ROOT", "SCENARIOS", "add_study_options", "argument_parser", "best_time",
           "compile_kernels", "keyframes_config", "parse", "print_figure", "report_line", "study_script"]


@functools.cache
def compile_kernels(seed):
    """Have numba compile every kernel of a study into its cache (a one-run, 3-min study, once
    per process), so that the measured study's and workers' figures are those of an installed
    package: a fresh checkout's first study compiles them in its first tasks, where an EKF's
    worker then takes about 30 s more and starts at about 390 MB instead of 170 MB."""
    with tempfile.TemporaryDirectory() as directory:
        study = run_study(Path(directory) / "study", estimators=AIDED, scenario=PAPER_SCENARIO, runs=1, seed=seed,
                          duration_s=180.0, progress=False)
    if study.failures:
        raise RuntimeError(f"could not measure: the study that compiles the kernels failed: {study.failures}")


def keyframes_config(keyframe_s, directory):
    """A configuration file in ``directory`` giving the smoothers' keyframe interval
    ``keyframe_s`` (``[estimator.graph] dt_kf_s``), or None (the scenario's) if it is None."""
    if keyframe_s is None:
        return None
    config = Path(directory) / "keyframes.toml"
    config.write_text(f"[estimator.graph]\ndt_kf_s = {float(keyframe_s)!r}\n")
    return config


def argument_parser(doc, quick_help, seed=None):
    """A script's parser: its docstring's first line as description, ``--quick`` (help
    ``quick_help``) and, with ``seed``, ``--seed`` defaulting to it."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=quick_help)
    if seed is not None:
        parser.add_argument("--seed", type=int, default=seed)
    return parser


def add_study_options(parser, name, runs, estimators=None, lag=False, out=None, out_quick=None, config=False):
    """The options of a Monte Carlo study script: ``--runs`` (default ``runs``), ``--workers``,
    ``--study-dir`` (default ``<tmp>/gravnav_<name>``), and where given ``--estimators``
    (default ``estimators``), ``--lag`` (s), ``--config`` (an estimator configuration file for
    every run, as ``gravnav compare --config``) and ``--out`` (default ``out``, with
    ``--quick`` ``out_quick``; the parsed ``out`` is resolved to one of them when not given)."""
    parser.add_argument("--runs", type=int, default=runs)
    parser.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    parser.add_argument("--study-dir", type=Path, default=Path(tempfile.gettempdir()) / f"gravnav_{name}",
                        help="where the study's streams and results are kept (a rerun resumes there)")
    if estimators is not None:
        parser.add_argument("--estimators", default=estimators)
    if lag:
        parser.add_argument("--lag", type=float, default=60.0, help="fixed-lag window (s)")
    if config:
        parser.add_argument("--config", type=Path, help="estimator configuration: a TOML file of [estimator.*] "
                                                        "tables laid over the scenario's, for every run and bound "
                                                        "(e.g. [estimator.graph] dt_kf_s = 1.0; --lag overrides "
                                                        "its lag_s)")
    if out is not None:
        parser.add_argument("--out", type=Path, help=f"report directory (default {out.relative_to(ROOT)}, "
                                                     f"with --quick {out_quick.relative_to(ROOT)})")
    return parser


def parse(parser, argv, out=None, out_quick=None):
    """Parse ``argv``; with ``out``, an unset ``--out`` becomes ``out`` (``out_quick`` with ``--quick``)."""
    args = parser.parse_args(argv)
    if out is not None and args.out is None:
        args.out = out_quick if args.quick else out
    return args


def best_time(fn, repeat):
    """(shortest wall time in s of ``repeat`` calls of ``fn``, the last call's result)."""
    times, result = [], None
    for _ in range(repeat):
        started = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - started)
    return min(times), result


def study_script(args, scenario, quick_runs=3, quick_duration_s=QUICK_DURATION_S, **options):
    """A Monte Carlo script's study: run (or resume) it in ``args.study_dir`` / ``quick`` or
    ``full`` (``args.runs`` runs of ``scenario``, seed ``args.seed``; with ``--quick``
    ``quick_runs`` of ``quick_duration_s``), publish its report to ``args.out`` and print its
    tables. ``options`` go to :func:`gravnav_fg.study.run_study` (``estimators`` defaults
    to ``args.estimators``, ``lag_s`` to ``args.lag``, ``config`` to ``args.config`` where the
    script has them).

    Returns (study, ok, complete) as :func:`gravnav_fg.report.console.print_study`; print
    :func:`report_line` last.
    """
    runs = quick_runs if args.quick else args.runs
    study_dir = args.study_dir / ("quick" if args.quick else "full")
    for option, name in (("estimators", "estimators"), ("lag_s", "lag"), ("config", "config")):
        if hasattr(args, name):
            options.setdefault(option, getattr(args, name))
    study = run_study(study_dir, scenario=scenario, runs=runs, seed=args.seed,
                      duration_s=quick_duration_s if args.quick else None, workers=args.workers, **options)
    publish_report(study_dir, args.out)
    ok, complete = print_study(study, runs)
    return study, ok, complete


def report_line(study, out):
    """The line naming the report a study script wrote (CI reads it) and its study directory."""
    print(f"report: {out / 'report.html'} (study directory {study.spec.out})")
