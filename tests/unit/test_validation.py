"""Input validation from the user's side (issue 7, item 1).

Every refusal is the documented InputError subclass, names the file and the key or variable,
and from the command line exits with status 2 and one line on stderr, without a traceback.
"""

import ast
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr

from gravnav_fg import cli
from gravnav_fg.errors import MapError, ScenarioError
from gravnav_fg.gravity.io import read_grid, write_grid
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.stream import write_stream

from _paper import paper_text

ROOT = Path(__file__).resolve().parents[2]
SHORT = paper_text(60.0)


def scenario_text(extra="", replace=None):
    text = SHORT if replace is None else SHORT.replace(*replace)
    return text + "\n" + extra


def refused(text, key, *words, source="bad.toml"):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, source)
    assert err.value.key == key, str(err.value)
    message = str(err.value)
    assert source in message and key in message
    for w in words:
        assert w in message, message
    return message


def run_cli(argv, capsys):
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "Traceback" not in captured.out
    return status, captured.err


# ------------------------------------------------------------------ scenario files

@pytest.mark.parametrize("replace,key,words", [
    (("[imu.gyro]\n", "[imu.gyro]\nbais_deg_h = 0.1\n"), "imu.gyro.bais_deg_h", ("unknown key", "bias_deg_h")),
    (("white_mgal = 5.0", 'white_mgal = "five"'), "gravimeter.white_mgal", ("expected a number", "'five'")),
    (("white_mgal = 5.0", "white_mgal = [5.0]"), "gravimeter.white_mgal", ("expected a number",)),
    (("seed = 7", "seed = 7.5"), "map.seed", ("expected an integer", "7.5")),
    (("white_mgal = 5.0", "white_mgal = -5.0"), "gravimeter.white_mgal", ("-5.0", ">= 0")),
    (("white_m_s = 0.8", "white_m_s = nan"), "log.white_m_s", ("finite",)),
    (("[[segment]]\nkind = \"cruise\"\nduration_s = 18000.0", "[[segment]]\nkind = \"cruise\"\nduration_s = 0.0"),
     "segment[0].duration_s", ("> 0",)),
    (("duration_s = 60.0\n", "duration_s = 0.0\n"), "scenario.duration_s", ("positive",)),
    (('kind = "cruise"', "kind = [1]"), "segment[0].kind", ("[1]",)),
    (("lat_deg = 30.7", "lat_deg = 95.0"), "initial.lat_deg", ("95.0", "<= 89")),
])
def test_bad_scenario_values_are_refused_naming_the_key(replace, key, words):
    refused(scenario_text(replace=replace), key, *words)


@pytest.mark.parametrize("replace,key,expected", [
    (("bias_deg_h = 0.01", "bias_deg_s = 0.01"), "imu.gyro.bias_deg_s", "bias_deg_h"),
    (("white_m_s = 0.8", "white_knots = 1.5"), "log.white_knots", "white_m_s"),
    (("markov_tau_s = 3600.0", "markov_tau_min = 60.0"), "imu.gyro.markov_tau_min", "markov_tau_s"),
    (("white_mgal = 5.0", "white_gu = 50.0"), "gravimeter.white_gu", "white_mgal"),
    (("[[segment]]\nkind = \"cruise\"\nduration_s = 18000.0", "[[segment]]\nkind = \"cruise\"\nduration_min = 1.0"),
     "segment[0].duration_min", "duration_s"),
    (("duration_s = 60.0\n", "duration_h = 1.0\n"), "scenario.duration_h", "duration_s"),
])
def test_unknown_unit_suffix_names_the_expected_spelling(replace, key, expected):
    refused(scenario_text(replace=replace), key, "unit suffix", expected)


