"""Smoother modes: closure on a short manoeuvring stream with error-free sensors and an exact
map (every mode must reproduce the truth), the per-keyframe arrangement of measurements, the
causal estimate and innovations against the EKF's (a filter and a smoother's causal estimate
coincide under the same models, with and without the map-error state), recovery from GTSAM
errors, the fixed-lag rebase, the smoothers' gain over the paper's EKF on the paper scenario
and with informative gravity data, and a map offset absorbed by the map-error state."""

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gravnav_fg import earth, noise
from gravnav_fg.graph import modes
from gravnav_fg.graph.builder import graph_config_from_scenario, keyframe_data
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate
from gravnav_fg.start import estimator_scenario

from _paper import paper_text

CLOSURE = """
[scenario]
name = "closure"
duration_s = 300.0
[initial]
lat_deg = 30.7
lon_deg = 124.2
height_m = -20.0
speed_m_s = 5.0
heading_deg = 30.0
[[segment]]
kind = "cruise"
duration_s = 20.0
[[segment]]
kind = "accelerate"
to_speed_m_s = 10.0
accel_m_s2 = 0.1
[[segment]]
kind = "turn"
rate_deg_s = 2.0
duration_s = 60.0
[[segment]]
kind = "depth"
to_height_m = -40.0
vertical_rate_m_s = 0.5
[[segment]]
kind = "turn"
rate_deg_s = -1.0
duration_s = 200.0
[log]
white_m_s = 0.0
[gravimeter]
white_mgal = 0.0
[depth]
white_m = 0.0
[field]
kind = "analytic"
std_mgal = 20.0
corner_wavelength_km = 20.0
resolution_deg = 0.01
margin_deg = 0.1
[map]
resolution_deg = 0.01
white_error_mgal = 0.0
[uncertainty]
level_arcmin = 0.0
heading_arcmin = 0.0
velocity_m_s = 0.0
position_m = 0.0
[estimator.graph]
lag_s = 30.0
"""


#: A map-error model (:class:`gravnav_fg.measurements.MapErrorModel`) as scenario TOML.
MAP_ERROR = "\n[estimator.map_error]\nsigma_mgal = 3.7\nlength_km = 3.2\n"


@pytest.fixture(scope="module")
def closure_stream():
    """Error-free stream; the gravimeter readings are made consistent with the map database
    at the truth (an exact map: Z_g = 0 at the true state)."""
    scenario = parse_scenario(CLOSURE)
    stream, map_db = simulate(scenario, seed=1)
    tr = stream.truth
    idx = np.rint((stream.grav_t - tr.t[0]) * 10).astype(int)
    assert np.allclose(tr.t[idx], stream.grav_t)
    g_y, inside = map_db.anomaly(tr.lat[idx], tr.lon[idx])
    assert inside.all()
    stream.grav_g = (earth.normal_gravity(tr.lat[idx], tr.h[idx]) + g_y
                     - earth.eotvos(tr.lat[idx], tr.h[idx], tr.v_enu[idx, 0], tr.v_enu[idx, 1]))
    return stream, map_db, scenario


def track_errors(track, truth):
    """Max horizontal position (m), height (m) and velocity (m/s) error against the truth."""
    i = np.rint((track.t - truth.t[0]) * 10).astype(int)
    assert np.allclose(truth.t[i], track.t)
    r_m, r_n = earth.radii(truth.lat[i])
    d_n = (track.lat - truth.lat[i]) * (r_m + truth.h[i])
    d_e = (track.lon - truth.lon[i]) * (r_n + truth.h[i]) * np.cos(truth.lat[i])
    return (np.hypot(d_e, d_n).max(), np.abs(track.h - truth.h[i]).max(),
            np.abs(track.v_enu - truth.v_enu[i]).max())


@pytest.mark.parametrize("mode", modes.MODES)
def test_closure_every_mode_reproduces_truth(closure_stream, mode):
    stream, map_db, scenario = closure_stream
    sol = modes.run(stream, map_db, mode=mode)
    expected = {"isam2": {"causal", "smoothed"}, "fixed-lag": {"causal", "lagged"}, "batch": {"smoothed"}}[mode]
    assert set(sol.tracks) == expected and sol.primary in expected
    assert sol.counters["gravity_factors"] == 6 and sol.counters["gravity_outside_map"] == 0   # t = 1, 60, ..., 300 s
    for name, track in sol.tracks.items():
        assert len(track.t) == 301
        np.testing.assert_allclose(np.diff(track.t), 1.0)
        horiz, vert, vel = track_errors(track, stream.truth)
        assert horiz < 5e-3 and vert < 1e-3 and vel < 1e-4, (name, horiz, vert, vel)  # measured 0.3 mm
        # marginal covariances every covariance_stride (10) keyframes and at the last one
        stride = sol.meta["covariance_stride"]
        has_cov = np.all(np.isfinite(track.sigma_att_rad), axis=1)
        expected_cov = (np.arange(301) % stride == 0) | (np.arange(301) == 300)
        np.testing.assert_array_equal(has_cov, expected_cov)
        assert np.all(track.sigma_att_rad[has_cov] > 0)
        assert np.all(np.linalg.eigvalsh(track.pos_cov_m2[has_cov]) > 0)


