"""Measurement factors of the graph: ENU and body-frame log, depth, the gravity-map factor and a
position fix.

Every keyframe has a ``gtsam.Pose3`` (R = C_b^e, t = r^e in ECEF) and a velocity
``gtsam.Vector3`` v^e (ECEF); see :mod:`gravnav_fg.graph.preintegration`. The measurement
models are those of :mod:`gravnav_fg.measurements` (the EKF uses the same functions). Their
Jacobians with respect to the navigation quantities (v_E, v_N, phi, lambda, h, ...) are chained
with :func:`geodetic_jacobian`, the Jacobian of those quantities with respect to the keyframe's
tangent: Pose3 [rotation, translation] in the body frame (retract t -> t + R dt) and the
additive velocity.

Each model is a pure function ``(pose, v_e, reading, ...) -> (error, [J_pose, J_vel])``
(``*_error``; the gravity factor optionally also takes the map-error state, a 1-vector)
wrapped into a ``gtsam.CustomFactor`` (``*_factor``). Python custom factors are slow inside
GTSAM's solvers on large graphs (one Python call per factor and iteration); :func:`freeze` turns any factor into
a native ``gtsam.LinearContainerFactor`` linearized at given values, to be re-made by the
caller when the estimate moves.
"""

import gtsam
import numpy as np
from numba import njit

from .. import earth, measurements
from ..attitude import quat_from_dcm

def geodetic_jacobian(pose, v_e):
    """Navigation quantities of a keyframe and their Jacobian with respect to its tangent.

    Parameters
    ----------
    pose : gtsam.Pose3
        C_b^e and r^e.
    v_e : array_like (3,)
        ECEF velocity, m/s.

    Returns
    -------
    q : ndarray (6,)
        (v_E, v_N, v_U, phi, lambda, h).
    jac : ndarray (6, 9)
        d q / d [pose tangent (rot 3, trans 3), velocity (3)].

    Notes
    -----
    d phi / d r = e_N^T / (R_M + h), d lambda / d r = e_E^T / ((R_N + h) cos phi),
    d h / d r = e_U^T (Groves 2013, Eq. (2.119) inverted); v^n = C_e^n(phi, lambda) v^e adds
    the terms of the ENU axes turning with position: d e_N/d phi = -e_U,
    d e_N/d lambda = -sin(phi) e_E, d e_E/d lambda = sin(phi) e_N - cos(phi) e_U,
    d e_U/d phi = e_N, d e_U/d lambda = cos(phi) e_E. A numba kernel (a few microseconds:
    every measurement factor calls it at each linearization).
    """
    return _geodetic_jacobian(np.asarray(pose.translation(), float), np.asarray(pose.rotation().matrix(), float),
                              np.asarray(v_e, float))


@njit(cache=True)
def _geodetic_jacobian(r_e, rot, v_e):
    lat, lon, h = earth.ecef_to_geodetic_single(r_e[0], r_e[1], r_e[2])
    c_ne = earth.enu_to_ecef_single(lat, lon)          # columns e_E, e_N, e_U
    v_enu = np.zeros(3)
    for j in range(3):
        for i in range(3):
            v_enu[j] += c_ne[i, j] * v_e[i]
    r_m, r_n = earth.radii(lat)
    sl, cl = np.sin(lat), np.cos(lat)
    jac_r = np.empty((6, 3))
    for i in range(3):
        d_lat = c_ne[i, 1] / (r_m + h)
        d_lon = c_ne[i, 0] / ((r_n + h) * cl)
        jac_r[0, i] = (sl * v_enu[1] - cl * v_enu[2]) * d_lon
        jac_r[1, i] = -v_enu[2] * d_lat - sl * v_enu[0] * d_lon
        jac_r[2, i] = v_enu[1] * d_lat + cl * v_enu[0] * d_lon
        jac_r[3, i] = d_lat
        jac_r[4, i] = d_lon
        jac_r[5, i] = c_ne[i, 2]
    jac = np.zeros((6, 9))
    for a in range(6):
        for b in range(3):
            jac[a, 3 + b] = jac_r[a, 0] * rot[0, b] + jac_r[a, 1] * rot[1, b] + jac_r[a, 2] * rot[2, b]
    for a in range(3):
        for b in range(3):
            jac[a, 6 + b] = c_ne[b, a]
    q = np.array([v_enu[0], v_enu[1], v_enu[2], lat, lon, h])
    return q, jac


