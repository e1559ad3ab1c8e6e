"""``gravnav live`` and ``gravnav replay`` end to end: a 10-min stream replayed at 50 x real
time over localhost into the fixed-lag smoother, ``live`` killed (SIGKILL) mid-run and
restarted from its checkpoint, the sender resumed: the estimates file is the file runner's,
every epoch once."""

import subprocess
import sys
import time

import numpy as np

from gravnav_fg.estimators import run_estimator
from gravnav_fg.live import CSV_COLUMNS
from gravnav_fg.simulation import simulate
from gravnav_fg.stream import write_stream

from _paper import paper_scenario

CLI = [sys.executable, "-m", "gravnav_fg.cli"]


def _start_live(tmp_path):
    live = subprocess.Popen([*CLI, "live", "--from", "tcp://127.0.0.1:0", "--scenario", str(tmp_path / "run.toml"),
                             "--out", str(tmp_path / "live.csv"), "--checkpoint", str(tmp_path / "ck"),
                             "--status-s", "2", "--flush-s", "0.2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    said = [live.stderr.readline()]
    while said[-1] and "listening on" not in said[-1]:       # "resumed from ..." comes first after a restart
        said.append(live.stderr.readline())
    assert "listening on tcp://127.0.0.1:" in said[-1], said
    return live, said[-1].rsplit(":", 1)[1].strip(), "".join(said)


def _replay(tmp_path, port):
    return subprocess.Popen([*CLI, "replay", str(tmp_path / "run.nc"), "--to", f"tcp://127.0.0.1:{port}",
                             "--speed", "50"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_replay_at_50x_into_live_killed_and_restarted_equals_the_file_runner(tmp_path):
    stream, map_db = simulate(paper_scenario(600.0), seed=12)
    write_stream(stream, tmp_path / "run.nc")
    (tmp_path / "run.toml").write_text(stream.scenario_text)
    live, port, said = _start_live(tmp_path)
    assert "resumed" not in said
    sender = _replay(tmp_path, port)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:               # mid-run: some 200 estimates out
        out = tmp_path / "live.csv"
        if out.exists() and out.read_text().count("\n") > 200:
            break
        time.sleep(0.1)
    live.kill()
    live.wait(timeout=30)
    sender.wait(timeout=60)
    rows_before = (tmp_path / "live.csv").read_text().count("\n")
    assert 200 < rows_before < 1100                  # killed mid-run, not after it

    live, port, said = _start_live(tmp_path)
    assert "resumed from" in said, said
    sender = _replay(tmp_path, port)
    try:
        assert sender.wait(timeout=300) == 0, sender.stderr.read()
        out, err = live.communicate(timeout=300)
    finally:
        live.kill()
        sender.kill()
    assert live.returncode == 0, err
    assert "samples" in err and "epochs" in err and "lag" in err           # status lines
    assert "estimates from" in out
    lines = (tmp_path / "live.csv").read_text().strip().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS) and ",".join(CSV_COLUMNS) not in lines[1:]
    want = run_estimator("fixed-lag", stream, map_db)
    for name, track in want.tracks.items():
        rows = np.array([[float(v) for v in line.split(",")[1:]] for line in lines[1:] if line.startswith(name + ",")])
        sigma = np.sqrt(np.diagonal(track.pos_cov_m2, axis1=1, axis2=2))
        expected = np.column_stack([track.t, np.rad2deg(track.lat), np.rad2deg(track.lon), track.h, track.v_enu,
                                    sigma])
        np.testing.assert_array_equal(rows, expected)
