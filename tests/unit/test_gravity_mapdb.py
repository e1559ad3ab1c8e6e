"""Map database: lookup accuracy and order, plane-fit gradients, noise, valid region, production."""

import numpy as np
import pytest

from gravnav_fg.earth import MGAL, radii
from gravnav_fg.errors import MapError
from gravnav_fg.gravity.field import AnalyticField, FieldSpec, GridField, Region, synthesize_field
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.gravity.production import MapSpec, make_map_database
from gravnav_fg.metrics import rms

FIELD = AnalyticField(30.0, 60.0, 50.0, 30.7, 124.2)
RNG_POINTS = np.random.default_rng(1)
LAT_Q = np.deg2rad(RNG_POINTS.uniform(30.2, 31.2, 4000))
LON_Q = np.deg2rad(RNG_POINTS.uniform(123.7, 124.7, 4000))


def sampled_map(step, field=FIELD, noise_mgal=0.0, seed=0):
    """Point samples of an analytic field on a regular grid (no cell averaging)."""
    lat = np.arange(29.5, 31.9 + 1e-9, step)
    lon = np.arange(123.0, 125.4 + 1e-9, step)
    values = field(*np.meshgrid(np.deg2rad(lat), np.deg2rad(lon), indexing="ij")) / MGAL
    values += noise_mgal * np.random.default_rng(seed).standard_normal(values.shape)
    return MapDatabase(lat, lon, values)


def test_bilinear_is_exact_for_bilinear_functions():
    lat = np.arange(30.0, 31.0 + 1e-9, 0.05)
    lon = np.arange(124.0, 125.5 + 1e-9, 0.05)
    def f(la, lo):
        return 3.0 + 40.0 * (la - 30) - 25.0 * (lo - 124) + 60.0 * (la - 30) * (lo - 124)
    db = MapDatabase(lat, lon, f(*np.meshgrid(lat, lon, indexing="ij")))
    rng = np.random.default_rng(2)
    la, lo = rng.uniform(30.0, 31.0, 1000), rng.uniform(124.0, 125.5, 1000)
    value, inside = db.anomaly(np.deg2rad(la), np.deg2rad(lo))
    assert np.all(inside)
    np.testing.assert_allclose(value / MGAL, f(la, lo), rtol=0, atol=1e-10)


@pytest.mark.parametrize("method, ratio_range", [("bilinear", (3.5, 4.5)), ("bicubic", (13.0, 20.0))])
def test_lookup_convergence_order(method, ratio_range):
    """Halving the grid step divides the max error by ~4 (bilinear, O(h^2)) or ~16 (O(h^4))."""
    truth = FIELD(LAT_Q, LON_Q)
    errors = []
    for step in (0.02, 0.01, 0.005):
        value, inside = sampled_map(step).anomaly(LAT_Q, LON_Q, method)
        assert np.all(inside)
        errors.append(np.max(np.abs(value - truth)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > ratio_range[0]) & (ratios < ratio_range[1])), ratios


def third_derivatives(lat, lon, eps=1e-4):
    """g_phiphiphi, g_philamlam, g_lamlamlam, g_lamphiphi by differencing the exact gradient."""
    def second(fn, d_lat, d_lon):
        return (fn(lat + d_lat, lon + d_lon) - 2 * fn(lat, lon) + fn(lat - d_lat, lon - d_lon)) / eps**2
    g_lat = lambda la, lo: FIELD.gradient(la, lo)[0]
    g_lon = lambda la, lo: FIELD.gradient(la, lo)[1]
    return (second(g_lat, eps, 0), second(g_lat, 0, eps), second(g_lon, 0, eps),
            second(g_lon, eps, 0))


@pytest.mark.parametrize("method, sums", [("nine-point", (6, 6, 4)), ("full-plane", (50, 170, 100))])
def test_plane_fit_bias_matches_taylor_prediction(method, sums):
    """At nodes the plane-fit slope error is (f''' S4/6 + f_xyy S22/2) / S2 to leading order.

    S2 = sum x^2, S4 = sum x^4, S22 = sum x^2 y^2 over the window offsets (grid steps).
    """
    step = 0.01
    db = sampled_map(step)
    lat_ax, lon_ax, d_lat, d_lon = db.gradient_grids(method)
    sel = (slice(60, 180, 7), slice(60, 180, 7))
    la, lo = np.meshgrid(np.deg2rad(lat_ax), np.deg2rad(lon_ax), indexing="ij")
    la, lo = la[sel], lo[sel]
    exact_lat, exact_lon = FIELD.gradient(la, lo)
    f_aaa, f_abb, f_bbb, f_baa = third_derivatives(la, lo)
    h = np.deg2rad(step)
    s2, s4, s22 = sums
    pred_lat = h**2 * (f_aaa * s4 / 6 + f_abb * s22 / 2) / s2
    pred_lon = h**2 * (f_bbb * s4 / 6 + f_baa * s22 / 2) / s2
    for est, exact, pred in ((d_lat[sel], exact_lat, pred_lat), (d_lon[sel], exact_lon, pred_lon)):
        assert np.max(np.abs(est - exact - pred)) < 0.05 * np.max(np.abs(pred))


