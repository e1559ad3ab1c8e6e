"""One entry point for every estimator: ``run_estimator(name, stream, map_db) -> Solution``."""

ESTIMATORS = ("ekf", "isam2", "fixed-lag", "batch")


def run_estimator(name, stream, map_db, lag_s=60.0, progress=False):
    """Run estimator ``name`` (one of :data:`ESTIMATORS`) on a stream with a map database."""
    if name == "ekf":
        from .ekf.filter import run_ekf
        return run_ekf(stream, map_db, progress=progress)
    if name in ESTIMATORS:
        from .graph.modes import run_graph
        return run_graph(name, stream, map_db, lag_s=lag_s, progress=progress)
    raise ValueError(f"unknown estimator {name!r} (expected one of {', '.join(ESTIMATORS)})")
