"""One simulated run: scenario -> truth -> sensors -> stream.

The true gravity field and the map database depend only on the scenario (their own seeds),
so every Monte Carlo run of a scenario flies over the same field and carries the same map;
the sensor noise and the SINS's initial error come from the run seed. Each sensor has its
own generator spawned from ``numpy.random.SeedSequence(seed)``.

Faults (the scenario's ``[faults]``, :mod:`gravnav_fg.faults`) are applied to the clean sensor
output: a sea current to the log, outliers and steps to the gravimeter, then dropouts remove
log and gravimeter samples and IMU gaps remove IMU samples; a map crop restricts the map
database. The random parts (outlier signs and times) use the run's own ``faults`` generator,
so a scenario with and without faults shares every other noise realization.

Coverage checks: :func:`build_field_and_map` refuses (ScenarioError) a true field that does not
cover the whole true track and a map database that does not contain the initial position,
naming the key that supplied it (``field.path``, ``field.margin_deg``, ``map.path``,
``faults.map_crop``, ``map``).
"""

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import earth, faults as fault_models
from .attitude import dcm_from_quat, quat_from_dcm, rotvec_to_dcm
from .errors import InputError, ScenarioError, StreamError
from .gravity.field import AnalyticField, GridField, Region, ZeroField, field_axes, synthesize_field
from .gravity.io import read_grid
from .gravity.production import make_map_database
from .sensors.depth import simulate_depth
from .sensors.gravimeter import simulate_gravimeter
from .sensors.imu import corrupt_imu, equivalent_bias
from .sensors.log import simulate_log
from .stream import TRUTH_STRIDE, NavInit, Stream, decimate_truth
from .trajectory import generate_truth

#: Order of the generators spawned from the run seed.
SENSOR_STREAMS = ("imu", "log", "gravimeter", "depth", "initial_error", "faults")


def track_region(truth, margin_deg):
    """Bounding box of a track (rad arrays) widened by ``margin_deg`` on each side."""
    lat, lon = np.rad2deg(truth.lat), np.rad2deg(truth.lon)
    return Region(lat.min() - margin_deg, lat.max() + margin_deg, lon.min() - margin_deg, lon.max() + margin_deg)


def _sampled(field_fn, region, resolution_deg, metadata):
    """A GridField sampling an analytic field on the synthetic-field node layout."""
    lat_deg, lon_deg = field_axes(region, resolution_deg)
    lat, lon = np.meshgrid(np.deg2rad(lat_deg), np.deg2rad(lon_deg), indexing="ij")
    return GridField(lat_deg, lon_deg, field_fn(lat, lon) / earth.MGAL, metadata)


def build_true_field(scenario, region):
    """The true field of a scenario's ``[field]`` over ``region`` (a :class:`GridField`)."""
    cfg = scenario.field
    if cfg.kind == "synthetic":
        return synthesize_field(cfg, region)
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
    """The on-board map database of a scenario's ``[map]`` made from ``true_field`` (or read
    from ``map.path``), cropped by ``[faults.map_crop]`` if given."""
    cfg = scenario.map
    if cfg.path:
        map_db = read_grid(_relative(scenario, cfg.path, "map.path"))
    else:
        map_db = make_map_database(true_field, cfg)
    if scenario.faults.map_crop is not None:
        map_db = fault_models.crop_map(map_db, scenario.faults.map_crop, scenario.source)
    return map_db


def _coverage(axes_deg):
    lat, lon = axes_deg
    return f"lat {lat[0]:.4f}..{lat[-1]:.4f} deg, lon {lon[0]:.4f}..{lon[-1]:.4f} deg"


def check_field_covers_track(scenario, field, truth, stride=100):
    """Refuse a true field that is undefined (NaN) somewhere along the true track.

    The track is checked every ``stride`` truth samples and at its end. Raises ScenarioError
    with key ``field.path`` (a grid file) or ``field.margin_deg`` (a field made around the
    track), the first time and position outside.
    """
    idx = np.unique(np.r_[np.arange(0, truth.t.size, stride), truth.t.size - 1])
    value = np.asarray(field(truth.lat[idx], truth.lon[idx]), dtype=float)
    bad = ~np.isfinite(np.broadcast_to(value, idx.shape))
    if bad.any():
        i = idx[int(np.argmax(bad))]
        key = "field.path" if scenario.field.kind == "grid" else "field.margin_deg"
        where = "the initial position" if i == 0 else f"the true track at t = {truth.t[i]:.1f} s"
        raise ScenarioError(scenario.source, key,
                            f"{where} ({np.rad2deg(truth.lat[i]):.4f} N, {np.rad2deg(truth.lon[i]):.4f} E) "
                            f"lies outside the true gravity field ({_coverage((field.lat_deg, field.lon_deg))}, "
                            f"less one node at each edge); the field must cover the whole track")


def check_map_contains_start(scenario, map_db, truth):
    """Refuse a map database that does not contain the initial position (ScenarioError, key
    ``faults.map_crop``, ``map.path`` or ``map``). Leaving the map later is allowed: the
    estimators count the epochs outside it."""
    lat0, lon0 = float(truth.lat[0]), float(truth.lon[0])
    if bool(np.all(map_db.contains(lat0, lon0))):
        return
    key = ("faults.map_crop" if scenario.faults.map_crop is not None
           else "map.path" if scenario.map.path else "map")
    raise ScenarioError(scenario.source, key,
                        f"the initial position ({np.rad2deg(lat0):.4f} N, {np.rad2deg(lon0):.4f} E) lies "
                        f"outside the map database ({_coverage((map_db.lat_deg, map_db.lon_deg))}); "
                        "the vehicle must start on the map")


