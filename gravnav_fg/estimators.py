"""One entry point for every estimator: ``run_estimator(name, stream, map_db) -> Solution``."""

import json

#: The unaided reference (free-inertial SINS, height from depth).
REFERENCE = "free-inertial"
#: The aided estimators: the paper's EKF, the EKF with the map-error state of
#: ``[estimator.map_error]`` (11 states), the EKF with the factor graph's model (accelerometer
#: biases and map error, 14 states), the factor-graph modes, the point-mass filter over the
#: horizontal position offset of the log-aided SINS (:mod:`gravnav_fg.pmf`) and the point-mass
#: filter handing over to the EKF or an online smoother once its posterior is unimodal and compact.
AIDED = ("ekf", "ekf-map", "ekf-full", "isam2", "fixed-lag", "batch", "pmf", "pmf-ekf", "pmf-isam2", "pmf-fixed-lag")
ESTIMATORS = (REFERENCE, *AIDED)
#: The estimator whose solution of the same stream each of these starts from (the batch's
#: fixed-lag start, with ``[estimator.graph] batch_init = "fixed-lag"``; the handovers' point-mass
#: filter): given to :func:`run_estimator` as ``start``, it is not computed again.
STARTS_FROM = {"batch": "fixed-lag", "pmf-ekf": "pmf", "pmf-isam2": "pmf", "pmf-fixed-lag": "pmf"}


def handover_target(name):
    """The estimator the point-mass handover ``name`` (``pmf-<target>``) hands over to, else None."""
    return name[len("pmf-"):] if name.startswith("pmf-") else None


def run_estimator(name, stream, map_db, lag_s=None, progress=False, config=None, start=None):
    """Run estimator ``name`` (one of :data:`ESTIMATORS`) on a stream with a map database.

    Parameters
    ----------
    name : str
    stream : gravnav_fg.stream.Stream
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    lag_s : float, optional
        Fixed-lag window (s) of the smoother modes; default the ``[estimator.graph]`` table's.
    progress : bool
        Show a progress bar.
    config : dict, optional
        ``[estimator.*]`` tables laid over the stream's (:func:`gravnav_fg.start.read_estimator_config`).
    start : gravnav_fg.solution.Solution, optional
        For the estimators of :data:`STARTS_FROM`: that estimator's solution of the same stream
        with the same configuration, used instead of computing it again (a study runs it
        first); its wall time is counted in the solution's.

    Returns
    -------
    gravnav_fg.solution.Solution
        Its ``meta["estimator_config"]`` holds the effective ``[estimator.*]`` tables (JSON).
    """
    from .start import estimator_scenario

    if name not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r} (expected one of {', '.join(ESTIMATORS)})")
    if start is not None and name not in STARTS_FROM:
        raise ValueError(f"estimator {name!r} starts from no other estimator's solution; a start was given")
    scenario = estimator_scenario(stream, config)
    if name == REFERENCE:
        from .free_inertial import run_free_inertial
        solution = run_free_inertial(stream)
    elif name in ("ekf", "ekf-map", "ekf-full"):
        from .ekf.filter import run_ekf_named
        solution = run_ekf_named(name, stream, map_db, scenario, progress=progress)
    elif name == "pmf":
        from .pmf import run_pmf
        solution = run_pmf(stream, map_db, progress=progress, scenario=scenario)
    elif target := handover_target(name):
        from .pmf import run_handover
        solution = run_handover(target, stream, map_db, progress=progress, scenario=scenario, pmf=start)
    else:
        from .graph.modes import run_graph
        solution = run_graph(name, stream, map_db, scenario, lag_s=lag_s, progress=progress, batch_start=start)
    solution.meta["estimator_config"] = json.dumps(scenario.estimator, sort_keys=True)
    return solution
