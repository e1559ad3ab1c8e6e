"""The EKFs on simulated streams (the paper's 10 states, ``ekf-full`` with the factor graph's
model): closure, consistency of every state group, and the gain over free inertial."""

import numpy as np
import pytest

from gravnav_fg import metrics
from gravnav_fg.ekf.filter import EkfConfig, _update_kernel, run_ekf
from gravnav_fg.estimators import run_estimator
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.sins import SinsState, correct_packed, pack_state
from gravnav_fg.trajectory import generate_truth

from _paper import paper_scenario as _scenario


@pytest.mark.parametrize("n_meas", [1, 2])
def test_joseph_update_is_the_information_form_posterior_and_gates(n_meas):
    """P+ = (P^-1 + H^T R^-1 H)^-1 and dx = P+ H^T R^-1 z (the information form, an independent
    derivation of the Kalman update), dx fed back into the SINS state; a z beyond the gate
    leaves P and the state untouched."""
    rng = np.random.default_rng(7)
    root = rng.normal(size=(13, 13))
    p = root @ root.T + 13 * np.eye(13)
    h = rng.normal(size=(n_meas, 13))
    r = np.diag(rng.uniform(0.5, 2.0, n_meas))
    z = rng.normal(size=n_meas)
    x = pack_state(SinsState(q_bn=np.array([1.0, 0.0, 0.0, 0.0]), v_enu=np.array([3.0, 4.0, 0.1]), lat=0.5, lon=1.0,
                             h=-10.0))
    x_post, post, s, accepted, dx = _update_kernel(x, p, h, r, z, 1e9, True)
    info = np.linalg.inv(np.linalg.inv(p) + h.T @ np.linalg.inv(r) @ h)
    assert accepted
    np.testing.assert_allclose(s, h @ p @ h.T + r, rtol=1e-12)
    np.testing.assert_allclose(post, info, rtol=0, atol=1e-10 * np.abs(info).max())
    np.testing.assert_allclose(dx, info @ h.T @ np.linalg.solve(r, z), rtol=0, atol=1e-10 * np.abs(dx).max())
    np.testing.assert_array_equal(x_post, correct_packed(x, dx[0:3], dx[3:5], dx[5], dx[6], dx[7:10], dx[10:13]))
    nis = float(z @ np.linalg.solve(s, z))
    x_same, same, _, accepted, dx = _update_kernel(x, p, h, r, z, 0.999 * nis, True)
    assert not accepted and np.array_equal(same, p) and np.array_equal(x_same, x) and not dx.any()


@pytest.mark.parametrize("model", ["paper", "full"])
def test_error_free_sensors_and_exact_map_stay_on_truth(model):
    scenario = _scenario(18000.0, error_free=True)
    truth = generate_truth(scenario)
    _, map_db = build_field_and_map(scenario, truth)

    def exact_field(lat, lon):
        return map_db.anomaly(lat, lon, method="bilinear")[0]

    stream, _ = simulate(scenario, seed=3, field_and_map=(exact_field, map_db), truth=truth)
    sol = run_ekf(stream, map_db, EkfConfig(gravity_interval_s=1.0, model=model))
    err = metrics.track_errors(sol.tracks["filtered"], stream.truth)
    assert err.horizontal_m.max() < 10.0
    # Noise-free innovations are zero up to the mechanization's numerical error.
    gz = sol.innovations["gravity"].z[:, 0]
    assert abs(gz.mean()) < 1e-3 * 1e-5 and np.abs(gz).max() < 0.05e-5      # mGal-level
    lz = sol.innovations["log"].z
    assert np.all(np.abs(lz.mean(axis=0)) < 1e-5) and np.abs(lz).max() < 1e-4
    assert sol.counters["gravity_outside_map"] == 0


def test_ekf_full_carries_the_graph_model():
    """``ekf-full``: 13 navigation states plus the map error (14 with the scenario's map-error
    model); its bias priors are the factor graph's (:func:`gravnav_fg.noise.imu_noise`) and its
    level prior is the scenario's, not widened by the accelerometer bias as the paper's is."""
    from gravnav_fg import noise
    from gravnav_fg.errors import ScenarioError

    scenario = _scenario(120.0)
    stream, map_db = simulate(scenario, seed=5)
    full, paper = run_estimator("ekf-full", stream, map_db), run_estimator("ekf", stream, map_db)
    assert full.estimator == "ekf-full" and full.meta["model"] == "full" and full.meta["states"] == 14
    sigma0 = full.tracks["filtered"].extra["sigma_state"][0]
    imu = noise.imu_noise(scenario.imu)
    assert sigma0.shape == (14,)
    np.testing.assert_allclose(sigma0[10:13], imu.accel_bias_sigma, rtol=0.05)   # barely observed in 1 s
    arcmin = np.pi / 180 / 60
    assert sigma0[0] < 0.51 * arcmin < paper.tracks["filtered"].extra["sigma_state"][0][0]
    stream.scenario_text = _scenario(60.0, extra="\n[estimator.ekf]\nmarkov_tau_s = 600.0\n").text
    with pytest.raises(ScenarioError, match=r"estimator\.ekf\.markov_tau_s: .*paper model only"):
        run_estimator("ekf-full", stream, map_db)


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



