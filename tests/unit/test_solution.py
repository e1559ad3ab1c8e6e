"""Solution files: every estimator's solution reads back exactly; corrupt values are refused."""

import numpy as np
import pytest

from _paper import paper_scenario
from gravnav_fg.errors import StreamError
from gravnav_fg.estimators import ESTIMATORS, run_estimator
from gravnav_fg.simulation import simulate
from gravnav_fg.solution import BIAS_FIELDS, read_solution, solution_to_dataset, write_solution


@pytest.fixture(scope="module")
def stream_and_map():
    return simulate(paper_scenario(240.0), 5)


@pytest.fixture(scope="module", params=ESTIMATORS)
def written(request, stream_and_map, tmp_path_factory):
    solution = run_estimator(request.param, *stream_and_map)
    path = tmp_path_factory.mktemp("solution") / f"{request.param}.nc"
    write_solution(solution, path)
    return solution, path


def test_every_estimator_solution_reads_back_exactly(written):
    solution, path = written
    back = read_solution(path)
    assert back.estimator == solution.estimator and back.primary == solution.primary
    assert back.counters == solution.counters and set(back.tracks) == set(solution.tracks)
    for name, track in solution.tracks.items():
        for key in ("t", "lat", "lon", "h", "v_enu", "q_bn", "att_cov_rad2", "vel_cov_m2_s2", "pos_cov_m2"):
            np.testing.assert_array_equal(getattr(back.tracks[name], key), getattr(track, key), err_msg=f"{name}_{key}")
        for key in BIAS_FIELDS:            # present only for estimators with those states
            assert (getattr(back.tracks[name], key) is None) == (getattr(track, key) is None), (name, key)
            if getattr(track, key) is not None:
                np.testing.assert_array_equal(getattr(back.tracks[name], key), getattr(track, key))
    for kind, inn in solution.innovations.items():
        np.testing.assert_array_equal(back.innovations[kind].z, inn.z)
        np.testing.assert_array_equal(back.innovations[kind].accepted, inn.accepted)


def test_nan_only_where_an_uncertainty_was_not_computed(written, tmp_path):
    """NaN is allowed in the 1-sigma fields (not computed at that epoch), never in a state."""
    solution, _ = written
    ds = solution_to_dataset(solution).copy(deep=True)  # never touch the fixture's arrays
    var = f"{solution.primary}_lat"
    ds[var].values[1] = np.nan
    bad = tmp_path / "nan_state.nc"
    ds.to_netcdf(bad, engine="h5netcdf")
    with pytest.raises(StreamError, match=rf"nan_state.nc: {var}: non-finite value nan at index \(1,\)"):
        read_solution(bad)
    ds = solution_to_dataset(solution).copy(deep=True)  # never touch the fixture's arrays
    var = f"{solution.primary}_vel_cov_m2_s2"
    ds[var].values[0, 0, 0] = np.inf
    ds.to_netcdf(tmp_path / "inf_sigma.nc", engine="h5netcdf")
    with pytest.raises(StreamError, match=rf"{var}: non-finite value inf"):
        read_solution(tmp_path / "inf_sigma.nc")


@pytest.mark.parametrize("name,has_accel", [("ekf", False), ("ekf-map", False), ("ekf-full", True),
                                             ("isam2", True), ("fixed-lag", True), ("batch", True)])
def test_estimators_with_bias_states_report_them(stream_and_map, name, has_accel):
    """The paper's EKF has gyro but no accelerometer states; ekf-full and the graph have both."""
    track = (solution := run_estimator(name, *stream_and_map)).tracks[solution.primary]
    assert track.gyro_bias_rad_s.shape == (len(track.t), 3) and track.gyro_bias_cov_rad2_s2.shape == (len(track.t), 3, 3)
    assert (track.accel_bias_m_s2 is not None) == (track.accel_bias_cov_m2_s4 is not None) == has_accel


def test_strided_smoother_covariances_are_nan_between_strides(stream_and_map):
    """What the NaN allowance exists for: the smoothers compute marginals every few keyframes."""
    solution = run_estimator("fixed-lag", *stream_and_map)
    sigma = solution.tracks["lagged"].sigma_att_rad
    assert np.isnan(sigma).any() and np.isfinite(sigma).any()


