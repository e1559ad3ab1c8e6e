"""The push order of a stream's samples and the time-order check of the online estimators."""

from types import SimpleNamespace

import numpy as np
import pytest

from gravnav_fg.online import KINDS, SampleRefused, TimeOrder, stream_samples
from gravnav_fg import online


def small_stream():
    """IMU at 0.1-s steps from 0.1 to 3.0 s; measurements before, on, between and after the
    IMU times, with ties between kinds."""
    imu_t = 0.1 * np.arange(1, 31)
    rng = np.random.default_rng(3)
    return SimpleNamespace(imu_t=imu_t, imu_dtheta=rng.standard_normal((30, 3)), imu_dv=rng.standard_normal((30, 3)),
                           log_t=np.array([0.05, 0.5, 1.0, 1.25, 3.0, 3.5]), log_v=rng.standard_normal((6, 2)),
                           grav_t=np.array([0.5, 1.0, 2.05, 3.5]), grav_g=rng.standard_normal(4),
                           depth_t=np.array([0.0, 1.0, 2.0, 3.0, 4.0]), depth_h=rng.standard_normal(5))


def expected_order(stream):
    """Every sample as (kind, time, row), sorted by time; at equal times IMU, log, gravimeter,
    depth (an independent statement of :func:`stream_samples`'s order)."""
    events = [("imu", t, i) for i, t in enumerate(stream.imu_t)]
    for kind, times in zip(KINDS, (stream.log_t, stream.grav_t, stream.depth_t)):
        events += [(kind, t, i) for i, t in enumerate(times)]
    rank = {"imu": 0, "log": 1, "gravity": 2, "depth": 3}
    return sorted(events, key=lambda e: (e[1], rank[e[0]]))


@pytest.mark.parametrize("chunk", [1, 7, 30, 1000])
def test_samples_come_in_time_order_whatever_the_chunk(chunk):
    stream = small_stream()
    values = {"log": stream.log_v, "gravity": stream.grav_g, "depth": stream.depth_h}
    got = []
    for sample in online._stream_blocks(stream, chunk):
        if sample[0] == "imu":
            rows = np.searchsorted(stream.imu_t, sample[1])
            np.testing.assert_array_equal(sample[2], stream.imu_dtheta[rows])
            np.testing.assert_array_equal(sample[3], stream.imu_dv[rows])
            got += [("imu", t, i) for t, i in zip(sample[1], rows)]
        else:
            kind, t, value = sample
            row = int(np.flatnonzero(getattr(stream, {"log": "log_t", "gravity": "grav_t", "depth": "depth_t"}[kind])
                                     == t)[0])
            np.testing.assert_array_equal(value, values[kind][row])
            got.append((kind, t, row))
    assert got == expected_order(stream)
    singles = list(stream_samples(stream, single=True))
    assert [(s[0], s[1]) for s in singles] == [(e[0], e[1]) for e in expected_order(stream)]


def test_time_order_refuses_a_sample_before_the_newest():
    order = TimeOrder()
    order.arrive(np.array([0.1, 0.2, 0.3]), "IMU")
    assert order.now == 0.3
    order.check(0.3, "log")                       # equal times are in order
    with pytest.raises(SampleRefused, match=r"log sample at 0.25 s is out of time order \(a sample at 0.3 s"):
        order.arrive(0.25, "log")
    with pytest.raises(SampleRefused) as refused:
        order.check([0.29, 0.4], "IMU")           # a block is judged by its first time
    assert refused.value.reason == "out_of_order" and order.now == 0.3
    order.arrive(np.float64(0.5), "depth")
    assert order.now == 0.5


@pytest.fixture(scope="module")
def paper_run():
    from _paper import paper_scenario
    from gravnav_fg.simulation import simulate

    return simulate(paper_scenario(120.0), seed=5)


def _non_finite_variants(sample):
    """Copies of a pushed sample with its time or one of its values NaN or infinite."""
    kind, t, *values = sample
    if kind == "imu":
        dtheta = np.array(values[0], float)
        dtheta[len(dtheta) // 2, 1] = np.nan
        times = np.array(t, float)
        times[-1] = np.inf
        return [(kind, t, dtheta, values[1]), (kind, times, *values)]
    bad_value = np.full(np.shape(values[0]), np.inf) if np.ndim(values[0]) else np.nan
    return [(kind, t, bad_value), (kind, np.nan, *values)]


@pytest.mark.parametrize("name", ["ekf", "fixed-lag"])
def test_non_finite_samples_are_refused_by_name_and_leave_the_estimator_as_it_was(paper_run, name):
    """Every sample of a 2-min paper stream is preceded by copies of it with a NaN or
    infinite time or value (an IMU block with one NaN increment, or a time at infinity): each
    is refused (``not_finite``, naming the sensor) and the solution is still the file
    runner's, to the last bit. A NaN used to reach the filter's linear algebra (or GTSAM) and
    end the run, and a NaN time disabled the time-order check."""
    from gravnav_fg.estimators import run_estimator
    from gravnav_fg.live import make_online
    from gravnav_fg.start import estimator_scenario

    stream, map_db = paper_run
    want = run_estimator(name, stream, map_db)
    estimator = make_online(name, stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db,
                            estimator_scenario(stream))
    refused = {}
    for sample in stream_samples(stream):
        for bad in _non_finite_variants(sample):
            with pytest.raises(SampleRefused, match="a time or value is not a finite number") as err:
                online.push(estimator, bad)
            assert err.value.reason == "not_finite"
            assert str(err.value).startswith({"imu": "IMU", "gravity": "gravimeter"}.get(sample[0], sample[0]))
            refused[sample[0]] = refused.get(sample[0], 0) + 1
        online.push(estimator, sample)
    got = estimator.finish()
    assert set(refused) == {"imu", *KINDS}
    for key, track in want.tracks.items():
        for field in ("t", "lat", "lon", "h", "v_enu", "pos_cov_m2"):
            np.testing.assert_array_equal(getattr(got.tracks[key], field), getattr(track, field), err_msg=field)
