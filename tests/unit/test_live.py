"""The live feed: protocol lines parsed or refused by reason (fuzzed), and a replayed stream
through a localhost socket giving the file runner's estimates."""

import io
import queue
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gravnav_fg.estimators import run_estimator
from gravnav_fg.live import (CSV_COLUMNS, FIELDS, MAX_LINE_BYTES, REASONS, LiveRun, ProtocolError, format_line,
                             parse_line, read_lines, replay, serve, stream_lines)
from gravnav_fg.simulation import simulate
from gravnav_fg.start import estimator_scenario

from _paper import paper_scenario


def test_lines_read_back_exactly_and_bad_ones_are_refused_by_reason():
    values = (0.1, -1e-300, 2.0 / 3.0, 1e5, 7.0, -0.0, 3.14159)
    assert parse_line(format_line("imu", *values)) == ("imu", values)
    assert parse_line(b"   \n") is None
    cases = {b"imu 1 2 3\n": "field_count", b"imu 1 2 3 4 5 6 x\n": "not_a_number", b"warp 1\n": "unknown_kind",
             b"grav 1 nan\n": "not_finite", b"grav 1 inf\n": "not_finite", b"\xff\xfe\n": "not_ascii",
             b"log " + b"1 " * MAX_LINE_BYTES + b"\n": "too_long",
             b"init 0 0 0 0 0 0 0 1 0 0 0 100 sideways\n": "bad_value",
             b"init 0 0 0 0 0 0 0 1 0 0 0 -100 enu\n": "bad_value"}
    for line, reason in cases.items():
        with pytest.raises(ProtocolError) as err:
            parse_line(line)
        assert err.value.reason == reason, line


def test_an_over_long_line_is_read_in_bounded_pieces_and_refused_once():
    data = b"grav 1 2\n" + b"x" * (10 * MAX_LINE_BYTES) + b"\ngrav 3 4\n"
    lines = list(read_lines(io.BytesIO(data)))
    assert len(lines) == 3 and all(len(line) <= MAX_LINE_BYTES + 1 for line in lines)
    run = LiveRun("ekf", None, None, io.StringIO())
    for line in lines:
        run.feed(line)
    assert run.rejected == {"before_init": 2, "too_long": 1}


@settings(max_examples=400, derandomize=True, deadline=None)
@given(st.one_of(st.binary(max_size=2 * MAX_LINE_BYTES),
                 st.lists(st.sampled_from(sorted(FIELDS)) | st.text(max_size=8) |
                          st.floats(allow_nan=True).map(repr), max_size=16).map(lambda p: " ".join(p).encode())))
def test_any_line_is_parsed_or_refused_with_a_named_reason(raw):
    try:
        parsed = parse_line(raw)
    except ProtocolError as exc:
        assert exc.reason in REASONS
        return
    assert parsed is None or (parsed[0] in FIELDS and len(parsed[1]) == FIELDS[parsed[0]])
    run = LiveRun("ekf", None, None, io.StringIO())
    run.feed(raw)          # before init: counted, never raised (init needs a scenario: not fed here)
    assert sum(run.rejected.values()) <= 1


@pytest.fixture(scope="module")
def short_stream():
    faults = "\n[[faults.imu_gap]]\nstart_s = 200.0\nduration_s = 6.0\n"
    return simulate(paper_scenario(300.0, extra=faults), seed=4)


def _rows(csv_text):
    lines = csv_text.strip().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    out = {}
    for line in lines[1:]:
        name, *values = line.split(",")
        out.setdefault(name, []).append([float(v) for v in values])
    return {name: np.array(rows) for name, rows in out.items()}


def _expected(track):
    sigma = np.sqrt(np.diagonal(track.pos_cov_m2, axis1=1, axis2=2))
    return np.column_stack([track.t, np.rad2deg(track.lat), np.rad2deg(track.lon), track.h, track.v_enu, sigma])


@pytest.mark.parametrize("name", ["ekf", "fixed-lag", "isam2"])
def test_a_stream_replayed_through_a_socket_gives_the_file_runners_estimates(short_stream, name, monkeypatch):
    """Every estimate written as it is made (isam2's smoothed track: at the end) equals the
    file runner's, to the last bit (NaN where the file runner has no covariance); refused
    lines are counted, not fatal."""
    stream, map_db = short_stream
    want = run_estimator(name, stream, map_db)
    out, bound = io.StringIO(), queue.Queue()
    run = LiveRun(name, estimator_scenario(stream), map_db, out)
    server = threading.Thread(target=serve, args=(run, ("127.0.0.1", 0)), kwargs={"on_listening": bound.put})
    server.start()
    address = bound.get(timeout=30)
    lines = list(stream_lines(stream))
    garbage = [b"grav 1 2 3\n", lines[5], b"\xff\x01\n"]       # malformed, out of order, not ASCII
    import gravnav_fg.live as live
    monkeypatch.setattr(live, "stream_lines", lambda _: iter(lines[:12] + garbage + lines[12:]))
    replay(stream, address)
    server.join(timeout=120)
    assert not server.is_alive() and run.ended
    assert run.rejected == {"field_count": 1, "out_of_order": 1, "not_ascii": 1}
    got = _rows(out.getvalue())
    assert set(got) == set(want.tracks)
    for track_name, track in want.tracks.items():
        np.testing.assert_array_equal(got[track_name], _expected(track))


