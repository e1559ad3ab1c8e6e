"""The study driver: schedule every run's tasks, resume finished ones, aggregate and report."""

import concurrent.futures as cf
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import InputError
from ..estimators import STARTS_FROM
from ..report.html import write_text_atomic
from ..report.study import write_study_report
from ..stream import stream_hash
from .aggregate import aggregate_study
from .executors import make_executor, sigint_ignored
from .spec import BOUND, StudySpec, file_key, make_spec, result_path, stream_path
from .tasks import bound_task, estimate_task, scenario_products, simulate_task, study_stream


@dataclass
class Study:
    """Outcome of :func:`run_study`.

    Attributes
    ----------
    spec : StudySpec
    summaries : list of dict
        Per-run, per-estimator metrics (sorted by run, then estimator order).
    aggregate : dict
        estimator -> aggregated metrics (see :func:`.aggregate.aggregate_study`).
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
    key, stamp = file_key({"scenario": spec.scenario_text, "code": spec.code_version}), out / "map.key"
    if not (out / "map.nc").exists() or not stamp.exists() or stamp.read_text().strip() != key:
        from ..gravity.io import write_grid
        write_grid(scenario_products(spec.scenario_text, spec.scenario_source)[2][1], out / "map.nc")
        write_text_atomic(key + "\n", stamp)


def simulation_groups(runs, workers):
    """The runs to simulate split into one task per worker (at most): consecutive runs, as even
    as they go. A task's runs share the true trajectory and the map it makes (about half of a
    run's simulation), and there is still one task for each worker to start with."""
    n = min(len(runs), workers)
    return [tuple(runs[i * len(runs) // n:(i + 1) * len(runs) // n]) for i in range(n)]


def run_study(out, estimators=("ekf",), scenario=None, runs=1, seed=0, streams=(), map_path=None, lag_s=60.0,
              duration_s=None, reference=True, executor="local", workers=None, scheduler=None, progress=True,
              bounds=True, config=None):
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
        Fixed-lag window, s (of the fixed-lag smoother and its bound; it overrides a ``lag_s``
        in ``config``).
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
    config : path-like, optional
        Estimator configuration file (``[estimator.*]`` tables laid over every stream's, see
        :mod:`gravnav_fg.start`), for the estimators and the bounds alike.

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

    spec = make_spec(out, estimators, scenario, runs, seed, streams, map_path, lag_s, duration_s, reference, bounds,
                     config)
    _prepare(spec)
    executed, failures, done = [], [], {}
    with make_executor(executor, workers, scheduler) as pool, \
            tqdm(total=spec.n_runs * (len(spec.estimators) + spec.bounds), desc="compare", unit="task",
                 disable=not progress) as bar:
        pending, waiting = {}, {}     # (run, estimator) -> the tasks that start from its solution

        def submit(run, name, stream_file, sha):
            task = (bound_task, spec, run) if name == BOUND else (estimate_task, spec, run, name)
            pending[pool.submit(*task, stream_file, sha)] = ("estimate", run, name)

        def schedule(run, stream_file, sha):
            names = spec.estimators + ((BOUND,) if spec.bounds else ())
            for name in names:
                path = result_path(spec, run, name, sha)
                if path.exists():
                    done[(run, name)] = path
                    bar.update(1)
            for name in names:
                source = STARTS_FROM.get(name)
                if (run, name) in done:
                    continue
                if source in spec.estimators and (run, source) not in done:
                    waiting.setdefault((run, source), []).append((name, stream_file, sha))
                else:
                    submit(run, name, stream_file, sha)

        unsimulated = []
        for run in range(spec.n_runs):
            path = stream_path(spec, run)
            if path.exists():
                schedule(run, str(path), stream_hash(path))
            else:
                unsimulated.append(run)
        for group in simulation_groups(unsimulated, pool.workers):
            pending[pool.submit(simulate_task, spec, group)] = ("simulate", group, None)
        try:
            while pending:
                finished, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
                for future in finished:
                    kind, run, name = pending.pop(future)
                    for after in waiting.pop((run, name), ()):      # done or failed: those may go
                        submit(run, *after)
                    try:
                        value = future.result()
                    except InputError:
                        raise  # the user's input is at fault: every other task would fail alike
                    except Exception as exc:  # noqa: BLE001 -- one failed task must not end the study
                        error = f"{type(exc).__name__}: {exc}"
                        if kind != "simulate":
                            failures.append({"run": run, "estimator": name, "error": error})
                            bar.update(1)
                            continue
                        value = []        # its worker died: the runs it saved go on, the others failed
                        for r in run:
                            path = stream_path(spec, r)
                            value.append({"run": r, "stream": str(path), "sha256": stream_hash(path)} if path.exists()
                                         else {"run": r, "error": error})
                    if kind == "simulate":
                        for made in value:
                            if "error" in made:
                                failures.append({"run": made["run"], "estimator": "simulate", "error": made["error"]})
                                bar.update(len(spec.estimators) + spec.bounds)
                            else:
                                schedule(made["run"], made["stream"], made["sha256"])
                    else:
                        executed.append((run, name))
                        done[(run, name)] = result_path(spec, run, name, value["stream_sha256"])
                        bar.update(1)
        except BaseException:  # Ctrl-C or a user error: stop now; finished results stay for a rerun
            with sigint_ignored():  # a second Ctrl-C must not abort the stop
                pool.stop(list(pending))
            raise
    order = {name: i for i, name in enumerate(spec.estimators + (BOUND,))}
    results = [done[k] for k in sorted(done, key=lambda k: (k[0], order[k[1]]))]
    agg = aggregate_study(spec, results)
    report = write_study_report(spec, agg, failures, first_run=lambda: study_stream(spec, 0))
    return Study(spec=spec, summaries=agg["summaries"], aggregate=agg["aggregate"], paired=agg["paired"],
                 executed=sorted(executed), failures=failures, report=report, bounds=agg["bounds"])
