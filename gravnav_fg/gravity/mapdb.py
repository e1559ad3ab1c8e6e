"""The on-board gravity map database: a regular lat/lon grid, value lookup and map gradients.

The map database is what the vehicle carries: a grid of free-air anomaly values
at cell centres, made from the true field by cell averaging plus production error
(:func:`gravnav_fg.gravity.production.make_map_database`) or read from a published grid (:mod:`gravnav_fg.gravity.io`).
Estimators only ever see this object.

Lookups
-------
``bilinear``
    Bilinear interpolation between the four surrounding nodes (exact for f = a + b x + c y + d x y,
    error O(h^2)).
``bicubic``
    Interpolating uniform cubic B-spline (C2-smooth, error O(h^4)). The B-spline coefficients are
    computed once per grid by the usual recursive prefilter (Unser, Aldroubi & Eden 1991,
    "Fast B-spline transforms for continuous image representation and interpolation",
    IEEE TPAMI 13(3), 277-285; here ``scipy.ndimage.spline_filter``) after padding the grid by
    point reflection (f(-k) = 2 f(0) - f(k)), which keeps the slope continuous at the edge.

Gradients (the paper's dg_y/dphi and dg_y/dlambda, under its Eq. (5))
---------------------------------------------------------------------
``nine-point``
    Least-squares plane g = a + b x + c y over the 3x3 neighbourhood of each node.
``full-plane``
    The same least-squares plane over a larger (2w+1) x (2w+1) window, w = ``full_plane_half_width``
    (default 2, i.e. 5x5).
``spline``
    The exact derivative of the ``bicubic`` lookup's B-spline (the derivative of its basis
    weights), so that the gradient is the derivative of the value the estimator reads: what a
    Gauss-Newton or Levenberg-Marquardt iteration needs to converge on a rough map, where the
    plane fits' smoothed slope differs from the interpolant's. Use it with ``bicubic`` lookup.
On a full symmetric window the plane's slope is b = sum(x_k g_k) / sum(x_k^2) (the regressors
1, x, y are orthogonal), a fixed linear filter, so both gradient grids are precomputed once and
looked up at the query point with the bilinear or bicubic interpolant. White map noise of std
sigma gives a slope noise std of sigma / sqrt(sum x_k^2) (sum x_k^2 = 6 for 3x3, 50 for 5x5, in
grid steps). Gradients are per radian of latitude / longitude, not per metre.

Valid region (outside it: value NaN and ``inside`` False, never extrapolation)
----------------------------------------------------------------------------
Let the grid nodes be indexed 0..n-1 along an axis. A query is inside when its fractional index
lies in [m, n-1-m] on both axes (with a 1e-9 grid-step tolerance), where the margin m is
0 for a bilinear lookup and 1 for a bicubic lookup (its 4x4 node stencil must be complete),
plus w for gradients (w = 1 for nine-point, ``full_plane_half_width`` for full-plane), because a
gradient node needs its complete fitting window; the spline gradient has the bicubic lookup's
margin (1). A query longitude is taken modulo 360 deg into the grid's [lon0, lon0 + 360), so
that a grid across the antimeridian (longitudes above 180 east of it, see
:mod:`gravnav_fg.gravity.io`) and tracks whose longitude is wrapped to [-180, 180) or not
meet.
"""

import hashlib
import json

import numpy as np
from numba import njit
from scipy import ndimage

from gravnav_fg.earth import MGAL, radii
from gravnav_fg.errors import MapError

#: Tolerance (in grid steps) for points on the edge of the valid region.
EDGE_TOL = 1e-9
#: Point-reflection padding (nodes) before the B-spline prefilter; the prefilter's own
#: boundary effect decays as 0.268^k, so 12 nodes push it below 1e-7 of the edge jump.
SPLINE_PAD = 12
_RAD2DEG = 180.0 / np.pi
_LOOKUPS = ("bilinear", "bicubic")
#: Decimals of the axes (deg) and of the values (mGal) that :attr:`MapDatabase.identity` hashes.
IDENTITY_DECIMALS_DEG = 9
IDENTITY_DECIMALS_MGAL = 6


