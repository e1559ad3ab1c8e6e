"""The smoothing bound by a second route: GTSAM's marginals of the factor graph at the truth.

:mod:`gravnav_fg.bounds` computes the posterior Cramer-Rao bounds with the EKF's error-state
algebra (a covariance recursion and an RTS pass). This module gets the smoothing bound from
the factor graph instead: the whole-run graph of the ``batch`` mode (priors, CombinedImuFactor,
log, depth and gravity factors, map-error links; :class:`.builder.GraphBuilder`) linearized at
the true keyframe states, whose marginal covariances (a QR-factorized Bayes tree) are the inverse
of the graph's Fisher information there. The IMU factors carry the gravitation gradient in their
Jacobians (:func:`.preintegration.with_gravitation_gradient`): without it the linearized graph
has no Schuler coupling and its velocity bound differs from the full model's by ~1 % over 20 min.
The two routes share the measurement models and the noise parameters, not the algebra; they
must agree where the models agree (the graph also estimates the height, from the depth sensor,
which the EKF model takes as known).
"""

import gtsam
import numpy as np

from ..bounds import BoundSeries
from ..errors import StreamError
from ..metrics import match_times
from ..start import estimator_scenario
from . import preintegration as pre
from .builder import V, X, GraphBuilder, enu_covariances, graph_config_from_scenario
from .modes import QRMarginals, whole_run_graph


def smoothing_bound_from_graph(stream, map_db, stride=10, config=None, scenario=None):
    """Smoothing bound at every ``stride``-th keyframe (and the last) from GTSAM's marginals.

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
        A simulated stream (with truth, including the IMU's equivalent biases if present: the
        bias linearization point; zero otherwise).
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    stride : int
        Keyframes between marginals (each costs a back-substitution on the whole graph).
    config : gravnav_fg.graph.builder.GraphConfig, optional
        Defaults to the scenario's ``[estimator.graph]`` table.
    scenario : gravnav_fg.scenario.Scenario, optional
        The model's scenario; default the stream's (:func:`gravnav_fg.start.estimator_scenario`).

    Returns
    -------
    gravnav_fg.bounds.BoundSeries
    """
    if stream.truth is None:
        raise StreamError(stream.source, "truth", "the bounds are evaluated along the true trajectory; "
                                                  "this stream has none (recorded data)")
    scenario = scenario or estimator_scenario(stream)
    builder = GraphBuilder(stream, map_db, scenario, config or graph_config_from_scenario(scenario))
    truth, kf = stream.truth, builder.kf
    i = match_times(truth.t, kf.t)
    states = [pre.navstate_from_geodetic(truth.lat[j], truth.lon[j], truth.h[j], truth.v_enu[j], truth.q_bn[j])
              for j in i]
    zeros = np.zeros((len(i), 3))
    accel = truth.accel_bias_m_s2[i] if truth.accel_bias_m_s2 is not None else zeros
    gyro = truth.gyro_bias_rad_s[i] if truth.gyro_bias_rad_s is not None else zeros
    biases = [gtsam.imuBias.ConstantBias(a, g) for a, g in zip(accel, gyro)]

    poses, vels = [s.pose() for s in states], [s.velocity() for s in states]
    values, native, custom, imu_params = whole_run_graph(builder, poses, vels, biases, states[0], biases[0])
    graph, intervals = gtsam.NonlinearFactorGraph(), iter(range(builder.n_kf - 1))
    for factor in [native.at(i) for i in range(native.size())] + custom:
        if isinstance(factor, gtsam.CombinedImuFactor):
            k = next(intervals)
            factor = pre.with_gravitation_gradient(factor, imu_params[k], builder.midpoint_height(k))
        graph.add(factor)
    marginals = QRMarginals(graph, values)
    keep = np.unique(np.r_[np.arange(0, len(states), int(stride)), len(states) - 1])
    pose_cov = np.stack([marginals.marginalCovariance(X(k)) for k in keep])
    vel_cov = np.stack([marginals.marginalCovariance(V(k)) for k in keep])
    r_e = np.stack([states[k].pose().translation() for k in keep])
    c_be = np.stack([states[k].pose().rotation().matrix() for k in keep])
    att, vel, pos = enu_covariances(r_e, c_be, pose_cov, vel_cov)
    return BoundSeries(t=kf.t[keep], att_cov_rad2=att, vel_cov_m2_s2=vel, pos_cov_m2=pos)

