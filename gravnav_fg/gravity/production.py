"""Map production: the on-board map made from the true field (:func:`make_map_database`).

Each map value is the mean of the true grid over its cell plus production error: white,
spatially correlated, a constant offset and a misregistration shift (:class:`MapSpec`, a
scenario's ``[map]`` table).
"""

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import ndimage

from gravnav_fg.earth import MGAL, radii
from gravnav_fg.gravity.mapdb import MapDatabase, regular_axis
from gravnav_fg.schema import NONNEG, POSITIVE


@dataclass(frozen=True)
class MapSpec:
    """How the on-board map is produced from the true field (see :func:`make_map_database`).

    Attributes
    ----------
    resolution_deg : float
        Map cell size in latitude and longitude (deg); 0.05 in the paper.
    white_error_mgal : float
        Std of independent per-cell production error (mGal).
    correlated_error_mgal : float
        Std of spatially correlated production error (mGal).
    correlated_error_length_km : float
        Correlation length L of the correlated error, covariance exp(-r^2 / L^2) (km).
    offset_mgal : float
        Constant offset (datum/bias) added to the whole map (mGal).
    shift_north_m, shift_east_m : float
        Misregistration: the map content is displaced by this much, i.e. the map value at
        (phi, lambda) is the true cell mean at (phi - dN / R_M, lambda - dE / (R_N cos phi)).
    seed : int
        Seed of the production-error random draws.
    path : str
        A map file to read instead of producing the map (a scenario's ``[map] path``, relative
        to the scenario file; :func:`gravnav_fg.simulation.build_map`).
    """

    resolution_deg: float = field(default=0.05, metadata=POSITIVE)
    white_error_mgal: float = field(default=0.0, metadata=NONNEG)
    correlated_error_mgal: float = field(default=0.0, metadata=NONNEG)
    correlated_error_length_km: float = field(default=20.0, metadata=POSITIVE)
    offset_mgal: float = 0.0
    shift_north_m: float = 0.0
    shift_east_m: float = 0.0
    seed: int = 0
    path: str = ""


def _cell_axis(lo, hi, res):
    """Centres (multiples of ``res``) of the whole cells lying within [lo, hi]."""
    k0 = int(np.ceil((lo + 0.5 * res) / res - 1e-6))
    k1 = int(np.floor((hi - 0.5 * res) / res + 1e-6))
    return np.round(np.arange(k0, k1 + 1) * res, 12)


def cell_weights(nodes, centres, res):
    """Averaging weights W[c, k] of regular nodes over cells of size ``res`` centred at ``centres``.

    W[c, k] is the overlap of node k's interval [x_k - d/2, x_k + d/2] (d the node spacing) with
    cell c, divided by the cell size: the exact cell mean of the nearest-node reconstruction.
    A node on a cell boundary counts half to each side, so the mean of a linear field is its
    value at the cell centre.
    """
    d = nodes[1] - nodes[0]
    lo = np.maximum(nodes[None, :] - 0.5 * d, centres[:, None] - 0.5 * res)
    hi = np.minimum(nodes[None, :] + 0.5 * d, centres[:, None] + 0.5 * res)
    return np.clip(hi - lo, 0.0, None) / res


