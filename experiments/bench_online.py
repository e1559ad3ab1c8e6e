"""Online operation: the fixed-lag smoother fed through a localhost socket, its per-sample
latency, and its memory over a long run fed sample block by sample block.

    python experiments/bench_online.py [--quick] [--seed 3] [--hours H] [--worker-minutes M]
                                       [--study-runs N] [--keyframe-s S] [--parts live,long,workers,study]

1. Simulates the paper scenario (``paper-nav-grade.toml``) for 60 min (``--quick``: 10 min),
   replays it as fast as possible (``gravnav_fg.live.replay``, one protocol line per sample)
   into a :class:`gravnav_fg.live.LiveRun` of the fixed-lag smoother listening on
   127.0.0.1, and measures the wall time from the connection to the last estimate written:
   ``figure: live_realtime_ratio`` (stream duration over that time) and
   ``figure: live_p99_latency_ms`` (99th percentile over the samples of the time from a
   line's arrival to its push returning, estimates written; queueing in the socket is not
   counted). The run must write the file runner's estimates (checked; exit 1 otherwise).
2. Simulates the paper scenario for 24 h (``--quick``: 3 h; ``--hours`` sets it) into a
   stream file without truth (as a recorded stream) and runs the fixed-lag smoother on it in a
   fresh process, as ``gravnav run`` does (the IMU read in chunks): ``figure:
   fixedlag_24h_peak_rss_mb`` (the process's lifetime peak resident set; with ``--quick`` the
   figure holds the 3-h value) and ``fixedlag_24h_realtime_ratio``.
3. Simulates the paper scenario for 300 min (``--quick``: 30 min; ``--worker-minutes`` sets it)
   into a stream file and a map file and runs each of :data:`WORKER_ESTIMATORS` and the
   free-inertial reference on it as a study does (:func:`gravnav_fg.study.run_study` on that
   stream: each estimator a task in a new worker process forked from the study's server, the
   batch from the fixed-lag solution; ``pmf-ekf`` runs its own point-mass filter, which a study
   with ``pmf`` gives it): ``figure: study_worker_peak_rss_mb``, the largest peak resident set
   of those workers over their measured runs (as the study records it, ``peak_rss_mb``: from
   after the task's warm-up to the run's end; each one's is printed with its resident set at
   its start), and ``figure: streaming_worker_peak_rss_mb``, the largest of the estimators
   whose memory does not grow with the run (all but ``isam2`` and ``batch``, which hold the
   whole run's graph). A fresh interpreter running one estimator (part 2) reads higher: its
   lifetime peak counts its own imports and every library page they touched, where a forked
   worker's peak is counted from after its task's warm-up.
4. Runs the headline study (``experiments/ekf_vs_smoother.py``'s: every aided estimator, the
   free-inertial reference and the bounds) over ``--study-runs`` runs (default 20; ``--quick``:
   2 runs of 10 min) of 300 min on all cores, from simulation to report: ``figure:
   study_wall_s`` (with fewer than 20 runs, the measured wall time scaled to 20 runs, said so),
   and each estimator's mean task wall time per run (where the time goes) and the largest peak
   resident set of its workers.

Parts 3 and 4 first run a one-run, 3-min study, unmeasured, so that numba's kernels are in its
cache (:func:`_common.compile_kernels`): their figures are those of an installed package, not of a
fresh checkout's first study, whose first tasks compile the kernels (an EKF's worker then
takes about 30 s more and starts at about 390 MB).

``--keyframe-s`` runs the smoothers of every part with that keyframe interval
(``[estimator.graph] dt_kf_s``; default the scenario's, 5 s; the package's default is 1 s): the
smoothers' cost and the whole-run graphs' memory are per keyframe (see
``experiments/keyframe_sweep.py`` for what 5-s keyframes cost in accuracy).

``--parts`` runs some of them (default all). Exits 1 when a figure could not be measured.
"""

import io
import queue
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import PAPER_SCENARIO, argument_parser, compile_kernels, keyframes_config, print_figure

from gravnav_fg.estimators import AIDED, run_estimator
from gravnav_fg.live import LiveRun, replay, serve
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import simulate
from gravnav_fg.start import estimator_scenario


def live_figures(stream, map_db, config=None):
    """(realtime ratio, p99 latency ms, estimates equal to the file runner's); ``config``:
    ``[estimator.*]`` tables laid over the stream's."""
    out, bound = io.StringIO(), queue.Queue()
    run = LiveRun("fixed-lag", estimator_scenario(stream, config), map_db, out, flush_s=np.inf)
    server = threading.Thread(target=serve, args=(run, ("127.0.0.1", 0)), kwargs={"on_listening": bound.put})
    server.start()
    address = bound.get(timeout=60)
    started = time.perf_counter()
    replay(stream, address)
    server.join()
    wall = time.perf_counter() - started
    duration = float(stream.imu_t[-1] - stream.nav_init.t0)
    want = run_estimator("fixed-lag", stream, map_db, config=config).tracks["lagged"]
    rows = [line.split(",") for line in out.getvalue().splitlines()[1:] if line.startswith("lagged,")]
    got_t = np.array([float(r[1]) for r in rows])
    got_lat = np.array([float(r[2]) for r in rows])
    equal = np.array_equal(got_t, want.t) and np.array_equal(got_lat, np.rad2deg(want.lat))
    return duration / wall, 1e3 * float(np.percentile(run.latency_s, 99)), equal


