"""Motion segments -> truth trajectory and the ideal strapdown IMU increments.

The motion is defined by heading psi(t), pitch theta(t) and speed s(t), each piecewise linear
in time ("pieces" on the IMU grid), and a constant roll (the initial roll). The pitch is the
flight-path angle: the ground velocity in ENU is

    v^n = s [cos(theta) sin(psi), cos(theta) cos(psi), sin(theta)].

Position follows from lat' = v_N / (R_M + h), lon' = v_E / ((R_N + h) cos lat), h' = v_U,
integrated by the 3-stage Gauss-Legendre collocation method (order 6) at the IMU step with
compensated (Kahan) accumulation: the positions agree with the velocities to micrometres over
300 min.

The IMU increments are what a perfect strapdown IMU on the rotating Earth outputs over
(t_k, t_k+1]: plain integrals, in the instantaneous body axes, of

    omega_ib^b = C_n^b (omega_ie^n + omega_en^n) + omega_nb^b,
    f^b        = C_n^b (dv^n/dt + (2 omega_ie^n + omega_en^n) x v^n - g^n),

with omega_nb^b from the Euler-angle rates and g^n = (0, 0, -gamma(lat, h)) the plumb-line
normal gravity along the ellipsoid normal (Titterton & Weston 2004, Eqs. 3.20, 3.70; Groves
2013, Eq. 5.54). Gravity anomaly and deflection of the vertical are *not* in the IMU model:
the accelerometers sense normal gravity only (the gravimeter sees the anomaly, sensors/).
The integrals are evaluated by 3-node Gauss-Legendre quadrature at the collocation nodes of
the position step (error ~ dt^7, far below float64 resolution). Increments are exact integrals;
coning and sculling corrections are the SINS's job.

Segment rules (see :class:`gravnav_fg.scenario.Segment` for the keys):

- Every piece starts and ends on an IMU sample time, so no quadrature interval straddles a
  kink of the profiles. Durations are rounded to whole IMU intervals (at least one), and the
  rate is then adjusted so that the segment's target (speed, heading, height) is met exactly:
  ``accelerate`` lasts round(|ds| / accel) intervals; ``turn`` with ``to_heading_deg`` lasts
  round(|dpsi| / rate); ``cruise`` and timed turns last round(duration).
- ``depth``: the pitch ramps at :data:`PITCH_RATE` to the flight-path angle
  asin(vertical_rate / speed), holds it, and ramps back to level; the hold pitch is then solved
  so that the height change is exact (so the plateau vertical rate differs from the requested
  one by the rounding, typically < 1 %). Needs 0 < vertical_rate < speed.
- ``waypoint``: turn the short way at ``turn_rate_deg_s`` (default 0.5) onto the rhumb-line
  bearing (isometric latitude on the WGS-84 ellipsoid) from the *turn's end point* to the
  waypoint (found by fixed-point iteration, so the turn's displacement is accounted for), then
  hold that heading for the rhumb-line distance. The vehicle arrives within
  (horizontal speed) / (2 imu_rate_hz) (rounding of the leg duration) plus ~1e-7 of the leg
  length (the leg runs at height h, the rhumb line is computed on the ellipsoid) of the
  waypoint: 4 cm at 8 m/s and 100 Hz.
- The scenario ends at ``duration_s`` (rounded to whole IMU intervals): the last segment is cut
  there. If the segments end earlier, the vehicle continues with its last heading, pitch and
  speed (constant-velocity cruise).

References
----------
- Titterton, D. H. & Weston, J. L. (2004), *Strapdown Inertial Navigation Technology*, 2nd ed.
- Groves, P. D. (2013), *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
  Systems*, 2nd ed.
- Hairer, E., Norsett, S. P. & Wanner, G. (1993), *Solving Ordinary Differential Equations I*,
  Table 7.4 (Gauss-Legendre collocation, s = 3).
- Karney, C. F. F. (2024), On auxiliary latitudes, *Survey Review* 56, 165-180 (isometric
  latitude and rhumb lines on the ellipsoid).
"""

from dataclasses import dataclass, fields

import numpy as np
from numba import njit, prange

from . import earth
from .attitude import dcm_from_quat, euler_from_dcm
from .errors import ScenarioError
from .states import NavStates

