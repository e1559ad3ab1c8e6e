"""Errors of a solution track against the truth, consistency statistics (NEES, NIS) and CEP.

Consistency follows Bar-Shalom, Li & Kirubarajan (2001), *Estimation with Applications to
Tracking and Navigation*, sec. 5.4: the normalized estimation error squared (NEES) of a
d-dimensional error and the normalized innovation squared (NIS) are chi-square with d
degrees of freedom for a consistent filter; averaged over M Monte Carlo runs, M times the mean
is chi-square with M d degrees of freedom, which gives the 95 % acceptance band.
"""

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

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
    nees_pos : ndarray (K,)
        Position NEES (2 dof) with the track's covariance (NaN where it has none).
    """

    t: np.ndarray
    att_rad: np.ndarray
    vel_m_s: np.ndarray
    pos_m: np.ndarray
    nees_pos: np.ndarray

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
    """East, North position error (m) of (lat, lon) relative to a reference, (K, 2)."""
    r_m, r_n = earth.radii(lat_ref)
    return np.stack([(lon - lon_ref) * (r_n + h_ref) * np.cos(lat_ref), (lat - lat_ref) * (r_m + h_ref)], -1)


def track_errors(track, truth):
    """Errors of a :class:`gravnav_fg.solution.Track` against stream truth samples."""
    i = match_times(truth.t, track.t)
    pos = position_error_m(track.lat, track.lon, truth.lat[i], truth.lon[i], truth.h[i])
    cov = np.asarray(track.pos_cov_m2, float)
    finite = np.all(np.isfinite(cov), axis=(1, 2))
    nees = np.full(len(pos), np.nan)
    if finite.any():
        nees[finite] = np.einsum("ki,kij,kj->k", pos[finite], np.linalg.inv(cov[finite]), pos[finite])
    return TrackErrors(t=track.t, att_rad=platform_error(track.q_bn, truth.q_bn[i]),
                       vel_m_s=track.v_enu[:, :2] - truth.v_enu[i, :2], pos_m=pos, nees_pos=nees)


def nis(innovations):
    """Normalized innovation squared z^T S^-1 z of each innovation, (J,)."""
    return np.einsum("ki,kij,kj->k", innovations.z, np.linalg.inv(innovations.s), innovations.z)


def chi2_band(dof, runs=1, probability=0.95):
    """Two-sided acceptance band of the run-averaged NEES/NIS (Bar-Shalom sec. 5.4.2)."""
    lo, hi = chi2.ppf([(1 - probability) / 2, (1 + probability) / 2], dof * runs)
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
