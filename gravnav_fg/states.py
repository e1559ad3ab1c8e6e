"""Navigation states at epochs: the six arrays every stage hands on (the truth, the SINS's
recorded history, an estimator's track), declared once.

Units and frames as declared in the package docstring (``help(gravnav_fg)``).
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NavStates:
    """Navigation states at K epochs.

    Attributes
    ----------
    t : ndarray (K,)
        Time, s from the scenario start.
    lat, lon : ndarray (K,)
        Geodetic latitude and longitude, rad.
    h : ndarray (K,)
        Height above the ellipsoid, m (negative below the sea surface).
    v_enu : ndarray (K, 3)
        Velocity in East, North, Up, m/s.
    q_bn : ndarray (K, 4)
        Scalar-first unit quaternion of C_b^n (body x right, y forward, z up).
    """

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    v_enu: np.ndarray
    q_bn: np.ndarray
