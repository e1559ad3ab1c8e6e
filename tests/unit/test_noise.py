"""Unit conversions of gravnav_fg.noise against hand-computed values."""

import math

import pytest

from gravnav_fg import noise
from gravnav_fg.gravity.production import MapSpec
from gravnav_fg.scenario import AccelSpec, DepthSpec, GravimeterSpec, GyroSpec, LogSpec


def test_unit_constants_match_hand_values():
    assert noise.DEG_H == pytest.approx(4.8481368e-6, rel=1e-7)      # pi / 180 / 3600
    assert noise.DEG_SQRT_H == pytest.approx(2.9088821e-4, rel=1e-7)  # pi / 180 / 60
    assert noise.ARCSEC == pytest.approx(4.8481368e-6, rel=1e-7)
    assert noise.UG == 9.80665e-6
    assert noise.MGAL == 1e-5
    assert noise.PPM == 1e-6


def test_gyro_white_psd_of_one_deg_per_sqrt_hour():
    psd = noise.gyro_white_psd(GyroSpec(arw_deg_sqrt_h=1.0))
    assert math.sqrt(psd) == pytest.approx(2.9088821e-4, rel=1e-7)
    assert psd == pytest.approx(8.4616e-8, rel=1e-4)


def test_one_second_equivalent_reading_of_a_white_rate():
    # 10 deg/h of white noise "per second" is ARW 10/60 deg/sqrt(h): q * 1 s = (10 deg/h)^2.
    psd = noise.gyro_white_psd(GyroSpec(arw_deg_sqrt_h=10.0 / 60.0))
    assert psd * 1.0 == pytest.approx((10.0 * math.pi / 180.0 / 3600.0) ** 2, rel=1e-12)


def test_accel_white_psd_of_micro_g_per_sqrt_hz():
    psd = noise.accel_white_psd(AccelSpec(vrw_ug_sqrt_hz=500.0))
    assert math.sqrt(psd) == pytest.approx(4.903325e-3, rel=1e-9)  # 5e-4 g in m/s^2/sqrt(Hz)


def test_markov_parameters_in_si():
    sigma, tau = noise.gyro_markov(GyroSpec(markov_sigma_deg_h=10.0, markov_tau_s=1800.0))
    assert sigma == pytest.approx(4.8481368e-5, rel=1e-7) and tau == 1800.0
    sigma, tau = noise.accel_markov(AccelSpec(markov_sigma_ug=100.0, markov_tau_s=600.0))
    assert sigma == pytest.approx(9.80665e-4, rel=1e-12) and tau == 600.0


def test_total_bias_sigma_is_root_sum_square():
    spec = GyroSpec(bias_deg_h=3.0, random_constant_deg_h=4.0, markov_sigma_deg_h=12.0)
    assert noise.gyro_bias_total_sigma(spec) == pytest.approx(13.0 * 4.8481368e-6, rel=1e-7)
    spec = AccelSpec(bias_ug=-3.0, random_constant_ug=4.0, markov_sigma_ug=12.0)
    assert noise.accel_bias_total_sigma(spec) == pytest.approx(13.0 * 9.80665e-6, rel=1e-12)


def test_gravity_sigma_combines_gravimeter_and_map_errors():
    sigma = noise.gravity_sigma(GravimeterSpec(white_mgal=5.0),
                                MapSpec(white_error_mgal=1.0, correlated_error_mgal=2.0))
    assert sigma == pytest.approx(math.sqrt(30.0) * 1e-5, rel=1e-12)
    assert noise.gravity_sigma(GravimeterSpec(white_mgal=5.0), MapSpec()) == pytest.approx(5e-5, rel=1e-12)


def test_log_and_depth_sigma():
    assert noise.log_sigma(LogSpec(white_m_s=0.8)) == 0.8
    assert noise.depth_sigma(DepthSpec(white_m=0.1)) == 0.1