def test_addresses_are_checked_and_only_the_loopback_listens_by_default():
    from gravnav_fg.errors import InputError
    from gravnav_fg.live import parse_address

    assert parse_address("tcp://127.0.0.1:5760", "--from") == ("127.0.0.1", 5760)
    assert parse_address("-", "--from") is None
    for bad in ("udp://x:1", "tcp://host", "tcp://host:99999", "tcp://host:port"):
        with pytest.raises(InputError, match=r"--from"):
            parse_address(bad, "--from")
    run = LiveRun("ekf", None, None, io.StringIO())
    with pytest.raises(InputError, match=r"not the loopback interface; listening there takes --allow-remote"):
        serve(run, ("0.0.0.0", 0))


def _reset(sock):
    """Close ``sock`` with a reset (RST) rather than an orderly end of the connection."""
    import socket
    import struct

    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


def test_a_port_in_use_and_nobody_listening_are_named_errors_not_tracebacks(short_stream):
    import socket

    from gravnav_fg.errors import InputError

    stream, _ = short_stream
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=rf"--from: tcp://127.0.0.1:{port}: cannot listen there"):
            serve(LiveRun("ekf", None, None, io.StringIO()), ("127.0.0.1", port))
    with pytest.raises(InputError, match=rf"--to: tcp://127.0.0.1:{port}: cannot connect within 0.2 s"):
        replay(stream, ("127.0.0.1", port), connect_timeout_s=0.2)


def test_a_sender_resetting_the_connection_ends_the_input_there(short_stream):
    """The lines before the reset are taken and the run finishes on them (as at the end of a
    file without ``end``), where a reset used to raise out of ``serve``."""
    import socket

    stream, map_db = short_stream
    lines = list(stream_lines(stream))[:2000]
    run, bound, result = LiveRun("ekf", estimator_scenario(stream), map_db, io.StringIO()), queue.Queue(), []
    server = threading.Thread(target=lambda: result.append(serve(run, ("127.0.0.1", 0), on_listening=bound.put)))
    server.start()
    sender = socket.create_connection(bound.get(timeout=30))
    assert sender.makefile("rb").readline() == b"resume 0\n"
    sender.sendall(b"".join(lines))
    for _ in range(600):                 # every line taken before the reset (it would drop unread ones)
        if run.lines == len(lines):
            break
        server.join(timeout=0.1)
    _reset(sender)
    server.join(timeout=60)
    assert not server.is_alive() and result and not run.ended
    assert run.lines == len(lines)


def test_a_receiver_closing_the_connection_is_a_named_error_of_replay(short_stream):
    import socket

    from gravnav_fg.errors import InputError

    stream, _ = short_stream
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        address = listener.getsockname()

        def receive_a_little():
            conn, _ = listener.accept()
            conn.sendall(b"resume 0\n")
            conn.recv(1000)
            _reset(conn)

        receiver = threading.Thread(target=receive_a_little)
        receiver.start()
        with pytest.raises(InputError, match=rf"--to: tcp://127.0.0.1:{address[1]}: the receiver closed the connection"):
            replay(stream, address)
        receiver.join(timeout=30)


def _checkpointed_run(stream, map_db, tmp_path, estimator="ekf", lines=None):
    """Feed ``lines`` (default the whole stream's) into a run restarted from ``tmp_path/ck``
    (new or not) with estimates in ``tmp_path/live.csv``; returns the run."""
    from gravnav_fg.live import resume, run_identity

    scenario = estimator_scenario(stream)
    run, files = resume(tmp_path / "ck", tmp_path / "live.csv",
                        lambda out, journal, present: LiveRun(estimator, scenario, map_db, out, 1.0, journal, present),
                        run_identity(estimator, scenario, map_db))
    try:
        for line in lines if lines is not None else stream_lines(stream):
            if not run.feed(line):
                break
        if run.ended:
            run.finish()
    finally:
        for f in files:
            f.close()
    return run


def test_a_checkpoint_is_only_resumed_by_its_own_run_and_rebuilds_a_lost_estimates_file(short_stream, tmp_path):
    """Stopped after 3000 lines and restarted, the estimates file is the uninterrupted run's;
    deleted, it is written again whole from the journal; a restart with another estimator,
    scenario or map is refused, naming the checkpoint's run file and the key."""
    from dataclasses import replace
    from types import SimpleNamespace

    from gravnav_fg.errors import InputError
    from gravnav_fg.live import RUN_FILE, resume, run_identity

    stream, map_db = short_stream
    lines = list(stream_lines(stream))
    whole = io.StringIO()
    run = LiveRun("ekf", estimator_scenario(stream), map_db, whole)
    for line in lines:
        run.feed(line)
    run.finish()
    _checkpointed_run(stream, map_db, tmp_path, lines=lines[:3000])
    assert not (tmp_path / "live.csv").read_text() == whole.getvalue()
    resumed = _checkpointed_run(stream, map_db, tmp_path, lines=lines[3000:])
    assert resumed.ended and (tmp_path / "live.csv").read_text() == whole.getvalue()
    (tmp_path / "live.csv").unlink()
    _checkpointed_run(stream, map_db, tmp_path, lines=[])
    assert (tmp_path / "live.csv").read_text() == whole.getvalue()

    scenario = estimator_scenario(stream)
    others = {"estimator": run_identity("ekf-full", scenario, map_db),
              "scenario_sha256": run_identity("ekf", replace(scenario, text=scenario.text + "\n"), map_db),
              "map_identity": run_identity("ekf", scenario, SimpleNamespace(identity="another map"))}
    for key, identity in others.items():
        with pytest.raises(InputError, match=rf"{RUN_FILE}: {key}: the checkpoint's run has"):
            resume(tmp_path / "ck", tmp_path / "live.csv", None, identity)
    assert (tmp_path / "live.csv").read_text() == whole.getvalue()       # refused before anything was opened
