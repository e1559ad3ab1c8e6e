"""WGS-84 Earth model shared by the simulator and every estimator.

Radii of curvature, Somigliana normal gravity with a second-order height term, Earth and
transport rates in the ENU frame, the Eotvos effect with its partial derivatives (the paper's
Eq. (4)-(5) need them), geodetic/ECEF/ENU conversions, and rhumb lines on the ellipsoid
(isometric latitude, bearing and length).

The scalar formulas are numba-jitted so that the SINS kernels can call them; called from
Python they accept floats or numpy arrays (elementwise).

References
----------
- NIMA TR8350.2 (2000), *Department of Defense World Geodetic System 1984*, 3rd ed.
  (constants, Somigliana's formula, Eq. 4-1).
- Hofmann-Wellenhof, B. & Moritz, H. (2006), *Physical Geodesy*, 2nd ed., Eq. (2-215)
  (second-order height expansion of normal gravity).
- Groves, P. D. (2013), *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
  Systems*, 2nd ed., Eqs. (2.105)-(2.112), (5.44) (radii, transport rate, ECEF).
- Harlan, R. B. (1968), Eotvos corrections for airborne gravimetry, *JGR* 73(14), 4675-4679.
"""

import numpy as np
from numba import njit

#: WGS-84 semi-major axis (m).
A = 6378137.0
#: WGS-84 flattening.
F = 1.0 / 298.257223563
#: First eccentricity squared.
E2 = F * (2.0 - F)
#: Semi-minor axis (m).
B = A * (1.0 - F)
#: Earth rotation rate (rad/s).
OMEGA_IE = 7.292115e-5
#: Geocentric gravitational constant (m^3/s^2).
GM = 3.986004418e14
#: Normal gravity at the equator and at the poles (m/s^2), TR8350.2 Table 3.4.
GAMMA_E = 9.7803253359
GAMMA_P = 9.8321849378
#: Somigliana's constant k = b gamma_p / (a gamma_e) - 1.
K_SOMIGLIANA = B * GAMMA_P / (A * GAMMA_E) - 1.0
#: m = omega^2 a^2 b / GM.
M_RATIO = OMEGA_IE**2 * A**2 * B / GM
#: One milligal in m/s^2.
MGAL = 1e-5


@njit(cache=True)
def radii(lat):
    """Meridian and prime-vertical radii of curvature R_M, R_N (m) at geodetic latitude (rad)."""
    s2 = np.sin(lat) ** 2
    w = 1.0 - E2 * s2
    return A * (1.0 - E2) / w**1.5, A / np.sqrt(w)


@njit(cache=True)
def normal_gravity(lat, h):
    """Normal gravity magnitude gamma(phi, h) (m/s^2).

    Somigliana's closed formula on the ellipsoid (TR8350.2 Eq. 4-1) times the second-order
    height expansion 1 - 2/a (1 + f + m - 2 f sin^2 phi) h + 3 h^2 / a^2 (Hofmann-Wellenhof &
    Moritz 2006, Eq. 2-215). This is the paper's g_b.
    """
    s2 = np.sin(lat) ** 2
    gamma0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    height = 1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * h + 3.0 * h**2 / A**2
    return gamma0 * height


@njit(cache=True)
def normal_gravity_dlat(lat, h):
    """Partial derivative d gamma / d phi (m/s^2 per rad) of :func:`normal_gravity`.

    The paper's dg_b/dphi in H_g, Eq. (5).
    """
    s = np.sin(lat)
    c = np.cos(lat)
    s2 = s * s
    d = np.sqrt(1.0 - E2 * s2)
    gamma0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / d
    dgamma0 = GAMMA_E * s * c * (2.0 * K_SOMIGLIANA * d * d + E2 * (1.0 + K_SOMIGLIANA * s2)) / d**3
    height = 1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * h + 3.0 * h**2 / A**2
    dheight = 8.0 * F * h * s * c / A
    return dgamma0 * height + gamma0 * dheight


@njit(cache=True)
def normal_gravity_dh(lat, h):
    """Partial derivative d gamma / d h (1/s^2) of :func:`normal_gravity`."""
    s2 = np.sin(lat) ** 2
    gamma0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    return gamma0 * (-2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) + 6.0 * h / A**2)


@njit(cache=True)
def earth_rate_enu(lat):
    """Earth rate in ENU, (omega_E, omega_N, omega_U) = (0, W cos phi, W sin phi) (rad/s)."""
    return 0.0 * lat, OMEGA_IE * np.cos(lat), OMEGA_IE * np.sin(lat)


@njit(cache=True)
def transport_rate_enu(lat, h, v_e, v_n):
    """Transport rate omega_en^n in ENU (rad/s) for ground velocity (v_e, v_n) in m/s.

    (-v_N/(R_M+h), v_E/(R_N+h), v_E tan(phi)/(R_N+h)), Groves (2013) Eq. (5.44).
    """
    r_m, r_n = radii(lat)
    return -v_n / (r_m + h), v_e / (r_n + h), v_e * np.tan(lat) / (r_n + h)


