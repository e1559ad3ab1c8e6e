"""What a study computes: its specification, run seeds and file names."""

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..estimators import ESTIMATORS, REFERENCE
from ..provenance import code_version, portable_path, provenance
from ..scenario import parse_scenario, with_duration
from ..start import read_estimator_config

#: Duration of the scenario in ``--quick`` studies, s.
QUICK_DURATION_S = 600.0
#: Task name of a run's posterior Cramer-Rao bounds (not an estimator).
BOUND = "bound"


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
    estimator_config: str = ""

    @property
    def estimator_tables(self):
        """The estimator configuration's ``[estimator.*]`` tables (dict; empty without one)."""
        return json.loads(self.estimator_config) if self.estimator_config else {}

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


def file_key(obj):
    """A 16-hex-digit digest of a JSON-serializable object: the key in a study's file names."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def stream_path(spec, run):
    """Stream file of run ``run``."""
    if spec.recorded:
        return Path(spec.stream_paths[run])
    key = file_key({"scenario": spec.scenario_text, "run_seed": run_seed(spec.seed, run), "code": spec.code_version})
    return Path(spec.out) / "streams" / f"run{run:04d}_{key}.nc"


def solution_path(spec, run, estimator):
    return Path(spec.out) / "solutions" / f"run{run:04d}_{estimator}.nc"


def result_path(spec, run, estimator, stream_sha256):
    """Result file of (run, estimator) computed from the stream with that SHA-256."""
    key = file_key({"stream": stream_sha256, "estimator": estimator, "lag_s": spec.lag_s, "map": spec.map_path,
                    "estimator_config": spec.estimator_config, "code": spec.code_version})
    return Path(spec.out) / "results" / f"run{run:04d}_{estimator}_{key}.nc"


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
              lag_s=60.0, duration_s=None, reference=True, bounds=True, config=None):
    """Build a :class:`StudySpec` from user arguments (see :func:`run_study`; bounds only for
    simulated studies, whose streams carry the truth)."""
    names = _parse_estimators(estimators, reference)
    tables = json.dumps(read_estimator_config(config), sort_keys=True) if config else ""
    if streams:
        return StudySpec(out=str(out), estimators=names, stream_paths=tuple(str(Path(s).resolve()) for s in streams),
                         map_path=str(Path(map_path).resolve()) if map_path else "", lag_s=float(lag_s),
                         code_version=code_version(), provenance=tuple(provenance().items()), estimator_config=tables)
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
                     provenance=tuple(provenance().items()), bounds=bool(bounds), estimator_config=tables)
