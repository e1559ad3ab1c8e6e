"""Smoother modes on one graph builder: ``isam2``, ``fixed-lag`` and ``batch``.

One interface, :func:`run` (``run(stream, map_db, config) -> Solution``), and the dispatcher
entry :func:`run_graph` used by :mod:`gravnav_fg.estimators`. Tracks in the solution:

- ``isam2``: ``causal`` (the estimate of each keyframe right after its own update, i.e.
  filtered) and ``smoothed`` (the whole trajectory at the end; primary). Measurement factors
  are frozen into native linear factors and re-made when a keyframe of the last
  ``relinearize_window_s`` moved more than ``relinearize_m`` from its linearization point
  (and for every keyframe before the final estimate).
- ``fixed-lag``: ``causal`` and ``lagged`` (each keyframe's estimate when it leaves the
  window, ``lag_s`` after it; primary). The last keyframes of the run are reported with the
  lag they reached. Measurement factors are frozen at the keyframe's prediction
  (``fixed_lag_factors = "frozen"``, default; the log and depth models are linear in the
  state up to the ENU axes' turn with position, ~1e-5 per 100 m, and the map is linear over
  the prediction error) or used as Python custom factors (``"custom"``, relinearized by the
  smoother, ~2x slower).
- ``batch``: ``smoothed`` from Levenberg-Marquardt over the whole run (QR), initialized from
  the fixed-lag solution (default) or dead reckoning; the measurement factors are frozen at
  the current estimate, and the IMU factors' gravitation re-set, before each outer iteration.

All solvers use QR factorization: Cholesky fails on navigation-grade noise (DESIGN.md 5).
1-sigma values come from marginal covariances of a QR Bayes tree, rotated to ENU
(:func:`.builder.enu_covariances`); the batch mode computes them every
``batch_covariance_stride`` keyframes (NaN in between).
"""

import time

import gtsam
import numpy as np

from ..scenario import parse_scenario
from ..solution import Solution
from . import factors
from .builder import (B, GraphBuilder, TrackRecorder, V, X, graph_config_from_scenario, keyframe_values,
                      states_from_track)
from . import preintegration as pre

MODES = ("isam2", "fixed-lag", "batch")


def isam2_params():
    """ISAM2 parameters: QR factorization, relinearization every 10 updates."""
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.setRelinearizeThreshold(0.01)
    params.relinearizeSkip = 10
    return params


def _estimate(solver, k):
    return (solver.calculateEstimatePose3(X(k)), solver.calculateEstimateVector(V(k)),
            solver.calculateEstimateConstantBias(B(k)))


def _record(recorder, solver, builder, k, covariance=True):
    pose, vel, bias = _estimate(solver, k)
    if covariance:
        recorder.add(builder.kf.t[k], pose, vel, bias, solver.marginalCovariance(X(k)),
                     solver.marginalCovariance(V(k)))
    else:
        recorder.add(builder.kf.t[k], pose, vel, bias)
    return pose, vel, bias


def _graph(factor_list):
    graph = gtsam.NonlinearFactorGraph()
    for f in factor_list:
        graph.add(f)
    return graph


def _step(builder, k, pose, vel, bias):
    """New factors and values of keyframe k+1 from the estimate of keyframe k: the IMU
    factor, the prediction, and the custom measurement factors at the prediction."""
    factor, params, end = builder.imu_factor(k, gtsam.NavState(pose, vel), bias)
    meas = builder.measurement_factors(k + 1, end.pose(), end.velocity())
    return factor, params, end, meas, keyframe_values(k + 1, end.pose(), end.velocity(), bias)


