"""Fixed-lag smoother: lag length versus accuracy and latency (issue 6), with the EKF as the
reference, on identical streams of ``paper-nav-grade``.

All lags share one study directory, so every lag sees the same streams (simulated once).
Writes ``experiments/results/fixed_lag_sweep.md`` and ``fixed_lag_sweep.png`` (``--quick``: in
``experiments/results/quick/``, leaving the committed results alone).

Usage::

    python experiments/fixed_lag_sweep.py            # lags 10-600 s, 5 runs of 60 min
    python experiments/fixed_lag_sweep.py --quick    # lags 10, 30, 60 s, 2 runs of 5 min
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
from _common import PAPER_SCENARIO, RESULTS, add_study_options, argument_parser, print_figure

from gravnav_fg.report.html import markdown_table, write_text_atomic
from gravnav_fg.study import run_study


def main(argv=None):
    parser = argument_parser(__doc__, "2 runs of 300 s, lags 10, 30 and 60 s", seed=77)
    add_study_options(parser, "fixed_lag_sweep", runs=5)
    parser.add_argument("--lags", type=float, nargs="+")
    parser.add_argument("--duration", type=float, default=3600.0)
    parser.add_argument("--out", type=Path, help="directory of fixed_lag_sweep.md and .png (default experiments/results, "
                                                 "with --quick experiments/results/quick)")
    args = parser.parse_args(argv)
    lags = args.lags or ([10.0, 30.0, 60.0] if args.quick else [10.0, 30.0, 60.0, 120.0, 300.0, 600.0])
    runs, duration = (2, 300.0) if args.quick else (args.runs, args.duration)
    rows, ok = [], True
    ekf = None
    for lag in lags:
        study = run_study(args.study_dir, "ekf,fixed-lag" if ekf is None else "fixed-lag", scenario=PAPER_SCENARIO,
                          runs=runs, seed=args.seed, lag_s=lag, duration_s=duration, reference=False,
                          workers=args.workers, progress=False)
        if study.failures or "fixed-lag" not in study.aggregate:
            ok = False
            continue
        ekf = ekf or study.aggregate.get("ekf")
        a = study.aggregate["fixed-lag"]
        rows.append([lag, a["pos_rms_m"], a.get("causal_pos_rms_m", float("nan")), a["nees_pos_inside"],
                     a["latency_p50_ms"], a["latency_p99_ms"], a["realtime_ratio"], a["peak_increase_mb"]])
        key = f"fixedlag_lag{lag:g}s"
        ok &= print_figure(f"{key}_pos_rms_m", a["pos_rms_m"], "m", ".1f")
        ok &= print_figure(f"{key}_causal_pos_rms_m", a.get("causal_pos_rms_m", float("nan")), "m", ".1f")
        ok &= print_figure(f"{key}_latency_p99_ms", a["latency_p99_ms"], "ms", ".2f")
        ok &= print_figure(f"{key}_realtime_ratio", a["realtime_ratio"], "x", ".1f")
    if not rows or ekf is None:
        print("could not measure the fixed-lag smoother", file=sys.stderr)
        return 1
    ok &= print_figure("ekf_pos_rms_m", ekf["pos_rms_m"], "m", ".1f")
    header = ["lag [s]", "pos RMS at lag [m]", "causal pos RMS [m]", "pos NEES inside", "latency p50 [ms]",
              "latency p99 [ms]", "x real time", "peak increase [MB]"]
    table = markdown_table(header, rows)
    text = (f"# Fixed-lag sweep\n\n{runs} runs of {duration:g} s of paper-nav-grade, seed {args.seed}; EKF on the "
            f"same streams: position RMS {ekf['pos_rms_m']:.1f} m.\n\n{table}\n")
    out = args.out or (RESULTS / "quick" if args.quick else RESULTS)  # --quick leaves the committed results alone
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(text, out / "fixed_lag_sweep.md")
    print(text)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    lag_s = [r[0] for r in rows]
    ax1.plot(lag_s, [r[1] for r in rows], "o-", label="fixed-lag, at the lag")
    ax1.plot(lag_s, [r[2] for r in rows], "s--", label="fixed-lag, causal")
    ax1.axhline(ekf["pos_rms_m"], color="k", lw=0.8, label="EKF")
    ax1.set_xscale("log")
    ax1.set_xlabel("lag [s]")
    ax1.set_ylabel("horizontal position RMS [m]")
    ax1.legend(fontsize=8)
    ax2.plot(lag_s, [r[4] for r in rows], "o-", label="median")
    ax2.plot(lag_s, [r[5] for r in rows], "s--", label="p99")
    ax2.set_xscale("log")
    ax2.set_xlabel("lag [s]")
    ax2.set_ylabel("update latency [ms]")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "fixed_lag_sweep.png", dpi=110)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
