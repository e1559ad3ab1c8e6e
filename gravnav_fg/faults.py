"""Sensor and map faults: injection into simulated data, and IMU-gap bridging.

The faults are declared in a scenario's ``[faults]`` section (:class:`gravnav_fg.scenario.Faults`,
documented in :mod:`gravnav_fg.scenario`). The simulator applies them to the clean sensor
output with the functions below, all pure functions of arrays (and, for the random outlier
signs and times, the run's ``faults`` generator):

- dropouts (:func:`drop_window_samples`): log or gravimeter samples with times in
  [start_s, start_s + duration_s) are removed from the stream;
- gravimeter outliers (:func:`add_outliers`) and steps (:func:`add_steps`);
- sea current: the log measures ground velocity minus the current (the simulator subtracts it
  from the ENU log, or adds it to the body log's known current); the estimators are not told;
- IMU gaps (:func:`imu_gap_mask`): the IMU samples whose interval ends in
  (start_s, start_s + duration_s] are removed; the stream then has a whole-sample step in
  ``imu_t``, which :func:`gravnav_fg.stream.read_stream` accepts;
- map crop (:func:`crop_map`): the on-board map database keeps only the nodes in a lat/lon box,
  so the track leaves the map at the box's edge (and comes back if it turns round).

The estimators bridge the resulting IMU gaps with :class:`gravnav_fg.imu_timeline.ImuTimeline`.
"""

from dataclasses import asdict

import numpy as np

from .earth import MGAL
from .errors import ScenarioError
from .gravity.mapdb import MapDatabase

#: Nodes per axis a cropped map must keep (full-plane gradients with w = 2 need 6).
MIN_CROP_NODES = 6


def window_mask(t, windows):
    """True for the times ``t`` inside any [start_s, start_s + duration_s) window."""
    t = np.asarray(t, dtype=float)
    mask = np.zeros(t.shape, dtype=bool)
    for w in windows:
        mask |= (t >= w.start_s) & (t < w.start_s + w.duration_s)
    return mask


def drop_window_samples(t, values, windows):
    """Remove the samples of (t, values) inside the dropout windows; returns the kept pair."""
    keep = ~window_mask(t, windows)
    return np.asarray(t)[keep], np.asarray(values)[keep]


def add_outliers(t, g, outliers, rng):
    """Gravimeter readings ``g`` (m/s^2) with outliers added.

    For each fault, the affected samples are those in its window: with ``rate_hz``, the first
    sample at or after each of start_s, start_s + 1/rate_hz, ...; with ``count``, that many
    drawn without replacement (all of them if the window holds fewer). Each gets
    +-magnitude_mgal with a random sign.

    Returns
    -------
    g : ndarray
        A new array with the outliers.
    hit : ndarray of bool
        Which samples carry an outlier.
    """
    t = np.asarray(t, dtype=float)
    g = np.array(g, dtype=float)
    hit = np.zeros(t.shape, dtype=bool)
    for fault in outliers:
        inside = np.flatnonzero((t >= fault.start_s) & (t < fault.start_s + fault.duration_s))
        if inside.size == 0:
            continue
        if fault.rate_hz is not None:
            times = fault.start_s + np.arange(0.0, fault.duration_s, 1.0 / fault.rate_hz)
            pos = np.searchsorted(t, times - 1e-9)
            chosen = np.unique(pos[(pos < t.size)])
            chosen = chosen[np.isin(chosen, inside)]
        else:
            chosen = np.sort(rng.choice(inside, size=min(fault.count, inside.size), replace=False))
        sign = rng.choice(np.array([-1.0, 1.0]), size=chosen.size)
        g[chosen] += sign * fault.magnitude_mgal * MGAL
        hit[chosen] = True
    return g, hit


def add_steps(t, g, steps):
    """Gravimeter readings with each step's magnitude added from its start on (new array)."""
    t = np.asarray(t, dtype=float)
    g = np.array(g, dtype=float)
    for step in steps:
        g[t >= step.start_s] += step.magnitude_mgal * MGAL
    return g


def imu_gap_mask(imu_t, gaps):
    """True for the IMU samples an IMU gap removes: those ending in (start_s, start_s + duration_s]
    (with a 1e-9 s tolerance, so grid-aligned windows remove exactly duration_s of data)."""
    t = np.asarray(imu_t, dtype=float)
    mask = np.zeros(t.shape, dtype=bool)
    for w in gaps:
        mask |= (t > w.start_s + 1e-9) & (t <= w.start_s + w.duration_s + 1e-9)
    return mask


def crop_map(map_db, crop, source):
    """The map database restricted to the nodes inside a :class:`~gravnav_fg.scenario.MapCrop`.

    Raises
    ------
    ScenarioError
        (key ``faults.map_crop``) if fewer than :data:`MIN_CROP_NODES` nodes remain on an axis.
    """
    lat, lon = map_db.lat_deg, map_db.lon_deg
    keep_lat = np.ones(lat.size, dtype=bool)
    keep_lon = np.ones(lon.size, dtype=bool)
    if crop.lat_min_deg is not None:
        keep_lat &= lat >= crop.lat_min_deg
    if crop.lat_max_deg is not None:
        keep_lat &= lat <= crop.lat_max_deg
    if crop.lon_min_deg is not None:
        keep_lon &= lon >= crop.lon_min_deg
    if crop.lon_max_deg is not None:
        keep_lon &= lon <= crop.lon_max_deg
    n_lat, n_lon = int(keep_lat.sum()), int(keep_lon.sum())
    if min(n_lat, n_lon) < MIN_CROP_NODES:
        raise ScenarioError(source, "faults.map_crop",
                            f"{asdict(crop)} leaves {n_lat} x {n_lon} map nodes of the map's "
                            f"lat {lat[0]:.4f}..{lat[-1]:.4f}, lon {lon[0]:.4f}..{lon[-1]:.4f} deg; "
                            f"at least {MIN_CROP_NODES} per axis are needed")
    metadata = dict(map_db.metadata, map_crop={k: v for k, v in asdict(crop).items() if v is not None})
    return MapDatabase(lat[keep_lat], lon[keep_lon], map_db.values_mgal[np.ix_(keep_lat, keep_lon)],
                       metadata, full_plane_half_width=map_db.full_plane_half_width, source=map_db.source)