def test_a_position_fix_moves_the_filter_onto_it_and_holds_the_gravimeter_until_then():
    """A 5-m fix 400 m east of the truth at t = 180 s on a 100-m prior: right after it the EKF
    is within 15 m of the fix, its position sigma near the fix's (the Kalman combination of
    ~100 m and 5 m: 5.0 m), and it fuses only the gravimeter samples after the fix."""
    from gravnav_fg.measurements import PositionFix, gravity_sample_mask

    stream, map_db = simulate(_scenario(600.0), seed=2)
    truth = stream.truth
    j = int(np.searchsorted(truth.t, stream.nav_init.t0 + 180.0))
    r_n = 6.38e6
    fix = PositionFix(t_s=float(truth.t[j]), lat=float(truth.lat[j]),
                      lon=float(truth.lon[j] + 400.0 / (r_n * np.cos(truth.lat[j]))), cov_en_m2=np.eye(2) * 25.0)
    sol = run_ekf(stream, map_db, fix=fix)
    track = sol.tracks["filtered"]
    i = int(np.searchsorted(track.t, fix.t_s))
    d_en = metrics.position_error_m(track.lat[i:i + 1], track.lon[i:i + 1], fix.lat, fix.lon, track.h[i])[0]
    assert np.hypot(*d_en) < 15.0, d_en
    assert np.sqrt(track.pos_cov_m2[i, 0, 0]) == pytest.approx(5.0, rel=0.05)
    keep = gravity_sample_mask(stream.grav_t - stream.nav_init.t0, 60.0)
    assert sol.counters["position_fixes"] == 1
    assert sol.counters["gravity_updates"] + sol.counters["gravity_rejected"] == np.sum(stream.grav_t[keep] > fix.t_s)


@pytest.fixture(scope="module")
def faulty_stream():
    """A seeded 10-min paper run with an IMU gap and a log dropout (the online filter must
    bridge both as the file runner does)."""
    faults = ("\n[[faults.imu_gap]]\nstart_s = 200.0\nduration_s = 12.0\n"
              "[[faults.log_dropout]]\nstart_s = 300.0\nduration_s = 40.0\n")
    return simulate(_scenario(600.0, extra=faults), seed=8)


@pytest.mark.parametrize("name", ["ekf", "ekf-map", "ekf-full"])
def test_pushing_sample_by_sample_equals_the_file_runner(faulty_stream, name):
    """The online interface fed one IMU sample at a time gives the file runner's solution bit
    for bit, and the estimate read while pushing is already final (causal) and at most one
    depth interval plus one propagation step behind the newest sample."""
    from gravnav_fg.ekf.filter import Ekf
    from gravnav_fg.online import push, stream_samples
    from gravnav_fg.start import estimator_scenario

    stream, map_db = faulty_stream
    want = run_estimator(name, stream, map_db)
    scenario = estimator_scenario(stream)
    config = {"ekf": EkfConfig(), "ekf-map": EkfConfig(map_error_state=True),
              "ekf-full": EkfConfig(model="full", map_error_state=True)}[name]
    filt = Ekf(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db, scenario, config)
    early, lag = [], []
    for sample in stream_samples(stream, single=True):
        push(filt, sample)
        t = sample[1]
        if len(early) < 500 and len(filt.rec):
            early.append(filt.estimate())
            lag.append(np.max(t) - early[-1].t[0])
    got = filt.finish()
    a, b = want.tracks["filtered"], got.tracks["filtered"]
    for key in ("t", "lat", "lon", "h", "v_enu", "q_bn", "att_cov_rad2", "pos_cov_m2", "gyro_bias_rad_s"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert np.array_equal(a.extra["sigma_state"], b.extra["sigma_state"])
    for kind in ("gravity", "log"):
        assert np.array_equal(want.innovations[kind].z, got.innovations[kind].z)
    assert want.counters == got.counters and got.counters["imu_gap_s"] == pytest.approx(12.0)
    i = np.searchsorted(a.t, [e.t[0] for e in early])
    assert np.array_equal(a.lat[i], [e.lat[0] for e in early]) and np.array_equal(a.pos_cov_m2[i],
                                                                                  [e.pos_cov_m2[0] for e in early])
    depth_interval = np.max(np.diff(stream.depth_t))
    assert max(lag) <= depth_interval + 1.0 + 1e-9, max(lag)


def test_pushing_out_of_time_order_is_refused_with_the_sensor_named(faulty_stream):
    from gravnav_fg.ekf.filter import Ekf
    from gravnav_fg.start import estimator_scenario

    stream, map_db = faulty_stream
    filt = Ekf(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db, estimator_scenario(stream))
    filt.push_imu(stream.imu_t[:50], stream.imu_dtheta[:50], stream.imu_dv[:50])
    with pytest.raises(ValueError, match=r"log sample at .* s is out of time order"):
        filt.push_log(stream.imu_t[10], stream.log_v[0])
