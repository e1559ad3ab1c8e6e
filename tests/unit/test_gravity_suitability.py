"""Suitability metrics: flat field, pure ramp and white random field against their definitions."""

import numpy as np
import pytest

from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.gravity.suitability import (along_track, rank_regions, suitability_maps,
                                            window_metrics)

LAT = 30.0 + 0.05 * np.arange(30)
LON = 124.0 + 0.05 * np.arange(40)
I, J = np.meshgrid(np.arange(30.0), np.arange(40.0), indexing="ij")


def interior(maps, name):
    arr = maps[name]
    return arr[np.isfinite(arr)]


def test_flat_field():
    maps = suitability_maps(MapDatabase(LAT, LON, np.full(I.shape, 12.5)), window=5)
    for name in ("std_mgal", "roughness_mgal", "roughness_lat_mgal", "slope_mgal_km"):
        assert np.all(interior(maps, name) == 0.0)
    np.testing.assert_allclose(interior(maps, "entropy"), np.log(25), rtol=1e-12)  # maximum
    assert np.all(interior(maps, "corr_lat") == 1.0) and np.all(interior(maps, "corr_lon") == 1.0)
    zero = suitability_maps(MapDatabase(LAT, LON, np.zeros(I.shape)), window=3)
    np.testing.assert_allclose(interior(zero, "entropy"), np.log(9))
    # NaN border of width window // 2, values elsewhere
    assert np.isnan(maps["std_mgal"][1, 10]) and np.isfinite(maps["std_mgal"][2, 2])
    assert np.isnan(maps["std_mgal"][-2, 10]) and np.isfinite(maps["std_mgal"][-3, -3])


@pytest.mark.parametrize("window", [3, 5, 7])
def test_pure_ramp(window):
    a, b = 2.0, -3.0                                    # mGal per grid step
    db = MapDatabase(LAT, LON, 100.0 + a * I + b * J)
    maps = suitability_maps(db, window)
    np.testing.assert_allclose(interior(maps, "roughness_lat_mgal"), abs(a))
    np.testing.assert_allclose(interior(maps, "roughness_lon_mgal"), abs(b))
    np.testing.assert_allclose(interior(maps, "roughness_mgal"), 0.5 * (abs(a) + abs(b)))
    # discrete uniform offsets 0..w-1 have variance (w^2 - 1) / 12 on each axis
    np.testing.assert_allclose(interior(maps, "std_mgal"),
                               np.sqrt((a**2 + b**2) * (window**2 - 1) / 12), rtol=1e-9)
    dy, dx = db.metric_spacing_m()
    half = window // 2
    rows = slice(half, LAT.size - half)
    # slope uses the spacing of each cell's row: mean over the window's first w-1 rows
    expected = np.array([np.mean(np.hypot(a / (dy[r:r + window - 1] / 1e3),
                                          b / (dx[r:r + window - 1] / 1e3)))
                         for r in range(LAT.size - window + 1)])
    np.testing.assert_allclose(maps["slope_mgal_km"][rows, 20], expected, rtol=1e-9)


def test_ramp_correlation_closed_form():
    """Along a pure lon-ramp, rho_lat = 1; rho_lon = 0 for w = 3 and 1/2 for w = 5.

    With d = j - (w-1)/2: rho = [sum d_j d_(j+1) / (w-1)] / [sum d_j^2 / w]; w = 5 gives
    (4/4) / (10/5).
    """
    db = MapDatabase(LAT, LON, 7.0 * J)
    for window, rho_lon in ((3, 0.0), (5, 0.5)):
        maps = suitability_maps(db, window)
        np.testing.assert_allclose(interior(maps, "corr_lat"), 1.0, atol=1e-12)
        np.testing.assert_allclose(interior(maps, "corr_lon"), rho_lon, atol=1e-12)


def test_entropy_matches_direct_formula_and_spike():
    rng = np.random.default_rng(4)
    values = rng.normal(0.0, 10.0, I.shape)
    maps = window_metrics(values, np.ones(30), np.ones(30), 5)
    block = np.abs(values[3:8, 11:16])
    p = block / block.sum()
    assert maps["entropy"][3, 11] == pytest.approx(-np.sum(p * np.log(p)), rel=1e-10)
    spike = np.zeros((5, 5))
    spike[2, 2] = 9.0
    assert window_metrics(spike, np.ones(5), np.ones(5), 5)["entropy"][0, 0] == pytest.approx(0.0)


def test_white_random_field():
    """White N(0, s^2): std ~ s, roughness ~ 2 s / sqrt(pi), correlations ~ 0, entropy < ln N."""
    sigma = 5.0
    values = np.random.default_rng(7).normal(0.0, sigma, (200, 200))
    m = window_metrics(values, np.ones(200), np.ones(200), 15)
    assert np.mean(m["std_mgal"]) == pytest.approx(sigma, rel=0.03)
    assert np.mean(m["roughness_mgal"]) == pytest.approx(2 * sigma / np.sqrt(np.pi), rel=0.03)
    assert abs(np.mean(m["corr_lat"])) < 0.03 and abs(np.mean(m["corr_lon"])) < 0.03
    # forward differences from the same node: gy, gx ~ N(0, 2 s^2) with covariance s^2, i.e.
    # principal variances 3 s^2 and s^2; E|grad| for those by a large independent sample
    z = np.random.default_rng(0).standard_normal((2, 1_000_000))
    expected = np.mean(np.hypot(np.sqrt(3) * sigma * z[0], sigma * z[1]))
    assert np.mean(m["slope_mgal_km"]) == pytest.approx(expected, rel=0.02)
    assert np.all(m["entropy"] < np.log(225))
    smooth = window_metrics(np.cumsum(np.cumsum(values, 0), 1), np.ones(200), np.ones(200), 15)
    assert np.mean(smooth["corr_lat"]) > 0.5                  # integrated noise is correlated


def test_along_track_and_ranking():
    rough = np.zeros(I.shape)
    rough[:, 20:] = np.random.default_rng(1).normal(0.0, 10.0, (30, 20))
    db = MapDatabase(LAT, LON, 50.0 + rough + 0.1 * I)
    maps = suitability_maps(db, 5)
    track = along_track(db, np.deg2rad(LAT[[10, 10, 0]]), np.deg2rad(LON[[5, 30, 5]]), maps=maps)
    assert track["std_mgal"][0] == pytest.approx(maps["std_mgal"][10, 5])
    assert track["std_mgal"][1] == pytest.approx(maps["std_mgal"][10, 30])
    assert np.isnan(track["std_mgal"][2])
    table = rank_regions(db, {"flat": (30.2, 31.2, 124.1, 124.9),
                              "rough": (30.2, 31.2, 125.1, 125.9)}, window=5)
    assert [r["name"] for r in table] == ["rough", "flat"]
    assert table[0]["rank"] == 1 and table[0]["mean_rank"] < table[1]["mean_rank"]
    assert table[0]["std_mgal"] > table[1]["std_mgal"]
    with pytest.raises(ValueError, match="outside"):
        rank_regions(db, {"outside": (10.0, 11.0, 0.0, 1.0)})
