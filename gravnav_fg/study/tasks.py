"""The work of one study task, run in a worker: simulate runs, run an estimator on a run or
compute a run's bounds; each writes its files atomically and returns what it made.

Cost: each local task runs in a new worker process, forked from a server that has the common
modules imported (:data:`.executors.WORKER_PRELOAD`), so every estimator starts from the same
state (stream read without its truth, map loaded), first on the stream's first :data:`WARMUP_S`
seconds, unmeasured (numba compiles or loads its kernels then; the time is recorded as
``warmup_s``; a point-mass handover given its filter's solution warms up as its target,
:func:`warmup_estimator`), then on the whole stream, measured. Peak memory: the worker resets
the kernel's resident-set high-water mark (``/proc/self/clear_refs``, Linux) before the measured run and reads ``VmHWM``
after it, which counts C++ (GTSAM) allocations too; ``peak_increase_mb`` subtracts the
resident set at the start. Where that is unavailable, ``resource.getrusage`` ``ru_maxrss``
(the process's lifetime peak) is reported; ``memory_method`` says which. Tasks sharing one
process (Dask threads) share its peak. The truth is read for the evaluation after the run,
once the run's freed memory is returned (:func:`release_freed_memory`).
"""

import functools
import json
import os
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr

from .. import metrics
from ..cf import with_cf_attributes
from ..errors import InputError
from ..estimators import STARTS_FROM, handover_target, run_estimator
from ..evaluate import solution_metrics
from ..provenance import portable_path
from ..scenario import parse_scenario
from ..solution import write_solution
from ..start import estimator_scenario
from ..stream import (load_netcdf, read_stream, read_truth, stream_hash, stream_head, write_dataset_atomic,
                      write_stream)
from .spec import BOUND, result_path, run_seed, solution_path, stream_path

#: Seconds of the stream every estimator first runs on, unmeasured, so that compiling its
#: kernels (numba's JIT, or loading them from numba's cache) is not counted as its cost.
WARMUP_S = 120.0


@functools.lru_cache(maxsize=2)
def scenario_products(text, source):
    """(scenario, truth, (true field, map database)) of a scenario text (cached per process)."""
    from ..simulation import build_field_and_map
    from ..trajectory import generate_truth

    scenario = parse_scenario(text, source)
    truth = generate_truth(scenario)
    return scenario, truth, build_field_and_map(scenario, truth)


@functools.lru_cache(maxsize=4)
def _estimation_map(spec_out, map_path, scenario_text):
    """The map database estimators use: the study's ``map.nc``, the given map file or the map
    rebuilt from a recorded stream's scenario."""
    from ..gravity.io import read_grid

    if map_path:
        return read_grid(map_path)
    if not scenario_text:
        return read_grid(Path(spec_out) / "map.nc")
    from ..simulation import build_field_and_map
    return build_field_and_map(parse_scenario(scenario_text, "<stream scenario>"))[1]


def _map_for(spec, stream):
    from ..simulation import check_map_can_be_rebuilt, check_map_identity

    if spec.recorded and not spec.map_path:
        check_map_can_be_rebuilt(stream)
    return check_map_identity(stream, _estimation_map(spec.out, spec.map_path,
                                                      stream.scenario_text if spec.recorded else ""))


def study_stream(spec, run):
    """(stream, map database) of run ``run`` of a study, as its estimators read them."""
    stream = read_stream(stream_path(spec, run))
    return stream, _map_for(spec, stream)


def simulate_task(spec, runs):
    """Simulate the runs ``runs`` one after the other and save each one's stream as it is made
    (unless already saved): the runs of a task share the true trajectory and the map, made once
    (:func:`scenario_products`; 2-3 s of a 300-min run's 5 s). Returns, per run, its file and
    SHA-256, or the error that stopped it (a failed run does not stop the next; a fault of the
    user's input, :class:`gravnav_fg.errors.InputError`, stops the task)."""
    from ..simulation import simulate

    done = []
    for run in runs:
        path = stream_path(spec, run)
        try:
            if not path.exists():
                scenario, truth, field_and_map = scenario_products(spec.scenario_text, spec.scenario_source)
                stream, _ = simulate(scenario, run_seed(spec.seed, run), field_and_map=field_and_map, truth=truth)
                write_stream(stream, path)
            done.append({"run": run, "stream": str(path), "sha256": stream_hash(path)})
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 -- one failed run must not stop the task's others
            done.append({"run": run, "error": f"{type(exc).__name__}: {exc}"})
    return done


def proc_status_mb(field):
    """A memory field of /proc/self/status (``VmRSS``, ``VmHWM``, ...) in MB (Linux)."""
    match = re.search(rf"^{field}:\s+(\d+)\s+kB", Path("/proc/self/status").read_text(), re.M)
    return int(match.group(1)) / 1024.0


