"""Speed log, gravimeter and depth sensor against their definitions."""

import numpy as np
import pytest

from gravnav_fg.attitude import dcm_from_euler, quat_from_dcm
from gravnav_fg.errors import ScenarioError
from gravnav_fg.scenario import DepthSpec, GravimeterSpec, LogSpec
from gravnav_fg.sensors import sample_indices
from gravnav_fg.sensors.depth import simulate_depth
from gravnav_fg.sensors.gravimeter import simulate_gravimeter
from gravnav_fg.sensors.log import simulate_log

LAT0, LON0 = np.radians(30.7), np.radians(124.2)   # the paper's start


def truth(duration=600.0, rate=100.0, heading_deg=45.0, speed=20.0, t0=0.0):
    """Straight level run (positions are not integrated: the sensors only sample them)."""
    n = int(round(duration * rate))
    t = t0 + np.arange(n + 1) / rate
    psi = np.radians(heading_deg)
    v = np.tile([speed * np.sin(psi), speed * np.cos(psi), 0.0], (n + 1, 1))
    lat = LAT0 + 1e-6 * (t - t0)
    lon = LON0 + 2e-6 * (t - t0)
    h = -50.0 + 0.01 * (t - t0)
    q = np.tile(quat_from_dcm(dcm_from_euler(psi, 0.0, 0.0)), (n + 1, 1))
    return t, lat, lon, h, v, q


def analytic_field(lat, lon):
    """A smooth anomaly of +-40 mGal (m/s^2)."""
    return 30e-5 * np.sin(50 * lat) + 10e-5 * np.cos(80 * lon)


def zero_field(lat, lon):
    return 0.0


# ---------------------------------------------------------------- sampling

def test_samples_start_one_period_after_t0_and_follow_the_rate():
    t = 7.0 + np.arange(1001) / 100.0
    idx = sample_indices(t, 2.0, "log.rate_hz")
    np.testing.assert_allclose(t[idx], 7.0 + 0.5 * np.arange(1, 21), rtol=0, atol=1e-12)


@pytest.mark.parametrize("rate", [3.0, 0.3, 200.0, 33.0])
def test_rates_that_do_not_divide_the_truth_rate_are_refused(rate):
    t, lat, lon, h, v, q = truth(duration=10.0)
    with pytest.raises(ScenarioError, match=r"log\.rate_hz"):
        simulate_log(t, v, q, LogSpec(rate_hz=rate), np.random.default_rng(0))
    with pytest.raises(ScenarioError, match=r"gravimeter\.rate_hz"):
        simulate_gravimeter(t, lat, lon, h, v, zero_field, GravimeterSpec(rate_hz=rate),
                            np.random.default_rng(0))
    with pytest.raises(ScenarioError, match=r"depth\.rate_hz"):
        simulate_depth(t, h, DepthSpec(rate_hz=rate), np.random.default_rng(0))


# ---------------------------------------------------------------- log

def test_enu_log_is_truth_plus_white_noise():
    t, lat, lon, h, v, q = truth(duration=10_000.0, rate=10.0)
    t_log, v_log = simulate_log(t, v, q, LogSpec(rate_hz=10.0, white_m_s=0.0), np.random.default_rng(0))
    assert np.array_equal(t_log, t[1:]) and np.array_equal(v_log, v[1:, :2])
    t_log, v_log = simulate_log(t, v, q, LogSpec(rate_hz=10.0, white_m_s=0.8), np.random.default_rng(1))
    err = v_log - v[1:, :2]
    assert err.shape == (100_000, 2)
    np.testing.assert_allclose(np.std(err, axis=0), 0.8, rtol=0.02)
    assert np.all(np.abs(np.mean(err, axis=0)) < 5 * 0.8 / np.sqrt(len(err)))
    assert abs(np.corrcoef(err.T)[0, 1]) < 0.02


@pytest.mark.parametrize("heading_deg", [0.0, 45.0, 200.0])
def test_body_log_measures_water_velocity_in_body_axes(heading_deg):
    t, lat, lon, h, v, q = truth(duration=20.0, heading_deg=heading_deg, speed=10.0)
    spec = LogSpec(rate_hz=1.0, model="body", white_m_s=0.0, scale_factor_ppm=1000.0,
                   current_east_m_s=0.5, current_north_m_s=-0.3)
    t_log, v_log = simulate_log(t, v, q, spec, np.random.default_rng(0))
    psi = np.radians(heading_deg)
    water = np.array([10.0 * np.sin(psi) - 0.5, 10.0 * np.cos(psi) + 0.3])
    forward = water @ [np.sin(psi), np.cos(psi)]
    starboard = water @ [np.cos(psi), -np.sin(psi)]
    assert len(t_log) == 20
    np.testing.assert_allclose(v_log, np.tile([1.001 * starboard, 1.001 * forward], (20, 1)), atol=1e-12)


