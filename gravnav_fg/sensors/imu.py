"""Strapdown IMU error model: ideal increments -> measured increments.

Per triad (gyro or accelerometer; paper section 2.1 and its Fig. 1), the
measured rate over increment k is

    measured = (I + S + M) true + b + b_rc + x_gm[k] + white[k]

with

- ``b``: deterministic constant bias, the spec value on every axis;
- ``b_rc``: run-to-run random constant, N(0, sigma) per axis, drawn once per run;
- ``x_gm``: first-order Gauss-Markov process (sigma, tau) per axis
  (:mod:`gravnav_fg.sensors.gauss_markov`), held over each increment;
- ``white``: white noise of PSD q (gyro ARW, accelerometer VRW; :mod:`gravnav_fg.noise`), so
  the increment error has standard deviation sqrt(q dt);
- ``S = diag(s)``: scale-factor errors, ``M``: small-angle misalignment / non-orthogonality
  matrix (zero diagonal, six independent off-diagonal elements).

Reading of the specification: a scale factor of "100 ppm" and a misalignment of "10 arcsec
per axis" are 1-sigma values; each run draws the three scale-factor errors and the six
off-diagonal misalignment elements from N(0, spec). Increments are the rate integrated over
dt = 1 / rate_hz, so biases contribute ``b dt`` and the map (I + S + M) applies to the ideal
increment directly (it is linear).

Random draws come from the caller's generator in a fixed order (gyro then accelerometer;
per triad: random constant, scale factor, misalignment, Gauss-Markov, white noise), with
array sizes that do not depend on the spec values, so a run is reproducible bit for bit and
switching one error term off leaves the realization of the others unchanged.
"""

from dataclasses import dataclass

import numpy as np

from .. import noise
from .gauss_markov import gauss_markov

#: Off-diagonal positions of the misalignment matrix, in draw order.
OFF_DIAGONAL = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


@dataclass(frozen=True)
class TriadErrors:
    """The error realization of one triad, in SI (rad/s for gyros, m/s^2 for accelerometers).

    Attributes
    ----------
    bias : ndarray (3,)
        Deterministic constant bias plus the run-to-run random constant.
    random_constant : ndarray (3,)
        The run-to-run random constant alone.
    markov : ndarray (N, 3)
        Gauss-Markov error held over each increment.
    scale_factor : ndarray (3,)
        Scale-factor errors (dimensionless), the diagonal of S.
    misalignment : ndarray (3, 3)
        Misalignment matrix M (rad, zero diagonal).
    """

    bias: np.ndarray
    random_constant: np.ndarray
    markov: np.ndarray
    scale_factor: np.ndarray
    misalignment: np.ndarray

    @property
    def matrix(self):
        """The linear map I + S + M applied to the true increments."""
        return np.eye(3) + np.diag(self.scale_factor) + self.misalignment


@dataclass(frozen=True)
class ImuErrors:
    """Error realizations of both triads of one run."""

    gyro: TriadErrors
    accel: TriadErrors


def _corrupt_triad(true, dt, bias, random_constant_sigma, markov_sigma, markov_tau,
                   white_psd, scale_factor_sigma, misalignment_sigma, rng):
    """Apply one triad's errors (all arguments in SI) to increments ``true`` (N, 3)."""
    n = true.shape[0]
    random_constant = random_constant_sigma * rng.standard_normal(3)
    scale_factor = scale_factor_sigma * rng.standard_normal(3)
    misalignment = np.zeros((3, 3))
    misalignment[tuple(zip(*OFF_DIAGONAL))] = misalignment_sigma * rng.standard_normal(6)
    markov = gauss_markov(n, dt, markov_sigma, markov_tau, rng, shape=(3,))
    white = np.sqrt(white_psd * dt) * rng.standard_normal((n, 3))
    errors = TriadErrors(bias=bias + random_constant, random_constant=random_constant,
                         markov=markov, scale_factor=scale_factor, misalignment=misalignment)
    measured = np.einsum("ij,kj->ki", errors.matrix, true)  # faster than BLAS for (N,3)x(3,3)
    measured += (errors.bias + markov) * dt
    measured += white
    return measured, errors


def corrupt_imu(dtheta, dv, spec, rng):
    """Corrupt ideal IMU increments with the errors of an ``ImuSpec``.

    Parameters
    ----------
    dtheta, dv : array_like (N, 3)
        Ideal body-frame angle (rad) and velocity (m/s) increments over (t[k], t[k+1]],
        sampled at ``spec.rate_hz``.
    spec : gravnav_fg.scenario.ImuSpec
        Rate and gyro/accelerometer error specifications.
    rng : numpy.random.Generator
        The IMU's own generator.

    Returns
    -------
    dtheta_meas, dv_meas : ndarray (N, 3)
        Measured increments. With an all-zero spec they equal the inputs exactly.
    errors : ImuErrors
        The drawn constants and Gauss-Markov sequences (white noise is not kept: it is the
        measured increment minus the modelled part).
    """
    dtheta = np.asarray(dtheta, dtype=float)
    dv = np.asarray(dv, dtype=float)
    if dtheta.ndim != 2 or dtheta.shape[1] != 3 or dv.shape != dtheta.shape:
        raise ValueError(f"dtheta and dv must both have shape (N, 3), "
                         f"got {dtheta.shape} and {dv.shape}")
    dt = 1.0 / spec.rate_hz
    g, a = spec.gyro, spec.accel
    dtheta_meas, gyro = _corrupt_triad(
        dtheta, dt, g.bias_deg_h * noise.DEG_H, g.random_constant_deg_h * noise.DEG_H,
        *noise.gyro_markov(g), noise.gyro_white_psd(g), g.scale_factor_ppm * noise.PPM,
        g.misalignment_arcsec * noise.ARCSEC, rng)
    dv_meas, accel = _corrupt_triad(
        dv, dt, a.bias_ug * noise.UG, a.random_constant_ug * noise.UG,
        *noise.accel_markov(a), noise.accel_white_psd(a), a.scale_factor_ppm * noise.PPM,
        a.misalignment_arcsec * noise.ARCSEC, rng)
    return dtheta_meas, dv_meas, ImuErrors(gyro=gyro, accel=accel)


def equivalent_bias(errors, true, dt, index):
    """The equivalent bias of one triad over increments ``index``: every systematic error of
    the measured rate, white noise excluded.

    It is (S + M) true / dt + b + b_rc + x_gm[k] (module docstring): what an estimator's bias
    state (rate subtracted from the measurement) would have to be for the corrected increment
    to equal the true one up to white noise. Scale factor and misalignment act on the true
    rate, so the equivalent bias of a gyro changes in a turn (100 ppm of 1 deg/s is
    0.36 deg/h) and an accelerometer's carries (S + M) applied to gravity.

    Parameters
    ----------
    errors : TriadErrors
        The triad's error realization (from :func:`corrupt_imu`).
    true : ndarray (N, 3)
        The ideal increments the errors were applied to (rad or m/s).
    dt : float
        IMU period, s.
    index : array_like of int
        Increments to evaluate.

    Returns
    -------
    ndarray (len(index), 3)
        Equivalent bias, rad/s or m/s^2.
    """
    index = np.asarray(index)
    scale_and_misalignment = errors.matrix - np.eye(3)
    return true[index] @ scale_and_misalignment.T / dt + errors.bias + errors.markov[index]
