"""What every estimator starts from on a stream: its configuration and its initial state.

Configuration: the stream's scenario (sensor specifications, ``[uncertainty]`` and the
``[estimator.*]`` tables) parsed once (:func:`estimator_scenario`), with a user's estimator
configuration file laid over it (:func:`read_estimator_config`), so that a saved stream can be
rerun with other estimator settings without simulating it again. Such a file holds only
``[estimator.*]`` tables, each key overriding the stream's::

    [estimator.graph]
    lag_s = 120.0
    robust = "cauchy"

    [estimator.ekf]
    gravity_sigma_mgal = 4.0

    [estimator.map_error]
    sigma_mgal = 3.0
    length_km = 2.0

Initial state: the stream's IMU timeline with the depth sensor's heights at its grid times
(:func:`stream_timeline`) and the SINS state at ``nav_init`` (:func:`initial_sins_state`).
"""

import dataclasses
import tomllib

import numpy as np

from .errors import ScenarioError
from .imu_timeline import ImuTimeline
from .scenario import parse_scenario
from .schema import build_dataclass, read_toml_text
from .sins import SinsState

#: The ``[estimator.*]`` tables a configuration file may hold.
ESTIMATOR_TABLES = ("ekf", "graph", "map_error", "pmf")


def parse_estimator_config(text, source="<estimator config>"):
    """Estimator configuration text -> {table: {key: value}} (see the module docstring).

    Raises :class:`gravnav_fg.errors.ScenarioError` naming ``source`` and the key for invalid
    TOML, a section other than ``[estimator.<table>]`` with ``<table>`` one of
    :data:`ESTIMATOR_TABLES`, or a key or value the table's dataclass refuses
    (:class:`gravnav_fg.ekf.filter.EkfConfig`, :class:`gravnav_fg.graph.builder.GraphConfig`,
    :class:`gravnav_fg.measurements.MapErrorModel`, :class:`gravnav_fg.pmf.PmfConfig`).
    """
    from .ekf.filter import EkfConfig
    from .graph.builder import GraphConfig
    from .measurements import MapErrorModel
    from .pmf import PmfConfig

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "<toml>", f"not valid TOML: {exc}") from None
    for key in doc:
        if key != "estimator":
            raise ScenarioError(source, key, "an estimator configuration holds only [estimator.<table>] tables "
                                             f"({', '.join(ESTIMATOR_TABLES)})")
    tables = doc.get("estimator", {})
    readers = dict(zip(ESTIMATOR_TABLES, (EkfConfig, GraphConfig, MapErrorModel, PmfConfig)))
    for name, table in tables.items():
        if name not in readers:
            raise ScenarioError(source, f"estimator.{name}", f"unknown table (expected one of "
                                                             f"{', '.join(ESTIMATOR_TABLES)})")
        build_dataclass(readers[name], table, source, f"estimator.{name}")   # refuses bad keys and values
    return tables


def read_estimator_config(path):
    """Read an estimator configuration file (:func:`parse_estimator_config`)."""
    return parse_estimator_config(read_toml_text(path), str(path))


def estimator_scenario(stream, overrides=None):
    """The stream's scenario, parsed once, with ``overrides`` ({table: {key: value}}, e.g. from
    :func:`read_estimator_config`) laid over its ``[estimator.*]`` tables key by key."""
    scenario = parse_scenario(stream.scenario_text, source=stream.source)
    if not overrides:
        return scenario
    tables = {name: dict(table) for name, table in scenario.estimator.items()}
    for name, table in overrides.items():
        tables.setdefault(name, {}).update(table)
    return dataclasses.replace(scenario, estimator=tables)


def stream_timeline(stream):
    """The stream's IMU timeline and the depth-sensor heights at its grid times (n+1,)."""
    timeline = ImuTimeline(stream.imu_t, stream.nav_init.t0, stream.imu_rate_hz, source=stream.source)
    return timeline, np.interp(timeline.times, stream.depth_t, stream.depth_h)


def initial_sins_state(init, height):
    """The SINS state the estimators start from: a stream's ``nav_init`` at ``height``."""
    return SinsState(q_bn=np.array(init.q_bn, float), v_enu=np.array(init.v_enu, float), lat=float(init.lat),
                     lon=float(init.lon), h=float(height), t=float(init.t0))
