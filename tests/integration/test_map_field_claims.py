"""The map-error field's claims over seeded runs, on the shipped survey scenario: consistency,
and the position error against the along-track model's."""

from pathlib import Path

import numpy as np

from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import simulate
from gravnav_fg.study.spec import run_seed

SCENARIO = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "survey.toml"
RUNS = 10


def test_the_smoothers_with_the_map_error_field_are_consistent_and_beat_the_along_track_model():
    """10 seeded 40-min survey streams (the first line, its turns and part of the second, 2 km
    from it, which reads map errors correlated with the first line's), with ``model = "field"``:
    the fixed-lag smoother (nodes made and marginalized as it goes) and the batch smoother
    started from it.

    Consistency: for each, the position NEES of at least 90 % of the epochs inside the
    single-run 95 % band, and its average over the runs inside the 10-run band (chi-square(20)
    / 10: an estimator twice too confident in its variance would average about 4, outside
    [0.96, 3.42]) for at least 90 % of the epochs (measured: fixed-lag 100 % and 100 %, mean
    NEES 1.82; batch 94.9 % and 100 %, mean 2.17).

    Accuracy: the fixed-lag smoother's horizontal RMS over the 10 runs pooled is below the
    same smoother's with the along-track model (``model = "along-track"``, same sigma and
    length), the paired per-run test reported in the failure message. The gain is small
    (tying the second line to the first), so only its direction is asserted (measured: pooled
    138.95 m with the field, 140.14 m along-track; the field better in 9 of 10 runs, median
    difference -1.6 m, Wilcoxon signed-rank p = 0.027)."""
    scenario = parse_scenario(with_duration(SCENARIO.read_text(), 2400.0, str(SCENARIO)), SCENARIO.name)
    field, along = {"map_error": {"model": "field"}}, {"map_error": {"model": "along-track"}}
    nees = {"fixed-lag": [], "batch": []}
    horizontal = {"field": [], "along-track": []}
    for i in range(RUNS):
        stream, map_db = simulate(scenario, seed=run_seed(5, i))
        start = run_estimator("fixed-lag", stream, map_db, config=field)
        sol = run_estimator("batch", stream, map_db, config=field, start=start)
        other = run_estimator("fixed-lag", stream, map_db, config=along)
        assert sol.meta["map_error_model"] == start.meta["map_error_model"] == "field" and sol.meta["converged"]
        assert other.meta["map_error_model"] == "along-track"
        for name, s in (("fixed-lag", start), ("batch", sol)):
            nees[name].append(metrics.track_errors(s.tracks[s.primary], stream.truth).nees_pos)
        for name, s in (("field", start), ("along-track", other)):
            horizontal[name].append(metrics.track_errors(s.tracks[s.primary], stream.truth).horizontal_m)
    for name, values in nees.items():
        values = np.array(values)
        values = values[:, np.isfinite(values).all(axis=0)]
        assert values.shape[1] > 200
        single = metrics.fraction_inside(values.ravel(), metrics.chi2_band(2))
        averaged = metrics.fraction_inside(values.mean(axis=0), metrics.chi2_band(2, runs=RUNS))
        assert single >= 0.9 and averaged >= 0.9, (name, single, averaged, float(values.mean()))
    per_run = {name: [metrics.rms(h) for h in runs] for name, runs in horizontal.items()}
    pooled = {name: metrics.rms(np.concatenate(runs)) for name, runs in horizontal.items()}
    paired = metrics.paired_test(per_run["field"], per_run["along-track"])
    print(f"pooled horizontal RMS {pooled}; per run {per_run}; paired {paired}")   # shown with pytest -s
    assert pooled["field"] < pooled["along-track"], (pooled, per_run, paired)
