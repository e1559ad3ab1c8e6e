"""Grid I/O: exact NetCDF round trip, GMT-style files, units, axis order/direction, wrap, errors."""

import numpy as np
import pytest
import xarray as xr

from gravnav_fg.earth import MGAL
from gravnav_fg.errors import MapError
from gravnav_fg.gravity.io import read_grid, write_grid
from gravnav_fg.gravity.mapdb import MapDatabase

LAT = np.arange(30.0, 30.5 + 1e-9, 0.05)
LON = np.arange(124.0, 124.8 + 1e-9, 0.05)
VALUES = np.random.default_rng(0).normal(0.0, 20.0, (LAT.size, LON.size))


def gmt_file(tmp_path, name="g.nc", lat=LAT, lon=LON, values=VALUES, units="mGal",
             dims=("y", "x"), engine="h5netcdf", var="z"):
    """A grid laid out as GMT writes it: coordinates x, y and variable z."""
    lat_name, lon_name = ("lat", "lon") if dims[0] in ("lat", "lon") else ("y", "x")
    coords = {lat_name: ("lat" if lat_name == "lat" else "y", lat, {"units": "degrees_north"}),
              lon_name: ("lon" if lon_name == "lon" else "x", lon, {"units": "degrees_east"})}
    data = values if dims[0] in ("y", "lat") else values.T
    attrs = {} if units is None else {"units": units}
    ds = xr.Dataset({var: (dims, data, attrs)}, coords=coords)
    path = tmp_path / name
    ds.to_netcdf(path, engine=engine)
    return path


def test_netcdf_round_trip_is_exact(tmp_path):
    db = MapDatabase(LAT, LON, VALUES, {"note": "round trip", "spec": {"seed": 3}},
                     full_plane_half_width=3)
    path = write_grid(db, tmp_path / "map.nc")
    back = read_grid(path)
    np.testing.assert_array_equal(back.values_mgal, db.values_mgal)
    np.testing.assert_array_equal(back.lat_deg, db.lat_deg)
    np.testing.assert_array_equal(back.lon_deg, db.lon_deg)
    assert back.identity == db.identity
    assert back.metadata == db.metadata and back.full_plane_half_width == 3
    assert [p.name for p in tmp_path.iterdir()] == ["map.nc"]      # no temp file left