@njit(cache=True)
def _locate(q, q0, dq, n, margin):
    """Cell index i and fraction t of coordinate q on a regular axis, or (-1, 0) if outside."""
    f = (q - q0) / dq
    if not (f >= margin - EDGE_TOL and f <= n - 1 - margin + EDGE_TOL):
        return -1, 0.0
    i = int(np.floor(f))
    hi = n - 2 - margin
    if hi < margin:
        return -1, 0.0
    if i > hi:
        i = hi
    if i < margin:
        i = margin
    return i, f - i


@njit(cache=True)
def _wrap_lon_deg(lon_deg, lon0):
    """The longitude lon_deg + k 360 deg (k whole) in [lon0, lon0 + 360): that of a grid whose
    first node is at lon0 (unchanged when already there)."""
    if lon_deg < lon0 or lon_deg >= lon0 + 360.0:
        return lon_deg - 360.0 * np.floor((lon_deg - lon0) / 360.0)
    return lon_deg


@njit(cache=True)
def _bspline_weights(s):
    """Uniform cubic B-spline weights of the 4 coefficients around fraction s in [0, 1]."""
    s2 = s * s
    s3 = s2 * s
    return ((1.0 - s) ** 3 / 6.0, (3.0 * s3 - 6.0 * s2 + 4.0) / 6.0,
            (-3.0 * s3 + 3.0 * s2 + 3.0 * s + 1.0) / 6.0, s3 / 6.0)


@njit(cache=True)
def _bspline_slopes(s):
    """d/ds of :func:`_bspline_weights`."""
    s2 = s * s
    return (-0.5 * (1.0 - s) ** 2, 1.5 * s2 - 2.0 * s, -1.5 * s2 + s + 0.5, 0.5 * s2)


@njit(cache=True)
def _spline_gradient_point(coeffs, pad, lat0, dlat, nlat, lon0, dlon, nlon, lat_deg, lon_deg):
    """(d/dlat, d/dlon) per degree of the bicubic B-spline at one point (NaN outside)."""
    i, t = _locate(lat_deg, lat0, dlat, nlat, 1)
    j, u = _locate(_wrap_lon_deg(lon_deg, lon0), lon0, dlon, nlon, 1)
    if i < 0 or j < 0:
        return np.nan, np.nan
    wt, wu = _bspline_weights(t), _bspline_weights(u)
    dt, du = _bspline_slopes(t), _bspline_slopes(u)
    r = i - 1 + pad
    c = j - 1 + pad
    d_lat = 0.0
    d_lon = 0.0
    for a in range(4):
        for b in range(4):
            v = coeffs[r + a, c + b]
            d_lat += dt[a] * wu[b] * v
            d_lon += wt[a] * du[b] * v
    return d_lat / dlat, d_lon / dlon


@njit(cache=True)
def _spline_gradient_many(coeffs, pad, lat0, dlat, nlat, lon0, dlon, nlon, lat_deg, lon_deg, out_lat, out_lon):
    for k in range(lat_deg.size):
        out_lat[k], out_lon[k] = _spline_gradient_point(coeffs, pad, lat0, dlat, nlat, lon0, dlon, nlon,
                                                        lat_deg[k], lon_deg[k])


@njit(cache=True)
def _interp_point(grid, pad, cubic, lat0, dlat, nlat, lon0, dlon, nlon, lat_deg, lon_deg):
    """Interpolate one point; ``grid`` is node values (bilinear) or padded B-spline coefficients."""
    margin = 1 if cubic else 0
    i, t = _locate(lat_deg, lat0, dlat, nlat, margin)
    j, u = _locate(_wrap_lon_deg(lon_deg, lon0), lon0, dlon, nlon, margin)
    if i < 0 or j < 0:
        return np.nan
    if not cubic:
        return ((1.0 - t) * ((1.0 - u) * grid[i, j] + u * grid[i, j + 1])
                + t * ((1.0 - u) * grid[i + 1, j] + u * grid[i + 1, j + 1]))
    t0, t1, t2, t3 = _bspline_weights(t)
    u0, u1, u2, u3 = _bspline_weights(u)
    r = i - 1 + pad
    c = j - 1 + pad
    acc = 0.0
    for a, wa in ((0, t0), (1, t1), (2, t2), (3, t3)):
        row = r + a
        acc += wa * (u0 * grid[row, c] + u1 * grid[row, c + 1]
                     + u2 * grid[row, c + 2] + u3 * grid[row, c + 3])
    return acc


