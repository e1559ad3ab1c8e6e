"""Posterior Cramer-Rao bounds: ordering of the three bounds, the lag limit, and the linear-
Gaussian case (a planar gravity field and an exact map) where the EKF attains the filtering
bound."""

import re

import numpy as np
import pytest
from scipy.stats import bootstrap

from _paper import paper_scenario, paper_text
from gravnav_fg import earth, metrics
from gravnav_fg.bounds import filtering_recursion, posterior_bounds, smoothing_covariances
from gravnav_fg.errors import StreamError
from gravnav_fg.estimators import run_estimator
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate


@pytest.fixture(scope="module")
def paper_stream():
    return simulate(paper_scenario(900.0), seed=3)


def _trace(cov):
    return np.trace(cov, axis1=1, axis2=2)


def test_smoothing_le_fixed_lag_le_filtering_at_every_epoch(paper_stream):
    """Data can only add information: the position, velocity and attitude bounds are ordered
    smoother <= fixed-lag <= filter at every epoch (traces; tolerance 1e-9 relative)."""
    bounds = posterior_bounds(*paper_stream, lag_s=60.0)
    for field in ("pos_cov_m2", "vel_cov_m2_s2", "att_cov_rad2"):
        f, lag, s = (_trace(getattr(bounds[k], field)) for k in ("filter", "fixed-lag", "smoother"))
        assert np.all(lag <= f * (1 + 1e-9)) and np.all(s <= lag * (1 + 1e-9)), field
        assert np.all(s > 0)
    # all three end on the same epoch with the same data: equal there
    np.testing.assert_allclose(bounds["smoother"].pos_cov_m2[-1], bounds["filter"].pos_cov_m2[-1], rtol=1e-9)


def test_fixed_lag_bound_tends_to_the_smoothing_bound(paper_stream):
    """Lag 0 is the filtering bound; as the lag grows the fixed-lag bound decreases to the
    smoothing bound (equal once the lag spans the run)."""
    rec = filtering_recursion(*paper_stream)
    smooth = smoothing_covariances(rec)
    np.testing.assert_allclose(smoothing_covariances(rec, 0), rec.p_post, rtol=0, atol=0)
    gaps = [np.max(_trace(smoothing_covariances(rec, lag) - smooth)) for lag in (10, 100, 300)]
    assert gaps[0] >= gaps[1] >= gaps[2] >= 0
    np.testing.assert_allclose(smoothing_covariances(rec, len(rec.t)), smooth, rtol=1e-12, atol=0)


def test_a_stream_without_truth_is_refused(paper_stream):
    from dataclasses import replace

    stream, map_db = paper_stream
    with pytest.raises(StreamError, match="truth: the bounds are evaluated along the true trajectory"):
        posterior_bounds(replace(stream, truth=None), map_db)


def test_filtering_bound_is_the_filter_covariance_linearized_on_the_truth():
    """``ekf-full`` on error-free data starting on the truth stays on the truth, so its
    covariance is the Kalman recursion linearized along the true trajectory: the filtering
    bound must equal it (the stream carries the noisy scenario's text, so the filter's noise,
    prior and map-error model are the paper-nav-grade ones; 10 min, gravity every 60 s)."""
    from dataclasses import replace

    stream, map_db = simulate(paper_scenario(600.0, error_free=True), seed=1)
    tr = stream.truth                   # gravimeter readings that the map explains exactly at the truth
    k = metrics.match_times(tr.t, stream.grav_t)
    g_map = map_db.anomaly(tr.lat[k], tr.lon[k])[0]
    grav_g = earth.normal_gravity(tr.lat[k], tr.h[k]) + g_map - earth.eotvos(tr.lat[k], tr.h[k], tr.v_enu[k, 0],
                                                                             tr.v_enu[k, 1])
    stream = replace(stream, grav_g=grav_g, scenario_text=paper_text(600.0))
    bound = posterior_bounds(stream, map_db)["filter"]
    track = run_estimator("ekf-full", stream, map_db).tracks["filtered"]
    i = np.searchsorted(bound.t, track.t)
    for field in ("pos_cov_m2", "vel_cov_m2_s2", "att_cov_rad2"):
        a, b = getattr(track, field), getattr(bound, field)[i]
        rel = np.abs(np.sqrt(np.diagonal(a, axis1=1, axis2=2)) / np.sqrt(np.diagonal(b, axis1=1, axis2=2)) - 1)
        print(field, "largest relative difference", rel.max())
        assert rel.max() < 1e-6, field


#: East and North gradients of the planar field, mGal per degree of latitude / longitude.
PLANE_MGAL_PER_DEG = (900.0, 1200.0)          # ~8 and ~12 mGal/km at 30.7 N


