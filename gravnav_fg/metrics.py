"""Errors of a solution track against the truth, consistency statistics (NEES, NIS) and CEP.

Consistency follows Bar-Shalom, Li & Kirubarajan (2001), *Estimation with Applications to
Tracking and Navigation*, sec. 5.4: the normalized estimation error squared (NEES) of a
d-dimensional error and the normalized innovation squared (NIS) are chi-square with d
degrees of freedom for a consistent filter; averaged over M Monte Carlo runs, M times the mean
is chi-square with M d degrees of freedom, which gives the 95 % acceptance band.
"""

from dataclasses import dataclass

import numpy as np
from scipy.special import gammaincinv

from . import earth
from .sins import platform_error


@dataclass
class TrackErrors:
    """Errors of a track against the truth at the track's epochs (estimate minus truth).

    Attributes
    ----------
    t : ndarray (K,)
    att_rad : ndarray (K, 3)
        Platform error angles (E, N, U), rad (C_b^n(est) = exp(-[phi x]) C_b^n(true)).
    vel_m_s : ndarray (K, 2)
        East, North velocity error, m/s.
    pos_m : ndarray (K, 2)
        East, North position error, m.
    gyro_bias_rad_s, accel_bias_m_s2 : ndarray (K, 3)
        Body-frame bias estimate minus the truth's equivalent bias (NaN where the track or
        the truth has none), rad/s and m/s^2.
    nees_att, nees_vel, nees_pos, nees_gyro_bias, nees_accel_bias : ndarray (K,)
        NEES of each of :data:`NEES_GROUPS` with the track's covariance of that group (NaN
        where it has none).
    """

    t: np.ndarray
    att_rad: np.ndarray
    vel_m_s: np.ndarray
    pos_m: np.ndarray
    gyro_bias_rad_s: np.ndarray
    accel_bias_m_s2: np.ndarray
    nees_att: np.ndarray
    nees_vel: np.ndarray
    nees_pos: np.ndarray
    nees_gyro_bias: np.ndarray
    nees_accel_bias: np.ndarray

    @property
    def horizontal_m(self):
        """Horizontal position error magnitude, m."""
        return np.hypot(self.pos_m[:, 0], self.pos_m[:, 1])


def match_times(t_ref, t, tol=1e-6):
    """Indices into ``t_ref`` of the samples at times ``t`` (every time must be present)."""
    idx = np.clip(np.searchsorted(t_ref, t - tol), 0, len(t_ref) - 1)
    if np.any(np.abs(t_ref[idx] - t) > tol):
        bad = int(np.argmax(np.abs(t_ref[idx] - t) > tol))
        raise ValueError(f"no truth sample at t = {t[bad]!r} s")
    return idx


def position_error_m(lat, lon, lat_ref, lon_ref, h_ref):
    """East, North position error (m) of (lat, lon) relative to a reference, (K, 2); the
    longitude difference taken modulo 2 pi (a track across the antimeridian, wrapped to
    [-pi, pi) or not)."""
    r_m, r_n = earth.radii(lat_ref)
    return np.stack([earth.lon_difference(lon, lon_ref) * (r_n + h_ref) * np.cos(lat_ref),
                     (lat - lat_ref) * (r_m + h_ref)], -1)


@dataclass(frozen=True)
class NeesGroup:
    """A state group whose NEES is reported (``nees_<name>`` in files and summaries)."""

    name: str
    #: Words for tables, figures and file names.
    label: str
    #: The :class:`TrackErrors` attribute of the group's errors.
    error: str
    #: The :class:`gravnav_fg.solution.Track` attribute of its covariances.
    covariance: str
    dof: int


