"""Shared measurement models: H_g entries (paper Eq. 5) against finite differences."""

import numpy as np
import pytest

from gravnav_fg import earth
from gravnav_fg.attitude import dcm_from_euler, quat_from_dcm, rotvec_to_dcm
from gravnav_fg.gravity.field import AnalyticField
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.measurements import (GravityModel, PositionFix, depth_residual, gravity_residual, log_residual_body,
                                     log_residual_enu, position_fix_residual)


def _plane_map():
    lat = np.arange(29.0, 33.0001, 0.05)
    lon = np.arange(123.0, 127.0001, 0.05)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    return MapDatabase(lat, lon, 12.0 + 30.0 * (la - 31.0) - 17.0 * (lo - 125.0))


def _smooth_map(res):
    field = AnalyticField(20.0, 60.0, 80.0, 31.0, 125.0)
    lat = np.arange(29.0, 33.0001, res)
    lon = np.arange(123.0, 127.0001, res)
    la, lo = np.meshgrid(np.deg2rad(lat), np.deg2rad(lon), indexing="ij")
    return MapDatabase(lat, lon, field(la, lo) / earth.MGAL), field


def _fd_jacobian(map_db, x, g_meas, model, steps=(1e-4, 1e-4, 1e-8, 1e-8)):
    lat, lon, h, v_e, v_n = x
    def z(v_e_, v_n_, lat_, lon_):
        return gravity_residual(map_db, lat_, lon_, h, v_e_, v_n_, g_meas, model)[0]
    base = [v_e, v_n, lat, lon]
    out = []
    for i, step in enumerate(steps):
        up, dn = list(base), list(base)
        up[i] += step
        dn[i] -= step
        out.append((z(*up) - z(*dn)) / (2 * step))
    return np.array(out)


@pytest.mark.parametrize("model", [GravityModel("bilinear", "nine-point"), GravityModel("bicubic", "full-plane")])
def test_gravity_jacobian_matches_finite_differences_on_planar_map(model):
    map_db = _plane_map()
    rng = np.random.default_rng(5)
    for _ in range(10):
        x = (np.deg2rad(rng.uniform(30.0, 32.0)), np.deg2rad(rng.uniform(124.0, 126.0)), rng.uniform(-100, 0),
             rng.uniform(-20, 20), rng.uniform(-20, 20))
        g_meas = 9.79 + rng.normal() * 1e-3
        z, jac, inside = gravity_residual(map_db, x[0], x[1], x[2], x[3], x[4], g_meas, model)
        assert inside
        np.testing.assert_allclose(jac, _fd_jacobian(map_db, x, g_meas, model), rtol=1e-5, atol=1e-9)


def test_gravity_residual_is_zero_for_a_perfect_measurement():
    map_db, field = _smooth_map(0.01)
    lat, lon, h, v_e, v_n = np.deg2rad(31.2), np.deg2rad(125.3), -20.0, 14.0, 14.0
    g_y = map_db.anomaly(lat, lon, method="bicubic")[0]
    g_meas = earth.normal_gravity(lat, h) + g_y - earth.eotvos(lat, h, v_e, v_n)
    z, _, inside = gravity_residual(map_db, lat, lon, h, v_e, v_n, g_meas, GravityModel("bicubic"))
    assert inside and abs(z) < 1e-12


def test_gravity_jacobian_map_part_approximates_smooth_field_gradient():
    map_db, field = _smooth_map(0.01)
    rng = np.random.default_rng(6)
    lat = np.deg2rad(rng.uniform(30.0, 32.0, 50))
    lon = np.deg2rad(rng.uniform(124.0, 126.0, 50))
    _, jac, inside = gravity_residual(map_db, lat, lon, 0.0, 0.0, 0.0, 9.8, GravityModel("bicubic", "nine-point"))
    assert inside.all()
    d_lat, d_lon = field.gradient(lat, lon)
    np.testing.assert_allclose(jac[:, 2] - earth.normal_gravity_dlat(lat, 0.0), d_lat, atol=0.03 * np.abs(d_lat).max())
    np.testing.assert_allclose(jac[:, 3], d_lon, atol=0.03 * np.abs(d_lon).max())


