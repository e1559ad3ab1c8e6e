"""One entry point for every estimator: ``run_estimator(name, stream, map_db) -> Solution``."""

#: The unaided reference (free-inertial SINS, height from depth).
REFERENCE = "free-inertial"
#: The aided estimators: the paper's EKF, the EKF with the map-error state of
#: ``[estimator.map_error]`` (11 states), the EKF with the factor graph's model (accelerometer
#: biases and map error, 14 states) and the factor-graph modes.
AIDED = ("ekf", "ekf-map", "ekf-full", "isam2", "fixed-lag", "batch")
ESTIMATORS = (REFERENCE, *AIDED)


def run_estimator(name, stream, map_db, lag_s=60.0, progress=False):
    """Run estimator ``name`` (one of :data:`ESTIMATORS`) on a stream with a map database."""
    if name == REFERENCE:
        from .free_inertial import run_free_inertial
        return run_free_inertial(stream)
    if name in ("ekf", "ekf-map", "ekf-full"):
        from .ekf.filter import run_ekf_named
        return run_ekf_named(name, stream, map_db, progress=progress)
    if name in AIDED:
        from .graph.modes import run_graph
        return run_graph(name, stream, map_db, lag_s=lag_s, progress=progress)
    raise ValueError(f"unknown estimator {name!r} (expected one of {', '.join(ESTIMATORS)})")