def _split(jac):
    """(m, 9) -> [J_pose (m, 6), J_vel (m, 3)]."""
    return [np.ascontiguousarray(jac[:, :6]), np.ascontiguousarray(jac[:, 6:])]


def log_enu_error(pose, v_e, v_log):
    """ENU log error [v_E, v_N] - log, paper Eq. (7), and its tangent Jacobians."""
    q, jac = geodetic_jacobian(pose, v_e)
    return measurements.log_residual_enu(q[:3], v_log), _split(jac[:2])


def log_body_error(pose, v_e, v_log):
    """Body-frame log error (lateral x, forward y body velocity minus the log) and Jacobians.

    Uses :func:`gravnav_fg.measurements.log_residual_body`; its Jacobian with respect to the
    platform error angle phi maps to the body-frame rotation tangent d by phi = -C_b^n d, and
    its ENU-velocity Jacobian through v^n = C_e^n v^e. The body velocity C_e^b v^e does not
    depend on position (both C_b^n and v^n turn with the ENU axes), so J_pose's translation
    block is zero.
    """
    v_e = np.asarray(v_e, float)
    lat, lon, _ = (float(x) for x in earth.ecef_to_geodetic(*pose.translation()))
    c_ne = earth.enu_to_ecef_matrix(lat, lon)
    c_bn = c_ne.T @ pose.rotation().matrix()
    z, jac_v, jac_phi = measurements.log_residual_body(quat_from_dcm(c_bn), c_ne.T @ v_e, v_log)
    jac = np.zeros((2, 9))
    jac[:, :3] = -jac_phi @ c_bn
    jac[:, 6:] = jac_v @ c_ne.T
    return z, _split(jac)


def depth_error(pose, v_e, h_meas):
    """Depth error h - h_measured (m) and its tangent Jacobians."""
    q, jac = geodetic_jacobian(pose, v_e)
    return np.atleast_1d(measurements.depth_residual(q[5], h_meas)), _split(jac[5:6])


def gravity_terms(map_db, pose, v_e, g_meas, model=measurements.GravityModel()):
    """Z_g at a keyframe and its Jacobians in navigation and tangent coordinates.

    Returns
    -------
    z : float
        Z_g, paper Eq. (3) (m/s^2); NaN outside the map.
    jac4 : ndarray (4,)
        d Z_g / d(v_E, v_N, phi, lambda), the EKF's H_g entries, Eq. (5)
        (:func:`gravnav_fg.measurements.gravity_residual`).
    dz_dh : float
        d Z_g / d h (:func:`gravnav_fg.measurements.gravity_residual_dh`).
    jac : ndarray (1, 9)
        d Z_g / d [pose tangent, velocity] = [jac4, dz_dh] chained with
        :func:`geodetic_jacobian`.
    inside : bool
    """
    q, jac_q = geodetic_jacobian(pose, v_e)
    v_east, v_north, _, lat, lon, h = q
    z, jac4, inside = measurements.gravity_residual(map_db, lat, lon, h, v_east, v_north, g_meas, model)
    dz_dh = measurements.gravity_residual_dh(lat, h, v_east, v_north)
    jac4 = np.asarray(jac4, float)
    row = np.array([jac4[0], jac4[1], 0.0, jac4[2], jac4[3], dz_dh])
    return float(z), jac4, float(dz_dh), (row @ jac_q)[None, :], bool(inside)


def gravity_error(map_db, pose, v_e, g_meas, model=measurements.GravityModel()):
    """Gravity-map error Z_g (1,) and tangent Jacobians; zero error and Jacobian outside the
    map (the factor is then inactive)."""
    z, _, _, jac, inside = gravity_terms(map_db, pose, v_e, g_meas, model)
    if not inside:
        return np.zeros(1), _split(np.zeros((1, 9)))
    return np.array([z]), _split(jac)


def _custom(noise_model, keys, error_fn):
    """Wrap ``error_fn(pose, v_e, *vectors) -> (error, [J_pose, J_vel, ...])`` into a
    gtsam.CustomFactor on ``keys`` (a Pose3 key, then vector keys). The factor keeps its last
    evaluation: GTSAM's solvers evaluate a factor at the same values more than once (the error
    after the linearization, the linearization at the step taken)."""
    last = {}

    def callback(this, values, jacobians):
        keys = this.keys()
        pose, vectors = values.atPose3(keys[0]), [values.atVector(key) for key in keys[1:]]
        point = (pose.matrix().tobytes(), *(v.tobytes() for v in vectors))
        if last.get("point") != point:
            last["point"], last["value"] = point, error_fn(pose, *vectors)
        err, jac = last["value"]
        if jacobians is not None:
            for i, block in enumerate(jac):
                jacobians[i] = block
        return err

    return gtsam.CustomFactor(noise_model, list(keys), callback)