# ---------------------------------------------------------------- gravimeter

def independent_gravity(lat, h, v_e, v_n):
    """Normal gravity (h = 0, TR8350.2 Eq. 4-1, published k and e^2) and the Eotvos effect
    2 W v_E cos(phi) + v_E^2/R_N + v_N^2/R_M, retyped here from the references."""
    a, e2, k, omega = 6378137.0, 6.69437999014e-3, 1.931852652458e-3, 7.292115e-5
    s2 = np.sin(lat) ** 2
    gamma = 9.7803253359 * (1 + k * s2) / np.sqrt(1 - e2 * s2)
    r_n = a / np.sqrt(1 - e2 * s2)
    r_m = a * (1 - e2) / (1 - e2 * s2) ** 1.5
    eotvos = 2 * omega * v_e * np.cos(lat) + v_e**2 / (r_n + h) + v_n**2 / (r_m + h)
    return gamma, eotvos


def test_noise_free_gravimeter_at_the_paper_case():
    t, lat, lon, h, v, q = truth(duration=5.0)
    h[:] = 0.0
    t_g, g = simulate_gravimeter(t, lat, lon, h, v, analytic_field, GravimeterSpec(white_mgal=0.0),
                                 np.random.default_rng(0))
    np.testing.assert_allclose(t_g, [1, 2, 3, 4, 5], atol=1e-12)
    idx = np.arange(100, 501, 100)
    gamma, e_c = independent_gravity(lat[idx], 0.0, v[idx, 0], v[idx, 1])
    np.testing.assert_allclose(g, gamma + analytic_field(lat[idx], lon[idx]) - e_c, rtol=0, atol=1e-9)
    # Textbook size: 20 m/s north-east at 30.7 N gives about 178 mGal of Eotvos effect.
    assert e_c[0] / 1e-5 == pytest.approx(2 * 7.292115e-5 * 20 / np.sqrt(2) * np.cos(LAT0) / 1e-5
                                          + 400 / 6.37e6 / 1e-5, rel=2e-3)
    assert 9.79 < gamma[0] < 9.80


def test_gravimeter_bias_drift_and_white_noise():
    t, lat, lon, h, v, q = truth(duration=20_000.0, rate=10.0)
    _, clean = simulate_gravimeter(t, lat, lon, h, v, zero_field, GravimeterSpec(rate_hz=10.0, white_mgal=0.0),
                                   np.random.default_rng(0))
    spec = GravimeterSpec(rate_hz=10.0, white_mgal=0.0, bias_mgal=3.0, drift_mgal_h=2.0)
    t_g, biased = simulate_gravimeter(t, lat, lon, h, v, zero_field, spec, np.random.default_rng(0))
    np.testing.assert_allclose(biased - clean, 3e-5 + 2e-5 * t_g / 3600.0, rtol=0, atol=1e-12)
    _, noisy = simulate_gravimeter(t, lat, lon, h, v, zero_field, GravimeterSpec(rate_hz=10.0, white_mgal=5.0),
                                   np.random.default_rng(1))
    assert np.std(noisy - clean) == pytest.approx(5e-5, rel=0.02)
    assert abs(np.mean(noisy - clean)) < 5 * 5e-5 / np.sqrt(len(clean))


# ---------------------------------------------------------------- depth

def test_depth_is_truth_plus_white_noise_at_its_rate():
    t, lat, lon, h, v, q = truth(duration=20_000.0, rate=10.0)
    t_d, h_d = simulate_depth(t, h, DepthSpec(rate_hz=5.0, white_m=0.0), np.random.default_rng(0))
    assert np.array_equal(t_d, t[2::2]) and np.array_equal(h_d, h[2::2])
    t_d, h_d = simulate_depth(t, h, DepthSpec(rate_hz=10.0, white_m=0.1), np.random.default_rng(3))
    assert np.std(h_d - h[1:]) == pytest.approx(0.1, rel=0.02)
