"""Map and track display (the paper's "map and track display"): PNG figures with matplotlib (Agg).

:func:`plot_map` draws the anomaly map (cells as a colour mesh, contours, colour bar in mGal,
lat/lon axes in degrees, aspect corrected by cos(latitude)) with optional tracks and the map-cell
grid; :func:`plot_suitability` draws the sliding-window suitability maps.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from gravnav_fg import earth  # noqa: E402
from gravnav_fg.gravity.suitability import METRICS, suitability_maps  # noqa: E402

#: Above this many cells per axis in view the cell grid is not drawn (it would be solid).
MAX_CELL_LINES = 150


def _cell_edges(centres):
    step = centres[1] - centres[0]
    return np.concatenate(([centres[0] - 0.5 * step], centres + 0.5 * step))


def track_lon_on_map(map_db, lon_rad):
    """Longitudes (rad) of a track on the map's side of the antimeridian: within 180 deg of the
    map's first node (a track wrapped to [-180, 180) drawn on a map across 180 E)."""
    lon0 = np.deg2rad(map_db.lon_deg[0])
    return lon0 + earth.lon_difference(lon_rad, lon0)


def _draw_tracks(ax, tracks, map_db):
    for label, (lat_rad, lon_rad) in (tracks or {}).items():
        lat, lon = np.rad2deg(np.asarray(lat_rad)), np.rad2deg(track_lon_on_map(map_db, lon_rad))
        line, = ax.plot(lon, lat, lw=1.4, label=label)
        ax.plot(lon[:1], lat[:1], "o", color=line.get_color(), ms=4)
    if tracks:
        ax.legend(loc="best", fontsize=8, framealpha=0.8)


def _set_geo_axes(ax, lat_deg, extent):
    ax.set_xlabel("longitude (deg E)")
    ax.set_ylabel("latitude (deg N)")
    ax.set_aspect(1.0 / np.cos(np.deg2rad(np.mean(lat_deg))))
    if extent is not None:
        ax.set_ylim(extent[0], extent[1])
        ax.set_xlim(extent[2], extent[3])


def plot_map(map_db, tracks=None, path="map.png", show_cells=False, extent=None, title=None,
             contour_interval_mgal=None):
    """Anomaly map with contours, colour bar (mGal), degree axes and optional tracks.

    Parameters
    ----------
    map_db : MapDatabase
    tracks : dict, optional
        label -> (lat_rad array, lon_rad array), e.g. {"true": ..., "EKF": ...}; the start of
        each track is marked with a dot.
    path : str or path-like
        PNG output.
    show_cells : bool
        Overlay the map-cell boundaries (skipped when more than ``MAX_CELL_LINES`` cells per
        axis are in view).
    extent : tuple, optional
        (lat_min, lat_max, lon_min, lon_max) in deg to zoom to.
    title : str, optional
    contour_interval_mgal : float, optional
        Contour spacing; default about 12 levels over the value range.

    Returns
    -------
    pathlib.Path
    """
    lat, lon, v = map_db.lat_deg, map_db.lon_deg, map_db.values_mgal
    fig, ax = plt.subplots(figsize=(8, 6.5), dpi=120)
    mesh = ax.pcolormesh(_cell_edges(lon), _cell_edges(lat), v, cmap="RdBu_r", shading="flat",
                         vmin=-np.max(np.abs(v)), vmax=np.max(np.abs(v)))
    if np.ptp(v) > 0:
        step = contour_interval_mgal or _nice_step(np.ptp(v) / 12)
        levels = np.arange(np.floor(v.min() / step) * step, v.max() + step, step)
        cs = ax.contour(lon, lat, v, levels=levels, colors="k", linewidths=0.4, alpha=0.6)
        ax.clabel(cs, levels[::2], fontsize=6, fmt="%g")
    fig.colorbar(mesh, ax=ax, shrink=0.85, label="free-air gravity anomaly (mGal)")
    if show_cells:
        e_lat, e_lon = _cell_edges(lat), _cell_edges(lon)
        view = extent or (e_lat[0], e_lat[-1], e_lon[0], e_lon[-1])
        n_lat = np.count_nonzero((e_lat >= view[0]) & (e_lat <= view[1]))
        n_lon = np.count_nonzero((e_lon >= view[2]) & (e_lon <= view[3]))
        if max(n_lat, n_lon) <= MAX_CELL_LINES:
            ax.hlines(e_lat, e_lon[0], e_lon[-1], colors="0.3", linewidths=0.3, alpha=0.5)
            ax.vlines(e_lon, e_lat[0], e_lat[-1], colors="0.3", linewidths=0.3, alpha=0.5)
    _draw_tracks(ax, tracks, map_db)
    _set_geo_axes(ax, lat, extent)
    ax.set_title(title or f"gravity anomaly map {map_db.identity} "
                          f"({map_db.resolution_deg[0]:g} deg cells)", fontsize=10)
    return _save(fig, path)


def plot_suitability(map_db, path="suitability.png", window=5, tracks=None, metrics=None,
                     maps=None):
    """Sliding-window suitability maps, one panel per metric.

    Parameters
    ----------
    map_db : MapDatabase
    path : str or path-like
        PNG output.
    window : int
        Window size in nodes (odd).
    tracks : dict, optional
        label -> (lat_rad, lon_rad), drawn on every panel.
    metrics : sequence of str, optional
        Keys of :data:`~gravnav_fg.gravity.suitability.METRICS`; default std, roughness,
        entropy, correlation lat/lon, slope.
    maps : dict, optional
        Precomputed :func:`~gravnav_fg.gravity.suitability.suitability_maps`.

    Returns
    -------
    pathlib.Path
    """
    maps = suitability_maps(map_db, window) if maps is None else maps
    metrics = list(metrics or ("std_mgal", "roughness_mgal", "slope_mgal_km", "entropy",
                               "corr_lat", "corr_lon"))
    ncol = 3 if len(metrics) > 4 else 2
    nrow = int(np.ceil(len(metrics) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.2 * nrow), dpi=110, squeeze=False)
    edges_lat, edges_lon = _cell_edges(map_db.lat_deg), _cell_edges(map_db.lon_deg)
    for ax, name in zip(axes.ravel(), metrics):
        label, higher_better = METRICS[name]
        mesh = ax.pcolormesh(edges_lon, edges_lat, maps[name], shading="flat",
                             cmap="viridis" if higher_better else "viridis_r")
        fig.colorbar(mesh, ax=ax, shrink=0.85)
        ax.set_title(f"{label} ({'higher' if higher_better else 'lower'} = better)", fontsize=9)
        _draw_tracks(ax, tracks, map_db)
        _set_geo_axes(ax, map_db.lat_deg, None)
    for ax in axes.ravel()[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f"suitability, {window}x{window}-node windows, map {map_db.identity}",
                 fontsize=11)
    return _save(fig, path)


def _nice_step(raw):
    """1, 2 or 5 times a power of ten, at least ``raw``."""
    power = 10.0 ** np.floor(np.log10(raw))
    return next(m * power for m in (1, 2, 5, 10) if m * power >= raw)


def _save(fig, path):
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
