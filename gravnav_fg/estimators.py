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


def run_estimator(name, stream, map_db, lag_s=None, progress=False, config=None, batch_start=None):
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
    batch_start : gravnav_fg.solution.Solution, optional
        For ``batch``: the fixed-lag solution of the same stream and configuration to start
        from instead of running that smoother again (:func:`gravnav_fg.graph.modes.run`).

    Returns
    -------
    gravnav_fg.solution.Solution
        Its ``meta["estimator_config"]`` holds the effective ``[estimator.*]`` tables (JSON).
    """
    from .start import estimator_scenario

    if name not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r} (expected one of {', '.join(ESTIMATORS)})")
    if batch_start is not None and name != "batch":
        raise ValueError(f"batch_start is the batch's start; {name!r} takes none")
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
    elif name.startswith("pmf-"):
        from .pmf import run_handover
        solution = run_handover(name[len("pmf-"):], stream, map_db, progress=progress, scenario=scenario)
    else:
        from .graph.modes import run_graph
        solution = run_graph(name, stream, map_db, scenario, lag_s=lag_s, progress=progress, batch_start=batch_start)
    solution.meta["estimator_config"] = json.dumps(scenario.estimator, sort_keys=True)
    return solution
