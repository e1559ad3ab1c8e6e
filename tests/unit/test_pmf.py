"""The point-mass filter: the Kalman solution on a linear field, its grid checks, mass bookkeeping
and a run on a stream."""

from pathlib import Path

import numpy as np
import pytest

from gravnav_fg import earth, metrics
from gravnav_fg.errors import ScenarioError
from gravnav_fg.estimators import run_estimator
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.measurements import GravityModel, gravity_residual, gravity_sample_mask
from gravnav_fg.pmf import (OffsetGrid, PmfConfig, gaussian_mass, gravity_log_likelihood, initial_grid, moments,
                            predict, regrid, secondary_mass, start_track)
from gravnav_fg.scenario import parse_scenario, with_duration, with_value
from gravnav_fg.simulation import simulate

from _paper import paper_text

MAP_MATCHING = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "map-matching.toml"
LAT, LON, H, V_E, V_N = np.deg2rad(31.0), np.deg2rad(125.0), -5.0, 12.0, 15.0


def _linear_map():
    """A map linear in latitude and longitude (about 9 and 5 mGal per km): bilinear lookup
    and the nine-point gradient are exact on it."""
    lat = np.arange(30.5, 31.5001, 0.01)
    lon = np.arange(124.5, 125.5001, 0.01)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    return MapDatabase(lat, lon, 12.0 + 1000.0 * (la - 31.0) - 450.0 * (lo - 125.0))


def _residual_and_h(map_db, g_meas):
    """Z_g at zero offset and dZ_g / d(east, north) in 1/s^2 from the EKF's H_g (paper Eq. (5))."""
    z, jac, _ = gravity_residual(map_db, LAT, LON, H, V_E, V_N, g_meas)
    r_m, r_n = earth.radii(LAT)
    return float(z), np.array([jac[3] / ((r_n + H) * np.cos(LAT)), jac[2] / (r_m + H)])


def test_linear_field_and_gaussian_prior_give_the_kalman_solution():
    """Update, predict, update on a linear field: the grid's mean and covariance match the
    Kalman filter's (the measurement is linear in the offset) within 1 % of a sigma and 2 % of
    the variance; the grid's cells are a fifth of the prior sigma."""
    map_db, sigma_r = _linear_map(), 2.0 * earth.MGAL
    p0 = np.array([[400.0**2, 0.3 * 400 * 250], [0.3 * 400 * 250, 250.0**2]])
    q = np.array([[150.0**2, 0.0], [0.0, 90.0**2]])
    grid = OffsetGrid(np.zeros(2), 80.0, 201)
    mass, mean, cov = gaussian_mass(grid, np.zeros(2), p0), np.zeros(2), p0
    model = GravityModel()
    g_zero = _residual_and_h(map_db, 0.0)[0]            # the reading with Z_g = 0 at zero offset
    for step, g_meas in enumerate((g_zero + 3.0 * earth.MGAL, g_zero - 2.0 * earth.MGAL)):
        if step:
            mass, applied = predict(grid, mass, q)
            assert applied
            cov = cov + q
        z0, h = _residual_and_h(map_db, g_meas)
        log_l, inside = gravity_log_likelihood(map_db, LAT, LON, H, V_E, V_N, g_meas, grid, sigma_r, model)
        assert inside
        mass = mass * np.exp(log_l - log_l.max())
        mass /= mass.sum()
        s = h @ cov @ h + sigma_r**2                  # Z_g(d) = z0 + h d, innovation -z0
        gain = cov @ h / s
        mean, cov = mean - gain * (z0 + h @ mean), cov - np.outer(gain, h @ cov)
        got_mean, got_cov = moments(grid, mass)
        sig = np.sqrt(np.diag(cov))
        np.testing.assert_allclose(got_mean, mean, atol=0.01 * sig.min())
        np.testing.assert_allclose(got_cov, cov, rtol=0.02, atol=0.02 * sig.min() ** 2)
    assert h @ cov @ h < 0.5 * h @ (p0 + q) @ h           # the data were informative along the gradient


def test_grid_must_hold_and_resolve_the_prior():
    assert initial_grid(1000.0, PmfConfig()).cell_m == pytest.approx(2 * 5000.0 / 120)
    with pytest.raises(ScenarioError, match=r"estimator\.pmf\.half_width_m: 3000 m cannot hold .*4-sigma"):
        initial_grid(1000.0, PmfConfig(half_width_m=3000.0), "s.toml")
    with pytest.raises(ScenarioError, match=r"estimator\.pmf\.grid_points: 11 cells .* coarser"):
        initial_grid(1000.0, PmfConfig(grid_points=11), "s.toml")


