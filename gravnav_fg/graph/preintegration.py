"""Rotating-Earth IMU preintegration for GTSAM in an Earth-fixed (ECEF) navigation frame.

Formulation
-----------
The graph's navigation frame is ECEF. GTSAM's preintegration assumes one Cartesian frame that
rotates at a constant rate with respect to inertial space; ECEF is exactly that, with the
Earth rate omega_ie^e = [0, 0, OMEGA_IE] given as ``omegaCoriolis``. GTSAM 4.3 then models the
attitude, Coriolis and centrifugal terms of the ECEF navigation equations

    dC_b^e/dt = C_b^e [omega_ib^b x] - [omega_ie^e x] C_b^e
    dv^e/dt   = C_b^e f^b + G^e(r^e) - 2 omega_ie^e x v^e - omega_ie^e x (omega_ie^e x r^e)

(Groves 2013, Eqs. (5.27)-(5.29)), so ``n_gravity`` must be the mass attraction G^e
(:func:`gravnav_fg.earth.gravitation_ecef`), not plumb-line gravity. G^e varies along the track
and GTSAM holds it constant per factor: each keyframe interval gets a fresh parameter object
(GTSAM shares parameters by reference) whose ``n_gravity`` is G^e at the interval's (predicted)
midpoint.

State conventions: a GTSAM NavState / (Pose3, velocity) pair holds R = C_b^e = C_n^e C_b^n,
t = r^e and v^e = C_n^e v^n, with C_n^e from :func:`gravnav_fg.earth.enu_to_ecef_matrix`.

Feeding increments
------------------
The stream holds increments dtheta = int omega_ib^b dt and dv = int f^b dt per IMU sample.
``integrateMeasurement`` takes rates held constant over a step and integrates the rotation to
first order in its tangent space, theta <- theta + J_r(theta)^-1 omega T (GTSAM's tangent
preintegration), which departs from the composed rotation where the rotation does not keep
its axis (coning, as in a rolling and pitching hull: 0.04 deg/h for a 5-deg cone every 10 s
fed at 100 Hz). :func:`step_rates` therefore feeds steps of ``n`` samples, each composed
exactly in its start frame (rotation C = Exp(dtheta_1) ... Exp(dtheta_n), velocity increment
sum_j C_j dv'_j with the rotation-compensated dv' = dv + 1/2 dtheta x dv of Savage 1998,
"Strapdown inertial navigation integration algorithm design, part 2", Eq. (17)), with the
rate omega = J_r(theta_k) (theta_k+1 - theta_k) / T that makes GTSAM's first-order update land
on the exactly composed rotation theta_k+1 = Log(Exp(theta_k) C) (plus the gyro bias GTSAM
subtracts). The preintegrated rotation and velocity are then those of the composed samples
for any step length; within a step the position is integrated at constant acceleration (in
a 2-deg/s turn 0.1-s steps add up to 0.3 mm a minute to the 0.1 mm of single samples). The
sizes of these approximations are measured in ``tests/unit/test_graph_preintegration.py``.
An interval must turn by less than pi (the rotation vector's range).

The gravitation gradient
------------------------
Holding G^e constant per factor leaves its dependence on position out of the factor's
Jacobian: the linearized graph lacks the horizontal gradient dG^e/dr ~ -g/R that makes
horizontal errors oscillate with the Schuler period (84 min) instead of growing without
bound. The estimators' Gauss-Newton loops re-set G^e at every iteration, so their estimates
converge to the right solution; :func:`with_gravitation_gradient` puts the gradient into the
Jacobian itself, for the bound that must be the information of the full model
(:mod:`gravnav_fg.graph.bound`; a Python callback per factor, too slow for the estimators).
"""

import gtsam
import numpy as np
from numba import njit

from .. import earth
from ..attitude import (cross_single, dcm_from_quat, quat_from_dcm, quat_from_rotvec_single, quat_multiply_single,
                        quat_normalize_single, quat_rotate_single, rotvec_from_quat_single)

#: Earth rate in ECEF (rad/s), GTSAM's ``omegaCoriolis`` for the ECEF navigation frame.
OMEGA_IE_ECEF = np.array([0.0, 0.0, earth.OMEGA_IE])


