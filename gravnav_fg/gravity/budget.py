"""The map's error budget of a scenario, measured against its synthetic true field.

What ``[estimator.map_error]`` should say: the map's error e = map - truth (the map database's
bilinear lookup against the true field, the production error included), summarized as a
stationary 1-sigma and an e-folding correlation length, two ways:

- along the track (:func:`along_track_error`, :func:`gauss_markov_fit`): the budget of the
  along-track Gauss-Markov model (:class:`gravnav_fg.measurements.MapErrorModel`);
- over the area the track covers (:func:`area_error`, :func:`isotropic_fit`): the budget of
  the spatial field (:mod:`gravnav_fg.gravity.error_field`), from the radially averaged 2-D
  autocorrelation of e on a regular grid.

The white production error of the map (``[map] white_error_mgal``) is left out of sigma
(sigma^2 = RMS^2 - white^2): the estimators carry it in the gravity measurement's noise
(:func:`gravnav_fg.noise.gravity_sigma`). :func:`budget_table` gives the TOML table that
``gravnav map error-budget`` writes, with the identity of the map it was measured for.
"""

from dataclasses import dataclass

import numpy as np
from scipy import signal

from .. import earth


@dataclass(frozen=True)
class ErrorBudget:
    """A measured map-error budget.

    Attributes
    ----------
    sigma_mgal : float
        1-sigma of the map error less the white production error, mGal.
    length_km : float
        e-folding length of its correlation, km.
    rms_mgal : float
        RMS of map minus truth (production error included), mGal.
    mean_mgal : float
        Mean of map minus truth (a check: small next to sigma).
    """

    sigma_mgal: float
    length_km: float
    rms_mgal: float
    mean_mgal: float


def along_track_error(truth, field, map_db):
    """(distance along the track (m), map minus true anomaly (mGal; NaN off the map)) about once
    per second of the true track."""
    every = max(1, int(round((len(truth.t) - 1) / max(float(truth.t[-1] - truth.t[0]), 1e-9))))
    lat, lon, h = truth.lat[::every], truth.lon[::every], truth.h[::every]
    r = np.stack(earth.geodetic_to_ecef(lat, lon, h), -1)
    distance = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(r, axis=0), axis=1))])
    mapped, inside = map_db.anomaly(lat, lon)
    return distance, (np.where(inside, mapped, np.nan) - field(lat, lon)) / earth.MGAL


def gauss_markov_fit(distance_m, error_mgal):
    """(RMS (mGal), e-folding length (m)) of an along-track error sampled at about even
    spacing: the length is where the sample autocorrelation first drops below 1/e (NaN if
    it never does)."""
    e = np.asarray(error_mgal, float)
    centred = e - e.mean()
    acf = signal.correlate(centred, centred, mode="full", method="fft")[len(e) - 1:]
    below = np.flatnonzero(acf / acf[0] < np.exp(-1.0))
    spacing = float(np.mean(np.diff(distance_m)))
    return float(np.sqrt(np.mean(e**2))), (float(below[0]) * spacing if below.size else np.nan)


def area_error(truth, field, map_db, spacing_m=250.0):
    """Map minus true anomaly (mGal) on a regular grid over the track's bounding box, and the
    grid's spacing (m); NaN where the map has no value."""
    lat0, lat1, lon0, lon1 = truth.lat.min(), truth.lat.max(), truth.lon.min(), truth.lon.max()
    mid = 0.5 * (lat0 + lat1)                               # the metric of the box's middle
    r_m, r_n = earth.radii(mid)
    n_lat = max(2, int(np.ceil((lat1 - lat0) * r_m / spacing_m)) + 1)
    n_lon = max(2, int(np.ceil((lon1 - lon0) * r_n * np.cos(mid) / spacing_m)) + 1)
    lat, lon = np.meshgrid(lat0 + np.arange(n_lat) * spacing_m / r_m,
                           lon0 + np.arange(n_lon) * spacing_m / (r_n * np.cos(mid)), indexing="ij")
    mapped, inside = map_db.anomaly(lat, lon)
    return (np.where(inside, mapped, np.nan) - field(lat, lon)) / earth.MGAL, spacing_m


