"""True fields: zero and analytic fields, FFT synthesis (std, spectral slope, seeding), GridField."""

from dataclasses import replace

import numpy as np
import pytest

from gravnav_fg.earth import MGAL
from gravnav_fg.gravity.field import (AnalyticField, FieldSpec, GridField, Region, ZeroField,
                                      node_spacing_m, synthesize_field)


def measured_slope(field, resolution_deg, shortest_km=5.0, longest_km=25.0):
    """-d log P / d log k of the Hann-windowed, radially averaged periodogram of the grid."""
    v = field.values_mgal - field.values_mgal.mean()
    dy, dx = node_spacing_m(0.5 * (field.lat_deg[0] + field.lat_deg[-1]), resolution_deg)
    window = np.outer(np.hanning(v.shape[0]), np.hanning(v.shape[1]))
    power = (np.abs(np.fft.fft2(v * window)) ** 2).ravel()
    k = np.hypot(np.fft.fftfreq(v.shape[0], dy)[:, None],
                 np.fft.fftfreq(v.shape[1], dx)[None, :]).ravel()
    edges = np.geomspace(1 / (longest_km * 1e3), 1 / (shortest_km * 1e3), 15)
    band = np.digitize(k, edges)
    k_mean = [k[band == b].mean() for b in range(1, edges.size)]
    p_mean = [power[band == b].mean() for b in range(1, edges.size)]
    return -np.polyfit(np.log(k_mean), np.log(p_mean), 1)[0]


REGION = Region(30.0, 31.5, 124.0, 125.5)
SPEC = FieldSpec(resolution_deg=0.01, std_mgal=25.0, seed=7)


@pytest.mark.parametrize("beta", [2.5, 3.0, 4.0])
def test_synthesized_std_and_spectral_slope(beta):
    spec = FieldSpec(resolution_deg=0.01, std_mgal=25.0, spectral_slope=beta, seed=11)
    field = synthesize_field(spec, REGION)
    assert abs(field.values_mgal.std() / 25.0 - 1) < 0.1
    # std of the interpolated field at random points inside the region
    rng = np.random.default_rng(0)
    lat = np.deg2rad(rng.uniform(30.0, 31.5, 20000))
    lon = np.deg2rad(rng.uniform(124.0, 125.5, 20000))
    assert abs(np.std(field(lat, lon)) / MGAL / 25.0 - 1) < 0.1
    assert abs(measured_slope(field, 0.01) / beta - 1) < 0.1


def test_grid_covers_region_and_features_are_5_to_50_km():
    field = synthesize_field(SPEC, REGION)
    assert field.lat_deg[0] < 30.0 and field.lat_deg[-1] > 31.5
    assert field.lon_deg[0] < 124.0 and field.lon_deg[-1] > 125.5
    assert np.all(np.isfinite(field(np.deg2rad([30.0, 31.5]), np.deg2rad([124.0, 125.5]))))
    # lag correlation: strongly correlated at 1 km, largely decorrelated at 50 km
    v = field.values_mgal - field.values_mgal.mean()
    corr = [np.mean(v[:, lag:] * v[:, :-lag]) / v.var() for lag in (1, 50)]  # ~0.95 km/step
    assert corr[0] > 0.9 and abs(corr[1]) < 0.5


def test_same_seed_same_field_different_seed_differs():
    a = synthesize_field(SPEC, REGION).values_mgal
    b = synthesize_field(SPEC, REGION).values_mgal
    c = synthesize_field(replace(SPEC, seed=8), REGION).values_mgal
    np.testing.assert_array_equal(a, b)
    assert np.corrcoef(a.ravel(), c.ravel())[0, 1] < 0.5


def test_grid_field_interpolates_nodes_and_is_nan_outside():
    field = synthesize_field(SPEC, REGION)
    i, j = 40, 57
    value = field(np.deg2rad(field.lat_deg[i]), np.deg2rad(field.lon_deg[j]))
    assert value == pytest.approx(field.values_mgal[i, j] * MGAL, abs=1e-12)
    outside = field(np.deg2rad([field.lat_deg[0] - 0.1, 30.5]),
                    np.deg2rad([124.5, field.lon_deg[-1] + 0.1]))
    assert np.all(np.isnan(outside))


def test_grid_field_is_smooth_between_nodes():
    """C2 spline: the second difference along a fine line (200 steps per node) never jumps.

    A C1-only interpolant would change it by O(1) of its size at each node.
    """
    field = synthesize_field(SPEC, REGION)
    lat = np.deg2rad(np.linspace(30.5, 30.6, 2001))
    g = field(lat, np.deg2rad(124.7)) / MGAL
    d2 = np.diff(g, 2)
    assert np.max(np.abs(np.diff(d2))) < 0.03 * np.max(np.abs(d2))


def test_zero_field_shapes():
    z = ZeroField()
    assert z(0.5, 2.1) == 0.0
    assert z(np.zeros((3, 2)), 1.0).shape == (3, 2)


def test_analytic_gradient_matches_finite_differences():
    f = AnalyticField(30.0, 40.0, 25.0, 30.7, 124.2)
    rng = np.random.default_rng(3)
    lat = np.deg2rad(30.7 + rng.uniform(-1, 1, 50))
    lon = np.deg2rad(124.2 + rng.uniform(-1, 1, 50))
    h = 1e-7
    fd_lat = (f(lat + h, lon) - f(lat - h, lon)) / (2 * h)
    fd_lon = (f(lat, lon + h) - f(lat, lon - h)) / (2 * h)
    g_lat, g_lon = f.gradient(lat, lon)
    scale = np.max(np.abs(g_lat))
    assert np.max(np.abs(fd_lat - g_lat)) < 1e-6 * scale
    assert np.max(np.abs(fd_lon - g_lon)) < 1e-6 * scale


def test_grid_field_as_map_database_keeps_grid():
    field = GridField([0.0, 0.1, 0.2], [1.0, 1.1], np.arange(6.0).reshape(3, 2))
    db = field.as_map_database()
    np.testing.assert_array_equal(db.values_mgal, field.values_mgal)
