"""Property-based fuzzing of the three user-input readers (issue 7, item 4).

Any input either loads or fails with the documented error type: ScenarioError for scenario
TOML, MapError for grids, StreamError for stream files; never anything else. The examples are
derandomized (fixed by the test's name), so a failure reproduces.
"""

from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gravnav_fg.errors import MapError, ScenarioError, StreamError
from gravnav_fg.gravity.io import read_grid
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.scenario import Scenario, parse_scenario
from gravnav_fg.stream import NavInit, Stream, read_stream, write_stream

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = [p.read_text() for p in sorted((ROOT / "data" / "scenarios").glob("*.toml"))]
FAULTS = """
[[faults.log_dropout]]
start_s = 100.0
duration_s = 60.0
[[faults.gravimeter_outlier]]
start_s = 0.0
duration_s = 600.0
rate_hz = 0.5
magnitude_mgal = 200.0
[[faults.gravimeter_step]]
start_s = 900.0
magnitude_mgal = 20.0
[[faults.imu_gap]]
start_s = 50.0
duration_s = 10.0
[faults.sea_current]
east_m_s = 0.2
[faults.map_crop]
lat_max_deg = 31.5
"""
SEEDS = SHIPPED + [SHIPPED[0] + FAULTS]

FUZZ = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# TOML value literals of every type, good and bad for any key.
TOML_VALUES = st.one_of(
    st.integers(-10**20, 10**20).map(str),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "-0.0", "0", "1e400", "true", "false", '""', '"enu"', '"body"',
                     '"cruise"', '"turn"', "[]", "[1, 2]", '["a"]', "{}", "{ a = 1 }", "1979-05-27",
                     "07:32:00", "1979-05-27T07:32:00Z", "0x1f", "'lit'", '"""multi"""']),
    st.text(st.characters(codec="utf-8"), max_size=8).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
)
KEY_SUFFIXES = st.sampled_from(["", "_s", "_deg", "_x", "2", "_deg_h", "_hz"])


def mutate_lines(lines, ops):
    """Apply hypothesis-chosen line operations to a TOML document."""
    lines = list(lines)
    for op, index, value, suffix in ops:
        if not lines:
            break
        i = index % len(lines)
        line = lines[i]
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, line)
        elif op == "value" and "=" in line:
            lines[i] = line.split("=", 1)[0] + "= " + value
        elif op == "key" and "=" in line:
            key, rest = line.split("=", 1)
            lines[i] = key.strip() + suffix + " =" + rest
        elif op == "insert":
            lines.insert(i, value)
        elif op == "header":
            lines.insert(i, f"[{value.strip(chr(34))[:6] or 'x'}]")
    return lines


LINE_OPS = st.lists(st.tuples(st.sampled_from(["delete", "duplicate", "value", "key", "insert", "header"]),
                              st.integers(0, 10**6), TOML_VALUES, KEY_SUFFIXES), min_size=1, max_size=6)


def parses_or_scenario_error(text):
    try:
        result = parse_scenario(text, "fuzz.toml")
    except ScenarioError as exc:
        assert "fuzz.toml" in str(exc)
        return None
    assert isinstance(result, Scenario)
    return result


@FUZZ
@given(st.sampled_from(range(len(SEEDS))), LINE_OPS)
def test_mutated_scenarios_parse_or_raise_scenario_error(which, ops):
    parses_or_scenario_error("\n".join(mutate_lines(SEEDS[which].splitlines(), ops)))


@FUZZ
@given(st.text(max_size=300))
def test_random_text_parses_or_raises_scenario_error(text):
    parses_or_scenario_error(text)


@FUZZ
@given(st.sampled_from(["scenario", "initial", "imu", "imu.gyro", "log", "gravimeter", "field", "map",
                        "faults", "faults.sea_current", "faults.map_crop", "estimator"]),
       st.sampled_from(["name", "duration_s", "lat_deg", "rate_hz", "white_mgal", "kind", "seed", "path",
                        "model", "east_m_s", "lat_max_deg", "log_dropout", "imu_gap", "ekf", "bias_deg_h"]),
       TOML_VALUES)
