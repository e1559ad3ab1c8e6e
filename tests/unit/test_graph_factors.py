"""Graph measurement factors: Jacobians against numerical differentiation, and the gravity
factor's Jacobian mapped to (v_E, v_N, phi, lambda) against the EKF's H_g."""

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative21, numericalDerivative22

from gravnav_fg import earth, measurements
from gravnav_fg.attitude import dcm_from_euler, dcm_from_quat, quat_from_dcm
from gravnav_fg.graph import factors
from gravnav_fg.graph.preintegration import navstate_from_geodetic
from gravnav_fg.gravity.mapdb import MapDatabase

X0, V0 = gtsam.symbol("x", 0), gtsam.symbol("v", 0)
LAT0, LON0 = 30.7, 124.2


def random_map(rng, smooth):
    """A 0.05-deg map around (LAT0, LON0): random values, or a plane in (lat, lon) (on which
    the plane-fit gradient is the exact derivative of the bilinear lookup)."""
    lat = LAT0 - 1.0 + 0.05 * np.arange(41)
    lon = LON0 - 1.0 + 0.05 * np.arange(41)
    if smooth:
        values = 3.0 + 40.0 * (lat[:, None] - LAT0) - 25.0 * (lon[None, :] - LON0)
    else:
        values = 20.0 * rng.standard_normal((lat.size, lon.size))
    return MapDatabase(lat, lon, values)


def random_state(rng):
    """(lat, lon, h, v_enu, q_bn) near the map's centre with a random attitude."""
    lat = np.radians(LAT0 + rng.uniform(-0.5, 0.5))
    lon = np.radians(LON0 + rng.uniform(-0.5, 0.5))
    h = rng.uniform(-200.0, 0.0)
    v_enu = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-1, 1)])
    q_bn = quat_from_dcm(dcm_from_euler(rng.uniform(0, 2 * np.pi), rng.uniform(-0.3, 0.3),
                                        rng.uniform(-0.3, 0.3)))
    return lat, lon, h, v_enu, q_bn


def pose_vel(state):
    ns = navstate_from_geodetic(*state)
    return ns.pose(), ns.velocity()


def check_numerical(error_fn, pose, vel, delta=1e-3, rtol=1e-5):
    """Analytic Jacobians of ``error_fn(pose, vel)`` against gtsam's numericalDerivative."""
    err, (j_pose, j_vel) = error_fn(pose, vel)
    f = lambda p, v: np.asarray(error_fn(p, v)[0], float)
    num_pose = numericalDerivative21(f, pose, vel, delta)
    num_vel = numericalDerivative22(f, pose, vel, delta)
    scale = max(np.abs(num_pose).max(), np.abs(num_vel).max())
    np.testing.assert_allclose(j_pose, num_pose, rtol=rtol, atol=rtol * scale)
    np.testing.assert_allclose(j_vel, num_vel, rtol=rtol, atol=rtol * scale)
    return err


def test_geodetic_jacobian_against_finite_differences():
    rng = np.random.default_rng(1)
    for _ in range(5):
        pose, vel = pose_vel(random_state(rng))
        q, jac = factors.geodetic_jacobian(pose, vel)
        steps = np.array([1e-4] * 3 + [10.0] * 3 + [1e-2] * 3)
        for i, step in enumerate(steps):
            d = np.zeros(9)
            d[i] = step
            qp, _ = factors.geodetic_jacobian(pose.retract(d[:6]), vel + d[6:])
            qm, _ = factors.geodetic_jacobian(pose.retract(-d[:6]), vel - d[6:])
            num = (qp - qm) / (2 * step)
            scale = np.abs(jac).max(axis=1) + 1e-30
            assert np.all(np.abs(num - jac[:, i]) <= 1e-6 * scale), (i, num, jac[:, i])
        # the quantities themselves: geodetic position and ENU velocity of the state
        lat, lon, h = earth.ecef_to_geodetic(*pose.translation())
        assert np.allclose(q[3:], [lat, lon, h], rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["log_enu", "log_body", "depth"])
def test_factor_jacobians_numerical(name):
    rng = np.random.default_rng(2)
    fn = {"log_enu": factors.log_enu_error, "log_body": factors.log_body_error,
          "depth": factors.depth_error}[name]
    reading = {"log_enu": np.array([3.0, -4.0]), "log_body": np.array([0.5, 12.0]),
               "depth": -30.0}[name]
    for _ in range(5):
        state = random_state(rng)
        pose, vel = pose_vel(state)
        err = check_numerical(lambda p, v: fn(p, v, reading), pose, vel)
        lat, lon, h, v_enu, q_bn = state
        expected = {"log_enu": v_enu[:2] - reading,
                    "log_body": (dcm_from_quat(q_bn).T @ v_enu)[:2] - reading,
                    "depth": np.array([h - reading])}[name]
        np.testing.assert_allclose(err, expected, atol=1e-9)