#: Pitch rate (rad/s) of the ramps into and out of a ``depth`` manoeuvre.
PITCH_RATE = np.deg2rad(0.5)
#: Default turn rate (deg/s) of a ``waypoint`` segment.
WAYPOINT_TURN_RATE_DEG_S = 0.5

# Gauss-Legendre 3-stage collocation (Hairer et al. 1993, Table 7.4): nodes C, weights W,
# Runge-Kutta matrix A.
_R15 = np.sqrt(15.0)
C1, C2, C3 = 0.5 - _R15 / 10.0, 0.5, 0.5 + _R15 / 10.0
W1, W2, W3 = 5.0 / 18.0, 4.0 / 9.0, 5.0 / 18.0
A11, A12, A13 = 5.0 / 36.0, 2.0 / 9.0 - _R15 / 15.0, 5.0 / 36.0 - _R15 / 30.0
A21, A22, A23 = 5.0 / 36.0 + _R15 / 24.0, 2.0 / 9.0, 5.0 / 36.0 - _R15 / 24.0
A31, A32, A33 = 5.0 / 36.0 + _R15 / 30.0, 2.0 / 9.0 + _R15 / 15.0, 5.0 / 36.0
#: Fixed-point sweeps of the collocation stages after the initial guess (stage latitudes =
#: latitude at the step's start). Each sweep multiplies the stage error by dt |d lat'/d lat|
#: ~ dt (v/R) (d ln R_M / d lat) ~ 3e-10 (20 m/s, 100 Hz), so one sweep reaches float64
#: resolution.
_SWEEPS = 1

# Columns of the piece table: number of IMU intervals, heading at the start and its rate,
# pitch and its rate, speed and its rate (rad, rad/s, m/s, m/s^2).
_N, _PSI, _PSI_RATE, _THETA, _THETA_RATE, _SPEED, _ACCEL = range(7)


@dataclass(frozen=True)
class TruthSamples(NavStates):
    """True navigation states at sample times (no IMU increments).

    Attributes
    ----------
    t, lat, lon, h, v_enu, q_bn
        As in :class:`gravnav_fg.states.NavStates` (M samples; ``v_enu`` the ground velocity,
        ``q_bn`` with w >= 0).
    gyro_bias_rad_s, accel_bias_m_s2 : ndarray, shape (M, 3), or None
        Equivalent body-frame IMU biases of a simulated run over the increment that starts at
        each sample (:func:`gravnav_fg.sensors.imu.equivalent_bias`); None for the trajectory
        alone and for recorded data.
    """

    gyro_bias_rad_s: np.ndarray | None = None
    accel_bias_m_s2: np.ndarray | None = None

    def euler(self):
        """Heading in [0, 2 pi), pitch and roll (rad), each shape (M,)."""
        return euler_from_dcm(dcm_from_quat(self.q_bn))

    def at_indices(self, idx):
        """The samples at indices ``idx`` (any integer index array), as a :class:`TruthSamples`
        (the IMU biases where present)."""
        idx = np.asarray(idx)
        return TruthSamples(**{f.name: None if getattr(self, f.name) is None else np.asarray(getattr(self, f.name))[idx]
                               for f in fields(TruthSamples)})

    def sample(self, stride):
        """Every ``stride``-th state, starting with the first."""
        return self.at_indices(np.arange(0, self.t.size, int(stride)))


@dataclass(frozen=True, kw_only=True)
class Truth(TruthSamples):
    """Truth at the IMU rate and the ideal IMU increments (see the module docstring).

    Attributes
    ----------
    t, lat, lon, h, v_enu, q_bn
        As in :class:`TruthSamples`, shape (N+1, ...), t[k] = k / imu_rate_hz.
    dtheta : ndarray, shape (N, 3)
        Gyro increments: integral of omega_ib^b over (t[k], t[k+1]] (rad), body frame.
    dv : ndarray, shape (N, 3)
        Accelerometer increments: integral of the specific force f^b over (t[k], t[k+1]]
        (m/s), body frame.
    imu_rate_hz : float
        IMU sample rate (Hz).
    segment_end : ndarray of int, shape (n_segments,)
        IMU index at which each scenario segment ends (N for segments cut or never reached).
    """

    dtheta: np.ndarray
    dv: np.ndarray
    imu_rate_hz: float
    segment_end: np.ndarray