@pytest.mark.parametrize("faults,key,words", [
    ("[[faults.log_dropout]]\nstart_s = 70.0\nduration_s = 5.0\n", "faults.log_dropout[0].start_s", ("70.0", "60.0")),
    ("[[faults.log_dropout]]\nstart_s = 50.0\nduration_s = 20.0\n", "faults.log_dropout[0].duration_s", ("70.0",)),
    ("[[faults.gravimeter_dropout]]\nstart_s = 10.0\nduration_s = 0.0\n", "faults.gravimeter_dropout[0].duration_s",
     ("> 0",)),
    ("[[faults.gravimeter_dropout]]\nstart_s = -1.0\nduration_s = 5.0\n", "faults.gravimeter_dropout[0].start_s",
     (">= 0",)),
    ("[[faults.imu_gap]]\nstart_s = 40.0\nduration_s = 20.0\n", "faults.imu_gap[0].duration_s", ("before",)),
    ("[[faults.imu_gap]]\nstart_s = 40.0\n", "faults.imu_gap[0].duration_s", ("missing",)),
    ("[[faults.gravimeter_outlier]]\nstart_s = 0.0\nduration_s = 10.0\nmagnitude_mgal = 50.0\n",
     "faults.gravimeter_outlier[0]", ("exactly one of rate_hz or count",)),
    ("[[faults.gravimeter_outlier]]\nstart_s = 0.0\nduration_s = 10.0\nmagnitude_mgal = 50.0\nrate_hz = 1.0\ncount = 3\n",
     "faults.gravimeter_outlier[0]", ("exactly one",)),
    ("[[faults.gravimeter_outlier]]\nstart_s = 0.0\nduration_s = 10.0\nmagnitude_mgal = 50.0\ncount = 0\n",
     "faults.gravimeter_outlier[0].count", (">= 1",)),
    ("[[faults.gravimeter_outlier]]\nstart_s = 0.0\nduration_s = 10.0\nmagnitude_mgal = 50.0\ncount = 2.5\n",
     "faults.gravimeter_outlier[0].count", ("integer",)),
    ("[[faults.gravimeter_outlier]]\nstart_s = 0.0\nduration_s = 10.0\nmagnitude_mgal = -5.0\ncount = 2\n",
     "faults.gravimeter_outlier[0].magnitude_mgal", ("> 0",)),
    ("[[faults.gravimeter_step]]\nstart_s = 10.0\nmagnitude_mgal = 0.0\n", "faults.gravimeter_step[0].magnitude_mgal",
     ("non-zero",)),
    ("[[faults.gravimeter_step]]\nstart_s = 60.0\nmagnitude_mgal = 3.0\n", "faults.gravimeter_step[0].start_s",
     ("before",)),
    ("[faults.log_dropout]\nstart_s = 1.0\nduration_s = 5.0\n", "faults.log_dropout", ("[[faults.log_dropout]]",)),
    ("[[faults.dvl_dropout]]\nstart_s = 1.0\nduration_s = 5.0\n", "faults.dvl_dropout", ("unknown key",)),
    ("[faults.sea_current]\neast_knots = 1.0\n", "faults.sea_current.east_knots", ("east_m_s",)),
    ("[faults.map_crop]\nlat_min_deg = 31.0\nlat_max_deg = 30.0\n", "faults.map_crop.lat_max_deg", ("lat_min_deg",)),
])
def test_bad_faults_are_refused_naming_the_key(faults, key, words):
    refused(scenario_text(faults), key, *words)


def test_a_valid_faults_section_parses():
    s = parse_scenario(scenario_text(
        "[[faults.log_dropout]]\nstart_s = 10.0\nduration_s = 5.0\n"
        "[[faults.log_dropout]]\nstart_s = 30.0\nduration_s = 30.0\n"
        "[[faults.gravimeter_outlier]]\nstart_s = 0.0\nduration_s = 10.0\nmagnitude_mgal = 50.0\ncount = 3\n"
        "[faults.sea_current]\neast_m_s = 0.5\n[faults.map_crop]\nlon_max_deg = 125.0\n"), "ok.toml")
    assert [w.start_s for w in s.faults.log_dropout] == [10.0, 30.0]
    assert s.faults.gravimeter_outlier[0].count == 3 and s.faults.gravimeter_outlier[0].rate_hz is None
    assert s.faults.sea_current.east_m_s == 0.5 and s.faults.sea_current.north_m_s == 0.0
    assert s.faults.map_crop.lon_max_deg == 125.0 and s.faults.map_crop.lat_min_deg is None
    assert s.faults.any and not parse_scenario(SHORT, "ok.toml").faults.any