def isotropic_fit(error_mgal, spacing_m):
    """(RMS (mGal), e-folding length (m)) of a gridded error: the 2-D sample autocorrelation
    (FFT, zero-padded, each lag divided by its number of pairs), averaged over rings of one
    grid spacing; the length is where it first drops below 1/e, linearly interpolated."""
    e = np.asarray(error_mgal, float)
    valid = np.isfinite(e)
    centred = np.where(valid, e - e[valid].mean(), 0.0)
    shape = [2 * n - 1 for n in e.shape]
    power = signal.fftconvolve(centred, centred[::-1, ::-1], mode="full")
    pairs = signal.fftconvolve(valid.astype(float), valid[::-1, ::-1].astype(float), mode="full")
    lag_i, lag_j = np.meshgrid(*(np.arange(n) - n // 2 for n in shape), indexing="ij")
    radius = np.rint(np.hypot(lag_i, lag_j)).astype(int)
    usable = pairs > 0.25 * valid.sum()              # lags with enough pairs
    acf = np.bincount(radius[usable], (power / np.maximum(pairs, 1))[usable]) / np.maximum(
        np.bincount(radius[usable]), 1)
    acf = acf / acf[0]
    below = np.flatnonzero(acf < np.exp(-1.0))
    if not below.size:
        return float(np.sqrt(np.mean(e[valid] ** 2))), np.nan
    b = below[0]
    lag = b - 1 + (acf[b - 1] - np.exp(-1.0)) / (acf[b - 1] - acf[b])
    return float(np.sqrt(np.mean(e[valid] ** 2))), float(lag * spacing_m)


def measured_budget(rms_mgal, length_m, mean_mgal, white_mgal):
    """An :class:`ErrorBudget` from a fit, the white production error taken out of sigma."""
    sigma = float(np.sqrt(max(rms_mgal**2 - white_mgal**2, 0.0)))
    return ErrorBudget(sigma, length_m / 1e3, float(rms_mgal), float(mean_mgal))


def scenario_budgets(scenario, truth, field, map_db):
    """The along-track and the area budgets (:class:`ErrorBudget`) of a scenario's map."""
    white = scenario.map.white_error_mgal
    distance, error = along_track_error(truth, field, map_db)
    if not np.all(np.isfinite(error)):
        raise ValueError("the track leaves the map: its error cannot be measured there")
    along = measured_budget(*gauss_markov_fit(distance, error), float(np.mean(error)), white)
    grid, spacing = area_error(truth, field, map_db)
    area = measured_budget(*isotropic_fit(grid, spacing), float(np.nanmean(grid)), white)
    return along, area


def budget_table(budget, model, map_identity, node_spacing_km=None):
    """The ``[estimator.map_error]`` table (a dict in the order it is written) for ``budget``
    and ``model`` (``"along-track"`` or ``"field"``), measured for the map ``map_identity``."""
    table = {"sigma_mgal": round(budget.sigma_mgal, 2), "length_km": round(budget.length_km, 2), "model": model}
    if model == "field":
        table["node_spacing_km"] = round(node_spacing_km or max(0.25, round(budget.length_km / 3.0, 1)), 2)
    table["map_identity"] = map_identity
    return table


def decimation_error(map_db, step):
    """Map minus its own bilinear interpolation from every ``step``-th node (mGal), at the
    nodes left out (NaN at the kept ones), and the grid's mean spacing (m)."""
    values = map_db.values_mgal
    kept = values[::step, ::step]
    n_lat, n_lon = (np.array(kept.shape) - 1) * step + 1
    y, x = np.meshgrid(np.arange(n_lat) / step, np.arange(n_lon) / step, indexing="ij")
    i, j = np.minimum(y.astype(int), kept.shape[0] - 2), np.minimum(x.astype(int), kept.shape[1] - 2)
    fy, fx = y - i, x - j
    interpolated = ((1 - fy) * (1 - fx) * kept[i, j] + (1 - fy) * fx * kept[i, j + 1]
                    + fy * (1 - fx) * kept[i + 1, j] + fy * fx * kept[i + 1, j + 1])
    error = values[:n_lat, :n_lon] - interpolated
    error[::step, ::step] = np.nan
    dy, dx = map_db.metric_spacing_m()
    return error, float(np.sqrt(np.mean(dy) * np.mean(dx)))


def resolution_budget(map_db, production_error_mgal=0.0):
    """A map's error budget from its own grid, where no truth exists.

    The representation error of a grid of step d (the field between its nodes) is measured on
    the map itself at steps 2d and 4d (each node left out, predicted bilinearly from the
    coarser nodes: :func:`decimation_error`), and extrapolated to d as a power law of the step
    (sigma(d) = sigma(2d)^2 / sigma(4d); a field with a power-law spectrum k^-beta has
    sigma(d) ~ d^((beta - 2) / 2)); its e-folding length is that of the 2d error, halved.
    The production error (white, mGal) is added to the RMS but, as in :func:`measured_budget`,
    not to sigma. Needs a grid of at least 9 x 9 nodes.
    """
    if min(map_db.values_mgal.shape) < 9:
        raise ValueError(f"the map has {map_db.values_mgal.shape} nodes: at least 9 x 9 are needed")
    fits = []
    for step in (2, 4):
        error, spacing = decimation_error(map_db, step)
        fits.append(isotropic_fit(error, spacing))
    (sigma2, length2), (sigma4, _) = fits
    sigma = sigma2**2 / sigma4 if sigma4 > 0 else 0.0
    return ErrorBudget(float(sigma), length2 / 2e3, float(np.hypot(sigma, production_error_mgal)), 0.0)