@dataclass(frozen=True)
class MotionPlan:
    """Piecewise-linear heading, pitch and speed profiles on the IMU grid.

    Attributes
    ----------
    pieces : ndarray, shape (P, 7)
        Per piece: number of IMU intervals, heading (rad) and heading rate (rad/s), pitch and
        pitch rate, speed (m/s) and acceleration (m/s^2) at the piece's start.
    segment_end : ndarray of int, shape (n_segments,)
        IMU index at which each scenario segment ends.
    lat0, lon0, h0, roll : float
        Initial position (rad, rad, m) and the constant roll (rad).
    imu_rate_hz : float
        IMU sample rate (Hz).
    """

    pieces: np.ndarray
    segment_end: np.ndarray
    lat0: float
    lon0: float
    h0: float
    roll: float
    imu_rate_hz: float

    @property
    def n_intervals(self):
        """Total number of IMU intervals N."""
        return int(self.pieces[:, _N].sum())


# --------------------------------------------------------------------------------------------
# Kernels


@njit(cache=True)
def _kinematics(pieces, p, tau):
    """Heading, pitch, their rates, ENU velocity and acceleration at time ``tau`` into piece p."""
    psi = pieces[p, _PSI] + pieces[p, _PSI_RATE] * tau
    theta = pieces[p, _THETA] + pieces[p, _THETA_RATE] * tau
    speed = pieces[p, _SPEED] + pieces[p, _ACCEL] * tau
    psi_dot, theta_dot, accel = pieces[p, _PSI_RATE], pieces[p, _THETA_RATE], pieces[p, _ACCEL]
    sp, cp = np.sin(psi), np.cos(psi)
    st, ct = np.sin(theta), np.cos(theta)
    v = (speed * ct * sp, speed * ct * cp, speed * st)
    a = (accel * ct * sp + speed * (ct * cp * psi_dot - st * sp * theta_dot),
         accel * ct * cp - speed * (ct * sp * psi_dot + st * cp * theta_dot),
         accel * st + speed * ct * theta_dot)
    return psi, theta, psi_dot, theta_dot, v, a


@njit(cache=True)
def _position_rate(lat, h, v_e, v_n):
    """(lat', lon') for ground velocity (v_e, v_n) at (lat, h)."""
    r_m, r_n = earth.radii(lat)
    return v_n / (r_m + h), v_e / ((r_n + h) * np.cos(lat))


@njit(cache=True)
def _collocate(lat, h, dt, v1, v2, v3):
    """One Gauss-Legendre step of the position ODE from (lat, h), velocities at the 3 nodes.

    Returns the stage latitudes and heights (the collocation polynomial at the nodes) and the
    increments of latitude, longitude and height over the step.
    """
    h1 = h + dt * (A11 * v1[2] + A12 * v2[2] + A13 * v3[2])
    h2 = h + dt * (A21 * v1[2] + A22 * v2[2] + A23 * v3[2])
    h3 = h + dt * (A31 * v1[2] + A32 * v2[2] + A33 * v3[2])
    lat1 = lat2 = lat3 = lat
    for _ in range(_SWEEPS):
        k1, m1 = _position_rate(lat1, h1, v1[0], v1[1])
        k2, m2 = _position_rate(lat2, h2, v2[0], v2[1])
        k3, m3 = _position_rate(lat3, h3, v3[0], v3[1])
        lat1 = lat + dt * (A11 * k1 + A12 * k2 + A13 * k3)
        lat2 = lat + dt * (A21 * k1 + A22 * k2 + A23 * k3)
        lat3 = lat + dt * (A31 * k1 + A32 * k2 + A33 * k3)
    k1, m1 = _position_rate(lat1, h1, v1[0], v1[1])
    k2, m2 = _position_rate(lat2, h2, v2[0], v2[1])
    k3, m3 = _position_rate(lat3, h3, v3[0], v3[1])
    return ((lat1, lat2, lat3), (h1, h2, h3),
            dt * (W1 * k1 + W2 * k2 + W3 * k3),
            dt * (W1 * m1 + W2 * m2 + W3 * m3),
            dt * (W1 * v1[2] + W2 * v2[2] + W3 * v3[2]))


