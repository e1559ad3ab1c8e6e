"""Recorded data: build a stream file from CSV files logged at sea (no truth), and export a
stream to the same CSV layout (for tests and for users' own tools).

Files (comma-separated, one header line naming the columns, then numbers; ``#`` lines are
comments). All times are seconds on one clock; the stream's time origin is the time of the
initial state (``initial.csv``), which is subtracted from every time (the stream's meta keeps
it as ``time_origin_s``).

===============  ===========================================================================
file             columns (units)
===============  ===========================================================================
imu.csv          ``t_s`` = end of the sample interval (one IMU period long), then either
                 increments ``dtheta_x_rad, dtheta_y_rad, dtheta_z_rad, dv_x_m_s, dv_y_m_s,
                 dv_z_m_s`` or mean rates over the interval ``gyro_x_rad_s, gyro_y_rad_s,
                 gyro_z_rad_s, accel_x_m_s2, accel_y_m_s2, accel_z_m_s2`` (increment = rate /
                 imu rate). Body axes: x right, y forward, z up. The IMU rate is the
                 scenario's ``imu.rate_hz``; steps must be whole periods (gaps allowed).
log.csv          ``t_s`` and ``v_east_m_s, v_north_m_s`` (log model "enu": ground velocity) or
                 ``v_x_m_s, v_y_m_s`` (model "body": through the water, x right, y forward);
                 must match the scenario's ``log.model``.
gravimeter.csv   ``t_s`` and ``g_m_s2`` or ``g_mgal``: the full scalar gravity reading.
depth.csv        ``t_s`` and ``height_m`` (up) or ``depth_m`` (down, positive).
initial.csv      one row: ``t_s, lat_deg, lon_deg, height_m, v_east_m_s, v_north_m_s,
                 v_up_m_s, heading_deg, pitch_deg, roll_deg``: the estimators' initial state
                 (heading clockwise from north, pitch nose up, roll right wing down).
===============  ===========================================================================

The scenario file supplies the sensor specifications (noise models the estimators use) and
the initial uncertainty; its motion and simulation sections are not used. Refusals raise
:class:`gravnav_fg.errors.InputError` naming the file and the column.
"""

import csv
from pathlib import Path

import numpy as np

from .attitude import dcm_from_euler, dcm_from_quat, euler_from_dcm, quat_from_dcm
from .errors import InputError
from .scenario import parse_scenario
from .stream import NavInit, Stream

FILES = ("imu", "log", "gravimeter", "depth", "initial")
IMU_INCREMENTS = ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_m_s", "dv_y_m_s", "dv_z_m_s")
IMU_RATES = ("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s", "accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")
LOG_COLUMNS = {"enu": ("v_east_m_s", "v_north_m_s"), "body": ("v_x_m_s", "v_y_m_s")}
INITIAL_COLUMNS = ("t_s", "lat_deg", "lon_deg", "height_m", "v_east_m_s", "v_north_m_s", "v_up_m_s",
                   "heading_deg", "pitch_deg", "roll_deg")
MGAL = 1e-5
#: Relative tolerance of the IMU file's median step against 1 / imu.rate_hz.
RATE_TOLERANCE = 1e-6


