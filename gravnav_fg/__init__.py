"""gravnav_fg: gravity-aided passive inertial navigation research toolkit.

SINS/log/gravimeter simulation, the paper's 10-state EKF (Zhu, Cai, Lu, "The Simulation
Research on SINS/Log/Gravity Passive Integrated Navigation System") and a GTSAM factor-graph
smoother, compared on identical saved sensor streams.

Conventions (every module follows them; names carry the unit where it is not one of these)
----------------------------------------------------------------------------------------------
- Units: SI. Times ``t`` in s from the scenario start; latitude and longitude in **radians**
  in arrays (``Track.lat``, ``Stream.nav_init.lat``, truth), in degrees only where a name says
  ``_deg`` (scenario files, map axes ``lat_deg``, CSV files); heights in m; velocities in m/s;
  gravity readings in m/s^2; map values in mGal (1 mGal = 1e-5 m/s^2).
- Navigation frame: local-level East-North-Up (ENU); vectors ``v_enu`` are (E, N, U).
  Body frame: x right, y forward, z up. Attitude: scalar-first unit quaternion ``q_bn`` of
  C_b^n; heading clockwise from north, pitch nose up, roll right wing down.
- Error conventions: estimate minus truth; the platform error phi is defined by
  C_b^n(computed) = exp(-[phi x]) C_b^n; 1-sigma and covariances of attitude are about the
  E, N, U axes, of position in E, N metres.
- Earth: WGS-84 (:mod:`gravnav_fg.earth`), shared by the simulator and every estimator.

Python API
----------
The main entry points, importable from the package (loaded on first use)::

    import gravnav_fg as gn
    scenario = gn.load_scenario("data/scenarios/paper-nav-grade.toml", duration_s=600)
    stream, map_db = gn.simulate(scenario, seed=1)
    solution = gn.run_estimator("ekf", stream, map_db)
    metrics, errors = gn.solution_metrics(solution, stream, map_db)

``load_scenario``, ``simulate``, ``run_estimator`` (names in ``ESTIMATORS``),
``solution_metrics``, ``read_stream`` / ``write_stream``, ``read_solution`` /
``write_solution``, ``read_grid`` / ``write_grid`` (map databases), ``posterior_bounds``
(filtering, fixed-lag and smoothing Cramer-Rao bounds along a simulated run's truth) and
``run_study`` (the Monte Carlo comparison harness).
"""

import importlib

__version__ = "0.1.0"

#: Public name -> module that defines it (imported lazily, so ``import gravnav_fg`` and the
#: command line start fast).
_API = {
    "load_scenario": "scenario", "parse_scenario": "scenario", "simulate": "simulation",
    "run_estimator": "estimators", "ESTIMATORS": "estimators", "solution_metrics": "evaluate",
    "read_stream": "stream", "write_stream": "stream", "read_solution": "solution", "write_solution": "solution",
    "read_grid": "gravity.io", "write_grid": "gravity.io", "run_study": "study", "InputError": "errors",
    "posterior_bounds": "bounds",
}
__all__ = sorted(_API) + ["__version__"]


def __getattr__(name):
    if name in _API:
        return getattr(importlib.import_module(f".{_API[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
