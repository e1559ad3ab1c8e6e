"""Speed log: the paper's ENU-velocity log and a body-frame log through the water.

- ``model = "enu"`` (paper section 1.1 and Eqs. (6)-(8)): the log outputs the east and north
  velocity, v_log = [v_E, v_N] + white noise (0.8 m/s in the paper's section 2.2).
- ``model = "body"`` (extension): a Doppler/electromagnetic log measures the velocity through
  the water, v_w = v - v_current (current horizontal, in ENU), in body axes,
  v_w^b = C_n^b v_w^n, and outputs its lateral (x, starboard) and forward (y) components,
  each multiplied by (1 + scale factor) plus white noise. The scale factor
  (``scale_factor_ppm``) is a deterministic calibration error, applied as given.
"""

import numpy as np

from .. import noise
from ..attitude import dcm_from_quat
from . import sample_indices


def simulate_log(t, v_enu, q_bn, spec, rng):
    """Simulate speed-log measurements from the truth.

    Parameters
    ----------
    t : array_like (N+1,)
        Truth times (s), uniform at the IMU rate.
    v_enu : array_like (N+1, 3)
        True ground velocity in ENU (m/s).
    q_bn : array_like (N+1, 4)
        True attitude, scalar-first quaternion of C_b^n (used by the ``"body"`` model only).
    spec : gravnav_fg.scenario.LogSpec
        Rate, model and errors.
    rng : numpy.random.Generator
        The log's own generator.

    Returns
    -------
    t_log : ndarray (M,)
        Measurement times (s), every 1/rate_hz after t[0].
    v_log : ndarray (M, 2)
        ``"enu"``: columns [v_E, v_N] (m/s). ``"body"``: columns [v_x (lateral, starboard),
        v_y (forward)] through the water (m/s).

    Raises
    ------
    ScenarioError
        If ``spec.rate_hz`` does not divide the truth rate (key ``log.rate_hz``).
    """
    idx = sample_indices(t, spec.rate_hz, "log.rate_hz")
    t = np.asarray(t, dtype=float)
    v = np.asarray(v_enu, dtype=float)[idx]
    if spec.model == "enu":
        clean = v[:, :2]
    elif spec.model == "body":
        water = v - np.array([spec.current_east_m_s, spec.current_north_m_s, 0.0])
        c_bn = dcm_from_quat(np.asarray(q_bn, dtype=float)[idx])
        water_body = np.einsum("kji,kj->ki", c_bn, water)  # C_n^b = (C_b^n)^T
        clean = (1.0 + spec.scale_factor_ppm * noise.PPM) * water_body[:, :2]
    else:
        raise ValueError(f"log.model must be 'enu' or 'body', got {spec.model!r}")
    return t[idx], clean + noise.log_sigma(spec) * rng.standard_normal(clean.shape)