def navstate_from_geodetic(lat, lon, h, v_enu, q_bn):
    """ENU navigation state -> ``gtsam.NavState`` in ECEF (R = C_n^e C_b^n, r^e, v^e)."""
    c_ne = earth.enu_to_ecef_matrix(lat, lon)
    rot = gtsam.Rot3(c_ne @ dcm_from_quat(q_bn))
    r_e = np.array(earth.geodetic_to_ecef(lat, lon, h), float)
    return gtsam.NavState(rot, r_e, c_ne @ np.asarray(v_enu, float))


def geodetic_from_ecef(r_e, v_e, c_be):
    """ECEF position, velocity and C_b^e -> (lat, lon, h, v_enu (3,), q_bn (4,)).

    Vectorized: ``r_e`` and ``v_e`` (..., 3), ``c_be`` (..., 3, 3).
    """
    r_e = np.asarray(r_e, float)
    lat, lon, h = earth.ecef_to_geodetic(r_e[..., 0], r_e[..., 1], r_e[..., 2])
    c_ne = earth.enu_to_ecef_matrix(lat, lon)
    v_enu = np.einsum("...ji,...j->...i", c_ne, np.asarray(v_e, float))
    c_bn = np.einsum("...ji,...jk->...ik", c_ne, np.asarray(c_be, float))
    return lat[()], lon[()], h[()], v_enu, quat_from_dcm(c_bn)


def geodetic_from_navstate(state):
    """``gtsam.NavState`` in ECEF -> (lat, lon, h, v_enu (3,), q_bn (4,))."""
    return geodetic_from_ecef(state.position(), state.velocity(), state.attitude().matrix())


def gravitation_at(r_e):
    """Gravitation (mass attraction) vector G^e (m/s^2) at ECEF point ``r_e``."""
    lat, lon, h = earth.ecef_to_geodetic(*r_e)
    return earth.gravitation_ecef(float(lat), float(lon), float(h))


def interval_params(imu, gravitation):
    """A fresh ``PreintegrationCombinedParams`` for one keyframe interval.

    Parameters
    ----------
    imu : gravnav_fg.noise.ImuNoise
        Noise densities.
    gravitation : array_like (3,)
        G^e at the interval's midpoint (m/s^2), see :func:`midpoint_gravitation`.
    """
    params = gtsam.PreintegrationCombinedParams(np.asarray(gravitation, float))
    params.setOmegaCoriolis(OMEGA_IE_ECEF)
    eye = np.eye(3)
    params.setGyroscopeCovariance(imu.gyro_psd * eye)
    params.setAccelerometerCovariance(imu.accel_psd * eye)
    params.setIntegrationCovariance(imu.integration_psd * eye)
    params.setBiasOmegaCovariance(imu.gyro_bias_rw_psd * eye)
    params.setBiasAccCovariance(imu.accel_bias_rw_psd * eye)
    return params


@njit(cache=True)
def _right_jacobian_times(theta, v):
    """J_r(theta) v, J_r the right Jacobian of SO(3)'s exponential (GTSAM's
    ``Rot3.ExpmapDerivative``): v - (1 - cos a) / a^2 theta x v + (a - sin a) / a^3 theta x (theta x v)."""
    angle2 = theta[0] * theta[0] + theta[1] * theta[1] + theta[2] * theta[2]
    if angle2 < 1e-12:
        c1, c2 = 0.5 - angle2 / 24.0, 1.0 / 6.0 - angle2 / 120.0
    else:
        angle = np.sqrt(angle2)
        c1, c2 = (1.0 - np.cos(angle)) / angle2, (angle - np.sin(angle)) / (angle2 * angle)
    tv = cross_single(theta, v)
    ttv = cross_single(theta, tv)
    return (v[0] - c1 * tv[0] + c2 * ttv[0], v[1] - c1 * tv[1] + c2 * ttv[1], v[2] - c1 * tv[2] + c2 * ttv[2])


