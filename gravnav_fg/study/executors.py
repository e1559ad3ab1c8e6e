"""Where a study's tasks run: a local process pool (all cores by default) or an existing
``dask.distributed`` cluster (``scheduler`` address; its workers must see the study directory,
a shared file system, and have ``gravnav_fg`` installed). Both stop at once on Ctrl-C."""

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import signal
import threading

from ..errors import InputError

#: The executor kinds of :func:`make_executor`.
EXECUTORS = ("local", "dask")


def _worker_ignores_sigint():
    """Local worker initializer: Ctrl-C (SIGINT, which a terminal sends to the whole process
    group) is the driver's to handle; it stops the workers itself. The worker was started with
    SIGINT blocked (:meth:`_LocalExecutor.submit`), so one that arrived while it started up is
    discarded here rather than raised as a KeyboardInterrupt traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


#: The modules the study's tasks need, imported once into the fork server that starts the
#: workers (each worker is then a fresh fork of it, not a new interpreter importing them again:
#: about 1.2 s less per task), and numba made ready there (:mod:`.numba_ready`: 0.3 s less per
#: task). GTSAM and the smoothers' modules are among them: a smoother's worker then starts
#: 0.2 s sooner and its peak is about 20 MB lower than when it imported them itself (300 min,
#: 5-s keyframes: isam2 321 against 342 MB), while an EKF's worker carries about 15 MB of them.
#: The point-mass filter's and the simulation's SciPy modules (scipy.signal with scipy.stats,
#: about 1 s and 45 MB, in every worker) are not: only two tasks per run use them.
WORKER_PRELOAD = ("gravnav_fg.study.tasks", "gravnav_fg.estimators", "gravnav_fg.ekf.filter", "gravnav_fg.simulation",
                  "gravnav_fg.gravity.io", "gravnav_fg.graph.modes", "gravnav_fg.study.numba_ready")


def _worker_context():
    """The workers' start method: a fork server with :data:`WORKER_PRELOAD` imported where the
    platform has one (Linux, macOS), else spawn."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    context = mp.get_context("forkserver")
    context.set_forkserver_preload(list(WORKER_PRELOAD))
    return context


class _LocalExecutor(cf.ProcessPoolExecutor):
    """The process pool: a new process per task (forked from a server that has the common modules
    imported, :func:`_worker_context`), so that every estimator's memory is measured from the
    same start; :meth:`stop` for an interrupted study."""

    def __init__(self, workers):
        super().__init__(max_workers=workers, mp_context=_worker_context(), initializer=_worker_ignores_sigint,
                         max_tasks_per_child=1)
        self.workers = workers      # tasks run at once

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
        self.workers = max(1, sum(self.client.nthreads().values()))     # tasks run at once on the cluster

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
def sigint_ignored():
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
    cores) or ``dask`` (client of the cluster at ``scheduler``). Both have ``stop(futures)`` and
    ``workers`` (the tasks they run at once)."""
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