def run_isam2(builder, progress=None):
    """Full-history ISAM2, one update per keyframe. Returns (tracks, latencies, info)."""
    cfg = builder.config
    isam = gtsam.ISAM2(isam2_params())
    state, bias = builder.initial_state()
    frozen = {}          # k -> [custom factors, factor indices in isam, linearization pose]
    imu_params = []

    def add_frozen(k, custom, values, graph):
        frozen[k] = [custom, None, values.atPose3(X(k))]
        for f in custom:
            graph.add(factors.freeze(f, values))

    values = keyframe_values(0, state.pose(), state.velocity(), bias)
    graph = builder.priors(state, bias)
    n_prior = graph.size()
    add_frozen(0, builder.measurement_factors(0, state.pose(), state.velocity()), values, graph)
    result = isam.update(graph, values)
    frozen[0][1] = list(result.getNewFactorsIndices())[n_prior:]
    causal, latency = TrackRecorder(), []
    pose, vel, bias = _record(causal, isam, builder, 0)
    window = int(round(cfg.relinearize_window_s / cfg.dt_kf_s))
    for k in range(builder.n_kf - 1):
        tick = time.perf_counter()
        imu_factor, params, end, meas, values = _step(builder, k, pose, vel, bias)
        imu_params.append(params)
        graph = _graph([imu_factor])
        add_frozen(k + 1, meas, values, graph)
        result = isam.update(graph, values)
        frozen[k + 1][1] = list(result.getNewFactorsIndices())[1:]
        if (k + 1) % cfg.relinearize_every == 0:
            _refreeze(isam, builder, frozen, imu_params, range(max(0, k + 1 - window), k + 2))
        pose, vel, bias = _record(causal, isam, builder, k + 1)
        latency.append(time.perf_counter() - tick)
        if progress:
            progress(k + 1)
    native = gtsam.NonlinearFactorGraph()
    stored = isam.getFactorsUnsafe()
    linear = {i for k in range(builder.n_kf) for i in frozen[k][1]}
    for i in range(stored.size()):
        f = stored.at(i)
        if f is not None and i not in linear:
            native.add(f)
    custom = [f for k in range(builder.n_kf) for f in frozen[k][0]]
    info = {"graph_factors": int(stored.nrFactors()), "graph_variables": int(isam.size())}
    smoothed = _final_solve(builder, native, custom, imu_params, isam.calculateEstimate(), stride=1)
    return {"causal": causal.track(), "smoothed": smoothed}, np.array(latency), info


def _final_solve(builder, native, custom, imu_params, values, stride):
    """One more Gauss-Newton step with every measurement factor frozen at ``values`` and the
    IMU gravitation re-set there, in a fresh QR ISAM2 (whose marginals are cheap); returns the
    smoothed Track with marginal covariances every ``stride`` keyframes."""
    _set_all_gravitation(builder, imu_params, values)
    graph = gtsam.NonlinearFactorGraph(native)
    for f in custom:
        graph.add(factors.freeze(f, values))
    isam = gtsam.ISAM2(isam2_params())
    isam.update(graph, values)
    smoothed = TrackRecorder()
    for k in range(builder.n_kf):
        _record(smoothed, isam, builder, k, covariance=k % stride == 0 or k == builder.n_kf - 1)
    return smoothed.track()


def _set_all_gravitation(builder, imu_params, values):
    for k, params in enumerate(imu_params):
        builder.set_gravitation(k, params, values.atPose3(X(k)).translation(), values.atPose3(X(k + 1)).translation())


def _refreeze(isam, builder, frozen, imu_params, keyframes, threshold=None):
    """Re-make the frozen factors of ``keyframes`` whose pose moved more than ``threshold``
    (default ``relinearize_m``) from its linearization point, and re-set the gravitation of
    the IMU intervals next to them; one ISAM2 update."""
    threshold = builder.config.relinearize_m if threshold is None else threshold
    estimate = isam.calculateEstimate()
    graph, remove, order = gtsam.NonlinearFactorGraph(), [], []
    for k in keyframes:
        custom, indices, lin_pose = frozen[k]
        pose = estimate.atPose3(X(k))
        if np.linalg.norm(pose.translation() - lin_pose.translation()) <= threshold:
            continue
        for j in (k - 1, k):
            if 0 <= j < len(imu_params):
                builder.set_gravitation(j, imu_params[j], estimate.atPose3(X(j)).translation(),
                                        estimate.atPose3(X(j + 1)).translation())
        if not custom:
            continue
        remove.extend(indices)
        frozen[k][2] = pose
        for f in custom:
            graph.add(factors.freeze(f, estimate))
        order.append((k, len(custom)))
    if not order:
        return
    # Keep the newest keyframe in the root clique (as a plain update does): otherwise the
    # re-elimination may bury it, and its marginal covariance costs O(graph) afterwards.
    newest = max(keyframes)
    last = gtsam.KeyGroupMap()
    for key in (X(newest), V(newest), B(newest)):
        last.insert2(key, 1)
    new = list(isam.update(graph, gtsam.Values(), remove, last).getNewFactorsIndices())
    start = 0
    for k, n in order:
        frozen[k][1] = new[start:start + n]
        start += n


