"""Strapdown inertial navigation (SINS) mechanization in the ENU navigation frame.

The navigation state is the attitude quaternion q_bn (C_b^n, scalar first), the ENU velocity,
geodetic latitude/longitude and height. The inputs are the IMU's increments over each sample
interval, as strapdown IMUs output them: dtheta = integral of the body angular rate omega_ib^b
and dv = integral of the specific force f^b (both body frame). The numerical integration is the
classical attitude / velocity / position split of Savage (1998) and Qin Yongyuan's textbook
(*Inertial Navigation*), with the two-sample coning and sculling corrections in their
"previous-cycle" form (one new increment per update plus the previous interval's increment).

Update over interval k (t_{k-1} -> t_k, length dt), with compensated increments
a_k = dtheta_k - b_g dt, u_k = dv_k - b_a dt:

1. Mid-interval navigation quantities. h_mid = (h_{k-1} + h_k) / 2 and
   v_U = (h_k - h_{k-1}) / dt from the supplied heights (vertical channel slaved to depth);
   horizontal v_mid is predicted as v_{k-1} + (dv_sf - (2 omega_ie + omega_en) x v_{k-1} dt) / 2
   with dv_sf as in step 3 but all rates evaluated at t_{k-1}; lat_mid follows from v_mid. omega_ie^n, omega_en^n are then evaluated at (lat_mid, h_mid, v_mid).
2. Attitude (Savage 1998, part 1, attitude updating): body rotation vector with coning correction
   phi_k = a_k + (1/12) a_{k-1} x a_k; navigation-frame rotation zeta = (omega_ie + omega_en) dt;
   q_bn(k) = q(-zeta) * q_bn(k-1) * q(phi_k), renormalized.
3. Velocity (Savage 1998, part 1, velocity updating; Qin): body velocity increment with rotation and
   sculling corrections dv_b = u_k + 1/2 a_k x u_k + 1/12 (a_{k-1} x u_k + u_{k-1} x a_k),
   specific-force increment dv_sf = (I - 1/2 [zeta x]) C_b^n(k-1) dv_b (the attitude at the
   middle of the interval: the body rotation is in dv_b's 1/2 a x u term, the navigation-frame
   rotation in the 1/2 zeta term), and v_k = v_{k-1} + dv_sf - (2 omega_ie + omega_en) x v_mid dt
   + g^n dt for the horizontal components. Normal gravity g^n = (0, 0, -gamma) lies along the
   ellipsoid normal, so it has no horizontal component: with the vertical channel slaved to the
   depth sensor it never enters the solution, and :func:`gravnav_fg.earth.normal_gravity` is not
   called. v_U(k) = (h_k - h_{k-1}) / dt.
4. Position: trapezoidal, lat_k = lat_{k-1} + dt (v_N(k-1) + v_N(k)) / 2 / (R_M + h_mid),
   lon_k = lon_{k-1} + dt (v_E(k-1) + v_E(k)) / 2 / ((R_N + h_mid) cos lat_mid), radii at
   lat_mid; h_k is the supplied height.

Vertical channel. The paper's filter has no vertical states; height is taken from the depth
sensor. :func:`mechanize` therefore takes the heights at the IMU sample times, an (N+1,) array
whose element 0 is the height at the block start (the caller interpolates the depth-sensor
samples to the IMU times, and may smooth them first: v_U is the difference quotient, so depth
noise becomes v_U noise). The state's v_U is the mean vertical rate over the last interval.

Error convention (used by :func:`apply_correction` and :func:`platform_error`, Qin's
convention): the computed navigation frame n' differs from the true n by the platform error
angle vector phi (ENU components), C_n^{n'} = exp(-[phi x]) ~ I - [phi x], so the computed
attitude is C_b^{n'} = (I - [phi x]) C_b^n and the correction is C_b^n = exp([phi x]) C_b^{n'}.
With it the error equations have Qin's form dphi/dt = phi x omega_in^n + domega_in^n - eps^n
and d(dv)/dt = f^n x phi + ... (eps^n: gyro error, measured minus true, in n axes) (a stationary level IMU: d(dv_E)/dt = -g phi_N, d(dv_N)/dt = g phi_E).
For a small heading error, phi_U = computed heading - true heading (heading clockwise from
north). Velocity and position errors are computed minus true, so corrections subtract.
tests/unit/test_sins.py checks these signs against the mechanization itself.

Accuracy. Driven by exact increments the algorithm reproduces a stationary IMU to round-off
(its third-order truncation, ~ (W dt)^2 g / 4, is 6e-13 m/s^2 at 100 Hz) and the 300-min
manoeuvring test track to centimetres. The first interval of a fresh state (zero previous
increments) uses a constant-rate model for the coning and sculling terms.

References
----------
- Savage, P. G. (1998), Strapdown inertial navigation integration algorithm design, parts 1-2,
  *J. Guidance, Control, and Dynamics* 21(1), 19-28 and 21(2), 208-221.
- Qin Yongyuan (2006), *Inertial Navigation* (Science Press, Beijing); Qin Yongyuan et al.,
  *Kalman Filtering and Integrated Navigation Principles* (platform error angle convention).
- Groves, P. D. (2013), *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
  Systems*, 2nd ed., ch. 5 (local-navigation-frame mechanization), Eq. (5.44).
"""

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .attitude import (cross_single, dcm_from_quat, quat_from_dcm, quat_from_rotvec_single, quat_multiply_single,
                       quat_normalize_single, quat_rotate_single)
