"""The paper's EKF on simulated streams: closure, consistency, and the gain over free inertial."""

import numpy as np

from gravnav_fg import metrics
from gravnav_fg.ekf.filter import EkfConfig, run_ekf
from gravnav_fg.free_inertial import run_free_inertial
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.trajectory import generate_truth

from _paper import paper_scenario as _scenario


def test_error_free_sensors_and_exact_map_stay_on_truth():
    scenario = _scenario(18000.0, error_free=True)
    truth = generate_truth(scenario)
    _, map_db = build_field_and_map(scenario, truth)

    def exact_field(lat, lon):
        return map_db.anomaly(lat, lon, method="bilinear")[0]

    stream, _ = simulate(scenario, seed=3, field_and_map=(exact_field, map_db), truth=truth)
    sol = run_ekf(stream, map_db, EkfConfig(gravity_interval_s=1.0))
    err = metrics.track_errors(sol.tracks["filtered"], stream.truth)
    assert err.horizontal_m.max() < 10.0
    # Noise-free innovations are zero up to the mechanization's numerical error.
    gz = sol.innovations["gravity"].z[:, 0]
    assert abs(gz.mean()) < 1e-3 * 1e-5 and np.abs(gz).max() < 0.05e-5      # mGal-level
    lz = sol.innovations["log"].z
    assert np.all(np.abs(lz.mean(axis=0)) < 1e-5) and np.abs(lz).max() < 1e-4
    assert sol.counters["gravity_outside_map"] == 0


def test_ekf_beats_free_inertial_after_300_min():
    scenario = _scenario(18000.0)
    stream, map_db = simulate(scenario, seed=11)
    ekf = metrics.track_errors(run_ekf(stream, map_db).tracks["filtered"], stream.truth)
    free = metrics.track_errors(run_free_inertial(stream).tracks["free"], stream.truth)
    assert ekf.horizontal_m[-1] < 0.1 * free.horizontal_m[-1]
    assert ekf.horizontal_m.max() < 2000.0


def test_monte_carlo_consistency():
    """Run-averaged position NEES and NIS inside their 95 % bands for most epochs (10 runs)."""
    scenario = _scenario(1800.0)
    truth = generate_truth(scenario)
    fm = build_field_and_map(scenario, truth)
    nees, nis_g, nis_l = [], [], []
    for seed in range(10):
        stream, map_db = simulate(scenario, seed=100 + seed, field_and_map=fm, truth=truth)
        sol = run_ekf(stream, map_db)
        nees.append(metrics.track_errors(sol.tracks["filtered"], stream.truth).nees_pos)
        nis_g.append(metrics.nis(sol.innovations["gravity"]))
        nis_l.append(metrics.nis(sol.innovations["log"]))
    runs = len(nees)
    inside_nees = metrics.fraction_inside(np.mean(nees, axis=0), metrics.chi2_band(2, runs))
    inside_grav = metrics.fraction_inside(np.mean(nis_g, axis=0), metrics.chi2_band(1, runs))
    inside_log = metrics.fraction_inside(np.mean(nis_l, axis=0), metrics.chi2_band(2, runs))
    print(f"fraction inside 95 % band: NEES {inside_nees:.2f}, gravity NIS {inside_grav:.2f}, log NIS {inside_log:.2f}")
    assert inside_nees > 0.6
    assert inside_grav > 0.6
    assert inside_log > 0.8


def test_gating_counts_outliers():
    scenario = _scenario(600.0)
    stream, map_db = simulate(scenario, seed=5)
    used = np.isclose(np.mod(stream.grav_t, 60.0), 0.0)   # the samples the 60-s decimation uses
    stream.grav_g[used] += 500e-5                          # 500 mGal outliers
    sol = run_ekf(stream, map_db)
    assert sol.counters["gravity_rejected"] == used.sum() == 10
    assert not np.any(sol.innovations["gravity"].accepted[np.abs(sol.innovations["gravity"].z[:, 0]) > 200e-5])


def test_leaving_the_map_is_counted_not_fatal():
    scenario = _scenario(600.0)
    truth = generate_truth(scenario)
    field, map_db = build_field_and_map(scenario, truth)
    stream, _ = simulate(scenario, seed=6, field_and_map=(field, map_db), truth=truth)
    from gravnav_fg.gravity.mapdb import MapDatabase
    lat = map_db.lat_deg
    keep = lat <= np.rad2deg(truth.lat[30000])       # the map ends halfway along the track
    small = MapDatabase(lat[keep], map_db.lon_deg, map_db.values_mgal[keep])
    sol = run_ekf(stream, small, EkfConfig(gravity_interval_s=1.0))
    assert sol.counters["gravity_outside_map"] > 100
    assert np.all(np.isfinite(sol.tracks["filtered"].lat))


def test_map_error_state_of_vanishing_sigma_is_the_paper_filter():
    """The 11-state EKF (map-error state) with a map-error sigma of 1e-6 mGal is the paper's
    10-state filter: same track to the millimetre, the extra state's 1-sigma stays at it;
    ``ekf-map`` without a map-error model is refused with the key named."""
    import pytest
    from dataclasses import replace
    from gravnav_fg.errors import ScenarioError
    from gravnav_fg.estimators import run_estimator
    from gravnav_fg.ekf.filter import ekf_config_from_scenario

    tiny = "\n[estimator.map_error]\nsigma_mgal = 1e-6\nlength_km = 3.0\n"
    scenario = _scenario(1200.0, map_error=False, extra=tiny)
    stream, map_db = simulate(scenario, seed=5)
    paper = run_ekf(stream, map_db, ekf_config_from_scenario(scenario))
    eleven = run_ekf(stream, map_db, replace(ekf_config_from_scenario(scenario), map_error_state=True))
    a, b = paper.tracks["filtered"], eleven.tracks["filtered"]
    d_m = np.hypot(a.lat - b.lat, (a.lon - b.lon) * np.cos(a.lat)) * 6.4e6
    assert d_m.max() < 1e-3 and a.extra["sigma_state"].shape[1] == 10 and b.extra["sigma_state"].shape[1] == 11
    assert np.all(b.extra["sigma_state"][:, 10] <= 1.0001e-6 * 1e-5)
    assert eleven.estimator == "ekf-map" and paper.estimator == "ekf"
    stream.scenario_text = _scenario(60.0, map_error=False).text
    with pytest.raises(ScenarioError, match=r"estimator\.map_error\.sigma_mgal"):
        run_estimator("ekf-map", stream, map_db)

