"""A study on the console, for experiment scripts: its tables in Markdown and its headline
results as ``figure: NAME = VALUE UNIT`` lines."""

import math
import sys

from .. import metrics
from .html import markdown_table
from .tables import summary_tables


def print_figure(name, value, unit, fmt=".4g"):
    """Print ``figure: NAME = VALUE UNIT`` (``fmt`` formats the value); returns whether the
    value is finite, i.e. whether the figure was measured."""
    print(f"figure: {name} = {value:{fmt}} {unit}".rstrip(), flush=True)
    return math.isfinite(value)


def figure_key(name):
    """An estimator's name as experiment scripts spell it in ``figure:`` names (no hyphens)."""
    return name.replace("-", "")


def print_study(study, runs):
    """Print a study's summary tables (markdown) and its failed tasks, for experiment scripts.

    Returns (ok, complete): ``complete`` maps each estimator that finished all ``runs`` runs to
    its aggregate; ``ok`` is False when a task failed or an estimator is incomplete.
    """
    for title, header, rows in summary_tables(study.aggregate, study.bounds):
        print(f"\n{title}\n{markdown_table(header, rows)}")
    for f in study.failures:
        print(f"FAILED run {f['run']} {f['estimator']}: {f['error']}", file=sys.stderr)
    complete = {name: study.aggregate[name] for name in study.spec.estimators
                if name in study.aggregate and study.aggregate[name]["runs"] >= runs}
    return not study.failures and len(complete) == len(study.spec.estimators), complete


def print_bounds(study):
    """Print a study's bounds and efficiencies as ``figure:`` lines, for experiment scripts:
    ``bound_<kind>_pos_rms_m`` (kind filter, fixedlag, smoother) and per estimator
    ``<name>_efficiency`` with ``_ci_low`` and ``_ci_high`` (NaN below 3 runs). Returns
    whether every bound and efficiency was measured (False for a study without bounds)."""
    ok = bool(study.bounds)
    for kind, b in study.bounds.items():
        ok &= print_figure(f"bound_{figure_key(kind)}_pos_rms_m", b["pos_rms_m"], "m", ".1f")
    for name, agg in study.aggregate.items():
        if "efficiency" in agg:
            ok &= print_figure(f"{figure_key(name)}_efficiency", agg["efficiency"], "1", ".3f")
            for suffix in ("_ci_low", "_ci_high"):     # NaN below 3 runs: not a failure
                print_figure(f"{figure_key(name)}_efficiency{suffix}", agg[f"efficiency{suffix}"], "1", ".3f")
            print(f"  {name}: position RMS {agg['pos_rms_m']:.1f} m against the {agg['efficiency_bound']} bound "
                  f"{study.bounds[agg['efficiency_bound']]['pos_rms_m']:.1f} m")
    return ok


def print_pairs(study, smoothers, filters, paired_metrics=tuple(metrics.PAIRED_METRICS)):
    """Print the paired test of every smoother against every filter on each metric as
    ``figure: <smoother>_vs_<filter>[_vel|_att]_p_value = p 1`` (no suffix for position), with
    what it compared (:func:`print_pair`); pairs the study lacks are left out."""
    for metric in paired_metrics:
        suffix = "" if metric == "pos_rms_m" else f"_{metric.split('_')[0]}"
        for flt in filters:
            for smoother in smoothers:
                pair = metrics.find_pair(study.paired, smoother, flt, metric)
                if pair is not None:
                    print_pair(pair, f"{figure_key(smoother)}_vs_{figure_key(flt)}{suffix}_p_value")


def print_pair(pair, figure_name):
    """Print a paired test's p-value as ``figure: <figure_name> = p 1`` and what it compared."""
    print_figure(figure_name, pair["p_value"], "1")
    print(f"  {pair['metric']}: {pair['first']} minus {pair['second']}: {pair['test']} test over {pair['n']} "
          f"runs, median {pair['median_diff']:.4g} {metrics.PAIRED_METRICS[pair['metric']]} -> {pair['verdict']}")
