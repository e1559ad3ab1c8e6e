"""Gravity-field suitability for matching/aided navigation (the paper's section 2.2 discussion).

The paper explains where its latitude/longitude errors are large by the local "gravity-field
characteristics: information entropy, roughness, correlation coefficient, slope". These are the
characteristic parameters of the gravity-matching suitability literature (reviewed in Xu Zunyi,
Yan Lei, Ning Shunian et al., 2007, "Research status and development of marine gravity aided
navigation", *Progress in Geophysics* 22(1), 104-111, the paper's ref. [1]), carried over from
terrain-aided navigation. Authors differ in details (log base, normalization); the common
definitions used here, for a window of m x n nodes g_ij (mGal), are:

standard deviation
    sigma = sqrt(1/(mn) sum (g_ij - gbar)^2)  (mGal).
roughness (mean absolute difference of neighbouring nodes)
    r_lat = mean |g_(i+1)j - g_ij|, r_lon = mean |g_i(j+1) - g_ij| over the pairs inside the
    window (mGal per grid step), r = (r_lat + r_lon) / 2.
information entropy (Shannon entropy of the normalized absolute anomaly)
    H = -sum p_ij ln p_ij with p_ij = |g_ij| / sum |g_ij| (nats). H = ln(mn) (its maximum) for a
    constant window, also for an all-zero window by convention; smaller H = more distinctive.
    It depends on the anomaly level, a known property of this definition.
correlation coefficients (lag-1 autocorrelation along latitude and longitude)
    rho_lat = [sum_pairs (g_ij - gbar)(g_(i+1)j - gbar) / P] / sigma^2, P the number of pairs;
    rho_lon likewise. Smaller = less self-similar = better for matching. A window of zero
    variance gets rho = 1 by convention (no information).
slope (mean gradient magnitude)
    mean over the window's cells of sqrt((dg/dy)^2 + (dg/dx)^2) with forward differences inside
    the window and metric node spacings (mGal/km).

Sliding-window maps use windows of ``window`` x ``window`` nodes (odd) centred on each node and
are NaN where the window does not fit in the map. All window sums use summed-area tables, so a
map of any size costs a few passes over the grid.
"""

import numpy as np

from gravnav_fg.gravity.mapdb import RegularGrid

#: Metric names, units and whether a larger value means better matching.
METRICS = {
    "std_mgal": ("standard deviation (mGal)", True),
    "roughness_mgal": ("roughness (mGal/step)", True),
    "roughness_lat_mgal": ("roughness along latitude (mGal/step)", True),
    "roughness_lon_mgal": ("roughness along longitude (mGal/step)", True),
    "entropy": ("information entropy (nats)", False),
    "corr_lat": ("correlation coefficient, latitude", False),
    "corr_lon": ("correlation coefficient, longitude", False),
    "slope_mgal_km": ("slope (mGal/km)", True),
}
#: Metrics that enter the ranking of :func:`rank_regions` (directional ones are summarized).
RANKED = ("std_mgal", "roughness_mgal", "entropy", "corr_lat", "corr_lon", "slope_mgal_km")


def box_sum(a, h, w):
    """Sums of ``a`` over every h x w window (summed-area table), shape (m-h+1, n-w+1)."""
    c = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    c[1:, 1:] = a.cumsum(axis=0).cumsum(axis=1)
    return c[h:, w:] - c[:-h, w:] - c[h:, :-w] + c[:-h, :-w]


def _lag1(g, mean, var, h, w, axis):
    """Lag-1 autocorrelation of every h x w window along ``axis`` (0 = lat, 1 = lon)."""
    if axis == 0:
        a, b, bh, bw = g[:-1, :], g[1:, :], h - 1, w
    else:
        a, b, bh, bw = g[:, :-1], g[:, 1:], h, w - 1
    pairs = bh * bw
    cov = (box_sum(a * b, bh, bw) - mean * (box_sum(a, bh, bw) + box_sum(b, bh, bw))
           + pairs * mean**2) / pairs
    flat = var <= 1e-24 * np.maximum(1.0, np.max(g**2))
    return np.where(flat, 1.0, cov / np.where(flat, 1.0, var))


