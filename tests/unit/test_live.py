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