def test_regrid_keeps_mass_and_moments_both_ways():
    cov = np.array([[300.0**2, -2.0e4], [-2.0e4, 200.0**2]])
    fine = OffsetGrid(np.array([50.0, -30.0]), 20.0, 151)
    mass = gaussian_mass(fine, np.array([120.0, 10.0]), cov)
    for new in (OffsetGrid(np.array([0.0, 0.0]), 55.0, 101), OffsetGrid(np.array([100.0, 0.0]), 12.0, 201)):
        out = regrid(fine, mass, new)
        assert out.sum() == pytest.approx(1.0)
        mean, got = moments(new, out)
        np.testing.assert_allclose(mean, [120.0, 10.0], atol=0.05 * new.cell_m + 1.0)
        np.testing.assert_allclose(got, cov, rtol=0.03, atol=(new.cell_m**2) / 6)


def test_predict_skips_a_kernel_below_half_a_cell():
    grid = OffsetGrid(np.zeros(2), 50.0, 41)
    mass = gaussian_mass(grid, np.zeros(2), np.eye(2) * 200.0**2)
    same, applied = predict(grid, mass, np.eye(2) * 20.0**2)
    assert not applied and same is mass


def test_secondary_mass_counts_the_modes_away_from_the_peak():
    grid = OffsetGrid(np.zeros(2), 25.0, 161)
    one = gaussian_mass(grid, np.array([-800.0, 0.0]), np.eye(2) * 100.0**2)
    two = gaussian_mass(grid, np.array([900.0, 300.0]), np.eye(2) * 120.0**2)
    assert secondary_mass(one) == 0.0
    assert secondary_mass(0.7 * one + 0.3 * two) == pytest.approx(0.3, abs=0.01)


def test_pmf_on_a_stream_reports_a_consistent_offset_track():
    """A 15-min paper-nav-grade stream with a 500-m initial error: the track is the nominal
    track's epochs with positive definite position covariances that start at the prior's; an
    error-state check, NEES below the 99.9 % point of chi-square(2) at 95 % of epochs."""
    text = with_value(paper_text(900.0), "uncertainty", "position_m", 500.0)
    stream, map_db = simulate(parse_scenario(text, "pmf.toml"), seed=4)
    sol = run_estimator("pmf", stream, map_db)
    track = sol.tracks["filtered"]
    assert sol.estimator == "pmf" and sol.counters["gravity_updates"] == 16
    assert np.all(np.linalg.eigvalsh(track.pos_cov_m2) > 0)
    assert np.sqrt(track.pos_cov_m2[0, 0, 0]) == pytest.approx(500.0, rel=0.01)
    assert track.extra["secondary_mass"].shape == track.t.shape
    err = metrics.track_errors(track, stream.truth)
    assert np.mean(err.nees_pos < 13.8) > 0.95


def test_start_track_holds_the_unimodal_offset_before_it_was_reached():
    """Before ``unimodal_since_s`` the start track is the filter's track moved by the offset
    it had then; from then on it is the filter's own."""
    text = with_value(with_duration(MAP_MATCHING.read_text(), 1200.0, str(MAP_MATCHING)), "uncertainty",
                      "position_m", 4000.0)
    stream, map_db = simulate(parse_scenario(text, MAP_MATCHING.name), seed=1)
    sol = run_estimator("pmf", stream, map_db)
    track, start = sol.tracks["filtered"], start_track(sol)
    t_u = sol.meta["unimodal_since_s"]
    first = int(np.searchsorted(track.t, t_u))
    assert 0 < first < len(track.t)
    np.testing.assert_array_equal(start.lat[first:], track.lat[first:])
    offset = track.extra["offset_en_m"]
    moved = metrics.position_error_m(start.lat[:first], start.lon[:first], track.lat[:first], track.lon[:first],
                                     track.h[:first])
    np.testing.assert_allclose(moved, offset[first] - offset[:first], atol=1e-3)


def test_information_difference_is_the_measurement_from_prior_to_posterior():
    """R of :func:`_information_difference` fused with the prior gives the posterior back;
    a direction the posterior did not shrink gets a variance far above the prior's."""
    from gravnav_fg.pmf import _information_difference

    prior = np.array([[4000.0**2, 0.4 * 4000 * 3000], [0.4 * 4000 * 3000, 3000.0**2]])
    posterior = np.array([[150.0**2, -0.2 * 150 * 90], [-0.2 * 150 * 90, 90.0**2]])
    r = _information_difference(posterior, prior)
    np.testing.assert_allclose(np.linalg.inv(np.linalg.inv(prior) + np.linalg.inv(r)), posterior, rtol=1e-9)
    r = _information_difference(np.diag([150.0**2, 3000.0**2]), np.diag([4000.0**2, 3000.0**2]))
    assert r[1, 1] > 1e6 * 3000.0**2 and r[0, 0] == pytest.approx(1.0 / (1 / 150.0**2 - 1 / 4000.0**2))


