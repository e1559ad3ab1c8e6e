"""The paper's error model A, G (Eq. 1) and its accelerometer-bias extension against the SINS
itself, and Van Loan against quadrature."""

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from gravnav_fg import earth
from gravnav_fg.attitude import dcm_from_quat, quat_from_dcm, rotvec_to_dcm
from gravnav_fg.ekf.error_model import discretize, system_matrices
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.sins import SinsState, mechanize, platform_error
from gravnav_fg.trajectory import generate_truth

MOVING = """
[scenario]
name = "moving"
duration_s = 120.0
[initial]
lat_deg = 30.7
lon_deg = 124.2
height_m = -30.0
speed_m_s = 15.0
heading_deg = 60.0
[[segment]]
kind = "cruise"
duration_s = 20.0
[[segment]]
kind = "turn"
rate_deg_s = 1.5
duration_s = 60.0
[[segment]]
kind = "accelerate"
to_speed_m_s = 19.0
accel_m_s2 = 0.2
"""


@pytest.fixture(scope="module")
def truth():
    return generate_truth(parse_scenario(MOVING, "moving.toml"))


def _state_at(truth, k):
    return SinsState(q_bn=truth.q_bn[k].copy(), v_enu=truth.v_enu[k].copy(), lat=truth.lat[k],
                     lon=truth.lon[k], h=truth.h[k], t=truth.t[k])


def _perturb(state, i, eps):
    """Apply error component i (paper's state order) of size eps to a SINS state."""
    s = SinsState(q_bn=state.q_bn.copy(), v_enu=state.v_enu.copy(), lat=state.lat, lon=state.lon, h=state.h,
                  gyro_bias_rad_s=state.gyro_bias_rad_s.copy(), accel_bias_m_s2=state.accel_bias_m_s2.copy(),
                  t=state.t)
    if i < 3:
        phi = np.zeros(3)
        phi[i] = eps
        s.q_bn = quat_from_dcm(rotvec_to_dcm(-phi) @ dcm_from_quat(state.q_bn))
    elif i < 5:
        s.v_enu[i - 3] += eps
    elif i == 5:
        s.lat += eps
    elif i == 6:
        s.lon += eps
    elif i < 10:
        s.gyro_bias_rad_s[i - 7] -= eps   # gyro error eps = measured - true = -compensation
    else:
        s.accel_bias_m_s2[i - 10] -= eps  # accelerometer error nabla, likewise
    return s


def _error(state, ref):
    phi = platform_error(state.q_bn, ref.q_bn)
    return np.concatenate([phi, state.v_enu[:2] - ref.v_enu[:2], [state.lat - ref.lat, state.lon - ref.lon]])


@pytest.mark.parametrize("accel_bias", [False, True], ids=["paper-10", "accel-bias-13"])
@pytest.mark.parametrize("k0_s", [10.0, 40.0, 90.0])
def test_transition_matrix_matches_sins_finite_differences(truth, k0_s, accel_bias):
    """Phi of the model over 2 s (cruise, turn, acceleration) equals the SINS's own response
    to each perturbed error state (central differences), for the paper's 10 states and the
    13 with accelerometer biases (a random walk: tau = inf)."""
    rate = truth.imu_rate_hz
    dt = 1.0 / rate
    k0, n = int(k0_s * rate), int(2.0 * rate)
    blk = slice(k0, k0 + n)
    heights = truth.h[k0:k0 + n + 1]
    start = _state_at(truth, k0)
    steps = [1e-4, 1e-4, 1e-4, 1e-2, 1e-2, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6] + [1e-3] * (3 if accel_bias else 0)
    n_states = len(steps)
    phi_fd = np.zeros((7, n_states))
    for i, eps in enumerate(steps):
        plus, _ = mechanize(_perturb(start, i, eps), truth.dtheta[blk], truth.dv[blk], heights, dt)
        minus, _ = mechanize(_perturb(start, i, -eps), truth.dtheta[blk], truth.dv[blk], heights, dt)
        phi_fd[:, i] = (_error(plus, minus)) / (2 * eps)
    # The model's transition over the same 2 s: time-ordered product of exp(A dt) over 0.1-s
    # steps, A at each step's midpoint on the trajectory (A changes during turns).
    phi_model = np.eye(n_states)
    sub = int(0.1 * rate)
    for k in range(k0, k0 + n, sub):
        km = k + sub // 2
        c_bn = dcm_from_quat(truth.q_bn[km])
        f_enu = c_bn @ (truth.dv[km] / dt)
        a, _ = system_matrices(truth.lat[km], truth.h[km], truth.v_enu[km], f_enu, c_bn, 3600.0,
                               np.inf if accel_bias else None)
        phi_model = expm(a * sub * dt) @ phi_model
    phi_model = phi_model[:7]
    # a column of zeros (the vertical accelerometer bias of a level vehicle) is compared absolutely
    scale = np.maximum(np.abs(phi_model).max(axis=0), 1e-7)
    rel = np.abs(phi_fd - phi_model) / scale
    assert rel.max() < 2e-3, np.array2string(rel, precision=1)


