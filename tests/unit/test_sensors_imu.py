"""IMU error model: each error term alone produces the statistic it should."""

import dataclasses

import numpy as np
import pytest

from gravnav_fg.scenario import AccelSpec, GyroSpec, ImuSpec
from gravnav_fg.sensors.imu import corrupt_imu, equivalent_bias

DEG_H = np.pi / 180.0 / 3600.0          # rad/s per deg/h, by hand
DEG_SQRT_H = np.pi / 180.0 / 60.0       # rad/sqrt(s) per deg/sqrt(h)
UG = 9.80665e-6
ARCSEC = np.pi / 180.0 / 3600.0
RATE = 100.0
DT = 1.0 / RATE


def ideal(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1e-4, (n, 3)), rng.normal(0, 1e-2, (n, 3))


def spec(**kw):
    gyro = GyroSpec(**{k[2:]: v for k, v in kw.items() if k.startswith("g_")})
    accel = AccelSpec(**{k[2:]: v for k, v in kw.items() if k.startswith("a_")})
    return ImuSpec(rate_hz=RATE, gyro=gyro, accel=accel)


def test_zero_spec_returns_the_input_exactly():
    dth, dv = ideal(1000)
    m_th, m_dv, err = corrupt_imu(dth, dv, ImuSpec(rate_hz=RATE), np.random.default_rng(1))
    assert np.array_equal(m_th, dth) and np.array_equal(m_dv, dv)
    assert np.all(err.gyro.markov == 0) and np.all(err.gyro.matrix == np.eye(3))


