"""Map quality versus accuracy (issue 6): map resolution, map (production) error and
gravimeter noise, one factor at a time from ``paper-nav-grade``, for the EKF and the batch
smoother on identical streams.

Writes ``experiments/results/map_quality_sweep.md`` and ``map_quality_sweep.png`` (``--quick``: in
``experiments/results/quick/``, leaving the committed results alone).

Usage::

    python experiments/map_quality_sweep.py            # 5 runs of 60 min per setting
    python experiments/map_quality_sweep.py --quick    # 2 runs of 5 min, fewer settings
"""

import argparse
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gravnav_fg.study import run_study  # noqa: E402
from gravnav_fg.scenario import with_duration, with_value  # noqa: E402
from gravnav_fg.report.html import markdown_table, write_text_atomic  # noqa: E402

SCENARIO = ROOT / "data" / "scenarios" / "paper-nav-grade.toml"
RESULTS = ROOT / "experiments" / "results"
#: factor -> (TOML table, key, unit, full settings, quick settings)
FACTORS = {
    "map_resolution": ("map", "resolution_deg", "deg", [0.02, 0.05, 0.1, 0.2], [0.05, 0.1]),
    "map_error": ("map", "white_error_mgal", "mGal", [0.0, 1.0, 3.0, 6.0], [1.0, 6.0]),
    "gravimeter_noise": ("gravimeter", "white_mgal", "mGal", [1.0, 5.0, 10.0, 20.0], [5.0, 20.0]),
}
ESTIMATORS = ("ekf", "batch")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--duration", type=float, default=3600.0)
    parser.add_argument("--seed", type=int, default=99)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--study-dir", type=Path, default=Path(tempfile.gettempdir()) / "gravnav_map_quality")
    args = parser.parse_args(argv)
    runs, duration = (2, 300.0) if args.quick else (args.runs, args.duration)
    base = with_duration(SCENARIO.read_text(), duration, str(SCENARIO))
    args.study_dir.mkdir(parents=True, exist_ok=True)
    rows, curves, ok = [], {}, True
    for factor, (table, key, unit, full, quick) in FACTORS.items():
        for value in quick if args.quick else full:
            path = args.study_dir / f"{factor}_{value:g}.toml"
            path.write_text(with_value(base, table, key, value, str(SCENARIO)))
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
                print(f"figure: {name}_{factor}_{value:g}_pos_rms_m = {a['pos_rms_m']:.1f} m")
    if not rows:
        print("nothing could be measured", file=sys.stderr)
        return 1
    text = (f"# Map quality sweep\n\n{runs} runs of {duration:g} s of paper-nav-grade per setting (seed "
            f"{args.seed}); one factor changed at a time from the scenario's values.\n\n"
            + markdown_table(["factor", "value", "estimator", "pos RMS [m]", "pos RMS [cells]", "pos NEES inside"], rows)
            + "\n")
    out = RESULTS / "quick" if args.quick else RESULTS  # --quick leaves the committed results alone
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(text, out / "map_quality_sweep.md")
    print(text)
    fig, axes = plt.subplots(1, len(FACTORS), figsize=(4.2 * len(FACTORS), 3.6))
    for ax, (factor, (_, key, unit, _, _)) in zip(axes, FACTORS.items()):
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
