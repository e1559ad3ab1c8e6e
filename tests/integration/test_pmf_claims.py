"""The point-mass filter's claims over seeded runs, on the shipped map-matching scenario: it
captures an initial position error the EKFs do not, and so does the EKF it hands over to."""

from pathlib import Path

import numpy as np

from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.scenario import parse_scenario, with_duration, with_value
from gravnav_fg.simulation import simulate

SCENARIO = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "map-matching.toml"


def test_pmf_captures_a_4km_initial_error():
    """sigma0 = 4 km (truth and prior), 6 seeded 50-min streams: the point-mass filter
    converges (:func:`gravnav_fg.metrics.capture`: the last 30 min inside one map cell and its
    own 3-sigma ellipse) in at least 5 of 6 runs and in more runs than the equal-model EKF;
    the paper's EKF started from it (``pmf-ekf``) in at least 5 of 6 and in more than the
    same EKF from the prior (measured: pmf 6, pmf-ekf 6, ekf-full 2, ekf 1 of 6)."""
    text = with_value(with_duration(SCENARIO.read_text(), 3000.0, str(SCENARIO)), "uncertainty", "position_m", 4000.0)
    converged = {"pmf": 0, "ekf-full": 0, "pmf-ekf": 0, "ekf": 0}
    for seed in range(6):
        stream, map_db = simulate(parse_scenario(text, SCENARIO.name), seed=100 + seed)
        cell = metrics.map_cell_m(map_db, float(np.mean(stream.truth.lat)))
        for name in converged:
            sol = run_estimator(name, stream, map_db)
            cap = metrics.capture(metrics.track_errors(sol.tracks[sol.primary], stream.truth), cell, 1800.0)
            converged[name] += cap.converged
            print(seed, name, cap)
    assert converged["pmf"] >= 5 and converged["pmf"] > converged["ekf-full"], converged
    assert converged["pmf-ekf"] >= 5 and converged["pmf-ekf"] > converged["ekf"], converged