def test_equivalent_bias_is_the_whole_systematic_error_of_the_measured_rate():
    """Without white noise, measured - true increments = equivalent bias x dt exactly, with
    every other term on (bias, random constant, Gauss-Markov, scale factor, misalignment)."""
    dth, dv = ideal(2000, seed=3)
    dth += 1e-2 * DT                      # a 0.57 deg/s turn about every axis: scale factor counts
    dv[:, 2] += 9.8 * DT                  # gravity on z: the accelerometer's scale factor counts
    s = spec(g_bias_deg_h=0.01, g_random_constant_deg_h=0.01, g_markov_sigma_deg_h=0.01, g_markov_tau_s=60.0,
             g_scale_factor_ppm=100.0, g_misalignment_arcsec=10.0, a_bias_ug=500.0, a_random_constant_ug=100.0,
             a_markov_sigma_ug=50.0, a_markov_tau_s=60.0, a_scale_factor_ppm=100.0, a_misalignment_arcsec=10.0)
    m_th, m_dv, err = corrupt_imu(dth, dv, s, np.random.default_rng(4))
    index = np.array([0, 7, 1999])
    np.testing.assert_allclose(equivalent_bias(err.gyro, dth, DT, index), (m_th - dth)[index] / DT,
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(equivalent_bias(err.accel, dv, DT, index), (m_dv - dv)[index] / DT,
                               rtol=1e-9, atol=1e-12)
    # at rest it is the bias, the random constant and the Gauss-Markov error; the turn adds ~1e-6 rad/s
    at_rest = equivalent_bias(err.gyro, np.zeros_like(dth), DT, index)
    np.testing.assert_array_equal(at_rest, err.gyro.bias + err.gyro.markov[index])
    assert np.abs(equivalent_bias(err.gyro, dth, DT, index) - at_rest).max() > 1e-7


def test_deterministic_bias_gives_the_mean():
    dth, dv = np.zeros((500, 3)), np.zeros((500, 3))
    m_th, m_dv, err = corrupt_imu(dth, dv, spec(g_bias_deg_h=10.0, a_bias_ug=500.0), np.random.default_rng(1))
    np.testing.assert_allclose(m_th / DT, 10.0 * DEG_H, rtol=1e-12)
    np.testing.assert_allclose(m_dv / DT, 500.0 * UG, rtol=1e-12)
    np.testing.assert_allclose(err.gyro.bias, 10.0 * DEG_H, rtol=1e-12)


def test_random_constant_is_constant_in_a_run_and_has_the_spec_std_across_runs():
    dth, dv = np.zeros((4, 3)), np.zeros((4, 3))
    rng = np.random.default_rng(7)
    g, a = [], []
    for _ in range(1500):
        m_th, m_dv, err = corrupt_imu(dth, dv, spec(g_random_constant_deg_h=5.0, a_random_constant_ug=200.0), rng)
        assert np.array_equal(m_th, np.broadcast_to(err.gyro.random_constant * DT, (4, 3)))
        np.testing.assert_array_equal(err.gyro.bias, err.gyro.random_constant)
        g.append(m_th[0] / DT)
        a.append(m_dv[0] / DT)
    assert np.std(g) == pytest.approx(5.0 * DEG_H, rel=0.06)      # 4500 draws: 1 % error
    assert np.std(a) == pytest.approx(200.0 * UG, rel=0.06)
    assert abs(np.mean(g)) < 0.1 * 5.0 * DEG_H


def test_gauss_markov_term_is_held_over_each_increment_with_spec_sigma():
    n = 200_000
    dth, dv = np.zeros((n, 3)), np.zeros((n, 3))
    s = spec(g_markov_sigma_deg_h=3.0, g_markov_tau_s=0.1, a_markov_sigma_ug=50.0, a_markov_tau_s=0.1)
    m_th, m_dv, err = corrupt_imu(dth, dv, s, np.random.default_rng(3))
    np.testing.assert_array_equal(m_th, err.gyro.markov * DT)
    assert np.std(err.gyro.markov) == pytest.approx(3.0 * DEG_H, rel=0.03)   # 6e4 tau: 0.4 %
    assert np.std(m_dv / DT) == pytest.approx(50.0 * UG, rel=0.03)


def test_white_noise_increment_std_is_random_walk_times_sqrt_dt():
    n = 100_000
    dth, dv = ideal(n)
    s = spec(g_arw_deg_sqrt_h=0.1, a_vrw_ug_sqrt_hz=50.0)
    m_th, m_dv, _ = corrupt_imu(dth, dv, s, np.random.default_rng(4))
    e_th, e_dv = m_th - dth, m_dv - dv
    np.testing.assert_allclose(np.std(e_th, axis=0), 0.1 * DEG_SQRT_H * np.sqrt(DT), rtol=0.02)
    np.testing.assert_allclose(np.std(e_dv, axis=0), 50.0 * UG * np.sqrt(DT), rtol=0.02)
    assert np.std(e_th) == pytest.approx(2.9088821e-6, rel=0.02)        # hand value
    corr = np.corrcoef(e_th.T)
    assert np.max(np.abs(corr - np.eye(3))) < 0.02                       # axes independent
    assert abs(np.corrcoef(e_th[1:, 0], e_th[:-1, 0])[0, 1]) < 0.02     # white in time


def test_scale_factor_and_misalignment_are_a_linear_map():
    # Input: the three unit axes (times a size); the outputs are the columns of I + S + M.
    size = 1e-2
    dth = size * np.eye(3)
    dv = 2.0 * size * np.eye(3)
    s = spec(g_scale_factor_ppm=100.0, g_misalignment_arcsec=10.0,
             a_scale_factor_ppm=300.0, a_misalignment_arcsec=20.0)
    rng = np.random.default_rng(9)
    sf, mis = [], []
    for _ in range(1000):
        m_th, m_dv, err = corrupt_imu(dth, dv, s, rng)
        a_g = m_th.T / size
        np.testing.assert_allclose(a_g, err.gyro.matrix, rtol=0, atol=1e-15)
        np.testing.assert_allclose(m_dv.T / (2 * size), err.accel.matrix, rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.diag(a_g) - 1.0, err.gyro.scale_factor, atol=1e-13)
        assert np.all(np.diag(err.gyro.misalignment) == 0.0)
        sf.append(np.diag(a_g) - 1.0)
        mis.append(a_g[~np.eye(3, dtype=bool)])
    assert np.std(sf) == pytest.approx(100e-6, rel=0.06)          # 3000 draws
    assert np.std(mis) == pytest.approx(10.0 * ARCSEC, rel=0.06)  # 6000 draws
    # The map acts on the true increment: a rotation rate about y leaks into x and z.
    y_rate = np.array([[0.0, 1e-3, 0.0]])
    out, _, _ = corrupt_imu(y_rate, y_rate, s, np.random.default_rng(42))
    _, _, err = corrupt_imu(y_rate, y_rate, s, np.random.default_rng(42))
    np.testing.assert_allclose(out[0], 1e-3 * err.gyro.matrix[:, 1], rtol=1e-12)


def test_all_terms_together_decompose_into_the_recorded_errors():
    n = 50_000
    dth, dv = ideal(n)
    s = ImuSpec(rate_hz=RATE,
                gyro=GyroSpec(bias_deg_h=10, random_constant_deg_h=10, markov_sigma_deg_h=10,
                              arw_deg_sqrt_h=0.5, misalignment_arcsec=10, scale_factor_ppm=100),
                accel=AccelSpec(bias_ug=500, random_constant_ug=100, markov_sigma_ug=50,
                                vrw_ug_sqrt_hz=500, misalignment_arcsec=10, scale_factor_ppm=100))
    m_th, m_dv, err = corrupt_imu(dth, dv, s, np.random.default_rng(12))
    white = m_th - dth @ err.gyro.matrix.T - (err.gyro.bias + err.gyro.markov) * DT
    np.testing.assert_allclose(np.std(white, axis=0), 0.5 * DEG_SQRT_H * np.sqrt(DT), rtol=0.03)
    white = m_dv - dv @ err.accel.matrix.T - (err.accel.bias + err.accel.markov) * DT
    np.testing.assert_allclose(np.std(white, axis=0), 500 * UG * np.sqrt(DT), rtol=0.03)
    np.testing.assert_allclose(err.gyro.bias - err.gyro.random_constant, 10 * DEG_H, rtol=1e-9)


def test_same_seed_same_output_and_terms_do_not_share_draws():
    dth, dv = ideal(2000)
    s = spec(g_arw_deg_sqrt_h=0.1, g_random_constant_deg_h=1.0)
    a = corrupt_imu(dth, dv, s, np.random.default_rng(5))[0]
    b = corrupt_imu(dth, dv, s, np.random.default_rng(5))[0]
    assert np.array_equal(a, b)
    # Switching the random constant off leaves the white-noise realization unchanged.
    c = corrupt_imu(dth, dv, dataclasses.replace(s, gyro=dataclasses.replace(s.gyro, random_constant_deg_h=0.0)),
                    np.random.default_rng(5))[0]
    _, _, err = corrupt_imu(dth, dv, s, np.random.default_rng(5))
    np.testing.assert_allclose(a - err.gyro.random_constant * DT, c, rtol=0, atol=1e-18)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="shape"):
        corrupt_imu(np.zeros((10, 2)), np.zeros((10, 2)), ImuSpec(), np.random.default_rng(0))
