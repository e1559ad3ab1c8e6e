"""``gravnav live`` and ``gravnav replay`` end to end: a 10-min stream replayed at 50 x real
time over localhost into the fixed-lag smoother writes the file runner's estimates."""

import subprocess
import sys

import numpy as np

from gravnav_fg.estimators import run_estimator
from gravnav_fg.live import CSV_COLUMNS
from gravnav_fg.simulation import simulate
from gravnav_fg.stream import write_stream

from _paper import paper_scenario


def test_replay_at_50x_into_live_equals_the_file_runner(tmp_path):
    stream, map_db = simulate(paper_scenario(600.0), seed=12)
    write_stream(stream, tmp_path / "run.nc")
    (tmp_path / "run.toml").write_text(stream.scenario_text)
    cli = [sys.executable, "-m", "gravnav_fg.cli"]
    live = subprocess.Popen([*cli, "live", "--from", "tcp://127.0.0.1:0", "--scenario", str(tmp_path / "run.toml"),
                             "--out", str(tmp_path / "live.csv"), "--status-s", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = live.stderr.readline()
        assert "listening on tcp://127.0.0.1:" in first, first
        port = first.rsplit(":", 1)[1].strip()
        sent = subprocess.run([*cli, "replay", str(tmp_path / "run.nc"), "--to", f"tcp://127.0.0.1:{port}",
                               "--speed", "50"], capture_output=True, text=True, timeout=300)
        assert sent.returncode == 0, sent.stderr
        out, err = live.communicate(timeout=300)
    finally:
        live.kill()
    assert live.returncode == 0, err
    assert "samples" in err and "epochs" in err and "lag" in err           # status lines
    assert "estimates from" in out
    lines = (tmp_path / "live.csv").read_text().strip().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    want = run_estimator("fixed-lag", stream, map_db)
    for name, track in want.tracks.items():
        rows = np.array([[float(v) for v in line.split(",")[1:]] for line in lines[1:] if line.startswith(name + ",")])
        sigma = np.sqrt(np.diagonal(track.pos_cov_m2, axis1=1, axis2=2))
        expected = np.column_stack([track.t, np.rad2deg(track.lat), np.rad2deg(track.lon), track.h, track.v_enu,
                                    sigma])
        np.testing.assert_array_equal(rows, expected)
