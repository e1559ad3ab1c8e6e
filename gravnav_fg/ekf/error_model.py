"""The paper's 10-state SINS error model, Eq. (1), its 13-state extension and their
discretization.

State (paper section 1.2):
    X = [phi_E, phi_N, phi_U, dv_E, dv_N, dlat, dlon, eps_rx, eps_ry, eps_rz]
platform error angles (rad, ENU), horizontal velocity errors (m/s), latitude and longitude
errors (rad) and first-order Gauss-Markov gyro errors in the body frame (rad/s). Errors are
computed minus true; the platform error is defined by C_b^n(computed) = (I - [phi x]) C_b^n.

Continuous model X' = A X + G W with W = [gyro white (3), accel white (3), Markov driving
(3)] (the paper's G(t), 10x9): the standard ENU error equations with the vertical channel
removed (Qin Yongyuan, *Kalman Filtering and Integrated Navigation Principles*, 2nd ed.,
2012, sec. 7.2; Titterton & Weston, *Strapdown Inertial Navigation Technology*, 2nd ed.,
ch. 12):

    phi'  = phi x w_in + dw_in - C_b^n (eps_r + w_g)
    dv'   = f^n x phi - (2 w_ie + w_en) x dv - (2 dw_ie + dw_en) x v + C_b^n w_a   (E, N rows)
    dlat' = dv_N / (R_M + h)
    dlon' = dv_E sec(lat) / (R_N + h) + v_E sec(lat) tan(lat) dlat / (R_N + h)
    eps_r' = -eps_r / tau + w_r

The vertical velocity error is zero (height from the depth sensor); the true vertical velocity
enters through v.

Extension with accelerometer biases (not in the paper; the ``ekf-full`` filter, whose model is
the factor graph's): three more states, the remaining body-frame accelerometer error
nabla (m/s^2), X = [..., eps_r, nabla], with

    dv'     += C_b^n nabla                                                    (E, N rows)
    nabla'   = -nabla / tau_a + w_ra

and W = [gyro white (3), accel white (3), gyro-bias driving (3), accel-bias driving (3)].
A correlation time of ``numpy.inf`` makes a bias a random walk (the graph's
CombinedImuFactor bias model).
"""

import numpy as np
from numba import njit
from scipy.linalg import expm

from ..attitude import skew_single
from ..earth import OMEGA_IE, radii

N_STATES = 10
N_NOISES = 9
PHI, DV, POS, EPS = slice(0, 3), slice(3, 5), slice(5, 7), slice(7, 10)
#: The extension's accelerometer-bias states and its state and noise counts.
NABLA = slice(10, 13)
N_STATES_ACCEL, N_NOISES_ACCEL = 13, 12


def system_matrices(lat, h, v_enu, f_enu, c_bn, markov_tau_s, accel_tau_s=None):
    """A and G of the paper's Eq. (1) at one operating point: 10x10 and 10x9, or with
    ``accel_tau_s`` the 13x13 and 13x12 of the accelerometer-bias extension.

    Parameters
    ----------
    lat, h : float
        Latitude (rad) and height (m).
    v_enu : ndarray (3,)
        Velocity, m/s (the vertical component enters the Coriolis error terms).
    f_enu : ndarray (3,)
        Specific force in ENU, m/s^2.
    c_bn : ndarray (3, 3)
        Attitude C_b^n.
    markov_tau_s : float
        Correlation time of the gyro Markov states, s (``numpy.inf``: random walk).
    accel_tau_s : float, optional
        Correlation time of the accelerometer-bias states, s (``numpy.inf``: random walk);
        ``None`` (default) leaves them out, the paper's model.
    """
    return system_matrices_kernel(float(lat), float(h), np.asarray(v_enu, float), np.asarray(f_enu, float),
                                  np.ascontiguousarray(c_bn, float), float(markov_tau_s),
                                  np.nan if accel_tau_s is None else float(accel_tau_s), accel_tau_s is not None)