from .earth import earth_rate_enu, radii, transport_rate_enu
from .states import NavStates


def _zeros3():
    return np.zeros(3)


@dataclass
class SinsState:
    """Navigation state of the strapdown mechanization at time ``t``.

    Attributes
    ----------
    q_bn : ndarray (4,)
        Attitude quaternion [w, x, y, z] of C_b^n.
    v_enu : ndarray (3,)
        Velocity (m/s) in ENU; v_U is the mean vertical rate of the last interval.
    lat, lon : float
        Geodetic latitude and longitude (rad).
    h : float
        Height (m), negative below the sea surface.
    gyro_bias_rad_s : ndarray (3,)
        Body-frame gyro error compensation (rad/s); ``gyro_bias_rad_s * dt`` is subtracted from
        each dtheta (closed-loop feedback of the EKF's gyro Markov states).
    accel_bias_m_s2 : ndarray (3,)
        Body-frame accelerometer error compensation (m/s^2), subtracted likewise from dv.
    prev_dtheta, prev_dv : ndarray (3,)
        The previous interval's compensated increments (coning / sculling memory). Zero in a
        fresh state, which makes the first interval's corrections use a constant-rate model.
    t : float
        Time (s) from scenario start.
    """

    q_bn: np.ndarray
    v_enu: np.ndarray
    lat: float
    lon: float
    h: float
    gyro_bias_rad_s: np.ndarray = field(default_factory=_zeros3)
    accel_bias_m_s2: np.ndarray = field(default_factory=_zeros3)
    prev_dtheta: np.ndarray = field(default_factory=_zeros3)
    prev_dv: np.ndarray = field(default_factory=_zeros3)
    t: float = 0.0


@dataclass(frozen=True, kw_only=True)
class SinsHistory(NavStates):
    """Navigation states recorded by :func:`mechanize`.

    Attributes
    ----------
    t, lat, lon, h, v_enu, q_bn
        As in :class:`gravnav_fg.states.NavStates` (M rows).
    index : ndarray (M,) of int
        Sample index after which each row was recorded, counted from the block start
        (1..N; row j is the state at ``t0 + index[j] * dt``).
    """

    index: np.ndarray


#: Layout of the packed state vector (:func:`pack_state`) the kernels work on: the fields of
#: :class:`SinsState` in their order (quaternion, velocity, lat, lon, h, gyro and accelerometer
#: compensation, previous increments, t).
X_Q, X_V, X_LAT, X_LON, X_H, X_BG, X_BA, X_PA, X_PU, X_T = (
    slice(0, 4), slice(4, 7), 7, 8, 9, slice(10, 13), slice(13, 16), slice(16, 19),
    slice(19, 22), 22)
N_X = 23


# 3-vectors and quaternions inside the kernel are tuples (stack values, no allocation per sample).
@njit(cache=True)
def _axpy(alpha, x, y):
    """alpha * x + y."""
    return (alpha * x[0] + y[0], alpha * x[1] + y[1], alpha * x[2] + y[2])


