"""Sensor specifications -> noise parameters in SI: the one place these conversions live.

The simulator (:mod:`gravnav_fg.sensors`), the EKF and the factor-graph smoother all take
their noise parameters from here, so the truth and the estimators cannot disagree on units.

Specifications are written the way navigation engineers write them (scenario.py): gyro bias
in deg/h, angle random walk in deg/sqrt(h), accelerometer bias in micro-g, velocity random
walk in micro-g/sqrt(Hz), misalignment in arcsec, scale factor in ppm, gravity in mGal.

White-noise densities are returned as two-sided power spectral densities ``q`` such that a
sample integrated over ``dt`` seconds has variance ``q * dt`` (gyro: rad^2/s; accelerometer:
(m/s^2)^2/Hz = (m/s)^2/s), i.e. the continuous-time white-noise intensities of the paper's
G(t) W(t) in Eq. (1).
"""

import math
from dataclasses import dataclass

from .earth import MGAL

#: One micro-g in m/s^2 (standard gravity 9.80665 m/s^2, CGPM 1901).
UG = 9.80665e-6
#: One degree in rad.
DEG = math.pi / 180.0
#: One deg/h in rad/s.
DEG_H = DEG / 3600.0
#: One deg/sqrt(h) in rad/sqrt(s): sqrt(h) = 60 sqrt(s).
DEG_SQRT_H = DEG / 60.0
#: One arc second in rad.
ARCSEC = DEG / 3600.0
#: One part per million.
PPM = 1e-6

__all__ = ["UG", "DEG", "DEG_H", "DEG_SQRT_H", "ARCSEC", "PPM", "MGAL",
           "gyro_white_psd", "accel_white_psd", "gyro_markov", "accel_markov",
           "gyro_bias_total_sigma", "accel_bias_total_sigma", "log_sigma", "gravity_sigma",
           "depth_sigma", "ImuNoise", "NOISE_FLOOR", "imu_noise"]


def gyro_white_psd(spec):
    """Gyro white-noise PSD (rad^2/s) from the angle random walk of a ``GyroSpec``."""
    return (spec.arw_deg_sqrt_h * DEG_SQRT_H) ** 2


def accel_white_psd(spec):
    """Accelerometer white-noise PSD ((m/s^2)^2/Hz) from the velocity random walk of an
    ``AccelSpec``."""
    return (spec.vrw_ug_sqrt_hz * UG) ** 2


def gyro_markov(spec):
    """First-order Gauss-Markov gyro error of a ``GyroSpec``: (sigma in rad/s, tau in s)."""
    return spec.markov_sigma_deg_h * DEG_H, spec.markov_tau_s


def accel_markov(spec):
    """First-order Gauss-Markov accelerometer error of an ``AccelSpec``: (sigma in m/s^2,
    tau in s)."""
    return spec.markov_sigma_ug * UG, spec.markov_tau_s


def gyro_bias_total_sigma(spec):
    """1-sigma of the gyro bias an estimator does not know at start (rad/s).

    The root sum of squares of the deterministic bias (unknown to the estimator), the
    run-to-run random constant and the stationary Gauss-Markov sigma of a ``GyroSpec``.
    """
    return math.sqrt(spec.bias_deg_h**2 + spec.random_constant_deg_h**2
                     + spec.markov_sigma_deg_h**2) * DEG_H


def accel_bias_total_sigma(spec):
    """1-sigma of the accelerometer bias an estimator does not know at start (m/s^2); see
    :func:`gyro_bias_total_sigma`."""
    return math.sqrt(spec.bias_ug**2 + spec.random_constant_ug**2 + spec.markov_sigma_ug**2) * UG


def log_sigma(spec):
    """Speed-log white noise, 1-sigma per component and sample (m/s), of a ``LogSpec``."""
    return spec.white_m_s


def gravity_sigma(grav_spec, map_config):
    """1-sigma of the gravity measurement residual Z_g, paper Eq. (2)-(3) (m/s^2).

    V_g combines the gravimeter's white noise and the map's production error (white and
    correlated parts of a :class:`gravnav_fg.gravity.production.MapSpec`): sqrt(white^2 + map_white^2 + map_correlated^2).
    """
    return math.hypot(grav_spec.white_mgal, map_config.white_error_mgal,
                      map_config.correlated_error_mgal) * MGAL


def depth_sigma(spec):
    """Depth/height sensor white noise, 1-sigma per sample (m), of a ``DepthSpec``."""
    return spec.white_m


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise of the estimators that carry IMU bias states, all SI
    (GTSAM's parameter conventions).

    Attributes
    ----------
    gyro_psd : float
        Gyro white-noise PSD, rad^2/s (angle random walk squared).
    accel_psd : float
        Accelerometer white-noise PSD, (m/s^2)^2/Hz (velocity random walk squared).
    gyro_bias_rw_psd, accel_bias_rw_psd : float
        Bias random-walk PSDs, rad^2/s^3 and (m/s^2)^2/s: the driving noise 2 sigma^2/tau of
        the first-order Gauss-Markov errors (the graph models them as random walks).
    gyro_bias_sigma, accel_bias_sigma : float
        1-sigma of the initial bias prior, rad/s and m/s^2.
    integration_psd : float
        GTSAM's integration (position) noise PSD, m^2/s^3.
    """

    gyro_psd: float
    accel_psd: float
    gyro_bias_rw_psd: float
    accel_bias_rw_psd: float
    gyro_bias_sigma: float
    accel_bias_sigma: float
    integration_psd: float = 1e-12


#: Lower limits applied to :class:`ImuNoise` so that error-free specifications still give
#: finite information (GTSAM needs positive-definite covariances): ARW 1e-6 deg/sqrt(h),
#: VRW 0.01 micro-g/sqrt(Hz), bias random walks of 1e-5 deg/h and 0.01 micro-g per sqrt(h),
#: bias priors of 1e-4 deg/h and 0.1 micro-g.
NOISE_FLOOR = ImuNoise(
    gyro_psd=(1e-6 * DEG_SQRT_H) ** 2,
    accel_psd=(0.01 * UG) ** 2,
    gyro_bias_rw_psd=(1e-5 * DEG_H) ** 2 / 3600.0,
    accel_bias_rw_psd=(0.01 * UG) ** 2 / 3600.0,
    gyro_bias_sigma=1e-4 * DEG_H,
    accel_bias_sigma=0.1 * UG,
)


def imu_noise(imu_spec, floor=NOISE_FLOOR):
    """The :class:`ImuNoise` of a scenario ``ImuSpec``: what the factor graph's
    CombinedImuFactor and the equal-model EKF (``ekf-full``) both use.

    Each value is at least the corresponding value of ``floor``.
    """
    g_sigma, g_tau = gyro_markov(imu_spec.gyro)
    a_sigma, a_tau = accel_markov(imu_spec.accel)
    return ImuNoise(
        gyro_psd=max(gyro_white_psd(imu_spec.gyro), floor.gyro_psd),
        accel_psd=max(accel_white_psd(imu_spec.accel), floor.accel_psd),
        gyro_bias_rw_psd=max(2.0 * g_sigma**2 / g_tau, floor.gyro_bias_rw_psd),
        accel_bias_rw_psd=max(2.0 * a_sigma**2 / a_tau, floor.accel_bias_rw_psd),
        gyro_bias_sigma=max(gyro_bias_total_sigma(imu_spec.gyro), floor.gyro_bias_sigma),
        accel_bias_sigma=max(accel_bias_total_sigma(imu_spec.accel), floor.accel_bias_sigma),
        integration_psd=floor.integration_psd,
    )
