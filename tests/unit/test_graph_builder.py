"""The graph builder's priors against the simulator's initial-error draw; its track recorder."""

import gtsam
import pytest
import numpy as np

from gravnav_fg import earth
from gravnav_fg.graph.builder import GraphBuilder, TrackRecorder, enu_covariances, graph_config_from_scenario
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


def test_track_recorder_sorts_rows_and_puts_each_covariance_at_its_row():
    """Rows added out of time order, covariances at some: the Track is in time order, each
    covariance is the ENU rotation of its own row's marginals (:func:`enu_covariances` of that
    row alone), NaN at the rows without; a tail (``start``) holds the last rows only."""
    rng = np.random.default_rng(3)
    recorder, added = TrackRecorder(), {}
    for t in (0.0, 2.0, 1.0, 3.0, 5.0, 4.0):
        state = navstate_from_geodetic(np.radians(30 + t / 100), np.radians(124.0), -5.0, rng.normal(size=3),
                                       np.array([1.0, 0.0, 0.0, 0.0]))
        bias = gtsam.imuBias.ConstantBias(rng.normal(size=3), rng.normal(size=3))
        covs = None
        if t in (2.0, 5.0):
            covs = [a @ a.T for a in (rng.normal(size=(6, 6)), rng.normal(size=(3, 3)), rng.normal(size=(6, 6)))]
        recorder.add(t, state.pose(), state.velocity(), bias, *(covs or ()))
        added[t] = (state, covs)
    track = recorder.track()
    np.testing.assert_array_equal(track.t, np.arange(6.0))
    for i, t in enumerate(track.t):
        state, covs = added[t]
        lat, _, _ = earth.ecef_to_geodetic(*state.pose().translation())
        assert track.lat[i] == pytest.approx(lat, abs=1e-12)
        if covs is None:
            assert np.isnan(track.pos_cov_m2[i]).all() and np.isnan(track.gyro_bias_cov_rad2_s2[i]).all()
            continue
        att, vel, pos = enu_covariances(state.pose().translation(), state.pose().rotation().matrix(), *covs[:2])
        np.testing.assert_allclose(track.att_cov_rad2[i], att, rtol=1e-12)
        np.testing.assert_allclose(track.vel_cov_m2_s2[i], vel, rtol=1e-12)
        np.testing.assert_allclose(track.pos_cov_m2[i], pos, rtol=1e-12)
        np.testing.assert_array_equal(track.accel_bias_cov_m2_s4[i], covs[2][:3, :3])
        np.testing.assert_array_equal(track.gyro_bias_cov_rad2_s2[i], covs[2][3:, 3:])
    tail = recorder.track(-2)
    np.testing.assert_array_equal(tail.t, [4.0, 5.0])
    np.testing.assert_array_equal(tail.pos_cov_m2[1], track.pos_cov_m2[5])
    assert np.isnan(tail.pos_cov_m2[0]).all()
