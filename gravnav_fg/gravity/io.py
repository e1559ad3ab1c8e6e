"""Reading and writing gridded gravity-anomaly maps (NetCDF/GMT grids and lon/lat/value ASCII).

Published marine gravity grids (satellite altimetry) come as COARDS/CF NetCDF as written by
GMT: two coordinate variables (``lon``/``lat``, ``x``/``y`` or ``longitude``/``latitude``) and
one 2-D data variable (usually ``z``) with a ``units`` attribute. :func:`read_grid` reads those
(netCDF-4/HDF5 through h5netcdf, netCDF-3 classic through scipy) and plain ASCII tables, and
normalizes them to a :class:`~gravnav_fg.gravity.mapdb.MapDatabase` in mGal with ascending
axes and longitudes in [-180, 180] (above 180 only east of the antimeridian in a grid that
crosses it). What it does with each oddity:

- units: ``mGal`` kept; ``m/s^2`` (x 1e5) and ``um/s^2`` or gravity units ``gu`` (x 0.1)
  converted; missing or unknown units refused unless ``units=`` is given (it overrides the file);
- dimension order [lon, lat] (or [x, y]): transposed;
- descending axes: flipped;
- longitudes above 180 (0..360 grids): mapped to -180..180 and re-sorted (a duplicated
  meridian, 0 and 360, keeps its first column), except in a grid across the antimeridian
  (e.g. 179..181), which keeps its longitudes above 180 (lookups take a query longitude
  modulo 360 into the grid's range);
- irregular axes, NaN/fill holes (the count is reported: fill or crop the grid first, e.g. with
  ``gmt grdfill``), empty grids, the old GMT 1-D format, corrupted or unreadable files: refused.

Every refusal is a :class:`~gravnav_fg.errors.MapError` naming the file, the variable or key,
and the offending value.
"""

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from gravnav_fg.cf import global_attributes, with_cf_attributes
from gravnav_fg.errors import MapError
from gravnav_fg.gravity.mapdb import MapDatabase

#: Factors to mGal for accepted unit spellings (lower case, spaces removed, u for micro).
UNIT_FACTORS = {
    "mgal": 1.0, "milligal": 1.0, "milligals": 1.0,
    "m/s^2": 1e5, "m/s2": 1e5, "ms-2": 1e5, "ms^-2": 1e5, "m.s-2": 1e5, "m.s^-2": 1e5,
    "um/s^2": 0.1, "um/s2": 0.1, "ums-2": 0.1, "um.s-2": 0.1, "ums^-2": 0.1,
    "gu": 0.1, "g.u.": 0.1,
}
NETCDF_SUFFIXES = {".nc", ".nc4", ".grd", ".cdf", ".netcdf"}
_LAT_NAMES = {"lat", "latitude", "y", "nav_lat"}
_LON_NAMES = {"lon", "longitude", "x", "nav_lon"}


def units_factor(units, source, key):
    """Factor converting values in ``units`` to mGal; MapError for unknown or missing units."""
    text = "" if units is None else str(units).strip()
    norm = text.lower().replace(" ", "").replace("**", "^").replace("µ", "u").replace("μ", "u")
    if not norm:
        raise MapError(source, key, "no units attribute; pass units='mGal' (or 'm/s^2', 'gu') "
                                    "if you know them")
    if norm not in UNIT_FACTORS:
        raise MapError(source, key, f"unknown units {text!r}; expected mGal, m/s^2, um/s^2 or gu "
                                    "(or pass units=... to override)")
    return UNIT_FACTORS[norm]


