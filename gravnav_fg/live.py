"""Running an online estimator on a live feed: the line protocol, the runner and the replay.

Protocol (ASCII lines, fields separated by blanks, SI units, times in s on the IMU's clock):

=========  ==============================================================================
``init``   ``init t0 lat_rad lon_rad h_m v_e v_n v_u q0 q1 q2 q3 imu_rate_hz log_model``:
           the initial navigation state (scalar-first q_bn; ``log_model`` ``enu`` or
           ``body``); first, once
``imu``    ``imu t dtheta_x dtheta_y dtheta_z dv_x dv_y dv_z``: one increment (rad, m/s,
           body frame) ending at ``t``
``log``    ``log t v_1 v_2``: log velocity (m/s; east, north or lateral, forward)
``grav``   ``grav t g``: gravimeter reading (m/s^2)
``depth``  ``depth t h``: height from the depth sensor (m, up)
``end``    no more samples
=========  ==============================================================================

Samples come in time order over all sensors. A line longer than :data:`MAX_LINE_BYTES`,
not ASCII, of an unknown kind, with the wrong number of fields, a field that is not a finite
number, a sample before ``init`` or a second ``init`` is refused and counted by its reason
(:data:`REASONS`); so is a sample the estimator refuses (``out_of_order``, ``off_grid``).
Nothing in a message is executed or unpickled. Floats written by :func:`format_line` (Python's
``repr``) read back exactly, so a replayed stream gives the file runner's solution.

:class:`LiveRun` feeds the parsed samples into an online estimator
(:mod:`gravnav_fg.online`) and appends each estimate, as soon as it is made, to a CSV file
(:data:`CSV_COLUMNS`; flushed every ``flush_s``). Restart (:func:`resume`): every line received
is journaled before it is used; a restarted run feeds the journal again (the estimators are
deterministic), writes only the estimates the file lacks and tells the sender, on connecting,
how many lines it already has (``resume N``), so that no epoch is lost or written twice. The
checkpoint records what its run is (:func:`run_identity`); another run's restart is refused.
"""

import collections
import contextlib
import math
import time

import numpy as np

from .online import SampleRefused, stream_samples

#: Longest accepted line, bytes (an ``imu`` line of 17-digit floats is about 180).
MAX_LINE_BYTES = 512
#: Number of fields after the kind.
FIELDS = {"init": 13, "imu": 7, "log": 3, "grav": 2, "depth": 2, "end": 0}
#: The push method of each sample kind.
PUSH = {"imu": "push_imu", "log": "push_log", "grav": "push_gravity", "depth": "push_depth"}
#: Why a line can be refused.
REASONS = ("too_long", "not_ascii", "unknown_kind", "field_count", "not_a_number", "not_finite", "bad_value",
           "before_init", "repeated_init", "out_of_order", "off_grid")
#: Columns of the estimates file.
CSV_COLUMNS = ("track", "t_s", "lat_deg", "lon_deg", "h_m", "v_east_m_s", "v_north_m_s", "v_up_m_s",
               "sigma_east_m", "sigma_north_m")
#: Estimators that run online.
ONLINE_ESTIMATORS = ("ekf", "ekf-map", "ekf-full", "fixed-lag", "isam2")