def test_keyframe_data_averages_nearest_readings(closure_stream):
    stream, _, _ = closure_stream
    kf = keyframe_data(stream, 2.0)
    assert kf.step == 200 and len(kf.t) == 151
    # 1-Hz readings, keyframes every 2 s: keyframe 5 (t = 10 s) averages the readings at
    # 9, 10 and 11 s that are nearest to it (halfway cases round to the even keyframe index)
    idx = np.rint(stream.log_t / 2.0).astype(int)
    members = stream.log_v[idx == 5]
    assert 1 <= len(members) <= 3 and kf.log_n[5] == len(members)
    assert np.isclose(stream.log_t[idx == 5], 10.0).any()
    np.testing.assert_allclose(kf.log_v[5], members.mean(axis=0))
    assert kf.log_n.sum() == len(stream.log_t)
    assert kf.grav_n.sum() == len(stream.grav_t)
    every_30 = keyframe_data(stream, 1.0, gravity_interval_s=30.0)
    # t = 1 s (first of bin 0), then 30, 60, ..., 300 s
    np.testing.assert_array_equal(np.flatnonzero(every_30.grav_n), [1] + list(range(30, 301, 30)))
    np.testing.assert_allclose(kf.height_mid, np.interp(kf.t[:-1] + 1.0, stream.depth_t, stream.depth_h))


def test_config_from_scenario_and_unknown_mode(closure_stream):
    stream, map_db, scenario = closure_stream
    assert graph_config_from_scenario(scenario).lag_s == 30.0
    assert graph_config_from_scenario(scenario, lag_s=5.0).lag_s == 5.0
    with pytest.raises(ValueError, match="unknown smoother mode"):
        modes.run(stream, map_db, mode="ekf")


def test_causal_estimate_equals_the_ekf_without_gravity():
    """The causal (filtered) estimate of a smoother is the Kalman filter's when both use the same
    models: with log and depth only, the online modes must track the EKF on a noisy 180-s
    paper-nav-grade stream, linearizing once (the default) and relinearizing with the custom
    factors unfrozen (relinearizing frozen factors drifted 15 m from it here, see modes.py).
    The initial position sigma is 10 m: the graph's pose prior holds the ENU frame's turn with
    the position error (:meth:`GraphBuilder.priors`), the EKF's platform-angle prior needs no
    such term, and with the paper's 100 m the two estimates differ by 4.8 m here through it
    (5 % of a sigma; most likely because the IMU factors hold gravitation constant over an
    interval, so that in the graph's linearization the frame's turn acts as a tilt the log
    then sees); with 10 m, by 100 times less."""
    from gravnav_fg.ekf.filter import run_ekf
    from gravnav_fg.scenario import with_value
    from _paper import paper_text

    off = "[estimator.ekf]\nuse_gravity = false\n"
    text = with_value(paper_text(180.0) + off, "uncertainty", "position_m", 10.0)
    stream, map_db = simulate(parse_scenario(text, "equal.toml"), seed=2024)
    ekf = run_ekf(stream, map_db).tracks["filtered"]
    for mode, linearization in itertools.product(("isam2", "fixed-lag"), ("relinearize", "once")):
        config = graph_config_from_scenario(estimator_scenario(stream), linearization=linearization, use_gravity=False,
                                            dt_kf_s=1.0)        # a keyframe per 1-Hz log reading, as the EKF
        causal = modes.run(stream, map_db, config, mode=mode).tracks["causal"]
        i = np.searchsorted(causal.t, ekf.t)
        r_m, r_n = earth.radii(ekf.lat)
        d_n = (causal.lat[i] - ekf.lat) * r_m
        d_e = (causal.lon[i] - ekf.lon) * r_n * np.cos(ekf.lat)
        assert np.hypot(d_e, d_n).max() < 1.5, (mode, linearization)     # measured 0.66 m
        assert np.abs(causal.v_enu[i, :2] - ekf.v_enu[:, :2]).max() < 5e-3, (mode, linearization)  # 2 mm/s


def _flaky(base, fail_at):
    """A GTSAM solver class whose ``fail_at``-th update (counted over all instances) raises
    GTSAM's indeterminate-system error, as a degenerate graph would; for a function (the
    batch's elimination), the function doing so at its ``fail_at``-th call."""
    calls = {"n": 0}

    def fail():
        calls["n"] += 1
        if calls["n"] == fail_at:
            raise RuntimeError("Indeterminate linear system detected while working near variable 7 (injected)")

    if not isinstance(base, type):
        def flaky(*args):
            fail()
            return base(*args)

        return flaky

    class Flaky(base):
        def update(self, *args):
            fail()
            return super().update(*args)

    return Flaky