def _linear_gaussian_case(duration_s):
    """The paper's straight track with everything the model does not carry removed: random
    (not deterministic) biases drawn from the prior, no scale factor or misalignment, no map
    error, a 1-mGal gravimeter read every second; the true field is a plane and the map holds
    it exactly (bilinear lookup and nine-point gradient of a plane are exact)."""
    text = paper_text(duration_s, map_error=False)
    text = re.sub(r"^bias_deg_h = .*$", "bias_deg_h = 0.0", text, count=1, flags=re.M)
    text = re.sub(r"^bias_ug = .*$", "bias_ug = 0.0\nrandom_constant_ug = 500.0", text, count=1, flags=re.M)
    for key in ("misalignment_arcsec", "scale_factor_ppm", "white_error_mgal"):
        text = re.sub(rf"^{key} = .*$", f"{key} = 0.0", text, flags=re.M)
    text = re.sub(r"^white_mgal = .*$", "white_mgal = 1.0", text, flags=re.M)
    text += "\n[estimator.ekf]\ngravity_interval_s = 1.0\n"
    scenario = parse_scenario(text, "linear-gaussian.toml")
    lat, lon = np.arange(30.3, 31.1, 0.01), np.arange(123.8, 124.6, 0.01)
    plane = PLANE_MGAL_PER_DEG[1] * (lat[:, None] - 30.7) + PLANE_MGAL_PER_DEG[0] * (lon[None, :] - 124.2)
    map_db = MapDatabase(lat, lon, plane)

    def field(lat_rad, lon_rad):
        return map_db.anomaly(lat_rad, lon_rad)[0]

    return scenario, (field, map_db)


def test_the_ekf_attains_the_filtering_bound_in_the_linear_gaussian_case():
    """Planar field, exact map, model = simulation (:func:`_linear_gaussian_case`), 200 seeded
    3-min runs of ``ekf-full``:

    - its own covariance matches the bound within 1 % at every epoch (it linearizes at its
      estimate, the bound at the truth; the difference is second order in the errors);
    - its errors have the bound's covariance: at each of 3 epochs the run-averaged e^T B^-1 e
      (B the bound's position covariance) is inside the 200-run 95 % chi-square band, and the
      bound's DRMS is inside the 95 % bootstrap interval of the Monte Carlo position RMS.
    """
    scenario, field_and_map = _linear_gaussian_case(180.0)
    map_db = field_and_map[1]
    checks = (60.0, 120.0, 180.0)
    stat = {t: [] for t in checks}
    sq_err = {t: [] for t in checks}
    bound = None
    runs = 200
    for seed in range(runs):
        stream, _ = simulate(scenario, seed=seed, field_and_map=field_and_map)
        if bound is None:           # the truth is the same in every run: one bound
            bound = posterior_bounds(stream, map_db)["filter"]
        track = run_estimator("ekf-full", stream, map_db).tracks["filtered"]
        err = metrics.track_errors(track, stream.truth)
        if seed == 0:
            i = np.searchsorted(bound.t, track.t)
            rel = np.abs(np.sqrt(_trace(track.pos_cov_m2)) / bound.pos_sigma_m[i] - 1)
            print("EKF covariance against the bound: max relative difference", rel.max())
            assert rel.max() < 0.01
        for t in checks:
            k, j = np.searchsorted(track.t, t), np.searchsorted(bound.t, t)
            e = err.pos_m[k]
            stat[t].append(float(e @ np.linalg.solve(bound.pos_cov_m2[j], e)))
            sq_err[t].append(float(e @ e))
    lo, hi = metrics.chi2_band(2, runs)
    for t in checks:
        j = np.searchsorted(bound.t, t)
        mean_stat = np.mean(stat[t])
        mc_rms, bound_rms = np.sqrt(np.mean(sq_err[t])), bound.pos_sigma_m[j]
        print(f"t = {t:.0f} s: mean e^T B^-1 e {mean_stat:.3f} (band {lo:.3f}..{hi:.3f}); "
              f"MC RMS {mc_rms:.2f} m, bound {bound_rms:.2f} m")
        assert lo <= mean_stat <= hi, (t, mean_stat)
        ci = bootstrap((np.array(sq_err[t]),), np.mean, confidence_level=0.95, n_resamples=2000,
                       random_state=np.random.default_rng(0)).confidence_interval
        print(f"   MC RMS 95 % bootstrap interval {np.sqrt(ci.low):.2f}..{np.sqrt(ci.high):.2f} m")
        assert np.sqrt(ci.low) <= bound_rms <= np.sqrt(ci.high), (t, mc_rms, bound_rms)