def test_any_value_for_any_key_parses_or_raises_scenario_error(section, key, value):
    text = SEEDS[-1].replace(f"[{section}]\n", f"[{section}]\n{key} = {value}\n", 1)
    if f"[{section}]\n" not in SEEDS[-1]:
        text = SEEDS[-1] + f"\n[{section}]\n{key} = {value}\n"
    parses_or_scenario_error(text)


# ------------------------------------------------------------------ map grids

LAT = np.arange(30.0, 30.5001, 0.05)
LON = np.arange(124.0, 124.5001, 0.05)


@pytest.fixture(scope="module")
def grid_bytes(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_grid")
    values = np.random.default_rng(2).normal(0, 20, (LAT.size, LON.size))
    xr.Dataset({"z": (("lat", "lon"), values, {"units": "mGal"})},
               coords={"lat": ("lat", LAT, {"units": "degrees_north"}),
                       "lon": ("lon", LON, {"units": "degrees_east"})}).to_netcdf(d / "g.nc", engine="h5netcdf")
    rows = [f"{lo:.2f} {la:.2f} {values[i, j]:.3f}" for i, la in enumerate(LAT) for j, lo in enumerate(LON)]
    return (d / "g.nc").read_bytes(), "# units: mGal\nlon lat z\n" + "\n".join(rows) + "\n"


def loads_or_map_error(path):
    try:
        result = read_grid(path)
    except MapError as exc:
        assert str(path) in str(exc)
        return None
    assert isinstance(result, MapDatabase)
    assert np.all(np.isfinite(result.values_mgal)) and np.all(np.diff(result.lat_deg) > 0)
    return result


BYTE_EDITS = st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 255)), max_size=8)


# h5netcdf's half-built File objects of unreadable files complain when garbage-collected
# (after read_grid has already raised MapError): noise, not a failure of the property.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@FUZZ
@given(BYTE_EDITS, st.one_of(st.none(), st.integers(0, 10**7)))
def test_corrupted_netcdf_grids_load_or_raise_map_error(grid_bytes, tmp_path, edits, cut):
    data = bytearray(grid_bytes[0])
    for pos, byte in edits:
        data[pos % len(data)] = byte
    if cut is not None:
        data = data[: cut % len(data)]
    path = tmp_path / "g.nc"
    path.write_bytes(bytes(data))
    loads_or_map_error(path)


GRID_EDITS = st.lists(st.tuples(
    st.sampled_from(["value", "lat", "lon", "units", "swap_dims", "drop_lat", "rename"]),
    st.integers(0, 10**6),
    st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1e300, -5.0, 30.3, 124.25, 400.0, -200.0]),
    st.sampled_from(["mGal", "m/s^2", "gu", "", "furlongs", "MGAL", "um/s^2"])), min_size=1, max_size=4)


@FUZZ
@given(GRID_EDITS)
def test_semantically_broken_grids_load_or_raise_map_error(tmp_path, edits):
    lat, lon = LAT.copy(), LON.copy()
    values = np.random.default_rng(2).normal(0, 20, (LAT.size, LON.size))
    units, dims, lat_name = "mGal", ("lat", "lon"), "lat"
    for op, index, number, text in edits:
        if op == "value" and values.size:
            values.flat[index % values.size] = number
        elif op == "lat" and lat.size:
            lat[index % lat.size] = number
        elif op == "lon":
            lon[index % lon.size] = number
        elif op == "units":
            units = text
        elif op == "swap_dims":
            dims = dims[::-1]
        elif op == "rename":
            lat_name = "depth"
        elif op == "drop_lat" and lat.size:
            lat = lat[: index % lat.size]
            values = values[: lat.size]
    data = values if dims == ("lat", "lon") else values.T
    ds = xr.Dataset({"z": (tuple(lat_name if d == "lat" else d for d in dims), data, {"units": units})},
                    coords={lat_name: (lat_name, lat), "lon": ("lon", lon)})
    path = tmp_path / "g.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    loads_or_map_error(path)