def test_boolean_estimator_options_are_typed():
    from gravnav_fg.ekf.filter import ekf_config_from_scenario

    ok = parse_scenario(scenario_text("[estimator.ekf]\nuse_gravity = false\n"), "ok.toml")
    assert ekf_config_from_scenario(ok).use_gravity is False
    bad = parse_scenario(scenario_text("[estimator.ekf]\nuse_gravity = 0\n"), "bad.toml")
    with pytest.raises(ScenarioError) as err:
        ekf_config_from_scenario(bad)
    assert err.value.key == "estimator.ekf.use_gravity" and "true or false" in str(err.value)


@pytest.fixture(scope="module")
def small_grids(tmp_path_factory):
    """Two grid files: one far from the paper's start (30.7 N 124.2 E), one covering it."""
    d = tmp_path_factory.mktemp("grids")
    rng = np.random.default_rng(0)
    far_lat, far_lon = np.arange(10.0, 11.0001, 0.05), np.arange(100.0, 101.0001, 0.05)
    write_grid(MapDatabase(far_lat, far_lon, rng.normal(0, 20, (far_lat.size, far_lon.size))), d / "far.nc")
    lat, lon = np.arange(30.5, 30.9001, 0.01), np.arange(124.0, 124.4001, 0.01)
    write_grid(MapDatabase(lat, lon, rng.normal(0, 20, (lat.size, lon.size))), d / "near.nc")
    return d


def test_start_outside_a_map_file_is_refused(small_grids):
    text = scenario_text(replace=("[map]\n", f'[map]\npath = "{small_grids / "far.nc"}"\n'))
    s = parse_scenario(text, str(small_grids / "s.toml"))
    with pytest.raises(ScenarioError) as err:
        build_field_and_map(s)
    msg = str(err.value)
    assert err.value.key == "map.path" and "initial position" in msg and "30.7000 N" in msg
    assert "lat 10.0000..11.0000" in msg and "s.toml" in msg


def test_track_leaving_a_true_field_file_is_refused(small_grids):
    # 60 s at 20 m/s stays inside the small field; 3000 s heads out of it (0.4 deg box).
    base = (SHORT.replace('kind = "synthetic"          # the paper', f'kind = "grid"\npath = "{small_grids / "near.nc"}"\n#')
            .replace("seed = 20110101\n", "").replace("std_mgal = 20.0\n", "")
            .replace("spectral_slope = 4.0", "").replace("corner_wavelength_km = 50.0", "")
            .replace("cutoff_wavelength_km = 5.0", "").replace("resolution_deg = 0.005\n", "")
            .replace("margin_deg = 0.5\n", ""))
    field, _ = build_field_and_map(parse_scenario(base, "ok.toml"))
    assert np.isfinite(field(np.deg2rad(30.7), np.deg2rad(124.2)))
    long = parse_scenario(base.replace("duration_s = 60.0", "duration_s = 3000.0").replace(
        'kind = "cruise"\nduration_s = 18000.0', 'kind = "cruise"\nduration_s = 3000.0'), "long.toml")
    with pytest.raises(ScenarioError) as err:
        build_field_and_map(long)
    assert err.value.key == "field.path" and "true track at t =" in str(err.value)


# ------------------------------------------------------------------ map grids

LAT = np.arange(30.0, 30.5001, 0.05)
LON = np.arange(124.0, 124.8001, 0.05)


