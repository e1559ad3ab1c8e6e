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


def test_the_batch_with_the_map_error_field_is_consistent_on_the_survey():
    """10 seeded 40-min survey streams (the first line, its turns and part of the second, 2 km
    from it), batch smoother with ``model = "field"`` from the fixed-lag start: the position
    NEES of at least 90 % of the epochs inside the single-run 95 % band, and its average over
    the runs inside the 10-run band (chi-square(20) / 10: an estimator twice too confident in
    its variance would average about 4, outside [0.96, 3.42]) for at least 90 % of the epochs
    (measured: 94.4 % and 100 %, mean NEES 2.17; the along-track model 99.3 %, 100 %, 2.06)."""
    scenario = parse_scenario(with_duration(SCENARIO.read_text(), 2400.0, str(SCENARIO)), SCENARIO.name)
    nees = []
    for i in range(RUNS):
        stream, map_db = simulate(scenario, seed=run_seed(5, i))
        start = run_estimator("fixed-lag", stream, map_db)
        sol = run_estimator("batch", stream, map_db, config={"map_error": {"model": "field"}}, start=start)
        assert sol.meta["map_error_model"] == "field" and sol.meta["converged"]
        nees.append(metrics.track_errors(sol.tracks["smoothed"], stream.truth).nees_pos)
    nees = np.array(nees)
    nees = nees[:, np.isfinite(nees).all(axis=0)]
    assert nees.shape[1] > 200
    single = metrics.fraction_inside(nees.ravel(), metrics.chi2_band(2))
    averaged = metrics.fraction_inside(nees.mean(axis=0), metrics.chi2_band(2, runs=RUNS))
    assert single >= 0.9 and averaged >= 0.9, (single, averaged, float(nees.mean()))
