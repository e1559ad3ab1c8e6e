"""The map's error as a field against the along-track model: a survey with revisits, a straight track.

    python experiments/map_error_field.py [--runs 10] [--straight-runs 3] [--survey-minutes 180]
        [--straight-minutes 60] [--seed 31] [--workers N] [--out DIR] [--quick]

Survey (``data/scenarios/survey.toml``: four 15-km lines 2 km apart and two tie lines crossing
them, 180 min): for each seeded run, the fixed-lag smoother with the along-track map-error
model and with the spatial field (:mod:`gravnav_fg.gravity.error_field`, nodes made and
marginalized as it goes, :mod:`gravnav_fg.graph.field_nodes`), the batch smoother with either
model, both started from the same along-track fixed-lag solution, and the equal-model filter
``ekf-full`` (which can only carry the along-track model: the filter side's best practical
approximation). All carry the same
states and noise but the map-error model, and the same budget: the map's error measured
over the area the track covers against the true field (``gravnav map error-budget``), sigma and
e-folding length, so that only the model's structure differs (revisits tied or not). Per run:
horizontal position RMS, the fraction of epochs whose position NEES is inside the single-run
95 % chi-square(2) band and its mean; and, from the field run, the map's RMS error (map minus
truth) over the map cells the track crosses, before and after the correction
(:func:`gravnav_fg.gravity.correction.corrected_map`); and the smoothing bound under either
model (the whole-run graph's marginals at the truth,
:func:`gravnav_fg.graph.bound.smoothing_bound_from_graph`: its position RMS, the least a
smoother carrying that model can reach), which says how much tying the revisits can gain.

Straight track (``paper-nav-grade``, 60 min, nothing revisited): both batch models and both
fixed-lag models on the same streams, and the largest RMS difference of their horizontal
positions over the runs.

Figures: ``survey_alongtrack_pos_rms_m``, ``survey_spatial_pos_rms_m`` (the batch),
``survey_fixedlag_alongtrack_pos_rms_m``, ``survey_fixedlag_spatial_pos_rms_m``,
``survey_ekffull_pos_rms_m`` (means over the runs), ``survey_smoothing_bound_alongtrack_m``,
``survey_smoothing_bound_spatial_m`` (the bounds' position RMS, means over the runs),
``survey_<label>_nees_inside`` for the
four smoother runs (fraction of epochs inside the band, pooled),
``survey_spatial_minus_alongtrack_p`` and ``survey_fixedlag_spatial_minus_alongtrack_p``
(two-sided paired tests of the per-run RMS, :func:`gravnav_fg.metrics.paired_test`),
``map_rms_before_mgal``, ``map_rms_after_mgal``
(means over the runs), ``straight_spatial_vs_alongtrack_m`` and
``straight_fixedlag_spatial_vs_alongtrack_m``. Writes ``map_error_field.md``
and ``map_error_field.png`` (per-run RMS of the two models; map error before and after) to
``--out``. ``--quick``: 2 survey runs of 90 min, 1 straight run of 30 min. Exits 1 if a run
could not be measured.
"""

import concurrent.futures as cf
import multiprocessing
import sys
from pathlib import Path

import numpy as np
from _common import PAPER_SCENARIO, RESULTS, SCENARIOS, argument_parser, print_figure

from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.graph.bound import smoothing_bound_from_graph
from gravnav_fg.gravity import budget, correction
from gravnav_fg.report.html import markdown_table, write_text_atomic
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.start import estimator_scenario
from gravnav_fg.study.spec import run_seed
from gravnav_fg.trajectory import generate_truth

SURVEY = SCENARIOS / "survey.toml"
#: The survey's runs: fixed-lag and batch with either model, and the equal-model filter.
SURVEY_LABELS = ("fixedlag_alongtrack", "fixedlag_spatial", "alongtrack", "spatial", "ekffull")
OUT = RESULTS / "map_error_field"
OUT_QUICK = RESULTS / "map_error_field_quick"


