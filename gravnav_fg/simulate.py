"""One simulated run: scenario -> truth -> sensors -> stream (DESIGN.md section 1).

The true gravity field and the map database depend only on the scenario (their own seeds),
so every Monte Carlo run of a scenario flies over the same field and carries the same map;
the sensor noise and the SINS's initial error come from the run seed. Each sensor has its
own generator spawned from ``numpy.random.SeedSequence(seed)``.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import earth
from .attitude import dcm_from_quat, quat_from_dcm, rotvec_to_dcm
from .errors import ScenarioError
from .gravity.field import AnalyticField, GridField, SyntheticFieldSpec, ZeroField, field_axes, synthesize_field
from .gravity.io import read_grid
from .gravity.mapdb import MapSpec, make_map_database
from .sensors.depth import simulate_depth
from .sensors.gravimeter import simulate_gravimeter
from .sensors.imu import corrupt_imu
from .sensors.log import simulate_log
from .stream import NavInit, Stream, decimate_truth
from .trajectory import generate_truth

#: Order of the generators spawned from the run seed.
SENSOR_STREAMS = ("imu", "log", "gravimeter", "depth", "initial_error")


@dataclass(frozen=True)
class Region:
    """A lat/lon box in degrees."""

    lat_min_deg: float
    lat_max_deg: float
    lon_min_deg: float
    lon_max_deg: float


def track_region(truth, margin_deg):
    """Bounding box of a track (rad arrays) widened by ``margin_deg`` on each side."""
    lat, lon = np.rad2deg(truth.lat), np.rad2deg(truth.lon)
    return Region(lat.min() - margin_deg, lat.max() + margin_deg, lon.min() - margin_deg, lon.max() + margin_deg)


def _sampled(field_fn, region, resolution_deg, metadata):
    """A GridField sampling an analytic field on the synthetic-field node layout."""
    spec = SyntheticFieldSpec(region.lat_min_deg, region.lat_max_deg, region.lon_min_deg,
                              region.lon_max_deg, resolution_deg=resolution_deg)
    lat_deg, lon_deg = field_axes(spec)
    lat, lon = np.meshgrid(np.deg2rad(lat_deg), np.deg2rad(lon_deg), indexing="ij")
    return GridField(lat_deg, lon_deg, field_fn(lat, lon) / earth.MGAL, metadata)


def build_true_field(scenario, region):
    """The true field of a scenario's ``[field]`` over ``region`` (a :class:`GridField`)."""
    cfg = scenario.field
    if cfg.kind == "synthetic":
        return synthesize_field(SyntheticFieldSpec(
            region.lat_min_deg, region.lat_max_deg, region.lon_min_deg, region.lon_max_deg,
            resolution_deg=cfg.resolution_deg, std_mgal=cfg.std_mgal, spectral_slope=cfg.spectral_slope,
            corner_wavelength_km=cfg.corner_wavelength_km, cutoff_wavelength_km=cfg.cutoff_wavelength_km,
            seed=cfg.seed))
    if cfg.kind == "zero":
        return _sampled(ZeroField(), region, cfg.resolution_deg, {"field": "zero"})
    if cfg.kind == "analytic":
        lat0 = 0.5 * (region.lat_min_deg + region.lat_max_deg)
        lon0 = 0.5 * (region.lon_min_deg + region.lon_max_deg)
        fn = AnalyticField(cfg.std_mgal, cfg.corner_wavelength_km, cfg.corner_wavelength_km, lat0, lon0)
        return _sampled(fn, region, cfg.resolution_deg, {"field": "analytic"})
    grid = read_grid(_relative(scenario, cfg.path, "field.path"))
    return GridField(grid.lat_deg, grid.lon_deg, grid.values_mgal, {"field": "grid", "path": cfg.path})


def _relative(scenario, path, key):
    if not path:
        raise ScenarioError(scenario.source, key, "a path is required for this kind")
    p = Path(path)
    return p if p.is_absolute() else Path(scenario.source).parent / p


def build_map(scenario, true_field):
    """The on-board map database of a scenario's ``[map]`` made from ``true_field``."""
    cfg = scenario.map
    if cfg.path:
        return read_grid(_relative(scenario, cfg.path, "map.path"))
    return make_map_database(true_field, MapSpec(
        resolution_deg=cfg.resolution_deg, white_error_mgal=cfg.white_error_mgal,
        correlated_error_mgal=cfg.correlated_error_mgal, correlated_error_length_km=cfg.correlated_error_length_km,
        offset_mgal=cfg.offset_mgal, shift_north_m=cfg.shift_north_m, shift_east_m=cfg.shift_east_m, seed=cfg.seed))