def read_grid(path, variable=None, units=None, full_plane_half_width=2):
    """Read a gridded anomaly map (NetCDF/GMT or lon/lat/value ASCII) as a MapDatabase.

    Parameters
    ----------
    path : str or path-like
        NetCDF (detected by its signature, or by a .nc/.grd/... suffix) or ASCII: one
        ``lon lat value`` row per node (whitespace or comma separated; ``#`` comments; an optional
        header line; a ``# units: mGal`` comment gives the units).
    variable : str, optional
        NetCDF data variable; default ``z`` or the only 2-D variable.
    units : str, optional
        Units of the values, overriding the file's attribute (required when it has none).
    full_plane_half_width : int
        Passed to :class:`MapDatabase` unless the file was written by :func:`write_grid`.

    Returns
    -------
    MapDatabase
        In mGal, ascending axes, longitudes in [-180, 180]; ``metadata`` records the origin.

    Raises
    ------
    MapError
        For each refusal listed in the module docstring.
    """
    path = Path(path)
    source = str(path)
    try:
        head = path.open("rb").read(8)
    except OSError as exc:
        raise MapError(source, "file", f"cannot open: {exc.strerror or exc}") from exc
    if not head:
        raise MapError(source, "file", "empty file")
    if head.startswith(b"CDF") or head.startswith(b"\x89HDF"):
        return _read_netcdf(path, head, variable, units, full_plane_half_width)
    if path.suffix.lower() in NETCDF_SUFFIXES:
        raise MapError(source, "file", f"not a NetCDF file (starts with {head!r}): corrupted "
                                       "or wrong format")
    return _read_ascii(path, units, full_plane_half_width)


def _read_netcdf(path, head, variable, units, full_plane_half_width):
    import xarray as xr

    source = str(path)
    if head.startswith(b"CDF\x05"):
        raise MapError(source, "file", "netCDF-3 64-bit-data (CDF-5) is not supported; convert "
                                       "it to netCDF-4 (e.g. nccopy -k nc4)")
    engine = "scipy" if head.startswith(b"CDF") else "h5netcdf"
    try:
        with xr.open_dataset(path, engine=engine, decode_times=False) as ds:
            ds = ds.load()
    except Exception as exc:  # the backends raise many types for a damaged file
        raise MapError(source, "file", f"unreadable NetCDF ({type(exc).__name__}: {exc})") from exc
    if variable is None:
        variable = _default_variable(ds, source)
    if variable not in ds.data_vars:
        raise MapError(source, variable, f"no such variable; the file has {sorted(ds.data_vars)}")
    da = ds[variable]
    if da.ndim != 2:
        raise MapError(source, variable, f"need a 2-D grid, got dims {da.dims}")
    lat_dim = lon_dim = None
    for dim in da.dims:
        kind = _axis_kind(ds, dim)
        if kind == "lat":
            lat_dim = dim
        elif kind == "lon":
            lon_dim = dim
    if lat_dim is None or lon_dim is None or lat_dim == lon_dim:
        raise MapError(source, variable, f"cannot tell latitude from longitude in dims {da.dims}"
                                         " (expected lat/lon, y/x or degrees_north/_east units)")
    for dim in (lat_dim, lon_dim):
        if dim not in ds.coords:
            raise MapError(source, dim, "dimension has no coordinate values")
    da = da.transpose(lat_dim, lon_dim)
    unit_text = units if units is not None else da.attrs.get("units")
    factor = units_factor(unit_text, source, variable)
    metadata = {"source_file": path.name, "variable": variable, "units_in_file":
                str(da.attrs.get("units", "")), "scale_to_mgal": factor}
    stored = da.attrs.get("gravnav_metadata")
    if stored:
        metadata = json.loads(stored)
        full_plane_half_width = int(da.attrs.get("full_plane_half_width", full_plane_half_width))
    values = da.values.astype(np.float64)
    if factor != 1.0:
        values = values * factor
    return _normalized(ds[lat_dim].values, ds[lon_dim].values, values, source, variable,
                       metadata, full_plane_half_width)


def _default_variable(ds, source):
    if "dimension" in ds.data_vars and "x_range" in ds.data_vars:
        raise MapError(source, "z", "old GMT 1-D grid format; convert it first with "
                                    "`gmt grdconvert in.grd out.nc=nf`")
    grids = [name for name, da in ds.data_vars.items() if da.ndim == 2]
    if "z" in grids:
        return "z"
    if len(grids) == 1:
        return grids[0]
    raise MapError(source, "variable", f"cannot choose among 2-D variables {sorted(grids)}; "
                                       "pass variable=...")