def grid_file(path, lat=LAT, lon=LON, values=None, units="mGal"):
    values = np.random.default_rng(1).normal(0, 20, (len(lat), len(lon))) if values is None else values
    attrs = {} if units is None else {"units": units}
    xr.Dataset({"z": (("lat", "lon"), values, attrs)},
               coords={"lat": ("lat", lat, {"units": "degrees_north"}),
                       "lon": ("lon", lon, {"units": "degrees_east"})}).to_netcdf(path, engine="h5netcdf")
    return path


def _holes():
    v = np.random.default_rng(1).normal(0, 20, (LAT.size, LON.size))
    v[3:5, 2] = np.nan
    return v


@pytest.mark.parametrize("kwargs,key,words", [
    ({"values": _holes()}, "z", ("2 of", "NaN")),
    ({"units": "furlongs"}, "z", ("'furlongs'", "mGal")),
    ({"units": None}, "z", ("no units",)),
    ({"lat": np.r_[30.0, 30.05, 30.12, np.arange(30.15, 30.5001, 0.05)]}, "lat", ("irregular",)),
    ({"lon": np.array([]), "values": np.zeros((LAT.size, 0))}, "z", ("empty",)),
])
def test_bad_grids_are_refused_naming_the_variable(tmp_path, capsys, kwargs, key, words):
    path = grid_file(tmp_path / "g.nc", **kwargs)
    with pytest.raises(MapError) as err:
        read_grid(path)
    assert err.value.key == key and str(path) in str(err.value)
    for w in words:
        assert w in str(err.value)
    status, stderr = run_cli(["map", "inspect", path], capsys)
    assert status == 2 and str(path) in stderr and key in stderr


def test_descending_and_0_360_grids_are_normalized_not_refused(tmp_path):
    values = np.arange(LAT.size * LON.size, dtype=float).reshape(LAT.size, LON.size)
    ref = read_grid(grid_file(tmp_path / "ref.nc", values=values))
    flipped = read_grid(grid_file(tmp_path / "desc.nc", lat=LAT[::-1], lon=LON[::-1], values=values[::-1, ::-1]))
    assert ref.identity == flipped.identity
    wrapped = read_grid(grid_file(tmp_path / "wrap.nc", lon=np.arange(0.0, 360.0, 10.0),
                                  values=np.tile(np.arange(36.0), (LAT.size, 1))))
    assert wrapped.lon_deg[0] == -170.0 and wrapped.lon_deg[-1] == 180.0  # 190..350 E -> -170..-10
    assert wrapped.values_mgal[0, 0] == 19.0 and wrapped.values_mgal[0, -1] == 18.0
    cross = read_grid(grid_file(tmp_path / "cross.nc", lon=np.arange(170.0, 190.0001, 0.5),   # across 180 E
                                values=np.tile(np.arange(41.0), (LAT.size, 1))))
    assert cross.lon_deg[0] == 170.0 and cross.lon_deg[-1] == 190.0 and cross.values_mgal[0, -1] == 40.0


def test_empty_and_corrupt_grid_files(tmp_path, capsys):
    empty = tmp_path / "empty.nc"
    empty.write_bytes(b"")
    corrupt = tmp_path / "corrupt.nc"
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(200))
    for path in (empty, corrupt):
        with pytest.raises(MapError) as err:
            read_grid(path)
        assert err.value.key == "file" and str(path) in str(err.value)
        status, stderr = run_cli(["map", "inspect", path], capsys)
        assert status == 2 and stderr.startswith("gravnav: error: ") and stderr.count("\n") == 1


# ------------------------------------------------------------------ stream files and the CLI

@pytest.fixture(scope="module")
def stream_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("streams")
    scenario = parse_scenario(SHORT, "short.toml")
    stream, _ = simulate(scenario, seed=1)
    write_stream(stream, d / "good.nc")
    gap, _ = simulate(parse_scenario(SHORT + "\n[[faults.imu_gap]]\nstart_s = 20.0\nduration_s = 5.0\n", "gap.toml"),
                      seed=1)
    write_stream(gap, d / "gap.nc")
    return d