@njit(cache=True)
def _node_kinematics(pieces, p, tau, dt):
    """:func:`_kinematics` at the three Gauss-Legendre nodes of the step starting at ``tau``."""
    return (_kinematics(pieces, p, tau + C1 * dt), _kinematics(pieces, p, tau + C2 * dt),
            _kinematics(pieces, p, tau + C3 * dt))


@njit(cache=True)
def _integrate_positions(pieces, dt, lat0, lon0, h0, lat, lon, h):
    """Fill lat, lon, h (shape (N+1,)) by collocation steps with Kahan-compensated sums."""
    lat[0], lon[0], h[0] = lat0, lon0, h0
    c_lat = c_lon = c_h = 0.0
    k = 0
    for p in range(pieces.shape[0]):
        for j in range(int(pieces[p, _N])):
            n1, n2, n3 = _node_kinematics(pieces, p, j * dt, dt)
            _, _, d_lat, d_lon, d_h = _collocate(lat[k], h[k], dt, n1[4], n2[4], n3[4])
            y = d_lat - c_lat
            s = lat[k] + y
            c_lat = (s - lat[k]) - y
            lat[k + 1] = s
            y = d_lon - c_lon
            s = lon[k] + y
            c_lon = (s - lon[k]) - y
            lon[k + 1] = s
            y = d_h - c_h
            s = h[k] + y
            c_h = (s - h[k]) - y
            h[k + 1] = s
            k += 1


@njit(cache=True)
def _to_body(sp, cp, st, ct, sr, cr, x, y, z):
    """C_n^b x = R2(roll)^T R1(pitch)^T R3(-heading)^T x for an ENU vector (x, y, z)."""
    x, y = cp * x - sp * y, sp * x + cp * y
    y, z = ct * y + st * z, ct * z - st * y
    return cr * x - sr * z, y, sr * x + cr * z


@njit(cache=True)
def _quat_bn(psi, theta, roll):
    """Scalar-first quaternion (w >= 0) of C_b^n = R3(-psi) R1(theta) R2(roll)."""
    a, b = np.cos(0.5 * theta), np.sin(0.5 * theta)
    c, d = np.cos(0.5 * roll), np.sin(0.5 * roll)
    e, f = np.cos(0.5 * psi), np.sin(0.5 * psi)
    r0, r1, r2, r3 = a * c, b * c, a * d, b * d
    w, x, y, z = e * r0 + f * r3, e * r1 + f * r2, e * r2 - f * r1, e * r3 - f * r0
    sign = 1.0 if w >= 0.0 else -1.0
    return sign * w, sign * x, sign * y, sign * z


@njit(cache=True)
def _imu_rates(kinematics, lat, h, sr, cr):
    """omega_ib^b and f^b for :func:`_kinematics` output at position (lat, h), sin/cos roll."""
    psi, theta, psi_dot, theta_dot, v, a = kinematics
    sp, cp, st, ct = np.sin(psi), np.cos(psi), np.sin(theta), np.cos(theta)
    w_ie = earth.earth_rate_enu(lat)
    w_en = earth.transport_rate_enu(lat, h, v[0], v[1])
    w_e, w_n, w_u = w_ie[0] + w_en[0], w_ie[1] + w_en[1], w_ie[2] + w_en[2]
    # omega_ib^b = R2^T [R1^T (R3^T omega_in^n + (0, 0, -psi')) + (theta', 0, 0)]
    x, y = cp * w_e - sp * w_n, sp * w_e + cp * w_n
    z = w_u - psi_dot
    y, z = ct * y + st * z, ct * z - st * y
    x += theta_dot
    omega = (cr * x - sr * z, y, sr * x + cr * z)
    # f^n = dv/dt + (2 omega_ie + omega_en) x v + (0, 0, gamma)
    o_e, o_n, o_u = 2.0 * w_ie[0] + w_en[0], 2.0 * w_ie[1] + w_en[1], 2.0 * w_ie[2] + w_en[2]
    f_e = a[0] + o_n * v[2] - o_u * v[1]
    f_n = a[1] + o_u * v[0] - o_e * v[2]
    f_u = a[2] + o_e * v[1] - o_n * v[0] + earth.normal_gravity(lat, h)
    return omega, _to_body(sp, cp, st, ct, sr, cr, f_e, f_n, f_u)


