"""Measurement models shared by the EKF and the factor graph (one truth per model).

Each model returns the residual of the paper's form (computed minus measured) and its
Jacobian with respect to the navigation quantities it depends on. The EKF maps the Jacobian
onto its 10-state error vector; the factor graph chains it with the Jacobian of those
quantities with respect to its NavState tangent.

- Gravity, paper Eqs. (2)-(5): Z_g = g_y(phi1, lambda1) - (g - g_b(phi1) + E_c).
- Log velocity, paper Eqs. (6)-(8): Z_v = [V_IE - V_CE, V_IN - V_CN] (ENU log), and a
  body-frame (forward/lateral) log extension.
- Depth: z = h_computed - h_measured.
- Position fix (not in the paper): a horizontal position with its error covariance, the
  summary another estimator hands over (:class:`PositionFix`; the point-mass filter's, see
  :func:`gravnav_fg.pmf.handover_fix`).
- Map error (not in the paper): the map's along-track error as a first-order Gauss-Markov
  process in distance travelled (:class:`MapErrorModel`), an extra term of Z_g; or the same
  budget as a random field over the map (``model = "field"``,
  :mod:`gravnav_fg.gravity.error_field`).
"""

import warnings
from dataclasses import dataclass, field

import numpy as np

from . import earth
from .attitude import dcm_from_quat, skew
from .schema import build_dataclass


#: Default spacing (s) of the gravimeter samples the estimators use: the map's representation
#: and production errors are correlated along the track over ~60-100 s at 20 m/s, so using
#: every 1-Hz sample would over-weight the map (see :mod:`gravnav_fg.ekf.filter`).
GRAVITY_INTERVAL_S = 60.0


def gravity_sample_mask(t, interval_s):
    """True for the first of times ``t`` (s from start) in each ``interval_s``-long bin: the
    gravimeter samples an estimator uses. All True for ``interval_s`` <= 0."""
    t = np.asarray(t, float)
    if interval_s <= 0 or t.size == 0:
        return np.ones(t.shape, bool)
    bins = gravity_bin(t, interval_s)
    return np.concatenate([[True], bins[1:] != bins[:-1]])


def gravity_bin(t, interval_s):
    """The ``interval_s``-long bin of times ``t`` (s from start) of :func:`gravity_sample_mask`."""
    return np.floor(np.asarray(t, float) / interval_s + 1e-9).astype(np.int64)


@dataclass(frozen=True)
class GravityModel:
    """How the gravity measurement reads the map database.

    Attributes
    ----------
    lookup : str
        Map value interpolation, ``"bilinear"`` or ``"bicubic"``.
    gradient : str
        Map gradient method for H_g, ``"nine-point"`` or ``"full-plane"`` (paper, under
        Eq. (5)), or ``"spline"``, the exact derivative of the ``"bicubic"`` lookup
        (:mod:`gravnav_fg.gravity.mapdb`).
    """

    lookup: str = "bilinear"
    gradient: str = "nine-point"