@pytest.mark.parametrize("method, bound", [("nine-point", 0.025), ("full-plane", 0.06)])
@pytest.mark.parametrize("lookup", ["bilinear", "bicubic"])
def test_gradient_matches_analytic_gradient(method, bound, lookup):
    """At 0.01 deg both methods are within the asserted bound of the largest gradient.

    Bounds from the Taylor bias of the previous test: for the field's shortest component
    (k h = 0.23 along, 0.12 across) the relative bias is (kh)^2 S4/(6 S2) + (k'h)^2 S22/(2 S2),
    1.4 % for 3x3 and 4.5 % for 5x5; the bounds leave room for the lookup error.
    """
    d_lat, d_lon, inside = sampled_map(0.01).gradient(LAT_Q, LON_Q, method, lookup)
    assert np.all(inside)
    g_lat, g_lon = FIELD.gradient(LAT_Q, LON_Q)
    assert np.max(np.abs(d_lat - g_lat)) < bound * np.max(np.abs(g_lat))
    assert np.max(np.abs(d_lon - g_lon)) < bound * np.max(np.abs(g_lon))


@pytest.mark.parametrize("method, sum_x2", [("nine-point", 6.0), ("full-plane", 50.0)])
def test_gradient_noise_follows_least_squares_theory(method, sum_x2):
    """On a plane plus white noise sigma the slope error std is sigma / sqrt(sum x^2) / step."""
    plane = lambda la, lo: MGAL * (10.0 + 800.0 * (la - 0.53) - 500.0 * (lo - 2.16))
    step = np.deg2rad(0.01)
    for sigma in (1.0, 4.0):
        db = sampled_map(0.01, plane, noise_mgal=sigma, seed=5)
        _, _, d_lat, d_lon = db.gradient_grids(method)
        for est, exact in ((d_lat, 800.0 * MGAL), (d_lon, -500.0 * MGAL)):
            expected = sigma * MGAL / np.sqrt(sum_x2) / step
            assert np.std(est - exact) == pytest.approx(expected, rel=0.05)


def test_valid_region_edges():
    lat = np.arange(10) * 0.1
    lon = 20 + np.arange(12) * 0.1
    db = MapDatabase(lat, lon, np.random.default_rng(0).standard_normal((10, 12)))
    node = lambda i: np.deg2rad(lat[i])
    lon_mid = np.deg2rad(20.55)
    # bilinear: the node hull; bicubic: one node in
    assert db.anomaly(node(0), lon_mid)[1] and db.anomaly(node(9), lon_mid)[1]
    assert not db.anomaly(node(0) - 1e-6, lon_mid)[1]
    assert not db.anomaly(node(0), lon_mid, "bicubic")[1]
    assert db.anomaly(node(1), lon_mid, "bicubic")[1]
    # gradients: nine-point w=1, full-plane w=2, plus 1 for bicubic lookup
    for method, first in (("nine-point", 1), ("full-plane", 2)):
        for lookup, extra in (("bilinear", 0), ("bicubic", 1)):
            m = first + extra
            assert db.gradient(node(m), lon_mid, method, lookup)[2]
            assert db.gradient(node(9 - m), lon_mid, method, lookup)[2]
            d_lat, d_lon, inside = db.gradient(node(m) - 1e-6, lon_mid, method, lookup)
            assert not inside and np.isnan(d_lat) and np.isnan(d_lon)
    value, inside = db.anomaly(np.deg2rad([0.5, 2.0, np.nan]), np.deg2rad([20.5, 20.5, 20.5]))
    np.testing.assert_array_equal(inside, [True, False, False])
    assert np.isnan(value[1]) and np.isnan(value[2])
    np.testing.assert_array_equal(db.contains(np.deg2rad([0.0, 0.95]), np.deg2rad([21.1, 19.9])),
                                  [True, False])