def window_metrics(values_mgal, dy_km, dx_km, window):
    """All metrics of every ``window`` x ``window`` node window of a grid.

    Parameters
    ----------
    values_mgal : numpy.ndarray
        2-D [lat, lon] grid.
    dy_km, dx_km : numpy.ndarray
        North and east node spacing (km) of each grid row (length = number of rows).
    window : int
        Window size in nodes (>= 2).

    Returns
    -------
    dict of numpy.ndarray
        Keys of :data:`METRICS`, each (m-window+1, n-window+1); element [r, c] is the window
        whose first node is (r, c).
    """
    h = w = int(window)
    g_raw = np.asarray(values_mgal, dtype=np.float64)
    if h < 2 or g_raw.shape[0] < h or g_raw.shape[1] < w:
        raise ValueError(f"window {window} does not fit a {g_raw.shape} grid (needs >= 2)")
    n = h * w
    g = g_raw - g_raw.mean()                       # shift-invariant metrics, better rounding
    mean = box_sum(g, h, w) / n
    var = np.maximum(box_sum(g * g, h, w) / n - mean**2, 0.0)
    var[var <= 1e-24 * max(1.0, float(np.max(g * g)))] = 0.0
    out = {"std_mgal": np.sqrt(var)}
    r_lat = box_sum(np.abs(np.diff(g_raw, axis=0)), h - 1, w) / ((h - 1) * w)
    r_lon = box_sum(np.abs(np.diff(g_raw, axis=1)), h, w - 1) / (h * (w - 1))
    out.update(roughness_mgal=0.5 * (r_lat + r_lon), roughness_lat_mgal=r_lat,
               roughness_lon_mgal=r_lon)
    a = np.abs(g_raw)
    s = box_sum(a, h, w)
    a_log_a = np.where(a > 0, a * np.log(np.where(a > 0, a, 1.0)), 0.0)
    safe = np.where(s > 0, s, 1.0)
    out["entropy"] = np.where(s > 0, np.log(safe) - box_sum(a_log_a, h, w) / safe, np.log(n))
    out["corr_lat"] = _lag1(g, mean, var, h, w, 0)
    out["corr_lon"] = _lag1(g, mean, var, h, w, 1)
    grad_y = np.diff(g_raw, axis=0)[:, :-1] / np.asarray(dy_km)[:-1, None]
    grad_x = np.diff(g_raw, axis=1)[:-1, :] / np.asarray(dx_km)[:-1, None]
    out["slope_mgal_km"] = box_sum(np.hypot(grad_y, grad_x), h - 1, w - 1) / ((h - 1) * (w - 1))
    return out


def suitability_maps(map_db, window=5):
    """Sliding-window metric maps, each the map's shape, centred on the nodes (NaN at borders).

    Parameters
    ----------
    map_db : MapDatabase
    window : int
        Odd window size in nodes.

    Returns
    -------
    dict of numpy.ndarray
        Keys of :data:`METRICS`.
    """
    if int(window) % 2 != 1:
        raise ValueError(f"window must be odd, got {window}")
    dy, dx = map_db.metric_spacing_m()
    metrics = window_metrics(map_db.values_mgal, dy / 1e3, dx / 1e3, window)
    half = int(window) // 2
    full = {}
    for name, valid in metrics.items():
        arr = np.full(map_db.values_mgal.shape, np.nan)
        arr[half:half + valid.shape[0], half:half + valid.shape[1]] = valid
        full[name] = arr
    return full


def along_track(map_db, lat_rad, lon_rad, window=5, maps=None):
    """Metric values along a track: the sliding-window maps interpolated bilinearly.

    Parameters
    ----------
    map_db : MapDatabase
    lat_rad, lon_rad : array_like
        Track positions (rad).
    window : int
        Window size (ignored if ``maps`` is given).
    maps : dict, optional
        Precomputed :func:`suitability_maps`.

    Returns
    -------
    dict of numpy.ndarray
        NaN where the track leaves the region of complete windows.
    """
    maps = suitability_maps(map_db, window) if maps is None else maps
    valid = np.isfinite(maps["std_mgal"])
    rows = np.flatnonzero(valid.any(axis=1))
    cols = np.flatnonzero(valid.any(axis=0))
    block = np.ix_(rows, cols)
    return {name: RegularGrid(map_db.lat_deg[rows], map_db.lon_deg[cols], arr[block])(
        lat_rad, lon_rad, "bilinear") for name, arr in maps.items()}


def rank_regions(map_db, candidates, window=5, maps=None):
    """Rank candidate regions by their mean sliding-window metrics.

    For each region the metric maps are averaged over the window centres inside it; each metric
    of :data:`RANKED` then ranks the regions (1 = best: largest std, roughness, slope; smallest
    entropy and correlations) and regions are sorted by their mean rank.

    Parameters
    ----------
    map_db : MapDatabase
    candidates : dict
        name -> (lat_min_deg, lat_max_deg, lon_min_deg, lon_max_deg).
    window : int
    maps : dict, optional
        Precomputed :func:`suitability_maps`.

    Returns
    -------
    list of dict
        Rows sorted best first, with keys ``rank``, ``name``, ``mean_rank``, ``n_windows`` and
        the metric names of :data:`METRICS`.
    """
    maps = suitability_maps(map_db, window) if maps is None else maps
    lat = map_db.lat_deg[:, None]
    lon = map_db.lon_deg[None, :]
    rows = []
    for name, (la0, la1, lo0, lo1) in candidates.items():
        mask = (lat >= la0) & (lat <= la1) & (lon >= lo0) & (lon <= lo1)
        mask &= np.isfinite(maps["std_mgal"])
        if not mask.any():
            raise ValueError(f"region {name!r} {(la0, la1, lo0, lo1)} holds no complete "
                             f"{window}x{window} window of the map")
        row = {"name": name, "n_windows": int(mask.sum())}
        row.update({key: float(np.mean(arr[mask])) for key, arr in maps.items()})
        rows.append(row)
    for key in RANKED:
        sign = -1.0 if METRICS[key][1] else 1.0
        order = np.argsort([sign * r[key] for r in rows], kind="stable")
        for position, index in enumerate(order, start=1):
            rows[index].setdefault("_ranks", []).append(position)
    for r in rows:
        r["mean_rank"] = float(np.mean(r.pop("_ranks")))
    rows.sort(key=lambda r: (r["mean_rank"], r["name"]))
    return [{"rank": k, **r} for k, r in enumerate(rows, start=1)]
