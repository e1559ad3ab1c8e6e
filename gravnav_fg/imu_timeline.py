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

from .errors import StreamError

#: Length (s) of the stretch of real IMU samples whose mean increment fills a gap.
FILL_WINDOW_S = 1.0
#: Tolerance (in IMU periods) of "a sample time lies on the uniform IMU grid".
GRID_TOLERANCE = 1e-6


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
        k = (imu_t - self.t0) * rate_hz
        m = np.rint(k).astype(np.int64)
        off = np.abs(k - m) > GRID_TOLERANCE * np.maximum(np.abs(k), 1.0)
        if off.any() or m[0] < 1:
            i = int(np.argmax(off)) if off.any() else 0
            raise StreamError(source, "imu_t", f"sample {i} ends at {float(imu_t[i])!r} s, not a whole "
                                               f"number (>= 1) of IMU periods {self.dt!r} s after "
                                               f"nav_init_t0 = {self.t0!r} s")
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
        lo = int(np.searchsorted(self.index, a + 1, side="left"))
        hi = int(np.searchsorted(self.index, b, side="right"))
        if hi - lo == b - a:
            return dtheta[lo:hi], dv[lo:hi], 0, 0.0
        grid = np.arange(a + 1, b + 1)
        real = np.zeros(b - a, dtype=bool)
        real[self.index[lo:hi] - a - 1] = True
        out_th = np.empty((b - a, 3))
        out_dv = np.empty((b - a, 3))
        out_th[real], out_dv[real] = dtheta[lo:hi], dv[lo:hi]
        missing = grid[~real]
        before = np.searchsorted(self.index, missing, side="left") - 1   # last real sample before
        fills_th = np.empty((missing.size, 3))
        fills_dv = np.empty((missing.size, 3))
        for j in np.unique(before):
            sel = before == j
            span = slice(max(0, j + 1 - self._fill), j + 1) if j >= 0 else slice(0, self._fill)
            fills_th[sel] = dtheta[span].mean(axis=0)
            fills_dv[sel] = dv[span].mean(axis=0)
        out_th[~real], out_dv[~real] = fills_th, fills_dv
        age = (missing - np.where(before >= 0, self.index[np.maximum(before, 0)], 0)) * self.dt
        weight = float(np.sum(age**2 - (age - self.dt) ** 2))
        return out_th, out_dv, int(missing.size), weight