class ProtocolError(ValueError):
    """A refused line; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason, detail=""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def parse_line(raw):
    """One protocol line (bytes, with or without its newline) -> ``(kind, values)`` or None
    for a blank line; ``values`` a tuple of floats (``init``: and the log model, a str).

    Raises
    ------
    ProtocolError
    """
    if len(raw) > MAX_LINE_BYTES:
        raise ProtocolError("too_long", f"{len(raw)} bytes")
    try:
        parts = raw.decode("ascii").split()
    except UnicodeDecodeError:
        raise ProtocolError("not_ascii") from None
    if not parts:
        return None
    kind, fields = parts[0], parts[1:]
    if kind not in FIELDS:
        raise ProtocolError("unknown_kind", kind[:20])
    if len(fields) != FIELDS[kind]:
        raise ProtocolError("field_count", f"{kind} takes {FIELDS[kind]} fields, got {len(fields)}")
    extra = ()
    if kind == "init":
        if fields[-1] not in ("enu", "body"):
            raise ProtocolError("bad_value", "log_model must be enu or body")
        fields, extra = fields[:-1], (fields[-1],)
    try:
        values = tuple(float(f) for f in fields)
    except ValueError:
        raise ProtocolError("not_a_number") from None
    if not all(math.isfinite(v) for v in values):
        raise ProtocolError("not_finite")
    if kind == "init" and values[-1] <= 0:
        raise ProtocolError("bad_value", "imu_rate_hz must be positive")
    return kind, values + extra


def format_line(kind, *values):
    """A protocol line (bytes, newline-terminated); floats as ``repr`` (exact round trip)."""
    return " ".join([kind, *(v if isinstance(v, str) else repr(float(v)) for v in values)]).encode() + b"\n"


def stream_lines(stream):
    """A stream file as protocol lines: ``init``, the samples one by one in push order
    (:func:`gravnav_fg.online.stream_samples`), ``end``."""
    n = stream.nav_init
    yield format_line("init", n.t0, n.lat, n.lon, n.h, *n.v_enu, *n.q_bn, stream.imu_rate_hz, stream.log_model)
    kind_of = {"imu": "imu", "log": "log", "gravity": "grav", "depth": "depth"}
    for kind, t, *values in stream_samples(stream, single=True):
        yield format_line(kind_of[kind], t, *(v for value in values for v in np.atleast_1d(value)))
    yield format_line("end")


def read_lines(binary_file):
    """Lines of a binary file object, each at most :data:`MAX_LINE_BYTES` + 1 bytes read at
    once: a longer line comes as one over-long marker line (refused as ``too_long``), its
    rest skipped, so memory stays bounded whatever the sender does. A connection the sender
    resets ends the lines there, as the end of the file does."""
    with contextlib.suppress(ConnectionError):
        while True:
            line = binary_file.readline(MAX_LINE_BYTES + 1)
            if not line:
                return
            if len(line) > MAX_LINE_BYTES and not line.endswith(b"\n"):
                while True:                     # skip the rest of the over-long line
                    rest = binary_file.readline(MAX_LINE_BYTES + 1)
                    if not rest or rest.endswith(b"\n"):
                        break
            yield line


def make_online(name, nav_init, imu_rate_hz, log_model, map_db, scenario):
    """An online estimator of :data:`ONLINE_ESTIMATORS` (its ``[estimator.*]`` settings from
    ``scenario``, as :func:`gravnav_fg.estimators.run_estimator` takes them)."""
    from dataclasses import replace

    if name in ("fixed-lag", "isam2"):
        from .graph.modes import OnlineSmoother
        return OnlineSmoother(nav_init, imu_rate_hz, log_model, map_db, scenario, name)
    from .ekf.filter import Ekf, ekf_config_from_scenario
    from .measurements import map_error_model_from_scenario

    config = ekf_config_from_scenario(scenario)
    if name == "ekf-full":
        config = replace(config, model="full", map_error_state=map_error_model_from_scenario(scenario).enabled)
    elif name == "ekf-map":
        config = replace(config, map_error_state=True)
    return Ekf(nav_init, imu_rate_hz, log_model, map_db, scenario, config)


class LiveRun:
    """Protocol lines in, estimates out (CSV, appended as they are made).

    Parameters
    ----------
    estimator : str
        One of :data:`ONLINE_ESTIMATORS`.
    scenario : gravnav_fg.scenario.Scenario
        Sensor specifications, initial uncertainty, ``[estimator.*]`` tables.
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    out : file object
        Text file the estimates are written to (a header first).
    flush_s : float
        Flush ``out`` at most this often (wall time, s).
    journal : binary file object, optional
        Every line received is appended to it (and flushed to the operating system) before it
        is used: the run can be restarted from it (:func:`resume`).
    present : dict, optional
        {track: rows} already in ``out`` (a restart): those are not written again, nor the
        header.
    """

    def __init__(self, estimator, scenario, map_db, out, flush_s=1.0, journal=None, present=None):
        self.name, self.scenario, self.map_db, self.out, self.flush_s = estimator, scenario, map_db, out, flush_s
        self.journal, self.present = journal, dict(present or {})
        self.estimator = None
        self.rejected = collections.Counter()
        self.lines, self.samples, self.epochs, self.written = 0, 0, 0, {}
        self.latency_s = []               # per accepted sample: wall time until its push returned
        self.newest_t = self.estimate_t = math.nan
        self.ended = False
        self._flushed = time.monotonic()
        if present is None:
            out.write(",".join(CSV_COLUMNS) + "\n")

    def feed(self, raw):
        """Take one protocol line; returns False once ``end`` came."""
        tick = time.perf_counter()
        self.lines += 1
        if self.journal is not None:
            self.journal.write(raw if raw.endswith(b"\n") else raw + b"\n")
            self.journal.flush()
        try:
            parsed = parse_line(raw)
        except ProtocolError as exc:
            self.rejected[exc.reason] += 1
            return True
        if parsed is None:
            return True
        kind, values = parsed
        if kind == "end":
            self.ended = True
            return False
        if kind == "init":
            if self.estimator is not None:
                self.rejected["repeated_init"] += 1
                return True
            from .stream import NavInit
            t0, lat, lon, h, *rest = values
            nav_init = NavInit(t0, lat, lon, h, np.array(rest[0:3]), np.array(rest[3:7]))
            self.estimator = make_online(self.name, nav_init, rest[7], rest[8], self.map_db, self.scenario)
            return True
        if self.estimator is None:
            self.rejected["before_init"] += 1
            return True
        t, data = values[0], np.array(values[1:])
        args = (data[:3], data[3:]) if kind == "imu" else (data[0],) if len(data) == 1 else (data,)
        try:
            getattr(self.estimator, PUSH[kind])(t, *args)
        except SampleRefused as exc:
            self.rejected[exc.reason] += 1
            return True
        self.samples += 1
        self.newest_t = t
        self._write_new()
        self.latency_s.append(time.perf_counter() - tick)
        return True

    def _write_new(self, final=False):
        for name, count in self.estimator.recorded().items():
            start = self.written.get(name, 0)
            if count > start:
                self._write(name, self.estimator.track_rows(name, start), start)
                self.written[name] = count
                self.epochs += count - start
        now = time.monotonic()
        if final or now - self._flushed >= self.flush_s:
            self.out.flush()
            self._flushed = now

    def _write(self, name, track, first=0):
        """Write ``track``'s epochs, the first of which is the track's epoch ``first``, except
        those already in the file (a restart)."""
        sigma = np.sqrt(np.diagonal(track.pos_cov_m2, axis1=1, axis2=2))
        lat, lon = np.rad2deg(track.lat), np.rad2deg(track.lon)
        for i in range(max(0, self.present.get(name, 0) - first), len(track.t)):
            row = (track.t[i], lat[i], lon[i], track.h[i], *track.v_enu[i], *sigma[i])
            self.out.write(",".join([name, *(repr(float(v)) for v in row)]) + "\n")
        if len(track.t):                    # the newest estimate of any track
            self.estimate_t = float(np.fmax(self.estimate_t, track.t[-1]))

    def finish(self):
        """Finish the estimator (the epochs still waiting, e.g. the fixed-lag window) and write
        the rest; returns its :class:`gravnav_fg.solution.Solution` (None without ``init``)."""
        if self.estimator is None:
            self.out.flush()
            return None
        solution = self.estimator.finish()
        self._write_new()
        for name, track in solution.tracks.items():      # made at the end (isam2's smoothed track)
            if name not in self.written:
                self._write(name, track)
                self.written[name] = len(track.t)
                self.epochs += len(track.t)
        self._write_new(final=True)
        return solution

    def status(self):
        """One status line: samples, epochs written, estimate lag behind the newest sample,
        latency, refusals."""
        lat = np.array(self.latency_s[-2000:]) * 1e3
        p50 = f"{np.median(lat):.2f}" if lat.size else "-"
        refused = sum(self.rejected.values())
        return (f"samples {self.samples} | epochs {self.epochs} | lag {self.newest_t - self.estimate_t:.1f} s | "
                f"latency p50 {p50} ms | refused {refused}")


def parse_address(text, option):
    """``tcp://HOST:PORT`` -> (host, port), or ``"-"`` -> None (standard input/output).

    Raises
    ------
    gravnav_fg.errors.InputError
        Naming ``option`` and the value.
    """
    from .errors import InputError

    if text == "-":
        return None
    if not text.startswith("tcp://") or ":" not in text[6:]:
        raise InputError(option, text, "expected tcp://HOST:PORT or - (standard input/output)")
    host, _, port = text[6:].rpartition(":")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(option, text, "the port must be a number 0-65535")
    return host.strip("[]"), int(port)


LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _url(address):
    """``tcp://HOST:PORT`` of a (host, port) address (IPv6 hosts bracketed)."""
    host, port = address
    return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"