@njit(cache=True)
def _nav_rates(lat, h, v_e, v_n):
    """omega_ie^n + omega_en^n and 2 omega_ie^n + omega_en^n (rad/s), ENU tuples."""
    _, wie_n, wie_u = earth_rate_enu(lat)
    wen_e, wen_n, wen_u = transport_rate_enu(lat, h, v_e, v_n)
    return ((wen_e, wie_n + wen_n, wie_u + wen_u),
            (wen_e, 2.0 * wie_n + wen_n, 2.0 * wie_u + wen_u))


@njit(cache=True)
def _mechanize_kernel(x0, dtheta, dv, heights, dt, record_every):
    """Integrate the packed state ``x0`` over the increments; see the module docstring."""
    n = dtheta.shape[0]
    x = x0.copy()
    q = (x[0], x[1], x[2], x[3])
    v = (x[4], x[5], x[6])
    lat, lon = x[7], x[8]
    bg = (x[10], x[11], x[12])
    ba = (x[13], x[14], x[15])
    a_prev = (x[16], x[17], x[18])
    u_prev = (x[19], x[20], x[21])
    t0 = x[22]
    n_rec = (n + record_every - 1) // record_every if record_every > 0 else 0
    rec = np.empty((n_rec, 12))
    i_rec = 0
    for k in range(n):
        a = (dtheta[k, 0] - bg[0] * dt, dtheta[k, 1] - bg[1] * dt, dtheta[k, 2] - bg[2] * dt)
        u = (dv[k, 0] - ba[0] * dt, dv[k, 1] - ba[1] * dt, dv[k, 2] - ba[2] * dt)
        h0, h1 = heights[k], heights[k + 1]
        h_mid = 0.5 * (h0 + h1)
        v_up = (h1 - h0) / dt

        # Body-frame rotation vector (coning) and velocity increment (rotation + sculling).
        phi = _axpy(1.0 / 12.0, cross_single(a_prev, a), a)
        scull = _axpy(1.0, cross_single(a_prev, u), cross_single(u_prev, a))
        dv_b = _axpy(1.0 / 12.0, scull, _axpy(0.5, cross_single(a, u), u))
        f = quat_rotate_single(q, dv_b)

        # Second-order prediction of the mid-interval horizontal velocity and latitude.
        w_in, w_cor = _nav_rates(lat, h0, v[0], v[1])
        dv_sf = _axpy(-0.5 * dt, cross_single(w_in, f), f)
        cor = cross_single(w_cor, v)
        v_mid_e = v[0] + 0.5 * (dv_sf[0] - cor[0] * dt)
        v_mid_n = v[1] + 0.5 * (dv_sf[1] - cor[1] * dt)
        r_m0, _ = radii(lat)
        lat_mid = lat + 0.5 * dt * v_mid_n / (r_m0 + h_mid)

        # Velocity: specific force at the mid-interval attitude, Coriolis/transport at v_mid.
        w_in, w_cor = _nav_rates(lat_mid, h_mid, v_mid_e, v_mid_n)
        dv_sf = _axpy(-0.5 * dt, cross_single(w_in, f), f)
        cor = cross_single(w_cor, (v_mid_e, v_mid_n, v_up))
        v_e_new = v[0] + dv_sf[0] - cor[0] * dt
        v_n_new = v[1] + dv_sf[1] - cor[1] * dt

        # Position: trapezoidal with radii at mid-interval.
        r_m, r_n = radii(lat_mid)
        lat = lat + 0.5 * dt * (v[1] + v_n_new) / (r_m + h_mid)
        lon = lon + 0.5 * dt * (v[0] + v_e_new) / ((r_n + h_mid) * np.cos(lat_mid))
        v = (v_e_new, v_n_new, v_up)

        # Attitude: navigation-frame rotation zeta = w_in dt on the left, body rotation on the right.
        zeta_neg = (-w_in[0] * dt, -w_in[1] * dt, -w_in[2] * dt)
        q = quat_normalize_single(quat_multiply_single(quat_from_rotvec_single(zeta_neg),
                                                       quat_multiply_single(q, quat_from_rotvec_single(phi))))

        a_prev, u_prev = a, u
        if record_every > 0 and ((k + 1) % record_every == 0 or k + 1 == n):
            rec[i_rec, 0] = k + 1
            rec[i_rec, 1] = t0 + (k + 1) * dt
            rec[i_rec, 2] = lat
            rec[i_rec, 3] = lon
            rec[i_rec, 4] = h1
            for i in range(3):
                rec[i_rec, 5 + i] = v[i]
            for i in range(4):
                rec[i_rec, 8 + i] = q[i]
            i_rec += 1

    x[0], x[1], x[2], x[3] = q
    x[4], x[5], x[6] = v
    x[7] = lat
    x[8] = lon
    x[9] = heights[n]
    x[16], x[17], x[18] = a_prev
    x[19], x[20], x[21] = u_prev
    x[22] = t0 + n * dt
    return x, rec