def run_fixed_lag(builder, progress=None):
    """IncrementalFixedLagSmoother. Returns (tracks, latencies, info)."""
    cfg = builder.config
    smoother = gtsam.IncrementalFixedLagSmoother(cfg.lag_s, isam2_params())
    state, bias = builder.initial_state()
    t = builder.kf.t

    def stamps(k):
        return {X(k): t[k], V(k): t[k], B(k): t[k]}

    graph = builder.priors(state, bias)
    values = keyframe_values(0, state.pose(), state.velocity(), bias)
    frozen = cfg.fixed_lag_factors == "frozen"
    for f in builder.measurement_factors(0, state.pose(), state.velocity()):
        graph.add(factors.freeze(f, values) if frozen else f)
    smoother.update(graph, values, stamps(0))
    causal, lagged, latency = TrackRecorder(), TrackRecorder(), []
    pose, vel, bias = _record(causal, smoother, builder, 0)
    lag_kf = max(0, int(np.floor(cfg.lag_s / cfg.dt_kf_s)) - 1)
    for k in range(builder.n_kf - 1):
        tick = time.perf_counter()
        imu_factor, _, _, meas, values = _step(builder, k, pose, vel, bias)
        if frozen:
            meas = [factors.freeze(f, values) for f in meas]
        smoother.update(_graph([imu_factor] + meas), values, stamps(k + 1))
        pose, vel, bias = _record(causal, smoother, builder, k + 1)
        if k + 1 - lag_kf >= 0:
            _record(lagged, smoother, builder, k + 1 - lag_kf)
        latency.append(time.perf_counter() - tick)
        if progress:
            progress(k + 1)
    for j in range(max(0, builder.n_kf - lag_kf), builder.n_kf):
        _record(lagged, smoother, builder, j)
    info = {"graph_factors": int(smoother.getFactors().nrFactors()),
            "graph_variables": int(smoother.calculateEstimate().size())}
    return {"causal": causal.track(), "lagged": lagged.track()}, np.array(latency), info


def dead_reckoning(builder):
    """Keyframe states predicted open loop from the initial state (zero bias), with
    gravitation at the depth sensor's height. Returns (poses, velocities, biases)."""
    state, bias = builder.initial_state()
    poses, vels = [state.pose()], [state.velocity()]
    for k in range(builder.n_kf - 1):
        params, pim = builder.preintegrate(k, bias)
        state = pre.predict_interval(state, params, pim, bias, height=builder.midpoint_height(k))
        poses.append(state.pose())
        vels.append(state.velocity())
    return poses, vels, [bias] * builder.n_kf


