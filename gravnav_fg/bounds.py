"""Posterior Cramer-Rao bounds along the true trajectory: filtering, fixed-lag and smoothing.

The posterior Cramer-Rao bound (PCRLB; Tichavsky, Muravchik & Nehorai 1998, IEEE Trans. Signal
Processing 46(5)) bounds the error covariance of any estimator of a state sequence. For the
error-state model of ``ekf-full`` (the paper's attitude, velocity, position and gyro states, the
accelerometer biases and, with ``[estimator.map_error]``, the map error: the factor graph's
model), with the system and measurement Jacobians evaluated on the true trajectory and the map
gradient at the true position, the bound is the Kalman covariance recursion. Its covariance
form (Bergman 1999, *Recursive Bayesian estimation: navigation and tracking applications*,
Linkoping, sec. 4.4), which needs no inverse of the (singular) process noise, is

    P+(k) = P-(k) - P-(k) H^T (H P-(k) H^T + R)^-1 H P-(k),   P-(k+1) = F(k) P+(k) F(k)^T + Q(k)

with F, Q the discretized Eq. (1) of the paper extended by the bias states
(:mod:`gravnav_fg.ekf.error_model`), H the log's and the gravity measurement's Jacobians (paper
Eqs. (5), (8); :mod:`gravnav_fg.measurements`) and R, Q from the sensor specifications
(:mod:`gravnav_fg.noise`, through :func:`gravnav_fg.ekf.filter.tuning_from_scenario`). The
smoothing bound (all data) is the Rauch-Tung-Striebel pass over the same quantities,

    C(k) = P+(k) F(k)^T P-(k+1)^-1,   Ps(k) = P+(k) + C(k) (Ps(k+1) - P-(k+1)) C(k)^T,

and the fixed-lag bound for a lag L (data up to t + L) the same pass started at P+(k + L),
computed in closed form from the smoothing bound (:func:`smoothing_covariances`).

The bound is conditional on the true trajectory (the gradient at the true position, as
MagNav.jl's ``crlb`` evaluates its bound "about the true trajectory"); no gating, one update
per measurement at the propagation epoch that follows it (at most ``propagation_interval_s``
late), as the EKF's configuration in the scenario sets the epochs and the gravity interval.

``expected=True`` gives the expected-information variant instead: the gravity information
H^T R^-1 H is averaged over the prior position uncertainty P-(k) (Tichavsky et al.'s
expectation over the state), with the third-degree spherical cubature rule (Arasaratnam &
Haykin 2009, IEEE Trans. Automatic Control 54(6)): the gradient at the 2n = 4 points
x +/- sqrt(2) L e_j (L L^T the latitude-longitude block of P-), each a measurement of
variance 4 R, whose information adds up to the cubature mean.
"""

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from .attitude import dcm_from_quat
from .ekf.error_model import DV, N_STATES_ACCEL, PHI, POS, discretize, system_matrices
from .ekf.filter import TAYLOR_ORDER, ekf_config_from_scenario, initial_covariance, tuning_from_scenario
from .errors import StreamError
from .measurements import (GravityModel, gravity_residual, gravity_sample_mask, log_residual_body,
                           map_error_model_from_scenario, position_jacobian_m)
from .metrics import match_times
from .online import imu_chunks
from .start import estimator_scenario

#: The kinds of bound, in the order filtering >= fixed-lag >= smoothing.
KINDS = ("filter", "fixed-lag", "smoother")


@dataclass
class BoundSeries:
    """One bound per epoch: the covariances of the state groups the harness reports.

    Attributes
    ----------
    t : ndarray (K,)
        Epoch times, s.
    att_cov_rad2 : ndarray (K, 3, 3)
        Platform error angle (East, North, Up) bound, rad^2.
    vel_cov_m2_s2 : ndarray (K, 2, 2)
        East and North velocity bound, (m/s)^2.
    pos_cov_m2 : ndarray (K, 2, 2)
        East and North position bound, m^2.
    """

    t: np.ndarray
    att_cov_rad2: np.ndarray
    vel_cov_m2_s2: np.ndarray
    pos_cov_m2: np.ndarray

    @property
    def pos_sigma_m(self):
        """Horizontal position bound sqrt(sigma_E^2 + sigma_N^2) at each epoch (DRMS), m."""
        return np.sqrt(np.trace(self.pos_cov_m2, axis1=1, axis2=2))

    @property
    def pos_rms_m(self):
        """The bound on the run's horizontal position RMS: sqrt of the mean DRMS^2, m."""
        return float(np.sqrt(np.mean(np.trace(self.pos_cov_m2, axis1=1, axis2=2))))


