"""Depth/height sensor (pressure gauge, or the sea surface for a ship): h + white noise.

The paper's filter has no vertical states; both estimators take height from this sensor.
"""

import numpy as np

from .. import noise
from . import sample_indices


def simulate_depth(t, h, spec, rng):
    """Simulate height measurements (m, negative below the sea surface) from the truth.

    Parameters
    ----------
    t : array_like (N+1,)
        Truth times (s), uniform at the IMU rate.
    h : array_like (N+1,)
        True height (m).
    spec : gravnav_fg.scenario.DepthSpec
        Rate and white noise (1-sigma, m).
    rng : numpy.random.Generator
        The depth sensor's own generator.

    Returns
    -------
    t_d, h_meas : ndarray (M,)
        Measurement times (s), every 1/rate_hz after t[0], and measured heights (m).

    Raises
    ------
    ScenarioError
        If ``spec.rate_hz`` does not divide the truth rate (key ``depth.rate_hz``).
    """
    idx = sample_indices(t, spec.rate_hz, "depth.rate_hz")
    h_true = np.asarray(h, dtype=float)[idx]
    h_meas = h_true + noise.depth_sigma(spec) * rng.standard_normal(h_true.shape)
    return np.asarray(t, dtype=float)[idx], h_meas