def area_budget(text, source):
    """The map's budget over the area its track covers, as ``[estimator.map_error]`` keys (the
    along-track model's and the field's tables differ only in ``model``)."""
    scenario = parse_scenario(text, source)
    truth = generate_truth(scenario)
    field, map_db = build_field_and_map(scenario, truth)
    area = budget.scenario_budgets(scenario, truth, field, map_db)[1]
    return budget.budget_table(area, "field", map_db.identity)


def _tables(table, model):
    return {"map_error": {**table, "model": model}}


def position_metrics(solution, stream):
    """(horizontal RMS (m), NEES values at the epochs with a covariance, horizontal errors (K, 2))."""
    errors = metrics.track_errors(solution.tracks[solution.primary], stream.truth)
    values = errors.nees_pos[np.isfinite(errors.nees_pos)]
    return float(metrics.rms(errors.horizontal_m)), values, errors.pos_m


def survey_run(text, source, table, seed):
    """One survey run: per model its position metrics, and the map's RMS before and after."""
    stream, map_db = simulate(parse_scenario(text, source), seed=seed)
    start = run_estimator("fixed-lag", stream, map_db, config=_tables(table, "along-track"))
    out = {}
    for label, name, model in (("fixedlag_alongtrack", "fixed-lag", "along-track"),
                               ("fixedlag_spatial", "fixed-lag", "field"), ("alongtrack", "batch", "along-track"),
                               ("spatial", "batch", "field"), ("ekffull", "ekf-full", "along-track")):
        sol = start if label == "fixedlag_alongtrack" else run_estimator(
            name, stream, map_db, config=_tables(table, model), start=start if name == "batch" else None)
        rms, nees, _ = position_metrics(sol, stream)
        out[label] = {"pos_rms_m": rms, "nees": nees, "wall_s": sol.wall_time_s,
                      "converged": sol.meta.get("converged", True)}
        if label == "spatial":
            field, _ = build_field_and_map(parse_scenario(text, source), stream.truth)
            corrected, _ = correction.corrected_map(map_db, sol)
            lat, lon = correction.surveyed_points(stream.truth, map_db)
            out["map_rms_before_mgal"] = correction.map_rms(map_db, field, lat, lon)
            out["map_rms_after_mgal"] = correction.map_rms(corrected, field, lat, lon)
            out["nodes"] = sol.meta["map_error_field"]["nodes"]
    for model, key in (("along-track", "bound_alongtrack_m"), ("field", "bound_spatial_m")):
        bound = smoothing_bound_from_graph(stream, map_db, scenario=estimator_scenario(stream, _tables(table, model)))
        out[key] = float(np.sqrt(np.mean(np.trace(bound.pos_cov_m2, axis1=1, axis2=2))))
    return out


def straight_run(text, source, table, seed):
    """The models' difference on a straight track: RMS of the horizontal position difference
    (m) of the two batch models and of the two fixed-lag models."""
    stream, map_db = simulate(parse_scenario(text, source), seed=seed)
    start = run_estimator("fixed-lag", stream, map_db, config=_tables(table, "along-track"))
    online = run_estimator("fixed-lag", stream, map_db, config=_tables(table, "field"))
    batch = [run_estimator("batch", stream, map_db, config=_tables(table, model), start=start)
             for model in ("along-track", "field")]
    out = []
    for a, b in ((batch[0], batch[1]), (start, online)):
        positions = [position_metrics(sol, stream)[2] for sol in (a, b)]
        out.append(float(metrics.rms(np.hypot(*(positions[0] - positions[1]).T))))
    return out


