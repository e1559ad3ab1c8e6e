"""Marine gravimeter: g = gamma(phi, h) + dg_true(phi, lambda) - E_c + bias + drift t + noise.

The paper's Eq. (3): the instrument on the moving vessel reads normal
gravity (:func:`gravnav_fg.earth.normal_gravity`, the paper's g_b) plus the true anomaly,
minus the Eotvos effect of the vessel's motion (:func:`gravnav_fg.earth.eotvos`), plus an
optional constant bias and linear drift, plus white noise (5 mGal in the paper).
"""

import numpy as np

from .. import noise
from ..earth import eotvos, normal_gravity
from . import sample_indices


def simulate_gravimeter(t, lat, lon, h, v_enu, field, spec, rng):
    """Simulate gravimeter readings from the truth.

    Parameters
    ----------
    t : array_like (N+1,)
        Truth times (s from scenario start), uniform at the IMU rate.
    lat, lon, h : array_like (N+1,)
        True geodetic latitude, longitude (rad) and height (m).
    v_enu : array_like (N+1, 3)
        True ENU velocity (m/s).
    field : callable
        The true gravity anomaly, ``field(lat_rad, lon_rad) -> dg`` in m/s^2 (arrays in,
        an array of the same shape or a scalar out).
    spec : gravnav_fg.scenario.GravimeterSpec
        Rate and errors.
    rng : numpy.random.Generator
        The gravimeter's own generator.

    Returns
    -------
    t_g : ndarray (M,)
        Measurement times (s), every 1/rate_hz after t[0].
    g_meas : ndarray (M,)
        Measured gravity magnitude (m/s^2).

    Raises
    ------
    ScenarioError
        If ``spec.rate_hz`` does not divide the truth rate (key ``gravimeter.rate_hz``).
    """
    idx = sample_indices(t, spec.rate_hz, "gravimeter.rate_hz")
    t_g = np.asarray(t, dtype=float)[idx]
    lat, lon, h = (np.asarray(x, dtype=float)[idx] for x in (lat, lon, h))
    v = np.asarray(v_enu, dtype=float)[idx]
    anomaly = np.broadcast_to(np.asarray(field(lat, lon), dtype=float), t_g.shape)
    g = normal_gravity(lat, h) + anomaly - eotvos(lat, h, v[:, 0], v[:, 1])
    g = g + spec.bias_mgal * noise.MGAL + spec.drift_mgal_h * noise.MGAL / 3600.0 * t_g
    return t_g, g + spec.white_mgal * noise.MGAL * rng.standard_normal(t_g.shape)