#: The state groups whose NEES is reported. The bias groups compare a track's bias estimates
#: with the equivalent biases of the simulated IMU (:func:`gravnav_fg.sensors.imu.equivalent_bias`).
NEES_GROUPS = (NeesGroup("att", "attitude", "att_rad", "att_cov_rad2", 3),
               NeesGroup("vel", "velocity", "vel_m_s", "vel_cov_m2_s2", 2),
               NeesGroup("pos", "position", "pos_m", "pos_cov_m2", 2),
               NeesGroup("gyro_bias", "gyro bias", "gyro_bias_rad_s", "gyro_bias_cov_rad2_s2", 3),
               NeesGroup("accel_bias", "accelerometer bias", "accel_bias_m_s2", "accel_bias_cov_m2_s4", 3))


def nees(errors, cov):
    """NEES e^T P^-1 e of errors (K, d) with covariances (K, d, d); NaN where e or P is not
    finite, everywhere when ``cov`` is None."""
    errors = np.asarray(errors, float)
    out = np.full(len(errors), np.nan)
    if cov is None:
        return out
    cov = np.asarray(cov, float)
    finite = np.all(np.isfinite(cov), axis=(1, 2)) & np.all(np.isfinite(errors), axis=1)
    if finite.any():
        e = errors[finite]
        out[finite] = np.einsum("ki,ki->k", e, np.linalg.solve(cov[finite], e[..., None])[..., 0])
    return out


def _bias_error(estimate, true, index):
    """Bias estimate minus the truth's at ``index`` (NaN when either is missing), (K, 3)."""
    if estimate is None or true is None:
        return np.full((len(index), 3), np.nan)
    return np.asarray(estimate, float) - np.asarray(true, float)[index]


def track_errors(track, truth):
    """Errors of a :class:`gravnav_fg.solution.Track` against stream truth samples, with the
    NEES of each of :data:`NEES_GROUPS`."""
    i = match_times(truth.t, track.t)
    err = {"att_rad": platform_error(track.q_bn, truth.q_bn[i]), "vel_m_s": track.v_enu[:, :2] - truth.v_enu[i, :2],
           "pos_m": position_error_m(track.lat, track.lon, truth.lat[i], truth.lon[i], truth.h[i]),
           "gyro_bias_rad_s": _bias_error(track.gyro_bias_rad_s, truth.gyro_bias_rad_s, i),
           "accel_bias_m_s2": _bias_error(track.accel_bias_m_s2, truth.accel_bias_m_s2, i)}
    values = {f"nees_{g.name}": nees(err[g.error], getattr(track, g.covariance)) for g in NEES_GROUPS}
    return TrackErrors(t=track.t, **err, **values)


def nis(innovations):
    """Normalized innovation squared z^T S^-1 z of each innovation, (J,)."""
    return np.einsum("ki,kij,kj->k", innovations.z, np.linalg.inv(innovations.s), innovations.z)


def chi2_quantile(probability, dof):
    """Quantile of the chi-square distribution with ``dof`` degrees of freedom, 2 P^-1(dof/2,
    probability) with P the regularized lower incomplete gamma function: the formula of
    ``scipy.stats.chi2.ppf``, bit for bit, without importing ``scipy.stats`` (0.6 s and 38 MB in
    every fresh estimator process)."""
    return 2.0 * gammaincinv(0.5 * np.asarray(dof, float), probability)


def chi2_band(dof, runs=1, probability=0.95):
    """Two-sided acceptance band of the run-averaged NEES/NIS (Bar-Shalom sec. 5.4.2)."""
    lo, hi = chi2_quantile(np.array([(1 - probability) / 2, (1 + probability) / 2]), dof * runs)
    return lo / runs, hi / runs


def fraction_inside(values, band):
    """Fraction of the values inside a (lo, hi) band."""
    values = np.asarray(values)
    return float(np.mean((values >= band[0]) & (values <= band[1]))) if values.size else float("nan")


def cep(horizontal_m, probability=0.5):
    """Circular error probable: the ``probability`` quantile of horizontal errors, m."""
    return float(np.quantile(np.asarray(horizontal_m), probability))


def rms(x, axis=0):
    """Root mean square along an axis."""
    return np.sqrt(np.mean(np.square(x), axis=axis))