def run_batch(builder, init_track=None, progress=None):
    """Levenberg-Marquardt over the whole run. Returns (tracks, per-outer-iteration times,
    info)."""
    cfg = builder.config
    builder.counters = dict.fromkeys(builder.counters, 0)
    poses, vels, biases = states_from_track(init_track) if init_track is not None else dead_reckoning(builder)
    state0, bias0 = builder.initial_state()
    values = gtsam.Values()
    for k in range(builder.n_kf):
        values.insert(X(k), poses[k])
        values.insert(V(k), vels[k])
        values.insert(B(k), biases[k])
    native = builder.priors(state0, bias0)
    imu_params, custom = [], []
    for k in range(builder.n_kf - 1):
        factor, params, _ = builder.imu_factor(k, gtsam.NavState(poses[k], vels[k]), biases[k])
        builder.set_gravitation(k, params, poses[k].translation(), poses[k + 1].translation())
        native.add(factor)
        imu_params.append(params)
    for k in range(builder.n_kf):
        custom.extend(builder.measurement_factors(k, poses[k], vels[k]))
    lm = gtsam.LevenbergMarquardtParams()
    lm.setLinearSolverType("MULTIFRONTAL_QR")
    lm.setMaxIterations(cfg.batch_lm_iterations)
    times = []
    for it in range(cfg.batch_outer_iterations):
        tick = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph(native)
        for f in custom:
            graph.add(factors.freeze(f, values))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, lm).optimize()
        moved = max(np.linalg.norm(result.atPose3(X(k)).translation() - values.atPose3(X(k)).translation())
                    for k in range(builder.n_kf))
        values = result
        _set_all_gravitation(builder, imu_params, values)
        times.append(time.perf_counter() - tick)
        if progress:
            progress(it + 1)
        if moved < 0.1:
            break
    smoothed = _final_solve(builder, native, custom, imu_params, values, cfg.batch_covariance_stride)
    info = {"graph_factors": int(native.size() + len(custom)), "graph_variables": int(values.size()),
            "outer_iterations": len(times)}
    return {"smoothed": smoothed}, np.array(times), info


def run(stream, map_db, config=None, mode="isam2", progress=False):
    """Run one smoother mode on a stream.

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
        Sensor data; its scenario text supplies the sensor specifications and uncertainty.
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    config : GraphConfig, optional
        Defaults to the scenario's ``[estimator.graph]`` table.
    mode : str
        ``"isam2"``, ``"fixed-lag"`` or ``"batch"``.
    progress : bool
        Show a progress bar.

    Returns
    -------
    gravnav_fg.solution.Solution
    """
    if mode not in MODES:
        raise ValueError(f"unknown smoother mode {mode!r} (expected one of {', '.join(MODES)})")
    scenario = parse_scenario(stream.scenario_text, source=stream.meta.get("path", "<stream>"))
    config = config or graph_config_from_scenario(scenario)
    builder = GraphBuilder(stream, map_db, scenario, config)
    started = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=builder.n_kf - 1, desc=mode, unit="kf", mininterval=1.0)
    tick = (lambda n: bar.update(1)) if bar else None
    meta = {"mode": mode, "dt_kf_s": config.dt_kf_s, "lookup": config.lookup, "gradient": config.gradient}
    if mode == "isam2":
        tracks, latency, info = run_isam2(builder, tick)
        primary = "smoothed"
    elif mode == "fixed-lag":
        tracks, latency, info = run_fixed_lag(builder, tick)
        primary = "lagged"
        meta["lag_s"] = config.lag_s
    else:
        init = None
        if config.batch_init == "fixed-lag":
            init = run_fixed_lag(builder, tick)[0]["lagged"]
            meta["init_wall_s"] = time.perf_counter() - started
        tracks, latency, info = run_batch(builder, init)
        primary = "smoothed"
        meta.update(batch_init=config.batch_init, batch_covariance_stride=config.batch_covariance_stride)
    meta.update(info)
    if bar:
        bar.close()
    return Solution(estimator=mode, tracks=tracks, primary=primary, counters=dict(builder.counters),
                    wall_time_s=time.perf_counter() - started, update_latency_s=latency, meta=meta)


def run_graph(name, stream, map_db, lag_s=60.0, progress=False):
    """Entry point of :func:`gravnav_fg.estimators.run_estimator` for the smoother modes."""
    scenario = parse_scenario(stream.scenario_text, source=stream.meta.get("path", "<stream>"))
    return run(stream, map_db, graph_config_from_scenario(scenario, lag_s=lag_s), mode=name, progress=progress)