@njit(cache=True)
def _interp_many(grid, pad, cubic, lat0, dlat, nlat, lon0, dlon, nlon, lat_deg, lon_deg, out):
    for k in range(lat_deg.size):
        out[k] = _interp_point(grid, pad, cubic, lat0, dlat, nlat, lon0, dlon, nlon,
                               lat_deg[k], lon_deg[k])


@njit(cache=True)
def _contains_many(lat0, dlat, nlat, lon0, dlon, nlon, margin, lat_deg, lon_deg, out):
    for k in range(lat_deg.size):
        out[k] = (_locate(lat_deg[k], lat0, dlat, nlat, margin)[0] >= 0
                  and _locate(_wrap_lon_deg(lon_deg[k], lon0), lon0, dlon, nlon, margin)[0] >= 0)


def regular_axis(axis, source="<memory>", key="axis"):
    """Check that ``axis`` is 1-D, strictly ascending and regular; return (start, step, n).

    Raises
    ------
    MapError
        Naming ``source`` and ``key`` if the axis is not 1-D, has fewer than 2 nodes, is not
        strictly ascending, or deviates from a regular spacing by more than 1e-4 steps.
    """
    axis = np.asarray(axis, dtype=np.float64)
    if axis.ndim != 1 or axis.size < 2:
        raise MapError(source, key,
                       f"need a 1-D axis with at least 2 nodes, got shape {axis.shape}")
    if not np.all(np.isfinite(axis)):
        raise MapError(source, key, "axis has non-finite coordinates")
    step = (axis[-1] - axis[0]) / (axis.size - 1)
    if not step > 0 or np.any(np.diff(axis) <= 0):
        raise MapError(source, key, "axis must be strictly ascending")
    dev = np.max(np.abs(axis - (axis[0] + step * np.arange(axis.size)))) / step
    if dev > 1e-4:
        raise MapError(source, key, f"irregular axis (deviation {dev:.3g} grid steps from regular "
                                    f"spacing {step:.6g}); only regular grids are supported")
    return float(axis[0]), float(step), int(axis.size)


def _as_points(lat_rad, lon_rad):
    """Degrees as flat float64 arrays, the broadcast shape, and whether both inputs are scalars."""
    if np.ndim(lat_rad) == 0 and np.ndim(lon_rad) == 0:
        return float(lat_rad) * _RAD2DEG, float(lon_rad) * _RAD2DEG, (), True
    lat, lon = np.broadcast_arrays(np.asarray(lat_rad, dtype=np.float64),
                                   np.asarray(lon_rad, dtype=np.float64))
    return (np.ascontiguousarray(lat).ravel() * _RAD2DEG,
            np.ascontiguousarray(lon).ravel() * _RAD2DEG, lat.shape, False)


