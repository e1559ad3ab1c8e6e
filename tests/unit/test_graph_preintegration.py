"""Rotating-Earth preintegration in ECEF: error-free IMU increments must reproduce the truth.

Three truths: a stationary vehicle and a vehicle running east along a parallel at 20 m/s
(both analytic: the body rates and specific force are constant in body axes, since the whole
configuration turns rigidly about the Earth's axis and normal gravity is axisymmetric), and the
trajectory generator's manoeuvre scenario and a straight 20 m/s leg (paper scenario).
"""

import gtsam
import numpy as np
import pytest

from gravnav_fg import earth, noise
from gravnav_fg.attitude import dcm_from_euler, quat_from_dcm
from gravnav_fg.graph import preintegration as pre
from gravnav_fg.scenario import ImuSpec, load_scenario, parse_scenario
from gravnav_fg.trajectory import generate_truth

ZERO_BIAS = gtsam.imuBias.ConstantBias()
IMU = noise.imu_noise(ImuSpec())
LAT, LON, H = np.radians(30.7), np.radians(124.2), -20.0


def test_navstate_conversion_round_trip():
    q = quat_from_dcm(dcm_from_euler(2.0, 0.1, -0.2))
    v = np.array([3.0, -4.0, 0.5])
    state = pre.navstate_from_geodetic(LAT, LON, H, v, q)
    lat, lon, h, v2, q2 = pre.geodetic_from_navstate(state)
    assert (lat, lon, h) == pytest.approx((LAT, LON, H), abs=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-12)
    np.testing.assert_allclose(q2, q, atol=1e-12)
    # R = C_n^e C_b^n: the body y axis (forward) at heading 2 rad points along sin/cos of it
    fwd = earth.enu_to_ecef_matrix(LAT, LON).T @ state.attitude().matrix()[:, 1]
    np.testing.assert_allclose(fwd[:2] / np.hypot(*fwd[:2]), [np.sin(2.0), np.cos(2.0)], atol=1e-12)


def rigid_rotation_case(v_east):
    """Truth function and constant per-sample (omega, acc) of a vehicle at constant height
    moving east along the parallel at ``v_east`` (m/s), heading east, level."""
    r_m, r_n = earth.radii(LAT)
    lon_rate = v_east / ((r_n + H) * np.cos(LAT))
    q = quat_from_dcm(dcm_from_euler(np.pi / 2, 0.0, 0.0))

    def truth(t):
        return pre.navstate_from_geodetic(LAT, LON + lon_rate * t, H, np.array([v_east, 0.0, 0.0]), q)

    s0 = truth(0.0)
    rot = s0.attitude().matrix()
    w_inertial = np.array([0.0, 0.0, earth.OMEGA_IE + lon_rate])
    f_e = np.cross(w_inertial, np.cross(w_inertial, s0.position())) - earth.gravitation_ecef(LAT, LON, H)
    return truth, rot.T @ w_inertial, rot.T @ f_e


def horizontal_vertical_error(state, truth_state):
    lat, lon, _ = earth.ecef_to_geodetic(*truth_state.position())
    d = earth.enu_to_ecef_matrix(lat, lon).T @ (state.position() - truth_state.position())
    return np.hypot(d[0], d[1]), abs(d[2])


def constant_pim(omega_b, f_b, n=100, dt=0.01, compensate=True):
    dtheta, dv = np.tile(omega_b * dt, (n, 1)), np.tile(f_b * dt, (n, 1))
    params = pre.interval_params(IMU, np.zeros(3))
    if compensate:
        return params, pre.preintegrate_increments(params, dtheta, dv, dt)
    return params, pre.preintegrate(params, dtheta / dt, dv / dt, np.full(n, dt))