def build_field_and_map(scenario, truth=None):
    """True field and map database of a scenario (the truth's track sets the region)."""
    truth = truth if truth is not None else generate_truth(scenario)
    field = build_true_field(scenario, track_region(truth, scenario.field.margin_deg))
    return field, build_map(scenario, field)


def draw_initial_error(truth, uncertainty, rng):
    """The SINS's initial state: the true initial state plus an error drawn from the scenario's
    ``[uncertainty]`` (platform angles, horizontal velocity, horizontal position).

    The platform error phi follows the convention C_b^n(computed) = exp(-[phi x]) C_b^n.
    """
    arcmin = np.pi / (180.0 * 60.0)
    phi = rng.normal(size=3) * np.array([uncertainty.level_arcmin, uncertainty.level_arcmin,
                                         uncertainty.heading_arcmin]) * arcmin
    dv = rng.normal(size=2) * uncertainty.velocity_m_s
    d_en = rng.normal(size=2) * uncertainty.position_m
    lat, h = truth.lat[0], truth.h[0]
    r_m, r_n = earth.radii(lat)
    c_bn = rotvec_to_dcm(-phi) @ dcm_from_quat(truth.q_bn[0])
    v = truth.v_enu[0].copy()
    v[:2] += dv
    nav = NavInit(t0=float(truth.t[0]), lat=float(lat + d_en[1] / (r_m + h)),
                  lon=float(truth.lon[0] + d_en[0] / ((r_n + h) * np.cos(lat))), h=float(h),
                  v_enu=v, q_bn=quat_from_dcm(c_bn))
    return nav, {"phi_rad": phi.tolist(), "dv_m_s": dv.tolist(), "dpos_en_m": d_en.tolist()}


def simulate(scenario, seed, field_and_map=None, truth=None, progress=None):
    """Simulate one run of a scenario.

    Parameters
    ----------
    scenario : gravnav_fg.scenario.Scenario
    seed : int
        The run seed; each sensor's generator is spawned from it.
    field_and_map : tuple, optional
        Pre-built (true field, map database), e.g. shared by the runs of a study.
    truth : trajectory.Truth, optional
        Pre-computed truth (deterministic for a scenario).
    progress : callable, optional
        Called with a short stage name as each stage starts (for progress bars).

    Returns
    -------
    stream : gravnav_fg.stream.Stream
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    """
    say = progress or (lambda stage: None)
    say("trajectory")
    truth = truth if truth is not None else generate_truth(scenario)
    say("gravity field")
    field, map_db = field_and_map if field_and_map is not None else build_field_and_map(scenario, truth)
    rngs = dict(zip(SENSOR_STREAMS, (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(SENSOR_STREAMS)))))
    say("imu")
    dtheta, dv, _ = corrupt_imu(truth.dtheta, truth.dv, scenario.imu, rngs["imu"])
    say("aiding sensors")
    log_t, log_v = simulate_log(truth.t, truth.v_enu, truth.q_bn, scenario.log, rngs["log"])
    grav_t, grav_g = simulate_gravimeter(truth.t, truth.lat, truth.lon, truth.h, truth.v_enu, field,
                                         scenario.gravimeter, rngs["gravimeter"])
    depth_t, depth_h = simulate_depth(truth.t, truth.h, scenario.depth, rngs["depth"])
    nav_init, init_error = draw_initial_error(truth, scenario.uncertainty, rngs["initial_error"])
    # The depth sensor's first sample comes one period after t0; give the estimators the
    # initial height as a sample at t0 (it is part of the initial state they are handed).
    depth_t = np.concatenate([[truth.t[0]], depth_t])
    depth_h = np.concatenate([[nav_init.h], depth_h])
    stream = Stream(
        imu_t=truth.t[1:].copy(), imu_dtheta=dtheta, imu_dv=dv, imu_rate_hz=float(scenario.imu.rate_hz),
        log_t=log_t, log_v=log_v, log_model=scenario.log.model,
        grav_t=grav_t, grav_g=grav_g, depth_t=depth_t, depth_h=depth_h,
        nav_init=nav_init, truth=decimate_truth(truth),
        scenario_text=scenario.text, seeds={"run_seed": int(seed), "field_seed": scenario.field.seed,
                                            "map_seed": scenario.map.seed, "streams": list(SENSOR_STREAMS)},
        map_identity=map_db.identity,
        meta={"scenario": scenario.name, "initial_error": str(init_error)},
    )
    return stream, map_db