def check_listening(address, allow_remote=False):
    """Refuse (InputError naming ``--from``) to listen on a host other than the loopback
    unless ``allow_remote``."""
    from .errors import InputError

    if address is not None and address[0] not in LOOPBACK and not allow_remote:
        raise InputError("--from", address[0], "not the loopback interface; listening there takes --allow-remote")


def serve(run, address, allow_remote=False, status=None, status_s=1.0, on_listening=None):
    """Feed ``run`` (:class:`LiveRun`) from ``address`` ((host, port): listen there and take
    one connection, to which it first sends ``resume N``, N the lines it has already taken
    (non-zero after a restart, :func:`resume`); None: standard input) until ``end`` or the end
    of the input, then :meth:`LiveRun.finish`. ``status``: called with a status line every ``status_s``;
    ``on_listening``: called with the (host, port) bound (port 0 picks a free one).

    Raises
    ------
    gravnav_fg.errors.InputError
        For a host other than the loopback without ``allow_remote``, or an address that
        cannot be listened on (e.g. a port in use).
    """
    import socket
    import sys

    from .errors import InputError

    check_listening(address, allow_remote)
    shown = time.monotonic()

    def consume(binary):
        nonlocal shown
        for line in read_lines(binary):
            if not run.feed(line):
                break
            if status and time.monotonic() - shown >= status_s:
                status(run.status())
                shown = time.monotonic()

    if address is None:
        consume(sys.stdin.buffer)
    else:
        family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as server:
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                server.bind(address)
            except OSError as exc:
                raise InputError("--from", _url(address), f"cannot listen there: {exc.strerror} (port 0 picks a "
                                                         f"free one)") from None
            server.listen(1)
            if on_listening:
                on_listening(server.getsockname()[:2])
            conn, _ = server.accept()
            with conn, conn.makefile("rb") as binary:
                with contextlib.suppress(ConnectionError):   # a sender gone at once: read_lines ends
                    conn.sendall(f"resume {run.lines}\n".encode())       # lines already taken (a restart)
                consume(binary)
    solution = run.finish()
    if status:
        status(run.status())
    return solution