@pytest.fixture(scope="module")
def handover_run():
    """A 20-min map-matching stream with a 4-km initial error and the point-mass filter on it."""
    text = with_value(with_duration(MAP_MATCHING.read_text(), 1200.0, str(MAP_MATCHING)), "uncertainty",
                      "position_m", 4000.0)
    stream, map_db = simulate(parse_scenario(text, MAP_MATCHING.name), seed=1)
    return stream, map_db, run_estimator("pmf", stream, map_db)


@pytest.mark.parametrize("target,track_name", [("ekf", "filtered"), ("fixed-lag", "causal")])
def test_the_target_takes_over_the_point_mass_posterior_at_the_handover(handover_run, target, track_name):
    """``pmf-ekf`` and ``pmf-fixed-lag``: the handover comes at a gravimeter sample where the
    posterior is unimodal and its 3-sigma semi-major axis shorter than one map cell; right
    after fusing the fix, the target's (causal) position is the point-mass filter's mean
    (within 30 % of its sigma: the target's own prior, which the fix holds already, pulls it
    towards the prior's mean by about P / P_0 = 1 % of the kilometres between the two) and its
    position covariance the filter's (within 10 %; without the ENU frame's turn in the graph's
    prior the graph's was 20 % smaller, ``test_graph_builder.py``); before
    it the track is the point-mass filter's, after it the target uses only the gravimeter
    samples after the handover."""
    stream, map_db, pmf = handover_run
    handed = run_estimator(f"pmf-{target}", stream, map_db)
    t_h = handed.meta["handover_s"]
    a, b = pmf.tracks["filtered"], handed.tracks[track_name]
    i, j = int(np.searchsorted(a.t, t_h)), int(np.searchsorted(b.t, t_h))
    assert 0 < i < len(a.t) and a.t[i] == t_h == b.t[j] and handed.counters["position_fixes"] == 1
    cell = metrics.map_cell_m(map_db, a.lat[i]).min()
    assert a.extra["secondary_mass"][i] < 0.01 and 3 * np.sqrt(np.linalg.eigvalsh(a.pos_cov_m2[i])[-1]) < cell
    assert a.extra["secondary_mass"][i - 1] >= 0.01 or 3 * np.sqrt(np.linalg.eigvalsh(a.pos_cov_m2[i - 1])[-1]) >= cell
    sigma = np.sqrt(np.diag(a.pos_cov_m2[i]))
    d_en = metrics.position_error_m(b.lat[j:j + 1], b.lon[j:j + 1], a.lat[i:i + 1], a.lon[i:i + 1], a.h[i:i + 1])[0]
    assert np.all(np.abs(d_en) < 0.3 * sigma), (d_en, sigma)
    np.testing.assert_allclose(b.pos_cov_m2[j], a.pos_cov_m2[i], rtol=0.1, atol=0.1 * sigma.min() ** 2)
    np.testing.assert_array_equal(b.lat[1:j], a.lat[:j - 1] if target == "fixed-lag" else a.lat[1:j])
    keep = gravity_sample_mask(stream.grav_t - stream.nav_init.t0, 60.0)
    used = handed.counters.get("gravity_factors", handed.counters.get("gravity_updates", 0) +
                               handed.counters.get("gravity_rejected", 0))
    assert used == np.sum(stream.grav_t[keep] > t_h)


def test_a_handover_from_a_saved_point_mass_solution_equals_its_own(handover_run, tmp_path):
    """``pmf-ekf`` started from the point-mass filter's solution of the same stream, written
    and read back (a study's ``pmf`` run), is the handover that runs the filter itself, bit for
    bit, and counts the given solution's wall time as its own; another estimator's solution is
    refused."""
    from gravnav_fg.solution import read_solution, write_solution

    stream, map_db, pmf = handover_run
    write_solution(pmf, tmp_path / "pmf.nc")
    start = read_solution(tmp_path / "pmf.nc")
    want = run_estimator("pmf-ekf", stream, map_db)
    got = run_estimator("pmf-ekf", stream, map_db, start=start)
    assert got.meta["handover_s"] == want.meta["handover_s"]
    for key in ("t", "lat", "lon", "h", "v_enu", "q_bn", "pos_cov_m2"):
        assert np.array_equal(getattr(want.tracks["filtered"], key), getattr(got.tracks["filtered"], key),
                              equal_nan=True), key
    assert got.meta["start_given"] and not want.meta["start_given"]
    assert got.meta["init_wall_s"] >= start.wall_time_s and got.wall_time_s > start.wall_time_s
    with pytest.raises(ValueError, match="point-mass filter solution"):
        run_estimator("pmf-ekf", stream, map_db, start=want)
    with pytest.raises(ValueError, match="starts from no other estimator"):
        run_estimator("ekf", stream, map_db, start=start)