def test_write_is_atomic_on_failure(tmp_path):
    target = write_grid(MapDatabase(LAT, LON, VALUES), tmp_path / "map.nc")
    before = target.read_bytes()
    class Broken(MapDatabase):
        def to_dataarray(self):
            da = super().to_dataarray()
            da.attrs["bad"] = object()                              # not serializable
            return da
    with pytest.raises(Exception):
        write_grid(Broken(LAT, LON, VALUES + 1), target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["map.nc"]


@pytest.mark.parametrize("engine", ["h5netcdf", "scipy"])
def test_gmt_layouts_are_read(tmp_path, engine):
    """x/y or lon/lat, [lat, lon] or [lon, lat] order, netCDF-4 or netCDF-3 classic."""
    for k, dims in enumerate((("y", "x"), ("x", "y"), ("lat", "lon"), ("lon", "lat"))):
        path = gmt_file(tmp_path, f"g{k}.nc", dims=dims, engine=engine)
        db = read_grid(path)
        np.testing.assert_array_equal(db.values_mgal, VALUES)
        np.testing.assert_array_equal(db.lat_deg, LAT)


@pytest.mark.parametrize("units, factor", [("m/s^2", 1e5), ("m s-2", 1e5), ("um/s^2", 0.1),
                                           ("gu", 0.1), ("mgal", 1.0)])
def test_units_are_converted(tmp_path, units, factor):
    path = gmt_file(tmp_path, values=VALUES / factor, units=units)
    np.testing.assert_allclose(read_grid(path).values_mgal, VALUES, rtol=1e-12)


def test_wrong_or_missing_units_are_refused_with_file_and_variable(tmp_path):
    path = gmt_file(tmp_path, "anom.nc", units="meters", var="faa")
    with pytest.raises(MapError) as err:
        read_grid(path)
    assert "anom.nc" in str(err.value) and "faa" in str(err.value) and "meters" in str(err.value)
    path = gmt_file(tmp_path, "nounits.nc", units=None)
    with pytest.raises(MapError, match=r"nounits\.nc: z: no units"):
        read_grid(path)
    np.testing.assert_array_equal(read_grid(path, units="mGal").values_mgal, VALUES)


def test_reversed_axes_are_flipped(tmp_path):
    path = gmt_file(tmp_path, lat=LAT[::-1], lon=LON[::-1], values=VALUES[::-1, ::-1])
    db = read_grid(path)
    np.testing.assert_array_equal(db.lat_deg, LAT)
    np.testing.assert_array_equal(db.values_mgal, VALUES)


def test_0_360_longitudes(tmp_path):
    lon = np.arange(200.0, 201.0 + 1e-9, 0.25)
    values = VALUES[:, :lon.size]
    db = read_grid(gmt_file(tmp_path, "east.nc", lon=lon, values=values))
    np.testing.assert_allclose(db.lon_deg, lon - 360.0)
    np.testing.assert_array_equal(db.values_mgal, values)
    # a global 0..360 gridline grid: 360 duplicates 0; result is a regular -180..180 axis
    lon = np.arange(0.0, 360.0 + 1e-9, 30.0)
    values = np.tile(np.arange(lon.size, dtype=float), (3, 1))
    values[:, -1] = values[:, 0]
    db = read_grid(gmt_file(tmp_path, "global.nc", lat=LAT[:3], lon=lon, values=values))
    np.testing.assert_allclose(db.lon_deg, np.arange(-150.0, 180.0 + 1e-9, 30.0))
    np.testing.assert_array_equal(db.values_mgal[0], [7, 8, 9, 10, 11, 0, 1, 2, 3, 4, 5, 6])
    # across the antimeridian: kept as stored (178..182), and looked up at either longitude
    lon = np.arange(178.0, 182.01, 0.5)
    db = read_grid(gmt_file(tmp_path, "cross.nc", lon=lon, values=VALUES[:, :9]))
    np.testing.assert_array_equal(db.lon_deg, lon)
    np.testing.assert_array_equal(db.values_mgal, VALUES[:, :9])
    lat = np.deg2rad(LAT[1])
    (east, inside_e), (west, inside_w) = db.anomaly(lat, np.deg2rad(180.75)), db.anomaly(lat, np.deg2rad(-179.25))
    assert inside_e and inside_w and east == west
    assert east == pytest.approx(0.5 * (VALUES[1, 5] + VALUES[1, 6]) * MGAL, rel=1e-12)
    assert not db.anomaly(lat, np.deg2rad(-177.0))[1] and not db.anomaly(lat, np.deg2rad(177.0))[1]  # beyond


def test_corrupted_truncated_and_empty_files(tmp_path):
    bad = tmp_path / "garbage.nc"
    bad.write_bytes(b"this is not netcdf at all")
    with pytest.raises(MapError, match=r"garbage\.nc: file: not a NetCDF"):
        read_grid(bad)
    good = gmt_file(tmp_path, "cut.nc")
    good.write_bytes(good.read_bytes()[:600])
    with pytest.raises(MapError, match=r"cut\.nc: file: unreadable NetCDF"):
        read_grid(good)
    empty = tmp_path / "empty.nc"
    empty.write_bytes(b"")
    with pytest.raises(MapError, match=r"empty\.nc: file: empty file"):
        read_grid(empty)
    with pytest.raises(MapError, match=r"missing\.nc: file: cannot open"):
        read_grid(tmp_path / "missing.nc")


def test_holes_irregular_axes_and_variable_choice(tmp_path):
    holes = VALUES.copy()
    holes[2, 3] = holes[4, 5] = np.nan
    with pytest.raises(MapError, match=r"holes\.nc: z: 2 of .* NaN"):
        read_grid(gmt_file(tmp_path, "holes.nc", values=holes))
    lat = LAT.copy()
    lat[4] += 0.02
    with pytest.raises(MapError, match=r"irregular\.nc: lat: irregular axis"):
        read_grid(gmt_file(tmp_path, "irregular.nc", lat=lat))
    lon = LON.copy()
    lon[-1] = np.inf
    with pytest.raises(MapError, match=r"inf_lon\.nc: lon: 1 non-finite coordinates"):
        read_grid(gmt_file(tmp_path, "inf_lon.nc", lon=lon))
    path = tmp_path / "two.nc"
    xr.Dataset({"a": (("lat", "lon"), VALUES, {"units": "mGal"}),
                "b": (("lat", "lon"), VALUES + 1, {"units": "mGal"})},
               coords={"lat": LAT, "lon": LON}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(MapError, match=r"two\.nc: variable: cannot choose"):
        read_grid(path)
    np.testing.assert_array_equal(read_grid(path, variable="b").values_mgal, VALUES + 1)
    with pytest.raises(MapError, match=r"two\.nc: c: no such variable"):
        read_grid(path, variable="c")
    path = tmp_path / "empty_grid.nc"
    xr.Dataset({"z": (("lat", "lon"), np.zeros((0, 4)), {"units": "mGal"})},
               coords={"lat": np.zeros(0), "lon": LON[:4]}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(MapError, match=r"empty_grid\.nc: z: empty grid"):
        read_grid(path)


def ascii_text(sep=" ", order=None):
    lo, la = np.meshgrid(LON, LAT)
    rows = np.column_stack([lo.ravel(), la.ravel(), VALUES.ravel()])
    if order is not None:
        rows = rows[order]
    return "\n".join(sep.join(repr(float(v)) for v in row) for row in rows) + "\n"


@pytest.mark.parametrize("sep", [" ", ",", "\t"])
def test_ascii_grids(tmp_path, sep):
    order = np.random.default_rng(1).permutation(VALUES.size)     # any row order
    path = tmp_path / "grid.xyz"
    path.write_text("# units: mGal\nlon lat anomaly\n" + ascii_text(sep, order))
    db = read_grid(path)
    np.testing.assert_array_equal(db.values_mgal, VALUES)
    np.testing.assert_array_equal(db.lon_deg, LON)


def test_ascii_errors(tmp_path):
    path = tmp_path / "plain.txt"
    path.write_text(ascii_text())
    with pytest.raises(MapError, match=r"plain\.txt: units: ASCII grids carry no units"):
        read_grid(path)
    assert read_grid(path, units="gu").values_mgal[0, 0] == pytest.approx(VALUES[0, 0] * 0.1)
    lines = ascii_text().splitlines()
    path.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(MapError, match=r"plain\.txt: lon/lat: not a complete regular grid"):
        read_grid(path, units="mGal")
    path.write_text("\n".join(lines[:3] + ["124.0 30.0 abc"]) + "\n")
    with pytest.raises(MapError, match=r"plain\.txt: line 4: not numeric"):
        read_grid(path, units="mGal")
    path.write_text("# only a comment\n")
    with pytest.raises(MapError, match=r"plain\.txt: file: empty grid"):
        read_grid(path, units="mGal")


def test_shipped_map_is_the_map_the_paper_scenarios_build():
    from pathlib import Path

    from gravnav_fg.scenario import load_scenario
    from gravnav_fg.simulation import build_field_and_map

    root = Path(__file__).resolve().parents[2]
    path = root / "data" / "maps" / "paper_region_synthetic_0.05deg.nc"
    assert path.stat().st_size < 1_000_000
    db = read_grid(path)
    assert db.identity in (root / "data" / "maps" / "README.md").read_text()
    for name in ("paper-nav-grade", "paper-as-printed"):
        built = build_field_and_map(load_scenario(root / "data" / "scenarios" / f"{name}.toml"))[1]
        assert built.identity == db.identity, name
    assert db.values_mgal.shape == (65, 73) and db.resolution_deg == pytest.approx((0.05, 0.05))
    assert db.contains(np.deg2rad(30.7), np.deg2rad(124.2))
