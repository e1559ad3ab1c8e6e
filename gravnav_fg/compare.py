"""Monte Carlo comparison harness: every estimator on identical saved streams (issue 6).

:func:`run_study` simulates each run once, saves its stream, runs every estimator on that
very file (its SHA-256 is recorded in every solution), measures errors against the truth,
consistency and cost, compares the estimators run by run with a paired test and writes a
report (:mod:`gravnav_fg.report.study`). Studies can also reprocess existing or recorded
streams (no truth): then accuracy metrics are left out and innovations, NIS and tracks shown.

Layout of a study directory ``DIR``::

    study.json                              the study's specification
    map.nc                                  the map database every run carries
    map.key                                 what it was made from (scenario text, code version)
    streams/run0003_<key>.nc                run 3's stream
    solutions/run0003_<estimator>.nc        solution files (``stream_hash`` inside)
    results/run0003_<estimator>_<key>.nc    per-run errors, NEES/NIS series, latencies and
                                            the scalar metrics (attribute ``summary_json``)
    results/run0003_bound_<key>.nc          the run's posterior Cramer-Rao bounds (studies
                                            with truth; :mod:`gravnav_fg.bounds`)
    report.html, summary.md, metrics.csv, metrics.json, figures/*.png

Run seeds: run ``r`` of a study with seed ``S`` uses the first 32-bit word of
``numpy.random.SeedSequence([S, r])`` (:func:`run_seed`), so runs are independent and a run
can be reproduced alone (``gravnav simulate --seed <run seed>`` writes the identical file).

Resuming: a stream's name carries a key hashing (scenario text, run seed, code version), a
result's a key hashing (stream SHA-256, estimator, lag, map file, code version). Existing
files with the expected key are reused, so an interrupted study resumes where it stopped;
every file is written atomically (temporary file + ``os.replace``), so a killed study leaves
complete files or none. The code version is the package version plus a digest of the
package's source files: changing the code invalidates earlier results.

Bounds: in a study with truth each run also gets its filtering, fixed-lag and smoothing
bounds (:func:`gravnav_fg.bounds.posterior_bounds`, task name :data:`BOUND`), and every
estimator its efficiency: its position RMS over the matching bound's (:data:`MATCHING_BOUND`),
with a bootstrap 95 % interval over the runs.

Executors: tasks (one simulation per run, then one task per run and estimator) run on a
``concurrent.futures.ProcessPoolExecutor`` (all cores by default) or, with
``executor="dask"``, on an existing ``dask.distributed`` cluster (``scheduler`` address);
Dask workers must see ``DIR`` (a shared file system) and have ``gravnav_fg`` installed.

Cost: each local task runs in a new worker process (so every estimator starts from the same
state: stream read, map loaded), first on the stream's first :data:`WARMUP_S` seconds,
unmeasured (numba compiles or loads its kernels then; the time is recorded as ``warmup_s``),
then on the whole stream, measured. Peak memory: the worker resets the kernel's resident-set
high-water mark (``/proc/self/clear_refs``, Linux) before the measured run and reads ``VmHWM``
after it, which counts C++ (GTSAM) allocations too; ``peak_increase_mb`` subtracts the
resident set at the start. Where that is unavailable, ``resource.getrusage`` ``ru_maxrss``
(the process's lifetime peak) is reported; ``memory_method`` says which. Tasks sharing one
process (Dask threads) share its peak.
"""

import concurrent.futures as cf
import contextlib
import functools
import hashlib
import json
import os
import re
import signal
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from . import metrics
from .errors import InputError
from .cf import with_cf_attributes
from .estimators import ESTIMATORS, REFERENCE, run_estimator
from .evaluate import solution_metrics
from .provenance import code_version, portable_path, provenance
from .report.html import write_text_atomic
from .scenario import parse_scenario, with_duration
from .solution import write_solution
from .stream import read_stream, stream_hash, stream_head, write_dataset_atomic, write_stream

#: The unaided reference row (cheap): free-inertial SINS with depth-aided height.
EXECUTORS = ("local", "dask")
#: Duration of the scenario in ``--quick`` studies, s.
QUICK_DURATION_S = 600.0
#: Seconds of the stream every estimator first runs on, unmeasured, so that compiling its
#: kernels (numba's JIT, or loading them from numba's cache) is not counted as its cost.
WARMUP_S = 120.0


@dataclass(frozen=True)
class StudySpec:
    """What a study computes (picklable; handed to every task).

    Either a scenario (``scenario_text``, ``runs``, ``seed``) or existing stream files
    (``stream_paths``, one run each, e.g. recorded data; ``map_path`` optional).
    """

    out: str
    estimators: tuple
    scenario_text: str = ""
    scenario_source: str = ""
    runs: int = 0
    seed: int = 0
    stream_paths: tuple = ()
    map_path: str = ""
    lag_s: float = 60.0
    code_version: str = ""
    provenance: tuple = ()
    bounds: bool = False

    @property
    def recorded(self):
        """Whether the study reprocesses given stream files instead of simulating."""
        return bool(self.stream_paths)

    @property
    def n_runs(self):
        return len(self.stream_paths) if self.recorded else self.runs


def run_seed(seed, run):
    """The seed of run ``run`` of a study seeded ``seed`` (both non-negative integers)."""
    return int(np.random.SeedSequence([int(seed), int(run)]).generate_state(1)[0])


def _key(obj):
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def stream_path(spec, run):
    """Stream file of run ``run``."""
    if spec.recorded:
        return Path(spec.stream_paths[run])
    key = _key({"scenario": spec.scenario_text, "run_seed": run_seed(spec.seed, run), "code": spec.code_version})
    return Path(spec.out) / "streams" / f"run{run:04d}_{key}.nc"


def solution_path(spec, run, estimator):
    return Path(spec.out) / "solutions" / f"run{run:04d}_{estimator}.nc"


def result_path(spec, run, estimator, stream_sha256):
    """Result file of (run, estimator) computed from the stream with that SHA-256."""
    key = _key({"stream": stream_sha256, "estimator": estimator, "lag_s": spec.lag_s,
                "map": spec.map_path, "code": spec.code_version})
    return Path(spec.out) / "results" / f"run{run:04d}_{estimator}_{key}.nc"


# --------------------------------------------------------------------------- worker tasks

@functools.lru_cache(maxsize=2)
def scenario_products(text, source):
    """(scenario, truth, (true field, map database)) of a scenario text (cached per process)."""
    from .simulation import build_field_and_map
    from .trajectory import generate_truth

    scenario = parse_scenario(text, source)
    truth = generate_truth(scenario)
    return scenario, truth, build_field_and_map(scenario, truth)


@functools.lru_cache(maxsize=4)
def _estimation_map(spec_out, map_path, scenario_text):
    """The map database estimators use: the study's ``map.nc``, the given map file or the map
    rebuilt from a recorded stream's scenario."""
    from .gravity.io import read_grid

    if map_path:
        return read_grid(map_path)
    if not scenario_text:
        return read_grid(Path(spec_out) / "map.nc")
    from .simulation import build_field_and_map
    return build_field_and_map(parse_scenario(scenario_text, "<stream scenario>"))[1]


def _map_for(spec, stream):
    from .simulation import check_map_can_be_rebuilt, check_map_identity

    if spec.recorded and not spec.map_path:
        check_map_can_be_rebuilt(stream)
    return check_map_identity(stream, _estimation_map(spec.out, spec.map_path,
                                                      stream.scenario_text if spec.recorded else ""))


def study_stream(spec, run):
    """(stream, map database) of run ``run`` of a study, as its estimators read them."""
    stream = read_stream(stream_path(spec, run))
    return stream, _map_for(spec, stream)