def edited(src, out, edit):
    out.write_bytes(src.read_bytes())
    with h5py.File(out, "r+") as f:
        edit(f)
    return out


def _set(name, index, value):
    def edit(f):
        data = f[name][...]
        data[index] = value
        f[name][...] = data
    return edit


def _delete(name):
    def edit(f):
        del f[name]
    return edit


@pytest.mark.parametrize("edit,variable,words", [
    (_delete("grav_g"), "grav_g", ("missing",)),
    (_set("imu_dv", (100, 1), np.nan), "imu_dv", ("nan", "index (100, 1)", "imu_t")),
    (_set("log_v", (3, 0), np.inf), "log_v", ("inf",)),
    (_set("log_t", 5, 2.0), "log_t", ("backwards", "index 5")),
    (_set("grav_t", 7, 7.0), "grav_t", ("duplicated", "7.0")),
    (_set("imu_t", 500, 5.0005), "imu_t", ("not a whole multiple", "index 500")),
])
def test_bad_streams_exit_2_naming_file_and_variable(stream_file, tmp_path, capsys, edit, variable, words):
    bad = edited(stream_file / "good.nc", tmp_path / "bad.nc", edit)
    status, stderr = run_cli(["run", bad, "--estimator", "ekf", "--quiet", "--out", tmp_path / "sol.nc"], capsys)
    assert status == 2
    assert str(bad) in stderr and variable in stderr, stderr
    for w in words:
        assert w in stderr, stderr
    assert not (tmp_path / "sol.nc").exists()


def test_truncated_stream_exits_2(stream_file, tmp_path, capsys):
    bad = tmp_path / "cut.nc"
    data = (stream_file / "good.nc").read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    status, stderr = run_cli(["run", bad, "--estimator", "ekf", "--quiet", "--out", tmp_path / "sol.nc"], capsys)
    assert status == 2 and str(bad) in stderr and "truncated or corrupt" in stderr


def test_a_stream_with_an_imu_gap_runs(stream_file, tmp_path, capsys):
    status, _ = run_cli(["run", stream_file / "gap.nc", "--estimator", "ekf", "--quiet", "--out", tmp_path / "sol.nc"],
                        capsys)
    assert status == 0 and (tmp_path / "sol.nc").exists()


def test_bad_scenario_exits_2_from_simulate(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario_text(replace=("bias_deg_h = 0.01", "bias_deg_s = 0.01")))
    status, stderr = run_cli(["simulate", bad, "--seed", "1", "--quiet", "--out", tmp_path / "s.nc"], capsys)
    assert status == 2 and str(bad) in stderr and "imu.gyro.bias_deg_s" in stderr and "bias_deg_h" in stderr
    assert not (tmp_path / "s.nc").exists()


# ------------------------------------------------------------------ no pickle, no eval

FORBIDDEN_MODULES = {"pickle", "cPickle", "dill", "shelve", "marshal", "joblib", "cloudpickle"}
FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__"}


def test_the_package_never_unpickles_or_evaluates_user_text():
    offenders = []
    for path in sorted((ROOT / "gravnav_fg").rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [(node.module or "").split(".")[0]]
            elif isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                # the builtins (eval(...), builtins.eval(...)), not methods of that name (re.compile)
                builtin = isinstance(f, ast.Name) or (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                                                      and f.value.id == "builtins")
                if (builtin and name in FORBIDDEN_CALLS) or (name == "load" and any(
                        k.arg == "allow_pickle" for k in node.keywords)):
                    offenders.append(f"{path.name}:{node.lineno} calls {name}")
                names = []
            else:
                continue
            offenders += [f"{path.name}:{node.lineno} imports {n}" for n in names if n in FORBIDDEN_MODULES]
    assert len(list((ROOT / "gravnav_fg").rglob("*.py"))) > 20
    assert not offenders, offenders