def test_outside_the_map_is_flagged():
    map_db = _plane_map()
    z, jac, inside = gravity_residual(map_db, np.deg2rad(40.0), np.deg2rad(125.0), 0.0, 1.0, 1.0, 9.8)
    assert not inside and np.isnan(z)


def test_log_residuals():
    v = np.array([3.0, -4.0, 0.1])
    np.testing.assert_allclose(log_residual_enu(v, [2.5, -4.5]), [0.5, 0.5])
    c_bn = dcm_from_euler(0.7, 0.02, -0.03)
    q = quat_from_dcm(c_bn)
    z, jac_v, jac_phi = log_residual_body(q, v, [0.0, 0.0])
    np.testing.assert_allclose(z, (c_bn.T @ v)[:2])
    # Jacobians by finite differences: velocity, and phi through C_b^n' = exp(-[phi x]) C_b^n.
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-6
        dz = (log_residual_body(q, v + e, [0, 0])[0] - log_residual_body(q, v - e, [0, 0])[0]) / 2e-6
        np.testing.assert_allclose(dz, jac_v[:, i], atol=1e-8)
        qp = quat_from_dcm(rotvec_to_dcm(-e) @ c_bn)
        qm = quat_from_dcm(rotvec_to_dcm(e) @ c_bn)
        dz = (log_residual_body(qp, v, [0, 0])[0] - log_residual_body(qm, v, [0, 0])[0]) / 2e-6
        np.testing.assert_allclose(dz, jac_phi[:, i], atol=1e-7)


def test_depth_residual():
    assert depth_residual(-10.0, -12.5) == pytest.approx(2.5)


def test_map_error_transition_is_stationary_gauss_markov():
    """phi = exp(-d / L) and phi^2 sigma^2 + sigma_w^2 = sigma^2 at any distance (the process
    keeps its variance); a seeded chain of 20-m steps has the model's variance and an
    autocorrelation of 1/e at one correlation length."""
    from gravnav_fg.measurements import MapErrorModel

    model = MapErrorModel(sigma_mgal=4.0, length_km=3.0)
    d = np.array([0.0, 20.0, 3000.0, 1e6])
    phi, sigma_w = model.transition(d)
    np.testing.assert_allclose(phi, np.exp(-d / 3000.0), rtol=1e-12)
    np.testing.assert_allclose(phi**2 * model.sigma_m_s2**2 + sigma_w**2, model.sigma_m_s2**2, rtol=1e-12)
    assert sigma_w[0] == 0.0 and not MapErrorModel().enabled and model.enabled
    rng = np.random.default_rng(5)
    step_phi, step_w = model.transition(20.0)
    chains = np.empty((200, 2000))
    chains[:, 0] = model.sigma_m_s2 * rng.standard_normal(200)
    for i in range(1, chains.shape[1]):
        chains[:, i] = step_phi * chains[:, i - 1] + step_w * rng.standard_normal(200)
    assert abs(chains.std() / model.sigma_m_s2 - 1.0) < 0.05
    lag = 150                                             # 150 x 20 m = one correlation length
    corr = np.mean(chains[:, :-lag] * chains[:, lag:]) / model.sigma_m_s2**2
    assert abs(corr - np.exp(-1.0)) < 0.05


def test_augment_appends_the_map_error_block_diagonally():
    """The navigation model's (phi, Q_d) with the map error appended as the last state: the
    block-diagonal pair scipy builds, bit for bit."""
    from scipy.linalg import block_diag

    from gravnav_fg.measurements import MapErrorModel

    model = MapErrorModel(sigma_mgal=4.0, length_km=3.0)
    rng = np.random.default_rng(2)
    phi, q_d = rng.standard_normal((10, 10)), rng.standard_normal((10, 10))
    phi_aug, q_aug, phi_m = model.augment(phi, q_d, 50.0)
    step_phi, step_w = model.transition(50.0)
    assert phi_m == step_phi
    np.testing.assert_array_equal(phi_aug, block_diag(phi, step_phi))
    np.testing.assert_array_equal(q_aug, block_diag(q_d, step_w**2))