@pytest.mark.parametrize("mode, target, fail_at, counter, map_error", [
    ("isam2", "ISAM2", 100, "solver_restarts", False),
    ("fixed-lag", "IncrementalFixedLagSmoother", 100, "solver_restarts", False),
    ("batch", "_eliminate", 1, "solver_regularized", False),     # batch_init dead-reckoning: no online run
    ("batch", "_eliminate", "last", "solver_regularized", False),   # at the marginals: the last elimination
    ("isam2", "ISAM2", 100, "solver_restarts", True),       # restart between two map-error states
    ("fixed-lag", "IncrementalFixedLagSmoother", 68, "solver_restarts", True),   # ... and at one (k = 60)
    ("isam2", "ISAM2", 100, "solver_restarts", "field"),    # fresh field nodes for the fresh solver
    ("fixed-lag", "IncrementalFixedLagSmoother", 100, "solver_restarts", "field"),
])
def test_solver_recovers_from_indeterminate_system(closure_stream, monkeypatch, mode, target, fail_at, counter,
                                                   map_error):
    stream, map_db, scenario = closure_stream
    if map_error:
        scenario = parse_scenario(CLOSURE + MAP_ERROR + ('model = "field"\n' if map_error == "field" else ""))
        stream = replace(stream, scenario_text=scenario.text)
    import gtsam
    owner = modes if mode == "batch" else gtsam
    config = graph_config_from_scenario(scenario, batch_init="dead-reckoning")
    if fail_at == "last":                  # the number of Gauss-Newton steps before the marginals
        calls, base = [], getattr(owner, target)
        monkeypatch.setattr(owner, target, lambda *args: calls.append(1) or base(*args))
        modes.run(stream, map_db, config, mode=mode)
        monkeypatch.setattr(owner, target, base)
        fail_at = len(calls)
    monkeypatch.setattr(owner, target, _flaky(getattr(owner, target), fail_at))
    sol = modes.run(stream, map_db, config, mode=mode)
    assert sol.counters[counter] == 1
    for name, track in sol.tracks.items():
        assert len(track.t) >= 301 - 60                 # fixed-lag: the restart drops <= lag keyframes
        horiz, vert, vel = track_errors(track, stream.truth)
        assert horiz < 5e-3 and vel < 1e-4, (name, horiz, vel)


def test_solver_errors_other_than_indeterminate_propagate(closure_stream, monkeypatch):
    stream, map_db, scenario = closure_stream
    import gtsam

    class Broken(gtsam.ISAM2):
        def update(self, *args):
            raise RuntimeError("out of memory")

    monkeypatch.setattr(gtsam, "ISAM2", Broken)
    with pytest.raises(RuntimeError, match="out of memory"):
        modes.run(stream, map_db, mode="isam2")


def test_bias_marginals_are_the_prior_at_the_first_keyframe_and_shrink():
    """The recorded bias covariances are GTSAM's marginals of B(k) in the bias's own order
    [accelerometer, gyro]: at the first keyframe, before any IMU factor, exactly the prior
    (:func:`gravnav_fg.noise.imu_noise`, 4.9e-3 m/s^2 against 8.4e-8 rad/s); later at most the
    prior plus the random walk's growth (measurements can only take information away from it)."""
    scenario = parse_scenario(paper_text(120.0))
    stream, map_db = simulate(scenario, seed=2)
    causal = modes.run(stream, map_db, mode="isam2").tracks["causal"]
    imu = noise.imu_noise(scenario.imu)
    np.testing.assert_allclose(causal.accel_bias_cov_m2_s4[0], imu.accel_bias_sigma**2 * np.eye(3), rtol=1e-9)
    np.testing.assert_allclose(causal.gyro_bias_cov_rad2_s2[0], imu.gyro_bias_sigma**2 * np.eye(3), rtol=1e-9)
    last = np.flatnonzero(np.isfinite(causal.gyro_bias_cov_rad2_s2[:, 0, 0]))[-1]
    elapsed = causal.t[last] - causal.t[0]
    for cov, sigma, psd in ((causal.accel_bias_cov_m2_s4, imu.accel_bias_sigma, imu.accel_bias_rw_psd),
                            (causal.gyro_bias_cov_rad2_s2, imu.gyro_bias_sigma, imu.gyro_bias_rw_psd)):
        assert np.all(np.diagonal(cov[last]) <= (sigma**2 + psd * elapsed) * (1 + 1e-6))


@pytest.mark.parametrize("map_error", [False, True])
def test_online_innovations_match_the_ekf(map_error):
    """The online modes' innovations (residual at the prediction, S = H P H^T + R from the
    prediction's marginals) are the EKF's: same epochs, z and S equal up to the small
    differences of the two predictions (10-min noisy paper-nav-grade stream); with the
    map-error model in both (the EKF's 11th state, the graph's M chain), S includes the
    predicted map-error variance in both."""
    from gravnav_fg.ekf.filter import ekf_config_from_scenario, run_ekf
    from _paper import paper_scenario

    scenario = paper_scenario(600.0, map_error=False, extra=MAP_ERROR if map_error else "")
    stream, map_db = simulate(scenario, seed=2024)
    ekf_config = replace(ekf_config_from_scenario(scenario), map_error_state=map_error)
    ekf = run_ekf(stream, map_db, ekf_config).innovations
    config = graph_config_from_scenario(scenario, dt_kf_s=1.0)      # a keyframe per 1-Hz log reading, as the EKF
    for mode in ("isam2", "fixed-lag"):
        graph = modes.run(stream, map_db, config, mode=mode).innovations
        for kind, dz_max in (("gravity", 1.0 * earth.MGAL), ("log", 0.01)):
            e, g = ekf[kind], graph[kind]
            _, ie, ig = np.intersect1d(np.round(e.t, 6), np.round(g.t, 6), return_indices=True)
            assert len(ig) == len(g.t) and len(ig) >= (10 if kind == "gravity" else 59), (mode, kind)
            assert np.abs(e.z[ie] - g.z[ig]).max() < dz_max, (mode, kind)     # measured 0.6 mGal, 5 mm/s
            ratio = np.diagonal(g.s[ig], axis1=1, axis2=2) / np.diagonal(e.s[ie], axis1=1, axis2=2)
            assert np.abs(ratio - 1).max() < 0.01, (mode, kind)   # measured 0.52 % (0.38 % with map error, 1.4 % without
            # the cross-covariances of the keys), 0.02 %
        if map_error:                  # the first gravity epoch predicts the stationary map-error variance
            r = noise.gravity_sigma(scenario.gravimeter, scenario.map) ** 2
            assert g.s[0, 0, 0] - r > 0.9 * (3.7 * earth.MGAL) ** 2, mode