#: The estimators of the worker-memory measurement (with the free-inertial reference every study has).
WORKER_ESTIMATORS = ("ekf", "ekf-full", "pmf-ekf", "fixed-lag", "isam2", "batch")
#: Those that keep the whole run's factor graph (their memory grows with it).
WHOLE_RUN = ("isam2", "batch")
#: One estimator run in a fresh process, as ``gravnav run``: read the stream (not its truth) and
#: the map, run one estimator (the smoothers' keyframe interval the fourth argument, if not empty), print
#: the resident set after the imports, the process's peak and the run's wall time (s).
WORKER = """
import sys, time
from gravnav_fg.estimators import AIDED, run_estimator
from gravnav_fg.gravity.io import read_grid
from gravnav_fg.simulation import check_map_identity
from gravnav_fg.stream import read_stream
from gravnav_fg.study.tasks import proc_status_mb
libs = proc_status_mb("VmRSS")
stream = read_stream(sys.argv[1], truth=False)
started = time.perf_counter()
config = {"graph": {"dt_kf_s": float(sys.argv[4])}} if sys.argv[4] else None
run_estimator(sys.argv[3], stream, check_map_identity(stream, read_grid(sys.argv[2])), config=config)
print(libs, proc_status_mb("VmHWM"), time.perf_counter() - started)
"""


def simulated_files(seconds, seed, directory, truth=True):
    """(stream file, map file) of a ``seconds``-long paper run in ``directory`` (``gravnav simulate``)."""
    import subprocess

    path, map_path = Path(directory) / f"stream_{seconds:g}.nc", Path(directory) / "map.nc"
    subprocess.run([sys.executable, "-m", "gravnav_fg.cli", "simulate", str(PAPER_SCENARIO), "--seed", str(seed),
                    "--duration", str(seconds), "--out", str(path), "--map-out", str(map_path), "--quiet"],
                   check=True, capture_output=True)
    if not truth:
        from dataclasses import replace

        from gravnav_fg.stream import read_stream, write_stream
        write_stream(replace(read_stream(path, imu_in_memory=True), truth=None), path)
    return path, map_path


def worker(path, map_path, name, keyframe_s=None):
    """(RSS after the imports MB, lifetime peak RSS MB, run wall s) of a fresh process running
    estimator ``name`` on a stream file (smoother keyframes every ``keyframe_s``, default the
    scenario's); NaN (and the error printed) if it failed."""
    import subprocess

    done = subprocess.run([sys.executable, "-c", WORKER, str(path), str(map_path), name,
                           "" if keyframe_s is None else repr(keyframe_s)], capture_output=True, text=True)
    if done.returncode != 0:
        print(f"{name} worker failed: {done.stderr[-300:]}")
        return np.nan, np.nan, np.nan
    return tuple(float(v) for v in done.stdout.split()[-3:])


#: The runs the study figure is named for.
STUDY_RUNS = 20


def study_figures(runs, minutes, seed, directory, keyframe_s=None):
    """(wall time s of the headline study, {estimator: (mean task wall s per run, largest
    worker peak RSS MB)}); the smoothers' keyframes every ``keyframe_s`` (default the scenario's)."""
    from gravnav_fg.study import run_study

    config = keyframes_config(keyframe_s, directory)
    compile_kernels(seed)
    started = time.perf_counter()
    study = run_study(Path(directory) / "study", estimators=AIDED, scenario=PAPER_SCENARIO, runs=runs, seed=seed,
                      duration_s=minutes * 60.0, config=config)
    wall = time.perf_counter() - started
    if study.failures:
        print(f"study failures: {study.failures}")
        return np.nan, {}
    return wall, {name: (agg["wall_s"], agg["peak_rss_mb"]) for name, agg in study.aggregate.items()}