class RegularGrid:
    """Values on a regular lat/lon node grid with bilinear and bicubic (B-spline) lookup.

    Parameters
    ----------
    lat_deg, lon_deg : array_like
        1-D strictly ascending, regular node coordinates (deg).
    values : array_like
        2-D [lat, lon] node values, all finite (any unit; lookups return the same unit).
    source : str
        Name used in error messages.

    Notes
    -----
    Valid region and edge handling: see the module docstring (margin 0 for bilinear, 1 for
    bicubic). Outside it the lookup returns NaN.
    """

    def __init__(self, lat_deg, lon_deg, values, source="<memory>"):
        self.lat0, self.dlat, self.nlat = regular_axis(lat_deg, source, "lat")
        self.lon0, self.dlon, self.nlon = regular_axis(lon_deg, source, "lon")
        values = np.ascontiguousarray(values, dtype=np.float64)
        if values.shape != (self.nlat, self.nlon):
            raise MapError(source, "values", f"shape {values.shape} does not match the axes "
                                             f"({self.nlat}, {self.nlon})")
        if not np.all(np.isfinite(values)):
            raise MapError(source, "values", f"{np.count_nonzero(~np.isfinite(values))} "
                                             "non-finite values (holes) in the grid")
        self.values = values
        self._coeffs = None

    @property
    def coeffs(self):
        """Padded cubic B-spline coefficients (computed on first use)."""
        if self._coeffs is None:
            padded = np.pad(self.values, SPLINE_PAD, mode="reflect", reflect_type="odd")
            self._coeffs = np.ascontiguousarray(
                ndimage.spline_filter(padded, order=3, mode="mirror"))
        return self._coeffs

    def _args(self, lookup):
        if lookup == "bilinear":
            return self.values, 0, False
        if lookup == "bicubic":
            return self.coeffs, SPLINE_PAD, True
        raise ValueError(f"lookup must be one of {_LOOKUPS}, got {lookup!r}")

    def lookup_deg(self, lat_deg, lon_deg, lookup="bilinear"):
        """Interpolate at flat float64 degree arrays (or two floats); NaN outside."""
        grid, pad, cubic = self._args(lookup)
        geo = (self.lat0, self.dlat, self.nlat, self.lon0, self.dlon, self.nlon)
        if isinstance(lat_deg, float):
            return _interp_point(grid, pad, cubic, geo[0], geo[1], geo[2], geo[3], geo[4],
                                 geo[5], lat_deg, lon_deg)
        out = np.empty(lat_deg.size)
        _interp_many(grid, pad, cubic, *geo, lat_deg, lon_deg, out)
        return out

    def spline_gradient_deg(self, lat_deg, lon_deg):
        """Derivatives (d/dlat, d/dlon) per degree of the bicubic lookup at flat float64 degree
        arrays (or two floats); NaN outside its valid region."""
        geo = (self.lat0, self.dlat, self.nlat, self.lon0, self.dlon, self.nlon)
        if isinstance(lat_deg, float):
            return _spline_gradient_point(self.coeffs, SPLINE_PAD, *geo, lat_deg, lon_deg)
        d_lat, d_lon = np.empty(lat_deg.size), np.empty(lat_deg.size)
        _spline_gradient_many(self.coeffs, SPLINE_PAD, *geo, lat_deg, lon_deg, d_lat, d_lon)
        return d_lat, d_lon

    def __call__(self, lat_rad, lon_rad, lookup="bilinear"):
        """Interpolate at radian coordinates of any (broadcastable) shape; NaN outside."""
        lat, lon, shape, scalar = _as_points(lat_rad, lon_rad)
        out = self.lookup_deg(lat, lon, lookup)
        return out if scalar else out.reshape(shape)


def plane_fit_kernels(half_width):
    """Correlation kernels (d/d row, d/d column), in value per grid step, of the LS plane fit.

    Over the (2w+1)^2 window with offsets x_k the plane slope is sum(x_k g_k) / sum(x_k^2).
    """
    k = np.arange(-half_width, half_width + 1, dtype=np.float64)
    col = np.broadcast_to(k, (k.size, k.size))
    kernel_col = col / np.sum(col**2)
    return np.ascontiguousarray(kernel_col.T), np.ascontiguousarray(kernel_col)