@njit(cache=True)
def _step_rates(dtheta, dv, n, dt, gyro_bias, accel_bias):
    m = dtheta.shape[0]
    steps = (m + n - 1) // n
    omega, acc, span = np.empty((steps, 3)), np.empty((steps, 3)), np.empty(steps)
    total, theta = (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    bg, ba = (gyro_bias[0] * dt, gyro_bias[1] * dt, gyro_bias[2] * dt), (accel_bias[0] * dt, accel_bias[1] * dt,
                                                                          accel_bias[2] * dt)
    for i in range(steps):
        q, sum_dv = (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        lo, hi = i * n, min(m, (i + 1) * n)
        for j in range(lo, hi):
            a = (dtheta[j, 0] - bg[0], dtheta[j, 1] - bg[1], dtheta[j, 2] - bg[2])
            u = (dv[j, 0] - ba[0], dv[j, 1] - ba[1], dv[j, 2] - ba[2])
            au = cross_single(a, u)
            rotated = quat_rotate_single(q, (u[0] + 0.5 * au[0], u[1] + 0.5 * au[1], u[2] + 0.5 * au[2]))
            sum_dv = (sum_dv[0] + rotated[0], sum_dv[1] + rotated[1], sum_dv[2] + rotated[2])
            q = quat_multiply_single(q, quat_from_rotvec_single(a))
        span[i] = (hi - lo) * dt
        total = quat_normalize_single(quat_multiply_single(total, q))
        theta_next = rotvec_from_quat_single(total)
        rate = _right_jacobian_times(theta, (theta_next[0] - theta[0], theta_next[1] - theta[1],
                                             theta_next[2] - theta[2]))
        for r in range(3):
            omega[i, r] = rate[r] / span[i] + gyro_bias[r]
            acc[i, r] = sum_dv[r] / span[i] + accel_bias[r]
        theta = theta_next
    return omega, acc, span


def step_rates(dtheta, dv, dt, n=1, bias=None):
    """IMU increments (N, 3) of period ``dt`` -> the constant rates GTSAM integrates, one step
    per ``n`` samples (the last step may be shorter; see the module docstring).

    The steps compose the increments less ``bias`` (the preintegration's linearization point)
    and the rates carry it back, since GTSAM subtracts it: the preintegrated rotation and
    velocity are those of the bias-corrected samples composed exactly.

    Parameters
    ----------
    dtheta, dv : array_like (N, 3)
        Angle (rad) and velocity (m/s) increments, body frame.
    dt : float
        IMU period, s.
    n : int
        Samples per step.
    bias : gtsam.imuBias.ConstantBias, optional
        Default zero.

    Returns
    -------
    omega, acc : ndarray (S, 3)
        Rates (rad/s) and specific forces (m/s^2), constant over each step.
    span : ndarray (S,)
        The steps' lengths, s.
    """
    bias = bias or gtsam.imuBias.ConstantBias()
    return _step_rates(np.ascontiguousarray(dtheta, float), np.ascontiguousarray(dv, float), int(n), float(dt),
                       np.asarray(bias.gyroscope(), float), np.asarray(bias.accelerometer(), float))


def preintegrate_increments(params, dtheta, dv, dt, n=1, bias=None):
    """Preintegrate IMU increments in steps of ``n`` samples (:func:`step_rates`), linearized
    at ``bias`` (a ``gtsam.imuBias.ConstantBias``, default zero). Returns a
    ``gtsam.PreintegratedCombinedMeasurements``."""
    return preintegrate(params, *step_rates(dtheta, dv, dt, n, bias), bias)


def preintegrate(params, omega, acc, dt, bias=None):
    """Preintegrate samples with constant rates ``omega``, ``acc`` (N, 3) over ``dt`` (N,).

    ``bias`` is the ``gtsam.imuBias.ConstantBias`` of the linearization (default zero).
    Returns a ``gtsam.PreintegratedCombinedMeasurements``.
    """
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias or gtsam.imuBias.ConstantBias())
    for a, w, d in zip(acc, omega, dt):
        pim.integrateMeasurement(a, w, d)
    return pim


def midpoint_gravitation(r_start, r_end, height=None):
    """G^e at the midpoint of the straight ECEF chord between two positions.

    With ``height`` (m; e.g. the depth sensor's reading at the midpoint time) G^e is evaluated
    at the midpoint's latitude and longitude but at that height. This breaks the feedback of
    the predicted height into gravitation, the cause of the unstable vertical channel of free
    inertial navigation (errors e-fold every sqrt(R / 2 g) ~ 570 s).
    """
    lat, lon, h = earth.ecef_to_geodetic(*(0.5 * (np.asarray(r_start, float) + np.asarray(r_end, float))))
    h = h if height is None else height
    return earth.gravitation_ecef(float(lat), float(lon), float(h))


def gravitation_gradient(r_start, r_end, height=None, step_m=1.0):
    """dG^e/dr^e (1/s^2) of :func:`midpoint_gravitation` with respect to each chord end.

    Central differences with ``step_m``; G^e is smooth on the scale of kilometres, so the
    truncation error is ~(step / R)^2 relative. Returns (d/dr_start, d/dr_end), each (3, 3).
    """
    ends = [np.asarray(r_start, float), np.asarray(r_end, float)]
    grads = []
    for which in range(2):
        columns = []
        for step in np.eye(3) * step_m:
            up, down = list(ends), list(ends)
            up[which], down[which] = ends[which] + step, ends[which] - step
            columns.append((midpoint_gravitation(*up, height) - midpoint_gravitation(*down, height)) / (2 * step_m))
        grads.append(np.column_stack(columns))
    return tuple(grads)


def with_gravitation_gradient(factor, params, height=None, step_m_s2=1e-4):
    """A CombinedImuFactor whose Jacobian includes the gravitation gradient (a CustomFactor).

    The error is the factor's own whitened error, with G^e at the midpoint of the current
    positions (re-set in ``params``, the object the factor was preintegrated with). The
    Jacobian is the factor's own plus, in the translation columns of both poses, the chain
    d(error)/dG^e dG^e/dr^e dr^e/dt with dr^e/dt = R (Pose3 retracts the translation in body
    axes); d(error)/dG^e by central differences of ``step_m_s2`` (the error is affine in G^e).

    Parameters
    ----------
    factor : gtsam.CombinedImuFactor
        Keys X(k), V(k), X(k+1), V(k+1), B(k), B(k+1).
    params : gtsam.PreintegrationCombinedParams
        The parameters ``factor`` shares by reference.
    height : float, optional
        The height G^e is evaluated at (see :func:`midpoint_gravitation`).
    """
    keys = factor.keys()
    columns = np.cumsum([6, 3, 6, 3, 6])

    def error(_, values, jacobians):
        pose_i, pose_j = values.atPose3(keys[0]), values.atPose3(keys[2])
        params.n_gravity = midpoint_gravitation(pose_i.translation(), pose_j.translation(), height)
        whitened = factor.whitenedError(values)
        if jacobians is None:
            return whitened
        blocks = np.split(factor.linearize(values).jacobian()[0], columns, axis=1)
        g = np.array(params.n_gravity)
        d_error_d_g = []
        for step in np.eye(3) * step_m_s2:
            params.n_gravity = g + step
            up = factor.whitenedError(values)
            params.n_gravity = g - step
            d_error_d_g.append((up - factor.whitenedError(values)) / (2 * step_m_s2))
        params.n_gravity = g
        d_error_d_g = np.column_stack(d_error_d_g)
        grads = gravitation_gradient(pose_i.translation(), pose_j.translation(), height)
        for block, grad, pose in zip((blocks[0], blocks[2]), grads, (pose_i, pose_j)):
            block[:, 3:6] += d_error_d_g @ grad @ pose.rotation().matrix()
        for k, block in enumerate(blocks):
            jacobians[k] = block
        return whitened

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(factor.dim()), keys, error)


def predict_interval(state, params, pim, bias=None, height=None, iterations=0):
    """Predict a keyframe interval, placing G^e at the interval's predicted midpoint.

    The midpoint is first guessed as r + v T / 2 (T = the interval's length; its error is the
    vehicle's acceleration times T^2 / 8, a few mm, which moves G^e by ~1e-8 m/s^2). Each of
    ``iterations`` refinements sets G^e at the midpoint of the start and the predicted end.
    G^e is evaluated by :func:`midpoint_gravitation` (with ``height`` if given) and stored in
    ``params.n_gravity``; ``params`` must be the object ``pim`` was made with (GTSAM shares
    it by reference), so a factor built from ``pim`` uses the same gravitation.

    Returns the predicted ``gtsam.NavState``.
    """
    bias = bias or gtsam.imuBias.ConstantBias()
    r_start = state.position()
    params.n_gravity = midpoint_gravitation(r_start, r_start + state.velocity() * pim.deltaTij(), height)
    end = pim.predict(state, bias)
    for _ in range(iterations):
        params.n_gravity = midpoint_gravitation(r_start, end.position(), height)
        end = pim.predict(state, bias)
    return end