def replay(stream, address, speed=0.0, connect_timeout_s=10.0, out=None):
    """Send a stream file as protocol lines (:func:`stream_lines`) to ``address`` ((host,
    port), connecting, retried until ``connect_timeout_s``; the lines the receiver says it
    already has, ``resume N``, are skipped) or to ``out`` (a binary file), paced at ``speed``
    times real time (0: as fast as possible). Returns the lines sent.

    Raises
    ------
    gravnav_fg.errors.InputError
        When nothing listens at ``address`` within ``connect_timeout_s``, or the receiver
        closes the connection before the stream is sent.
    """
    import itertools
    import socket

    from .errors import InputError

    def send_all(binary, skip=0):
        t_first, start, sent = None, time.monotonic(), 0
        for line in itertools.islice(stream_lines(stream), skip, None):
            if speed > 0 and not line.startswith((b"init", b"end")):
                t = float(line.split(b" ", 2)[1])
                t_first = t if t_first is None else t_first
                ahead = (t - t_first) / speed - (time.monotonic() - start)
                if ahead > 0.002:
                    binary.flush()
                    time.sleep(ahead)
            binary.write(line)
            sent += 1
        binary.flush()
        return sent

    if address is None:
        return send_all(out)
    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            conn = socket.create_connection(address, timeout=connect_timeout_s)
            break
        except OSError as exc:
            if time.monotonic() > deadline:
                raise InputError("--to", _url(address), f"cannot connect within {connect_timeout_s:g} s: "
                                                        f"{exc.strerror or exc} (is 'gravnav live' listening there?)"
                                 ) from None
            time.sleep(0.05)
    try:
        with conn, conn.makefile("rb") as reply, conn.makefile("wb", buffering=1 << 16) as binary:
            greeting = reply.readline(64).split()
            skip = int(greeting[1]) if len(greeting) == 2 and greeting[0] == b"resume" and greeting[1].isdigit() else 0
            return send_all(binary, skip)
    except ConnectionError as exc:
        raise InputError("--to", _url(address), f"the receiver closed the connection ({exc.strerror or exc}); "
                                                "one run with --checkpoint resumes where it stopped when both "
                                                "are started again") from None