@njit(cache=True)
def eotvos(lat, h, v_e, v_n):
    """Eotvos effect E_c (m/s^2), exact form for level motion.

    E_c = 2 W v_E cos(phi) + v_E^2/(R_N+h) + v_N^2/(R_M+h): the vertical component of
    (2 omega_ie + omega_en) x v in the ENU velocity equation, so that a gravimeter on the
    moving vessel reads gamma + dg - E_c (Harlan 1968; paper Eq. (3)).
    """
    r_m, r_n = radii(lat)
    return 2.0 * OMEGA_IE * v_e * np.cos(lat) + v_e**2 / (r_n + h) + v_n**2 / (r_m + h)


@njit(cache=True)
def eotvos_partials(lat, h, v_e, v_n):
    """Partial derivatives of :func:`eotvos`: (dE/dv_E, dE/dv_N, dE/dphi).

    Units: s^-1, s^-1 and m/s^2 per rad. These are the paper's dE_c/dv_E, dE_c/dv_N and
    dE_c/dphi in H_g, Eq. (5).
    """
    s = np.sin(lat)
    c = np.cos(lat)
    w = 1.0 - E2 * s * s
    r_m, r_n = radii(lat)
    dr_n = r_n * E2 * s * c / w
    dr_m = 3.0 * r_m * E2 * s * c / w
    d_ve = 2.0 * OMEGA_IE * c + 2.0 * v_e / (r_n + h)
    d_vn = 2.0 * v_n / (r_m + h)
    d_lat = (-2.0 * OMEGA_IE * v_e * s
             - v_e**2 * dr_n / (r_n + h) ** 2
             - v_n**2 * dr_m / (r_m + h) ** 2)
    return d_ve, d_vn, d_lat


@njit(cache=True)
def eotvos_dh(lat, h, v_e, v_n):
    """Partial derivative d E_c / d h (1/s^2) of :func:`eotvos`."""
    r_m, r_n = radii(lat)
    return -v_e**2 / (r_n + h) ** 2 - v_n**2 / (r_m + h) ** 2


@njit(cache=True)
def geodetic_to_ecef(lat, lon, h):
    """Geodetic (rad, rad, m) to ECEF (x, y, z) in m, Groves (2013) Eq. (2.112)."""
    _, r_n = radii(lat)
    c = np.cos(lat)
    return ((r_n + h) * c * np.cos(lon),
            (r_n + h) * c * np.sin(lon),
            (r_n * (1.0 - E2) + h) * np.sin(lat))


def ecef_to_geodetic(x, y, z):
    """ECEF (m) to geodetic latitude, longitude (rad) and height (m).

    Fixed-point iteration on latitude, converged to < 1e-13 rad (below 1 micrometre) for any
    point farther than 1 km from the Earth's centre. Vectorized (numba kernel over the
    broadcast inputs); scalars in, scalars out.
    """
    x, y, z = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(z, float))
    lat, lon, h = _ecef_to_geodetic_flat(x.ravel(), y.ravel(), z.ravel())
    shape = x.shape
    return lat.reshape(shape)[()], lon.reshape(shape)[()], h.reshape(shape)[()]


@njit(cache=True)
def ecef_to_geodetic_single(x, y, z):
    """:func:`ecef_to_geodetic` of one point (numba kernel): (lat, lon, h)."""
    p = np.hypot(x, y)
    phi = np.arctan2(z, p * (1.0 - E2))
    for _ in range(10):
        r_n = A / np.sqrt(1.0 - E2 * np.sin(phi) ** 2)
        height = p * np.cos(phi) + z * np.sin(phi) - A * A / r_n
        phi = np.arctan2(z, p * (1.0 - E2 * r_n / (r_n + height)))
    r_n = A / np.sqrt(1.0 - E2 * np.sin(phi) ** 2)
    return phi, np.arctan2(y, x), p * np.cos(phi) + z * np.sin(phi) - A * A / r_n


@njit(cache=True)
def _ecef_to_geodetic_flat(x, y, z):
    n = x.size
    lat, lon, h = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        lat[i], lon[i], h[i] = ecef_to_geodetic_single(x[i], y[i], z[i])
    return lat, lon, h


def enu_to_ecef_matrix(lat, lon):
    """Rotation C_n^e whose columns are the East, North, Up unit vectors in ECEF.

    Vectorized: returns shape ``lat.shape + (3, 3)``. Its transpose maps ECEF to ENU.
    """
    lat, lon = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
    return _enu_to_ecef_flat(lat.ravel(), lon.ravel()).reshape(lat.shape + (3, 3))


@njit(cache=True)
def enu_to_ecef_single(lat, lon):
    """:func:`enu_to_ecef_matrix` at one point (numba kernel): C_n^e, (3, 3)."""
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    c_ne = np.empty((3, 3))
    c_ne[0, 0], c_ne[0, 1], c_ne[0, 2] = -so, -sl * co, cl * co
    c_ne[1, 0], c_ne[1, 1], c_ne[1, 2] = co, -sl * so, cl * so
    c_ne[2, 0], c_ne[2, 1], c_ne[2, 2] = 0.0, cl, sl
    return c_ne