def write_outputs(out, runs, table, straight):
    """map_error_field.md and .png."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [[str(i), *(f"{r[label]['pos_rms_m']:.1f}" for label in SURVEY_LABELS),
             f"{r['bound_alongtrack_m']:.1f}", f"{r['bound_spatial_m']:.1f}",
             f"{r['map_rms_before_mgal']:.2f}", f"{r['map_rms_after_mgal']:.2f}"] for i, r in enumerate(runs)]
    md = ["# The map's error as a field against the along-track model", "",
          f"Survey scenario, {len(runs)} runs; budget (both models) {table['sigma_mgal']} mGal, "
          f"e-folding {table['length_km']} km, nodes every {table['node_spacing_km']} km "
          f"(map {table['map_identity']}). Position RMS and the smoothing bounds' position RMS in m, "
          f"map RMS in mGal over the surveyed cells.", "",
          markdown_table(["run", "fixed-lag along-track", "fixed-lag field", "batch along-track", "batch field",
                          "ekf-full", "bound along-track", "bound field", "map before", "map after"], rows),
          "", f"Straight track: RMS difference of the two models' positions per run (m), batch: "
              f"{', '.join(f'{d:.2f}' for d in straight[:, 0])}; fixed-lag: "
              f"{', '.join(f'{d:.2f}' for d in straight[:, 1])}", ""]
    write_text_atomic("\n".join(md), out / "map_error_field.md")
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2))
    lim = [np.inf, 0.0]
    for prefix, name in (("", "batch"), ("fixedlag_", "fixed-lag")):
        along = [r[f"{prefix}alongtrack"]["pos_rms_m"] for r in runs]
        spatial = [r[f"{prefix}spatial"]["pos_rms_m"] for r in runs]
        a.scatter(along, spatial, label=name)
        lim = [min(lim[0], 0.9 * min(along + spatial)), max(lim[1], 1.1 * max(along + spatial))]
    a.plot(lim, lim, "k:", lw=1)
    a.legend()
    a.set(xlabel="along-track model: position RMS (m)", ylabel="field model: position RMS (m)",
          title="Survey, per run")
    idx = np.arange(len(runs))
    b.bar(idx - 0.2, [r["map_rms_before_mgal"] for r in runs], 0.4, label="map")
    b.bar(idx + 0.2, [r["map_rms_after_mgal"] for r in runs], 0.4, label="corrected map")
    b.set(xlabel="run", ylabel="RMS of map minus truth (mGal)", title="Over the surveyed map cells")
    b.legend()
    fig.tight_layout()
    tmp = out / ".map_error_field.png.tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out / "map_error_field.png")


def main(argv=None):
    parser = argument_parser(__doc__, "2 survey runs of 90 min, 1 straight run of 30 min", seed=31)
    parser.add_argument("--runs", type=int, help="survey runs (default 10, --quick 2)")
    parser.add_argument("--straight-runs", type=int, help="straight-track runs (default 3, --quick 1)")
    parser.add_argument("--survey-minutes", type=float, help="cut the survey (default 180, --quick 90)")
    parser.add_argument("--straight-minutes", type=float, help="straight track (default 60, --quick 30)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--out", type=Path, help=f"report directory (default {OUT.relative_to(OUT.parents[2])})")
    args = parser.parse_args(argv)
    defaults = dict(zip(("runs", "straight_runs", "survey_minutes", "straight_minutes"),
                        (2, 1, 90.0, 30.0) if args.quick else (10, 3, 180.0, 60.0)))
    runs, straight_runs, survey_minutes, straight_minutes = (
        getattr(args, key) if getattr(args, key) is not None else value for key, value in defaults.items())
    survey_text = with_duration(SURVEY.read_text(), survey_minutes * 60.0)
    straight_text = with_duration(PAPER_SCENARIO.read_text(), straight_minutes * 60.0)
    out = args.out or (OUT_QUICK if args.quick else OUT)
    survey_table = area_budget(survey_text, str(SURVEY))
    straight_table = area_budget(straight_text, str(PAPER_SCENARIO))
    print(f"budget over the survey's area: {survey_table}\nover the straight track's: {straight_table}", flush=True)
    if not all(np.isfinite([t["sigma_mgal"], t["length_km"]]).all() for t in (survey_table, straight_table)):
        print("could not measure the map's error budget over the track's area", file=sys.stderr)
        return 1
    # spawned workers: the budget's numba kernels have started OpenMP, which forked children must not inherit
    with cf.ProcessPoolExecutor(max_workers=args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        survey = [pool.submit(survey_run, survey_text, str(SURVEY), survey_table, run_seed(args.seed, i))
                  for i in range(runs)]
        straight = [pool.submit(straight_run, straight_text, str(PAPER_SCENARIO), straight_table,
                                run_seed(args.seed, i)) for i in range(straight_runs)]
        results = []
        for i, future in enumerate(survey):
            r = future.result()
            results.append(r)
            print(f"survey run {i}: position RMS " + ", ".join(
                f"{label} {r[label]['pos_rms_m']:.1f} m ({r[label]['wall_s']:.0f} s)" for label in SURVEY_LABELS)
                  + f"; smoothing bound along-track {r['bound_alongtrack_m']:.1f} m, field "
                  f"{r['bound_spatial_m']:.1f} m; map {r['map_rms_before_mgal']:.2f} -> "
                  f"{r['map_rms_after_mgal']:.2f} mGal ({r['nodes']} nodes)", flush=True)
        differences = np.array([future.result() for future in straight])
    for i, (d, d_online) in enumerate(differences):
        print(f"straight run {i}: RMS difference of the two models' positions: batch {d:.2f} m, fixed-lag "
              f"{d_online:.2f} m")
    band = metrics.chi2_band(2)
    ok = True
    for label in SURVEY_LABELS:
        ok &= print_figure(f"survey_{label}_pos_rms_m", np.mean([r[label]["pos_rms_m"] for r in results]), "m", ".1f")
    for key, name in (("bound_alongtrack_m", "alongtrack"), ("bound_spatial_m", "spatial")):
        ok &= print_figure(f"survey_smoothing_bound_{name}_m", np.mean([r[key] for r in results]), "m", ".1f")
    for label in SURVEY_LABELS[:-1]:
        pooled = np.concatenate([r[label]["nees"] for r in results])
        print(f"{label}: position NEES mean {pooled.mean():.2f} (band of one run {band[0]:.3f}..{band[1]:.2f})")
        ok &= print_figure(f"survey_{label}_nees_inside", metrics.fraction_inside(pooled, band), "", ".3f")
    for prefix, name in (("", "batch"), ("fixedlag_", "fixed-lag")):
        test = metrics.paired_test([r[f"{prefix}spatial"]["pos_rms_m"] for r in results],
                                   [r[f"{prefix}alongtrack"]["pos_rms_m"] for r in results])
        print(f"{name}, field minus along-track position RMS: median {test['median_diff']:+.2f} m, field better "
              f"in {test['first_wins']} of {test['n']} runs, {test['test']} test: {test['verdict']}")
        ok &= print_figure(f"survey_{prefix}spatial_minus_alongtrack_p", test["p_value"], "", ".4f")
    ok &= print_figure("map_rms_before_mgal", np.mean([r["map_rms_before_mgal"] for r in results]), "mGal", ".2f")
    ok &= print_figure("map_rms_after_mgal", np.mean([r["map_rms_after_mgal"] for r in results]), "mGal", ".2f")
    ok &= print_figure("straight_spatial_vs_alongtrack_m", differences[:, 0].max(), "m", ".2f")
    ok &= print_figure("straight_fixedlag_spatial_vs_alongtrack_m", differences[:, 1].max(), "m", ".2f")
    print(f"({runs} survey runs of {survey_minutes:g} min, {straight_runs} straight run(s) of {straight_minutes:g} min"
          + (", --quick)" if args.quick else ")"))
    write_outputs(out, results, survey_table, differences)
    print(f"wrote {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
