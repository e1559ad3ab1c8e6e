"""Attitude conventions and representation round trips."""

import numpy as np
import pytest

from gravnav_fg import attitude as att


def test_heading_is_clockwise_from_north():
    fwd = np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(att.dcm_from_euler(0.0, 0.0, 0.0) @ fwd, [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(att.dcm_from_euler(np.pi / 2, 0.0, 0.0) @ fwd, [1, 0, 0], atol=1e-15)
    ne = att.dcm_from_euler(np.pi / 4, 0.0, 0.0) @ fwd
    np.testing.assert_allclose(ne, [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-15)


def test_pitch_nose_up_and_roll_right_wing_down():
    c = att.dcm_from_euler(0.0, 0.1, 0.0)
    assert (c @ [0, 1, 0])[2] == pytest.approx(np.sin(0.1))
    c = att.dcm_from_euler(0.0, 0.0, 0.1)
    assert (c @ [1, 0, 0])[2] == pytest.approx(-np.sin(0.1))


def test_euler_round_trip_vectorized():
    rng = np.random.default_rng(0)
    psi = rng.uniform(0, 2 * np.pi, 500)
    th = rng.uniform(-1.4, 1.4, 500)
    ga = rng.uniform(-3.0, 3.0, 500)
    c = att.dcm_from_euler(psi, th, ga)
    assert c.shape == (500, 3, 3)
    out = att.euler_from_dcm(c)
    np.testing.assert_allclose(out[0], psi, atol=1e-10)
    np.testing.assert_allclose(out[1], th, atol=1e-10)
    np.testing.assert_allclose(out[2], ga, atol=1e-10)


def test_quaternion_dcm_round_trip_all_branches():
    rng = np.random.default_rng(1)
    rv = rng.normal(size=(1000, 3)) * rng.uniform(0, np.pi, (1000, 1))
    rv = np.vstack([rv, [[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi]]])
    c = att.rotvec_to_dcm(rv)
    q = att.quat_from_dcm(c)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(att.dcm_from_quat(q), c, atol=1e-14)
    assert np.all(q[:, 0] >= 0)


def test_single_kernels_agree_with_batch():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=3), rng.normal(size=3) * 0.3
    qa = att.quat_from_rotvec_single(a)
    qb = att.quat_from_rotvec_single(b)
    np.testing.assert_allclose(att.dcm_from_quat_single(qa), att.rotvec_to_dcm(a), atol=1e-14)
    prod = att.quat_multiply_single(qa, qb)
    np.testing.assert_allclose(att.dcm_from_quat_single(prod), att.rotvec_to_dcm(a) @ att.rotvec_to_dcm(b), atol=1e-14)
    tiny = np.array([1e-9, -2e-9, 3e-9])
    np.testing.assert_allclose(att.dcm_from_quat_single(att.quat_from_rotvec_single(tiny)),
                               att.rotvec_to_dcm(tiny), atol=1e-17)
    v = rng.normal(size=3)
    np.testing.assert_allclose(att.quat_rotate_single(qa, v), att.rotvec_to_dcm(a) @ v, atol=1e-14)
    np.testing.assert_allclose(att.cross_single(a, v), np.cross(a, v), atol=1e-15)
    np.testing.assert_allclose(att.quat_normalize_single(3.0 * np.array(qa)), qa, atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 1.0, 3.0, np.pi - 1e-6])
def test_rotation_vector_from_quaternion_inverts_its_inverse(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q = np.array(att.quat_from_rotvec_single(angle * axis))
    for sign in (1.0, -1.0):                          # q and -q are the same rotation
        np.testing.assert_allclose(att.rotvec_from_quat_single(sign * q), angle * axis, rtol=1e-12, atol=1e-20)


def test_skew_is_cross_product():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(att.skew(a) @ b, np.cross(a, b))
