"""CF metadata of every file the project writes: units and long names that xarray's default
decoding shows without changing a value, CF axes on map grids, Conventions/source/history."""

import re
import sys

import h5py
import numpy as np
import pytest
import xarray as xr

from _paper import paper_scenario
from gravnav_fg import cf
from gravnav_fg.estimators import run_estimator
from gravnav_fg.gravity.io import write_grid
from gravnav_fg.metrics import NEES_GROUPS
from gravnav_fg.provenance import code_version
from gravnav_fg.simulation import simulate
from gravnav_fg.solution import BIAS_FIELDS, INNOVATION_FIELDS, TRACK_FIELDS, solution_to_dataset, write_solution
from gravnav_fg.stream import (STREAM_VARIABLES, TRUTH_BIAS_VARIABLES, TRUTH_VARIABLES, _stream_dataset,
                               write_dataset_atomic, write_stream)

#: The command line the files of the fixture are written under (a quoted argument included).
ARGV = ["gravnav", "run", "ekf", "my stream.nc", "--out", "sol.nc"]
COMMAND = "gravnav run ekf 'my stream.nc' --out sol.nc"
ISO_UTC = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ")
#: Attributes that would make default decoding change the numbers.
VALUE_CHANGING = ("_FillValue", "missing_value", "scale_factor", "add_offset", "calendar")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """(builder dataset, file) of a stream, an EKF solution and a map grid, written under ARGV."""
    d = tmp_path_factory.mktemp("cf")
    stream, map_db = simulate(paper_scenario(60.0), 1)
    solution = run_estimator("ekf", stream, map_db)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "argv", ARGV)
        write_stream(stream, d / "stream.nc")
        write_solution(solution, d / "solution.nc")
        write_grid(map_db, d / "map.nc")
    return {"stream": (_stream_dataset(stream), d / "stream.nc"),
            "solution": (solution_to_dataset(solution), d / "solution.nc"),
            "map": (map_db.to_dataarray().to_dataset(), d / "map.nc")}