class MapDatabase:
    """A gridded gravity-anomaly map with value lookup and gradients (the paper's g_y).

    Parameters
    ----------
    lat_deg, lon_deg : array_like
        1-D ascending, regular cell-centre coordinates (deg).
    values_mgal : array_like
        2-D [lat, lon] anomaly values (mGal), all finite.
    metadata : dict, optional
        JSON-serializable provenance (stored in files, not part of :attr:`identity`).
    full_plane_half_width : int
        Half-width w of the full-plane fitting window, (2w+1)^2 nodes (default 2).
    source : str
        Name of the origin used in error messages (e.g. the file path).

    Attributes
    ----------
    lat_deg, lon_deg, values_mgal : numpy.ndarray
        Read-only copies of the grid.
    identity : str
        First 16 hex digits of the SHA-256 of the axes and values (float64, little endian),
        rounded to :data:`IDENTITY_DECIMALS_DEG` and :data:`IDENTITY_DECIMALS_MGAL` decimals:
        the same map computed on another CPU differs in the last bits (the FFT's and BLAS's
        vectorized code paths), 1e-14 mGal, far below any map's accuracy.
    metadata : dict

    Notes
    -----
    All lookups take latitude/longitude in radians of any broadcastable shape (two scalars give
    Python scalars back) and return NaN / False outside the valid region described in the
    module docstring.
    """

    def __init__(self, lat_deg, lon_deg, values_mgal, metadata=None, full_plane_half_width=2,
                 source="<memory>"):
        if int(full_plane_half_width) < 1:
            raise MapError(source, "full_plane_half_width",
                           f"must be >= 1, got {full_plane_half_width}")
        self._grid = RegularGrid(lat_deg, lon_deg, values_mgal, source)
        self.lat_deg = _readonly(lat_deg)
        self.lon_deg = _readonly(lon_deg)
        self.values_mgal = _readonly(self._grid.values)
        self.metadata = dict(metadata or {})
        self.full_plane_half_width = int(full_plane_half_width)
        self.source = str(source)
        digest = hashlib.sha256()
        for arr, decimals in ((self.lat_deg, IDENTITY_DECIMALS_DEG), (self.lon_deg, IDENTITY_DECIMALS_DEG),
                              (self.values_mgal, IDENTITY_DECIMALS_MGAL)):
            digest.update(np.asarray(arr.shape, dtype="<i8").tobytes())
            digest.update(np.ascontiguousarray(np.round(arr, decimals) + 0.0, dtype="<f8").tobytes())
        self.identity = digest.hexdigest()[:16]
        self._gradient_grids = {}

    def __repr__(self):
        return (f"MapDatabase({self.lat_deg.size}x{self.lon_deg.size}, "
                f"lat {self.lat_deg[0]:.4f}..{self.lat_deg[-1]:.4f}, "
                f"lon {self.lon_deg[0]:.4f}..{self.lon_deg[-1]:.4f}, "
                f"step {self.resolution_deg[0]:.4g} x {self.resolution_deg[1]:.4g} deg, "
                f"identity {self.identity})")

    @property
    def resolution_deg(self):
        """Node spacing (dlat, dlon) in degrees."""
        return self._grid.dlat, self._grid.dlon

    def half_width(self, method):
        """Plane-fit half-width w of a gradient method ("nine-point" -> 1, "full-plane" -> w)."""
        if method == "nine-point":
            return 1
        if method == "full-plane":
            return self.full_plane_half_width
        raise ValueError(f"gradient method must be 'nine-point' or 'full-plane', got {method!r}")

    def gradient_grids(self, method="nine-point"):
        """Node gradient grids (d/dphi, d/dlambda) in m/s^2 per rad, and their lat/lon axes.

        Defined on the nodes whose complete fitting window lies in the map (w nodes in from
        each edge). Returns ``(lat_deg, lon_deg, d_dlat, d_dlon)``.
        """
        w = self.half_width(method)
        if method not in self._gradient_grids:
            n_lat, n_lon = self.values_mgal.shape
            if n_lat < 2 * w + 2 or n_lon < 2 * w + 2:
                raise MapError(self.source, "values",
                               f"grid {n_lat}x{n_lon} too small for {method} fitting "
                               f"(needs at least {2 * w + 2} nodes per axis)")
            k_row, k_col = plane_fit_kernels(w)
            crop = (slice(w, n_lat - w), slice(w, n_lon - w))
            step_lat = np.deg2rad(self._grid.dlat)
            step_lon = np.deg2rad(self._grid.dlon)
            d_lat = ndimage.correlate(self.values_mgal, k_row, mode="nearest")[crop]
            d_lon = ndimage.correlate(self.values_mgal, k_col, mode="nearest")[crop]
            axes = (self.lat_deg[w:n_lat - w], self.lon_deg[w:n_lon - w])
            self._gradient_grids[method] = (
                RegularGrid(*axes, d_lat * (MGAL / step_lat), self.source),
                RegularGrid(*axes, d_lon * (MGAL / step_lon), self.source))
        g_lat, g_lon = self._gradient_grids[method]
        lat_axis = self.lat_deg[w:self.lat_deg.size - w]
        lon_axis = self.lon_deg[w:self.lon_deg.size - w]
        return lat_axis, lon_axis, g_lat.values, g_lon.values

    def anomaly(self, lat_rad, lon_rad, method="bilinear"):
        """Map anomaly g_y(phi, lambda) in m/s^2 and the inside flag.

        Parameters
        ----------
        lat_rad, lon_rad : float or array_like
            Query position (rad), broadcastable.
        method : {"bilinear", "bicubic"}

        Returns
        -------
        value : float or numpy.ndarray
            Anomaly (m/s^2); NaN outside the valid region.
        inside : bool or numpy.ndarray
        """
        lat, lon, shape, scalar = _as_points(lat_rad, lon_rad)
        val = self._grid.lookup_deg(lat, lon, method) * MGAL
        if scalar:
            return val, val == val
        val = val.reshape(shape)
        return val, ~np.isnan(val)

    def gradient(self, lat_rad, lon_rad, method="nine-point", lookup="bilinear"):
        """Map gradient (dg_y/dphi, dg_y/dlambda) of the paper's Eq. (5), m/s^2 per rad.

        Parameters
        ----------
        lat_rad, lon_rad : float or array_like
            Query position (rad), broadcastable.
        method : {"nine-point", "full-plane", "spline"}
            Plane-fit window: 3x3 or (2w+1)^2 nodes; or the bicubic lookup's own derivative.
        lookup : {"bilinear", "bicubic"}
            Interpolation of the precomputed node gradients at the query point (plane fits).

        Returns
        -------
        d_dlat, d_dlon : float or numpy.ndarray
            NaN outside the valid region (margin w + 0 or w + 1 nodes, module docstring).
        inside : bool or numpy.ndarray
        """
        lat, lon, shape, scalar = _as_points(lat_rad, lon_rad)
        if method == "spline":
            d_lat, d_lon = self._grid.spline_gradient_deg(lat, lon)
            d_lat, d_lon = d_lat * (MGAL * _RAD2DEG), d_lon * (MGAL * _RAD2DEG)
        else:
            self.gradient_grids(method)
            g_lat, g_lon = self._gradient_grids[method]
            d_lat = g_lat.lookup_deg(lat, lon, lookup)
            d_lon = g_lon.lookup_deg(lat, lon, lookup)
        if scalar:
            return d_lat, d_lon, d_lat == d_lat
        d_lat = d_lat.reshape(shape)
        return d_lat, d_lon.reshape(shape), ~np.isnan(d_lat)

    def evaluate(self, lat_rad, lon_rad, lookup="bilinear", gradient="nine-point"):
        """Value and gradient in one call: (value, d_dlat, d_dlon, inside), all in SI.

        ``inside`` is True only where both the value and the gradient are defined; elsewhere
        all three outputs are NaN.
        """
        val, _ = self.anomaly(lat_rad, lon_rad, lookup)
        d_lat, d_lon, inside = self.gradient(lat_rad, lon_rad, gradient, lookup)
        if np.ndim(inside) == 0:
            if not inside:
                val = np.nan
        else:
            val = np.where(inside, val, np.nan)
        return val, d_lat, d_lon, inside

    def contains(self, lat_rad, lon_rad, margin=0):
        """Whether points lie within the node hull shrunk by ``margin`` nodes (bool array)."""
        lat, lon, shape, _ = _as_points(lat_rad, lon_rad)
        g = self._grid
        out = np.empty(np.size(lat), dtype=np.bool_)
        _contains_many(g.lat0, g.dlat, g.nlat, g.lon0, g.dlon, g.nlon, int(margin),
                       np.atleast_1d(lat), np.atleast_1d(lon), out)
        return out.reshape(shape)

    def metric_spacing_m(self):
        """North and east node spacing (m) of each grid row: arrays (dy, dx), length n_lat."""
        r_m, r_n = radii(np.deg2rad(self.lat_deg))
        dy = r_m * np.deg2rad(self._grid.dlat)
        dx = r_n * np.cos(np.deg2rad(self.lat_deg)) * np.deg2rad(self._grid.dlon)
        return dy, dx

    def to_dataarray(self):
        """The grid as an ``xarray.DataArray`` named ``z`` (dims lat, lon; units mGal)."""
        import xarray as xr

        return xr.DataArray(
            np.array(self.values_mgal), dims=("lat", "lon"), name="z",
            coords={"lat": ("lat", np.array(self.lat_deg), {"units": "degrees_north"}),
                    "lon": ("lon", np.array(self.lon_deg), {"units": "degrees_east"})},
            attrs={"units": "mGal", "long_name": "free-air gravity anomaly",
                   "identity": self.identity,
                   "full_plane_half_width": self.full_plane_half_width,
                   "gravnav_metadata": json.dumps(self.metadata, sort_keys=True)})


def _readonly(a):
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr
