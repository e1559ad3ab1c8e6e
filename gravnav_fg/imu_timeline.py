"""IMU samples on their uniform time grid, with gaps bridged (used by every estimator).

Every stream is put on its uniform IMU
grid t0 + m / imu_rate_hz, and each missing sample is replaced by the mean increment of the
last second of real samples before the gap (the first second after it for a gap at the very
start): the vehicle is dead-reckoned with its last specific force and angular rate, which is
exact for the constant-velocity legs a ship mostly sails and keeps the attitude turning with
the navigation frame (zero increments would not). The extrapolation's error is an unknown
acceleration and rate that stays roughly constant over the gap, so
:meth:`ImuTimeline.block` also returns the gap weight sum(age^2 - (age - dt)^2) over the
synthetic samples (age: time since the gap began): a white noise of PSD sigma^2 * weight /
interval over the interval gives the velocity (attitude) variance sigma^2 * age^2 of an
unknown constant acceleration (rate) sigma at the gap's end.
"""

import numpy as np
from numba import njit

from .errors import StreamError
from .online import SampleRefused

#: Length (s) of the stretch of real IMU samples whose mean increment fills a gap.
FILL_WINDOW_S = 1.0
#: Tolerance (in IMU periods) of "a sample time lies on the uniform IMU grid".
GRID_TOLERANCE = 1e-6


def grid_indices(imu_t, t0, rate_hz, source="<stream>", offset=0):
    """Grid indices m of IMU sample end times ``imu_t`` = t0 + m / rate_hz.

    Raises
    ------
    StreamError
        (variable ``imu_t`` of ``source``) if a time is off the grid or m < 1; the sample is
        named by its index, counted from ``offset``.
    """
    k = (imu_t - t0) * rate_hz
    m = np.rint(k).astype(np.int64)
    bad = (np.abs(k - m) > GRID_TOLERANCE * np.maximum(np.abs(k), 1.0)) | (m < 1)
    if bad.any():
        i = int(np.argmax(bad))
        raise StreamError(source, "imu_t", f"sample {i + offset} ends at {float(imu_t[i])!r} s, not a whole "
                                           f"number (>= 1) of IMU periods {1.0 / rate_hz!r} s after "
                                           f"nav_init_t0 = {t0!r} s")
    return m


class ImuTimeline:
    """A stream's IMU samples on their uniform grid t0 + m dt (m = 0..n), gaps bridged.

    Parameters
    ----------
    imu_t : array_like (N,)
        End times of the real increments (s), strictly increasing, steps whole multiples of dt.
    t0 : float
        Start of the first interval (the stream's ``nav_init.t0``).
    rate_hz : float
        IMU rate.
    source : str
        File name for error messages.

    Attributes
    ----------
    n : int
        Number of grid intervals up to the last real sample.
    index : ndarray (N,) of int
        Grid index m (1..n) of each real sample's end.
    gap_s : float
        Total time without IMU data (s).

    Raises
    ------
    StreamError
        (variable ``imu_t``) if a sample time is not on the grid t0 + m dt with m >= 1.
    """

    def __init__(self, imu_t, t0, rate_hz, source="<stream>"):
        imu_t = np.asarray(imu_t, dtype=float)
        self.dt = 1.0 / rate_hz
        self.t0 = float(t0)
        if imu_t.size == 0:
            raise StreamError(source, "imu_t", "no IMU samples; an estimator needs at least one")
        m = grid_indices(imu_t, self.t0, rate_hz, source)
        self.index = m
        self.n = int(m[-1])
        self.gap_s = (self.n - m.size) * self.dt
        self._fill = max(1, int(round(FILL_WINDOW_S * rate_hz)))

    @property
    def times(self):
        """Grid times t0 + m dt, m = 0..n (s)."""
        return self.t0 + np.arange(self.n + 1) * self.dt

    def block(self, dtheta, dv, a, b):
        """Increments of grid intervals a+1..b (the block from grid time a to b).

        Returns
        -------
        dtheta, dv : ndarray (b - a, 3)
            Real increments, and the fill increment (module docstring) where samples are missing.
        n_missing : int
            Number of synthetic (gap) samples in the block.
        gap_weight_s2 : float
            sum(age^2 - (age - dt)^2) over the synthetic samples, age = time from the start of
            their gap to the sample's end (s^2); 0 without a gap.
        """
        return _block(self.index, dtheta, dv, a, b, self.dt, self._fill)


def _block(index, dtheta, dv, a, b, dt, fill):
    """:meth:`ImuTimeline.block` of samples ``dtheta``, ``dv`` at grid indices ``index``: the
    rows must hold every real sample of the block and the ``fill`` real samples before it (or
    all there are), and the first ``fill`` real samples if the block has a gap at the start."""
    lo = int(np.searchsorted(index, a + 1, side="left"))
    hi = int(np.searchsorted(index, b, side="right"))
    if hi - lo == b - a:
        return dtheta[lo:hi], dv[lo:hi], 0, 0.0
    grid = np.arange(a + 1, b + 1)
    real = np.zeros(b - a, dtype=bool)
    real[index[lo:hi] - a - 1] = True
    out_th = np.empty((b - a, 3))
    out_dv = np.empty((b - a, 3))
    out_th[real], out_dv[real] = dtheta[lo:hi], dv[lo:hi]
    missing = grid[~real]
    before = np.searchsorted(index, missing, side="left") - 1   # last real sample before
    fills_th = np.empty((missing.size, 3))
    fills_dv = np.empty((missing.size, 3))
    for j in np.unique(before):
        sel = before == j
        span = slice(max(0, j + 1 - fill), j + 1) if j >= 0 else slice(0, fill)
        fills_th[sel] = dtheta[span].mean(axis=0)
        fills_dv[sel] = dv[span].mean(axis=0)
    out_th[~real], out_dv[~real] = fills_th, fills_dv
    age = (missing - np.where(before >= 0, index[np.maximum(before, 0)], 0)) * dt
    weight = float(np.sum(age**2 - (age - dt) ** 2))
    return out_th, out_dv, int(missing.size), weight


@njit(cache=True)
def _pushed_indices(t, t0, rate_hz, last):
    """Grid indices m of pushed sample times ``t`` and the first refused sample: (m, i, why),
    why 0 (none refused), 1 (off the grid, or not finite) or 2 (not after the sample before
    it; the first must come after grid index ``last``)."""
    m = np.empty(t.size, np.int64)
    previous = last
    for i in range(t.size):
        k = (t[i] - t0) * rate_hz
        if not np.isfinite(k):
            return m, i, 1
        m[i] = np.rint(k)
        if abs(k - m[i]) > GRID_TOLERANCE * max(abs(k), 1.0):
            return m, i, 1
        if m[i] <= previous:
            return m, i, 2
        previous = m[i]
    return m, 0, 0


class ImuBuffer:
    """IMU samples pushed as they arrive, taken out block by block on the grid of
    :class:`ImuTimeline`, with the same blocks and gap fills; it holds only the samples not
    yet taken and the ``FILL_WINDOW_S`` of real samples before them.

    Parameters
    ----------
    t0 : float
        Start of the first interval (the stream's ``nav_init.t0``).
    rate_hz : float
        IMU rate.
    """

    def __init__(self, t0, rate_hz):
        self.dt = 1.0 / rate_hz
        self.t0 = float(t0)
        self._rate = float(rate_hz)
        self._fill = max(1, int(round(FILL_WINDOW_S * rate_hz)))
        self.index = np.empty(0, np.int64)
        self.dtheta = np.empty((0, 3))
        self.dv = np.empty((0, 3))
        #: Grid index of the newest sample (0 before the first).
        self.last = 0
        self._seen = 0          # real samples pushed so far

    def push(self, t, dtheta, dv):
        """Append samples ending at times ``t`` (s, (N,) or a scalar) with increments (N, 3).

        Raises
        ------
        gravnav_fg.online.SampleRefused
            If a time is not on the grid t0 + m dt (m >= 1) or not after the newest sample's.
        """
        t = np.atleast_1d(np.asarray(t, float))
        m, i, why = _pushed_indices(t, self.t0, self._rate, self.last)
        if why:
            previous = int(m[i - 1]) if i else self.last
            reason = (f"not a whole number (>= 1) of IMU periods {self.dt!r} s after t0 = {self.t0!r} s" if why == 1
                      else f"not after the previous sample (grid index {previous})")
            raise SampleRefused("off_grid" if why == 1 else "out_of_order",
                                f"IMU sample ending at {float(t[i])!r} s: {reason}")
        self.index = np.concatenate([self.index, m])
        self.dtheta = np.concatenate([self.dtheta, np.reshape(dtheta, (-1, 3))])
        self.dv = np.concatenate([self.dv, np.reshape(dv, (-1, 3))])
        self.last = int(m[-1])
        self._seen += m.size

    def ready(self, b, final=False):
        """Whether the block up to grid index ``b`` can be taken: a sample at or after ``b`` has
        arrived, and a gap at the very start has the ``FILL_WINDOW_S`` of samples after it that
        fill it (``final``: no more samples come)."""
        start_gap = self._seen == self.index.size and self.index.size > 0 and self.index[0] > 1
        return self.last >= b and (final or not start_gap or self._seen >= self._fill)

    def take(self, a, b):
        """:meth:`ImuTimeline.block` (a, b) of the samples pushed; drops what later blocks do not need."""
        out = _block(self.index, self.dtheta, self.dv, a, b, self.dt, self._fill)
        keep = max(0, int(np.searchsorted(self.index, b, side="right")) - self._fill)
        self.index, self.dtheta, self.dv = self.index[keep:], self.dtheta[keep:], self.dv[keep:]
        return out