def _axis_kind(ds, dim):
    name = str(dim).lower()
    attrs = ds[dim].attrs if dim in ds.variables else {}
    units = str(attrs.get("units", "")).lower()
    standard = str(attrs.get("standard_name", "")).lower()
    if name in _LAT_NAMES or units.startswith("degrees_n") or standard == "latitude":
        return "lat"
    if name in _LON_NAMES or units.startswith("degrees_e") or standard == "longitude":
        return "lon"
    return None


def _read_ascii(path, units, full_plane_half_width):
    source = str(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(source, "file", f"unreadable text file ({exc})") from exc
    rows = []
    file_units = None
    header_seen = False
    for number, line in enumerate(text.splitlines(), start=1):
        body = line.strip()
        if not body:
            continue
        if body.startswith("#"):
            key, _, value = body[1:].partition(":")
            if key.strip().lower() == "units":
                file_units = value.strip()
            continue
        fields = body.replace(",", " ").split()
        try:
            numbers = [float(f) for f in fields]
        except ValueError:
            if rows or header_seen:
                raise MapError(source, f"line {number}", f"not numeric: {body[:60]!r}") from None
            header_seen = True
            continue
        if len(numbers) != 3:
            raise MapError(source, f"line {number}",
                           f"expected 3 columns (lon lat value), got {len(numbers)}")
        rows.append(numbers)
    if not rows:
        raise MapError(source, "file", "empty grid: no data rows")
    table = np.asarray(rows)
    unit_text = units if units is not None else file_units
    if unit_text is None:
        raise MapError(source, "units", "ASCII grids carry no units; pass units='mGal' or add a "
                                        "'# units: mGal' line")
    factor = units_factor(unit_text, source, "value")
    lon_u, j = np.unique(table[:, 0], return_inverse=True)
    lat_u, i = np.unique(table[:, 1], return_inverse=True)
    if lon_u.size * lat_u.size != table.shape[0]:
        raise MapError(source, "lon/lat", f"not a complete regular grid: {table.shape[0]} rows "
                                          f"for {lon_u.size} longitudes x {lat_u.size} latitudes")
    values = np.full((lat_u.size, lon_u.size), np.nan)
    count = np.zeros(values.shape, dtype=np.int64)
    np.add.at(count, (i, j), 1)
    if np.any(count != 1):
        raise MapError(source, "lon/lat", f"{np.count_nonzero(count > 1)} duplicated nodes")
    values[i, j] = table[:, 2] * factor
    metadata = {"source_file": path.name, "variable": "value", "units_in_file": unit_text,
                "scale_to_mgal": factor}
    return _normalized(lat_u, lon_u, values, source, "value", metadata, full_plane_half_width)


#: Largest free-air anomaly magnitude accepted, mGal. Earth's extremes are a few hundred mGal
#: (about -400 over trenches to +900 over the highest peaks); a grid beyond this has the wrong
#: units (mGal values labelled m/s^2 read as 1e5 times too large).
PLAUSIBLE_MAX_MGAL = 2000.0
#: Largest magnitude below which a non-constant grid is taken for m/s^2 values labelled mGal.
IMPLAUSIBLE_TINY_MGAL = 0.01


def _check_plausible(values, source, variable, metadata):
    """Refuse anomaly values no Earth field has: the usual sign of wrong units."""
    largest = float(np.max(np.abs(values)))
    read_as = (f"read as {metadata.get('units_in_file') or '?'} and scaled by {metadata.get('scale_to_mgal', 1.0):g} "
               "to mGal")
    if largest > PLAUSIBLE_MAX_MGAL:
        raise MapError(source, variable, f"values reach {largest:.6g} mGal ({read_as}); free-air anomalies lie "
                                         f"within +-{PLAUSIBLE_MAX_MGAL:g} mGal: are the units right? (override "
                                         "them with units=... / --units)")
    if 0.0 < largest < IMPLAUSIBLE_TINY_MGAL and np.ptp(values) > 0:
        raise MapError(source, variable, f"all values within +-{largest:.3g} mGal ({read_as}): these look like "
                                         "m/s^2; override the units with units='m/s^2' / --units m/s^2")


def _normalized(lat, lon, values, source, variable, metadata, full_plane_half_width):
    """Ascending axes, longitudes in [-180, 180] (or across the antimeridian), no holes; then
    the MapDatabase."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    if values.size == 0 or lat.size == 0 or lon.size == 0:
        raise MapError(source, variable, f"empty grid (shape {values.shape})")
    for key, axis in (("lat", lat), ("lon", lon)):
        if not np.all(np.isfinite(axis)):
            raise MapError(source, key, f"{np.count_nonzero(~np.isfinite(axis))} non-finite coordinates")
    n_holes = np.count_nonzero(~np.isfinite(values))
    if n_holes:
        raise MapError(source, variable, f"{n_holes} of {values.size} values are NaN or fill "
                                         "(holes); fill or crop the grid first")
    _check_plausible(values, source, variable, metadata)
    if lat.size > 1 and lat[0] > lat[-1]:
        lat, values = lat[::-1], values[::-1, :]
    if lon.size > 1 and lon[0] > lon[-1]:
        lon, values = lon[::-1], values[:, ::-1]
    if np.any(lon > 180.0):
        wrapped = np.where(lon > 180.0, lon - 360.0, lon)
        order = np.argsort(wrapped, kind="stable")
        keep = np.concatenate(([True], np.diff(wrapped[order]) > 0))
        step = np.median(np.diff(lon)) if lon.size > 1 else 0.0
        if lon.size < 2 or np.max(np.diff(wrapped[order][keep])) <= 1.5 * step:   # not across the antimeridian
            lon, values = wrapped[order][keep], values[:, order[keep]]
    return MapDatabase(lat, lon, np.ascontiguousarray(values), metadata,
                       full_plane_half_width=full_plane_half_width, source=source)


def write_grid(map_db, path, sigma_mgal=None):
    """Write ``map_db`` as netCDF-4 (CF-1.8: lat, lon, z in mGal), atomically; with
    ``sigma_mgal`` (an array of the grid's shape) also its 1-sigma error as ``z_sigma``.

    The file is written to a temporary file in the same directory and moved over ``path`` with
    ``os.replace``, so readers never see a partial file. Values, axes (float64), metadata and
    hence :attr:`MapDatabase.identity` survive :func:`read_grid` exactly. The axes get CF
    ``standard_name`` latitude / longitude (degrees_north / degrees_east), the file the global
    attributes of :func:`gravnav_fg.cf.global_attributes` (``history``: UTC time stamp and
    command line); no variable has a ``_FillValue`` (CF forbids one on coordinates).

    Parameters
    ----------
    map_db : MapDatabase
    path : path-like
        NetCDF-4 file; its directory must exist.
    sigma_mgal : array_like, optional
        1-sigma error of each value, mGal (e.g. a corrected map's,
        :func:`gravnav_fg.gravity.correction.corrected_map`).

    Returns
    -------
    pathlib.Path
    """
    path = Path(path)
    ds = map_db.to_dataarray().to_dataset()
    encoding = {"z": {"zlib": True, "complevel": 4, "dtype": "float64", "_FillValue": None},
                "lat": {"_FillValue": None}, "lon": {"_FillValue": None}}
    if sigma_mgal is not None:
        ds["z_sigma"] = (("lat", "lon"), np.asarray(sigma_mgal, float).reshape(ds["z"].shape), {"units": "mGal"})
        encoding["z_sigma"] = encoding["z"]
    ds = with_cf_attributes(ds)
    ds.attrs.update(global_attributes())
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)                  # mkstemp creates 0600
    try:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path

