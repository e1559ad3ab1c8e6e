"""The map-error field's Gauss-Markov random field against its target covariance, and its lattice."""

import numpy as np
import pytest
from scipy import special
from scipy.sparse import linalg as sparse_linalg

from gravnav_fg import earth
from gravnav_fg.gravity import error_field as ef


def square(half):
    axis = np.arange(-half, half + 1)
    return np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)


def centre_column(nodes, field):
    """Covariance of every node with the centre node ((m/s^2)^2), from the precision."""
    e = np.zeros(len(nodes))
    e[len(nodes) // 2] = 1.0
    return sparse_linalg.spsolve(ef.precision(nodes, field), e)


def test_efolding_constant_and_matern_correlation():
    x = ef.efolding_kappa_l()
    assert x * special.k1(x) == pytest.approx(np.exp(-1.0), rel=1e-10)
    field = ef.MapErrorField(3.0, 2.5)
    assert field.correlation(2500.0) == pytest.approx(np.exp(-1.0), rel=1e-9)
    assert field.correlation(0.0) == 1.0 and 0 < field.correlation(1e4) < 0.01


@pytest.mark.parametrize("length_km, spacing_km", [(3.2, 1.0), (3.2, 0.5), (2.4, 0.8)])
def test_lattice_field_matches_the_matern_target(length_km, spacing_km):
    """Interior variance sigma^2, and the correlation out to three lengths within 0.05 of the
    target's along an axis and 0.07 along a diagonal (the five-point stencil's anisotropy;
    measured at most 0.041 and 0.061 for h <= L / 3)."""
    field = ef.MapErrorField(3.7, length_km, spacing_km)
    half = int(np.ceil(6 * length_km / spacing_km))
    nodes = square(half)
    column = centre_column(nodes, field)
    variance = column[len(nodes) // 2]
    assert np.sqrt(variance) == pytest.approx(field.sigma_m_s2, rel=2e-3)
    lags = np.arange(0, int(3 * length_km / spacing_km) + 1)
    for direction, tolerance in (((1, 0), 0.05), ((1, 1), 0.07)):
        index = [np.flatnonzero((nodes[:, 0] == lag * direction[0]) & (nodes[:, 1] == lag * direction[1]))[0]
                 for lag in lags]
        distance = lags * spacing_km * 1e3 * np.hypot(*direction)
        assert np.max(np.abs(column[index] / variance - field.correlation(distance))) < tolerance


def test_the_free_boundary_is_conservative_and_the_margin_keeps_it_off_the_track():
    """At the edge of a node set the variance is larger than inside (never pulled to zero);
    a default margin's worth of nodes in, it is within 5 % of sigma^2."""
    field = ef.MapErrorField(3.7, 3.2, 1.0)
    nodes = square(12)
    q = ef.precision(nodes, field).toarray()
    sigma = np.sqrt(np.diag(np.linalg.inv(q)))
    edge = np.max(np.abs(nodes), axis=1) == 12
    assert np.all(sigma[edge] > field.sigma_m_s2 * 1.05)
    reach = int(np.ceil(field.margin_m / field.spacing_m))
    inner = np.max(np.abs(nodes), axis=1) <= 12 - reach
    np.testing.assert_allclose(sigma[inner], field.sigma_m_s2, rtol=0.05)


def test_stencil_rows_are_the_five_point_operator_with_free_boundary():
    nodes = np.array([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1], [5, 5]])
    k = ef.stencil_matrix(nodes, 0.5).toarray()
    np.testing.assert_allclose(k[0], [0.25 + 4, -1, -1, -1, -1, 0])
    np.testing.assert_allclose(k[1], [-1, 0.25 + 1, 0, 0, 0, 0])
    np.testing.assert_allclose(k[5], [0, 0, 0, 0, 0, 0.25])
    np.testing.assert_allclose(k, k.T)


def test_lattice_positions_cells_and_bilinear_weights():
    lattice = ef.NodeLattice(np.radians(30.7), np.radians(124.2), 800.0)
    nodes = np.array([[3, -2], [0, 0]])
    lat, lon = lattice.position(nodes)
    x, y = lattice.coordinates(lat, lon)
    np.testing.assert_allclose(np.stack([x, y], -1), nodes, atol=1e-9)
    r_m, _ = earth.radii(np.radians(30.7))
    assert (lat[0] - lattice.lat0_rad) * r_m == pytest.approx(-1600.0, rel=1e-12)
    rng = np.random.default_rng(4)
    for _ in range(20):
        point = lattice.position(rng.uniform(-5, 5, size=(1, 2)))
        corners = lattice.cell(point[0][0], point[1][0])
        w, dw = lattice.bilinear(corners, point[0][0], point[1][0])
        assert np.all(w >= -1e-12) and w.sum() == pytest.approx(1.0)
        clat, clon = lattice.position(corners)           # a linear function is reproduced exactly
        f = lambda la, lo: 3.0 * la - 2.0 * lo
        assert w @ f(clat, clon) == pytest.approx(f(point[0][0], point[1][0]), rel=1e-9)
        for axis, step in ((0, 1e-8), (1, 1e-8)):       # weight derivatives against differences
            shifted = [point[0][0], point[1][0]]
            shifted[axis] += step
            w_up, _ = lattice.bilinear(corners, *shifted)
            shifted[axis] -= 2 * step
            w_down, _ = lattice.bilinear(corners, *shifted)
            np.testing.assert_allclose(dw[:, axis], (w_up - w_down) / (2 * step), rtol=1e-5, atol=1e-3)


def test_nodes_near_cover_every_point_cell_and_the_margin():
    lattice = ef.NodeLattice(np.radians(30.7), np.radians(124.2), 1000.0)
    lat, lon = lattice.position(np.array([[0.3, 0.4], [10.6, 2.2]]))
    nodes = lattice.nodes_near(lat, lon, 2500.0)
    have = {tuple(p) for p in nodes.tolist()}
    for la, lo in zip(lat, lon):
        assert all(tuple(p) in have for p in lattice.cell(la, lo).tolist())
    assert (-3, -3) in have and (14, 6) in have and (-4, 0) not in have and (15, 2) not in have
    assert len(have) == len(nodes)
