"""The map's error as a random field over the map: a Gauss-Markov random field on a node lattice.

A gridded map's error e = map - truth (production error plus the field between the grid
nodes) belongs to places, not to the track: a vehicle that crosses a cell again, or runs a
survey line 2 km from the last one, reads the same or a correlated error. This module models
e as a zero-mean Matern field of smoothness nu = 1 in 2-D,

    C(r) = sigma^2 (kappa r) K_1(kappa r),

with kappa set by the e-folding length L of the scenario's map-error budget (C(L) = sigma^2 / e,
the quantity :class:`gravnav_fg.measurements.MapErrorModel` states for the along-track model,
so one budget serves both). It is carried on a square lattice of nodes ``h`` apart by the
stochastic-PDE Gauss-Markov random field of Lindgren, Rue & Lindstrom (2011, *J. R. Stat. Soc.
B* 73(4), 423-498, Sects. 2.2-2.3): (kappa^2 - Laplacian)(tau e) = white noise, whose
five-point discretization gives one residual per node i,

    r_i = s [(kappa^2 h^2 + n_i) e_i - sum_{j ~ i} e_j] ~ N(0, 1),

``n_i`` the number of i's four lattice neighbours that exist (a free, Neumann, boundary: the
variance grows near the edge of the node set, conservatively, instead of being pulled to zero
as fixed zero neighbours would). The precision is Q = s^2 K^T K with K = kappa^2 h^2 I + L,
L the node set's graph Laplacian: sparse, and each residual a factor on at most five nodes. The
scale ``s`` is set so that a node far from any edge has variance sigma^2 (computed on a lattice
large enough for the edge not to matter: the continuum's sigma^2 = 1 / (4 pi kappa^2 tau^2)
holds only as kappa h -> 0). Between nodes the error is read by bilinear interpolation.

Nodes are indexed by integer lattice coordinates (i east, j north) of a local grid
(:class:`NodeLattice`) whose metric scale is that of its origin's latitude.
"""

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy import sparse, special
from scipy.sparse import linalg as sparse_linalg

from .. import earth


@lru_cache(maxsize=1)
def efolding_kappa_l():
    """kappa L of a Matern (nu = 1) correlation whose e-folding length is L: the root of
    x K_1(x) = 1/e (solved on first use: ``scipy.optimize`` is not imported with this module)."""
    from scipy.optimize import brentq

    return float(brentq(lambda x: x * special.k1(x) - np.exp(-1.0), 0.1, 10.0))


def matern_correlation(distance_m, kappa_per_m):
    """Correlation of the Matern nu = 1 field at ``distance_m``: (kappa r) K_1(kappa r), 1 at 0."""
    x = kappa_per_m * np.abs(np.asarray(distance_m, float))
    with np.errstate(invalid="ignore"):
        return np.where(x > 0, x * special.k1(np.maximum(x, 1e-300)), 1.0)


@dataclass(frozen=True)
class MapErrorField:
    """The spatial map-error model: sigma, e-folding length and the node lattice's spacing.

    Attributes
    ----------
    sigma_mgal : float
        Stationary 1-sigma of the map error, mGal.
    length_km : float
        Distance at which the correlation falls to 1/e, km.
    node_spacing_km : float
        Lattice spacing h, km. For h <= L / 3 the lattice's correlation is within 0.05 of the
        target's along the lattice axes and 0.07 along its diagonals
        (``tests/unit/test_gravity_error_field.py``).
    margin_km : float
        Nodes are made within this distance of the track (default 0: the practical range
        sqrt(8) / kappa, where the correlation is 0.14), so that the free boundary's extra
        variance stays away from the track.
    """

    sigma_mgal: float = field(metadata={"min": 0.0, "exclusive": True})
    length_km: float = field(metadata={"min": 0.0, "exclusive": True})
    node_spacing_km: float = field(default=1.0, metadata={"min": 0.0, "exclusive": True})
    margin_km: float = field(default=0.0, metadata={"min": 0.0})

    @property
    def sigma_m_s2(self):
        """Stationary 1-sigma, m/s^2."""
        return self.sigma_mgal * earth.MGAL

    @property
    def kappa_per_m(self):
        """Matern kappa, 1/m."""
        return efolding_kappa_l() / (self.length_km * 1e3)

    @property
    def spacing_m(self):
        return self.node_spacing_km * 1e3

    @property
    def margin_m(self):
        """Distance from the track within which nodes are made, m."""
        return self.margin_km * 1e3 if self.margin_km > 0 else np.sqrt(8.0) / self.kappa_per_m

    @property
    def kappa_h(self):
        """kappa h, the lattice's only shape parameter."""
        return self.kappa_per_m * self.spacing_m

    @property
    def residual_scale(self):
        """The scale s of each node's residual (1 / (m/s^2)) giving interior variance sigma^2."""
        return np.sqrt(unit_interior_variance(round(self.kappa_h, 12))) / self.sigma_m_s2

    def correlation(self, distance_m):
        """Target correlation at ``distance_m`` (:func:`matern_correlation`)."""
        return matern_correlation(distance_m, self.kappa_per_m)