def test_stationary_60s_earth_rate_and_rotation_compensation():
    truth, omega_b, f_b = rigid_rotation_case(0.0)
    s0 = truth(0.0)
    errors = {}
    for compensate in (True, False):
        params, pim = constant_pim(omega_b, f_b, n=6000, compensate=compensate)
        errors[compensate] = np.linalg.norm(pre.predict_interval(s0, params, pim).position() - s0.position())
    assert errors[True] < 1e-5           # measured 3e-7 m
    # without rotation compensation: 1/2 (omega_ie x g) dt per sample -> ~5.5 mm in 60 s
    assert 3e-3 < errors[False] < 8e-3
    params, pim = constant_pim(omega_b, f_b, n=6000)
    params.setOmegaCoriolis(np.zeros(3))
    params.n_gravity = earth.gravitation_ecef(LAT, LON, H)
    assert np.linalg.norm(pim.predict(s0, ZERO_BIAS).position() - s0.position()) > 1.0


def test_eastward_20ms_midpoint_gravitation_and_300min_chain():
    truth, omega_b, f_b = rigid_rotation_case(20.0)
    params, pim = constant_pim(omega_b, f_b)       # identical increments every 1-s interval
    # predicted position error per interval of G^e held at its midpoint value: its equatorial
    # component |G| cos(phi) turns at the longitude rate v / ((R_N + h) cos(phi)), and a
    # linearly varying acceleration gives T^3/12 times that rate of change (T = 1 s)
    r_n = earth.radii(LAT)[1]
    per_interval = np.linalg.norm(earth.gravitation_ecef(LAT, LON, H)) * 20.0 / (r_n + H) / 12.0
    state, state_start = truth(0.0), truth(0.0)
    for k in range(60):
        state = pre.predict_interval(state, params, pim)
        params.n_gravity = pre.gravitation_at(state_start.position())
        state_start = pim.predict(state_start, ZERO_BIAS)
    horiz, vert = horizontal_vertical_error(state, truth(60.0))
    assert horiz == pytest.approx(60 * per_interval, rel=0.1)     # 1.5e-4 m
    assert vert < 1e-5
    # G^e at the interval start instead: a velocity error per interval, 100x worse here
    assert horizontal_vertical_error(state_start, truth(60.0))[0] > 50 * horiz
    # 300 min chained (each interval from the previous prediction), G^e at the depth sensor's
    # height; fully open loop for comparison over 2 h (the vertical channel diverges)
    aided, free = truth(0.0), truth(0.0)
    worst = 0.0
    for k in range(1, 18001):
        aided = pre.predict_interval(aided, params, pim, height=H)
        if k <= 7200:
            free = pre.predict_interval(free, params, pim)
        if k % 600 == 0:
            worst = max(worst, np.linalg.norm(aided.position() - truth(float(k)).position()))
    assert worst < 5e-3                                            # measured 2 mm
    free_h, free_v = horizontal_vertical_error(free, truth(7200.0))
    assert free_v > 0.1 and free_v > 10 * free_h


def test_gravitation_gradient_in_the_imu_factor_jacobian():
    """The CustomFactor's pose Jacobians against central differences of its own error (whose
    G^e follows the perturbed midpoint), 10-s interval running east at 20 m/s: the gradient
    term (absent from the plain CombinedImuFactor's Jacobian) is recovered to 0.1 % (measured
    0.008 %)."""
    from gravnav_fg.graph.builder import B, V, X

    truth, omega_b, f_b = rigid_rotation_case(20.0)
    params, pim = constant_pim(omega_b, f_b, n=1000)
    start, end = truth(0.0), truth(10.0)
    values = gtsam.Values()
    for k, state in enumerate((start, end)):
        values.insert(X(k), state.pose())
        values.insert(V(k), state.velocity())
        values.insert(B(k), ZERO_BIAS)
    plain = gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), pim)
    factor = pre.with_gravitation_gradient(plain, params, height=H)
    analytic = factor.linearize(values).jacobian()[0]
    plain_jacobian = plain.linearize(values).jacobian()[0]
    for key, first in ((X(0), 0), (X(1), 9)):
        pose = values.atPose3(key)
        numeric = np.empty((15, 6))
        for d, step in enumerate(np.eye(6) * np.r_[1e-6, 1e-6, 1e-6, 0.1, 0.1, 0.1]):
            errors = []
            for sign in (1, -1):
                shifted = gtsam.Values(values)
                shifted.update(key, pose.retract(sign * step))
                errors.append(factor.whitenedError(shifted))
            numeric[:, d] = (errors[0] - errors[1]) / (2 * step[d])
        gradient_term = analytic[:, first + 3:first + 6] - plain_jacobian[:, first + 3:first + 6]
        numeric_term = numeric[:, 3:] - plain_jacobian[:, first + 3:first + 6]
        # a metre along the chord moves the whitened error by ~24 sigma through G^e alone
        assert np.abs(gradient_term).max() > 1.0
        np.testing.assert_allclose(numeric_term, gradient_term, atol=1e-3 * np.abs(gradient_term).max())
        np.testing.assert_allclose(numeric[:, :3], analytic[:, first:first + 3],
                                   atol=1e-4 * np.abs(analytic[:, first:first + 3]).max())


