"""Earth model against independent sources, textbook values and finite differences."""

import boule
import numpy as np
import pytest

from gravnav_fg import earth

LAT_PAPER = np.deg2rad(30.7)


@pytest.mark.parametrize("lat_deg,h", [(0.0, 0.0), (30.7, 0.0), (45.0, 10.0), (60.0, 2000.0), (89.9, 0.0)])
def test_normal_gravity_matches_boule(lat_deg, h):
    expected = boule.WGS84.normal_gravity((0.0, lat_deg, h), si_units=True)
    assert earth.normal_gravity(np.deg2rad(lat_deg), h) == pytest.approx(expected, abs=1e-6)


def test_normal_gravity_published_equator_and_pole():
    # TR8350.2 Table 3.4: gamma_e = 9.7803253359, gamma_p = 9.8321849378 m/s^2.
    assert earth.normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert earth.normal_gravity(np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-9)


def test_free_air_gradient():
    # The normal free-air gradient is about -0.3086 mGal/m at mid latitudes.
    grad = (earth.normal_gravity(LAT_PAPER, 100.0) - earth.normal_gravity(LAT_PAPER, 0.0)) / 100.0
    assert grad / earth.MGAL == pytest.approx(-0.3086, abs=0.002)


def test_radii_known_values():
    # Equator: R_M = a (1 - e^2), R_N = a; pole: R_M = R_N = a / sqrt(1 - e^2).
    r_m, r_n = earth.radii(0.0)
    assert r_m == pytest.approx(6335439.327, abs=1e-3)
    assert r_n == pytest.approx(6378137.0, abs=1e-6)
    r_m, r_n = earth.radii(np.pi / 2)
    assert r_m == pytest.approx(r_n, rel=1e-14)
    assert r_n == pytest.approx(6399593.626, abs=1e-3)


def test_eotvos_textbook_value():
    # Classical marine formula (Dehlinger 1978): E = 7.503 V cos(phi) sin(alpha) + 0.004154 V^2 mGal,
    # V in knots, alpha the course; 20 m/s due east at 30.7 N.
    v_kn = 20.0 / 0.514444
    textbook_mgal = 7.503 * v_kn * np.cos(LAT_PAPER) + 0.004154 * v_kn**2
    value_mgal = earth.eotvos(LAT_PAPER, 0.0, 20.0, 0.0) / earth.MGAL
    assert value_mgal == pytest.approx(textbook_mgal, abs=0.1)
    assert value_mgal == pytest.approx(257.07, abs=0.05)


def test_eotvos_north_motion_has_no_coriolis_part():
    value = earth.eotvos(LAT_PAPER, 0.0, 0.0, 20.0)
    r_m, _ = earth.radii(LAT_PAPER)
    assert value == pytest.approx(400.0 / r_m, rel=1e-12)


def _central(f, x, step):
    return (f(x + step) - f(x - step)) / (2.0 * step)


def test_derivatives_match_finite_differences():
    rng = np.random.default_rng(1)
    for _ in range(20):
        lat = rng.uniform(-1.4, 1.4)
        h = rng.uniform(-500.0, 500.0)
        v_e, v_n = rng.uniform(-25.0, 25.0, 2)
        d_ve, d_vn, d_lat = earth.eotvos_partials(lat, h, v_e, v_n)
        assert d_ve == pytest.approx(_central(lambda x: earth.eotvos(lat, h, x, v_n), v_e, 1e-3), rel=1e-7)
        assert d_vn == pytest.approx(_central(lambda x: earth.eotvos(lat, h, v_e, x), v_n, 1e-3), rel=1e-6, abs=1e-15)
        assert d_lat == pytest.approx(_central(lambda x: earth.eotvos(x, h, v_e, v_n), lat, 1e-6), rel=1e-5, abs=1e-12)
        dg = earth.normal_gravity_dlat(lat, h)
        assert dg == pytest.approx(_central(lambda x: earth.normal_gravity(x, h), lat, 1e-6), rel=1e-6, abs=1e-10)


def test_normal_gravity_dlat_against_grs80_series():
    # Moritz (1980), GRS80: gamma = gamma_e (1 + 0.0052790414 s^2 + 0.0000232718 s^4
    # + 0.0000001262 s^6 + 0.0000000007 s^8), s = sin(phi); differentiate the series analytically.
    coeffs = (0.0052790414, 0.0000232718, 0.0000001262, 0.0000000007)
    for lat in np.deg2rad([10.0, 30.7, 55.0, 80.0]):
        s, c = np.sin(lat), np.cos(lat)
        series = 9.7803267715 * sum(2 * (i + 1) * k * s ** (2 * i + 1) * c for i, k in enumerate(coeffs))
        assert earth.normal_gravity_dlat(lat, 0.0) == pytest.approx(series, rel=1e-6)