def stencil_matrix(nodes, kappa_h):
    """K = kappa^2 h^2 I + L over ``nodes`` (N, 2) integer lattice coordinates, L the graph
    Laplacian of their 4-neighbour adjacency (scipy CSR, N x N)."""
    nodes = np.asarray(nodes, np.int64).reshape(-1, 2)
    index = {tuple(p): n for n, p in enumerate(nodes.tolist())}
    rows, cols = [], []
    for n, (i, j) in enumerate(nodes.tolist()):
        for p in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            m = index.get(p)
            if m is not None:
                rows.append(n)
                cols.append(m)
    size = len(nodes)
    adjacency = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(size, size))
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return (sparse.diags(kappa_h**2 + degree) - adjacency).tocsr()


def precision(nodes, error_field):
    """Precision Q = s^2 K^T K of the map error at ``nodes`` ((m/s^2)^-2, scipy CSC)."""
    k = stencil_matrix(nodes, error_field.kappa_h)
    return (error_field.residual_scale**2 * (k.T @ k)).tocsc()


@lru_cache(maxsize=64)
def unit_interior_variance(kappa_h):
    """Variance of the centre node of K^T K's inverse on a square lattice wide enough
    (12 / (kappa h) + 10 nodes a side) for its free edge not to matter."""
    half = int(np.ceil(6.0 / kappa_h)) + 5
    axis = np.arange(-half, half + 1)
    nodes = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    k = stencil_matrix(nodes, kappa_h)
    centre = np.zeros(len(nodes))
    centre[len(nodes) // 2] = 1.0
    column = sparse_linalg.spsolve((k.T @ k).tocsc(), centre)
    return float(column[len(nodes) // 2])


@dataclass(frozen=True)
class NodeLattice:
    """A square lattice of map-error nodes ``spacing_m`` apart, node (0, 0) at the origin.

    East and north lattice coordinates are x = (lon - lon0) R_N cos(lat0) / spacing and
    y = (lat - lat0) R_M / spacing, the local metric at the origin on the ellipsoid (over 50 km at 30 deg
    the east scale changes by 0.4 %).
    """

    lat0_rad: float
    lon0_rad: float
    spacing_m: float

    @property
    def metres_per_rad(self):
        """(north m per rad of latitude, east m per rad of longitude) at the origin."""
        r_m, r_n = earth.radii(self.lat0_rad)
        return float(r_m), float(r_n * np.cos(self.lat0_rad))

    def coordinates(self, lat_rad, lon_rad):
        """Lattice coordinates (x east, y north), in node spacings (the longitude difference
        modulo 2 pi, as across the antimeridian)."""
        north, east = self.metres_per_rad
        x = earth.lon_difference(lon_rad, self.lon0_rad) * east / self.spacing_m
        y = (np.asarray(lat_rad, float) - self.lat0_rad) * north / self.spacing_m
        return x, y

    def position(self, nodes):
        """(lat, lon) in rad of ``nodes`` (N, 2)."""
        nodes = np.asarray(nodes, float).reshape(-1, 2)
        north, east = self.metres_per_rad
        return self.lat0_rad + nodes[:, 1] * self.spacing_m / north, self.lon0_rad + nodes[:, 0] * self.spacing_m / east

    def cell(self, lat_rad, lon_rad):
        """The four corners (4, 2) of the cell holding a point: (i, j), (i+1, j), (i, j+1),
        (i+1, j+1)."""
        x, y = self.coordinates(lat_rad, lon_rad)
        i, j = int(np.floor(x)), int(np.floor(y))
        return np.array([[i, j], [i + 1, j], [i, j + 1], [i + 1, j + 1]])

    def bilinear(self, corners, lat_rad, lon_rad):
        """Bilinear weights (4,) of a cell's ``corners`` (:meth:`cell`) at a point, and their
        derivatives (4, 2) with respect to (lat, lon) in rad. Outside the cell the weights
        extrapolate linearly (they still sum to 1)."""
        x, y = self.coordinates(lat_rad, lon_rad)
        fx, fy = float(x) - corners[0, 0], float(y) - corners[0, 1]
        weights = np.array([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
        dw_dx = np.array([-(1 - fy), 1 - fy, -fy, fy])
        dw_dy = np.array([-(1 - fx), -fx, 1 - fx, fx])
        north, east = self.metres_per_rad
        return weights, np.stack([dw_dy * north / self.spacing_m, dw_dx * east / self.spacing_m], -1)

    def nodes_near(self, lat_rad, lon_rad, margin_m):
        """Sorted unique nodes (N, 2) within ``margin_m`` (Chebyshev distance, rounded up to
        whole spacings) of the cells holding the points."""
        x, y = self.coordinates(lat_rad, lon_rad)
        cells = np.unique(np.stack([np.floor(x), np.floor(y)], -1).astype(np.int64), axis=0)
        reach = int(np.ceil(margin_m / self.spacing_m))
        offsets = np.arange(-reach, reach + 2)               # the cell's far corner is +1
        grid = np.stack(np.meshgrid(offsets, offsets, indexing="ij"), -1).reshape(-1, 2)
        return np.unique((cells[:, None, :] + grid[None, :, :]).reshape(-1, 2), axis=0)