def main(argv=None):
    parser = argument_parser(__doc__, "10-min live replay, 3-h long run", seed=3)
    parser.add_argument("--hours", type=float, help="length of the long run (default 24, --quick 3)")
    parser.add_argument("--worker-minutes", type=float, help="stream length of the worker-memory runs "
                                                             "(default 300, --quick 30)")
    parser.add_argument("--study-runs", type=int, help=f"runs of the study (default {STUDY_RUNS}, --quick 2)")
    parser.add_argument("--keyframe-s", type=float, help="the smoothers' keyframe interval, s (default the "
                                                         "scenario's, 5 s)")
    parser.add_argument("--parts", default=",".join(PARTS), help=f"what to run, of {','.join(PARTS)}")
    args = parser.parse_args(argv)
    parts = args.parts.split(",")
    if unknown := set(parts) - set(PARTS):
        parser.error(f"--parts: unknown {', '.join(sorted(unknown))} (expected some of {','.join(PARTS)})")
    ok = True
    if "live" in parts:
        ok &= live_part(args)
    if "long" in parts:
        ok &= long_part(args)
    if "workers" in parts:
        ok &= workers_part(args)
    if "study" in parts:
        ok &= study_part(args)
    return 0 if ok else 1


def live_part(args):
    live_s = 600.0 if args.quick else 3600.0
    text = PAPER_SCENARIO.read_text()
    stream, map_db = simulate(parse_scenario(with_duration(text, live_s, str(PAPER_SCENARIO))), seed=args.seed)
    config = {"graph": {"dt_kf_s": args.keyframe_s}} if args.keyframe_s is not None else None
    ratio, p99, equal = live_figures(stream, map_db, config)
    ok = print_figure("live_realtime_ratio", ratio, "x")
    ok &= print_figure("live_p99_latency_ms", p99, "ms")
    print(f"live estimates equal to the file runner's: {equal}")
    keyframes_said(args)
    return ok and bool(equal)


def long_part(args):
    long_s = 3600.0 * (args.hours if args.hours is not None else 3.0 if args.quick else 24.0)
    with tempfile.TemporaryDirectory() as directory:
        files = simulated_files(long_s, args.seed, directory, truth=False)
        libs, rss, wall = worker(*files, "fixed-lag", args.keyframe_s)
    ok = print_figure("fixedlag_24h_peak_rss_mb", rss, "MB")
    print(f"(the process's resident set after its imports, before any data: {libs:.0f} MB)")
    ok &= print_figure("fixedlag_24h_realtime_ratio", long_s / wall, "x")
    if long_s != 24 * 3600.0:
        print(f"(the long run is {long_s / 3600:g} h; the '24h' figures hold its values)")
    keyframes_said(args)
    return ok


def workers_part(args):
    from gravnav_fg.study import run_study

    minutes = args.worker_minutes or (30.0 if args.quick else 300.0)
    with tempfile.TemporaryDirectory() as directory:
        config = keyframes_config(args.keyframe_s, directory)
        compile_kernels(args.seed)
        stream, map_path = simulated_files(minutes * 60.0, args.seed, directory)
        study = run_study(Path(directory) / "study", estimators=WORKER_ESTIMATORS,
                          streams=[stream], map_path=map_path, bounds=False, progress=False, config=config)
    if study.failures:
        print(f"study failures: {study.failures}")
        return False
    peaks = {s["estimator"]: s["peak_rss_mb"] for s in study.summaries}
    for s in study.summaries:
        print(f"study worker, {s['estimator']}: peak RSS {s['peak_rss_mb']:.0f} MB (at its start "
              f"{s['rss_start_mb']:.0f} MB; {s['memory_method']})")
    ok = print_figure("study_worker_peak_rss_mb", max(peaks.values()), "MB")
    ok &= print_figure("streaming_worker_peak_rss_mb", max(v for k, v in peaks.items() if k not in WHOLE_RUN), "MB")
    if minutes != 300.0:
        print(f"(worker streams of {minutes:g} min; the figures are for 300 min by name)")
    keyframes_said(args)
    return ok


def keyframes_said(args):
    """Say the smoothers' keyframe interval under the figures when it is not the scenario's."""
    if args.keyframe_s is not None:
        print(f"(the smoothers' keyframes every {args.keyframe_s:g} s)")


def study_part(args):
    runs = args.study_runs or (2 if args.quick else STUDY_RUNS)
    minutes = 10.0 if args.quick else 300.0
    with tempfile.TemporaryDirectory() as directory:
        wall, per_run = study_figures(runs, minutes, args.seed, directory, args.keyframe_s)
    for name, (seconds, peak) in per_run.items():
        print(f"study task wall, {name}: {seconds:.1f} s per run; its workers' peak RSS up to {peak:.0f} MB")
    ok = print_figure("study_wall_s", wall * STUDY_RUNS / runs, "s")
    keyframes_said(args)
    if runs != STUDY_RUNS or minutes != 300.0:
        print(f"(measured {wall:.0f} s for {runs} runs of {minutes:g} min, scaled to {STUDY_RUNS} runs)")
    return ok


#: The parts of the benchmark, in order.
PARTS = ("live", "long", "workers", "study")


if __name__ == "__main__":
    sys.exit(main())