def test_an_innovation_covariance_holds_the_cross_covariance_of_its_keys():
    """S = H P H^T + R with P the joint marginal of the factor's keys: for z = x1 + x2 with
    unit variances correlated 0.9 (two neighbouring nodes of a map-error field) and R = 1,
    S = 1 + 1 + 2 * 0.9 + 1 = 4.8 (3 if the correlation were dropped)."""
    from types import SimpleNamespace

    import gtsam

    from gravnav_fg.graph.builder import N
    from gravnav_fg.graph.factors import linear_vector_factor

    config = SimpleNamespace(innovations=True, robust="none", covariance_stride=1)
    builder = SimpleNamespace(config=config, kf=SimpleNamespace(t=[0.0, 1.0]), measurement_sigma=lambda kind, k: 1.0)
    recorder = modes.InnovationRecorder(builder)
    factor = linear_vector_factor([N(0), N(1)], [1.0, 1.0])
    values = gtsam.Values()
    for n in range(2):
        values.insert(N(n), np.zeros(1))
    joint = np.array([[1.0, 0.9], [0.9, 1.0]])
    recorder.add(1, "gravity", factor, values, lambda keys: joint)
    assert recorder.innovations()["gravity"].s[0, 0, 0] == pytest.approx(4.8)


#: Relinearization thresholds so large that ISAM2 never relinearizes (with the factors unfrozen).
NEVER_RELINEARIZE = {"linearization": "relinearize"} | {
    f"relinearize_{kind}": 1e9 for kind in ("rotation_rad", "position_m", "velocity_m_s", "accel_bias_m_s2",
                                            "gyro_bias_rad_s")}


@pytest.mark.parametrize("overrides, tolerance_m", [
    ({"linearization": "once"}, 1e-3),                    # same solution to 1 mm (measured 5e-8 m)
    (NEVER_RELINEARIZE, 1e-3),                            # the custom factors survive the rebase
    ({"linearization": "relinearize"}, 2.0),              # measured 1.05 m (error RMS 79 m)
])
def test_fixed_lag_rebase_keeps_the_solution(overrides, tolerance_m):
    """Rebuilding the fixed-lag smoother from its own factors (to drop GTSAM's empty factor
    slots) every 50 s gives the same estimates as never doing it (noisy 5-min stream), frozen
    or as custom factors; when relinearizing, the rebuilt smoother recomputes the update that
    ISAM2's relinearization test reads, so it relinearizes at other times and its solution
    differs by far less than its error."""
    from _paper import paper_scenario

    scenario = paper_scenario(300.0)
    stream, map_db = simulate(scenario, seed=3)
    runs = [modes.run(stream, map_db, graph_config_from_scenario(scenario, fixed_lag_rebase_s=s, **overrides),
                      mode="fixed-lag") for s in (50.0, 1e6)]
    for name in ("causal", "lagged"):
        a, b = runs[0].tracks[name], runs[1].tracks[name]
        np.testing.assert_array_equal(a.t, b.t)
        d_m = np.hypot(a.lat - b.lat, (a.lon - b.lon) * np.cos(a.lat)) * 6.4e6
        assert d_m.max() < tolerance_m, name
        np.testing.assert_allclose(a.v_enu, b.v_enu, atol=1e-6 * tolerance_m / 1e-3)
    assert runs[0].meta["graph_variables"] == runs[1].meta["graph_variables"]