@FUZZ
@given(LINE_OPS)
def test_mutated_ascii_grids_load_or_raise_map_error(grid_bytes, tmp_path, ops):
    path = tmp_path / "g.xyz"
    path.write_text("\n".join(mutate_lines(grid_bytes[1].splitlines(), ops)) + "\n")
    loads_or_map_error(path)


# ------------------------------------------------------------------ stream files

def small_stream():
    rng = np.random.default_rng(3)
    n, m = 400, 4
    return Stream(
        imu_t=np.arange(1, n + 1) / 100.0, imu_dtheta=rng.normal(0, 1e-4, (n, 3)), imu_dv=rng.normal(0, 0.1, (n, 3)),
        imu_rate_hz=100.0, log_t=np.arange(1.0, m + 1), log_v=rng.normal(0, 10, (m, 2)), log_model="enu",
        grav_t=np.arange(1.0, m + 1), grav_g=9.79 + rng.normal(0, 1e-4, m), depth_t=np.arange(0.0, m + 1),
        depth_h=rng.normal(-10, 0.1, m + 1),
        nav_init=NavInit(t0=0.0, lat=0.5358, lon=2.1677, h=-10.0, v_enu=np.array([14.1, 14.1, 0.0]),
                         q_bn=np.array([0.92, 0.0, 0.0, -0.38])),
        scenario_text='[scenario]\nname = "t"\nduration_s = 4.0\n', seeds={"run_seed": 1}, map_identity="abc")


@pytest.fixture(scope="module")
def stream_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz_stream") / "s.nc"
    write_stream(small_stream(), path)
    return path


VARIABLES = ["imu_t", "imu_dtheta", "imu_dv", "log_t", "log_v", "grav_t", "grav_g", "depth_t", "depth_h",
             "nav_init_t0", "nav_init_lat", "nav_init_v_enu", "nav_init_q_bn"]
ATTRIBUTES = ["imu_rate_hz", "log_model", "gravnav_kind", "seeds_json", "meta_json", "map_identity"]
STREAM_EDITS = st.lists(st.one_of(
    st.tuples(st.just("set"), st.sampled_from(VARIABLES), st.integers(0, 10**6),
              st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e308, 0.015, 2.0, 3.0])),
    st.tuples(st.just("delete"), st.sampled_from(VARIABLES + ["scenario_text"]), st.just(0), st.just(0.0)),
    st.tuples(st.just("attr"), st.sampled_from(ATTRIBUTES), st.integers(0, 5), st.sampled_from([0.0, -3.0, 1e9])),
    st.tuples(st.just("delattr"), st.sampled_from(ATTRIBUTES), st.just(0), st.just(0.0))), min_size=1, max_size=4)
ATTR_VALUES = ["", "{", "[1]", '{"a": 1}', "body", "solution"]


@FUZZ
@given(STREAM_EDITS)
def test_mutated_streams_load_or_raise_stream_error(stream_path, tmp_path, edits):
    path = tmp_path / "s.nc"
    path.write_bytes(stream_path.read_bytes())
    with h5py.File(path, "r+") as f:
        for op, name, index, value in edits:
            if op == "set" and name in f:
                data = f[name][...]
                if data.ndim == 0:
                    data = np.asarray(value)
                else:
                    data.flat[index % data.size] = value
                f[name][...] = data
            elif op == "delete" and name in f:
                del f[name]
            elif op == "attr":
                f.attrs[name] = value if index % 2 else ATTR_VALUES[index]
            elif op == "delattr" and name in f.attrs:
                del f.attrs[name]
    try:
        result = read_stream(path)
    except StreamError as exc:
        assert str(path) in str(exc)
        return
    assert isinstance(result, Stream)
    assert np.all(np.diff(result.imu_t) > 0) and np.all(np.isfinite(result.imu_dv))
