"""Sensor error models (truth side): IMU, speed log, gravimeter, depth.

Each model is a pure function of truth arrays, its specification (scenario.py) and its own
``numpy.random.Generator``. The aiding sensors sample the truth at their own rate, which must
divide the truth (IMU) rate exactly (:func:`sample_indices`).

Modules: :mod:`.gauss_markov`, :mod:`.imu` (``corrupt_imu``), :mod:`.log` (``simulate_log``),
:mod:`.gravimeter` (``simulate_gravimeter``), :mod:`.depth` (``simulate_depth``).
"""

import numpy as np

from ..errors import ScenarioError

#: Relative tolerance for "the sensor rate divides the truth rate exactly".
RATE_TOLERANCE = 1e-9


def sample_indices(t, rate_hz, key):
    """Indices into the truth time vector ``t`` at which a sensor of ``rate_hz`` samples.

    The truth is uniform at rate (len(t) - 1) / (t[-1] - t[0]); the sensor delivers its first
    sample one sensor period after t[0], then one every period: indices s, 2s, ... with
    s = truth_rate / rate_hz.

    Raises
    ------
    ScenarioError
        If ``rate_hz`` does not divide the truth rate into an integer >= 1 (``key`` names
        the scenario key, e.g. ``"log.rate_hz"``).
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"truth time vector must be 1-D with >= 2 samples, got shape {t.shape}")
    truth_rate = (t.size - 1) / (t[-1] - t[0])
    ratio = truth_rate / rate_hz
    stride = int(round(ratio))
    if stride < 1 or abs(ratio - stride) > RATE_TOLERANCE * ratio:
        raise ScenarioError("<scenario>", key,
                            f"{rate_hz!r} Hz must divide the truth/IMU rate {truth_rate:.9g} Hz "
                            f"exactly (ratio {ratio:.9g} is not a whole number)")
    return np.arange(stride, t.size, stride)