def test_fixed_lag_marginalizing_in_blocks_keeps_the_solution():
    """Marginalizing the keyframes older than the lag 10 s at a time instead of one by one
    (``fixed_lag_block_s``) changes the window (55-s lag: 61 keyframes held at the end against
    56) but, without relinearization, not the estimates or their covariances (noisy 5-min
    stream with map-error states; measured equal to 1e-7 m)."""
    from _paper import paper_scenario

    scenario = paper_scenario(300.0)
    stream, map_db = simulate(scenario, seed=4)
    runs = [modes.run(stream, map_db, graph_config_from_scenario(scenario, lag_s=55.0, fixed_lag_block_s=s),
                      mode="fixed-lag") for s in (1.0, 10.0)]
    assert runs[0].meta["graph_variables"] < runs[1].meta["graph_variables"]
    for name in ("causal", "lagged"):
        a, b = runs[0].tracks[name], runs[1].tracks[name]
        np.testing.assert_array_equal(a.t, b.t)
        assert (np.hypot(a.lat - b.lat, (a.lon - b.lon) * np.cos(a.lat)) * 6.4e6).max() < 1e-4, name
        np.testing.assert_allclose(a.v_enu, b.v_enu, atol=1e-7)
        np.testing.assert_allclose(a.pos_cov_m2, b.pos_cov_m2, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(a.att_cov_rad2, b.att_cov_rad2, rtol=1e-6, atol=1e-18)


@pytest.mark.parametrize("scenario_file", ["paper-as-printed.toml", "paper-nav-grade.toml"])
def test_batch_converges_from_either_start(scenario_file):
    """The batch's Gauss-Newton iterations stop on their criterion (a step changing the
    nonlinear error by less than ``batch_relative_decrease`` of it) before the iteration limit,
    from the fixed-lag solution and from dead reckoning, at the same minimum (10-min streams of
    both paper scenarios: 10 and 0.01 deg/h gyros)."""
    from gravnav_fg.scenario import with_duration

    path = Path(__file__).resolve().parents[2] / "data" / "scenarios" / scenario_file
    scenario = parse_scenario(with_duration(path.read_text(), 600.0, str(path)), path.name)
    stream, map_db = simulate(scenario, seed=1)
    errors = {}
    for batch_init in ("fixed-lag", "dead-reckoning"):
        config = graph_config_from_scenario(scenario, batch_init=batch_init)
        meta = modes.run(stream, map_db, config, mode="batch").meta
        assert meta["converged"] and 1 <= meta["iterations"] < config.batch_iterations, meta
        assert abs(meta["error_decrease"]) < config.batch_relative_decrease, meta
        errors[batch_init] = meta["nonlinear_error"]
        print(scenario_file, batch_init, meta["iterations"], meta["nonlinear_error"])
    # measured on paper-as-printed 862.00 and 861.87 (the gravitation re-set moves the minimum by such amounts)
    assert abs(errors["fixed-lag"] - errors["dead-reckoning"]) < 1e-3 * errors["fixed-lag"], errors


def test_map_error_state_absorbs_a_map_offset():
    """A map 10 mGal off the true field (``[map] offset_mgal``) drags a white-noise gravity
    model off the track; a map-error state with a long correlation length (a near-constant
    map error of 10 mGal sigma) estimates the offset instead, in the EKF (11th state) and in
    the batch smoother (M chain): each estimator's horizontal RMS drops by a third or more
    (20-min paper-nav-grade stream, seed 1)."""
    from gravnav_fg import metrics
    from gravnav_fg.estimators import run_estimator

    text = paper_text(1200.0, map_error=False).replace("[map]\n", "[map]\noffset_mgal = 10.0\n")
    stream, map_db = simulate(parse_scenario(text, "paper-20min-map-offset.toml"), seed=1)
    with_model = text + "\n[estimator.map_error]\nsigma_mgal = 10.0\nlength_km = 1000.0\n"

    def rms(name, scenario_text):
        stream.scenario_text = scenario_text
        sol = run_estimator(name, stream, map_db)
        return float(metrics.rms(metrics.track_errors(sol.tracks[sol.primary], stream.truth).horizontal_m))

    ekf, ekf_map = rms("ekf", text), rms("ekf-map", with_model)
    batch_white, batch_map = rms("batch", text), rms("batch", with_model)
    assert ekf_map < 0.67 * ekf, (ekf_map, ekf)                   # measured 44.3 m vs 73.7 m
    assert batch_map < 0.67 * batch_white, (batch_map, batch_white)   # measured 39.4 m vs 124.9 m



def test_map_error_states_only_where_observed_equal_a_state_per_keyframe(monkeypatch):
    """Map-error states only at gravity keyframes, linked over the distance travelled, give
    the same estimates as a state at every keyframe linked keyframe to keyframe (Gauss-Markov
    transitions compose: phi(d1) phi(d2) = phi(d1 + d2) and the variances add up), in every
    mode (5-min paper-nav-grade stream, gravity every 60 s)."""
    from gravnav_fg.graph import builder as builder_module
    from _paper import paper_scenario

    stream, map_db = simulate(paper_scenario(300.0), seed=8)
    sparse = {mode: modes.run(stream, map_db, mode=mode) for mode in modes.MODES}
    init = builder_module.GraphBuilder.__init__

    def every_keyframe(self, *args, **kwargs):
        init(self, *args, **kwargs)
        assert 0 < self.map_error_kf.sum() < self.n_kf
        self.map_error_kf[:] = True
        self.map_error_head = np.arange(self.n_kf)

    monkeypatch.setattr(builder_module.GraphBuilder, "__init__", every_keyframe)
    for mode, sol in sparse.items():
        dense = modes.run(stream, map_db, mode=mode)
        for name, a in sol.tracks.items():
            b = dense.tracks[name]
            d_m = np.hypot(a.lat - b.lat, (a.lon - b.lon) * np.cos(a.lat)) * 6.4e6
            assert d_m.max() < 1e-3, (mode, name)                  # measured < 0.1 mm
            np.testing.assert_allclose(a.v_enu, b.v_enu, atol=1e-6)


def test_batch_from_the_point_mass_filter_converges_on_the_map_matching_scenario():
    """``batch_init = "pmf"`` on a 15-min map-matching stream with a 2-km initial error: the
    batch starts from the point-mass filter's start track and its Gauss-Newton iterations
    converge, ending inside one map cell of the truth."""
    from gravnav_fg import metrics
    from gravnav_fg.scenario import with_duration, with_value

    path = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "map-matching.toml"
    text = with_value(with_duration(path.read_text(), 900.0, str(path)), "uncertainty", "position_m", 2000.0)
    scenario = parse_scenario(text, path.name)
    stream, map_db = simulate(scenario, seed=5)
    sol = modes.run(stream, map_db, graph_config_from_scenario(scenario, batch_init="pmf"), mode="batch")
    assert sol.meta["batch_init"] == "pmf" and sol.meta["converged"], sol.meta
    err = metrics.track_errors(sol.tracks["smoothed"], stream.truth)
    cell = metrics.map_cell_m(map_db, float(np.mean(stream.truth.lat)))
    assert np.all(np.abs(err.pos_m[-300:]) < cell), err.pos_m[-300:].max(axis=0)


@pytest.fixture(scope="module")
def faulty_stream():
    """A seeded 10-min paper run with an IMU gap and a log dropout."""
    from _paper import paper_scenario

    faults = ("\n[[faults.imu_gap]]\nstart_s = 200.0\nduration_s = 12.0\n"
              "[[faults.log_dropout]]\nstart_s = 300.0\nduration_s = 40.0\n")
    return simulate(paper_scenario(600.0, extra=faults), seed=8)


@pytest.mark.parametrize("mode", ["fixed-lag", "isam2"])
def test_pushing_sample_by_sample_equals_the_file_runner(faulty_stream, mode):
    """The online smoother fed one IMU sample at a time gives the file runner's solution bit
    for bit (every track, innovation and counter), and the causal estimate read while pushing
    is already final and about 1.5 keyframe intervals (at most a depth interval more) behind
    the newest sample; the whole-run builder's keyframes (the batch's) are the pushed ones."""
    from gravnav_fg.graph.builder import GraphBuilder
    from gravnav_fg.online import push, stream_samples

    stream, map_db = faulty_stream
    want = modes.run(stream, map_db, mode=mode)
    scenario = estimator_scenario(stream)
    smoother = modes.OnlineSmoother(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db, scenario, mode)
    early, lag = [], []
    for sample in stream_samples(stream, single=True):
        push(smoother, sample)
        t = sample[1]
        newest = smoother.estimate()
        if newest and len(early) < 300:
            early.append(newest["causal"])
            lag.append(np.max(t) - early[-1].t[0])
    got = smoother.finish()
    assert set(got.tracks) == set(want.tracks) and got.primary == want.primary
    for name, a in want.tracks.items():
        b = got.tracks[name]
        for key in ("t", "lat", "lon", "h", "v_enu", "q_bn", "att_cov_rad2", "pos_cov_m2", "accel_bias_m_s2"):
            assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), (name, key)
    for kind in want.innovations:
        assert np.array_equal(want.innovations[kind].z, got.innovations[kind].z)
    assert want.counters == got.counters
    causal = want.tracks["causal"]
    i = np.searchsorted(causal.t, [e.t[0] for e in early])
    assert np.array_equal(causal.lon[i], [e.lon[0] for e in early])
    config = graph_config_from_scenario(scenario)
    assert max(lag) <= 1.5 * config.dt_kf_s + np.max(np.diff(stream.depth_t)) + 1e-9, max(lag)
    whole = GraphBuilder(stream, map_db, scenario, config)
    assert np.array_equal(whole.kf.t, smoother.builder.kf.t)
    assert np.array_equal(whole.kf.height_mid, smoother.builder.kf.height_mid, equal_nan=True)


