"""A better map out of the smoother: the map minus its estimated error field.

The smoothers (batch, isam2, fixed-lag) with a map-error field (``[estimator.map_error] model =
"field"``) write the field's nodes into their solution (:attr:`gravnav_fg.solution.Solution.map_error_nodes`:
estimated map error, map minus truth, and its marginal 1-sigma, on the lattice that
``meta["map_error_field"]`` describes). :func:`corrected_map` subtracts it from the map on a
grid fine enough to hold it (the map's grid refined by a whole factor until its step is at
most the node spacing); the 1-sigma of the result is the bilinear interpolation of the nodes'
1-sigma (an upper bound of the interpolated error's, by Cauchy-Schwarz), at most the field's
prior sigma (the lattice's free edge inflates its nodes' variance, up to 1.8 times at a corner:
an artefact of the model, not a loss of information), and that prior sigma where no node is. :func:`surveyed_points` and :func:`map_rms` measure the map's error
before and after along the surveyed area, against a true field.
"""

import numpy as np

from .. import earth
from .error_field import NodeLattice
from .mapdb import MapDatabase


def field_lattice(solution):
    """(NodeLattice, {node (i, j): (error mGal, sigma mGal)}, prior sigma mGal) of a solution,
    or a ValueError naming what is missing."""
    info = solution.meta.get("map_error_field")
    if not info or not solution.map_error_nodes:
        raise ValueError(f"the {solution.estimator} solution has no map-error field (run a "
                         f"smoother with [estimator.map_error] model = \"field\")")
    lattice = NodeLattice(np.radians(info["lat0_deg"]), np.radians(info["lon0_deg"]), info["spacing_m"])
    nodes = solution.map_error_nodes
    x, y = lattice.coordinates(np.radians(nodes["lat_deg"]), np.radians(nodes["lon_deg"]))
    ij = np.stack([np.rint(x), np.rint(y)], -1).astype(np.int64)
    table = {tuple(p): (e, s) for p, e, s in zip(ij.tolist(), nodes["mgal"], nodes["sigma_mgal"])}
    return lattice, table, float(info["sigma_mgal"])


def field_at(lattice, table, prior_sigma_mgal, lat_rad, lon_rad):
    """The estimated map error and its 1-sigma (mGal) at points: bilinear in the nodes of each
    point's cell where all four exist (the 1-sigma at most the prior's), else 0 and the prior
    sigma."""
    lat, lon = np.ravel(lat_rad), np.ravel(lon_rad)
    error, sigma = np.zeros(lat.size), np.full(lat.size, prior_sigma_mgal)
    for n in range(lat.size):
        corners = lattice.cell(lat[n], lon[n])
        values = [table.get(tuple(p)) for p in corners.tolist()]
        if all(v is not None for v in values):
            weights, _ = lattice.bilinear(corners, lat[n], lon[n])
            error[n], sigma[n] = weights @ np.array(values)
    sigma = np.minimum(sigma, prior_sigma_mgal)
    return error.reshape(np.shape(lat_rad)), sigma.reshape(np.shape(lat_rad))


def corrected_map(map_db, solution):
    """The map minus the solution's estimated error field, and its 1-sigma (mGal).

    Returns
    -------
    MapDatabase
        On the map's extent, its step divided by the smallest whole factor that makes it at
        most the node spacing; metadata say what it was made from.
    sigma_mgal : ndarray
        1-sigma of the corrected values (:func:`field_at`).
    """
    lattice, table, prior = field_lattice(solution)
    dy, dx = map_db.metric_spacing_m()
    factor = max(1, int(np.ceil(max(float(np.max(dy)), float(np.max(dx))) / lattice.spacing_m)))
    lat = np.linspace(map_db.lat_deg[0], map_db.lat_deg[-1], (len(map_db.lat_deg) - 1) * factor + 1)
    lon = np.linspace(map_db.lon_deg[0], map_db.lon_deg[-1], (len(map_db.lon_deg) - 1) * factor + 1)
    lat_g, lon_g = np.meshgrid(np.radians(lat), np.radians(lon), indexing="ij")
    mapped, _ = map_db.anomaly(lat_g, lon_g)
    error, sigma = field_at(lattice, table, prior, lat_g, lon_g)
    metadata = {**map_db.metadata, "corrected_from": map_db.identity, "refinement": factor,
                "map_error_field": solution.meta["map_error_field"], "stream_hash": solution.stream_hash}
    return MapDatabase(lat, lon, mapped / earth.MGAL - error, metadata=metadata), sigma


def surveyed_points(truth, map_db, spacing_m=250.0):
    """(lat, lon) in rad of a regular ``spacing_m`` grid inside the map cells the true track
    crosses (the surveyed area)."""
    dlat, dlon = (np.radians(d) for d in map_db.resolution_deg)
    lat0, lon0 = np.radians(map_db.lat_deg[0]), np.radians(map_db.lon_deg[0])
    cells = np.unique(np.stack([np.floor((truth.lat - lat0) / dlat), np.floor((truth.lon - lon0) / dlon)], -1)
                      .astype(np.int64), axis=0)
    r_m, r_n = earth.radii(float(np.mean(truth.lat)))
    n_lat = max(1, int(round(dlat * r_m / spacing_m)))
    n_lon = max(1, int(round(dlon * r_n * np.cos(np.mean(truth.lat)) / spacing_m)))
    fy, fx = np.meshgrid((np.arange(n_lat) + 0.5) / n_lat, (np.arange(n_lon) + 0.5) / n_lon, indexing="ij")
    lat = lat0 + (cells[:, 0, None] + fy.ravel()[None, :]) * dlat
    lon = lon0 + (cells[:, 1, None] + fx.ravel()[None, :]) * dlon
    return lat.ravel(), lon.ravel()


def map_rms(map_db, field, lat_rad, lon_rad):
    """RMS of map minus the true ``field`` (mGal) at the points inside the map."""
    mapped, inside = map_db.anomaly(lat_rad, lon_rad)
    error = (np.asarray(mapped)[inside] - field(np.asarray(lat_rad)[inside], np.asarray(lon_rad)[inside])) / earth.MGAL
    return float(np.sqrt(np.mean(error**2)))