JOURNAL = "journal.lines"
#: The checkpoint's record of what the run is (:func:`resume`).
RUN_FILE = "run.json"


def _complete_lines(path):
    """Cut a file written line by line back to its last complete line (a kill -9 may have
    left half a line); returns its lines."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with open(path, "r+b") as f:
            f.truncate(end)
    return data[:end].splitlines(keepends=True)


def run_identity(estimator, scenario, map_db):
    """What a checkpoint's journal can only be fed again into: the estimator, the scenario
    file's SHA-256 (its sensors and ``[estimator.*]`` settings) and the map's identity."""
    import hashlib

    return {"estimator": estimator, "scenario_sha256": hashlib.sha256(scenario.text.encode()).hexdigest(),
            "map_identity": map_db.identity}


def _check_identity(run_path, identity):
    """Refuse (InputError naming ``run_path`` and the first key that differs) a checkpoint
    made by another run than ``identity``."""
    import json

    from .errors import InputError

    try:
        made = json.loads(run_path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(run_path, "<file>", f"cannot be read ({exc}): this checkpoint is not a complete one of "
                                             "gravnav live; give a new --checkpoint directory") from None
    for key, value in identity.items():
        if made.get(key) != value:
            raise InputError(run_path, key, f"the checkpoint's run has {made.get(key)!r}, this one {value!r}: "
                                            "restart with the same --estimator, --scenario and --map, or give a "
                                            "new --checkpoint directory")


def resume(checkpoint, out_path, make_run, identity):
    """Restart a live run from its checkpoint directory: the estimates file cut to its last
    complete line, every journaled line fed again into a fresh run (the estimator is
    deterministic, so it reaches the state it had; the estimates already in the file are
    not written again, and all of them if the file is gone), the journal kept open for the
    lines to come.

    Parameters
    ----------
    checkpoint : pathlib.Path
        The directory (created if new: then a fresh run).
    out_path : pathlib.Path
        The estimates file (CSV).
    make_run : callable
        ``make_run(out, journal, present) -> LiveRun``.
    identity : dict
        :func:`run_identity` of this run, written with a new checkpoint (:data:`RUN_FILE`);
        a checkpoint of another run is refused.

    Returns
    -------
    run : LiveRun
    files : tuple
        The open (out, journal) files, for the caller to close.

    Raises
    ------
    gravnav_fg.errors.InputError
        For a checkpoint of another estimator, scenario or map.
    """
    import json

    from .report.html import write_text_atomic

    checkpoint.mkdir(parents=True, exist_ok=True)
    journal_path, run_path = checkpoint / JOURNAL, checkpoint / RUN_FILE
    if not journal_path.exists():       # a new checkpoint: what the run is, before any line
        write_text_atomic(json.dumps(identity, indent=1, sort_keys=True) + "\n", run_path)
        out, journal = open(out_path, "w"), open(journal_path, "wb")
        return make_run(out, journal, None), (out, journal)
    _check_identity(run_path, identity)
    written = _complete_lines(out_path) if out_path.exists() else []
    present = collections.Counter(line.split(b",", 1)[0].decode() for line in written[1:])
    out = open(out_path, "a" if written else "w")       # without its header: every estimate again
    run = make_run(out, None, present if written else None)
    for line in _complete_lines(journal_path):
        run.feed(line)
    run.journal = open(journal_path, "ab")
    return run, (out, run.journal)