@njit(cache=True)
def system_matrices_kernel(lat, h, v_enu, f_enu, c_bn, markov_tau_s, accel_tau_s, accel_states):
    """:func:`system_matrices` as a numba kernel (the EKF's epoch kernel and the bounds call it
    every epoch): ``accel_tau_s`` NaN and ``accel_states`` False for the paper's model."""
    v_e, v_n = v_enu[0], v_enu[1]
    r_m, r_n = radii(lat)
    rm, rn = r_m + h, r_n + h
    s, c = np.sin(lat), np.cos(lat)
    tan, sec = s / c, 1.0 / c
    w_ie = np.array([0.0, OMEGA_IE * c, OMEGA_IE * s])
    w_en = np.array([-v_n / rm, v_e / rn, v_e * tan / rn])
    # Derivatives of w_ie and w_en with respect to (dv_E, dv_N, dlat): columns.
    dwie_dlat = np.array([0.0, -OMEGA_IE * s, OMEGA_IE * c])
    dwen_dv = np.array([[0.0, -1.0 / rm], [1.0 / rn, 0.0], [tan / rn, 0.0]])
    dwen_dlat = np.array([0.0, 0.0, v_e * sec**2 / rn])

    n, n_noises = (N_STATES_ACCEL, N_NOISES_ACCEL) if accel_states else (N_STATES, N_NOISES)
    a = np.zeros((n, n))
    a[0:3, 0:3] = -skew_single(w_ie + w_en)                         # PHI, PHI
    a[0:3, 3:5] = dwen_dv                                           # PHI, DV
    a[0:3, 5] = dwie_dlat + dwen_dlat
    a[0:3, 7:10] = -c_bn                                            # PHI, EPS
    v_cross = skew_single(v_enu)
    a[3:5, 0:3] = skew_single(f_enu)[:2]                            # DV, PHI
    a[3:5, 3:5] = -skew_single(2.0 * w_ie + w_en)[:2, :2]
    # -(2 dw_ie + dw_en) x v = v x (2 dw_ie + dw_en)
    a[3:5, 3:5] += (v_cross @ dwen_dv)[:2]
    a[3:5, 5] = (v_cross @ (2.0 * dwie_dlat + dwen_dlat))[:2]
    a[5, 4] = 1.0 / rm
    a[6, 3] = sec / rn
    a[6, 5] = v_e * sec * tan / rn
    for i in range(7, 10):                                          # EPS, EPS
        a[i, i] = -1.0 / markov_tau_s

    g = np.zeros((n, n_noises))
    g[0:3, 0:3] = -c_bn
    g[3:5, 3:6] = c_bn[:2]
    for i in range(3):
        g[7 + i, 6 + i] = 1.0
    if accel_states:
        a[3:5, 10:13] = c_bn[:2]                                    # DV, NABLA
        for i in range(10, 13):
            a[i, i] = -1.0 / accel_tau_s
            g[i, i - 1] = 1.0
    return a, g


@njit(cache=True)
def _expm_series(m, order):
    """exp(m) by its Taylor series to ``order``: accurate for the navigation error model over
    propagation steps of seconds, whose only large entries (the f x phi coupling, ~g) enter
    products that the slow Schuler/Earth-rate dynamics keep small (tested against
    ``scipy.linalg.expm``); much cheaper than Pade scaling-and-squaring for a 20x20 matrix."""
    term = np.eye(m.shape[0])
    total = term.copy()
    for k in range(1, order + 1):
        term = term @ m / k
        total += term
    return total


@njit(cache=True)
def _van_loan_matrix(a, g, q_psd, dt):
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a * dt
    m[:n, n:] = (g * q_psd) @ g.T * dt
    m[n:, n:] = a.T * dt
    return m


@njit(cache=True)
def _van_loan_split(e):
    n = e.shape[0] // 2
    phi = np.ascontiguousarray(e[n:, n:].T)
    q_d = phi @ np.ascontiguousarray(e[:n, n:])
    return phi, 0.5 * (q_d + q_d.T)


@njit(cache=True)
def discretize_series(a, g, q_psd, dt, order):
    """:func:`discretize` with the Taylor series of ``order`` (a numba kernel, for the EKF's
    epoch kernel)."""
    return _van_loan_split(_expm_series(_van_loan_matrix(a, g, q_psd, dt), order))


def discretize(a, g, q_psd, dt, order=None):
    """Transition matrix Phi = exp(A dt) and process noise Q_d by Van Loan's method.

    Van Loan, C. F. (1978), Computing integrals involving the matrix exponential, *IEEE
    Trans. Automatic Control* 23(3): exp([[-A, G Q G^T], [0, A^T]] dt) = [[., M12], [0, M22]]
    gives Phi = M22^T and Q_d = Phi M12.

    Parameters
    ----------
    q_psd : ndarray (9,) or (12,)
        Power spectral densities of the noises W (diagonal of Q), SI units per second.
    order : int, optional
        Taylor order of the matrix exponential (a numba kernel); ``None`` uses
        ``scipy.linalg.expm``.
    """
    a, g, q_psd = (np.ascontiguousarray(x, float) for x in (a, g, q_psd))
    if order is not None:
        return discretize_series(a, g, q_psd, float(dt), int(order))
    return _van_loan_split(expm(_van_loan_matrix(a, g, q_psd, float(dt))))
