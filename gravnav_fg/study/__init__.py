"""Monte Carlo comparison studies: every estimator on identical saved streams.

:func:`run_study` simulates each run once, saves its stream, runs every estimator on that
very file (its SHA-256 is recorded in every solution), measures errors against the truth,
consistency and cost, compares the estimators run by run with a paired test and writes a
report (:mod:`gravnav_fg.report.study`). Studies can also reprocess existing or recorded
streams (no truth): then accuracy metrics are left out and innovations, NIS and tracks shown.

Modules: :mod:`.spec` (what a study computes, its seeds and file names), :mod:`.tasks` (the
per-run work: simulate, estimate, bound; cost measurement), :mod:`.executors` (local process
pool or Dask), :mod:`.run` (the driver), :mod:`.aggregate` (over runs: RMS, consistency,
paired tests, efficiencies).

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
"""

from ..metrics import find_pair
from .aggregate import MATCHING_BOUND, RunAverage, aggregate_study
from .executors import EXECUTORS, make_executor
from .run import Study, run_study
from .spec import BOUND, QUICK_DURATION_S, StudySpec, make_spec, result_path, run_seed, solution_path, stream_path
from .tasks import read_result, study_stream

__all__ = ["BOUND", "EXECUTORS", "MATCHING_BOUND", "QUICK_DURATION_S", "RunAverage", "Study", "StudySpec",
           "aggregate_study", "find_pair", "make_executor", "make_spec", "read_result", "result_path", "run_seed",
           "run_study", "solution_path", "stream_path", "study_stream"]