def test_online_smoother_refuses_samples_out_of_time_order(faulty_stream):
    stream, map_db = faulty_stream
    smoother = modes.OnlineSmoother(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db,
                                    estimator_scenario(stream))
    smoother.push_depth(stream.imu_t[20], -5.0)
    with pytest.raises(ValueError, match=r"IMU sample at .* s is out of time order"):
        smoother.push_imu(stream.imu_t[:10], stream.imu_dtheta[:10], stream.imu_dv[:10])
    assert smoother.builder.imu_buffer.last == 0          # nothing of the refused block was taken


def test_batch_from_a_saved_fixed_lag_solution_equals_its_own_start(faulty_stream, tmp_path):
    """The batch started from the fixed-lag solution of the same stream, written to a
    solution file and read back (a study's fixed-lag run), gives the batch that runs that
    smoother itself, bit for bit, and counts the given solution's wall time as its own; a
    solution of another estimator or stream is refused."""
    from gravnav_fg.solution import read_solution, write_solution
    from gravnav_fg.stream import stream_head

    stream, map_db = faulty_stream
    want = modes.run(stream, map_db, mode="batch")
    write_solution(modes.run(stream, map_db, mode="fixed-lag"), tmp_path / "fl.nc")
    start = read_solution(tmp_path / "fl.nc")
    got = modes.run(stream, map_db, mode="batch", batch_start=start)
    for key in ("t", "lat", "lon", "h", "v_enu", "q_bn", "pos_cov_m2", "gyro_bias_rad_s"):
        assert np.array_equal(getattr(want.tracks["smoothed"], key), getattr(got.tracks["smoothed"], key),
                              equal_nan=True), key
    assert want.counters == got.counters and want.meta["iterations"] == got.meta["iterations"]
    assert got.meta["start_given"] and not want.meta["start_given"]
    assert got.meta["init_wall_s"] >= start.wall_time_s and got.wall_time_s > start.wall_time_s
    with pytest.raises(ValueError, match="fixed-lag solution of the same stream"):
        modes.run(stream_head(stream, 300.0), map_db, mode="batch", batch_start=start)
    with pytest.raises(ValueError, match="fixed-lag solution"):
        modes.run(stream, map_db, mode="batch", batch_start=want)