@pytest.fixture(scope="module")
def manoeuvre():
    sc = load_scenario("data/scenarios/manoeuvre.toml")
    return generate_truth(sc), noise.imu_noise(sc.imu)


def truth_state(tr, k):
    return pre.navstate_from_geodetic(tr.lat[k], tr.lon[k], tr.h[k], tr.v_enu[k], tr.q_bn[k])


def chain(tr, imu, k0, n_kf, compensate=True, depth=True, report_every=None, imu_step=1):
    """Chained keyframe-to-keyframe prediction over n_kf 1-s intervals from the true state at
    sample k0 (open loop: each interval starts from the previous prediction), the IMU
    integrated in steps of ``imu_step`` samples. Returns the final position error norm (m) and
    the largest at every ``report_every`` keyframes."""
    step = int(round(tr.imu_rate_hz))
    dt = 1.0 / tr.imu_rate_hz
    state, worst = truth_state(tr, k0), 0.0
    for j in range(n_kf):
        a, b = k0 + j * step, k0 + (j + 1) * step
        params = pre.interval_params(imu, np.zeros(3))
        if not compensate:
            pim = pre.preintegrate(params, tr.dtheta[a:b] / dt, tr.dv[a:b] / dt, np.full(b - a, dt))
        else:
            pim = pre.preintegrate_increments(params, tr.dtheta[a:b], tr.dv[a:b], dt, imu_step)
        state = pre.predict_interval(state, params, pim, height=tr.h[(a + b) // 2] if depth else None)
        if report_every and (j + 1) % report_every == 0:
            worst = max(worst, np.linalg.norm(state.position() - truth_state(tr, b).position()))
    final = np.linalg.norm(state.position() - truth_state(tr, k0 + n_kf * step).position())
    return final, max(worst, final)


@pytest.mark.parametrize("t0", [0.0, 740.0, 830.0, 2894.0, 13970.0, 14100.0])
def test_manoeuvre_60s_from_truth(manoeuvre, t0):
    """Cruise, turn (1 deg/s), dive, turn (-0.5 deg/s), 2 deg/s turn: 60 s from the truth."""
    tr, imu = manoeuvre
    k0 = int(t0 * tr.imu_rate_hz)
    err, _ = chain(tr, imu, k0, 60, depth=False)
    assert err < 2e-4                                              # measured <= 1.1e-4 m
    if t0 in (740.0, 830.0):
        # rates from increments without rotation compensation: 2.7 cm / 12 cm here
        assert chain(tr, imu, k0, 60, compensate=False, depth=False)[0] > 1e-2


@pytest.mark.parametrize("t0", [0.0, 740.0, 830.0, 2894.0, 13970.0, 14100.0])
def test_manoeuvre_60s_in_0p1s_steps(manoeuvre, t0):
    """The graph's default feed, ten samples per GTSAM step: in the turns the steps' constant
    acceleration (the centripetal one turns with the body within 0.1 s) adds up to 0.3 mm a
    minute to the single samples' 0.1 mm; the paper accelerometer's white noise alone moves the
    position by about 1 m a minute."""
    tr, imu = manoeuvre
    k0 = int(t0 * tr.imu_rate_hz)
    err, _ = chain(tr, imu, k0, 60, depth=False, imu_step=10)
    assert err < 5e-4                                              # measured <= 4.4e-4 m (2 deg/s turn)


def test_steps_reproduce_single_samples(manoeuvre):
    """1-s intervals through the manoeuvres, with a bias to linearize at: steps of 10 samples
    against single samples."""
    tr, imu = manoeuvre
    dt, worst = 1.0 / tr.imu_rate_hz, np.zeros(3)
    bias = gtsam.imuBias.ConstantBias(np.array([2e-3, -1e-3, 3e-3]), np.array([1e-6, -2e-6, 5e-7]))
    for a in range(0, len(tr.dtheta) - 100, 100 * 37):
        dtheta, dv = tr.dtheta[a:a + 100], tr.dv[a:a + 100]
        params = pre.interval_params(imu, np.zeros(3))
        single, steps = (pre.preintegrate_increments(params, dtheta, dv, dt, n, bias) for n in (1, 10))
        worst = np.maximum(worst, [np.linalg.norm(gtsam.Rot3.Logmap(single.deltaRij().between(steps.deltaRij()))),
                                   np.linalg.norm(single.deltaVij() - steps.deltaVij()),
                                   np.linalg.norm(single.deltaPij() - steps.deltaPij())])
    assert worst[0] < 1e-14 and worst[1] < 1e-12 and worst[2] < 1e-4     # measured 5e-17 rad, 2e-14 m/s, 8 um


def coning_increments(half_angle_rad, period_s, seconds, rate_hz=100.0):
    """Exact rotation increments of a body whose z axis circles a cone about the vertical
    (C(t) = Rz(W t) Rx(half angle) Rz(-W t)), and the C(0)^T C(end) they compose to."""
    w = 2 * np.pi / period_s
    attitude = [gtsam.Rot3.Rz(w * t).compose(gtsam.Rot3.Rx(half_angle_rad)).compose(gtsam.Rot3.Rz(-w * t))
                for t in np.arange(int(seconds * rate_hz) + 1) / rate_hz]
    dtheta = np.array([gtsam.Rot3.Logmap(a.between(b)) for a, b in zip(attitude[:-1], attitude[1:])])
    return dtheta, attitude[0].between(attitude[-1])


def test_coning_is_integrated_exactly():
    """A 5-deg cone every 10 s (a rolling and pitching hull) over a 5-s interval: the rates
    make GTSAM's first-order tangent-space update land on the composed rotation, for single
    samples and 0.1-s steps alike; rates held at dtheta / dt drift by 0.04 deg/h."""
    dtheta, truth = coning_increments(np.radians(5.0), 10.0, 5.0)
    dv, dt = np.zeros_like(dtheta), 0.01
    params = pre.interval_params(IMU, np.zeros(3))

    def error(pim):
        return np.linalg.norm(gtsam.Rot3.Logmap(truth.between(pim.deltaRij())))

    held = pre.preintegrate(params, dtheta / dt, dv, np.full(len(dtheta), dt))
    assert 5e-7 < error(held) < 2e-6                                        # measured 8.8e-7 rad in 5 s
    for n in (1, 10):
        assert error(pre.preintegrate_increments(params, dtheta, dv, dt, n)) < 1e-14     # measured 7e-16 rad


def test_manoeuvre_chained_prediction(manoeuvre):
    """The first 50 min (cruise, acceleration, turn, dive, cruise, turn) chained open loop.
    The full 300 min is run by ``experiments/bench_smoother.py --proof`` (6 mm, too slow for
    a unit test: 1.8 million GTSAM integration calls)."""
    tr, imu = manoeuvre
    final, worst = chain(tr, imu, 0, 3000, report_every=300, imu_step=10)
    assert final < 0.01 and worst < 0.01                           # measured 0.2 mm, 1.6 mm


def test_straight_20ms_leg_60s():
    text = open("data/scenarios/paper-nav-grade.toml", encoding="utf-8").read()
    sc = parse_scenario(text.replace("duration_s = 18000.0\n\n[initial]", "duration_s = 120.0\n\n[initial]", 1))
    tr = generate_truth(sc)
    err, _ = chain(tr, noise.imu_noise(sc.imu), 0, 60, depth=False)
    assert err < 3e-4                                              # midpoint G^e: 1.5e-4 m