def test_position_fix_factor_jacobian_numerical():
    """The fix 300 m off: the residual's own Jacobian is taken constant, which is exact to
    d / R ~ 5e-5 of it."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        state = random_state(rng)
        lat, lon, h = state[:3]
        fix = measurements.PositionFix(t_s=0.0, lat=lat - 250.0 / 6.37e6, lon=lon + 170.0 / (6.37e6 * np.cos(lat)),
                                       cov_en_m2=np.eye(2))
        pose, vel = pose_vel(state)
        err = check_numerical(lambda p, v: factors.position_fix_error(p, v, fix), pose, vel, rtol=1e-4)
        np.testing.assert_allclose(err, measurements.position_fix_residual(lat, lon, h, fix), atol=1e-6)
        np.testing.assert_allclose(err, [-170.0, 250.0], rtol=1e-2)


def test_gravity_factor_jacobian_numerical_on_plane_map():
    """On a plane map the plane-fit gradient is the derivative of the lookup, so the
    analytic Jacobian (via H_g) must equal numerical differentiation of Z_g, including the
    height and transport-rate terms."""
    rng = np.random.default_rng(3)
    map_db = random_map(rng, smooth=True)
    for _ in range(5):
        pose, vel = pose_vel(random_state(rng))
        err = check_numerical(lambda p, v: factors.gravity_error(map_db, p, v, 9.79), pose, vel,
                              rtol=1e-6)
        assert err.shape == (1,) and err[0] != 0.0


def test_gravity_jacobian_maps_to_ekf_hg():
    """d Z_g / d tangent, mapped to (v_E, v_N, phi, lambda) at fixed attitude C_b^n, height and
    v_U, equals measurements' H_g entries at random states (1e-6 relative)."""
    rng = np.random.default_rng(4)
    map_db = random_map(rng, smooth=False)
    g_meas = 9.7935
    for _ in range(10):
        lat, lon, h, v_enu, q_bn = random_state(rng)
        pose, vel = pose_vel((lat, lon, h, v_enu, q_bn))
        _, jac4_fac, _, jac, inside = factors.gravity_terms(map_db, pose, vel, g_meas)
        assert inside

        def tangent(p):
            ve, vn, la, lo = p
            ns = navstate_from_geodetic(la, lo, h, np.array([ve, vn, v_enu[2]]), q_bn)
            return np.concatenate([pose.localCoordinates(ns.pose()), ns.velocity() - vel])

        p0 = np.array([v_enu[0], v_enu[1], lat, lon])
        steps = np.array([1e-3, 1e-3, 1e-6, 1e-6])  # 1e-6 rad ~ 6 m: rounding-limited below
        t_map = np.stack([(tangent(p0 + s * e) - tangent(p0 - s * e)) / (2 * s)
                          for s, e in zip(steps, np.eye(4))], -1)
        mapped = (jac @ t_map)[0]
        _, jac4, _ = measurements.gravity_residual(map_db, lat, lon, h, v_enu[0], v_enu[1], g_meas)
        np.testing.assert_allclose(mapped, jac4, rtol=1e-6, atol=0)
        np.testing.assert_allclose(jac4_fac, jac4, rtol=1e-9)


def test_gravity_error_is_paper_zg_and_inactive_outside_map():
    rng = np.random.default_rng(5)
    map_db = random_map(rng, smooth=False)
    lat, lon, h, v_enu, q_bn = random_state(rng)
    pose, vel = pose_vel((lat, lon, h, v_enu, q_bn))
    err, _ = factors.gravity_error(map_db, pose, vel, 9.79)
    g_y, _ = map_db.anomaly(lat, lon)
    z = g_y - (9.79 - earth.normal_gravity(lat, h) + earth.eotvos(lat, h, v_enu[0], v_enu[1]))
    assert err[0] == pytest.approx(z, abs=1e-12)
    far, vel_far = pose_vel((np.radians(10.0), lon, h, v_enu, q_bn))
    err, (j_pose, j_vel) = factors.gravity_error(map_db, far, vel_far, 9.79)
    assert err[0] == 0.0 and not j_pose.any() and not j_vel.any()