def test_scalar_and_array_shapes_and_longitude_wrap():
    db = sampled_map(0.05)
    value, inside = db.anomaly(np.deg2rad(30.5), np.deg2rad(124.0))
    assert isinstance(value, float) and isinstance(inside, bool) and inside
    d_lat, d_lon, inside = db.gradient(np.deg2rad(30.5), np.deg2rad(124.0))
    assert isinstance(d_lat, float) and inside
    grid_lat = np.deg2rad(np.full((3, 4), 30.5))
    assert db.anomaly(grid_lat, np.deg2rad(124.0))[0].shape == (3, 4)
    assert db.gradient(grid_lat, np.deg2rad(124.0), "full-plane", "bicubic")[1].shape == (3, 4)
    wrapped = db.anomaly(np.deg2rad(30.5), np.deg2rad(124.0 - 360.0))[0]
    assert wrapped == pytest.approx(value, abs=1e-15)
    v, g_lat, g_lon, ok = db.evaluate(np.deg2rad(30.5), np.deg2rad(124.0))
    assert (v, g_lat, g_lon, ok) == (value, d_lat, d_lon, True)


def test_bicubic_gradient_lookup_is_smooth_and_deterministic():
    """The H_g the estimators use: C2 along a line (no jumps of the second difference)."""
    db = make_map_database(synthesize_field(FieldSpec(seed=3), Region(30, 31, 124, 125)),
                           MapSpec(white_error_mgal=1.0, seed=1))
    lat = np.deg2rad(np.linspace(30.4, 30.6, 4001))
    d_lat, _, inside = db.gradient(lat, np.deg2rad(124.5), "nine-point", "bicubic")
    assert np.all(inside)
    d2 = np.diff(d_lat, 2)
    assert np.max(np.abs(np.diff(d2))) < 0.03 * np.max(np.abs(d2))
    again = MapDatabase(db.lat_deg, db.lon_deg, db.values_mgal)
    np.testing.assert_array_equal(again.gradient(lat, np.deg2rad(124.5), "nine-point", "bicubic")[0],
                                  d_lat)
    assert again.identity == db.identity and len(db.identity) == 16


def test_identity_ignores_the_last_bits_but_not_a_real_change():
    """The same map computed on another CPU differs by ~1e-14 mGal (vectorized FFT paths):
    the same identity; a 1e-3 mGal change in one cell or a shifted axis: another identity."""
    db = make_map_database(synthesize_field(FieldSpec(seed=3), Region(30, 31, 124, 125)), MapSpec(seed=1))
    rng = np.random.default_rng(0)
    ulps = db.values_mgal * (1.0 + rng.choice([-4, 4], db.values_mgal.shape) * np.finfo(float).eps)
    assert not np.array_equal(ulps, db.values_mgal)
    assert MapDatabase(db.lat_deg, db.lon_deg, ulps).identity == db.identity
    changed = db.values_mgal.copy()
    changed[5, 7] += 1e-3
    assert MapDatabase(db.lat_deg, db.lon_deg, changed).identity != db.identity
    assert MapDatabase(db.lat_deg + 1e-6, db.lon_deg, db.values_mgal).identity != db.identity


def linear_truth(a_lat=30.0, a_lon=-20.0):
    lat = np.arange(29.9, 31.1 + 1e-9, 0.005)
    lon = np.arange(123.9, 125.1 + 1e-9, 0.005)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    return GridField(lat, lon, 5.0 + a_lat * (la - 30.0) + a_lon * (lo - 124.0))


def test_cell_average_of_linear_truth_is_value_at_cell_centre():
    db = make_map_database(linear_truth(), MapSpec(resolution_deg=0.05))
    assert db.lat_deg[0] == pytest.approx(29.95) and db.lon_deg[-1] == pytest.approx(125.05)
    np.testing.assert_allclose(np.diff(db.lat_deg), 0.05, atol=1e-12)
    la, lo = np.meshgrid(db.lat_deg, db.lon_deg, indexing="ij")
    np.testing.assert_allclose(db.values_mgal, 5.0 + 30.0 * (la - 30.0) - 20.0 * (lo - 124.0),
                               atol=1e-9)


def test_cell_average_is_a_low_pass():
    """Cell mean of cos(k x) over a cell of width a is cos(k x) sin(k a/2) / (k a/2)."""
    lat = np.arange(29.9, 31.1 + 1e-9, 0.005)
    lon = np.arange(123.9, 125.1 + 1e-9, 0.005)
    k = 2 * np.pi / 0.2          # 0.2 deg wavelength in longitude
    values = np.cos(k * (lon[None, :] - 124.0)) * np.ones((lat.size, 1))
    db = make_map_database(GridField(lat, lon, values), MapSpec(resolution_deg=0.05))
    expected = np.cos(k * (db.lon_deg - 124.0)) * np.sin(k * 0.025) / (k * 0.025)
    np.testing.assert_allclose(db.values_mgal[5], expected, atol=2e-3)


