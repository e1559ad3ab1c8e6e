"""Estimator configuration files laid over a stream's scenario, and the estimators' start."""

import json

import numpy as np
import pytest

from _paper import paper_scenario
from gravnav_fg.errors import ScenarioError
from gravnav_fg.estimators import run_estimator
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate
from gravnav_fg.start import estimator_scenario, initial_sins_state, parse_estimator_config, read_estimator_config


@pytest.fixture(scope="module")
def short_run():
    return simulate(paper_scenario(120.0), seed=3)


def test_a_config_file_overrides_the_streams_tables_key_by_key(short_run):
    stream, _ = short_run
    tables = parse_estimator_config('[estimator.graph]\nlag_s = 120.0\n[estimator.map_error]\nsigma_mgal = 2.0\n')
    own = parse_scenario(stream.scenario_text).estimator
    scenario = estimator_scenario(stream, tables)
    # the stream's own tables keep the keys the file does not set (its keyframe interval, its
    # map-error length)
    assert set(own["graph"]) == {"dt_kf_s"}
    assert scenario.estimator["graph"] == dict(own["graph"], lag_s=120.0)
    assert scenario.estimator["map_error"] == dict(own["map_error"], sigma_mgal=2.0)
    assert estimator_scenario(stream).estimator == own        # the stream's scenario is untouched


@pytest.mark.parametrize("text, key, message", [
    ("[estimator.graph]\nlag = 1.0\n", "estimator.graph.lag", "unknown key"),
    ("[estimator.graph]\nlag_s = -1.0\n", "estimator.graph.lag_s", ""),
    ("[estimator.kalman]\nx = 1\n", "estimator.kalman", "unknown table"),
    ("[imu]\nrate_hz = 1.0\n", "imu", "only [estimator.<table>]"),
    ("[estimator.graph\n", "<toml>", "not valid TOML"),
])
def test_bad_config_files_name_the_file_the_key_and_the_value(tmp_path, text, key, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        read_estimator_config(path)
    assert str(path) in str(err.value) and key in str(err.value) and message in str(err.value)


def test_the_override_changes_the_run_and_is_recorded_in_the_solution(short_run):
    stream, map_db = short_run
    base = run_estimator("ekf", stream, map_db)
    tables = parse_estimator_config("[estimator.ekf]\ngravity_sigma_mgal = 50.0\nuse_log = false\n")
    tuned = run_estimator("ekf", stream, map_db, config=tables)
    assert json.loads(tuned.meta["estimator_config"])["ekf"] == {"gravity_sigma_mgal": 50.0, "use_log": False}
    assert "log" not in tuned.innovations or not len(tuned.innovations["log"].t)
    # without the log the velocity is the free-inertial one plus what 50-mGal gravity tells
    assert np.abs(base.tracks["filtered"].v_enu - tuned.tracks["filtered"].v_enu).max() > 1e-3


def test_initial_state_is_the_streams_nav_init(short_run):
    stream, _ = short_run
    state = initial_sins_state(stream.nav_init, -20.0)
    init = stream.nav_init
    assert (state.lat, state.lon, state.h, state.t) == (init.lat, init.lon, -20.0, init.t0)
    np.testing.assert_array_equal(state.q_bn, init.q_bn)