def pack_state(state):
    """A :class:`SinsState` as the packed vector (N_X,) of the kernels (layout ``X_*``)."""
    x = np.empty(N_X)
    x[X_Q] = state.q_bn
    x[X_V] = state.v_enu
    x[X_LAT] = state.lat
    x[X_LON] = state.lon
    x[X_H] = state.h
    x[X_BG] = state.gyro_bias_rad_s
    x[X_BA] = state.accel_bias_m_s2
    x[X_PA] = state.prev_dtheta
    x[X_PU] = state.prev_dv
    x[X_T] = state.t
    return x


def unpack_state(x):
    """The :class:`SinsState` of a packed vector (:func:`pack_state`)."""
    return SinsState(q_bn=x[X_Q].copy(), v_enu=x[X_V].copy(), lat=float(x[X_LAT]),
                     lon=float(x[X_LON]), h=float(x[X_H]), gyro_bias_rad_s=x[X_BG].copy(),
                     accel_bias_m_s2=x[X_BA].copy(), prev_dtheta=x[X_PA].copy(),
                     prev_dv=x[X_PU].copy(), t=float(x[X_T]))


@njit(cache=True)
def mechanize_packed(x, dtheta, dv, heights, dt):
    """:func:`mechanize` of a packed state (:func:`pack_state`), without recording or input
    checks (a numba kernel, for the estimators' epoch kernels): the packed state at the end."""
    return _mechanize_kernel(x, dtheta, dv, heights, dt, 0)[0]


def mechanize(state, dtheta, dv, heights, dt, record_every=0):
    """Run the strapdown mechanization over a block of IMU increments.

    Restartable: running two consecutive blocks (the second from the first's returned state)
    gives bit-for-bit the same navigation solution as one call over both, so an estimator can
    call it between measurement updates (per-call overhead of the order of 10 us).

    Parameters
    ----------
    state : SinsState
        State at the start of the block (not modified).
    dtheta, dv : array_like (N, 3)
        Gyro and accelerometer increments (rad, m/s) over each interval, body frame.
    heights : array_like (N + 1,)
        Height (m) at the block's sample times t0, t0 + dt, ..., t0 + N dt, interpolated from
        the depth sensor by the caller; element 0 is the height at the block start.
    dt : float
        Sample interval (s).
    record_every : int
        Record the state every ``record_every`` samples, and always after the last sample;
        0 records nothing.

    Returns
    -------
    state : SinsState
        State at t0 + N dt.
    history : SinsHistory or None
    """
    dtheta = np.ascontiguousarray(dtheta, dtype=np.float64)
    dv = np.ascontiguousarray(dv, dtype=np.float64)
    heights = np.ascontiguousarray(heights, dtype=np.float64)
    if dtheta.ndim != 2 or dtheta.shape[1] != 3 or dv.shape != dtheta.shape:
        raise ValueError(f"dtheta and dv must both have shape (N, 3); got {dtheta.shape} "
                         f"and {dv.shape}")
    if heights.shape != (dtheta.shape[0] + 1,):
        raise ValueError(f"heights must have shape (N + 1,) = ({dtheta.shape[0] + 1},); "
                         f"got {heights.shape}")
    if not dt > 0.0:
        raise ValueError(f"dt must be positive; got {dt}")
    record_every = int(record_every)
    if record_every < 0:
        raise ValueError(f"record_every must be >= 0; got {record_every}")
    x, rec = _mechanize_kernel(pack_state(state), dtheta, dv, heights, float(dt), record_every)
    history = None
    if record_every > 0:
        history = SinsHistory(index=rec[:, 0].astype(np.int64), t=rec[:, 1], lat=rec[:, 2],
                              lon=rec[:, 3], h=rec[:, 4], v_enu=rec[:, 5:8],
                              q_bn=rec[:, 8:12])
    return unpack_state(x), history