@dataclass(frozen=True)
class MapErrorModel:
    """The map's error along the track as a first-order Gauss-Markov process in distance.

    The paper's V_g (Eq. (2)) is white, but a gridded map's representation error (the field
    between the nodes) is correlated over a few km: on the synthetic paper field the 0.05-deg
    map's error is 3.9 mGal (1 sigma) with an e-folding length of about 3 km along the track
    (``experiments/map_error_budget.py``). With this model Z_g = H dx + m + v: m is an extra
    state with dm/ds = -m / L + w, so that over a distance d, m' = exp(-d / L) m + w_d with
    var(w_d) = sigma^2 (1 - exp(-2 d / L)) (Gelb 1974, Table 3.2-1, with time replaced by
    distance: the error belongs to the map, not to the clock).

    Set it in a scenario's ``[estimator.map_error]`` table; ``sigma_mgal`` = 0 (the default)
    switches it off, the paper's white V_g. With ``model = "field"`` the same sigma and length
    describe a random field over the map (:meth:`field`): the smoothers carry it on a
    lattice of map-error nodes, so that every visit of a place reads the same error (the
    fixed-lag smoother while the visit is within its lag); the filters, which cannot carry
    every node, keep this along-track process with the same sigma and length (their best
    practical approximation: exact on a track that never comes back, overconfident where it
    does).

    Attributes
    ----------
    sigma_mgal : float
        Stationary 1-sigma of the map error, mGal.
    length_km : float
        Correlation (e-folding) length along the track, km.
    model : str
        ``"along-track"`` (default) or ``"field"``.
    node_spacing_km, margin_km : float
        The field's node lattice (:class:`gravnav_fg.gravity.error_field.MapErrorField`).
    map_identity : str
        The identity of the map the budget was measured for (``gravnav map error-budget``
        writes it); the estimators warn when they are given another map (:meth:`check_map`).
    """

    sigma_mgal: float = field(default=0.0, metadata={"min": 0.0})
    length_km: float = field(default=3.0, metadata={"min": 0.0, "exclusive": True})
    model: str = field(default="along-track", metadata={"choices": ("along-track", "field")})
    node_spacing_km: float = field(default=1.0, metadata={"min": 0.0, "exclusive": True})
    margin_km: float = field(default=0.0, metadata={"min": 0.0})
    map_identity: str = ""

    @property
    def enabled(self):
        return self.sigma_mgal > 0.0

    @property
    def sigma_m_s2(self):
        """Stationary 1-sigma, m/s^2."""
        return self.sigma_mgal * earth.MGAL

    def transition(self, distance_m):
        """(phi, sigma_w) of the map error over ``distance_m``: m' = phi m + w, w ~ N(0,
        sigma_w^2), sigma_w in m/s^2."""
        phi = np.exp(-np.asarray(distance_m, float) / (self.length_km * 1e3))
        return phi, self.sigma_m_s2 * np.sqrt(-np.expm1(-2.0 * np.asarray(distance_m, float) / (self.length_km * 1e3)))

    def augment(self, phi, q_d, distance_m):
        """The navigation error model's transition ``phi`` and discrete noise ``q_d`` (n, n)
        over an interval of ``distance_m``, with the map error appended as state n: the
        block-diagonal (n + 1, n + 1) pair and the map error's own phi (:meth:`transition`)."""
        phi_m, sigma_w = self.transition(distance_m)
        n = phi.shape[0]
        phi_aug, q_aug = np.zeros((n + 1, n + 1)), np.zeros((n + 1, n + 1))
        phi_aug[:n, :n], q_aug[:n, :n] = phi, q_d
        phi_aug[n, n], q_aug[n, n] = phi_m, sigma_w**2
        return phi_aug, q_aug, float(phi_m)

    def field(self):
        """The spatial model of this budget (:class:`gravnav_fg.gravity.error_field.MapErrorField`),
        or None unless ``model = "field"`` and the model is enabled."""
        if not (self.enabled and self.model == "field"):
            return None
        from .gravity.error_field import MapErrorField
        return MapErrorField(self.sigma_mgal, self.length_km, self.node_spacing_km, self.margin_km)

    def check_map(self, map_db):
        """Warn (``UserWarning``) when the budget was measured for another map than ``map_db``."""
        if self.enabled and self.map_identity and self.map_identity != map_db.identity:
            warnings.warn(f"[estimator.map_error] was measured for map {self.map_identity}, but the map given "
                          f"is {map_db.identity}: re-measure it (gravnav map error-budget)", stacklevel=2)


def map_error_model_from_scenario(scenario):
    """The scenario's ``[estimator.map_error]`` table as a :class:`MapErrorModel` (shared by
    the EKF and the factor graph)."""
    return build_dataclass(MapErrorModel, scenario.estimator.get("map_error", {}), scenario.source,
                           "estimator.map_error")


