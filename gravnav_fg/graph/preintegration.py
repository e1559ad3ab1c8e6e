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
``integrateMeasurement`` wants rates held constant over the sample, so we pass dtheta/dt and
dv'/dt with the rotation-compensated velocity increment dv' = dv + 1/2 dtheta x dv (Savage
1998, "Strapdown inertial navigation integration algorithm design, part 2", Eq. (17): the
first-order effect of the body turning during the sample, which constant-rate integration in
the sample's start frame would miss). What remains is the sculling/coning content of
non-constant rates within one 10 ms sample (second order in the sample length); the size of
every approximation is measured in ``tests/unit/test_graph_preintegration.py``.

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

from .. import earth
from ..attitude import dcm_from_quat, quat_from_dcm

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


def compensated_rates(dtheta, dv, dt):
    """IMU increments -> the constant rates GTSAM integrates per sample.

    Returns (omega, acc), arrays like ``dtheta``: dtheta/dt and (dv + 1/2 dtheta x dv)/dt
    (rotation compensation, see the module docstring). ``dt`` is a scalar or per-sample array.
    """
    dtheta = np.asarray(dtheta, float)
    dv = np.asarray(dv, float)
    dt = np.asarray(dt, float)[..., None] if np.ndim(dt) else float(dt)
    return dtheta / dt, (dv + 0.5 * np.cross(dtheta, dv)) / dt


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