def simulate_task(spec, run):
    """Simulate run ``run`` and save its stream (unless already saved); returns its file and
    SHA-256."""
    from .simulation import simulate

    path = stream_path(spec, run)
    if not path.exists():
        scenario, truth, field_and_map = scenario_products(spec.scenario_text, spec.scenario_source)
        stream, _ = simulate(scenario, run_seed(spec.seed, run), field_and_map=field_and_map, truth=truth)
        write_stream(stream, path)
    return {"run": run, "stream": str(path), "sha256": stream_hash(path)}


def proc_status_mb(field):
    """A memory field of /proc/self/status (``VmRSS``, ``VmHWM``, ...) in MB (Linux)."""
    match = re.search(rf"^{field}:\s+(\d+)\s+kB", Path("/proc/self/status").read_text(), re.M)
    return int(match.group(1)) / 1024.0


def measured(fn):
    """Call ``fn()``; returns (its result, cost dict: wall_s, rss_start_mb, peak_rss_mb,
    peak_increase_mb, memory_method). See the module docstring for the memory method."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        start_mb, method = proc_status_mb("VmRSS"), "VmHWM"
    except OSError:
        start_mb, method = float("nan"), "ru_maxrss (process lifetime)"
    started = time.perf_counter()
    result = fn()
    wall = time.perf_counter() - started
    if method == "VmHWM":
        peak = proc_status_mb("VmHWM")
    else:
        import resource
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return result, {"wall_s": wall, "rss_start_mb": start_mb, "peak_rss_mb": peak,
                    "peak_increase_mb": peak - start_mb, "memory_method": method, "worker_pid": os.getpid()}


def evaluate(solution, stream, map_db, cost):
    """Per-run metrics of one solution: (xarray Dataset of series, summary dict).

    The summary is :func:`gravnav_fg.evaluate.solution_metrics` (what ``gravnav evaluate``
    prints) plus cost. Series: errors of the primary track against the truth at its epochs
    (``epoch_t``, ``att_rad``, ``vel_m_s``, ``pos_m``, ``nees_<group>`` of each of
    :data:`gravnav_fg.metrics.NEES_GROUPS`, the track's own ``sigma_*``),
    NIS of each innovation kind (``nis_<kind>``) and update latencies. Without truth only NIS,
    latencies and cost.
    """
    track = solution.tracks[solution.primary]
    duration = float(stream.imu_t[-1] - stream.nav_init.t0)
    p50, p99 = metrics.latency_stats_ms(solution.update_latency_s)
    scalars, err = solution_metrics(solution, stream, map_db)
    summary = dict(cost, realtime_ratio=duration / cost["wall_s"], duration_s=duration,
                   latency_p50_ms=p50, latency_p99_ms=p99, n_updates=int(len(solution.update_latency_s)), **scalars)
    data = {"latency_s": (("update",), np.asarray(solution.update_latency_s, float)),
            "track_t": (("track",), np.asarray(track.t, float)), "track_lat": (("track",), np.asarray(track.lat, float)),
            "track_lon": (("track",), np.asarray(track.lon, float))}
    if err is not None:
        pos_sigma = np.sqrt(np.diagonal(np.asarray(track.pos_cov_m2, float), axis1=1, axis2=2))
        data.update(epoch_t=(("epoch",), err.t), att_rad=(("epoch", "axis3"), err.att_rad),
                    vel_m_s=(("epoch", "axis2"), err.vel_m_s), pos_m=(("epoch", "axis2"), err.pos_m),
                    **{f"nees_{g.name}": (("epoch",), getattr(err, f"nees_{g.name}")) for g in metrics.NEES_GROUPS},
                    sigma_att_rad=(("epoch", "axis3"), np.asarray(track.sigma_att_rad, float)),
                    sigma_vel_m_s=(("epoch", "axis2"), np.asarray(track.sigma_vel_m_s, float)),
                    sigma_pos_m=(("epoch", "axis2"), pos_sigma))
    for kind, inn in solution.innovations.items():
        dof = summary[f"nis_{kind}_dof"]
        data[f"nis_{kind}_t"] = ((f"nis_{kind}_time",), np.asarray(inn.t, float))
        data[f"nis_{kind}"] = ((f"nis_{kind}_time",), metrics.nis(inn) if len(inn.t) else np.zeros(0))
        z = np.asarray(inn.z, float).reshape(len(inn.t), dof)
        sigma = np.sqrt(np.diagonal(np.asarray(inn.s, float).reshape(len(inn.t), dof, dof), axis1=1, axis2=2))
        data[f"innov_{kind}_z"] = ((f"nis_{kind}_time", f"innov_{kind}_dim"), z)
        data[f"innov_{kind}_sigma"] = ((f"nis_{kind}_time", f"innov_{kind}_dim"), sigma)
    return with_cf_attributes(xr.Dataset(data, attrs={"gravnav_kind": "compare-result"})), summary


def estimate_task(spec, run, estimator, stream_file, sha256):
    """Run ``estimator`` on run ``run``'s saved stream; write its solution and result files.

    Refuses a stream whose bytes no longer hash to ``sha256`` (every estimator of a run must
    see the identical file). Returns the run's summary dict.
    """
    stream = read_stream(stream_file)
    if stream_hash(stream_file) != sha256:
        raise RuntimeError(f"{stream_file}: content changed during the study (SHA-256 mismatch)")
    map_db = _map_for(spec, stream)
    started = time.perf_counter()
    run_estimator(estimator, stream_head(stream, WARMUP_S), map_db, lag_s=spec.lag_s)
    warmup_s = time.perf_counter() - started
    solution, cost = measured(lambda: run_estimator(estimator, stream, map_db, lag_s=spec.lag_s))
    cost["warmup_s"] = warmup_s
    solution.stream_hash = sha256
    write_solution(solution, solution_path(spec, run, estimator))
    ds, summary = evaluate(solution, stream, map_db, cost)
    summary.update(run=run, estimator=estimator, stream_sha256=sha256, stream=portable_path(stream_file, spec.out),
                   run_seed=stream.seeds.get("run_seed"), code_version=spec.code_version)
    ds.attrs["summary_json"] = json.dumps(summary, sort_keys=True)
    write_dataset_atomic(ds, result_path(spec, run, estimator, sha256))
    return summary


#: Task name of a run's posterior Cramer-Rao bounds (not an estimator).
BOUND = "bound"
#: The bound each estimator is measured against: filters against the filtering bound, the
#: fixed-lag smoother's lagged estimate against the fixed-lag bound, smoothed estimates
#: against the smoothing bound.
MATCHING_BOUND = {"ekf": "filter", "ekf-map": "filter", "ekf-full": "filter", "fixed-lag": "fixed-lag",
                  "isam2": "smoother", "batch": "smoother"}


def bound_task(spec, run, stream_file, sha256):
    """Compute run ``run``'s bounds (:func:`gravnav_fg.bounds.posterior_bounds`, fixed lag
    ``spec.lag_s``) and write them as a result file: per kind, the 1-sigma per epoch of
    position (E, N; m), velocity (E, N; m/s) and attitude (E, N, U; rad), and the RMS scalars.
    Returns the summary dict."""
    from .bounds import KINDS, posterior_bounds

    stream = read_stream(stream_file)
    if stream_hash(stream_file) != sha256:
        raise RuntimeError(f"{stream_file}: content changed during the study (SHA-256 mismatch)")
    bounds, cost = measured(lambda: posterior_bounds(stream, _map_for(spec, stream), spec.lag_s))
    summary = {"run": run, "estimator": BOUND, "stream_sha256": sha256, "code_version": spec.code_version,
               "wall_s": cost["wall_s"]}
    data = {"bound_t": (("epoch",), bounds["filter"].t)}       # every kind on the same epochs
    for kind in KINDS:
        b, key = bounds[kind], kind.replace("-", "")
        for name, cov, dims in (("pos_sigma_m", b.pos_cov_m2, "axis2"), ("vel_sigma_m_s", b.vel_cov_m2_s2, "axis2"),
                                ("att_sigma_rad", b.att_cov_rad2, "axis3")):
            data[f"{key}_{name}"] = (("epoch", dims), np.sqrt(np.diagonal(cov, axis1=1, axis2=2)))
        summary[f"{key}_pos_rms_m"] = b.pos_rms_m
        summary[f"{key}_vel_rms_m_s"] = float(np.sqrt(np.mean(np.trace(b.vel_cov_m2_s2, axis1=1, axis2=2))))
        summary[f"{key}_att_rms_deg_U"] = float(np.rad2deg(np.sqrt(np.mean(b.att_cov_rad2[:, 2, 2]))))
    ds = with_cf_attributes(xr.Dataset(data, attrs={"gravnav_kind": "compare-bound",
                                                     "summary_json": json.dumps(summary, sort_keys=True)}))
    write_dataset_atomic(ds, result_path(spec, run, BOUND, sha256))
    return summary


def read_result(path):
    """(summary dict, xarray Dataset) of a result file."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        ds = ds.load()
    return json.loads(ds.attrs["summary_json"]), ds


