"""The map-error field's consistency claim over seeded runs, on the shipped survey scenario."""

from pathlib import Path

import numpy as np

from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import simulate
from gravnav_fg.study.spec import run_seed

SCENARIO = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "survey.toml"
RUNS = 10


def test_the_smoothers_with_the_map_error_field_are_consistent_on_the_survey():
    """10 seeded 40-min survey streams (the first line, its turns and part of the second, 2 km
    from it), with ``model = "field"``: the fixed-lag smoother (nodes made and marginalized as
    it goes) and the batch smoother started from it. For each, the position NEES of at least
    90 % of the epochs inside the single-run 95 % band, and its average over the runs inside
    the 10-run band (chi-square(20) / 10: an estimator twice too confident in its variance
    would average about 4, outside [0.96, 3.42]) for at least 90 % of the epochs (measured:
    fixed-lag 100 % and 100 %, mean NEES 1.82; batch 94.9 % and 100 %, mean 2.17)."""
    scenario = parse_scenario(with_duration(SCENARIO.read_text(), 2400.0, str(SCENARIO)), SCENARIO.name)
    field = {"map_error": {"model": "field"}}
    nees = {"fixed-lag": [], "batch": []}
    for i in range(RUNS):
        stream, map_db = simulate(scenario, seed=run_seed(5, i))
        start = run_estimator("fixed-lag", stream, map_db, config=field)
        sol = run_estimator("batch", stream, map_db, config=field, start=start)
        assert sol.meta["map_error_model"] == start.meta["map_error_model"] == "field" and sol.meta["converged"]
        for name, s in (("fixed-lag", start), ("batch", sol)):
            nees[name].append(metrics.track_errors(s.tracks[s.primary], stream.truth).nees_pos)
    for name, values in nees.items():
        values = np.array(values)
        values = values[:, np.isfinite(values).all(axis=0)]
        assert values.shape[1] > 200
        single = metrics.fraction_inside(values.ravel(), metrics.chi2_band(2))
        averaged = metrics.fraction_inside(values.mean(axis=0), metrics.chi2_band(2, runs=RUNS))
        assert single >= 0.9 and averaged >= 0.9, (name, single, averaged, float(values.mean()))