@njit(cache=True, parallel=True)
def _imu_and_attitude(pieces, starts, dt, roll, lat, h, v_enu, q_bn, dtheta, dv):
    """Fill v_enu, q_bn at the samples and dtheta, dv over the intervals (given lat, h)."""
    n = dtheta.shape[0]
    sr, cr = np.sin(roll), np.cos(roll)
    for k in prange(n):
        p = np.searchsorted(starts, k, side="right") - 1
        tau = (k - starts[p]) * dt
        psi, theta, _, _, v, _ = _kinematics(pieces, p, tau)
        v_enu[k, 0], v_enu[k, 1], v_enu[k, 2] = v
        q_bn[k, 0], q_bn[k, 1], q_bn[k, 2], q_bn[k, 3] = _quat_bn(psi, theta, roll)
        n1, n2, n3 = _node_kinematics(pieces, p, tau, dt)
        lats, hs, _, _, _ = _collocate(lat[k], h[k], dt, n1[4], n2[4], n3[4])
        o1, f1 = _imu_rates(n1, lats[0], hs[0], sr, cr)
        o2, f2 = _imu_rates(n2, lats[1], hs[1], sr, cr)
        o3, f3 = _imu_rates(n3, lats[2], hs[2], sr, cr)
        for i in range(3):
            dtheta[k, i] = dt * (W1 * o1[i] + W2 * o2[i] + W3 * o3[i])
            dv[k, i] = dt * (W1 * f1[i] + W2 * f2[i] + W3 * f3[i])
    last = pieces.shape[0] - 1
    psi, theta, _, _, v, _ = _kinematics(pieces, last, pieces[last, _N] * dt)
    v_enu[n, 0], v_enu[n, 1], v_enu[n, 2] = v
    q_bn[n, 0], q_bn[n, 1], q_bn[n, 2], q_bn[n, 3] = _quat_bn(psi, theta, roll)


# --------------------------------------------------------------------------------------------
# Planning: segments -> pieces


def _piece(n, psi, psi_rate, theta, theta_rate, speed, accel):
    return np.array([n, psi, psi_rate, theta, theta_rate, speed, accel], float)


def _end_of(piece, dt):
    """Heading, pitch and speed at the end of a piece (same arithmetic as the kernels)."""
    tau = piece[_N] * dt
    return (piece[_PSI] + piece[_PSI_RATE] * tau, piece[_THETA] + piece[_THETA_RATE] * tau,
            piece[_SPEED] + piece[_ACCEL] * tau)


def _intervals(duration, dt):
    """Whole IMU intervals (>= 1) closest to a positive duration (s)."""
    return max(1, int(round(duration / dt)))


def _propagate(pieces, dt, lat, lon, h):
    """Position (lat, lon, h) after flying ``pieces`` from (lat, lon, h)."""
    if not pieces:
        return lat, lon, h
    table = np.array(pieces)
    n = int(table[:, _N].sum())
    out = [np.empty(n + 1) for _ in range(3)]
    _integrate_positions(table, dt, lat, lon, h, *out)
    return out[0][-1], out[1][-1], out[2][-1]


def _ramp_mean_sin(a, b):
    """Mean of sin(theta) while theta ramps linearly from a to b."""
    if abs(b - a) < 1e-9:
        return np.sin(0.5 * (a + b))
    return (np.cos(a) - np.cos(b)) / (b - a)