# --------------------------------------------------------------------------- driver

def _worker_ignores_sigint():
    """Local worker initializer: Ctrl-C (SIGINT, which a terminal sends to the whole process
    group) is the driver's to handle; it stops the workers itself. The worker was started with
    SIGINT blocked (:meth:`_LocalExecutor.submit`), so one that arrived while it started up is
    discarded here rather than raised as a KeyboardInterrupt traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


class _LocalExecutor(cf.ProcessPoolExecutor):
    """The process pool: a new (spawned) process per task, so that every estimator's memory is
    measured from the same start; :meth:`stop` for an interrupted study."""

    def __init__(self, workers):
        super().__init__(max_workers=workers, initializer=_worker_ignores_sigint, max_tasks_per_child=1)

    def submit(self, fn, *args, **kwargs):
        # Workers, and the pool's manager thread (which starts the later ones), inherit the
        # signal mask of the thread that starts them: block SIGINT while they are made.
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            return super().submit(fn, *args, **kwargs)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)

    def stop(self, futures):
        """Kill the workers at once. The pool then counts as broken: ``futures`` fail and no new
        worker starts. A file a worker was writing stays a hidden ``.NAME.*.tmp``, never a
        partial result; the next run of the study removes it."""
        for process in list((getattr(self, "_processes", None) or {}).values()):  # the pool's workers
            process.kill()


class _DaskExecutor:
    """A ``concurrent.futures``-compatible executor on a dask.distributed cluster."""

    def __init__(self, scheduler):
        try:
            from distributed import Client  # lazy and optional: only this executor needs dask
        except ImportError:
            raise InputError("--executor dask", "distributed", "the dask executor needs the optional "
                                                               "dependency: pip install 'gravnav_fg[dask]'") from None

        self.client = Client(scheduler)
        self.executor = self.client.get_executor(pure=False)

    def submit(self, fn, *args):
        return self.executor.submit(fn, *args)

    def stop(self, futures):
        """Cancel ``futures`` (tasks already running on the cluster finish there)."""
        for future in futures:
            future.cancel()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.client.close()


@contextlib.contextmanager
def _sigint_ignored():
    """Ignore SIGINT inside the block (main thread only: elsewhere signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def make_executor(kind="local", workers=None, scheduler=None):
    """A context-managed executor: ``local`` process pool (``workers`` processes, default all
    cores) or ``dask`` (client of the cluster at ``scheduler``). Both have ``stop(futures)``."""
    if kind == "local":
        if workers is not None and not (isinstance(workers, int) and workers >= 1):
            raise InputError("--workers", "workers", f"must be a positive integer, got {workers!r}")
        return _LocalExecutor(workers or os.cpu_count())
    if kind == "dask":
        if not scheduler:
            raise InputError("--executor dask", "--scheduler", "the dask executor needs a scheduler address "
                                                                "(--scheduler tcp://HOST:PORT)")
        return _DaskExecutor(scheduler)
    raise InputError("--executor", kind, f"unknown executor (expected one of {', '.join(EXECUTORS)})")


@dataclass
class Study:
    """Outcome of :func:`run_study`.

    Attributes
    ----------
    spec : StudySpec
    summaries : list of dict
        Per-run, per-estimator metrics (sorted by run, then estimator order).
    aggregate : dict
        estimator -> aggregated metrics (see :mod:`gravnav_fg.report.study`).
    paired : list of dict
        Paired tests of per-run position RMS between estimators.
    executed : list of tuple
        (run, estimator) pairs computed by this call (the others were already done).
    failures : list of dict
        Tasks that raised (run, estimator, error); they are retried by the next call.
    report : pathlib.Path
        The HTML report.
    bounds : dict
        Posterior Cramer-Rao bounds aggregated over the runs (kind -> RMS values and
        curves; empty without truth or with ``bounds=False``).
    """

    spec: StudySpec
    summaries: list
    aggregate: dict
    paired: list
    executed: list
    failures: list
    report: Path
    bounds: dict


def _parse_estimators(estimators, reference):
    names = [e.strip() for e in (estimators.split(",") if isinstance(estimators, str) else estimators) if e.strip()]
    if reference and REFERENCE not in names:
        names.insert(0, REFERENCE)
    for name in names:
        if name not in ESTIMATORS:
            raise InputError("--estimators", name, f"unknown estimator (expected one of {', '.join(ESTIMATORS)})")
    if not names:
        raise InputError("--estimators", "<list>", "no estimator given")
    return tuple(dict.fromkeys(names))


def make_spec(out, estimators=("ekf",), scenario=None, runs=1, seed=0, streams=(), map_path=None,
              lag_s=60.0, duration_s=None, reference=True, bounds=True):
    """Build a :class:`StudySpec` from user arguments (see :func:`run_study`; bounds only for
    simulated studies, whose streams carry the truth)."""
    names = _parse_estimators(estimators, reference)
    if streams:
        return StudySpec(out=str(out), estimators=names, stream_paths=tuple(str(Path(s).resolve()) for s in streams),
                         map_path=str(Path(map_path).resolve()) if map_path else "", lag_s=float(lag_s),
                         code_version=code_version(), provenance=tuple(provenance().items()))
    if scenario is None:
        raise ValueError("give a scenario or stream files")
    if not (isinstance(runs, int) and runs >= 1):
        raise InputError("--runs", "runs", f"must be a positive integer, got {runs!r}")
    if not (isinstance(seed, int) and seed >= 0):
        raise InputError("--seed", "seed", f"must be a non-negative integer, got {seed!r}")
    path = Path(scenario)
    text, source = path.read_text(), portable_path(path)
    if duration_s is not None:
        text = with_duration(text, duration_s, source)
    parse_scenario(text, source)
    return StudySpec(out=str(out), estimators=names, scenario_text=text, scenario_source=source, runs=runs,
                     seed=seed, lag_s=float(lag_s), code_version=code_version(),
                     provenance=tuple(provenance().items()), bounds=bool(bounds))


def _prepare(spec):
    """Create the study directory, write ``study.json`` and (scenario studies) ``map.nc``."""
    out = Path(spec.out)
    for sub in ("streams", "solutions", "results", "figures"):
        (out / sub).mkdir(parents=True, exist_ok=True)
        for stale in (out / sub).glob(".*.tmp"):  # left by a worker killed mid-write
            stale.unlink(missing_ok=True)
    write_text_atomic(json.dumps(asdict(spec), indent=1), out / "study.json")
    if spec.recorded:
        return
    # the map is re-made when the scenario or the code changed (as the streams are, which
    # carry the identity of the map they were made with)
    key, stamp = _key({"scenario": spec.scenario_text, "code": spec.code_version}), out / "map.key"
    if not (out / "map.nc").exists() or not stamp.exists() or stamp.read_text().strip() != key:
        from .gravity.io import write_grid
        write_grid(scenario_products(spec.scenario_text, spec.scenario_source)[2][1], out / "map.nc")
        write_text_atomic(key + "\n", stamp)


def run_study(out, estimators=("ekf",), scenario=None, runs=1, seed=0, streams=(), map_path=None, lag_s=60.0,
              duration_s=None, reference=True, executor="local", workers=None, scheduler=None, progress=True,
              bounds=True):
    """Run (or resume) a comparison study and write its report.

    Parameters
    ----------
    out : path-like
        Study directory (created).
    estimators : str or sequence of str
        Names from :data:`ESTIMATORS` (a comma-separated string is accepted).
    scenario : path-like, optional
        Scenario TOML file to simulate ``runs`` runs of, seeded by ``seed``.
    runs, seed : int
    streams : sequence of path-like, optional
        Existing stream files to reprocess instead (one run each; recorded data may lack truth).
    map_path : path-like, optional
        Map database file for ``streams`` (default: rebuilt from each stream's scenario).
    lag_s : float
        Fixed-lag window, s.
    duration_s : float, optional
        Cut the scenario to this duration (e.g. :data:`QUICK_DURATION_S`).
    reference : bool
        Add the free-inertial reference row.
    executor : {"local", "dask"}
    workers : int, optional
        Local worker processes (default: all cores).
    scheduler : str, optional
        Dask scheduler address (``executor="dask"``).
    progress : bool
        Progress bar over runs x estimators.
    bounds : bool
        Compute each run's posterior Cramer-Rao bounds and the estimators' efficiencies
        (simulated studies only).

    Returns
    -------
    Study

    Raises
    ------
    InputError
        Bad arguments, or a task found the user's input at fault (a corrupt stream, a map of
        another identity): the study stops at once, with that task's message.
    KeyboardInterrupt
        Ctrl-C: the workers are stopped within a few seconds; finished results are kept and a
        rerun computes only the rest.
    """
    from tqdm import tqdm

    spec = make_spec(out, estimators, scenario, runs, seed, streams, map_path, lag_s, duration_s, reference, bounds)
    _prepare(spec)
    executed, failures, done = [], [], {}
    with make_executor(executor, workers, scheduler) as pool, \
            tqdm(total=spec.n_runs * (len(spec.estimators) + spec.bounds), desc="compare", unit="task",
                 disable=not progress) as bar:
        pending = {}

        def schedule(run, stream_file, sha):
            for name in spec.estimators + ((BOUND,) if spec.bounds else ()):
                path = result_path(spec, run, name, sha)
                if path.exists():
                    done[(run, name)] = path
                    bar.update(1)
                elif name == BOUND:
                    pending[pool.submit(bound_task, spec, run, stream_file, sha)] = ("estimate", run, name)
                else:
                    pending[pool.submit(estimate_task, spec, run, name, stream_file, sha)] = ("estimate", run, name)

        for run in range(spec.n_runs):
            path = stream_path(spec, run)
            if path.exists():
                schedule(run, str(path), stream_hash(path))
            else:
                pending[pool.submit(simulate_task, spec, run)] = ("simulate", run, None)
        try:
            while pending:
                finished, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
                for future in finished:
                    kind, run, name = pending.pop(future)
                    try:
                        value = future.result()
                    except InputError:
                        raise  # the user's input is at fault: every other task would fail alike
                    except Exception as exc:  # noqa: BLE001 -- one failed task must not end the study
                        failures.append({"run": run, "estimator": name or "simulate",
                                         "error": f"{type(exc).__name__}: {exc}"})
                        bar.update(len(spec.estimators) + spec.bounds if kind == "simulate" else 1)
                        continue
                    if kind == "simulate":
                        schedule(run, value["stream"], value["sha256"])
                    else:
                        executed.append((run, name))
                        done[(run, name)] = result_path(spec, run, name, value["stream_sha256"])
                        bar.update(1)
        except BaseException:  # Ctrl-C or a user error: stop now; finished results stay for a rerun
            with _sigint_ignored():  # a second Ctrl-C must not abort the stop
                pool.stop(list(pending))
            raise
    order = {name: i for i, name in enumerate(spec.estimators + (BOUND,))}
    results = [done[k] for k in sorted(done, key=lambda k: (k[0], order[k[1]]))]
    agg = aggregate_study(spec, results)
    report = write_study_report(spec, agg, failures)
    return Study(spec=spec, summaries=agg["summaries"], aggregate=agg["aggregate"], paired=agg["paired"],
                 executed=sorted(executed), failures=failures, report=report, bounds=agg["bounds"])


# --------------------------------------------------------------------------- aggregation

class RunAverage:
    """Sums of a per-epoch quantity over runs, on the first run's epochs (later runs are
    matched by time within 1 us; non-finite values do not count)."""

    def __init__(self):
        self.t = None

    def add(self, t, values):
        t, values = np.asarray(t, float), np.asarray(values, float)
        if not t.size:
            return
        if self.t is None:
            self.t, self.total, self.count = t, np.zeros(values.shape), np.zeros(values.shape)
        idx = np.clip(np.searchsorted(self.t, t - 1e-6), 0, len(self.t) - 1)
        ok = np.abs(self.t[idx] - t) <= 1e-6
        v = values[ok]
        finite = np.isfinite(v)
        np.add.at(self.total, idx[ok], np.where(finite, v, 0.0))
        np.add.at(self.count, idx[ok], finite)

    def mean(self, runs):
        """(t, mean over runs) at the epochs where all ``runs`` runs contributed every component."""
        if self.t is None:
            return np.zeros(0), np.zeros(0)
        full = self.count == runs
        keep = full.reshape(len(self.t), -1).all(axis=1)
        return self.t[keep], self.total[keep] / runs


def _rms_over_runs(values):
    values = np.asarray([v for v in values if v is not None and np.isfinite(v)], float)
    return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")


def _aggregate_estimator(summaries, acc, horizontal, latencies):
    """Aggregated metrics of one estimator over its runs."""
    m = len(summaries)
    col = lambda key: [s.get(key) for s in summaries]  # noqa: E731
    durations = np.array(col("duration_s"), float)
    walls = np.array(col("wall_s"), float)
    p50, p99 = metrics.latency_stats_ms(np.concatenate(latencies) if latencies else [])
    agg = {"runs": m, "truth": "pos_rms_m" in summaries[0], "wall_s": float(walls.mean()),
           "warmup_s": float(np.mean([s.get("warmup_s", np.nan) for s in summaries])),
           "realtime_ratio": float(durations.mean() / walls.mean()),
           "peak_rss_mb": float(np.max(col("peak_rss_mb"))), "peak_increase_mb": float(np.max(col("peak_increase_mb"))),
           "memory_method": summaries[0]["memory_method"], "latency_p50_ms": p50, "latency_p99_ms": p99,
           "counters": {k: int(sum(s["counters"].get(k, 0) for s in summaries)) for k in summaries[0]["counters"]}}
    if agg["truth"]:
        for key in ("att_rms_deg_E", "att_rms_deg_N", "att_rms_deg_U", "vel_rms_m_s", "pos_rms_m", "pos_rms_cells",
                    "att_final_deg", "vel_final_m_s", "pos_final_m", "causal_pos_rms_m"):
            if key in summaries[0]:
                agg[key] = _rms_over_runs(col(key))
        for key in ("att_max_deg", "vel_max_m_s", "pos_max_m", "pos_max_cells"):
            agg[key] = float(np.max(col(key)))
        pooled = np.concatenate(horizontal)
        agg["pos_cep50_m"], agg["pos_cep95_m"] = metrics.cep(pooled, 0.5), metrics.cep(pooled, 0.95)
        for g in metrics.NEES_GROUPS:
            t, nees = acc[f"nees_{g.name}"].mean(m)
            agg[f"nees_{g.name}_avg_mean"] = float(nees.mean()) if nees.size else float("nan")
            agg[f"nees_{g.name}_inside"] = (metrics.fraction_inside(nees, metrics.chi2_band(g.dof, m)) if nees.size
                                            else float("nan"))
    for key in summaries[0]:
        if key.startswith("nis_") and key.endswith("_dof"):
            kind = key[4:-4]
            t, nis = acc[f"nis_{kind}"].mean(m)
            agg[f"nis_{kind}_dof"] = summaries[0][key]
            agg[f"nis_{kind}_avg_mean"] = float(nis.mean()) if nis.size else float("nan")
            agg[f"nis_{kind}_inside"] = metrics.fraction_inside(nis, metrics.chi2_band(summaries[0][key], m))
    return agg


def _series(acc, first, m):
    """Curves for the figures: first run's errors, RMS over runs, mean estimated sigma, NEES/NIS."""
    out = {name: acc[name].mean(m) for name in acc if name.startswith(("nis_", "nees_"))}
    if first is not None:
        for kind, sigma in (("att_rad", "sigma_att_rad"), ("vel_m_s", "sigma_vel_m_s"), ("pos_m", "sigma_pos_m")):
            t, sq = acc[f"{kind}_sq"].mean(m)
            ts, sig = acc[sigma].mean(m)
            sig_full = np.full((len(t), sq.shape[1] if sq.ndim > 1 else 1), np.nan)
            if ts.size:
                sig_full[np.searchsorted(t, ts)] = sig
            keep = np.isin(np.round(first["epoch_t"], 6), np.round(t, 6))
            out[kind] = {"t": t, "error": first[kind][keep], "spread": np.sqrt(sq),
                         "sigma": sig_full if np.isfinite(sig_full).any() else None}
    return out


#: Per-run metrics compared between every two estimators by a paired test, with their units:
#: horizontal position and velocity RMS and heading (Up-axis attitude) RMS.
PAIRED_METRICS = {"pos_rms_m": "m", "vel_rms_m_s": "m/s", "att_rms_deg_U": "deg"}


def aggregate_study(spec, paths):
    """Read the result files of a study (in run order) and aggregate them.

    Returns
    -------
    dict
        ``summaries`` (per-run dicts), ``aggregate`` (estimator -> metrics), ``series``
        (estimator -> curves for the figures) and ``paired`` (paired tests of the per-run
        :data:`PAIRED_METRICS` between every two estimators with truth; see
        :func:`gravnav_fg.metrics.paired_test`).

    Aggregation: RMS metrics are the RMS over runs of the per-run values (equal-length runs:
    the RMS over all runs and epochs), maxima the maximum over runs, final errors the RMS over
    runs, CEPs the quantiles of all runs' epochs pooled; NEES and NIS are averaged over runs at
    each epoch and compared with the M-run 95 % chi-square band (Bar-Shalom sec. 5.4.2);
    "1-sigma over runs" curves are the RMS over runs at each epoch.
    """
    state = {name: {"summaries": [], "acc": {}, "first": None, "horizontal": [], "latency": []}
             for name in spec.estimators}
    bound_runs = []
    for path in paths:
        summary, ds = read_result(path)
        if summary["estimator"] == BOUND:
            bound_runs.append((summary, ds))
            continue
        e = state[summary["estimator"]]
        acc = e["acc"]
        e["summaries"].append(summary)
        e["latency"].append(ds["latency_s"].values)
        if "track" not in e:
            e["track"] = (ds["track_lat"].values, ds["track_lon"].values)
            e["innovations"] = {var[len("innov_"):-len("_z")]: (ds[f"nis_{var[6:-2]}_t"].values, ds[var].values,
                                                                ds[f"{var[:-2]}_sigma"].values)
                                for var in ds.data_vars if var.startswith("innov_") and var.endswith("_z")}
        if "epoch_t" in ds:
            t = ds["epoch_t"].values
            if e["first"] is None:
                e["first"] = {k: ds[k].values for k in ("epoch_t", "att_rad", "vel_m_s", "pos_m")}
            for k in ("att_rad", "vel_m_s", "pos_m"):
                acc.setdefault(f"{k}_sq", RunAverage()).add(t, ds[k].values ** 2)
            for k in ("sigma_att_rad", "sigma_vel_m_s", "sigma_pos_m", *(f"nees_{g.name}" for g in metrics.NEES_GROUPS)):
                if k in ds:           # result files of earlier versions lack the bias groups
                    acc.setdefault(k, RunAverage()).add(t, ds[k].values)
            e["horizontal"].append(np.hypot(ds["pos_m"].values[:, 0], ds["pos_m"].values[:, 1]))
        for var in ds.data_vars:
            if var.startswith("nis_") and not var.endswith("_t"):
                acc.setdefault(var, RunAverage()).add(ds[f"{var}_t"].values, ds[var].values)
    aggregate, series, summaries = {}, {}, []
    for name, e in state.items():
        if not e["summaries"]:
            continue
        summaries += e["summaries"]
        aggregate[name] = _aggregate_estimator(e["summaries"], e["acc"], e["horizontal"], e["latency"])
        aggregate[name]["pos_rms_m_per_run"] = [s.get("pos_rms_m") for s in e["summaries"]]
        series[name] = dict(_series(e["acc"], e["first"], len(e["summaries"])), track=e["track"],
                            innovations=e["innovations"])
    summaries.sort(key=lambda s: (s["run"], spec.estimators.index(s["estimator"])))
    paired = []
    with_truth = [n for n in aggregate if aggregate[n]["truth"]]
    for metric in PAIRED_METRICS:
        for i, a in enumerate(with_truth):
            for b in with_truth[i + 1:]:
                ra = {s["run"]: s[metric] for s in state[a]["summaries"]}
                rb = {s["run"]: s[metric] for s in state[b]["summaries"]}
                common = sorted(set(ra) & set(rb))
                test = metrics.paired_test([ra[r] for r in common], [rb[r] for r in common])
                verdict = {"first better": f"{a} better",
                           "second better": f"{b} better"}.get(test["verdict"], test["verdict"])
                paired.append(dict(test, first=a, second=b, verdict=verdict, metric=metric))
    bounds = _aggregate_bounds(bound_runs)
    for name, a in aggregate.items():
        if bounds and name in MATCHING_BOUND and a["truth"]:
            a.update(_efficiency(state[name]["summaries"], bounds, MATCHING_BOUND[name]))
    return {"summaries": summaries, "aggregate": aggregate, "series": series, "paired": paired, "bounds": bounds}


def _aggregate_bounds(bound_runs):
    """kind -> the bound's RMS over runs (``pos_rms_m``, ``vel_rms_m_s``, ``att_rms_deg_U``),
    its per-run values (``per_run``: run -> pos RMS) and its curves for the figures (``t``,
    ``pos_drms_m``: sqrt of the run-averaged trace at each epoch); empty without bounds."""
    from .bounds import KINDS

    if not bound_runs:
        return {}
    out = {}
    for kind in KINDS:
        key = kind.replace("-", "")
        col = lambda name: [s[f"{key}_{name}"] for s, _ in bound_runs]  # noqa: E731
        acc = RunAverage()
        for _, ds in bound_runs:
            acc.add(ds["bound_t"].values, np.sum(ds[f"{key}_pos_sigma_m"].values ** 2, axis=1))
        t, mean_var = acc.mean(len(bound_runs))
        out[kind] = {"runs": len(bound_runs), "pos_rms_m": _rms_over_runs(col("pos_rms_m")),
                     "vel_rms_m_s": _rms_over_runs(col("vel_rms_m_s")),
                     "att_rms_deg_U": _rms_over_runs(col("att_rms_deg_U")),
                     "per_run": {s["run"]: s[f"{key}_pos_rms_m"] for s, _ in bound_runs},
                     "t": t, "pos_drms_m": np.sqrt(mean_var)}
    return out


def _efficiency(summaries, bounds, kind, n_resamples=2000):
    """An estimator's efficiency: its position RMS over the runs divided by the bound's over
    the same runs, with a paired bootstrap 95 % interval (runs resampled; scipy's BCa)."""
    from scipy.stats import bootstrap

    per_run = bounds[kind]["per_run"]
    pairs = [(s["pos_rms_m"], per_run[s["run"]]) for s in summaries if s["run"] in per_run]
    est, bnd = (np.array(x, float) for x in zip(*pairs)) if pairs else (np.zeros(0), np.zeros(0))

    def ratio(e, b, axis=-1):
        return np.sqrt(np.mean(e**2, axis=axis) / np.mean(b**2, axis=axis))

    value, low, high = float(ratio(est, bnd)) if est.size else float("nan"), float("nan"), float("nan")
    if est.size >= 3:
        ci = bootstrap((est, bnd), ratio, paired=True, vectorized=True, n_resamples=n_resamples,
                       random_state=np.random.default_rng(0)).confidence_interval
        low, high = float(ci.low), float(ci.high)
    return {"efficiency_bound": kind, "efficiency": value, "efficiency_ci_low": low, "efficiency_ci_high": high}


def find_pair(paired, a, b, metric="pos_rms_m"):
    """The paired test of estimators ``a`` and ``b`` (either order) on ``metric``, or None."""
    return next((p for p in paired if {p["first"], p["second"]} == {a, b} and p["metric"] == metric), None)


# --------------------------------------------------------------------------- report

#: (column title, aggregate key, scale) of the summary table; rows are estimators.
TRUTH_COLUMNS = (
    ("pos RMS [m]", "pos_rms_m", 1.0), ("pos RMS [cells]", "pos_rms_cells", 1.0), ("CEP50 [m]", "pos_cep50_m", 1.0),
    ("CEP95 [m]", "pos_cep95_m", 1.0), ("final pos [m]", "pos_final_m", 1.0), ("max pos [m]", "pos_max_m", 1.0),
    ("vel RMS [m/s]", "vel_rms_m_s", 1.0), ("att RMS E [deg]", "att_rms_deg_E", 1.0),
    ("att RMS N [deg]", "att_rms_deg_N", 1.0), ("att RMS U [deg]", "att_rms_deg_U", 1.0),
    *((f"NEES {g.name.replace('_', ' ')} inside", f"nees_{g.name}_inside", 1.0) for g in metrics.NEES_GROUPS),
)
#: The consistency columns at the end of :data:`TRUTH_COLUMNS`.
N_NEES_COLUMNS = len(metrics.NEES_GROUPS)
COST_COLUMNS = (
    ("wall [s]", "wall_s", 1.0), ("x real time", "realtime_ratio", 1.0), ("warm-up [s]", "warmup_s", 1.0), ("peak RSS [MB]", "peak_rss_mb", 1.0),
    ("peak increase [MB]", "peak_increase_mb", 1.0), ("latency p50 [ms]", "latency_p50_ms", 1.0),
    ("latency p99 [ms]", "latency_p99_ms", 1.0),
)


#: Title of the efficiency table.
EFFICIENCY_TITLE = "Efficiency: position RMS over the matching posterior Cramer-Rao bound"


def summary_tables(aggregate, bounds=None):
    """The per-estimator summary as a list of (title, header, rows): accuracy (only with
    truth; with ``bounds``, one row per bound), the efficiencies (with ``bounds``), then
    consistency and cost."""
    truth = any(a["truth"] for a in aggregate.values())
    kinds = sorted({k[4:-7] for a in aggregate.values() for k in a if k.startswith("nis_") and k.endswith("_inside")})
    second = (TRUTH_COLUMNS[-N_NEES_COLUMNS:] if truth else ()) + tuple((f"NIS {k} inside", f"nis_{k}_inside", 1.0)
                                                                        for k in kinds) + COST_COLUMNS
    tables = [("Accuracy", TRUTH_COLUMNS[:-N_NEES_COLUMNS])] if truth else []
    tables.append(("Consistency and cost", second))
    out = [(title, ["estimator", "runs"] + [c[0] for c in columns],
            [[name, a["runs"]] + [float(a.get(key, float("nan"))) * scale for _, key, scale in columns]
             for name, a in aggregate.items()]) for title, columns in tables]
    if truth and bounds:
        columns = TRUTH_COLUMNS[:-N_NEES_COLUMNS]
        out[0][2].extend([f"bound: {kind}", b["runs"]] + [float(b.get(key, float("nan"))) * scale
                                                           for _, key, scale in columns]
                         for kind, b in bounds.items())
        rows = [[name, a["runs"], a["efficiency_bound"], a["efficiency"], a["efficiency_ci_low"],
                 a["efficiency_ci_high"]] for name, a in aggregate.items() if "efficiency" in a]
        out.insert(1, (EFFICIENCY_TITLE, ["estimator", "runs", "bound", "efficiency", "95 % CI low",
                                          "95 % CI high"], rows))
    return out


def paired_table(paired, metric):
    """(header, rows) of the paired tests on one of :data:`PAIRED_METRICS`."""
    header = ["first", "second", "test", "pairs", f"median diff [{PAIRED_METRICS[metric]}]", "first wins", "p-value",
              "verdict (p < 0.05)"]
    return header, [[p["first"], p["second"], p["test"], p["n"], p["median_diff"], p["first_wins"], p["p_value"],
                     p["verdict"]] for p in paired if p["metric"] == metric]


#: Titles of the paired-test tables, per metric.
PAIRED_TITLES = {"pos_rms_m": "Paired comparison of per-run position RMS",
                 "vel_rms_m_s": "Paired comparison of per-run velocity RMS",
                 "att_rms_deg_U": "Paired comparison of per-run heading RMS"}


def _flat(summary):
    row = {k: v for k, v in summary.items() if not isinstance(v, dict)}
    row.update({f"counter_{k}": v for k, v in summary.get("counters", {}).items()})
    return row


def write_metrics_files(out, agg, made_by=None):
    """``metrics.csv`` (one row per run and estimator, then one ``run = all`` row per
    estimator and per bound, ``estimator = bound: <kind>``) and ``metrics.json`` (with
    ``made_by``, the :func:`provenance` dict, and the bounds' scalars), written atomically."""
    import csv
    import io

    bounds = {kind: {k: v for k, v in b.items() if k not in ("t", "pos_drms_m")}
              for kind, b in agg.get("bounds", {}).items()}
    rows = [_flat(s) for s in agg["summaries"]]
    rows += [dict(_flat({k: v for k, v in a.items() if k != "pos_rms_m_per_run"}), run="all", estimator=name)
             for name, a in agg["aggregate"].items()]
    rows += [dict(_flat(b), run="all", estimator=f"bound: {kind}") for kind, b in bounds.items()]
    fields = ["run", "estimator"] + sorted({k for r in rows for k in r} - {"run", "estimator"})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(buf.getvalue(), Path(out) / "metrics.csv")
    doc = {"made_by": made_by or {}, **{k: agg[k] for k in ("aggregate", "paired", "summaries")}, "bounds": bounds}
    write_text_atomic(json.dumps(doc, indent=1, default=float), Path(out) / "metrics.json")


def study_figures(spec, agg, directory):
    """Write the study's PNG figures; returns a list of (path, caption)."""
    from .gravity.plots import plot_map
    from .report import figures

    directory = Path(directory)
    aggregate, series = agg["aggregate"], agg["series"]
    names = list(aggregate)
    aided = [n for n in names if n != REFERENCE] or names
    out = []
    truth = [n for n in aided if aggregate[n]["truth"]]
    for kind, label in (("pos_m", "position"), ("vel_m_s", "velocity"), ("att_rad", "attitude")):
        plotted = {n: series[n][kind] for n in truth if kind in series[n]}
        if plotted:
            path = figures.plot_errors(plotted, kind, directory / f"errors_{label}.png", title=f"{label} error")
            out.append((path, f"{label.capitalize()} error versus time, one row per estimator: run 0, the "
                              f"estimator's mean ±1σ and the ±RMS over {max(aggregate[n]['runs'] for n in truth)} "
                              f"runs ({REFERENCE} left out)."))
    try:
        stream, map_db = study_stream(spec, 0)
    except Exception as exc:  # noqa: BLE001 -- the figure is optional; say why it is missing
        out.append((None, f"map figure not drawn: {type(exc).__name__}: {exc}"))
    else:
        tracks = {"true": (stream.truth.lat, stream.truth.lon)} if stream.truth is not None else {}
        tracks.update((n, series[n]["track"]) for n in names)
        ref = tracks.get("true") or next(iter(tracks.values()))
        lat, lon = np.rad2deg(ref[0]), np.rad2deg(ref[1])
        pad = max(0.05, 0.15 * max(np.ptp(lat), np.ptp(lon)))
        extent = (lat.min() - pad, lat.max() + pad, lon.min() - pad, lon.max() + pad)
        path = plot_map(map_db, tracks=tracks, path=directory / "map_tracks.png", extent=extent, show_cells=True,
                        title="map database with run 0's tracks")
        out.append((path, "Map database (cells outlined) with run 0's true and estimated tracks."))
    for g in sorted(metrics.NEES_GROUPS, key=lambda g: g.name != "pos"):      # position first
        key = f"nees_{g.name}"
        nees = {n: series[n][key] for n in names if key in series[n] and series[n][key][0].size}
        if nees:
            m = min(aggregate[n]["runs"] for n in nees)
            path = figures.plot_consistency(nees, metrics.chi2_band(g.dof, m),
                                            directory / f"nees_{g.label.replace(' ', '_')}.png",
                                            f"run-averaged {g.label} NEES ({m} runs, {g.dof} dof)", "NEES")
            out.append((path, f"{g.label.capitalize()} NEES averaged over runs with the {m}-run 95 % chi-square "
                              "band (epochs with the estimator's covariance)."))
    kinds = sorted({k[4:] for n in names for k in series[n] if k.startswith("nis_")})
    why = {REFERENCE: "the free-inertial reference has no measurements",
           "batch": "a batch smoother has no prediction step, hence no innovations"}

    def left_out(what, kind, shown):
        """Caption sentences naming the estimators missing from a figure of ``kind`` and why."""
        return "".join(f" {n}: no {kind} {what} ({why.get(n, f'no {kind} innovations recorded')})."
                       for n in names if n not in shown)

    for kind in kinds:
        nis = {n: series[n][f"nis_{kind}"] for n in names if series[n].get(f"nis_{kind}", (np.zeros(0),))[0].size}
        if not nis:
            continue
        m = min(aggregate[n]["runs"] for n in nis)
        dof = aggregate[next(iter(nis))][f"nis_{kind}_dof"]
        path = figures.plot_consistency(nis, metrics.chi2_band(dof, m), directory / f"nis_{kind}.png",
                                        f"run-averaged {kind} NIS ({m} runs, {dof} dof)", "NIS")
        out.append((path, f"{kind.capitalize()} NIS averaged over runs with the {m}-run 95 % chi-square band."
                          + left_out("NIS", kind, nis)))
    if not truth:
        for kind, unit, scale in (("gravity", "mGal", 1e5), ("log", "m/s", 1.0)):
            inn = {n: series[n]["innovations"][kind] for n in names
                   if len(series[n]["innovations"].get(kind, ((),))[0])}
            if inn:
                path = figures.plot_innovations(inn, directory / f"innovations_{kind}.png",
                                                f"run 0 {kind} innovations", unit, scale)
                out.append((path, f"Run 0's {kind} innovations with their predicted ±2σ, one row per estimator."
                                  + left_out("innovations", kind, inn)))
    bounds = agg.get("bounds") or {}
    curves = {n: (series[n]["pos_m"]["t"], np.sqrt(np.sum(series[n]["pos_m"]["spread"] ** 2, axis=1)))
              for n in truth if "pos_m" in series[n]}
    if bounds and curves:
        runs = min(b["runs"] for b in bounds.values())
        path = figures.plot_rms_with_bounds(curves, {k: (b["t"], b["pos_drms_m"]) for k, b in bounds.items()},
                                            directory / "bounds_position.png",
                                            f"horizontal position RMS over runs and its lower bounds ({runs} runs)",
                                            "position [m]")
        out.append((path, "Each estimator's horizontal position RMS over the runs at each epoch, with the "
                          "filtering, fixed-lag and smoothing posterior Cramer-Rao bounds of the estimators' model "
                          "(evaluated along each run's true trajectory, RMS over the runs)."))
    boxes = {n: [v for v in aggregate[n]["pos_rms_m_per_run"] if v is not None] for n in truth}
    if boxes:
        path = figures.plot_boxes(boxes, directory / "pos_rms_box.png", "per-run horizontal position RMS",
                                  "position RMS [m]")
        out.append((path, "Per-run horizontal position RMS of each estimator."))
    path = figures.plot_bars({n: aggregate[n]["realtime_ratio"] for n in names}, directory / "cost_realtime.png",
                             "speed (ratio to real time, higher is faster)", "x real time", log=True)
    out.append((path, "Cost: simulated duration divided by wall time (mean over runs)."))
    path = figures.plot_bars({n: aggregate[n]["peak_increase_mb"] for n in names}, directory / "cost_memory.png",
                             f"peak memory increase ({aggregate[names[0]]['memory_method']})", "MB")
    out.append((path, "Cost: largest increase of the worker's resident set during one estimator run."))
    return out


#: The files of a study's report (besides its ``figures/`` folder).
REPORT_FILES = ("report.html", "summary.md", "metrics.json", "metrics.csv")


def publish_report(study_dir, out):
    """Copy a study's report (:data:`REPORT_FILES` and ``figures/``) from ``study_dir`` to
    ``out``, e.g. the committed results of an experiment script."""
    import shutil

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in REPORT_FILES:
        shutil.copy2(Path(study_dir) / name, out / name)
    shutil.copytree(Path(study_dir) / "figures", out / "figures", dirs_exist_ok=True)


def figure_key(name):
    """An estimator's name as experiment scripts spell it in ``figure:`` names (no hyphens)."""
    return name.replace("-", "")


def print_study(study, runs):
    """Print a study's summary tables (markdown) and its failed tasks, for experiment scripts.

    Returns (ok, complete): ``complete`` maps each estimator that finished all ``runs`` runs to
    its aggregate; ``ok`` is False when a task failed or an estimator is incomplete.
    """
    import sys

    from .report.html import markdown_table

    for title, header, rows in summary_tables(study.aggregate, study.bounds):
        print(f"\n{title}\n{markdown_table(header, rows)}")
    for f in study.failures:
        print(f"FAILED run {f['run']} {f['estimator']}: {f['error']}", file=sys.stderr)
    complete = {name: study.aggregate[name] for name in study.spec.estimators
                if name in study.aggregate and study.aggregate[name]["runs"] >= runs}
    return not study.failures and len(complete) == len(study.spec.estimators), complete


def print_bounds(study):
    """Print a study's bounds and efficiencies as ``figure:`` lines, for experiment scripts:
    ``bound_<kind>_pos_rms_m`` (kind filter, fixedlag, smoother) and per estimator
    ``<name>_efficiency`` with ``_ci_low`` and ``_ci_high`` (NaN below 3 runs). Returns
    whether every bound and efficiency was measured (False for a study without bounds)."""
    import math

    ok = bool(study.bounds)
    for kind, b in study.bounds.items():
        print(f"figure: bound_{figure_key(kind)}_pos_rms_m = {b['pos_rms_m']:.1f} m")
        ok &= math.isfinite(b["pos_rms_m"])
    for name, agg in study.aggregate.items():
        if "efficiency" in agg:
            for suffix in ("", "_ci_low", "_ci_high"):
                print(f"figure: {figure_key(name)}_efficiency{suffix} = {agg[f'efficiency{suffix}']:.3f} 1")
            print(f"  {name}: position RMS {agg['pos_rms_m']:.1f} m against the {agg['efficiency_bound']} bound "
                  f"{study.bounds[agg['efficiency_bound']]['pos_rms_m']:.1f} m")
            ok &= math.isfinite(agg["efficiency"])
    return ok


def print_pair(pair, figure_name):
    """Print a paired test's p-value as ``figure: <figure_name> = p 1`` and what it compared."""
    print(f"figure: {figure_name} = {pair['p_value']:.4g} 1")
    print(f"  {pair['metric']}: {pair['first']} minus {pair['second']}: {pair['test']} test over {pair['n']} "
          f"runs, median {pair['median_diff']:.4g} {PAIRED_METRICS[pair['metric']]} -> {pair['verdict']}")


def _made_by(spec):
    """One sentence: the command line, commit and code version that wrote the report."""
    p = dict(spec.provenance)
    if not p:
        return f"Code {spec.code_version}."
    commit = f"commit {p['git_commit']}, " if p.get("git_commit") else "not a git checkout, "
    return f"Made by `{p['command']}` ({commit}code {p['code_version']}, Python {p['python']})."


def _description(spec):
    if spec.recorded:
        return (f"Reprocessing of {spec.n_runs} stream file(s) (no simulation); estimators: "
                f"{', '.join(spec.estimators)}; code {spec.code_version}.")
    scenario = parse_scenario(spec.scenario_text, spec.scenario_source)
    return (f"Scenario {scenario.name} ({spec.scenario_source}, {scenario.duration_s:g} s), {spec.runs} Monte Carlo "
            f"runs, study seed {spec.seed} (run seeds from SeedSequence([seed, run])), estimators "
            f"{', '.join(spec.estimators)}, fixed-lag window {spec.lag_s:g} s, code {spec.code_version}. "
            "Every estimator of a run read the same stream file (SHA-256 recorded in each solution).")


METHOD_NOTES = (
    "Errors are estimate minus truth at each estimator's primary track epochs (EKF: filtered; fixed-lag: "
    "estimate at the lag; iSAM2 and batch: smoothed). RMS columns are the RMS over runs and epochs; max is the "
    "maximum over runs; final the RMS over runs of the last epoch; CEPs pool every epoch of every run. NEES (of "
    "attitude, 3 dof; horizontal velocity and position, 2 dof each; body-frame gyro and accelerometer biases, 3 dof "
    "each, where the estimator has those states) and NIS are averaged over runs and compared "
    "with the 95 % chi-square band of the run average (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4.2); 'inside' "
    "is the fraction of epochs inside. The true bias is the simulated IMU's equivalent bias: every systematic "
    "error of the measured rate (bias, random constant, Gauss-Markov error, and scale factor and misalignment "
    "acting on the true rate, which no estimator models). The band assumes independent runs: errors shared by every run (the field "
    "and map, a scenario's deterministic sensor biases) make it approximate. NIS uses every innovation, gated "
    "ones included. Paired tests: per-run differences of position, velocity and heading RMS, Wilcoxon "
    "signed-rank (scipy) with >= 6 non-zero pairs, else the sign test; a winner is named only when p < 0.05, "
    "each comparison on its own (no correction for the number of pairs and metrics tested). Latency is per "
    "update (batch: per outer iteration). Bounds: the posterior Cramer-Rao bounds (Tichavsky, Muravchik & "
    "Nehorai 1998) of the model ekf-full and the smoothers carry (attitude, velocity, position, gyro and "
    "accelerometer biases, map error), evaluated along each run's true trajectory with the map gradient at "
    "the true position; their RMS is sqrt of the mean over runs and epochs of the horizontal position "
    "variance. Efficiency: an estimator's position RMS over its matching bound's (filters: filtering bound; "
    "fixed-lag: fixed-lag bound at the same lag; isam2 and batch: smoothing bound), with a paired bootstrap "
    "95 % interval over the runs (BCa). Where the simulation departs from that model (biases shared by every "
    "run, scale factors and misalignments, the map's true error field, nonlinearity) an estimator can lie "
    "above or below it."
)


def write_study_report(spec, agg, failures=()):
    """Write report.html, summary.md, metrics.csv, metrics.json and the figures; print
    nothing. Returns the report.html path."""
    from .report.html import markdown_table, write_html

    out = Path(spec.out)
    write_metrics_files(out, agg, dict(spec.provenance))
    if not agg["aggregate"]:
        blocks = [("p", _description(spec)), ("p", _made_by(spec)), ("p", "No results: every task failed.")]
        figs = []
    else:
        figs = study_figures(spec, agg, out / "figures")
        blocks = [("p", _description(spec)), ("p", _made_by(spec))]
        for title, header, rows in summary_tables(agg["aggregate"], agg.get("bounds")):
            blocks += [("h2", title), ("table", (header, rows))]
        if agg["paired"]:
            for metric in PAIRED_METRICS:
                blocks += [("h2", PAIRED_TITLES[metric]), ("table", paired_table(agg["paired"], metric))]
        if not any(a["truth"] for a in agg["aggregate"].values()):
            blocks.append(("p", "The streams carry no truth: accuracy and NEES are left out; innovations, NIS and "
                                "tracks are shown instead."))
        blocks.append(("h2", "Figures"))
        blocks += [("figure", f) if f[0] is not None else ("p", f[1]) for f in figs]
        per_run_keys = ["pos_rms_m", "pos_final_m", "vel_rms_m_s", "wall_s", "realtime_ratio"]
        run_rows = [[s["run"], s["estimator"]] + [float(s.get(k, float("nan"))) for k in per_run_keys]
                    + [s["stream_sha256"][:16]] for s in agg["summaries"]]
        blocks.append(("details", ("Per-run metrics", [("table", (["run", "estimator"] + per_run_keys + ["stream sha256"],
                                                                  run_rows))])))
    if failures:
        blocks += [("h2", "Failed tasks (retried on the next call)"),
                   ("table", (["run", "estimator", "error"], [[f["run"], f["estimator"], f["error"]] for f in failures]))]
    blocks += [("h2", "Methods"), ("p", METHOD_NOTES)]
    title = "gravnav_fg comparison study"
    report = write_html(out / "report.html", title, blocks)
    md = [f"# {title}", "", _description(spec), "", _made_by(spec), ""]
    if agg["aggregate"]:
        for title, header, rows in summary_tables(agg["aggregate"], agg.get("bounds")):
            md += [f"## {title}", "", markdown_table(header, rows), ""]
    if agg["paired"]:
        for metric in PAIRED_METRICS:
            md += [f"## {PAIRED_TITLES[metric]}", "", markdown_table(*paired_table(agg["paired"], metric)), ""]
    md += [f"![{caption}](figures/{Path(path).name})" for path, caption in figs if path is not None]
    if failures:
        md += ["", "## Failed tasks", ""] + [f"- run {f['run']} {f['estimator']}: {f['error']}" for f in failures]
    md += ["", METHOD_NOTES, ""]
    write_text_atomic("\n".join(md), out / "summary.md")
    return report
