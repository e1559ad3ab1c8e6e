"""Posterior Cramer-Rao bounds: ordering of the three bounds, the lag limit, truth required, and
the filtering bound equal to the filter's covariance linearized on the truth (the linear-
Gaussian Monte Carlo case is in ``tests/integration/test_bound_claims.py``)."""

import numpy as np
import pytest

from _paper import paper_scenario, paper_text
from gravnav_fg import earth, metrics
from gravnav_fg.bounds import filtering_recursion, posterior_bounds, smoothing_covariances
from gravnav_fg.errors import StreamError
from gravnav_fg.estimators import run_estimator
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


@pytest.mark.parametrize("lag", [1, 7, 60])
def test_fixed_lag_bound_is_the_pass_started_at_the_window_end(paper_stream, lag):
    """The closed form (window products of the gains) against its definition: for each epoch
    k, the Rauch-Tung-Striebel pass from P+(k + L) back to k, with the gains
    P+(m) F(m)^T P-(m+1)^-1 computed here (the last windows, cut by the run's end, are the
    smoothing bound's)."""
    rec = filtering_recursion(*paper_stream)
    smooth = smoothing_covariances(rec)
    bound = smoothing_covariances(rec, lag, smoothed=smooth)
    np.testing.assert_array_equal(smooth, smoothing_covariances(rec))        # built on, not modified
    n_epochs = len(rec.t)
    for k in list(range(0, n_epochs, 97)) + [n_epochs - lag - 1, n_epochs - 2, n_epochs - 1]:
        end = min(k + lag, n_epochs - 1)
        ps = rec.p_post[end]
        for m in range(end - 1, k - 1, -1):
            gain = rec.p_post[m] @ rec.phi[m].T @ np.linalg.inv(rec.p_prior[m + 1])
            ps = rec.p_post[m] + gain @ (ps - rec.p_prior[m + 1]) @ gain.T
        np.testing.assert_allclose(bound[k], ps, rtol=0, atol=1e-9 * np.abs(ps).max())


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