#: Fewest non-zero paired differences for the Wilcoxon signed-rank test; below it the sign
#: test is used (with fewer than 6 pairs neither two-sided test can reach p < 0.05).
WILCOXON_MIN_PAIRS = 6


def map_cell_m(map_db, lat, h=0.0):
    """East and North size (m) of one map cell at latitude ``lat`` (rad), (2,)."""
    r_m, r_n = earth.radii(lat)
    dlat, dlon = np.deg2rad(map_db.resolution_deg)
    return np.array([dlon * (r_n + h) * np.cos(lat), dlat * (r_m + h)])


def error_summary(errors, cell_m):
    """Scalar accuracy metrics of one run's :class:`TrackErrors`.

    Attitude per axis (E, N, U) RMS in deg and the largest component; horizontal velocity and
    position error magnitude: RMS, max, final; position CEP50/CEP95 over the run's epochs, RMS
    in map cells (``cell_m``: East, North cell size in m) and the largest per-axis error in
    cells; NEES of each state group (``nees_<group>_mean`` and ``nees_<group>_inside``, the
    fraction of epochs inside the single-run 95 % band; NaN without covariances).
    """
    att = np.rad2deg(errors.att_rad)
    vel = np.hypot(errors.vel_m_s[:, 0], errors.vel_m_s[:, 1])
    pos = errors.horizontal_m
    cells = errors.pos_m / np.asarray(cell_m)
    out = {f"att_rms_deg_{axis}": float(v) for axis, v in zip("ENU", rms(att))}
    out.update(
        att_max_deg=float(np.max(np.abs(att))), att_final_deg=float(np.linalg.norm(att[-1])),
        vel_rms_m_s=float(rms(vel)), vel_max_m_s=float(vel.max()), vel_final_m_s=float(vel[-1]),
        pos_rms_m=float(rms(pos)), pos_max_m=float(pos.max()), pos_final_m=float(pos[-1]),
        pos_cep50_m=cep(pos, 0.5), pos_cep95_m=cep(pos, 0.95),
        pos_rms_cells=float(rms(np.hypot(cells[:, 0], cells[:, 1]))),
        pos_max_cells=float(np.max(np.abs(cells))),
    )
    for g in NEES_GROUPS:
        values = getattr(errors, f"nees_{g.name}")
        values = values[np.isfinite(values)]
        out[f"nees_{g.name}_mean"] = float(values.mean()) if values.size else float("nan")
        out[f"nees_{g.name}_inside"] = fraction_inside(values, chi2_band(g.dof)) if values.size else float("nan")
    return out


#: Chi-square(2) point of the 3-sigma ellipse of a horizontal position (probability 0.9973).
THREE_SIGMA_NEES_2D = float(chi2_quantile(0.9973, 2))


@dataclass(frozen=True)
class Capture:
    """Whether a run captured its position (:func:`capture`).

    Attributes
    ----------
    converged : bool
    rms_m : float
        Horizontal RMS error over the final window, m.
    time_s : float
        Time from which the error stayed inside one map cell to the end, s (NaN if not converged).
    inside_ellipse : float
        Fraction of the window's epochs inside the estimator's own 3-sigma ellipse.
    """

    converged: bool
    rms_m: float
    time_s: float
    inside_ellipse: float