@dataclass
class BoundRecursion:
    """The quantities of the filtering recursion that the smoothing passes need.

    ``p_prior[k]`` is P-(k), ``p_post[k]`` P+(k) and ``phi[k]`` F(k) from epoch k to k+1 (the
    last is unused); ``lat``, ``h`` the true latitude (rad) and height (m) at each epoch."""

    t: np.ndarray
    p_prior: np.ndarray
    p_post: np.ndarray
    phi: np.ndarray
    lat: np.ndarray
    h: np.ndarray

    @cached_property
    def gains(self):
        """Smoother gains C(k) = P+(k) F(k)^T P-(k+1)^-1 for k = 0 .. K-2, (K-1, n, n)
        (computed once, for every pass that needs them)."""
        pf = np.einsum("kij,klj->kil", self.p_post[:-1], self.phi[:-1])          # P+ F^T
        # C = pf P-^-1  <=>  P- C^T = pf^T (P- symmetric)
        return np.swapaxes(np.linalg.solve(self.p_prior[1:], np.swapaxes(pf, 1, 2)), 1, 2)


def _interval_specific_force(stream, t_epochs):
    """Mean body-frame specific force (m/s^2) over each interval (t[k], t[k+1]], (K-1, 3)."""
    total = np.zeros((len(t_epochs) - 1, 3))
    for t, _, dv in imu_chunks(stream):
        k = np.searchsorted(t_epochs, t - 1e-9, side="left") - 1     # interval of each increment
        inside = (k >= 0) & (k < len(t_epochs) - 1)
        np.add.at(total, k[inside], dv[inside])
    return total / np.diff(t_epochs)[:, None]


def _epoch_of(times, t_epochs):
    """Index of the first epoch at or after each time (the update epoch of a measurement)."""
    return np.clip(np.searchsorted(t_epochs, np.asarray(times, float) - 1e-6, side="left"), 0, len(t_epochs) - 1)


def _cubature_positions(p_latlon):
    """Latitude and longitude offsets (rad) of the 4 cubature points of a 2x2 covariance."""
    chol = np.linalg.cholesky(p_latlon + 1e-30 * np.eye(2))
    offsets = np.sqrt(2.0) * chol.T                   # rows: sqrt(n) L e_j
    return np.concatenate([offsets, -offsets])