def test_ecef_round_trip_and_vectorized():
    rng = np.random.default_rng(2)
    lat = rng.uniform(-1.5, 1.5, 200)
    lon = rng.uniform(-np.pi, np.pi, 200)
    h = rng.uniform(-6000.0, 1e5, 200)
    x, y, z = earth.geodetic_to_ecef(lat, lon, h)
    lat2, lon2, h2 = earth.ecef_to_geodetic(x, y, z)
    np.testing.assert_allclose(lat2, lat, atol=1e-12)
    np.testing.assert_allclose(lon2, lon, atol=1e-12)
    np.testing.assert_allclose(h2, h, atol=1e-6)


def test_enu_to_ecef_rotation():
    c = earth.enu_to_ecef_matrix(np.array([LAT_PAPER, 0.1]), np.array([2.1, -0.4]))
    assert c.shape == (2, 3, 3)
    np.testing.assert_allclose(c @ np.swapaxes(c, -1, -2), np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(c), 1.0)
    # Up is the ellipsoid normal: the derivative of ECEF position with height.
    x0 = np.array(earth.geodetic_to_ecef(LAT_PAPER, 2.1, 0.0))
    x1 = np.array(earth.geodetic_to_ecef(LAT_PAPER, 2.1, 1.0))
    np.testing.assert_allclose(x1 - x0, c[0, :, 2], atol=1e-9)
    # North is the direction of increasing latitude.
    dn = np.array(earth.geodetic_to_ecef(LAT_PAPER + 1e-7, 2.1, 0.0)) - x0
    np.testing.assert_allclose(dn / np.linalg.norm(dn), c[0, :, 1], atol=1e-7)


def test_transport_and_earth_rate():
    w_e, w_n, w_u = earth.earth_rate_enu(LAT_PAPER)
    assert np.hypot(w_n, w_u) == pytest.approx(earth.OMEGA_IE)
    assert w_e == 0.0
    r_m, r_n = earth.radii(LAT_PAPER)
    t = earth.transport_rate_enu(LAT_PAPER, 0.0, 10.0, 5.0)
    np.testing.assert_allclose(t, (-5.0 / r_m, 10.0 / r_n, 10.0 * np.tan(LAT_PAPER) / r_n))


def test_gravitation_plus_centrifugal_is_normal_gravity():
    lat, lon, h = LAT_PAPER, 2.1, -50.0
    g = earth.gravitation_ecef(lat, lon, h)
    x, y, _ = earth.geodetic_to_ecef(lat, lon, h)
    gravity = g + earth.OMEGA_IE**2 * np.array([x, y, 0.0])
    assert np.linalg.norm(gravity) == pytest.approx(earth.normal_gravity(lat, h), abs=1e-12)
    up = earth.enu_to_ecef_matrix(lat, lon)[:, 2]
    np.testing.assert_allclose(gravity / np.linalg.norm(gravity), -up, atol=1e-15)
    # Gravitation is close to GM / r^2 in magnitude (J2 and beyond make the rest).
    r = np.linalg.norm(earth.geodetic_to_ecef(lat, lon, h))
    assert np.linalg.norm(g) == pytest.approx(earth.GM / r**2, rel=2e-3)


def test_rhumb_line_along_a_parallel_and_a_meridian():
    lat = np.deg2rad(30.0)
    r_m, r_n = earth.radii(lat)
    bearing, length = earth.rhumb_line(lat, 0.0, lat, np.deg2rad(1.0))
    assert abs(bearing - np.pi / 2) < 1e-15 and abs(length - r_n * np.cos(lat) * np.deg2rad(1.0)) < 1e-6
    # A meridian arc: compare with the fine trapezoid integral of R_M.
    grid = np.linspace(lat, lat + np.deg2rad(2.0), 200001)
    arc = np.trapezoid(earth.radii(grid)[0], grid)
    bearing, length = earth.rhumb_line(lat, 1.0, lat + np.deg2rad(2.0), 1.0)
    assert abs(bearing) < 1e-15 and abs(length - arc) < 1e-3
    q = np.linspace(-2.0, 2.0, 9)
    np.testing.assert_allclose(earth.isometric_latitude(earth.latitude_from_isometric(q)), q, atol=1e-14)


def test_longitude_differences_are_taken_across_the_antimeridian():
    d = earth.lon_difference(np.deg2rad([-179.99, 179.99, 10.0, 540.0]), np.deg2rad([179.99, -179.99, 10.0 - 1e-9, 0.0]))
    np.testing.assert_allclose(np.rad2deg(d), [0.02, -0.02, 1e-9, -180.0], rtol=0, atol=1e-9)
    lon, ref = 0.123456789, 0.1                     # where the difference is already in [-pi, pi]: exactly it
    assert earth.lon_difference(lon, ref) == lon - ref and np.ndim(earth.lon_difference(lon, ref)) == 0