def test_stationary_structure():
    """Known entries: level stationary IMU: dv_E' = -g phi_N, dv_N' = g phi_E, dlat' = dv_N / R."""
    lat = np.deg2rad(30.7)
    g = earth.normal_gravity(lat, 0.0)
    a, gm = system_matrices(lat, 0.0, np.zeros(3), np.array([0.0, 0.0, g]), np.eye(3), 3600.0)
    assert a[3, 1] == pytest.approx(-g)
    assert a[4, 0] == pytest.approx(g)
    r_m, r_n = earth.radii(lat)
    assert a[5, 4] == pytest.approx(1.0 / r_m)
    assert a[6, 3] == pytest.approx(1.0 / (r_n * np.cos(lat)))
    np.testing.assert_allclose(a[0:3, 7:10], -np.eye(3))
    np.testing.assert_allclose(np.diag(a[7:, 7:]), -1.0 / 3600.0)
    assert gm.shape == (10, 9)
    # Eigen-frequencies of a stationary system: the Schuler frequency sqrt(g/R) split by the
    # Foucault frequency W sin(lat), and the Earth rate W (Titterton & Weston, sec. 12.3).
    freqs = np.abs(np.linalg.eigvals(a[:7, :7]).imag)
    schuler = np.sqrt(g / np.sqrt(r_m * r_n))
    foucault = earth.OMEGA_IE * np.sin(lat)
    for expected in (schuler + foucault, schuler - foucault, earth.OMEGA_IE):
        assert np.min(np.abs(freqs - expected)) / expected < 2e-3


def test_van_loan_matches_quadrature(truth):
    k = 3000
    c_bn = dcm_from_quat(truth.q_bn[k])
    f_enu = c_bn @ (truth.dv[k] * truth.imu_rate_hz)
    a, g = system_matrices(truth.lat[k], truth.h[k], truth.v_enu[k], f_enu, c_bn, 600.0)
    q_psd = np.array([1e-12] * 3 + [1e-8] * 3 + [1e-14] * 3)
    dt = 5.0
    phi, q_d = discretize(a, g, q_psd, dt)
    np.testing.assert_allclose(phi, expm(a * dt), rtol=1e-10, atol=1e-14)
    gqg = (g * q_psd) @ g.T
    ref, _ = quad_vec(lambda s: expm(a * s) @ gqg @ expm(a * s).T, 0.0, dt, epsabs=1e-22, epsrel=1e-10)
    np.testing.assert_allclose(q_d, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
    assert np.allclose(q_d, q_d.T) and np.all(np.linalg.eigvalsh(q_d) > -1e-20)


@pytest.mark.parametrize("dt", [0.5, 1.0, 10.0])
def test_taylor_exponential_matches_expm(truth, dt):
    k = 5000
    c_bn = dcm_from_quat(truth.q_bn[k])
    f_enu = c_bn @ (truth.dv[k] * truth.imu_rate_hz)
    a, g = system_matrices(truth.lat[k], truth.h[k], truth.v_enu[k], f_enu, c_bn, 3600.0)
    q_psd = np.array([1e-15] * 3 + [2.4e-9] * 3 + [1e-16] * 3)
    phi_ref, q_ref = discretize(a, g, q_psd, dt)
    phi, q_d = discretize(a, g, q_psd, dt, order=8)
    np.testing.assert_allclose(phi, phi_ref, rtol=0, atol=1e-12 * np.abs(phi_ref).max())
    np.testing.assert_allclose(q_d, q_ref, rtol=0, atol=1e-10 * np.abs(q_ref).max())