@pytest.fixture(scope="module")
def field_and_along_track_batches():
    """Three seeded 20-min paper streams (a straight track: nothing revisited), each smoothed
    by the batch with the along-track map-error model and with the field model, both from the
    same fixed-lag start, and with the field but without its gradient in the gravity factors'
    pose Jacobian (``"field, no gradient"``); with the true field and the map."""
    from _paper import paper_scenario
    from gravnav_fg.estimators import run_estimator
    from gravnav_fg.gravity.error_field import NodeLattice
    from gravnav_fg.simulation import build_field_and_map

    def without_gradient(lattice, corners, lat_rad, lon_rad):
        weights, d_weights = bilinear(lattice, corners, lat_rad, lon_rad)
        return weights, np.zeros_like(d_weights)

    bilinear = NodeLattice.bilinear
    scenario = paper_scenario(1200.0, map_error=False, extra=MAP_ERROR)
    out = []
    for seed in (1, 2, 3):
        stream, map_db = simulate(scenario, seed=seed)
        start = run_estimator("fixed-lag", stream, map_db)
        sols = {model: run_estimator("batch", stream, map_db, config={"map_error": {"model": model}}, start=start)
                for model in ("along-track", "field")}
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(NodeLattice, "bilinear", without_gradient)
            sols["field, no gradient"] = run_estimator("batch", stream, map_db, config={"map_error": {"model": "field"}},
                                                       start=start)
        out.append((stream, map_db, build_field_and_map(scenario, stream.truth)[0], sols))
    return out


def test_on_a_straight_track_the_field_and_along_track_models_agree(field_and_along_track_batches):
    """Nothing is revisited, so the two map-error models must give nearly the same positions:
    RMS difference median < 2 m, each run < 5 m (measured 0.65, 1.19 and 3.77 m; position
    1-sigma 143 m). What remains is one structural difference: the field's error depends on
    the position, so its estimated gradient enters the gravity factor's pose Jacobian, which
    the along-track state does not; without that term every run is within 2 m (measured 0.29,
    1.00 and 1.16 m). Both converge; the field run carries its nodes and says which model it
    had."""
    from gravnav_fg import metrics

    differences, without_gradient = [], []
    for stream, map_db, _, sols in field_and_along_track_batches:
        assert all(s.meta["converged"] for s in sols.values())
        assert sols["field"].meta["map_error_model"] == "field" and sols["along-track"].meta["map_error_model"] == "along-track"
        nodes = sols["field"].map_error_nodes
        assert len(nodes["mgal"]) == sols["field"].meta["map_error_field"]["nodes"] > 100
        # informed near the track; above the prior only at the lattice's free edge (< 1.8 x at its corners)
        assert 0 < nodes["sigma_mgal"].min() < 0.9 * 3.7 and nodes["sigma_mgal"].max() < 1.9 * 3.7
        e = {m: metrics.track_errors(s.tracks["smoothed"], stream.truth).pos_m for m, s in sols.items()}
        for model, out in (("field", differences), ("field, no gradient", without_gradient)):
            out.append(metrics.rms(np.hypot(*(e[model] - e["along-track"]).T)))
    assert np.median(differences) < 2.0 and max(differences) < 5.0, differences
    assert max(without_gradient) < 2.0, without_gradient