def capture(errors, cell_m, window_s, min_inside=0.9):
    """Capture of a run with a large initial error: converged when over the final ``window_s``
    every East and North error is smaller than one map cell (``cell_m``, East and North m) and
    at least ``min_inside`` of the epochs with a covariance lie inside the estimator's own
    3-sigma ellipse (NEES below :data:`THREE_SIGMA_NEES_2D`; a consistent estimator's error is
    outside it 0.27 % of the time, but one run's errors are correlated over many epochs).
    """
    t = np.asarray(errors.t)
    window = t >= t[-1] - window_s
    in_cell = np.all(np.abs(errors.pos_m) < np.asarray(cell_m), axis=1)
    nees = errors.nees_pos[window]
    nees = nees[np.isfinite(nees)]
    inside = float(np.mean(nees <= THREE_SIGMA_NEES_2D)) if nees.size else float("nan")
    converged = bool(np.all(in_cell[window]) and inside >= min_inside)
    outside = np.flatnonzero(~in_cell)
    start = t[0] if outside.size == 0 else (t[outside[-1] + 1] if outside[-1] + 1 < len(t) else np.nan)
    return Capture(converged, float(rms(errors.horizontal_m[window])), float(start) if converged else float("nan"),
                   inside)


def latency_stats_ms(latency_s):
    """Median and 99th percentile of per-update latencies, ms (NaN when there are none)."""
    latency_s = np.asarray(latency_s, float)
    if not latency_s.size:
        return float("nan"), float("nan")
    p50, p99 = np.percentile(latency_s, [50, 99]) * 1e3
    return float(p50), float(p99)


#: Per-run metrics compared between every two estimators by :func:`paired_test`, with their
#: units: horizontal position and velocity RMS and heading (Up-axis attitude) RMS.
PAIRED_METRICS = {"pos_rms_m": "m", "vel_rms_m_s": "m/s", "att_rms_deg_U": "deg"}


def paired_test(first, second, alpha=0.05):
    """Paired comparison of per-run values of two estimators (lower is better).

    Two-sided Wilcoxon signed-rank test (``scipy.stats.wilcoxon``) on the differences
    first - second when at least :data:`WILCOXON_MIN_PAIRS` are non-zero, else the sign test
    (``scipy.stats.binomtest`` on the number of runs the first one wins). A winner is named
    only when p < ``alpha``; when even the most one-sided outcome of that many pairs could not
    reach ``alpha`` (fewer than 6 non-zero pairs: the sign test's smallest p is 2 / 2^n), the
    verdict says so instead of "no significant difference".

    Returns
    -------
    dict
        ``test`` ("wilcoxon", "sign" or "none"), ``n`` (pairs), ``p_value``, ``p_min`` (the
        smallest p-value the test can give with these pairs), ``median_diff``, ``mean_diff``,
        ``first_wins`` (runs with first < second) and ``verdict`` ("first better", "second
        better", "no significant difference" or "too few runs (...)").
    """
    from scipy.stats import binomtest, wilcoxon

    first, second = np.asarray(first, float), np.asarray(second, float)
    diff = first - second
    nonzero = diff[diff != 0]
    n = nonzero.size
    if n >= WILCOXON_MIN_PAIRS:
        test, p = "wilcoxon", float(wilcoxon(first, second).pvalue)
        p_min = float(wilcoxon(np.arange(1.0, n + 1)).pvalue)  # every difference of one sign
    elif n:
        test, p = "sign", float(binomtest(int(np.sum(nonzero < 0)), n, 0.5).pvalue)
        p_min = float(binomtest(n, n, 0.5).pvalue)
    else:
        test, p, p_min = "none", 1.0, 1.0
    median = float(np.median(diff)) if diff.size else float("nan")
    verdict = "no significant difference"
    if p < alpha:
        verdict = "first better" if median < 0 else "second better"
    elif p_min >= alpha:
        verdict = f"too few runs ({n} differing pairs cannot reach p < {alpha:g})"
    return {"test": test, "n": int(diff.size), "p_value": p, "p_min": p_min, "median_diff": median,
            "mean_diff": float(np.mean(diff)) if diff.size else float("nan"),
            "first_wins": int(np.sum(diff < 0)), "verdict": verdict}


def find_pair(paired, a, b, metric="pos_rms_m"):
    """The paired test of estimators ``a`` and ``b`` (either order) on ``metric`` in a study's
    list of :func:`paired_test` results, or None."""
    return next((p for p in paired if {p["first"], p["second"]} == {a, b} and p["metric"] == metric), None)
