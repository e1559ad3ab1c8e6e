"""The smoothing bound by GTSAM's marginals of the factor graph at the truth against the numpy
covariance recursion and RTS pass (two routes sharing the models, not the algebra)."""

import numpy as np

from _paper import paper_scenario
from gravnav_fg.bounds import posterior_bounds
from gravnav_fg.graph.bound import smoothing_bound_from_graph
from gravnav_fg.simulation import simulate


def _sigmas(cov):
    return np.sqrt(np.diagonal(cov, axis1=1, axis2=2))


def test_gtsam_marginals_at_the_truth_agree_with_the_numpy_smoothing_bound():
    """20-min paper-nav-grade stream (map-error state on): position, velocity and attitude
    1-sigma within 1 % at every strided keyframe (measured 0.05 %, 0.03 % and 0.15 %; the
    graph's IMU factors carry the gravitation gradient, without which velocity differs by
    1.03 %)."""
    stream, map_db = simulate(paper_scenario(1200.0), seed=1)
    numpy_route = posterior_bounds(stream, map_db)["smoother"]
    graph_route = smoothing_bound_from_graph(stream, map_db, stride=60)
    i = np.searchsorted(numpy_route.t, graph_route.t)
    np.testing.assert_allclose(numpy_route.t[i], graph_route.t)
    for field in ("pos_cov_m2", "att_cov_rad2", "vel_cov_m2_s2"):
        rel = _sigmas(getattr(graph_route, field)) / _sigmas(getattr(numpy_route, field)[i]) - 1
        print(field, "largest relative difference", np.abs(rel).max())
        assert np.abs(rel).max() < 0.01, field
