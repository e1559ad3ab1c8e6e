"""Tests of the strapdown mechanization: closure on exact increments, error periods
(Schuler, Foucault, Earth rate), coning, restartability and the correction sign convention."""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from gravnav_fg import earth, sins, trajectory
from gravnav_fg.attitude import dcm_from_euler, dcm_from_quat, quat_from_dcm
from gravnav_fg.scenario import load_scenario

LAT = np.radians(30.7)
LON = np.radians(124.2)
C0 = dcm_from_euler(np.radians(37.0), np.radians(3.0), np.radians(-5.0))
Q0 = quat_from_dcm(C0)


def qmul(p, q):
    """Hamilton product, vectorized (test-side copy, independent of the kernel's)."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw],
                    -1)


def stationary_increments(dt, n, h=0.0, gyro_error_enu=(0, 0, 0), accel_error_body=(0, 0, 0)):
    """Ideal increments of an IMU at rest at (LAT, h) with attitude C0, plus constant errors.

    omega_ib^b = C_n^b omega_ie^n and f^b = C_n^b (0, 0, gamma) are constant, so the
    increments are exactly rate * dt.
    """
    w_ie = np.array(earth.earth_rate_enu(LAT))
    f_n = np.array([0.0, 0.0, earth.normal_gravity(LAT, h)])
    dtheta = np.tile(C0.T @ (w_ie + np.asarray(gyro_error_enu)) * dt, (n, 1))
    dv = np.tile((C0.T @ f_n + np.asarray(accel_error_body)) * dt, (n, 1))
    return dtheta, dv, np.full(n + 1, h)


def fresh_state(h=0.0, q=Q0):
    return sins.SinsState(q_bn=np.array(q, float), v_enu=np.zeros(3), lat=LAT, lon=LON, h=h)


def horizontal_error_m(hist, lat, lon):
    r_m, r_n = earth.radii(lat)
    return np.hypot((hist.lat - lat) * r_m, (hist.lon - lon) * r_n * np.cos(lat))


def test_stationary_closure_2h():
    dt, n = 0.01, 720_000
    dtheta, dv, heights = stationary_increments(dt, n, h=-20.0)
    state, hist = sins.mechanize(fresh_state(-20.0), dtheta, dv, heights, dt, record_every=1000)
    assert np.max(horizontal_error_m(hist, LAT, LON)) < 1e-3
    assert np.max(np.abs(hist.v_enu)) < 1e-6
    assert np.max(np.abs(sins.platform_error(hist.q_bn, Q0))) < 1e-9
    assert state.t == pytest.approx(n * dt) and hist.t[-1] == pytest.approx(n * dt)
    assert hist.index[-1] == n and state.h == -20.0


def fit_two_exponentials(t, z, w_init):
    """Frequencies (w1, w2) of z ~ A e^{i w1 t} + B e^{i w2 t} + cubic, by variable projection."""
    tau = t / t[-1]

    def residual(w):
        basis = np.column_stack([np.exp(1j * w[0] * t), np.exp(1j * w[1] * t)]
                                + [tau**p for p in range(4)])
        coef, *_ = np.linalg.lstsq(basis, z, rcond=None)
        return np.linalg.norm(basis @ coef - z)

    res = minimize(residual, w_init, method="Nelder-Mead",
                   options={"xatol": 1e-11, "fatol": 1e-14, "maxiter": 4000})
    return res.x, res.fun / np.linalg.norm(z)


def test_schuler_and_foucault_periods_from_accel_bias():
    # 100 micro-g on body x, no gyro error, 6 h at 10 Hz. The horizontal velocity error
    # z = dv_E + i dv_N is a Schuler oscillation whose plane precesses clockwise at the
    # Foucault rate W sin(phi): frequencies +w_s - w_F and -w_s - w_F.
    dt, n = 0.1, 216_000
    dtheta, dv, heights = stationary_increments(dt, n, accel_error_body=(100e-6 * 9.80665, 0, 0))
    _, hist = sins.mechanize(fresh_state(), dtheta, dv, heights, dt, record_every=300)
    z = hist.v_enu[:, 0] + 1j * hist.v_enu[:, 1]
    assert 0.5 < np.max(np.abs(z)) < 2.0  # ~ 2 b / w_s
    # Initial guesses from the peaks of a zero-padded spectrum (one on each side).
    nfft = 16 * z.size
    spec = np.abs(np.fft.fft(z - z.mean(), nfft))
    freq = 2.0 * np.pi * np.fft.fftfreq(nfft, hist.t[1] - hist.t[0])
    w_init = [freq[freq > 0][np.argmax(spec[freq > 0])], freq[freq < 0][np.argmax(spec[freq < 0])]]
    (w1, w2), rel_resid = fit_two_exponentials(hist.t, z, w_init)
    assert rel_resid < 0.05
    w_s, w_f = 0.5 * (w1 - w2), -0.5 * (w1 + w2)
    period_min = 2.0 * np.pi / w_s / 60.0
    r_m, r_n = earth.radii(LAT)
    local_min = 2.0 * np.pi * np.sqrt(np.sqrt(r_m * r_n) / earth.normal_gravity(LAT, 0.0)) / 60.0
    assert period_min == pytest.approx(84.4, rel=0.02)
    assert period_min == pytest.approx(local_min, rel=0.005)
    assert w_f == pytest.approx(earth.OMEGA_IE * np.sin(LAT), rel=0.02)


def fit_sine_period(t, y, periods_s):
    """Period of the best fit y ~ a + b t + c cos(w t) + d sin(w t), searched over a range."""

    def residual(w):
        basis = np.column_stack([np.ones_like(t), t / t[-1], np.cos(w * t), np.sin(w * t)])
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        return np.linalg.norm(basis @ coef - y)

    grid = 2.0 * np.pi / np.asarray(periods_s)
    k = int(np.argmin([residual(w) for w in grid]))
    res = minimize_scalar(residual, bracket=(grid[max(k - 1, 0)], grid[k],
                                             grid[min(k + 1, grid.size - 1)]))
    return 2.0 * np.pi / res.x, res.fun / np.linalg.norm(y - y.mean())


def test_earth_rate_period_from_gyro_bias():
    # 0.01 deg/h east gyro error, 48 h at 1 Hz: the azimuth and latitude errors oscillate
    # at the Earth rate (sidereal day) with only small Schuler ripple.
    dt, n = 1.0, 48 * 3600
    eps = np.radians(0.01) / 3600.0
    dtheta, dv, heights = stationary_increments(dt, n, gyro_error_enu=(eps, 0, 0))
    _, hist = sins.mechanize(fresh_state(), dtheta, dv, heights, dt, record_every=60)
    sidereal_s = 2.0 * np.pi / earth.OMEGA_IE
    periods = np.linspace(12.0, 40.0, 57) * 3600.0
    phi_u = sins.platform_error(hist.q_bn, Q0)[:, 2]
    for y in (phi_u, hist.lat - LAT):
        period, rel_resid = fit_sine_period(hist.t, y, periods)
        assert rel_resid < 0.1
        assert period == pytest.approx(sidereal_s, rel=0.01)
    # Amplitudes against the long-period (Schuler-free) solution of the standard error
    # equations (Qin's convention, dphi/dt = ... - eps^n): with zero tilt,
    # dL' = eps_E - W cos(L) phi_U, phi_U' = W dL / cos(L), dlon' = W tan(L) dL give
    # dL = -(eps/W) sin(Wt), phi_U = -(eps/(W cos L)) (1 - cos Wt),
    # dlon = -(eps tan(L)/W) (1 - cos Wt).
    w, t = earth.OMEGA_IE, hist.t
    basis = np.column_stack([np.ones_like(t), np.cos(w * t), np.sin(w * t)])
    scale = eps / w
    for y, expected in [(hist.lat - LAT, [0.0, 0.0, -1.0]),
                        (phi_u, [-1.0 / np.cos(LAT), 1.0 / np.cos(LAT), 0.0]),
                        (hist.lon - LON, [-np.tan(LAT), np.tan(LAT), 0.0])]:
        coef, *_ = np.linalg.lstsq(basis, y / scale, rcond=None)
        np.testing.assert_allclose(coef, expected, atol=0.05)


def coning_increments(beta, rate, dt, n, h=0.0):
    """Exact increments of classical coning (half-angle beta, cone rate `rate`) at rest.

    Body attitude C_b^n(t) = C0 C_c(t), q_c = [cos(b/2), 0, sin(b/2) cos(Wt), sin(b/2) sin(Wt)];
    body rate omega_nb^b = 2 vec(conj(q_c) q_c'), plus the Earth rate; integrated by 8-point
    Gauss-Legendre quadrature per interval (exact to round-off for these smooth integrands).
    """
    sb = np.sin(0.5 * beta)

    def q_c(t):
        return np.stack([np.full_like(t, np.cos(0.5 * beta)), 0.0 * t, sb * np.cos(rate * t),
                         sb * np.sin(rate * t)], -1)

    x, w = np.polynomial.legendre.leggauss(8)
    tk = np.arange(n)[:, None] * dt + 0.5 * dt * (x[None, :] + 1.0)
    q = q_c(tk)
    q_dot = np.stack([0.0 * tk, 0.0 * tk, -sb * rate * np.sin(rate * tk),
                      sb * rate * np.cos(rate * tk)], -1)
    w_nb = 2.0 * qmul(q * np.array([1.0, -1.0, -1.0, -1.0]), q_dot)[..., 1:]
    c_bn = np.einsum("ij,...jk->...ik", C0, dcm_from_quat(q))
    w_ib = w_nb + np.einsum("...ji,j->...i", c_bn, np.array(earth.earth_rate_enu(LAT)))
    f_b = np.einsum("...ji,j->...i", c_bn, np.array([0.0, 0.0, earth.normal_gravity(LAT, h)]))
    weights = 0.5 * dt * w
    return (np.einsum("k,nkj->nj", weights, w_ib), np.einsum("k,nkj->nj", weights, f_b),
            lambda t: qmul(Q0, q_c(np.asarray(t, float))))


def test_coning_correction():
    # 1 deg, 2 Hz coning sampled at 100 Hz for 60 s. Without coning compensation the attitude
    # drifts by W (1 - cos b)(1 - sin(W dt)/(W dt)) per second about the cone axis; the
    # two-sample correction must remove all but a small fraction of that (a sign error doubles it).
    beta, rate, dt, n = np.radians(1.0), 2.0 * np.pi * 2.0, 0.01, 6000
    dtheta, dv, q_true = coning_increments(beta, rate, dt, n)
    state0 = fresh_state(q=q_true(0.0))
    _, hist = sins.mechanize(state0, dtheta, dv, np.zeros(n + 1), dt, record_every=100)
    err = np.linalg.norm(sins.platform_error(hist.q_bn, q_true(hist.t)), axis=-1)
    uncompensated = rate * (1 - np.cos(beta)) * (1 - np.sin(rate * dt) / (rate * dt)) * n * dt
    assert err[-1] < 0.02 * uncompensated
    assert np.max(np.abs(hist.v_enu)) < 1e-3


def test_blocked_calls_equal_one_call():
    rng = np.random.default_rng(7)
    dt, n = 0.01, 1000
    dtheta, dv, heights = stationary_increments(dt, n, h=-30.0)
    dtheta = dtheta + rng.normal(0.0, 1e-4, dtheta.shape)
    dv = dv + rng.normal(0.0, 1e-3, dv.shape)
    heights = heights + np.cumsum(rng.normal(0.0, 1e-3, n + 1))
    state0 = fresh_state(heights[0])
    state0.gyro_bias_rad_s = np.array([1e-6, -2e-6, 3e-6])
    one, _ = sins.mechanize(state0, dtheta, dv, heights, dt)
    state = state0
    for i in range(0, n, 100):
        state, _ = sins.mechanize(state, dtheta[i:i + 100], dv[i:i + 100], heights[i:i + 101], dt)
    for name in ("q_bn", "v_enu", "prev_dtheta", "prev_dv"):
        np.testing.assert_array_equal(getattr(state, name), getattr(one, name))
    assert (state.lat, state.lon, state.h) == (one.lat, one.lon, one.h)
    assert state.v_enu[2] == pytest.approx((heights[-1] - heights[-2]) / dt, rel=1e-12)


def test_bias_compensation_cancels_sensor_errors():
    # Biased increments with matching compensation reproduce the error-free run; without the
    # compensation the 1 mg accelerometer bias alone would give ~0.3 m/s after 300 s.
    dt, n = 0.1, 3000
    b_g = np.array([2e-6, -1e-6, 3e-6])
    b_a = np.array([1e-3, -2e-3, 5e-4])
    clean, _ = sins.mechanize(fresh_state(), *stationary_increments(dt, n), dt)
    dtheta, dv, heights = stationary_increments(dt, n, gyro_error_enu=C0 @ b_g,
                                                accel_error_body=b_a)
    state0 = fresh_state()
    state0.gyro_bias_rad_s, state0.accel_bias_m_s2 = b_g, b_a
    state, _ = sins.mechanize(state0, dtheta, dv, heights, dt)
    np.testing.assert_allclose(state.v_enu, clean.v_enu, atol=1e-12)
    assert np.max(np.abs(sins.platform_error(state.q_bn, clean.q_bn))) < 1e-14
    assert np.max(np.abs(clean.v_enu)) < 1e-7


def test_vertical_channel_follows_heights():
    dt, n = 0.1, 600
    dtheta, dv, _ = stationary_increments(dt, n)
    heights = -10.0 - 0.3 * dt * np.arange(n + 1)   # (unphysical for the IMU, but v_U is slaved)
    state, hist = sins.mechanize(fresh_state(-10.0), dtheta, dv, heights, dt, record_every=1)
    np.testing.assert_allclose(hist.h, heights[1:])
    np.testing.assert_allclose(hist.v_enu[:, 2], -0.3, rtol=1e-9)
    assert state.h == heights[-1]


def test_platform_error_signs():
    # Documented convention: phi_U = computed heading - true heading; at zero heading,
    # phi_E = -(pitch error) and phi_N = -(roll error) (C_b^n = R3(-psi) R1(theta) R2(gamma)).
    d = 1e-4
    true = quat_from_dcm(dcm_from_euler(0.0, 0.02, -0.03))
    for (dpsi, dth, dga), expected in [((d, 0, 0), [0, 0, d]), ((0, d, 0), [-d, 0, 0]),
                                       ((0, 0, d), [0, -d, 0])]:
        computed = quat_from_dcm(dcm_from_euler(dpsi, 0.02 + dth, -0.03 + dga))
        np.testing.assert_allclose(sins.platform_error(computed, true), expected, atol=5e-6)


def test_apply_correction_recovers_truth():
    rng = np.random.default_rng(11)
    truth = sins.SinsState(q_bn=Q0.copy(), v_enu=np.array([3.0, -4.0, 0.2]), lat=LAT,
                           lon=LON, h=-50.0, gyro_bias_rad_s=np.array([1e-7, 2e-7, -1e-7]),
                           prev_dtheta=rng.normal(0, 1e-3, 3), prev_dv=rng.normal(0, 1e-2, 3),
                           t=12.5)
    phi = np.array([2e-3, -1e-3, 0.05])          # large enough that exp != I + [phi x]
    dvel = np.array([0.3, -0.2])
    dlat, dlon = 1e-5, -2e-5
    rot = quat_from_dcm(np.linalg.inv(_rodrigues(phi)))   # exp(-[phi x])
    computed = sins.SinsState(q_bn=qmul(rot, Q0), v_enu=truth.v_enu + np.r_[dvel, 0.0],
                              lat=LAT + dlat, lon=LON + dlon, h=-50.0,
                              gyro_bias_rad_s=truth.gyro_bias_rad_s - 3e-8,
                              prev_dtheta=truth.prev_dtheta, prev_dv=truth.prev_dv, t=12.5)
    np.testing.assert_allclose(sins.platform_error(computed.q_bn, Q0), phi, rtol=1e-10)
    fixed = sins.apply_correction(computed, phi, dvel, dlat, dlon, dgyro_bias=np.full(3, 3e-8))
    np.testing.assert_allclose(dcm_from_quat(fixed.q_bn), C0, atol=1e-14)
    np.testing.assert_allclose(fixed.v_enu, truth.v_enu, atol=1e-14)
    assert fixed.lat == pytest.approx(LAT, abs=1e-15) and fixed.lon == pytest.approx(LON, abs=1e-15)
    np.testing.assert_allclose(fixed.gyro_bias_rad_s, truth.gyro_bias_rad_s, atol=1e-20)
    assert (fixed.h, fixed.t) == (truth.h, truth.t)
    np.testing.assert_array_equal(computed.q_bn, qmul(rot, Q0))   # input left unchanged


def _rodrigues(rv):
    k = np.array([[0, -rv[2], rv[1]], [rv[2], 0, -rv[0]], [-rv[1], rv[0], 0]])
    a = np.linalg.norm(rv)
    return np.eye(3) + np.sin(a) / a * k + (1 - np.cos(a)) / a**2 * k @ k


def test_phi_convention_matches_velocity_error_equation():
    # With the documented convention d(dv)/dt = f^n x phi: at rest (f^n = (0, 0, g)),
    # d(dv_E)/dt = -g phi_N and d(dv_N)/dt = +g phi_E. 20 s is short against Schuler.
    dt, n = 0.01, 2000
    phi = np.array([2e-5, -3e-5, 0.0])
    dtheta, dv, heights = stationary_increments(dt, n)
    rot = quat_from_dcm(np.linalg.inv(_rodrigues(phi)))
    state, _ = sins.mechanize(fresh_state(q=qmul(rot, Q0)), dtheta, dv, heights, dt)
    g = earth.normal_gravity(LAT, 0.0)
    np.testing.assert_allclose(state.v_enu[:2], [-g * phi[1] * n * dt, g * phi[0] * n * dt],
                               rtol=5e-3)


def test_manoeuvre_closure_300min():
    path = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "manoeuvre.toml"
    truth = trajectory.generate_truth(load_scenario(path))
    dt = 1.0 / truth.imu_rate_hz
    state0 = sins.SinsState(q_bn=truth.q_bn[0].copy(), v_enu=truth.v_enu[0].copy(),
                            lat=float(truth.lat[0]), lon=float(truth.lon[0]),
                            h=float(truth.h[0]), t=float(truth.t[0]))
    _, hist = sins.mechanize(state0, truth.dtheta, truth.dv, truth.h, dt, record_every=100)
    idx = hist.index
    assert truth.t[-1] >= 300 * 60 - 1e-6
    r_m, r_n = earth.radii(truth.lat[idx])
    pos_err = np.hypot((hist.lat - truth.lat[idx]) * r_m,
                       (hist.lon - truth.lon[idx]) * r_n * np.cos(truth.lat[idx]))
    vel_err = np.linalg.norm(hist.v_enu - truth.v_enu[idx], axis=-1)
    assert np.max(pos_err) < 5.0
    assert np.max(vel_err) < 0.01
    assert np.max(np.abs(hist.h - truth.h[idx])) < 1e-9
