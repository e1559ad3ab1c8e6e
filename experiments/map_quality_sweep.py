"""Map quality versus accuracy (issue 6): map resolution, map (production) error and
gravimeter noise, one factor at a time from ``paper-nav-grade``, for the EKF and the batch
smoother on identical streams.

Writes ``experiments/results/map_quality_sweep.md`` and ``map_quality_sweep.png`` (``--quick``: in
``experiments/results/quick/``, leaving the committed results alone).

Usage::

    python experiments/map_quality_sweep.py            # 5 runs of 60 min per setting
    python experiments/map_quality_sweep.py --quick    # 2 runs of 5 min, fewer settings
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
from _common import PAPER_SCENARIO, RESULTS, add_study_options, argument_parser, print_figure

from gravnav_fg.report.html import markdown_table, write_text_atomic
from gravnav_fg.scenario import with_duration, with_value
from gravnav_fg.study import run_study
#: factor -> (TOML table, key, unit, full settings, quick settings)
FACTORS = {
    "map_resolution": ("map", "resolution_deg", "deg", [0.02, 0.05, 0.1, 0.2], [0.05, 0.1]),
    "map_error": ("map", "white_error_mgal", "mGal", [0.0, 1.0, 3.0, 6.0], [1.0, 6.0]),
    "gravimeter_noise": ("gravimeter", "white_mgal", "mGal", [1.0, 5.0, 10.0, 20.0], [5.0, 20.0]),
}
ESTIMATORS = ("ekf", "batch")


def main(argv=None):
    parser = argument_parser(__doc__, "2 runs of 300 s, two values per factor", seed=99)
    add_study_options(parser, "map_quality", runs=5)
    parser.add_argument("--duration", type=float, default=3600.0)
    parser.add_argument("--factors", default=",".join(FACTORS), help=f"comma-separated subset of {', '.join(FACTORS)}")
    parser.add_argument("--out", type=Path, help="directory of map_quality_sweep.md and .png (default experiments/results, "
                                                 "with --quick experiments/results/quick)")
    args = parser.parse_args(argv)
    factors = {name: FACTORS[name] for name in args.factors.split(",") if name in FACTORS}
    if not factors:
        parser.error(f"--factors: none of {args.factors!r} is one of {', '.join(FACTORS)}")
    runs, duration = (2, 300.0) if args.quick else (args.runs, args.duration)
    base = with_duration(PAPER_SCENARIO.read_text(), duration, str(PAPER_SCENARIO))
    args.study_dir.mkdir(parents=True, exist_ok=True)
    rows, curves, ok = [], {}, True
    for factor, (table, key, unit, full, quick) in factors.items():
        for value in quick if args.quick else full:
            path = args.study_dir / f"{factor}_{value:g}.toml"
            path.write_text(with_value(base, table, key, value, str(PAPER_SCENARIO)))
            study = run_study(args.study_dir / f"{factor}_{value:g}", ESTIMATORS, scenario=path, runs=runs,
                              seed=args.seed, reference=False, workers=args.workers, progress=False)
            if study.failures:
                ok = False
            for name in ESTIMATORS:
                a = study.aggregate.get(name)
                if a is None:
                    ok = False
                    continue
                rows.append([factor, f"{value:g} {unit}", name, a["pos_rms_m"], a["pos_rms_cells"], a["nees_pos_inside"]])
                curves.setdefault((factor, name), []).append((value, a["pos_rms_m"]))
                ok &= print_figure(f"{name}_{factor}_{value:g}_pos_rms_m", a["pos_rms_m"], "m", ".1f")
    if not rows:
        print("nothing could be measured", file=sys.stderr)
        return 1
    text = (f"# Map quality sweep\n\n{runs} runs of {duration:g} s of paper-nav-grade per setting (seed "
            f"{args.seed}); one factor changed at a time from the scenario's values.\n\n"
            + markdown_table(["factor", "value", "estimator", "pos RMS [m]", "pos RMS [cells]", "pos NEES inside"], rows)
            + "\n")
    out = args.out or (RESULTS / "quick" if args.quick else RESULTS)  # --quick leaves the committed results alone
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(text, out / "map_quality_sweep.md")
    print(text)
    fig, axes = plt.subplots(1, len(factors), figsize=(4.2 * len(factors), 3.6), squeeze=False)
    for ax, (factor, (_, key, unit, _, _)) in zip(axes[0], factors.items()):
        for name in ESTIMATORS:
            pts = curves.get((factor, name), [])
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=name)
        ax.set_xlabel(f"{key} [{unit}]")
        ax.set_ylabel("horizontal position RMS [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "map_quality_sweep.png", dpi=110)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