def gravity_residual(map_db, lat, lon, h, v_e, v_n, g_meas, model=GravityModel()):
    """Gravity residual Z_g and its Jacobian, paper Eqs. (3)-(5).

    Parameters
    ----------
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
        The on-board map database (never the true field).
    lat, lon, h : float or ndarray
        Computed (SINS or keyframe) position, rad, rad, m.
    v_e, v_n : float or ndarray
        Computed east and north velocity, m/s.
    g_meas : float or ndarray
        Gravimeter reading, m/s^2.
    model : GravityModel
        Lookup and gradient methods.

    Returns
    -------
    z : float or ndarray
        Z_g = g_y(phi, lambda) - (g - g_b(phi, h) + E_c), m/s^2 (NaN outside the map).
    jac : ndarray, shape (..., 4)
        d Z_g / d(v_E, v_N, phi, lambda): the non-zero entries of H_g, Eq. (5):
        (-dE_c/dv_E, -dE_c/dv_N, dg_y/dphi + dg_b/dphi - dE_c/dphi, dg_y/dlambda).
    inside : bool or ndarray
        False where the position is outside the map (z and jac are NaN there).
    """
    g_y, inside = map_db.anomaly(lat, lon, method=model.lookup)
    dgy_dlat, dgy_dlon, inside_grad = map_db.gradient(lat, lon, method=model.gradient, lookup=model.lookup)
    g_b = earth.normal_gravity(lat, h)
    e_c = earth.eotvos(lat, h, v_e, v_n)
    de_dve, de_dvn, de_dlat = earth.eotvos_partials(lat, h, v_e, v_n)
    z = g_y - (g_meas - g_b + e_c)
    jac = np.stack(np.broadcast_arrays(-de_dve, -de_dvn,
                                       dgy_dlat + earth.normal_gravity_dlat(lat, h) - de_dlat,
                                       dgy_dlon), -1)
    return z, jac, np.logical_and(inside, inside_grad)


def gravity_residual_dh(lat, h, v_e, v_n):
    """d Z_g / d h (1/s^2): dg_b/dh - dE_c/dh (the factor graph has height in its state)."""
    return earth.normal_gravity_dh(lat, h) - earth.eotvos_dh(lat, h, v_e, v_n)


def log_residual_enu(v_enu, v_log):
    """ENU log residual Z_v = [V_IE - V_CE, V_IN - V_CN], paper Eq. (7).

    The Jacobian with respect to (v_E, v_N) is the identity (H_v, Eq. (8)).
    """
    v_enu = np.asarray(v_enu, float)
    return v_enu[..., :2] - np.asarray(v_log, float)


def log_residual_body(q_bn, v_enu, v_log):
    """Body-frame log residual: computed (lateral x, forward y) body velocity minus the log.

    Returns the residual (..., 2) and its Jacobians with respect to the ENU velocity (2x3)
    and the platform error angle phi (2x3), for the convention C_b^n(computed) =
    (I - [phi x]) C_b^n(true): v_b(computed) = C_n^b (v + phi x v), so
    d v_b / d phi = -C_n^b [v x] and d v_b / d v = C_n^b.
    """
    c_nb = np.swapaxes(dcm_from_quat(q_bn), -1, -2)
    v_enu = np.asarray(v_enu, float)
    v_body = np.einsum("...ij,...j->...i", c_nb, v_enu)
    z = v_body[..., :2] - np.asarray(v_log, float)
    jac_v = c_nb[..., :2, :]
    jac_phi = -(c_nb @ skew(v_enu))[..., :2, :]
    return z, jac_v, jac_phi


def depth_residual(h, h_meas):
    """Depth residual z = h - h_measured (m); its Jacobian with respect to h is 1."""
    return np.asarray(h, float) - np.asarray(h_meas, float)


@dataclass(frozen=True)
class PositionFix:
    """A horizontal position measurement at time ``t_s`` (s): ``lat``, ``lon`` (rad) with its
    error covariance ``cov_en_m2`` (East, North, m^2), (2, 2)."""

    t_s: float
    lat: float
    lon: float
    cov_en_m2: np.ndarray


def position_fix_residual(lat, lon, h, fix):
    """Position residual z = r_computed - r_fix in East and North metres, (2,); its Jacobian
    with respect to (lat, lon) is ``[[0, (R_N + h) cos(lat)], [R_M + h, 0]]``
    (:func:`position_jacobian_m`)."""
    return position_jacobian_m(lat, h) @ np.array([lat - fix.lat, earth.lon_difference(lon, fix.lon)])


def position_jacobian_m(lat, h):
    """Map (dlat, dlon) in rad to (East, North) metres: rows E, N (Groves 2013, Eq. (2.119)); a
    (2, 2) matrix, or (..., 2, 2) for arrays of latitudes and heights."""
    r_m, r_n = earth.radii(lat)
    east, north = (r_n + h) * np.cos(lat), r_m + h
    zero = np.zeros_like(east)
    jac = np.array([[zero, east], [north, zero]])
    return jac if jac.ndim == 2 else np.moveaxis(jac, (0, 1), (-2, -1))