@njit(cache=True)
def _enu_to_ecef_flat(lat, lon):
    out = np.empty((lat.size, 3, 3))
    for i in range(lat.size):
        out[i] = enu_to_ecef_single(lat[i], lon[i])
    return out


def enu_frame_rotation(lat, h):
    """Rotation of the ENU frame per metre of displacement: theta = A d, (3, 3).

    Moving the origin by d = (East, North, Up) m turns the ENU axes by the small rotation
    vector theta (about East, North, Up, rad), C_n^e(r + d) = C_n^e(r) (I + [theta x]):
    theta = (-d_N / (R_M + h), d_E / (R_N + h), d_E tan(lat) / (R_N + h)) (the transport
    rate of Groves 2013, Eq. (5.44), per metre instead of per second).
    """
    r_m, r_n = radii(lat)
    return np.array([[0.0, -1.0 / (r_m + h), 0.0],
                     [1.0 / (r_n + h), 0.0, 0.0],
                     [np.tan(lat) / (r_n + h), 0.0, 0.0]])


def gravitation_ecef(lat, lon, h):
    """Mass-attraction (gravitation) vector in ECEF (m/s^2), consistent with normal gravity.

    Normal gravity points along the downward ellipsoid normal with magnitude
    :func:`normal_gravity`; gravitation is gravity minus the centrifugal acceleration
    omega^2 (x, y, 0). This is what GTSAM's preintegration needs as ``n_gravity`` when the
    navigation frame is ECEF and Earth rate is given as ``omegaCoriolis``
    (:mod:`gravnav_fg.graph.preintegration`).
    """
    lat, lon, h = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float))
    return _gravitation_flat(lat.ravel(), lon.ravel(), h.ravel()).reshape(lat.shape + (3,))


@njit(cache=True)
def _gravitation_flat(lat, lon, h):
    out = np.empty((lat.size, 3))
    for i in range(lat.size):
        up = enu_to_ecef_single(lat[i], lon[i])[:, 2]
        gamma = normal_gravity(lat[i], h[i])
        x, y, _ = geodetic_to_ecef(lat[i], lon[i], h[i])
        out[i, 0] = -gamma * up[0] - OMEGA_IE**2 * x
        out[i, 1] = -gamma * up[1] - OMEGA_IE**2 * y
        out[i, 2] = -gamma * up[2]
    return out


# Rhumb lines on the ellipsoid (the trajectory generator's waypoint legs)

def isometric_latitude(lat):
    """Isometric latitude q(phi) = atanh(sin phi) - e atanh(e sin phi) on WGS-84 (Karney 2024)."""
    e = np.sqrt(E2)
    s = np.sin(lat)
    return np.arctanh(s) - e * np.arctanh(e * s)


def latitude_from_isometric(q):
    """Inverse of :func:`isometric_latitude` (Newton iteration, converged to 1e-15 rad)."""
    q = np.asarray(q, float)
    lat = np.arctan(np.sinh(q))
    for _ in range(6):
        s = np.sin(lat)
        lat = lat - (isometric_latitude(lat) - q) * (1.0 - E2 * s * s) * np.cos(lat) / (1.0 - E2)
    return lat


def wrap_pi(angle):
    """Angle (rad) wrapped to [-pi, pi)."""
    return np.mod(angle + np.pi, 2.0 * np.pi) - np.pi


def lon_difference(lon, lon_ref):
    """lon - lon_ref (rad) modulo 2 pi, in [-pi, pi] (exactly the difference where it already is
    there), so that longitudes either side of the antimeridian, wrapped or not, compare."""
    d_lon = np.asarray(lon, float) - lon_ref
    return np.where(np.abs(d_lon) > np.pi, wrap_pi(d_lon), d_lon)[()]


_GL16 = np.polynomial.legendre.leggauss(16)


def rhumb_line(lat1, lon1, lat2, lon2, h=0.0):
    """Bearing (rad, clockwise from north) and length (m) of the rhumb line 1 -> 2.

    The rhumb line (loxodrome) is straight in (isometric latitude, longitude): bearing
    atan2(dlon, dq) with dlon wrapped to [-pi, pi). Its length is integrated by 16-node
    Gauss-Legendre quadrature of ds/du = cos(phi) sqrt((R_N (R_M+h)/R_M dq)^2 + ((R_N+h) dlon)^2)
    along q = q1 + u dq, lon = lon1 + u dlon, which is exact to rounding on the ellipsoid (h = 0)
    and describes a constant-heading track at height h to a relative 1e-7.
    """
    q1, q2 = isometric_latitude(lat1), isometric_latitude(lat2)
    dq = q2 - q1
    dlon = wrap_pi(lon2 - lon1)
    bearing = np.arctan2(dlon, dq)
    u = 0.5 * (_GL16[0] + 1.0)
    lat = latitude_from_isometric(q1 + u * dq)
    r_m, r_n = radii(lat)
    ds_du = np.cos(lat) * np.hypot(r_n * (r_m + h) / r_m * dq, (r_n + h) * dlon)
    return float(bearing), float(0.5 * np.dot(_GL16[1], ds_du))
