"""One solution at a time: ``gravnav evaluate``, ``export`` and ``plot`` against independent
computations."""

import csv
import json

import numpy as np
import pytest

from _paper import paper_scenario
from gravnav_fg.attitude import dcm_from_euler, dcm_from_quat
from gravnav_fg.cli import main
from gravnav_fg.estimators import run_estimator
from gravnav_fg.evaluate import TRACK_COLUMNS, solution_metrics, track_table
from gravnav_fg.gravity.io import write_grid
from gravnav_fg.simulation import simulate
from gravnav_fg.solution import read_solution
from gravnav_fg.stream import write_stream


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("evaluate")
    stream, map_db = simulate(paper_scenario(300.0), 3)
    write_stream(stream, d / "s.nc")
    write_grid(map_db, d / "m.nc")
    other, _ = simulate(paper_scenario(300.0), 4)
    write_stream(other, d / "other.nc")
    for name in ("ekf", "fixed-lag"):
        assert main(["run", str(d / "s.nc"), "--estimator", name, "--map", str(d / "m.nc"), "--quiet",
                     "--out", str(d / f"{name}.nc")]) == 0
    return d, stream, map_db


@pytest.mark.parametrize("name", ["ekf", "fixed-lag"])
def test_evaluate_matches_an_independent_error_computation(files, name, capsys):
    d, stream, map_db = files
    assert main(["evaluate", str(d / f"{name}.nc"), "--truth", str(d / "s.nc"), "--json", str(d / f"{name}.json")]) == 0
    result = json.loads((d / f"{name}.json").read_text())
    track = read_solution(d / f"{name}.nc").tracks[result["track"]]
    truth = stream.truth
    i = np.searchsorted(truth.t, track.t - 1e-9)
    r = 6378137.0  # a sphere: 1 % is enough
    de = (track.lon - truth.lon[i]) * r * np.cos(truth.lat[i])
    dn = (track.lat - truth.lat[i]) * r
    assert result["pos_rms_m"] == pytest.approx(np.sqrt(np.mean(de**2 + dn**2)), rel=0.01)
    assert result["track"] == {"ekf": "filtered", "fixed-lag": "lagged"}[name]
    assert 0 < result["nis_gravity_mean"] < 10 and 0 <= result["nees_pos_inside"] <= 1
    assert f"pos_rms_m: {result['pos_rms_m']:.6g}" in capsys.readouterr().out


def test_evaluate_refuses_another_stream(files, capsys):
    d, _, _ = files
    assert main(["evaluate", str(d / "ekf.nc"), "--truth", str(d / "other.nc")]) == 2
    assert "other.nc: stream_hash: this stream" in capsys.readouterr().err


def test_export_gives_degrees_metres_and_the_same_attitude(files):
    d, _, _ = files
    assert main(["export", str(d / "fixed-lag.nc"), "--out", str(d / "fl.csv")]) == 0
    with open(d / "fl.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    track = read_solution(d / "fixed-lag.nc").tracks["lagged"]
    assert tuple(rows[0]) == TRACK_COLUMNS and len(rows) == len(track.t)
    col = {c: np.array([float(r[c]) for r in rows]) for c in TRACK_COLUMNS}
    np.testing.assert_allclose(col["lat_deg"], np.rad2deg(track.lat), rtol=1e-15)
    assert np.all((col["heading_deg"] >= 0) & (col["heading_deg"] < 360))
    # heading, pitch, roll rebuild the solution's attitude (an independent convention check)
    c = dcm_from_euler(*np.deg2rad([col["heading_deg"], col["pitch_deg"], col["roll_deg"]]))
    np.testing.assert_allclose(c, dcm_from_quat(track.q_bn), atol=1e-12)
    # the smoother's strided covariances: NaN where not computed, finite elsewhere
    assert np.isnan(col["sigma_east_m"]).any() and np.isfinite(col["sigma_east_m"]).any()


def test_track_table_velocity_columns():
    stream, map_db = simulate(paper_scenario(30.0), 1)
    track = run_estimator("ekf", stream, map_db).tracks["filtered"]
    table = track_table(track)
    np.testing.assert_array_equal(table["v_north_m_s"], track.v_enu[:, 1])
    np.testing.assert_array_equal(table["sigma_v_east_m_s"], track.sigma_vel_m_s[:, 0])


def test_plot_writes_the_track_and_error_figures(files, capsys):
    d, _, _ = files
    assert main(["plot", str(d / "ekf.nc"), "--truth", str(d / "s.nc"), "--out", str(d / "figs")]) == 0
    for name in ("track", "errors_position", "errors_velocity", "errors_attitude"):
        assert (d / "figs" / f"{name}.png").stat().st_size > 1000
    assert main(["plot", str(d / "ekf.nc"), "--out", str(d / "figs2")]) == 2
    assert "--truth/--map" in capsys.readouterr().err


def test_solution_metrics_without_truth_are_nis_only(files):
    d, stream, map_db = files
    import dataclasses

    solution = read_solution(d / "ekf.nc")
    scalars, errors = solution_metrics(solution, dataclasses.replace(stream, truth=None), map_db)
    assert errors is None and "pos_rms_m" not in scalars and np.isfinite(scalars["nis_log_mean"])


def _errors(t, pos_m, nees_pos):
    from gravnav_fg.metrics import TrackErrors

    nan = np.full(len(t), np.nan)
    return TrackErrors(t=t, att_rad=np.zeros((len(t), 3)), vel_m_s=np.zeros((len(t), 2)), pos_m=pos_m,
                       gyro_bias_rad_s=np.zeros((len(t), 3)), accel_bias_m_s2=np.zeros((len(t), 3)), nees_att=nan,
                       nees_vel=nan, nees_pos=nees_pos, nees_gyro_bias=nan, nees_accel_bias=nan)


def test_capture_needs_the_final_window_inside_one_cell_and_the_own_ellipse():
    from gravnav_fg.metrics import THREE_SIGMA_NEES_2D, capture

    t = np.arange(0.0, 3600.0, 10.0)
    pos = np.zeros((len(t), 2))
    pos[t < 1000.0] = [3000.0, -200.0]              # off by two cells east until t = 1000 s
    nees = np.ones(len(t))
    cell = np.array([1600.0, 1850.0])
    cap = capture(_errors(t, pos, nees), cell, 1800.0)
    assert cap.converged and cap.time_s == 1000.0 and cap.rms_m == 0.0 and cap.inside_ellipse == 1.0
    late = pos.copy()
    late[-1] = [0.0, 1900.0]                        # one epoch a cell off north at the end
    assert not capture(_errors(t, late, nees), cell, 1800.0).converged
    overconfident = nees.copy()
    overconfident[t > 3000.0] = 2 * THREE_SIGMA_NEES_2D   # 60 of 180 window epochs outside 3 sigma
    cap = capture(_errors(t, pos, overconfident), cell, 1800.0)
    assert not cap.converged and cap.inside_ellipse == pytest.approx(1 - 59 / 180, abs=0.01)
    assert np.isnan(cap.time_s)