def _depth_pieces(seg, psi, theta, speed, height, dt, source, key):
    """Pitch up/down ramp, hold and ramp back to level so the height changes exactly."""
    dh = seg.to_height_m - height
    if dh == 0.0:
        return []
    if not 0.0 < seg.vertical_rate_m_s < speed:
        raise ScenarioError(source, f"{key}.vertical_rate_m_s",
                            f"{seg.vertical_rate_m_s!r} must be below the speed at the segment's "
                            f"start ({speed:.6g} m/s): the pitch is the flight-path angle")
    nominal = np.copysign(np.arcsin(seg.vertical_rate_m_s / speed), dh)
    n_in = _intervals(abs(nominal - theta) / PITCH_RATE, dt)
    n_out = _intervals(abs(nominal) / PITCH_RATE, dt)
    t_in, t_out = n_in * dt, n_out * dt

    def height_change(hold_pitch, t_hold):
        return speed * (t_in * _ramp_mean_sin(theta, hold_pitch) + t_hold * np.sin(hold_pitch)
                        + t_out * _ramp_mean_sin(hold_pitch, 0.0))

    n_hold = max(0, int(round((dh - height_change(nominal, 0.0)) / (speed * np.sin(nominal)) / dt)))
    t_hold = n_hold * dt
    bound = 0.5 * np.pi - 1e-3
    lo, hi = height_change(-bound, t_hold) - dh, height_change(bound, t_hold) - dh
    if lo * hi > 0.0:
        raise ScenarioError(source, f"{key}.to_height_m",
                            f"height change {dh:.6g} m cannot be flown from pitch {np.rad2deg(theta):.6g} deg")
    from scipy.optimize import brentq  # here: not imported with the module, which estimators load

    hold = brentq(lambda x: height_change(x, t_hold) - dh, -bound, bound, xtol=1e-15, rtol=1e-15)
    pieces = [_piece(n_in, psi, 0.0, theta, (hold - theta) / t_in, speed, 0.0)]
    if n_hold:
        pieces.append(_piece(n_hold, psi, 0.0, hold, 0.0, speed, 0.0))
    pieces.append(_piece(n_out, psi, 0.0, hold, -hold / t_out, speed, 0.0))
    return pieces


def _waypoint_pieces(seg, psi, theta, speed, position, dt, source, key):
    """Turn onto the rhumb line from the turn's end point, then fly it to the waypoint."""
    lat, lon, h = position
    target = np.deg2rad(seg.lat_deg), np.deg2rad(seg.lon_deg)
    ground_speed = speed * np.cos(theta)
    if not ground_speed > 0.0:
        raise ScenarioError(source, key, "a waypoint leg needs a positive horizontal speed at its start")
    rate = np.deg2rad(seg.turn_rate_deg_s if seg.turn_rate_deg_s is not None else WAYPOINT_TURN_RATE_DEG_S)
    bearing, distance = earth.rhumb_line(lat, lon, *target, h)
    if distance < ground_speed * dt:
        return []
    first_bearing = bearing
    first_turn = earth.wrap_pi(bearing - psi)  # the short way; kept through the iteration
    pieces = []
    for iteration in range(30):
        turn = first_turn + earth.wrap_pi(bearing - first_bearing)
        if iteration < 10:  # then freeze the duration, so that rounding cannot oscillate
            n_turn = int(round(abs(turn) / rate / dt))
        pieces = [_piece(n_turn, psi, turn / (n_turn * dt), theta, 0.0, speed, 0.0)] if n_turn else []
        end = _propagate(pieces, dt, lat, lon, h)
        new_bearing, distance = earth.rhumb_line(end[0], end[1], *target, end[2])
        converged = abs(earth.wrap_pi(new_bearing - bearing)) < 1e-13
        bearing = new_bearing
        if converged:
            break
    else:
        raise ScenarioError(source, key, "the waypoint is too close to turn onto its bearing at "
                                         f"{np.rad2deg(rate):.6g} deg/s")
    if n_turn:
        bearing = _end_of(pieces[0], dt)[0]
    pieces.append(_piece(_intervals(distance / ground_speed, dt), bearing, 0.0, theta, 0.0, speed, 0.0))
    return pieces


def _segment_pieces(seg, state, position_at, dt, source, key):
    """Pieces of one segment from kinematic state (heading, pitch, speed)."""
    psi, theta, speed = state
    if seg.kind == "cruise":
        return [_piece(_intervals(seg.duration_s, dt), psi, 0.0, theta, 0.0, speed, 0.0)]
    if seg.kind == "accelerate":
        ds = seg.to_speed_m_s - speed
        if ds == 0.0:
            return []
        n = _intervals(abs(ds) / seg.accel_m_s2, dt)
        return [_piece(n, psi, 0.0, theta, 0.0, speed, ds / (n * dt))]
    if seg.kind == "turn":
        rate = np.deg2rad(seg.rate_deg_s)
        if seg.duration_s is not None:
            return [_piece(_intervals(seg.duration_s, dt), psi, rate, theta, 0.0, speed, 0.0)]
        turn = np.sign(rate) * np.mod(np.sign(rate) * (np.deg2rad(seg.to_heading_deg) - psi), 2.0 * np.pi)
        if turn == 0.0:
            return []
        n = _intervals(turn / rate, dt)
        return [_piece(n, psi, turn / (n * dt), theta, 0.0, speed, 0.0)]
    if seg.kind == "depth":
        return _depth_pieces(seg, psi, theta, speed, position_at()[2], dt, source, key)
    if seg.kind == "waypoint":
        return _waypoint_pieces(seg, psi, theta, speed, position_at(), dt, source, key)
    raise ScenarioError(source, f"{key}.kind", f"unknown segment kind {seg.kind!r}")