def apply_correction(state, phi_enu, dv_enu, dlat, dlon, dgyro_bias=None, daccel_bias=None):
    """Closed-loop feedback of estimated navigation errors into the SINS (paper section 1).

    Error definitions (module docstring): the computed attitude is C_b^{n'} = exp(-[phi x])
    C_b^n, velocity and position errors are computed minus true.

    Parameters
    ----------
    state : SinsState
        Computed state (not modified).
    phi_enu : array_like (3,)
        Estimated platform error angles (rad), ENU. Corrected: q_bn <- q(phi) * q_bn, i.e.
        C_b^n = exp([phi x]) C_b^{n'} (exact rotation, not I + [phi x]).
    dv_enu : array_like (2,) or (3,)
        Estimated velocity error (m/s), E, N (and U); subtracted. A vertical correction only
        lasts until the next sample, where v_U is re-derived from the heights.
    dlat, dlon : float
        Estimated latitude and longitude errors (rad); subtracted.
    dgyro_bias : array_like (3,), optional
        Estimated remaining body-frame gyro error (rad/s, measured minus true after the present
        compensation), e.g. the EKF's Markov states; added to ``gyro_bias_rad_s``. The previous
        interval's increment kept for coning is not re-compensated (a second-order effect).
    daccel_bias : array_like (3,), optional
        Estimated remaining body-frame accelerometer error (m/s^2, measured minus true after
        the present compensation), e.g. the ``ekf-full`` filter's bias states; added to
        ``accel_bias_m_s2``.

    Returns
    -------
    SinsState
        The corrected state.
    """
    phi = np.asarray(phi_enu, float)
    dvel = np.asarray(dv_enu, float)
    if phi.shape != (3,) or dvel.shape not in ((2,), (3,)):
        raise ValueError(f"phi_enu must have shape (3,) and dv_enu (2,) or (3,); got "
                         f"{phi.shape} and {dvel.shape}")
    dgyro = np.zeros(3) if dgyro_bias is None else np.asarray(dgyro_bias, float).reshape(3)
    daccel = np.zeros(3) if daccel_bias is None else np.asarray(daccel_bias, float).reshape(3)
    return unpack_state(correct_packed(pack_state(state), phi, dvel, float(dlat), float(dlon), dgyro, daccel))


@njit(cache=True)
def correct_packed(x, phi_enu, dv_enu, dlat, dlon, dgyro_bias, daccel_bias):
    """:func:`apply_correction` of a packed state (:func:`pack_state`; a numba kernel, for the
    EKF's update kernel): a new packed state. ``dv_enu`` has 2 or 3 entries; the bias
    corrections are (3,) each (zeros for none)."""
    x = x.copy()
    x[X_Q] = quat_normalize_single(quat_multiply_single(quat_from_rotvec_single(phi_enu), x[X_Q]))
    x[X_V.start:X_V.start + dv_enu.shape[0]] -= dv_enu
    x[X_LAT] -= dlat
    x[X_LON] -= dlon
    x[X_BG] += dgyro_bias
    x[X_BA] += daccel_bias
    return x


def platform_error(q_computed, q_true):
    """Platform error angles phi (rad, ENU) of computed attitudes; vectorized over leading axes.

    The exact inverse of :func:`apply_correction`'s attitude step: phi is the rotation vector
    of exp([phi x]) = C_b^n (C_b^{n'})^T.
    """
    c_true = dcm_from_quat(q_true)
    c_comp = dcm_from_quat(q_computed)
    d = quat_from_dcm(c_true @ np.swapaxes(c_comp, -1, -2))
    vec = d[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, d[..., :1])
    return vec * np.where(s > 0.0, ang / np.where(s > 0.0, s, 1.0), 2.0)