def test_custom_factor_whitening_and_freeze():
    """The CustomFactor wrapper whitens by sigma; a frozen (native) copy reproduces the
    linearization at its point and the factor's error to first order nearby."""
    rng = np.random.default_rng(6)
    map_db = random_map(rng, smooth=True)
    pose, vel = pose_vel(random_state(rng))
    values = gtsam.Values()
    values.insert(X0, pose)
    values.insert(V0, vel)
    sigma = 5e-5
    fac = factors.gravity_factor(X0, V0, map_db, 9.79, factors.noise_model(1, sigma))
    err, (j_pose, _) = factors.gravity_error(map_db, pose, vel, 9.79)
    lin = fac.linearize(values)
    a, b = lin.jacobian()
    np.testing.assert_allclose(a[0, :6], j_pose[0] / sigma, rtol=1e-12)
    assert fac.error(values) == pytest.approx(0.5 * (err[0] / sigma) ** 2, rel=1e-12)
    frozen = factors.freeze(fac, values)
    assert frozen.error(values) == pytest.approx(fac.error(values), rel=1e-9)
    moved = gtsam.Values()
    moved.insert(X0, pose.retract(np.array([0, 0, 0, 30.0, -20.0, 1.0])))
    moved.insert(V0, vel + np.array([0.2, -0.1, 0.0]))
    assert frozen.error(moved) == pytest.approx(fac.error(moved), rel=1e-3)
    assert abs(frozen.error(moved) - fac.error(values)) > 1e-3 * fac.error(values)
    # frozen at values holding other keys too: the same factor (its point holds its own keys only)
    more = gtsam.Values(values)
    more.insert(gtsam.symbol("b", 0), gtsam.imuBias.ConstantBias())
    more.insert(gtsam.symbol("m", 0), np.ones(1))
    assert factors.freeze(fac, more).serialize() == frozen.serialize()


def test_a_custom_factor_kept_evaluation_follows_the_values():
    """A factor evaluated at A, then B, then A again gives at each point what a fresh factor
    gives there (error and linearization): its kept last evaluation is never stale."""
    rng = np.random.default_rng(8)
    map_db = random_map(rng, smooth=True)
    pose, vel = pose_vel(random_state(rng))
    points = []
    for shift, dv in ((np.zeros(6), np.zeros(3)), (np.array([0, 0, 1e-3, 40.0, -25.0, 2.0]), np.array([0.3, 0, 0]))):
        values = gtsam.Values()
        values.insert(X0, pose.retract(shift))
        values.insert(V0, vel + dv)
        points.append(values)
    make = lambda: factors.gravity_factor(X0, V0, map_db, 9.79, factors.noise_model(1, 5e-5))  # noqa: E731
    kept = make()
    for values in (points[0], points[1], points[0], points[1]):
        fresh = make()
        assert kept.error(values) == fresh.error(values)
        np.testing.assert_array_equal(kept.linearize(values).jacobian()[0], fresh.linearize(values).jacobian()[0])
    assert kept.error(points[0]) != kept.error(points[1])


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_robust_kernels_down_weight_outliers_only(robust):
    gaussian, kernel = factors.noise_model(2, 0.8), factors.noise_model(2, 0.8, robust)
    state = navstate_from_geodetic(np.deg2rad(30.7), np.deg2rad(124.2), 0.0, np.zeros(3), np.array([1.0, 0, 0, 0]))
    values = gtsam.Values()
    values.insert(X0, state.pose())
    values.insert(V0, state.velocity())
    for residual_sigmas, close in ((0.3, True), (60.0, False)):
        v_log = np.array([0.8 * residual_sigmas, 0.0])
        plain = factors.log_enu_factor(X0, V0, v_log, gaussian).error(values)
        robust_error = factors.log_enu_factor(X0, V0, v_log, kernel).error(values)
        if close:
            assert robust_error == pytest.approx(plain, rel=0.05)
        else:
            assert robust_error < 0.1 * plain


def test_gravity_factor_with_map_error_state():
    """With the map-error key the factor's error is Z_g - m, its m Jacobian -1 (numerical
    check of all three blocks through the custom factor's whitened linearization), and it is
    inactive (zero error and Jacobians) outside the map."""
    rng = np.random.default_rng(4)
    map_db = random_map(rng, smooth=True)
    m_key = gtsam.symbol("m", 0)
    sigma = 5.0 * earth.MGAL
    factor = factors.gravity_factor(X0, V0, map_db, 9.79, gtsam.noiseModel.Isotropic.Sigma(1, sigma),
                                    map_error_key=m_key)
    for _ in range(3):
        pose, vel = pose_vel(random_state(rng))
        m = np.array([rng.normal(0.0, 4.0) * earth.MGAL])
        z = factors.gravity_error(map_db, pose, vel, 9.79)[0]
        values = gtsam.Values()
        values.insert(X0, pose)
        values.insert(V0, vel)
        values.insert(m_key, m)
        np.testing.assert_allclose(factor.unwhitenedError(values), z - m, rtol=1e-12)
        a, b = factor.linearize(values).jacobian()
        np.testing.assert_allclose(a[:, 9] * sigma, [-1.0], rtol=1e-12)
        f = lambda p, v: factors.gravity_map_error(map_db, p, v, m, 9.79)[0]
        check_numerical(lambda p, v: (f(p, v), factors.gravity_map_error(map_db, p, v, m, 9.79)[1][:2]),
                        pose, vel, rtol=1e-6)
    outside = pose_vel((np.radians(LAT0 + 5.0), np.radians(LON0), 0.0, np.zeros(3), np.array([1.0, 0, 0, 0])))
    err, jac = factors.gravity_map_error(map_db, *outside, np.array([1e-5]), 9.79)
    assert err[0] == 0.0 and not any(np.any(j) for j in jac)


