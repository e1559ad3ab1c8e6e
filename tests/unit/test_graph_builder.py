"""The graph builder's priors against the simulator's initial-error draw."""

import gtsam
import numpy as np

from gravnav_fg import earth
from gravnav_fg.graph.builder import GraphBuilder, graph_config_from_scenario
from gravnav_fg.graph.preintegration import navstate_from_geodetic
from gravnav_fg.scenario import parse_scenario, with_value
from gravnav_fg.simulation import draw_initial_error, simulate

from _paper import paper_text


def test_pose_and_velocity_priors_hold_the_simulated_initial_error():
    """With a 4-km initial position sigma the ENU frame's turn with the position error (0.6
    mrad) is four times the 0.5-arcmin level sigma: the pose prior's covariance must carry it.
    2000 errors drawn as the simulator draws them (:func:`draw_initial_error`), expressed in
    the pose's tangent at the SINS's initial state and rotated to ENU axes: the whitened
    squared norm of attitude and horizontal position averages 5 (chi-square(5), within 5 %;
    measured 4.9, and 42 with the frame's turn left out), and the velocity's is at most 3 (measured 2.0)
    (the velocity prior leaves out the correlation with the pose, so it may only be
    conservative). Height is left out: 4 km away the Earth's curvature puts the true point
    d^2 / 2R = 1.3 m below the estimate's horizontal plane, a second-order effect the depth
    factor takes care of."""
    text = with_value(paper_text(60.0), "uncertainty", "position_m", 4000.0)
    scenario = parse_scenario(text, "prior.toml")
    stream, map_db = simulate(scenario, seed=1)
    builder = GraphBuilder(stream, map_db, scenario, graph_config_from_scenario(scenario))
    truth = stream.truth
    true_state = navstate_from_geodetic(truth.lat[0], truth.lon[0], truth.h[0], truth.v_enu[0], truth.q_bn[0])
    rng = np.random.default_rng(7)
    nees_pose, nees_vel = [], []
    for _ in range(2000):
        nav, _ = draw_initial_error(truth, scenario.uncertainty, rng)
        state = navstate_from_geodetic(nav.lat, nav.lon, nav.h, nav.v_enu, nav.q_bn)
        priors = builder.priors(state, gtsam.imuBias.ConstantBias())
        pose_cov = priors.at(0).noiseModel().covariance()
        vel_cov = priors.at(1).noiseModel().covariance()
        to_enu = np.kron(np.eye(2), state.pose().rotation().matrix())     # body tangent to ECEF axes
        to_enu = np.kron(np.eye(2), earth.enu_to_ecef_matrix(nav.lat, nav.lon).T) @ to_enu
        xi = (to_enu @ state.pose().localCoordinates(true_state.pose()))[:5]
        cov = (to_enu @ pose_cov @ to_enu.T)[:5, :5]
        dv = true_state.velocity() - state.velocity()
        nees_pose.append(xi @ np.linalg.solve(cov, xi))
        nees_vel.append(dv @ np.linalg.solve(vel_cov, dv))
    assert abs(np.mean(nees_pose) / 5.0 - 1.0) < 0.05, np.mean(nees_pose)
    assert np.mean(nees_vel) < 3.0, np.mean(nees_vel)