def read_csv_columns(path):
    """A CSV file as {column name: float64 array}, refusing non-numeric or non-finite cells."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "<file>", "does not exist or is not a file")
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(path, "<header>", "the file is empty (expected a header line of column names)")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise InputError(path, "<header>", f"duplicated column names in {header}")
    if len(rows) < 2:
        raise InputError(path, "<rows>", "no data rows after the header")
    values = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise InputError(path, f"line {i + 2}", f"has {len(row)} cells, the header has {len(header)}")
        for j, cell in enumerate(row):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise InputError(path, header[j], f"line {i + 2}: {cell!r} is not a number") from None
            if not np.isfinite(values[i, j]):
                raise InputError(path, header[j], f"line {i + 2}: non-finite value {cell!r}")
    return {name: values[:, j] for j, name in enumerate(header)}


def _pick(columns, path, *alternatives):
    """The first alternative (a tuple of column names) fully present, as (index, 2-D array)."""
    for k, names in enumerate(alternatives):
        if all(n in columns for n in names):
            return k, np.stack([columns[n] for n in names], axis=1)
    wanted = " or ".join("(" + ", ".join(names) + ")" for names in alternatives)
    raise InputError(path, "<columns>", f"expected columns {wanted}; found {', '.join(columns)}")


def _times(columns, path, origin):
    if "t_s" not in columns:
        raise InputError(path, "t_s", "required time column (s) is missing")
    t = columns["t_s"] - origin
    step = np.diff(t)
    if np.any(step <= 0):
        i = int(np.argmax(step <= 0)) + 1
        raise InputError(path, "t_s", f"line {i + 2}: time {float(columns['t_s'][i])!r} s does not increase "
                                      f"(previous {float(columns['t_s'][i - 1])!r} s)")
    return t


def import_csv(files, scenario_text, scenario_source="<scenario>", map_identity=""):
    """Build a :class:`~gravnav_fg.stream.Stream` (no truth) from recorded CSV files.

    Parameters
    ----------
    files : dict
        :data:`FILES` name -> CSV path (layout in the module docstring).
    scenario_text : str
        Scenario TOML with the sensor specifications and initial uncertainty.
    scenario_source : str
        Its file name (for messages).
    map_identity : str
        Identity of the map database the data are to be processed with (optional).
    """
    missing = [name for name in FILES if name not in files]
    if missing:
        raise InputError("<import>", missing[0], f"no {missing[0]}.csv given (needed: {', '.join(FILES)})")
    scenario = parse_scenario(scenario_text, scenario_source)
    cols = {name: read_csv_columns(files[name]) for name in FILES}

    init_path = files["initial"]
    init = cols["initial"]
    for name in INITIAL_COLUMNS:
        if name not in init:
            raise InputError(init_path, name, f"required column is missing (columns: {', '.join(INITIAL_COLUMNS)})")
    if len(init["t_s"]) != 1:
        raise InputError(init_path, "<rows>", f"expected exactly one data row, got {len(init['t_s'])}")
    row = {name: float(init[name][0]) for name in INITIAL_COLUMNS}
    origin = row["t_s"]
    q_bn = quat_from_dcm(dcm_from_euler(*np.deg2rad([row["heading_deg"], row["pitch_deg"], row["roll_deg"]])))
    nav = NavInit(t0=0.0, lat=float(np.deg2rad(row["lat_deg"])), lon=float(np.deg2rad(row["lon_deg"])),
                  h=row["height_m"], v_enu=np.array([row["v_east_m_s"], row["v_north_m_s"], row["v_up_m_s"]]),
                  q_bn=np.asarray(q_bn, float))

    rate = float(scenario.imu.rate_hz)
    imu_t = _times(cols["imu"], files["imu"], origin)
    form, imu = _pick(cols["imu"], files["imu"], IMU_INCREMENTS, IMU_RATES)
    if form == 1:
        imu = imu / rate
    if len(imu_t) > 1 and abs(np.median(np.diff(imu_t)) * rate - 1.0) > RATE_TOLERANCE:
        raise InputError(files["imu"], "t_s", f"median step {np.median(np.diff(imu_t))!r} s does not match the "
                                              f"scenario's imu.rate_hz = {rate!r} Hz")
    if imu_t[0] <= 0:
        raise InputError(files["imu"], "t_s", f"first sample at {imu_t[0] + origin!r} s is not after the initial "
                                              f"state's time {origin!r} s")

    log_model = scenario.log.model
    model, log_v = _pick(cols["log"], files["log"], LOG_COLUMNS["enu"], LOG_COLUMNS["body"])
    if ("enu", "body")[model] != log_model:
        raise InputError(files["log"], "<columns>", f"columns {', '.join(LOG_COLUMNS[('enu', 'body')[model]])} are a "
                                                    f"{('enu', 'body')[model]!r} log, but the scenario's log.model is "
                                                    f"{log_model!r}")
    unit, grav = _pick(cols["gravimeter"], files["gravimeter"], ("g_m_s2",), ("g_mgal",))
    grav = grav[:, 0] * (MGAL if unit == 1 else 1.0)
    sign, depth = _pick(cols["depth"], files["depth"], ("height_m",), ("depth_m",))
    depth = depth[:, 0] * (-1.0 if sign == 1 else 1.0)
    return Stream(
        imu_t=imu_t, imu_dtheta=imu[:, :3], imu_dv=imu[:, 3:], imu_rate_hz=rate,
        log_t=_times(cols["log"], files["log"], origin), log_v=log_v, log_model=log_model,
        grav_t=_times(cols["gravimeter"], files["gravimeter"], origin), grav_g=grav,
        depth_t=_times(cols["depth"], files["depth"], origin), depth_h=depth,
        nav_init=nav, truth=None, scenario_text=scenario_text, seeds={}, map_identity=map_identity,
        meta={"scenario": scenario.name, "source": "csv import", "time_origin_s": origin,
              "files": {k: str(v) for k, v in files.items()}},
    )


def _write(path, header, columns):
    data = np.column_stack(columns)
    np.savetxt(path, data, delimiter=",", header=",".join(header), comments="", fmt="%.17g")


def export_csv(stream, directory, imu_form="increments"):
    """Write a stream's sensor data as the CSV files :func:`import_csv` reads (truth is not
    exported). ``imu_form``: "increments" (exact round trip) or "rates". Returns {name: path}."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    t0 = stream.nav_init.t0
    paths = {name: directory / f"{name}.csv" for name in FILES}
    imu = np.hstack([stream.imu_dtheta, stream.imu_dv])
    names = IMU_INCREMENTS
    if imu_form == "rates":
        imu, names = imu * stream.imu_rate_hz, IMU_RATES
    elif imu_form != "increments":
        raise ValueError(f"imu_form must be 'increments' or 'rates', got {imu_form!r}")
    _write(paths["imu"], ("t_s",) + names, [stream.imu_t, imu])
    _write(paths["log"], ("t_s",) + LOG_COLUMNS[stream.log_model], [stream.log_t, stream.log_v])
    _write(paths["gravimeter"], ("t_s", "g_m_s2"), [stream.grav_t, stream.grav_g])
    _write(paths["depth"], ("t_s", "height_m"), [stream.depth_t, stream.depth_h])
    nav = stream.nav_init
    heading, pitch, roll = np.rad2deg(euler_from_dcm(dcm_from_quat(np.asarray(nav.q_bn, float))))
    _write(paths["initial"], INITIAL_COLUMNS,
           [np.array([[t0, np.rad2deg(nav.lat), np.rad2deg(nav.lon), nav.h, *nav.v_enu, heading, pitch, roll]])])
    return paths