def test_map_error_link_and_prior_are_the_gauss_markov_model():
    """The link factor's whitened error is (m1 - phi m0) / sigma_w and the prior's m / sigma,
    at any values (exactly linear)."""
    k0, k1 = gtsam.symbol("m", 0), gtsam.symbol("m", 1)
    model = measurements.MapErrorModel(sigma_mgal=4.0, length_km=3.0)
    phi, sigma_w = model.transition(500.0)
    link, prior = factors.map_error_factor(k0, k1, phi, sigma_w), factors.map_error_prior(k0, model.sigma_m_s2)
    values = gtsam.Values()
    values.insert(k0, np.array([3e-5]))
    values.insert(k1, np.array([-2e-5]))
    np.testing.assert_allclose(2 * link.error(values), ((-2e-5 - phi * 3e-5) / sigma_w) ** 2, rtol=1e-12)
    np.testing.assert_allclose(2 * prior.error(values), (3e-5 / model.sigma_m_s2) ** 2, rtol=1e-12)


def test_gravity_field_factor_jacobians_numerical():
    """The field gravity factor's pose, velocity and node Jacobians against numerical
    derivatives, at points inside and outside the cell its nodes span (the weights then
    extrapolate), on a plane map (where the map's gradient is its lookup's derivative);
    the error is the plain gravity factor's minus the interpolated node values."""
    from gravnav_fg.gravity.error_field import NodeLattice

    rng = np.random.default_rng(11)
    map_db = random_map(rng, smooth=True)
    lattice = NodeLattice(np.radians(LAT0), np.radians(LON0), 1000.0)
    for _ in range(4):
        state = random_state(rng)
        pose, vel = pose_vel(state)
        corners = lattice.cell(state[0], state[1]) + rng.integers(-1, 2, size=2)   # the cell or a neighbour
        nodes = [np.array([v]) for v in 5e-5 * rng.standard_normal(4)]
        g = earth.normal_gravity(state[0], state[2]) + 1e-4 * rng.standard_normal()
        err = check_numerical(lambda p, v: (lambda e, j: (e, j[:2]))(
            *factors.gravity_field_error(map_db, p, v, nodes, lattice, corners, g)), pose, vel, rtol=2e-5)
        _, jac = factors.gravity_field_error(map_db, pose, vel, nodes, lattice, corners, g)
        for c in range(4):
            step = 1e-7
            up = [n + (step if i == c else 0.0) for i, n in enumerate(nodes)]
            down = [n - (step if i == c else 0.0) for i, n in enumerate(nodes)]
            numerical = (factors.gravity_field_error(map_db, pose, vel, up, lattice, corners, g)[0]
                         - factors.gravity_field_error(map_db, pose, vel, down, lattice, corners, g)[0]) / (2 * step)
            np.testing.assert_allclose(jac[2 + c], numerical[None, :], rtol=1e-6)
        weights, _ = lattice.bilinear(corners, state[0], state[1])
        plain = factors.gravity_error(map_db, pose, vel, g)[0]
        np.testing.assert_allclose(err, plain - weights @ np.concatenate(nodes), rtol=1e-12)


def test_linear_vector_factor_is_its_weighted_sum():
    keys = [gtsam.symbol("n", i) for i in range(5)]
    coefficients = np.array([4.3, -1.0, -1.0, -1.0, -1.0])
    factor = factors.linear_vector_factor(keys, coefficients)
    values = gtsam.Values()
    x = np.array([0.3, -0.2, 0.5, 0.1, -0.7])
    for key, v in zip(keys, x):
        values.insert(key, np.array([v]))
    np.testing.assert_allclose(2 * factor.error(values), (coefficients @ x) ** 2, rtol=1e-12)
    linear = factor.linearize(values)
    a, b = linear.jacobian()
    np.testing.assert_allclose(a, coefficients[None, :], rtol=1e-12)
    np.testing.assert_allclose(b, [-(coefficients @ x)], rtol=1e-12)