def filtering_recursion(stream, map_db, expected=False, scenario=None):
    """Run the covariance recursion of the module docstring along the stream's truth.

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
        A simulated stream (with truth); its scenario text gives the model, the noise and the
        EKF's epochs (``[estimator.ekf] propagation_interval_s``, ``gravity_interval_s``,
        ``gradient``, ``lookup``).
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
        The on-board map (its gradient at the true position enters H).
    expected : bool
        Average the gravity information over the prior position uncertainty (module
        docstring) instead of taking it at the true position.
    scenario : gravnav_fg.scenario.Scenario, optional
        The model's scenario; default the stream's (:func:`gravnav_fg.start.estimator_scenario`).

    Returns
    -------
    BoundRecursion
    """
    if stream.truth is None:
        raise StreamError(stream.source, "truth", "the bounds are evaluated along the true trajectory; "
                                                  "this stream has none (recorded data)")
    scenario = scenario or estimator_scenario(stream)
    map_error = map_error_model_from_scenario(scenario)
    config = replace(ekf_config_from_scenario(scenario), model="full", map_error_state=map_error.enabled)
    tuning = tuning_from_scenario(scenario, config)
    gmodel = GravityModel(config.lookup, config.gradient)
    truth = stream.truth
    t0, t_end = stream.nav_init.t0, float(stream.imu_t[-1])
    t = t0 + np.arange(0.0, t_end - t0 + 1e-9, config.propagation_interval_s)
    i = match_times(truth.t, t)
    lat, lon, h, v = truth.lat[i], truth.lon[i], truth.h[i], truth.v_enu[i]
    c_bn = dcm_from_quat(truth.q_bn[i])
    f_body = _interval_specific_force(stream, t)
    n_nav = N_STATES_ACCEL              # the map error, if any, follows the navigation states
    n = n_nav + (1 if map_error.enabled else 0)

    p = np.zeros((n, n))
    p[:n_nav, :n_nav] = initial_covariance(scenario.uncertainty, lat[0], h[0], tuning.markov_sigma_rad_s,
                                           tuning.accel_bias_sigma_m_s2, True)
    if map_error.enabled:
        p[n_nav, n_nav] = map_error.sigma_m_s2**2

    log_updates = [[] for _ in t]      # (H, R) of the log readings of each epoch
    r_log = np.eye(2) * tuning.log_sigma_m_s**2
    if config.use_log and len(stream.log_t):
        j_log = _epoch_of(stream.log_t, t)
        for j, k in enumerate(j_log):
            h_mat = np.zeros((2, n))
            if stream.log_model == "enu":
                h_mat[:, DV] = np.eye(2)
            else:
                _, jac_v, jac_phi = log_residual_body(truth.q_bn[i[k]], v[k], stream.log_v[j])
                h_mat[:, DV], h_mat[:, PHI] = jac_v[:, :2], jac_phi
            log_updates[k].append((h_mat, r_log))
    r_grav = tuning.gravity_sigma_m_s2**2

    def gravity_update(k, p_prior):
        """(H, R) of a gravity reading at epoch k, or None outside the map."""
        if expected:
            d = _cubature_positions(p_prior[5:7, 5:7])
            la, lo = lat[k] + d[:, 0], lon[k] + d[:, 1]
        else:
            la, lo = np.array([lat[k]]), np.array([lon[k]])
        _, jac, inside = gravity_residual(map_db, la, lo, np.full(la.shape, h[k]), np.full(la.shape, v[k, 0]),
                                          np.full(la.shape, v[k, 1]), 0.0, gmodel)
        if not np.all(inside):
            return None
        h_mat = np.zeros((len(la), n))
        h_mat[:, 3:7] = jac
        if map_error.enabled:
            h_mat[:, n_nav] = 1.0
        return h_mat, np.eye(len(la)) * r_grav * len(la)

    n_gravity = np.zeros(len(t), int)   # gravity readings per epoch (their H depends on P- if expected)
    if config.use_gravity and len(stream.grav_t):
        keep = gravity_sample_mask(stream.grav_t - t0, config.gravity_interval_s)
        n_gravity = np.bincount(_epoch_of(stream.grav_t[keep], t), minlength=len(t))

    p_prior, p_post, phi_all = np.empty((len(t), n, n)), np.empty((len(t), n, n)), np.empty((len(t), n, n))
    for k in range(len(t)):
        p_prior[k] = p
        updates = log_updates[k] + [gravity_update(k, p) for _ in range(n_gravity[k])]
        for h_mat, r_mat in (u for u in updates if u is not None):
            ph = p @ h_mat.T
            p = p - ph @ np.linalg.solve(h_mat @ ph + r_mat, ph.T)
        p = 0.5 * (p + p.T)
        p_post[k] = p
        if k == len(t) - 1:
            phi_all[k] = np.eye(n)
            break
        dt = t[k + 1] - t[k]
        a, g = system_matrices(lat[k], h[k], v[k], c_bn[k] @ f_body[k], c_bn[k], tuning.markov_tau_s,
                               tuning.accel_tau_s)
        phi, q_d = discretize(a, g, tuning.q_psd, dt, order=TAYLOR_ORDER)
        if map_error.enabled:
            phi, q_d, _ = map_error.augment(phi, q_d, np.hypot(v[k, 0], v[k, 1]) * dt)
        phi_all[k] = phi
        p = phi @ p @ phi.T + q_d
    return BoundRecursion(t=t, p_prior=p_prior, p_post=p_post, phi=phi_all, lat=lat, h=h)


