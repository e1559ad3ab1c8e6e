"""Attitude representations: Euler angles, direction cosine matrices, quaternions.

Conventions: body x right, y forward, z up; heading psi clockwise from
north, pitch theta nose-up positive, roll gamma right-wing-down positive, and

    C_b^n = R3(-psi) R1(theta) R2(gamma)

with R1, R2, R3 the active rotations about x, y, z. Quaternions are scalar-first
``[w, x, y, z]`` and represent C_b^n. Batch functions are vectorized over leading axes; the
``*_single`` functions are numba-jitted scalar kernels for the strapdown loops
(tuples in and out).
"""

import numpy as np
from numba import njit


def dcm_from_euler(heading, pitch, roll):
    """C_b^n from heading, pitch, roll (rad); returns shape ``broadcast.shape + (3, 3)``."""
    psi, th, ga = np.broadcast_arrays(*(np.asarray(a, float) for a in (heading, pitch, roll)))
    sp, cp = np.sin(psi), np.cos(psi)
    st, ct = np.sin(th), np.cos(th)
    sg, cg = np.sin(ga), np.cos(ga)
    return np.stack([
        np.stack([cp * cg + sp * st * sg, sp * ct, cp * sg - sp * st * cg], -1),
        np.stack([-sp * cg + cp * st * sg, cp * ct, -sp * sg - cp * st * cg], -1),
        np.stack([-ct * sg, st, ct * cg], -1),
    ], -2)


def euler_from_dcm(c_bn):
    """Heading in [0, 2 pi), pitch and roll (rad) from C_b^n (inverse of :func:`dcm_from_euler`)."""
    c_bn = np.asarray(c_bn, float)
    pitch = np.arcsin(np.clip(c_bn[..., 2, 1], -1.0, 1.0))
    heading = np.mod(np.arctan2(c_bn[..., 0, 1], c_bn[..., 1, 1]), 2.0 * np.pi)
    roll = np.arctan2(-c_bn[..., 2, 0], c_bn[..., 2, 2])
    return heading, pitch, roll


def quat_from_dcm(c):
    """Unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix; vectorized, numerically robust."""
    c = np.asarray(c, float)
    tr = np.trace(c, axis1=-2, axis2=-1)
    # Four candidate squared components; use the largest for the division (Shepperd's method).
    cand = np.stack([1.0 + tr,
                     1.0 + 2.0 * c[..., 0, 0] - tr,
                     1.0 + 2.0 * c[..., 1, 1] - tr,
                     1.0 + 2.0 * c[..., 2, 2] - tr], -1)
    k = np.argmax(cand, axis=-1)
    big = 0.5 * np.sqrt(np.take_along_axis(cand, k[..., None], -1)[..., 0])
    d32, d13, d21 = c[..., 2, 1] - c[..., 1, 2], c[..., 0, 2] - c[..., 2, 0], c[..., 1, 0] - c[..., 0, 1]
    s01, s02, s12 = c[..., 0, 1] + c[..., 1, 0], c[..., 0, 2] + c[..., 2, 0], c[..., 1, 2] + c[..., 2, 1]
    q = np.empty(c.shape[:-2] + (4,))
    rows = {
        0: (big, d32 / (4 * big), d13 / (4 * big), d21 / (4 * big)),
        1: (d32 / (4 * big), big, s01 / (4 * big), s02 / (4 * big)),
        2: (d13 / (4 * big), s01 / (4 * big), big, s12 / (4 * big)),
        3: (d21 / (4 * big), s02 / (4 * big), s12 / (4 * big), big),
    }
    for idx, comps in rows.items():
        q = np.where((k == idx)[..., None], np.stack(comps, -1), q)
    return q * np.where(q[..., :1] < 0.0, -1.0, 1.0)


def dcm_from_quat(q):
    """Rotation matrix of a unit quaternion [w, x, y, z]; vectorized over leading axes."""
    q = np.asarray(q, float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def skew(v):
    """Cross-product matrix [v x] of vectors v (shape (..., 3))."""
    v = np.asarray(v, float)
    if v.ndim == 1:
        return skew_single(v)
    zero = np.zeros(v.shape[:-1])
    return np.stack([np.stack([zero, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], zero, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], zero], -1)], -2)


def rotvec_to_dcm(rv):
    """Rodrigues' formula: rotation matrix exp([rv x]) of rotation vectors (..., 3)."""
    rv = np.asarray(rv, float)
    ang = np.linalg.norm(rv, axis=-1)[..., None, None]
    k = skew(rv)
    small = ang < 1e-8
    safe = np.where(small, 1.0, ang)
    a = np.where(small, 1.0 - ang**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - ang**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


# The ``*_single`` kernels take quaternions and vectors as tuples or arrays and return tuples
# (values on the stack, so the strapdown loops allocate nothing per sample); ``np.array`` of a
# result is the array.

@njit(cache=True)
def skew_single(v):
    """:func:`skew` of one vector (3,) (numba kernel)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@njit(cache=True)
def cross_single(a, b):
    """Cross product a x b of two 3-vectors."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def quat_multiply_single(p, q):
    """Hamilton product p * q of two quaternions [w, x, y, z]."""
    return (p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
            p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
            p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
            p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0])


@njit(cache=True)
def quat_normalize_single(q):
    """q / |q|."""
    norm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


@njit(cache=True)
def quat_from_rotvec_single(rv):
    """Quaternion [cos(a/2), sin(a/2) u] of a rotation vector a u (series for small a)."""
    a2 = rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2]
    if a2 < 1e-12:
        c = 1.0 - a2 / 8.0
        s = 0.5 - a2 / 48.0
    else:
        a = np.sqrt(a2)
        c = np.cos(0.5 * a)
        s = np.sin(0.5 * a) / a
    return (c, s * rv[0], s * rv[1], s * rv[2])


@njit(cache=True)
def rotvec_from_quat_single(q):
    """Rotation vector (angle in [0, pi]) of a unit quaternion [w, x, y, z] (series for small
    angles); the inverse of :func:`quat_from_rotvec_single`."""
    sign = -1.0 if q[0] < 0.0 else 1.0
    w, sin_half = sign * q[0], np.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    scale = 2.0 / w if sin_half < 1e-12 else 2.0 * np.arctan2(sin_half, w) / sin_half
    return (sign * scale * q[1], sign * scale * q[2], sign * scale * q[3])


@njit(cache=True)
def quat_rotate_single(q, v):
    """C v, C the rotation matrix of the unit quaternion q = [w, x, y, z]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ((1 - 2 * (y * y + z * z)) * v[0] + 2 * (x * y - w * z) * v[1] + 2 * (x * z + w * y) * v[2],
            2 * (x * y + w * z) * v[0] + (1 - 2 * (x * x + z * z)) * v[1] + 2 * (y * z - w * x) * v[2],
            2 * (x * z - w * y) * v[0] + 2 * (y * z + w * x) * v[1] + (1 - 2 * (x * x + y * y)) * v[2])


@njit(cache=True)
def dcm_from_quat_single(q):
    """Rotation matrix (3, 3) array of one unit quaternion [w, x, y, z] (its columns rotate the
    axes, :func:`quat_rotate_single`)."""
    c0 = quat_rotate_single(q, (1.0, 0.0, 0.0))
    c1 = quat_rotate_single(q, (0.0, 1.0, 0.0))
    c2 = quat_rotate_single(q, (0.0, 0.0, 1.0))
    return np.array([[c0[0], c1[0], c2[0]], [c0[1], c1[1], c2[1]], [c0[2], c1[2], c2[2]]])