def test_production_errors_offset_and_shift():
    truth = linear_truth()
    clean = make_map_database(truth, MapSpec())
    noisy = make_map_database(truth, MapSpec(white_error_mgal=2.0, offset_mgal=7.0, seed=4))
    err = noisy.values_mgal - clean.values_mgal - 7.0
    assert np.std(err) == pytest.approx(2.0, rel=0.1) and abs(np.mean(err)) < 0.3
    assert np.array_equal(noisy.values_mgal,
                          make_map_database(truth, MapSpec(white_error_mgal=2.0, offset_mgal=7.0,
                                                           seed=4)).values_mgal)
    corr = make_map_database(truth, MapSpec(correlated_error_mgal=3.0,
                                            correlated_error_length_km=15.0, seed=2))
    e = corr.values_mgal - clean.values_mgal
    # 15 km correlation at ~5 km cells: strong lag-1 correlation, std near 3 mGal
    assert np.corrcoef(e[:, 1:].ravel(), e[:, :-1].ravel())[0, 1] > 0.7
    assert 1.5 < np.std(e) < 4.5
    shifted = make_map_database(truth, MapSpec(shift_north_m=1000.0, shift_east_m=-500.0))
    r_m, r_n = radii(np.deg2rad(30.5))
    d_lat = np.rad2deg(1000.0 / r_m)
    d_lon = np.rad2deg(-500.0 / (r_n * np.cos(np.deg2rad(30.5))))
    common = np.ix_(np.isin(np.round(clean.lat_deg, 6), np.round(shifted.lat_deg, 6)),
                    np.isin(np.round(clean.lon_deg, 6), np.round(shifted.lon_deg, 6)))
    np.testing.assert_allclose(shifted.values_mgal - clean.values_mgal[common],
                               -30.0 * d_lat + 20.0 * d_lon, atol=1e-6)


def test_bad_grids_raise_map_error():
    with pytest.raises(MapError, match="lat"):
        MapDatabase([0.0, 0.2, 0.3], [0.0, 0.1], np.zeros((3, 2)))
    with pytest.raises(MapError, match="holes"):
        MapDatabase([0.0, 0.1], [0.0, 0.1], [[0.0, np.nan], [1.0, 2.0]])
    with pytest.raises(MapError, match="shape"):
        MapDatabase([0.0, 0.1], [0.0, 0.1, 0.2], np.zeros((2, 2)))
    with pytest.raises(MapError, match="too small"):
        MapDatabase([0.0, 0.1, 0.2], [0.0, 0.1, 0.2], np.zeros((3, 3))).gradient(0.0, 0.0)


def test_spline_gradient_is_the_derivative_of_the_bicubic_lookup():
    """Central differences (1e-6 of a cell) of the bicubic lookup on a rough random map equal
    the spline gradient to 1e-6 relative, inside cells and across cell edges; the nine-point
    plane fit differs from it on such a map by tens of percent (why the batch needs it)."""
    rng = np.random.default_rng(11)
    lat, lon = np.arange(30.0, 30.5001, 0.02), np.arange(124.0, 124.5001, 0.02)
    map_db = MapDatabase(lat, lon, rng.normal(0.0, 20.0, (lat.size, lon.size)))
    q_lat = np.deg2rad(rng.uniform(30.05, 30.45, 200))
    q_lon = np.deg2rad(np.concatenate([rng.uniform(124.05, 124.45, 199), [124.2]]))   # one on a node line
    d_lat, d_lon, inside = map_db.gradient(q_lat, q_lon, method="spline")
    assert inside.all()
    step = np.deg2rad(0.02) * 1e-6
    for deriv, (a, b) in ((d_lat, (step, 0.0)), (d_lon, (0.0, step))):
        fd = (map_db.anomaly(q_lat + a, q_lon + b, "bicubic")[0] - map_db.anomaly(q_lat - a, q_lon - b, "bicubic")[0]) \
            / (2 * step)
        np.testing.assert_allclose(deriv, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    plane = map_db.gradient(q_lat, q_lon, method="nine-point", lookup="bicubic")[0]
    assert rms(plane - d_lat) > 0.2 * rms(d_lat)
    scalar = map_db.gradient(float(q_lat[0]), float(q_lon[0]), method="spline")
    assert scalar[0] == pytest.approx(d_lat[0]) and scalar[2]