def plan_motion(initial, segments, duration_s, imu_rate_hz, source="<segments>"):
    """Turn an initial state and motion segments into a :class:`MotionPlan`.

    Parameters
    ----------
    initial : gravnav_fg.scenario.InitialState
    segments : sequence of gravnav_fg.scenario.Segment
    duration_s : float
        Scenario length (s), rounded to whole IMU intervals.
    imu_rate_hz : float
        IMU rate (Hz); every piece lasts a whole number of IMU intervals.
    source : str
        File name for error messages.

    Raises
    ------
    ScenarioError
        If a segment cannot be flown (names ``segment[i].key``).
    """
    dt = 1.0 / imu_rate_hz
    n_total = int(round(duration_s * imu_rate_hz))
    if n_total < 1:
        raise ScenarioError(source, "scenario.duration_s", f"{duration_s!r} s is shorter than one IMU interval")
    lat0, lon0 = np.deg2rad(initial.lat_deg), np.deg2rad(initial.lon_deg)
    state = (np.deg2rad(initial.heading_deg), np.deg2rad(initial.pitch_deg), float(initial.speed_m_s))
    pieces, ends = [], []
    known = [0, (lat0, lon0, float(initial.height_m))]  # pieces flown so far, position after them

    def position_at():
        known[1] = _propagate(pieces[known[0]:], dt, *known[1])
        known[0] = len(pieces)
        return known[1]

    k = 0
    for i, seg in enumerate(segments):
        if k < n_total:
            for piece in _segment_pieces(seg, state, position_at, dt, source, f"segment[{i}]"):
                piece[_N] = min(piece[_N], n_total - k)
                pieces.append(piece)
                k += int(piece[_N])
                state = _end_of(piece, dt)
                if k == n_total:
                    break
        ends.append(k)
    if k < n_total:
        pieces.append(_piece(n_total - k, state[0], 0.0, state[1], 0.0, state[2], 0.0))
    return MotionPlan(pieces=np.array(pieces), segment_end=np.array(ends, int), lat0=lat0, lon0=lon0,
                      h0=float(initial.height_m), roll=np.deg2rad(initial.roll_deg),
                      imu_rate_hz=float(imu_rate_hz))


# --------------------------------------------------------------------------------------------
# Truth


def truth_from_plan(plan):
    """Integrate a :class:`MotionPlan` into the :class:`Truth` at the IMU rate."""
    n = plan.n_intervals
    dt = 1.0 / plan.imu_rate_hz
    lat, lon, h = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    _integrate_positions(plan.pieces, dt, plan.lat0, plan.lon0, plan.h0, lat, lon, h)
    starts = np.concatenate([[0], np.cumsum(plan.pieces[:, _N])[:-1]]).astype(np.int64)
    v_enu, q_bn = np.empty((n + 1, 3)), np.empty((n + 1, 4))
    dtheta, dv = np.empty((n, 3)), np.empty((n, 3))
    _imu_and_attitude(plan.pieces, starts, dt, plan.roll, lat, h, v_enu, q_bn, dtheta, dv)
    return Truth(t=np.arange(n + 1) / plan.imu_rate_hz, lat=lat, lon=lon, h=h, v_enu=v_enu, q_bn=q_bn,
                 dtheta=dtheta, dv=dv, imu_rate_hz=plan.imu_rate_hz, segment_end=plan.segment_end)


def generate_truth(scenario):
    """Truth trajectory and ideal IMU increments of a :class:`gravnav_fg.scenario.Scenario`."""
    plan = plan_motion(scenario.initial, scenario.segments, scenario.duration_s, scenario.imu.rate_hz,
                       source=scenario.source)
    return truth_from_plan(plan)