def build_field_and_map(scenario, truth=None):
    """True field and map database of a scenario (the truth's track sets the region), checked:
    the field must cover the whole true track and the map must contain the start."""
    truth = truth if truth is not None else generate_truth(scenario)
    field = build_true_field(scenario, track_region(truth, scenario.field.margin_deg))
    check_field_covers_track(scenario, field, truth)
    map_db = build_map(scenario, field)
    check_map_contains_start(scenario, map_db, truth)
    return field, map_db


def check_map_can_be_rebuilt(stream):
    """Refuse to rebuild the map of a recorded stream (no truth) from a scenario without a
    ``[field]`` table: the default synthetic field has nothing to do with the recorded data,
    and every gravity sample would be rejected against it. Such streams need ``--map``."""
    if stream.truth is not None:
        return
    try:
        has_field = "field" in tomllib.loads(stream.scenario_text)
    except tomllib.TOMLDecodeError:
        has_field = False  # parse_scenario names the fault when the map is rebuilt
    if not has_field:
        raise InputError(stream.source, "map", "a recorded stream (no truth) whose scenario has no [field] "
                                               "table: give the map database it is to be processed with (--map)")


def check_map_identity(stream, map_db):
    """Return ``map_db`` if it is the map the stream was made with (same identity)."""
    if stream.map_identity and map_db.identity != stream.map_identity:
        raise StreamError(stream.source, "map_identity",
                          f"stream was made with map {stream.map_identity}, but the map given is {map_db.identity}")
    return map_db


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


def truth_with_imu_bias(truth, imu_errors, stride=TRUTH_STRIDE):
    """The stream's truth: every ``stride``-th sample of ``truth`` (a ``trajectory.Truth``) with
    the equivalent gyro and accelerometer biases (:func:`.sensors.imu.equivalent_bias`) of
    the increment that starts at each sample (the last sample takes the last increment's)."""
    index = np.minimum(np.arange(0, truth.t.size, stride), truth.dtheta.shape[0] - 1)
    dt = 1.0 / truth.imu_rate_hz
    return replace(decimate_truth(truth, stride),
                   gyro_bias_rad_s=equivalent_bias(imu_errors.gyro, truth.dtheta, dt, index),
                   accel_bias_m_s2=equivalent_bias(imu_errors.accel, truth.dv, dt, index))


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
    dtheta, dv, imu_errors = corrupt_imu(truth.dtheta, truth.dv, scenario.imu, rngs["imu"])
    say("aiding sensors")
    fl = scenario.faults
    log_spec = scenario.log
    if log_spec.model == "body":   # the body log already measures through the water
        log_spec = replace(log_spec, current_east_m_s=log_spec.current_east_m_s + fl.sea_current.east_m_s,
                           current_north_m_s=log_spec.current_north_m_s + fl.sea_current.north_m_s)
    log_t, log_v = simulate_log(truth.t, truth.v_enu, truth.q_bn, log_spec, rngs["log"])
    if log_spec.model == "enu":
        log_v = log_v - np.array([fl.sea_current.east_m_s, fl.sea_current.north_m_s])
    grav_t, grav_g = simulate_gravimeter(truth.t, truth.lat, truth.lon, truth.h, truth.v_enu, field,
                                         scenario.gravimeter, rngs["gravimeter"])
    depth_t, depth_h = simulate_depth(truth.t, truth.h, scenario.depth, rngs["depth"])
    grav_g, outlier = fault_models.add_outliers(grav_t, grav_g, fl.gravimeter_outlier, rngs["faults"])
    grav_g = fault_models.add_steps(grav_t, grav_g, fl.gravimeter_step)
    n_log, n_grav = len(log_t), len(grav_t)
    kept_outliers = int(np.count_nonzero(outlier & ~fault_models.window_mask(grav_t, fl.gravimeter_dropout)))
    log_t, log_v = fault_models.drop_window_samples(log_t, log_v, fl.log_dropout)
    grav_t, grav_g = fault_models.drop_window_samples(grav_t, grav_g, fl.gravimeter_dropout)
    imu_t = truth.t[1:]
    gap = fault_models.imu_gap_mask(imu_t, fl.imu_gap)
    if gap.any():
        imu_t, dtheta, dv = imu_t[~gap], dtheta[~gap], dv[~gap]
    fault_summary = {"log_dropped": n_log - len(log_t), "gravimeter_dropped": n_grav - len(grav_t),
                     "gravimeter_outliers": kept_outliers, "imu_gap_samples": int(gap.sum())}
    nav_init, init_error = draw_initial_error(truth, scenario.uncertainty, rngs["initial_error"])
    # The depth sensor's first sample comes one period after t0; give the estimators the
    # initial height as a sample at t0 (it is part of the initial state they are handed).
    depth_t = np.concatenate([[truth.t[0]], depth_t])
    depth_h = np.concatenate([[nav_init.h], depth_h])
    stream = Stream(
        imu_t=imu_t.copy(), imu_dtheta=dtheta, imu_dv=dv, imu_rate_hz=float(scenario.imu.rate_hz),
        log_t=log_t, log_v=log_v, log_model=scenario.log.model,
        grav_t=grav_t, grav_g=grav_g, depth_t=depth_t, depth_h=depth_h,
        nav_init=nav_init, truth=truth_with_imu_bias(truth, imu_errors),
        scenario_text=scenario.text, seeds={"run_seed": int(seed), "field_seed": scenario.field.seed,
                                            "map_seed": scenario.map.seed, "streams": list(SENSOR_STREAMS)},
        map_identity=map_db.identity,
        meta={"scenario": scenario.name, "initial_error": str(init_error),
              **({"faults": fault_summary} if fl.any else {})},
    )
    return stream, map_db