def correlated_error(shape, dy_m, dx_m, length_km, rng):
    """Zero-mean Gaussian random field with covariance exp(-r^2 / L^2) and unit std.

    White noise smoothed by a Gaussian kernel of std L/2 (the convolution of two such kernels has
    variance L^2 / 2, i.e. covariance exp(-r^2 / L^2)); scaled by the kernel's root sum of
    squares so that the theoretical std is 1.
    """
    noise = rng.standard_normal(shape)
    sig = (0.5 * length_km * 1e3 / dy_m, 0.5 * length_km * 1e3 / dx_m)
    field = ndimage.gaussian_filter(noise, sig, mode="reflect")
    norm = 1.0
    for s in sig:
        delta = np.zeros(2 * int(4 * s + 1) + 1)
        delta[delta.size // 2] = 1.0
        norm *= np.sum(ndimage.gaussian_filter1d(delta, s, mode="constant") ** 2)
    return field / np.sqrt(norm)


def make_map_database(true_field, spec=MapSpec()):
    """Make the on-board map from a gridded true field (a :class:`~.field.GridField`).

    Each map value is the mean of the true grid over the map cell (:func:`cell_weights`), plus
    production error drawn with ``numpy.random.default_rng(spec.seed)``: white
    (``white_error_mgal``), correlated (:func:`correlated_error`), a constant offset, and a
    misregistration shift (the truth is then sampled by its bicubic interpolant at the true
    grid nodes minus the shift, then cell-averaged). Map cells are centred on multiples of
    ``spec.resolution_deg``; the map covers every whole cell inside the span of the (usable)
    true nodes, each node standing for half a node spacing either side.

    Parameters
    ----------
    true_field : GridField
        The true field (needs ``lat_deg``, ``lon_deg``, ``values_mgal`` and, for a shift,
        to be callable).
    spec : MapSpec

    Returns
    -------
    MapDatabase
        With ``metadata`` recording the spec and the truth grid.
    """
    res = float(spec.resolution_deg)
    lat_t = np.asarray(true_field.lat_deg, dtype=np.float64)
    lon_t = np.asarray(true_field.lon_deg, dtype=np.float64)
    step_t = max(lat_t[1] - lat_t[0], lon_t[1] - lon_t[0])
    if not res > 0:
        raise ValueError(f"map resolution {res} deg must be positive")
    if res < step_t * (1 - 1e-9):
        raise ValueError(f"map resolution {res} deg is finer than the true grid ({step_t} deg)")
    lat_c = np.deg2rad(0.5 * (lat_t[0] + lat_t[-1]))
    r_m, r_n = radii(lat_c)
    d_lat = np.rad2deg(spec.shift_north_m / r_m)
    d_lon = np.rad2deg(spec.shift_east_m / (r_n * np.cos(lat_c)))
    samples = np.asarray(true_field.values_mgal, dtype=np.float64)
    lat_s, lon_s = lat_t, lon_t
    if d_lat != 0.0 or d_lon != 0.0:
        # map value at node p = truth at p - shift; the bicubic truth needs one node of margin
        lat_q, lon_q = lat_t - d_lat, lon_t - d_lon
        keep_i = (lat_q >= lat_t[1]) & (lat_q <= lat_t[-2])
        keep_j = (lon_q >= lon_t[1]) & (lon_q <= lon_t[-2])
        lat_s, lon_s = lat_t[keep_i], lon_t[keep_j]
        samples = true_field(*np.meshgrid(np.deg2rad(lat_q[keep_i]), np.deg2rad(lon_q[keep_j]),
                                     indexing="ij")) / MGAL
    if lat_s.size < 2 or lon_s.size < 2:
        raise ValueError(f"shift ({spec.shift_north_m} m N, {spec.shift_east_m} m E) leaves "
                         "no usable true grid")
    half_lat, half_lon = 0.5 * (lat_t[1] - lat_t[0]), 0.5 * (lon_t[1] - lon_t[0])
    lat_cells = _cell_axis(lat_s[0] - half_lat, lat_s[-1] + half_lat, res)
    lon_cells = _cell_axis(lon_s[0] - half_lon, lon_s[-1] + half_lon, res)
    if lat_cells.size < 2 or lon_cells.size < 2:
        raise ValueError("the true field covers fewer than 2x2 whole map cells")
    w_lat = cell_weights(lat_s, lat_cells, res)
    w_lon = cell_weights(lon_s, lon_cells, res)
    values = (w_lat @ samples @ w_lon.T) / np.outer(w_lat.sum(axis=1), w_lon.sum(axis=1))

    rng = np.random.default_rng(spec.seed)
    values = values + spec.white_error_mgal * rng.standard_normal(values.shape)
    if spec.correlated_error_mgal > 0:
        dy = r_m * np.deg2rad(res)
        dx = r_n * np.cos(lat_c) * np.deg2rad(res)
        values = values + spec.correlated_error_mgal * correlated_error(
            values.shape, dy, dx, spec.correlated_error_length_km, rng)
    values = values + spec.offset_mgal
    metadata = {"made_by": "make_map_database", "map_spec": asdict(spec),
                "truth_resolution_deg": [regular_axis(lat_t)[1], regular_axis(lon_t)[1]],
                "truth_metadata": getattr(true_field, "metadata", {})}
    return MapDatabase(lat_cells, lon_cells, values, metadata, source="make_map_database")
