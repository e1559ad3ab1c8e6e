"""Feeding the online estimators sample by sample.

The online estimators (:class:`gravnav_fg.ekf.filter.Ekf`,
:class:`gravnav_fg.graph.modes.OnlineSmoother`) take each sensor's samples with their times
through ``push_imu(t, dtheta, dv)``, ``push_log(t, v)``, ``push_gravity(t, g)`` and
``push_depth(t, h)``, in time order over all sensors, and return their solution from
``finish()``. :func:`stream_samples` turns a stream file into that sequence; the file runners
are loops over it (:func:`run_pushed`), so file and push give the same solution.
"""

import math

import numpy as np

#: Push order of the measurement kinds at equal times (after the IMU).
KINDS = ("log", "gravity", "depth")


class SampleRefused(ValueError):
    """A pushed sample the estimator cannot take; ``reason`` is ``"out_of_order"``,
    ``"off_grid"`` (an IMU time not on the grid t0 + m / rate) or ``"not_finite"`` (a time or
    value that is NaN or infinite)."""

    def __init__(self, reason, message):
        super().__init__(message)
        self.reason = reason


def refuse_non_finite(what, t, *values):
    """Raise :class:`SampleRefused` (``"not_finite"``) if the time or a value of a sample from
    sensor ``what`` (or of a block of IMU samples: (N,) times, (N, 3) values) is NaN or
    infinite. The estimators check before taking anything, so a refused sample or block leaves
    them as they were (a NaN time would also disable the time-order check)."""
    total = 0.0                         # NaN or infinite when one of the numbers is
    for x in (t, *values):
        if isinstance(x, float):
            total += x
        elif isinstance(x, np.ndarray) and x.ndim == 1 and x.size <= 8:   # one sample's vector: Python's sum
            total += sum(x.tolist())
        else:
            total += np.add.reduce(np.asarray(x, float), None)
    if math.isfinite(total):
        return
    times = np.atleast_1d(np.asarray(t, float))
    bad = np.zeros(times.size, bool)
    for x in (t, *values):
        bad |= ~np.isfinite(np.reshape(np.asarray(x, float), (times.size, -1))).all(axis=1)
    if bad.any():                       # else the sum overflowed
        raise SampleRefused("not_finite", f"{what} sample at {float(times[np.argmax(bad)])!r} s: a time or value "
                                          "is not a finite number")


class TimeOrder:
    """The time-order check of an online estimator's input: ``now`` is the newest sample's time."""

    def __init__(self):
        self.now = -np.inf

    @staticmethod
    def _ends(t):
        """(earliest, newest) time of a scalar or of an increasing block, as floats."""
        if getattr(t, "ndim", 0) or isinstance(t, (list, tuple)):
            return float(t[0]), float(t[-1])
        return float(t), float(t)

    def _refuse_before(self, first, what):
        if first < self.now:
            raise SampleRefused("out_of_order", f"{what} sample at {first!r} s is out of time order "
                             f"(a sample at {self.now!r} s came first)")

    def check(self, t, what):
        """Raise :class:`SampleRefused` if samples at times ``t`` (a scalar or an increasing
        block, whose first time is its earliest) from sensor ``what`` come before the newest
        sample."""
        self._refuse_before(self._ends(t)[0], what)

    def arrive(self, t, what):
        """:meth:`check`, then make the newest of ``t`` (its last time) the newest sample's time."""
        first, newest = self._ends(t)
        self._refuse_before(first, what)
        self.now = newest


def stream_samples(stream, single=False):
    """A stream's samples in push order: ``(kind, t, *values)`` with kind ``"imu"`` (a block
    of increments: (N,) times, (N, 3), (N, 3); with ``single`` one sample each: a time and two
    (3,) vectors), ``"log"``, ``"gravity"`` or ``"depth"``, in time order over all sensors (at
    equal times: IMU, log, gravimeter, depth)."""
    for sample in _stream_blocks(stream):
        if single and sample[0] == "imu":
            for i in range(len(sample[1])):
                yield "imu", sample[1][i], sample[2][i], sample[3][i]
        else:
            yield sample


#: IMU samples taken from a stream at a time (:func:`stream_samples`): a stream file's IMU is
#: read in pieces of this size (:class:`gravnav_fg.stream.StreamColumn`).
IMU_CHUNK = 1 << 16


def imu_chunks(stream, chunk=IMU_CHUNK):
    """A stream's IMU samples as (t, dtheta, dv) arrays of at most ``chunk`` samples (a stream
    file's IMU read piece by piece)."""
    for start in range(0, len(stream.imu_t), chunk):
        rows = slice(start, start + chunk)
        yield stream.imu_t[rows], stream.imu_dtheta[rows], stream.imu_dv[rows]


def _stream_blocks(stream, chunk=IMU_CHUNK):
    series = ((stream.log_t, stream.log_v), (stream.grav_t, stream.grav_g), (stream.depth_t, stream.depth_h))
    t_all = np.concatenate([np.asarray(t, float) for t, _ in series])
    kind = np.concatenate([np.full(len(t), i) for i, (t, _) in enumerate(series)])
    row = np.concatenate([np.arange(len(t)) for t, _ in series])
    order = np.lexsort((kind, t_all))
    t_sorted, e = t_all[order], 0

    def measurement(i):
        t, values = series[kind[i]]
        return KINDS[kind[i]], float(t[row[i]]), values[row[i]]

    for t, dtheta, dv in imu_chunks(stream, chunk):
        # a measurement comes after the IMU samples up to its time: those before this chunk's
        # last sample are placed here, the others once the next chunk is read
        end = int(np.searchsorted(t_sorted, t[-1], side="left"))
        lo = 0
        for hi, i in zip(np.searchsorted(t, t_sorted[e:end], side="right").tolist(), order[e:end].tolist()):
            if hi > lo:
                yield "imu", t[lo:hi], dtheta[lo:hi], dv[lo:hi]
                lo = hi
            yield measurement(i)
        e = end
        if lo < len(t):
            yield "imu", t[lo:], dtheta[lo:], dv[lo:]
    for i in order[e:].tolist():
        yield measurement(i)


def push(estimator, sample):
    """Push one :func:`stream_samples` item into an online estimator (``push_<kind>``)."""
    getattr(estimator, f"push_{sample[0]}")(*sample[1:])


def run_pushed(estimator, stream, progress=None):
    """Push every sample of ``stream`` into ``estimator`` and return ``estimator.finish()``;
    ``progress``: a tqdm description (a bar over the stream's seconds), or None."""
    if not progress:
        for sample in stream_samples(stream):
            push(estimator, sample)
        return estimator.finish()
    from tqdm import tqdm

    t0 = stream.nav_init.t0
    with tqdm(total=round(float(stream.imu_t[-1] - t0)), desc=progress, unit="s", mininterval=1.0) as bar:
        for sample in stream_samples(stream):
            push(estimator, sample)
            bar.update(max(0, int(np.max(sample[1]) - t0) - bar.n))
        return estimator.finish()