def smoothing_covariances(rec, lag_epochs=None, smoothed=None):
    """Smoothing bound (``lag_epochs`` None: all data) or fixed-lag bound (data up to epoch
    k + ``lag_epochs``) at every epoch, (K, n, n); ``smoothed``: the smoothing bound of ``rec``
    if already computed (the fixed-lag bound is built on it; not modified).

    The smoothing bound is the Rauch-Tung-Striebel recursion P(m|N) = P+(m) + C(m) (P(m+1|N) -
    P-(m+1)) C(m)^T (gains: :attr:`BoundRecursion.gains`). Run from the end e instead of N, the
    same recursion gives P(k|e); the difference of the two obeys P(m|e) - P(m|N) = C(m)
    (P(m+1|e) - P(m+1|N)) C(m)^T, so with e = k + L

        P(k|k+L) = P(k|N) + W(k) (P+(k+L) - P(k+L|N)) W(k)^T,  W(k) = C(k) C(k+1) ... C(k+L-1).

    The window products W come from the products within blocks of L epochs (suffix products of
    one block times prefix products of the next), a few matrix products per epoch whatever L.
    """
    lag = None if lag_epochs is None else int(lag_epochs)
    if lag is not None and lag < 0:
        raise ValueError(f"lag_epochs must be >= 0, got {lag_epochs}")
    if lag == 0:
        return rec.p_post.copy()
    gains, n_epochs, smooth = rec.gains, len(rec.t), smoothed
    if smooth is None:
        smooth = np.empty_like(rec.p_post)
        smooth[-1] = rec.p_post[-1]
        for m in range(n_epochs - 2, -1, -1):
            smooth[m] = rec.p_post[m] + gains[m] @ (smooth[m + 1] - rec.p_prior[m + 1]) @ gains[m].T
    if lag is None:
        return smooth
    out = smooth.copy()
    n_windows = n_epochs - lag       # windows k .. k + lag inside the run; the later ones end at N: P(k|N)
    if n_windows <= 0:
        return out
    window = _window_products(gains, lag, n_windows)
    diff = rec.p_post[lag:] - smooth[lag:]
    out[:n_windows] += window @ diff @ np.swapaxes(window, 1, 2)
    return out


def _window_products(gains, lag, n_windows):
    """W(k) = C(k) C(k+1) ... C(k+lag-1) for k < n_windows (lag >= 1), (n_windows, n, n)."""
    n_gains = len(gains)
    suffix, prefix = gains.copy(), gains.copy()
    starts = np.arange(0, n_gains, lag)
    for offset in range(lag - 2, -1, -1):          # suffix[m] = C(m) ... C(end of m's block)
        m = starts + offset
        m = m[m + 1 < n_gains]
        suffix[m] = gains[m] @ suffix[m + 1]
    for offset in range(1, lag):                   # prefix[m] = C(start of m's block) ... C(m)
        m = starts + offset
        m = m[m < n_gains]
        prefix[m] = prefix[m - 1] @ gains[m]
    k = np.arange(n_windows)
    window = suffix[k].copy()
    split = k % lag != 0                           # the window reaches into the next block
    window[split] = window[split] @ prefix[k[split] + lag - 1]
    return window


def _series(rec, cov):
    jpos = np.stack([position_jacobian_m(la, hh) for la, hh in zip(rec.lat, rec.h)])
    return BoundSeries(t=rec.t, att_cov_rad2=cov[:, PHI, PHI], vel_cov_m2_s2=cov[:, DV, DV],
                       pos_cov_m2=jpos @ cov[:, POS, POS] @ np.swapaxes(jpos, 1, 2))


def posterior_bounds(stream, map_db, lag_s=60.0, expected=False, scenario=None):
    """Filtering, fixed-lag and smoothing posterior Cramer-Rao bounds of a simulated stream.

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
        With truth (the bounds are evaluated along it).
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    lag_s : float
        The fixed-lag bound's lag, s.
    expected : bool
        The expected-information variant (see the module docstring).
    scenario : gravnav_fg.scenario.Scenario, optional
        The model's scenario, as in :func:`filtering_recursion`.

    Returns
    -------
    dict
        :data:`KINDS` -> :class:`BoundSeries` on the EKF's propagation epochs.
    """
    rec = filtering_recursion(stream, map_db, expected, scenario)
    interval = float(rec.t[1] - rec.t[0]) if len(rec.t) > 1 else 1.0
    lag_epochs = int(round(lag_s / interval))
    smooth = smoothing_covariances(rec)
    return {"filter": _series(rec, rec.p_post),
            "fixed-lag": _series(rec, smoothing_covariances(rec, lag_epochs, smoothed=smooth)),
            "smoother": _series(rec, smooth)}