def release_freed_memory():
    """Return the memory the C library holds freed to the system (glibc's ``malloc_trim``; a
    no-op elsewhere). After an estimator's run its freed objects (GTSAM's graph) stay in the
    process's heap; returned, the evaluation that follows (the truth read) fits in them and the
    worker's lifetime peak stays the run's (a 300-min isam2 run: 428 MB, 310 MB after the trim)."""
    import ctypes

    try:
        trim = ctypes.CDLL(None).malloc_trim          # the process's own symbols: glibc's, on Linux
    except (AttributeError, OSError, TypeError):
        return
    trim(0)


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


def _start(spec, run, estimator, sha256):
    """The run's solution of the estimator ``estimator`` starts from (:data:`STARTS_FROM`), if
    the study has it for this stream (it carries its own wall time), else None."""
    from ..solution import read_solution

    source = STARTS_FROM.get(estimator)
    path = solution_path(spec, run, source) if source else None
    if source not in spec.estimators or not path.exists():
        return None
    solution = read_solution(path)
    return solution if solution.stream_hash == sha256 else None


def warmup_estimator(estimator, start):
    """The estimator whose kernels the warm-up of ``estimator`` loads: itself, or, for a
    point-mass handover given its point-mass filter solution (``start``), the estimator it hands
    over to. The measured run then does not run the point-mass filter: warming that up too
    (its SciPy modules and kernels, about 1 s and 45 MB) would only load what the run never uses."""
    return (handover_target(estimator) if start is not None else None) or estimator


def estimate_task(spec, run, estimator, stream_file, sha256):
    """Run ``estimator`` on run ``run``'s saved stream; write its solution and result files.

    Refuses a stream whose bytes no longer hash to ``sha256`` (every estimator of a run must
    see the identical file). The estimators of :data:`STARTS_FROM` start from the run's
    solution of the estimator named there when the study has it (the driver runs that one
    first: the batch from the fixed-lag's, the handovers from the point-mass filter's), and
    their cost then includes that solution's wall time (``init_wall_s``). Returns the run's
    summary dict.
    """
    stream = read_stream(stream_file, truth=False)
    if stream_hash(stream_file) != sha256:
        raise RuntimeError(f"{stream_file}: content changed during the study (SHA-256 mismatch)")
    map_db = _map_for(spec, stream)
    start = _start(spec, run, estimator, sha256)
    started = time.perf_counter()
    config = spec.estimator_tables
    run_estimator(warmup_estimator(estimator, start), stream_head(stream, WARMUP_S), map_db, lag_s=spec.lag_s,
                  config=config)
    warmup_s = time.perf_counter() - started
    solution, cost = measured(lambda: run_estimator(estimator, stream, map_db, lag_s=spec.lag_s, config=config,
                                                    start=start))
    cost["warmup_s"] = warmup_s
    if solution.meta.get("start_given"):
        cost["init_wall_s"] = start.wall_time_s
        cost["wall_s"] += start.wall_time_s
    solution.stream_hash = sha256
    write_solution(solution, solution_path(spec, run, estimator))
    release_freed_memory()
    ds, summary = evaluate(solution, replace(stream, truth=read_truth(stream_file)), map_db, cost)
    summary.update(run=run, estimator=estimator, stream_sha256=sha256, stream=portable_path(stream_file, spec.out),
                   run_seed=stream.seeds.get("run_seed"), code_version=spec.code_version)
    ds.attrs["summary_json"] = json.dumps(summary, sort_keys=True)
    write_dataset_atomic(ds, result_path(spec, run, estimator, sha256))
    return summary


def bound_task(spec, run, stream_file, sha256):
    """Compute run ``run``'s bounds (:func:`gravnav_fg.bounds.posterior_bounds`, fixed lag
    ``spec.lag_s``) and write them as a result file: per kind, the 1-sigma per epoch of
    position (E, N; m), velocity (E, N; m/s) and attitude (E, N, U; rad), and the RMS scalars.
    Returns the summary dict."""
    from ..bounds import KINDS, posterior_bounds

    stream = read_stream(stream_file)
    if stream_hash(stream_file) != sha256:
        raise RuntimeError(f"{stream_file}: content changed during the study (SHA-256 mismatch)")
    scenario = estimator_scenario(stream, spec.estimator_tables)
    bounds, cost = measured(lambda: posterior_bounds(stream, _map_for(spec, stream), spec.lag_s, scenario=scenario))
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
    ds = xr.decode_cf(load_netcdf(path)[0])
    return json.loads(ds.attrs["summary_json"]), ds