def opened(path):
    """The file as xarray users open it: default CF decoding."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


@pytest.mark.parametrize("kind", ["stream", "solution", "map"])
def test_every_variable_has_units_and_a_long_name(written, kind):
    ds = opened(written[kind][1])
    for name, var in ds.variables.items():
        assert var.attrs.get("long_name"), (kind, name)
        if var.dtype.kind in "fiu":
            # an array whose columns have different units names each column's in a comment
            assert var.attrs.get("units") or var.attrs.get("comment", "").startswith("columns "), (kind, name)
        else:
            assert "units" not in var.attrs, (kind, name)  # text has no units


def test_units_are_what_the_arrays_hold(written):
    units = {name: var.attrs.get("units")
             for _, path in written.values() for name, var in opened(path).variables.items()}
    expected = {"imu_t": "s", "imu_dtheta": "rad", "imu_dv": "m s-1", "log_v": "m s-1", "grav_g": "m s-2",
                "depth_h": "m", "nav_init_lat": "rad", "truth_lon": "rad", "truth_h": "m", "truth_v_enu": "m s-1",
                "truth_q_bn": "1", "filtered_t": "s", "filtered_lat": "rad", "filtered_att_cov_rad2": "rad2",
                "filtered_vel_cov_m2_s2": "m2 s-2", "filtered_pos_cov_m2": "m2", "innov_gravity_z": "m s-2",
                "innov_gravity_s": "m2 s-4", "innov_log_z": "m s-1", "innov_log_s": "m2 s-2",
                "innov_log_accepted": "1", "update_latency_s": "s", "z": "mGal", "lat": "degrees_north",
                "lon": "degrees_east", "filtered_extra_sigma_state": None}
    assert {name: units[name] for name in expected} == expected


def test_standard_names_only_where_cf_has_them(written):
    grid = opened(written["map"][1])
    assert (grid["lat"].attrs["standard_name"], grid["lat"].attrs["units"]) == ("latitude", "degrees_north")
    assert (grid["lon"].attrs["standard_name"], grid["lon"].attrs["units"]) == ("longitude", "degrees_east")
    assert grid["lat"].attrs["axis"] == "Y" and grid["lon"].attrs["axis"] == "X"
    names = {}
    for kind in ("stream", "solution"):
        for name, var in opened(written[kind][1]).variables.items():
            if "standard_name" in var.attrs:
                names[name] = (var.attrs["standard_name"], var.attrs["units"])
    # radian latitudes and longitudes get none: CF's latitude/longitude require degrees
    assert names == {n: ("height_above_reference_ellipsoid", "m") for n in ("nav_init_h", "truth_h", "filtered_h")}


@pytest.mark.parametrize("kind", ["stream", "solution", "map"])
def test_global_attributes(written, kind):
    attrs = opened(written[kind][1]).attrs
    assert attrs["Conventions"].startswith("CF-")
    assert attrs["source"] == f"gravnav_fg {code_version()}"
    if kind == "stream":  # deterministic: no time stamp, no command line
        assert "gravnav" in attrs["history"] and COMMAND not in attrs["history"]
        assert not ISO_UTC.search(attrs["history"])
    else:
        assert re.fullmatch(rf"{ISO_UTC.pattern}: {re.escape(COMMAND)}", attrs["history"]), attrs["history"]


@pytest.mark.parametrize("kind", ["stream", "solution", "map"])
def test_default_decoding_reads_the_written_values(written, kind):
    built, path = written[kind]
    ds = opened(path)
    assert set(ds.variables) == set(built.variables)
    for name, var in built.variables.items():
        back = ds[name].values
        if var.dtype.kind == "O":
            assert back.item() == var.values.item(), name
        else:  # times stay float seconds (no timedelta decoding), nothing masked or scaled
            assert back.dtype == var.dtype and np.array_equal(back, var.values, equal_nan=True), name
    with h5py.File(path, "r") as f:
        for name in built.variables:
            attrs = f[name].attrs
            assert not [a for a in VALUE_CHANGING if a in attrs], name
            assert "since" not in str(attrs.get("units", "")), name


def test_stream_bytes_do_not_depend_on_the_command_line(written, tmp_path, monkeypatch):
    built, path = written["stream"]
    monkeypatch.setattr(sys, "argv", ["gravnav", "compare", "paper.toml", "--runs", "8"])
    write_dataset_atomic(built, tmp_path / "again.nc")
    assert (tmp_path / "again.nc").read_bytes() == path.read_bytes()


def test_any_written_dataset_gets_the_global_attributes(tmp_path, monkeypatch):
    """E.g. the comparison harness' result files, whose datasets carry no CF attributes."""
    monkeypatch.setattr(sys, "argv", ARGV)
    ds = xr.Dataset({"nees": (("epoch",), np.arange(3.0))}, attrs={"gravnav_kind": "compare-result"})
    write_dataset_atomic(ds, tmp_path / "r.nc")
    attrs = opened(tmp_path / "r.nc").attrs
    assert attrs["Conventions"] == cf.CONVENTIONS and attrs["gravnav_kind"] == "compare-result"
    assert attrs["history"].endswith(f": {COMMAND}")
    assert ds.attrs == {"gravnav_kind": "compare-result"}  # the caller's dataset is not changed


def test_the_table_covers_every_variable_the_writers_make():
    tracks = ("free", "filtered", "causal", "smoothed", "lagged")
    names = [*STREAM_VARIABLES, *TRUTH_VARIABLES, *TRUTH_BIAS_VARIABLES, "update_latency_s", "lat", "lon", "z"]
    names += [f"{track}_{key}" for track in tracks for key in (*TRACK_FIELDS, *BIAS_FIELDS, "extra_sigma_state")]
    names += [f"nees_{g.name}" for g in NEES_GROUPS]
    names += [f"innov_{kind}_{key}" for kind in ("gravity", "log") for key in INNOVATION_FIELDS]
    for name in names:
        attrs = cf.cf_attributes(name)
        assert attrs.get("long_name") and "{" not in attrs["long_name"], name
        assert attrs.get("units") or "comment" in attrs or name == "scenario_text", name
    assert cf.cf_attributes("lagged_h")["long_name"] == "geodetic height (lagged)"
    assert cf.cf_attributes("not_a_variable") == {}