def test_online_smoothers_with_the_field_agree_with_their_along_track_runs_on_a_straight_track():
    """The fixed-lag and isam2 smoothers grow the field's nodes as they go
    (:mod:`gravnav_fg.graph.field_nodes`): on three straight 20-min paper streams their primary
    tracks with either map-error model differ by an RMS of median < 3 m, each run < 5 m
    (measured: fixed-lag 2.12, 1.01, 2.31 m; isam2 3.86, 0.76, 1.16 m; position 1-sigma about
    140 m). The fixed-lag window holds a bounded node set; both report every node, the
    fixed-lag smoother each as it left the window: the same lattice points as isam2's, their
    estimates within a tenth of their RMS of isam2's whole-run ones and most 1-sigma within 1 %
    (nothing is revisited, so little is learnt of a node after it left)."""
    from _paper import paper_scenario
    from gravnav_fg import metrics
    from gravnav_fg.estimators import run_estimator

    scenario = paper_scenario(1200.0, map_error=False, extra=MAP_ERROR)
    differences = {"fixed-lag": [], "isam2": []}
    for seed in (1, 2, 3):
        stream, map_db = simulate(scenario, seed=seed)
        nodes = {}
        for name, diffs in differences.items():
            sols = {model: run_estimator(name, stream, map_db, config={"map_error": {"model": model}})
                    for model in ("along-track", "field")}
            assert sols["field"].meta["map_error_model"] == "field"
            e = {m: metrics.track_errors(s.tracks[s.primary], stream.truth).pos_m for m, s in sols.items()}
            diffs.append(metrics.rms(np.hypot(*(e["field"] - e["along-track"]).T)))
            nodes[name] = sols["field"].map_error_nodes
            assert len(nodes[name]["mgal"]) == sols["field"].meta["map_error_field"]["nodes"] > 100
            if name == "fixed-lag":    # the window: 60 s of keyframes and the nodes within the margin of them
                assert sols["field"].meta["graph_variables"] < sols["along-track"].meta["graph_variables"] + 400
        # nothing revisited: the fixed-lag smoother made the nodes isam2 made, each once; its
        # estimates as they left the window are near the whole run's
        for key in ("lat_deg", "lon_deg"):
            np.testing.assert_allclose(np.sort(nodes["fixed-lag"][key]), np.sort(nodes["isam2"][key]))
        order = [np.lexsort((n["lon_deg"], n["lat_deg"])) for n in (nodes["fixed-lag"], nodes["isam2"])]
        mgal, sigma = ([n[key][o] for n, o in zip((nodes["fixed-lag"], nodes["isam2"]), order)]
                       for key in ("mgal", "sigma_mgal"))
        assert metrics.rms(mgal[0] - mgal[1]) < 0.1 * metrics.rms(mgal[1])    # measured 0.015-0.028 of 0.53 mGal
        # 1-sigma (2.5-3.7 mGal) alike for most nodes; a node at the margin's edge that the track's
        # wiggle let go and made again has its latest node's, less informed, 1-sigma
        assert np.median(np.abs(sigma[0] / sigma[1] - 1)) < 0.01
    for name, diffs in differences.items():
        assert np.median(diffs) < 3.0 and max(diffs) < 5.0, (name, diffs)


def test_the_corrected_map_is_better_than_the_map_over_the_surveyed_cells(field_and_along_track_batches):
    """Every run: the map minus the batch's estimated field has a lower RMS error (against the
    true field) over the map cells the track crossed than the map (measured 2.95 mGal before,
    2.73, 2.83 and 2.51 after)."""
    from gravnav_fg.gravity import correction

    for stream, map_db, field, sols in field_and_along_track_batches:
        corrected, sigma = correction.corrected_map(map_db, sols["field"])
        lat, lon = correction.surveyed_points(stream.truth, map_db)
        assert correction.map_rms(corrected, field, lat, lon) < correction.map_rms(map_db, field, lat, lon)
        assert sigma.shape == corrected.values_mgal.shape and sigma.min() < 3.7 and sigma.max() == pytest.approx(3.7)


def test_five_second_keyframes_keep_the_accuracy_of_one_second_ones():
    """The keyframe interval ``dt_kf_s`` sets the smoothers' cost (an update, marginals and
    factors per keyframe), not their information: gravity enters once per
    ``gravity_interval_s`` (60 s) and a keyframe's log readings are averaged with sigma /
    sqrt(n). On three seeded 20-min paper streams the fixed-lag, isam2 and batch primary
    tracks (the batch from the same keyframes' fixed-lag start) with 5-s keyframes have each
    run's horizontal RMS within 1 % of the 1-s run's and the same fraction of epochs with
    their position NEES inside the single-run band, within 0.02 (measured: RMS within 0.4 %,
    fractions equal)."""
    from _paper import paper_scenario
    from gravnav_fg import metrics
    from gravnav_fg.estimators import run_estimator

    scenario = paper_scenario(1200.0)
    for seed in (1, 2, 3):
        stream, map_db = simulate(scenario, seed=seed)
        solutions = {}
        for dt in (1.0, 5.0):
            config = {"graph": {"dt_kf_s": dt}}
            for name in ("fixed-lag", "isam2"):
                solutions[name, dt] = run_estimator(name, stream, map_db, config=config)
            solutions["batch", dt] = run_estimator("batch", stream, map_db, config=config,
                                                   start=solutions["fixed-lag", dt])
        for name in ("fixed-lag", "isam2", "batch"):
            errors = {}
            for dt in (1.0, 5.0):
                sol = solutions[name, dt]
                assert sol.meta["dt_kf_s"] == dt
                errors[dt] = metrics.track_errors(sol.tracks[sol.primary], stream.truth)
            rms = {dt: metrics.rms(e.horizontal_m) for dt, e in errors.items()}
            inside = {dt: metrics.fraction_inside(e.nees_pos[np.isfinite(e.nees_pos)], metrics.chi2_band(2))
                      for dt, e in errors.items()}
            print(seed, name, rms, inside, {dt: np.nanmean(e.nees_pos) for dt, e in errors.items()})
            assert abs(rms[5.0] / rms[1.0] - 1.0) < 0.01 and abs(inside[5.0] - inside[1.0]) < 0.02, \
                (seed, name, rms, inside)