def test_map_error_model_from_scenario_table():
    """``[estimator.map_error]`` gives the model; absent means off; an unknown key or a
    negative sigma is refused with the key named."""
    from _paper import paper_scenario
    from gravnav_fg.errors import ScenarioError
    from gravnav_fg.measurements import map_error_model_from_scenario

    assert not map_error_model_from_scenario(paper_scenario(60.0, map_error=False)).enabled
    model = map_error_model_from_scenario(
        paper_scenario(60.0, map_error=False, extra="\n[estimator.map_error]\nsigma_mgal = 2.5\nlength_km = 4.0\n"))
    assert (model.sigma_mgal, model.length_km) == (2.5, 4.0)
    for bad, key in (("sigma_mgal = -1.0", "estimator.map_error.sigma_mgal"),
                     ("sigma = 1.0", "estimator.map_error.sigma")):
        with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
            map_error_model_from_scenario(paper_scenario(60.0, map_error=False,
                                                         extra=f"\n[estimator.map_error]\n{bad}\n"))


def test_position_fix_residual_is_the_east_north_offset_in_metres():
    """Against the ECEF difference rotated into the fix's ENU frame (Groves 2013, Eq. (2.150)):
    equal within 1 cm for a 300-m offset (the second-order terms, d^2 / R, are mm), also across
    the 180-degree meridian."""
    lat0, h = np.deg2rad(31.0), -5.0
    for lon0 in (np.deg2rad(125.0), np.pi - 1e-6):
        fix = PositionFix(t_s=0.0, lat=lat0, lon=lon0, cov_en_m2=np.eye(2))
        lat, lon = lat0 + 200.0 / 6.37e6, lon0 + 250.0 / (6.37e6 * np.cos(lat0))
        d_ecef = np.subtract(earth.geodetic_to_ecef(lat, lon, h), earth.geodetic_to_ecef(fix.lat, fix.lon, h))
        expected = (earth.enu_to_ecef_matrix(fix.lat, fix.lon).T @ d_ecef)[:2]
        np.testing.assert_allclose(position_fix_residual(lat, lon, h, fix), expected, atol=1e-2)


def test_a_field_model_table_and_the_warning_for_another_map():
    """``model = "field"`` gives the spatial model with the same sigma and length (and the
    lattice keys); an unknown model is refused; a budget measured for another map warns."""
    from _paper import paper_scenario
    from gravnav_fg.errors import ScenarioError
    from gravnav_fg.gravity.mapdb import MapDatabase
    from gravnav_fg.measurements import map_error_model_from_scenario

    table = "\n[estimator.map_error]\nsigma_mgal = 2.5\nlength_km = 4.0\nmodel = \"field\"\nnode_spacing_km = 1.2\n"
    model = map_error_model_from_scenario(paper_scenario(60.0, map_error=False, extra=table))
    field = model.field()
    assert (field.sigma_mgal, field.length_km, field.node_spacing_km) == (2.5, 4.0, 1.2)
    assert model.transition(100.0)[0] == pytest.approx(np.exp(-0.025))       # the along-track form stays
    assert map_error_model_from_scenario(paper_scenario(60.0)).field() is None
    with pytest.raises(ScenarioError, match=r"estimator\.map_error\.model"):
        map_error_model_from_scenario(paper_scenario(60.0, map_error=False,
                                                     extra=table.replace('"field"', '"grid"')))
    map_db = MapDatabase(np.arange(3.0), np.arange(3.0), np.zeros((3, 3)))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.check_map(map_db)                                                   # no identity: silent
        replace_identity = type(model)(**{**model.__dict__, "map_identity": map_db.identity})
        replace_identity.check_map(map_db)
    with pytest.warns(UserWarning, match="measured for map 0123456789abcdef"):
        type(model)(**{**model.__dict__, "map_identity": "0123456789abcdef"}).check_map(map_db)