def test_a_solution_file_of_the_older_layout_is_refused_with_what_to_do(written, tmp_path):
    """Before the covariances, tracks held 1-sigma values (``*_sigma_att_rad``)."""
    solution, _ = written
    ds = solution_to_dataset(solution).copy(deep=True)
    name = solution.primary
    ds = ds.rename({f"{name}_att_cov_rad2": f"{name}_sigma_att_rad"})
    ds.to_netcdf(tmp_path / "old.nc", engine="h5netcdf")
    with pytest.raises(StreamError, match=rf"old.nc: {name}_att_cov_rad2: missing: .*re-run the estimator"):
        read_solution(tmp_path / "old.nc")


def test_nearest_takes_every_per_epoch_array_at_the_nearest_epochs():
    from gravnav_fg.solution import Track

    k = 5
    t = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    track = Track(t=t, lat=t * 0.1, lon=t * 0.2, h=-t, v_enu=np.tile(t[:, None], 3), q_bn=np.tile(t[:, None], 4),
                  att_cov_rad2=np.zeros((k, 3, 3)), vel_cov_m2_s2=np.zeros((k, 2, 2)),
                  pos_cov_m2=t[:, None, None] * np.ones((k, 2, 2)), extra={"x": t * 10})
    got = track.nearest(np.array([0.0, 1.4, 2.6, 9.0]))
    np.testing.assert_array_equal(got.t, [1.0, 1.0, 3.0, 5.0])
    np.testing.assert_array_equal(got.extra["x"], [10.0, 10.0, 30.0, 50.0])
    np.testing.assert_array_equal(got.pos_cov_m2[:, 0, 0], got.t)
    assert got.gyro_bias_rad_s is None


def test_until_joins_two_tracks_at_a_time():
    from gravnav_fg.solution import Track

    k, t = 4, np.array([1.0, 2.0, 3.0, 4.0])

    def track(value, extra):
        return Track(t=t, lat=np.full(k, value), lon=np.full(k, value), h=np.zeros(k), v_enu=np.zeros((k, 3)),
                     q_bn=np.zeros((k, 4)), att_cov_rad2=np.zeros((k, 3, 3)), vel_cov_m2_s2=np.zeros((k, 2, 2)),
                     pos_cov_m2=np.full((k, 2, 2), value), extra=extra)

    joined = track(1.0, {"a": np.zeros(k)}).until(2.5, track(2.0, {"b": np.ones((k, 3))}))
    np.testing.assert_array_equal(joined.lat, [1.0, 1.0, 2.0, 2.0])
    np.testing.assert_array_equal(joined.pos_cov_m2[:, 0, 0], [1.0, 1.0, 2.0, 2.0])
    assert set(joined.extra) == {"b"} and (joined.extra["b"] == 1).all()      # the earlier track has no "b"
    assert joined.gyro_bias_rad_s is None
    with pytest.raises(ValueError, match="same epochs"):
        track(1.0, {}).until(2.5, track(2.0, {}).nearest(t[:3]))


def test_map_error_nodes_read_back_exactly(tmp_path):
    """A solution's map-error field nodes survive the file, with their units; a solution
    without them reads back without them."""
    from gravnav_fg.solution import MAP_ERROR_NODE_FIELDS, Solution

    rng = np.random.default_rng(2)
    nodes = {key: rng.standard_normal(7) for key in MAP_ERROR_NODE_FIELDS}
    path = tmp_path / "sol.nc"
    write_solution(Solution(estimator="batch", tracks={}, primary="smoothed", map_error_nodes=nodes), path)
    back = read_solution(path)
    assert sorted(back.map_error_nodes) == sorted(MAP_ERROR_NODE_FIELDS)
    for key in MAP_ERROR_NODE_FIELDS:
        np.testing.assert_array_equal(back.map_error_nodes[key], nodes[key])
    assert solution_to_dataset(back)["map_error_node_sigma_mgal"].attrs["units"] == "mGal"
    write_solution(Solution(estimator="ekf", tracks={}, primary="filtered"), path)
    assert read_solution(path).map_error_nodes == {}
