"""The corrected map: the map minus a solution's map-error field, where its nodes are."""

import numpy as np
import pytest

from gravnav_fg import earth
from gravnav_fg.gravity import correction
from gravnav_fg.gravity.error_field import NodeLattice
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.solution import Solution


def solution_with_field(lattice, nodes, error_mgal, sigma_mgal, prior_mgal=3.0):
    lat, lon = lattice.position(nodes)
    meta = {"map_error_field": {"lat0_deg": float(np.degrees(lattice.lat0_rad)),
                                "lon0_deg": float(np.degrees(lattice.lon0_rad)), "spacing_m": lattice.spacing_m,
                                "sigma_mgal": prior_mgal, "length_km": 3.0, "nodes": len(nodes)}}
    return Solution(estimator="batch", tracks={}, primary="smoothed", meta=meta,
                    map_error_nodes={"lat_deg": np.degrees(lat), "lon_deg": np.degrees(lon),
                                     "mgal": np.asarray(error_mgal, float), "sigma_mgal": np.asarray(sigma_mgal, float)})


def test_corrected_map_subtracts_the_interpolated_field_where_its_nodes_are():
    """A linear error field on a 6 x 6 node patch: inside the patch the corrected map is the
    map minus that field exactly (bilinear of a linear function) and its 1-sigma the nodes';
    outside, the map itself with the prior sigma. The grid is refined to the node spacing."""
    map_db = MapDatabase(30.0 + 0.05 * np.arange(9), 124.0 + 0.05 * np.arange(9),
                         np.add.outer(np.arange(9.0), 2 * np.arange(9.0)))
    lattice = NodeLattice(np.radians(30.2), np.radians(124.2), 1000.0)
    axis = np.arange(6)
    nodes = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    error = 0.5 * nodes[:, 0] - 0.2 * nodes[:, 1] + 1.0
    solution = solution_with_field(lattice, nodes, error, np.full(len(nodes), 1.5))
    corrected, sigma = correction.corrected_map(map_db, solution)
    assert corrected.resolution_deg[0] == pytest.approx(0.05 / 6)            # 5.5 km cells -> 6 x refined
    assert corrected.metadata["corrected_from"] == map_db.identity
    lat, lon = np.meshgrid(np.radians(corrected.lat_deg), np.radians(corrected.lon_deg), indexing="ij")
    x, y = lattice.coordinates(lat, lon)
    inside = (x >= 0) & (x < 5) & (y >= 0) & (y < 5)
    assert inside.sum() > 20 and (~inside).sum() > 20
    original = map_db.anomaly(lat, lon)[0] / earth.MGAL
    np.testing.assert_allclose(corrected.values_mgal[inside], (original - (0.5 * x - 0.2 * y + 1.0))[inside],
                               atol=1e-9)
    np.testing.assert_allclose(corrected.values_mgal[~inside], original[~inside], atol=1e-9)
    np.testing.assert_allclose(sigma[inside], 1.5)
    np.testing.assert_allclose(sigma[~inside], 3.0)


def test_a_solution_without_a_field_is_refused_by_name():
    with pytest.raises(ValueError, match="ekf solution has no map-error field"):
        correction.corrected_map(MapDatabase(np.arange(3.0), np.arange(3.0), np.zeros((3, 3))),
                                 Solution(estimator="ekf", tracks={}, primary="filtered"))


def test_map_rms_and_surveyed_points():
    """The surveyed points lie in the cells the track crosses, and the RMS is of map minus truth."""
    map_db = MapDatabase(30.0 + 0.05 * np.arange(9), 124.0 + 0.05 * np.arange(9), np.full((9, 9), 10.0))

    class Truth:
        lat = np.radians(np.full(50, 30.125))
        lon = np.radians(np.linspace(124.06, 124.14, 50))

    lat, lon = correction.surveyed_points(Truth, map_db)
    assert np.all((np.degrees(lat) > 30.1) & (np.degrees(lat) < 30.15))
    assert np.all((np.degrees(lon) > 124.05) & (np.degrees(lon) < 124.15)) and lat.size > 100
    assert correction.map_rms(map_db, lambda la, lo: np.full(np.shape(la), 8.0 * earth.MGAL), lat, lon) \
        == pytest.approx(2.0)
