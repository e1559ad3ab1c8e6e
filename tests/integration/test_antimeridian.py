"""A track across the antimeridian: longitude is no physics, so the same run shifted east by
9 deg, from 170.95 E to 179.95 E (where it crosses 180 E four minutes in), must give the same
errors. The graph's longitudes come wrapped to [-180, 180) from ECEF, the EKF's and the
truth's unwrapped from the strapdown integration; the map spans 179.5..180.65 E."""

import numpy as np

from _paper import paper_text
from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.gravity.io import read_grid, write_grid
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate

ESTIMATORS = ("ekf", "fixed-lag", "pmf")


def _run(lon_deg):
    text = paper_text(1200.0).replace("heading_deg = 45.0", "heading_deg = 90.0")
    stream, map_db = simulate(parse_scenario(text.replace("lon_deg = 124.2", f"lon_deg = {lon_deg}"), "east.toml"),
                              seed=2)
    errors = {}
    for name in ESTIMATORS:
        solution = run_estimator(name, stream, map_db)
        assert solution.counters["gravity_outside_map"] == 0, name
        errors[name] = metrics.track_errors(solution.tracks[solution.primary], stream.truth).pos_m
    return stream, map_db, errors


def test_a_run_across_the_antimeridian_has_the_errors_of_the_same_run_away_from_it(tmp_path):
    _, _, away = _run(170.95)
    stream, map_db, across = _run(179.95)
    assert map_db.lon_deg[0] < 180.0 < map_db.lon_deg[-1]
    assert np.rad2deg(stream.truth.lon[0]) < 180.0 < np.rad2deg(stream.truth.lon[-1])
    for name in ESTIMATORS:       # measured: EKF and point-mass filter bit for bit, fixed-lag within 2e-7 m
        np.testing.assert_allclose(across[name], away[name], rtol=0.0, atol=1e-5, err_msg=name)
    write_grid(map_db, tmp_path / "map.nc")     # the map file of a study keeps its longitudes
    again = read_grid(tmp_path / "map.nc")
    assert again.identity == map_db.identity
    np.testing.assert_array_equal(again.lon_deg, map_db.lon_deg)