#: Robust kernels and their default thresholds in sigmas (95 % efficiency for Gaussian data;
#: Zhang, Z. (1997), Parameter estimation techniques, *Image Vis. Comput.* 15(1), 59-76).
ROBUST_KERNELS = {"huber": 1.345, "cauchy": 2.3849}


def noise_model(dim, sigma, robust="none", robust_k=None):
    """Isotropic Gaussian noise of ``dim`` components with ``sigma``, optionally wrapped in a
    robust kernel (``"huber"`` or ``"cauchy"``, threshold ``robust_k`` in sigmas; default from
    :data:`ROBUST_KERNELS`)."""
    base = gtsam.noiseModel.Isotropic.Sigma(dim, sigma)
    if robust == "none":
        return base
    k = ROBUST_KERNELS[robust] if robust_k is None else robust_k
    kernel = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}[robust]
    return gtsam.noiseModel.Robust.Create(kernel.Create(k), base)


def log_enu_factor(pose_key, vel_key, v_log, noise):
    """ENU log factor (paper's log model, Eqs. (6)-(7)); ``noise`` a 2-D noise model (m/s)."""
    v_log = np.array(v_log, float)
    return _custom(noise, [pose_key, vel_key], lambda pose, v: log_enu_error(pose, v, v_log))


def log_body_factor(pose_key, vel_key, v_log, noise):
    """Body-frame (lateral, forward) log factor; ``noise`` a 2-D noise model (m/s)."""
    v_log = np.array(v_log, float)
    return _custom(noise, [pose_key, vel_key], lambda pose, v: log_body_error(pose, v, v_log))


def depth_factor(pose_key, vel_key, h_meas, sigma):
    """Depth/height factor; ``sigma`` in m."""
    h_meas = float(h_meas)
    return _custom(gtsam.noiseModel.Isotropic.Sigma(1, sigma), [pose_key, vel_key],
                   lambda pose, v: depth_error(pose, v, h_meas))


def gravity_map_error(map_db, pose, v_e, m, g_meas, model=measurements.GravityModel()):
    """Gravity-map error with the map-error state ``m`` (1-vector, m/s^2;
    :class:`gravnav_fg.measurements.MapErrorModel`): Z_g - m and Jacobians [J_pose, J_vel,
    J_m = -1]; zero error and Jacobians outside the map."""
    z, _, _, jac, inside = gravity_terms(map_db, pose, v_e, g_meas, model)
    if not inside:
        return np.zeros(1), [*_split(np.zeros((1, 9))), np.zeros((1, 1))]
    return np.array([z - float(m[0])]), [*_split(jac), -np.ones((1, 1))]


def gravity_factor(pose_key, vel_key, map_db, g_meas, noise_model, model=measurements.GravityModel(),
                   map_error_key=None):
    """Gravity-map factor: error Z_g of the paper's Eq. (3) at the keyframe's position and
    velocity, Jacobian from the EKF's H_g (Eq. (5)) chained to the tangent; with
    ``map_error_key`` (a 1-vector key), Z_g minus the map-error state."""
    g_meas = float(g_meas)
    if map_error_key is None:
        return _custom(noise_model, [pose_key, vel_key],
                       lambda pose, v: gravity_error(map_db, pose, v, g_meas, model))
    return _custom(noise_model, [pose_key, vel_key, map_error_key],
                   lambda pose, v, m: gravity_map_error(map_db, pose, v, m, g_meas, model))


def gravity_field_error(map_db, pose, v_e, node_errors, lattice, corners, g_meas, model=measurements.GravityModel()):
    """Gravity-map error with the map error read from a field's nodes
    (:mod:`gravnav_fg.gravity.error_field`): Z_g - sum_c w_c(phi, lambda) e_c over the four
    ``corners`` (4, 2) of a lattice cell, e_c the nodes' values (1-vectors, m/s^2), w_c the
    bilinear weights at the keyframe's position (extrapolated if it has left that cell). The
    pose Jacobian adds - sum_c e_c dw_c/d(phi, lambda) to Z_g's; each node's is -w_c. Zero
    error and Jacobians outside the map."""
    z, _, _, jac, inside = gravity_terms(map_db, pose, v_e, g_meas, model)
    if not inside:
        return np.zeros(1), [*_split(np.zeros((1, 9))), *[np.zeros((1, 1))] * len(node_errors)]
    q, jac_q = geodetic_jacobian(pose, v_e)
    weights, d_weights = lattice.bilinear(corners, q[3], q[4])
    values = np.array([float(e[0]) for e in node_errors])
    jac = jac - ((values @ d_weights) @ jac_q[3:5])[None, :]
    return np.array([z - weights @ values]), [*_split(jac), *(np.full((1, 1), -w) for w in weights)]


def gravity_field_factor(pose_key, vel_key, node_keys, lattice, corners, map_db, g_meas, noise_model,
                         model=measurements.GravityModel()):
    """Gravity-map factor reading the map error from the field's nodes ``node_keys`` at the
    cell ``corners`` (:func:`gravity_field_error`)."""
    g_meas, corners = float(g_meas), np.asarray(corners)
    return _custom(noise_model, [pose_key, vel_key, *node_keys],
                   lambda pose, v, *nodes: gravity_field_error(map_db, pose, v, nodes, lattice, corners, g_meas,
                                                               model))


def linear_vector_factor(keys, coefficients):
    """The unit-variance residual sum_k c_k x_k over 1-vector ``keys`` (a map-error field's
    node residual, :func:`gravnav_fg.gravity.error_field.stencil_matrix`), a native linear
    factor: exact at any linearization point (a vector's tangent is additive). Made by
    linearizing a custom factor once, because GTSAM's Python JacobianFactor takes at most
    three keys."""
    coefficients = np.asarray(coefficients, float)
    jacobians = [np.full((1, 1), c) for c in coefficients]

    def callback(this, values, out):
        if out is not None:
            for i, block in enumerate(jacobians):
                out[i] = block
        return np.array([sum(c * values.atVector(key)[0] for c, key in zip(coefficients, this.keys()))])

    zeros = _zeros(*keys)
    custom = gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), list(keys), callback)
    return gtsam.LinearContainerFactor(custom.linearize(zeros), zeros)


def position_fix_error(pose, v_e, fix):
    """Position-fix error (East, North m; :func:`gravnav_fg.measurements.position_fix_residual`)
    and its tangent Jacobians (the residual's Jacobian, constant over a fix's metres, chained
    with :func:`geodetic_jacobian`)."""
    q, jac = geodetic_jacobian(pose, v_e)
    z = measurements.position_fix_residual(q[3], q[4], q[5], fix)
    return z, _split(measurements.position_jacobian_m(q[3], q[5]) @ jac[3:5])


def position_fix_factor(pose_key, vel_key, fix):
    """Position-fix factor (:class:`gravnav_fg.measurements.PositionFix`), Gaussian with the
    fix's covariance."""
    noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(fix.cov_en_m2, float))
    return _custom(noise, [pose_key, vel_key], lambda pose, v: position_fix_error(pose, v, fix))


def map_error_factor(key_from, key_to, phi, sigma_w):
    """Gauss-Markov link of the map-error state, m_to - phi m_from ~ N(0, sigma_w^2)
    (:meth:`gravnav_fg.measurements.MapErrorModel.transition`): exactly linear, so a native
    linear factor (linearized at zero)."""
    jacobian = gtsam.JacobianFactor(key_from, np.array([[-float(phi)]]), key_to, np.eye(1), np.zeros(1),
                                    gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_w)))
    return gtsam.LinearContainerFactor(jacobian, _zeros(key_from, key_to))


def map_error_prior(key, sigma):
    """Prior m ~ N(0, sigma^2) on a map-error state (m/s^2), a native linear factor."""
    jacobian = gtsam.JacobianFactor(key, np.eye(1), np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, float(sigma)))
    return gtsam.LinearContainerFactor(jacobian, _zeros(key))


def _zeros(*keys):
    values = gtsam.Values()
    for key in keys:
        values.insert(key, np.zeros(1))
    return values


def freeze(factor, values):
    """A native ``gtsam.LinearContainerFactor`` equal to ``factor`` linearized at ``values``.

    ``values`` may hold other keys too: the linearization reads the factor's own, and the
    container keeps only those as its linearization point. Its error at other values is that
    of the linearization, evaluated through the keys' local coordinates; re-make it when the
    estimate moves far from ``values``.
    """
    return gtsam.LinearContainerFactor(factor.linearize(values), values)
