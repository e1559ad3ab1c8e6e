"""Stream files: one NetCDF4/HDF5 file holds everything a run produced.

A stream carries the measured sensor data (IMU increments, log, gravimeter, depth), the
estimators' initial navigation state, optionally the truth (decimated; absent for recorded
data), the scenario text, the seeds and the map's identity, so that every estimator reads
identical data and never re-simulates. Files are written through
xarray with the ``h5netcdf`` engine, float64 without packing or fill values, so a round trip
is exact. Lossless compression (shuffle + gzip) is optional: for the paper's 300-min, 100 Hz
run it shrinks the file from 118 MB to 77 MB but makes writing ~15x slower (3.5 s vs 0.2 s).

Generic pieces reused by the estimators' solution files:

- :func:`write_dataset_atomic` writes to a temporary file in the target's directory, fsyncs
  it and renames it over the target, so a crash or SIGKILL leaves the old file or the new
  one, never a partial file at the target path.
- :func:`load_netcdf` reads such a file whole with h5py (xarray's ``h5netcdf`` backend looks up
  every variable's dimensions one by one: 0.13 s of metadata for a 20-variable result file,
  where this takes 0.02 s; a 20-run study's report reads 260 of them).
- :func:`read_dataset` opens and validates a file. Every refusal is a
  :class:`gravnav_fg.errors.StreamError` naming the file and the variable. Convention: the
  time vector of dimension ``D`` is the 1-D variable ``D_t`` (s), and that of a dimension
  ``X_time`` is ``X_t``; it must be strictly increasing, and non-finite values in a variable
  along that dimension are reported with its time.

Layout of a stream (dimensions in parentheses):

=====================  ================  ================================================
variable               dims              meaning
=====================  ================  ================================================
imu_t                  (imu)             end time of each increment (s); an increment
                                         covers the 1/imu_rate_hz s before it
imu_dtheta, imu_dv     (imu, xyz)        body-frame angle (rad) / velocity (m/s) increments
log_t                  (log)             log times (s)
log_v                  (log, axis2)      log velocities (m/s); columns by ``log_model``:
                                         "enu" [v_E, v_N], "body" [v_x, v_y] (water)
grav_t, grav_g         (grav)            gravimeter times (s) and readings (m/s^2)
depth_t, depth_h       (depth)           depth-sensor times (s) and heights (m)
nav_init_t0/lat/lon/h  ()                initial navigation state (s, rad, rad, m)
nav_init_v_enu         (enu)             initial ENU velocity (m/s)
nav_init_q_bn          (quat)            initial attitude, scalar-first quaternion of C_b^n
truth_t/lat/lon/h      (truth)           optional decimated truth (s, rad, rad, m)
truth_v_enu            (truth, enu)      true ENU velocity (m/s)
truth_q_bn             (truth, quat)     true attitude quaternion of C_b^n
truth_gyro_bias_rad_s  (truth, xyz)      optional equivalent gyro bias (rad/s) and
truth_accel_bias_m_s2  (truth, xyz)      accelerometer bias (m/s^2) of a simulated run
scenario_text          ()                the scenario file's exact text
=====================  ================  ================================================

IMU steps must be whole multiples of the IMU period: a gap (missing samples, a sensor fault)
is accepted, a rate change is refused. The aiding sensors' times need only increase.

Attributes: ``gravnav_kind`` ("stream"), ``gravnav_format_version``, ``imu_rate_hz``,
``log_model``, ``map_identity``, ``seeds_json`` and ``meta_json`` (JSON objects), and the CF
``Conventions``, ``source`` and ``history``; every variable has a CF ``long_name``, every
numeric one ``units`` (:mod:`gravnav_fg.cf`). Unlike other files, a stream's ``history`` has
neither a time stamp nor the command line: its bytes, and hence its SHA-256, stay a function
of (scenario, seeds, code version; ``source`` names the version), whichever command or
process writes them (a study worker, or ``gravnav simulate --seed <run seed>`` reproducing
one run).
"""

import hashlib
import json
import os
import secrets
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import h5py
import numpy as np
import xarray as xr

from .cf import global_attributes, with_cf_attributes
from .errors import StreamError
from .imu_timeline import grid_indices
from .online import IMU_CHUNK
from .trajectory import TruthSamples

#: Version of the stream layout written by :func:`write_stream`.
FORMAT_VERSION = 1
#: Default decimation of the stored truth, in IMU samples (10 Hz for a 100 Hz IMU).
TRUTH_STRIDE = 10
#: Relative tolerance on IMU steps being whole multiples of the IMU period.
IMU_STEP_TOLERANCE = 1e-6
#: The IMU variables (read in chunks, :func:`read_stream`).
IMU_VARIABLES = ("imu_t", "imu_dtheta", "imu_dv")

STREAM_VARIABLES = {
    "imu_t": ("imu",), "imu_dtheta": ("imu", "xyz"), "imu_dv": ("imu", "xyz"),
    "log_t": ("log",), "log_v": ("log", "axis2"),
    "grav_t": ("grav",), "grav_g": ("grav",),
    "depth_t": ("depth",), "depth_h": ("depth",),
    "nav_init_t0": (), "nav_init_lat": (), "nav_init_lon": (), "nav_init_h": (),
    "nav_init_v_enu": ("enu",), "nav_init_q_bn": ("quat",),
    "scenario_text": (),
}
TRUTH_VARIABLES = {
    "truth_t": ("truth",), "truth_lat": ("truth",), "truth_lon": ("truth",),
    "truth_h": ("truth",), "truth_v_enu": ("truth", "enu"), "truth_q_bn": ("truth", "quat"),
}
#: Truth variables a stream may lack (the simulated IMU's equivalent biases).
TRUTH_BIAS_VARIABLES = {"truth_gyro_bias_rad_s": ("truth", "xyz"), "truth_accel_bias_m_s2": ("truth", "xyz")}
FIXED_SIZES = {"xyz": 3, "axis2": 2, "enu": 3, "quat": 4}
LOG_MODELS = ("enu", "body")


@dataclass
class NavInit:
    """The estimators' initial navigation state (t0 in s, lat/lon in rad, h in m, v_enu (3,)
    in m/s, q_bn (4,) scalar-first quaternion of C_b^n)."""

    t0: float
    lat: float
    lon: float
    h: float
    v_enu: np.ndarray
    q_bn: np.ndarray


@dataclass
class Stream:
    """Everything one run produced (see the module docstring for units and shapes)."""

    imu_t: np.ndarray
    imu_dtheta: np.ndarray
    imu_dv: np.ndarray
    imu_rate_hz: float
    log_t: np.ndarray
    log_v: np.ndarray
    log_model: str
    grav_t: np.ndarray
    grav_g: np.ndarray
    depth_t: np.ndarray
    depth_h: np.ndarray
    nav_init: NavInit
    truth: TruthSamples | None = None
    scenario_text: str = ""
    seeds: dict = field(default_factory=dict)
    map_identity: str = ""
    meta: dict = field(default_factory=dict)
    #: Where the stream came from, for messages (the file :func:`read_stream` read; not stored).
    source: str = field(default="<stream>", compare=False)


def stream_head(stream, duration_s):
    """The first ``duration_s`` seconds of a stream (every series and the truth cut to
    ``t <= t0 + duration_s``); e.g. to warm up an estimator's compiled kernels."""
    t_end = stream.nav_init.t0 + float(duration_s)

    def cut(t, *series):
        keep = np.asarray(t) <= t_end
        return [np.asarray(t)[keep]] + [np.asarray(v)[keep] for v in series]

    imu_t, dtheta, dv = cut(stream.imu_t, stream.imu_dtheta, stream.imu_dv)
    log_t, log_v = cut(stream.log_t, stream.log_v)
    grav_t, grav_g = cut(stream.grav_t, stream.grav_g)
    depth_t, depth_h = cut(stream.depth_t, stream.depth_h)
    truth = stream.truth
    if truth is not None:
        keep = np.asarray(truth.t) <= t_end
        truth = truth.at_indices(np.flatnonzero(keep))
    return replace(stream, imu_t=imu_t, imu_dtheta=dtheta, imu_dv=dv, log_t=log_t, log_v=log_v, grav_t=grav_t,
                   grav_g=grav_g, depth_t=depth_t, depth_h=depth_h, truth=truth)


def decimate_truth(truth, stride=TRUTH_STRIDE):
    """Every ``stride``-th sample of a truth object (anything with the attributes of
    :class:`~gravnav_fg.trajectory.TruthSamples`, such as ``trajectory.Truth``; the IMU biases
    may be missing), starting with the first."""
    if not (isinstance(stride, int) and stride >= 1):
        raise ValueError(f"truth stride must be a positive integer, got {stride!r}")
    return TruthSamples(**{f.name: None if getattr(truth, f.name, None) is None
                           else np.array(getattr(truth, f.name)[::stride], dtype=float) for f in fields(TruthSamples)})


# --------------------------------------------------------------------------- generic files

def _encoding(var, compress):
    """Lossless encoding: float64 as is, no fill value; shuffle + gzip for non-empty arrays."""
    enc = {}
    if var.dtype.kind == "f":
        enc["_FillValue"] = None
    if compress and var.ndim > 0 and var.size > 0 and var.dtype.kind in "fiu":
        enc.update(compression="gzip", compression_opts=1, shuffle=True)
    return enc


def _fsync_directory(directory):
    """Make a rename durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_dataset_atomic(ds, path, compress=False):
    """Write an xarray Dataset to ``path`` (NetCDF4/HDF5, engine h5netcdf) atomically.

    The data go to a hidden temporary file in the same directory, which is fsynced and then
    renamed over ``path`` (``os.replace``). On any exception the temporary file is removed and
    the exception re-raised; ``path`` keeps its previous content (or stays absent). A process
    killed mid-write leaves at most a stale ``.NAME.*.tmp`` file, never a partial ``path``.

    The file gets the CF global attributes of :func:`gravnav_fg.cf.global_attributes`
    (``Conventions``, ``source``, ``history`` with a time stamp and this process's command
    line) unless ``ds`` already has them: a stream sets its own, deterministic ``history``.
    Variable attributes are the dataset builder's (:func:`gravnav_fg.cf.with_cf_attributes`).

    Parameters
    ----------
    ds : xarray.Dataset
        The data. Float variables are written as float64 without fill values. Not changed.
    path : str or os.PathLike
        Target file.
    compress : bool
        Lossless shuffle + gzip (level 1) compression of the arrays.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    encoding = {name: _encoding(var, compress) for name, var in ds.variables.items()}
    ds = ds.copy(deep=False)
    ds.attrs = {**global_attributes(), **ds.attrs}
    try:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)


def check_variables(found, path, required):
    """Refuse a file lacking a required variable or having it with other dimensions.

    ``found`` and ``required`` map variable name -> tuple of dimension names (those of a file,
    :func:`load_netcdf`, and those it must have).
    """
    for name, dims in required.items():
        if name not in found:
            raise StreamError(path, name,
                              f"required variable is missing (expected dimensions {tuple(dims)})")
        if tuple(found[name]) != tuple(dims):
            raise StreamError(path, name,
                              f"has dimensions {tuple(found[name])}, expected {tuple(dims)}")


def _time_vectors(ds):
    """Map dimension -> its time vector name: ``D_t`` for dimension ``D`` or ``X_time``
    (``X_t``)."""
    times = {}
    for name, var in ds.variables.items():
        if var.ndim == 1 and var.dtype.kind in "fiu":
            dim = var.dims[0]
            if name == f"{dim}_t" or (dim.endswith("_time") and name == f"{dim[:-len('_time')]}_t"):
                times[dim] = name
    return times


def _refuse_non_finite(path, name, values, bad, time_name=None, times=None, offset=0):
    """Refuse ``values`` of variable ``name`` if ``bad`` (a mask of its shape) has a value:
    name the first bad index (rows counted from ``offset``) and, with ``time_name``, its time
    (``times``: that variable's values of the same rows)."""
    if not bad.any():
        return
    flat = int(np.argmax(bad.ravel()))
    index = np.unravel_index(flat, values.shape)
    where = f"index {tuple(int(i) + (offset if d == 0 else 0) for d, i in enumerate(index))}"
    if time_name is not None and time_name != name:
        where += f" ({time_name} = {float(times[index[0]])!r} s)"
    raise StreamError(path, name, f"non-finite value {float(values.ravel()[flat])!r} at "
                                  f"{where}; all values must be finite")


def _refuse_not_increasing(path, name, t, offset=0):
    """Refuse a time vector ``t`` (its rows counted from ``offset``) that is not strictly
    increasing."""
    step = np.diff(t)
    if np.any(step <= 0):
        i = int(np.argmax(step <= 0)) + 1
        what = "duplicated timestamp" if step[i - 1] == 0 else "time goes backwards"
        raise StreamError(path, name, f"{what} at index {i + offset}: {float(t[i - 1])!r} s then "
                                      f"{float(t[i])!r} s; times must be strictly increasing")


def _check_values(ds, path, nan_allowed=None):
    """Refuse non-finite numbers (naming the first bad index and its time) and time vectors
    that are not strictly increasing. Variables for which ``nan_allowed(name)`` is true may
    hold NaN (never +-inf)."""
    times = _time_vectors(ds)
    for name, var in ds.variables.items():
        if var.dtype.kind not in "fc":
            continue
        values = var.values
        bad = np.isinf(values) if nan_allowed and nan_allowed(name) else ~np.isfinite(values)
        time_name = times.get(var.dims[0]) if var.ndim > 0 else None
        _refuse_non_finite(path, name, values, bad, time_name, ds[time_name].values if time_name else None)
    for name in times.values():
        _refuse_not_increasing(path, name, ds[name].values)


#: HDF5 attributes that are the netCDF-4 data model's bookkeeping (dimension scales), not the file's.
_NETCDF4_BOOKKEEPING = frozenset({"CLASS", "NAME", "DIMENSION_LIST", "REFERENCE_LIST", "_Netcdf4Dimid",
                                  "_Netcdf4Coordinates", "_nc3_strict", "_NCProperties"})
#: The ``NAME`` of a dimension scale that is a dimension only, no coordinate variable.
_DIMENSION_ONLY = b"This is a netCDF dimension but not a netCDF variable"
#: Prefix netCDF-4 gives a variable named like a dimension it is not the coordinate of.
_NON_COORD = "_nc4_non_coord_"


def _attribute_value(value):
    """An HDF5 attribute as netCDF-4 readers give it: text as str, a one-element array as its element."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray) and value.shape == (1,):
        return value[0]
    return value


def _attributes(obj):
    attrs = obj.attrs
    return {key: _attribute_value(attrs[key]) for key in attrs.keys() if key not in _NETCDF4_BOOKKEEPING}


def load_netcdf(path, skip=()):
    """The variables of a flat NetCDF4/HDF5 file (no groups, as :func:`write_dataset_atomic`
    writes them), read whole with h5py.

    Parameters
    ----------
    path : str or os.PathLike
    skip : sequence of str
        Variables not read (their dimensions are still returned).

    Returns
    -------
    (xarray.Dataset, dict)
        The others with their attributes and the file's, undecoded (as
        ``xarray.open_dataset(path, engine="h5netcdf", decode_cf=False).load()``;
        ``xarray.decode_cf`` decodes them), and every variable's dimension names.
    """
    variables, dims = {}, {}
    with h5py.File(path, "r") as f:
        for key, item in f.items():
            if not isinstance(item, h5py.Dataset):
                raise ValueError(f"{key!r} is a group; only flat files are read")
            keys = set(item.attrs.keys())
            if "CLASS" in keys and item.attrs["NAME"].startswith(_DIMENSION_ONLY):
                continue
            name = key.removeprefix(_NON_COORD)
            if "CLASS" in keys:                   # a coordinate variable: its own dimension
                dims[name] = (name,)
            else:
                dims[name] = tuple(h5py.h5r.get_name(refs[0], f.id).decode().lstrip("/").removeprefix(_NON_COORD)
                                   for refs in item.attrs["DIMENSION_LIST"]) if "DIMENSION_LIST" in keys else ()
            if name not in skip:
                data = item.asstr()[()] if h5py.check_string_dtype(item.dtype) else item[()]
                variables[name] = xr.Variable(dims[name], np.asarray(data, object) if isinstance(data, str) else data,
                                              _attributes(item))
        return xr.Dataset(variables, attrs=_attributes(f)), dims


def read_dataset(path, required, kind="stream", nan_allowed=None, unloaded=()):
    """Open and validate a NetCDF4/HDF5 file written by :func:`write_dataset_atomic`.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    required : dict
        Variable name -> tuple of dimension names that must be present.
    kind : str
        Expected value of the file's ``gravnav_kind`` attribute ("stream", "solution", ...).
    nan_allowed : callable, optional
        ``nan_allowed(variable_name) -> bool``: variables where NaN is a value (e.g. a
        solution's 1-sigma "not computed at this epoch"); infinities are refused there too.
    unloaded : sequence of str
        Variables neither loaded nor value-checked (the caller reads them, or not: a stream's
        IMU, read in chunks; its truth, read after an estimator ran). Those among ``required``
        are checked for presence and dimensions; the others may be absent.

    Returns
    -------
    xarray.Dataset
        Loaded but for ``unloaded`` (the file is closed again), undecoded (raw values, no CF
        decoding).

    Raises
    ------
    StreamError
        Naming the file and the variable: missing or unreadable (truncated, corrupt) file,
        wrong kind, missing variable or dimensions, non-finite values (with the first bad
        index and its time), time vectors not strictly increasing (index and values).
    """
    path = Path(path)
    if not path.is_file():
        raise StreamError(path, "<file>",
                          f"does not exist or is not a file (expected a {kind} file)")
    def unreadable(exc):
        return StreamError(path, "<file>", f"cannot be read as a NetCDF4/HDF5 {kind} file (truncated "
                                           f"or corrupt?): {type(exc).__name__}: {exc}")

    try:
        ds, dims = load_netcdf(path, skip=unloaded)
    except Exception as exc:  # noqa: BLE001 -- whatever the parser hits, the file is at fault
        raise unreadable(exc) from None
    found = ds.attrs.get("gravnav_kind")
    if found != kind:
        raise StreamError(path, "gravnav_kind", f"attribute is {found!r}, expected {kind!r}")
    check_variables(dims, path, required)
    _check_values(ds, path, nan_allowed)
    return ds


def stream_hash(path):
    """SHA-256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --------------------------------------------------------------------------- streams

def _json_scalar(value):
    """JSON fallback for numpy scalars in seeds/meta."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{value!r} ({type(value).__name__}) cannot be stored as JSON")


def _f64(x):
    return np.asarray(x, dtype=float)


def _stream_dataset(stream):
    """The xarray Dataset of a :class:`Stream` (layout and attributes in the module docstring),
    with CF variable attributes."""
    f = _f64
    nav = stream.nav_init
    data = {
        "imu_t": (("imu",), f(stream.imu_t)),
        "imu_dtheta": (("imu", "xyz"), f(stream.imu_dtheta)),
        "imu_dv": (("imu", "xyz"), f(stream.imu_dv)),
        "log_t": (("log",), f(stream.log_t)),
        "log_v": (("log", "axis2"), f(stream.log_v).reshape(-1, 2)),
        "grav_t": (("grav",), f(stream.grav_t)),
        "grav_g": (("grav",), f(stream.grav_g)),
        "depth_t": (("depth",), f(stream.depth_t)),
        "depth_h": (("depth",), f(stream.depth_h)),
        "nav_init_t0": ((), f(nav.t0)),
        "nav_init_lat": ((), f(nav.lat)),
        "nav_init_lon": ((), f(nav.lon)),
        "nav_init_h": ((), f(nav.h)),
        "nav_init_v_enu": (("enu",), f(nav.v_enu)),
        "nav_init_q_bn": (("quat",), f(nav.q_bn)),
        "scenario_text": ((), np.array(stream.scenario_text, dtype=object)),
    }
    if stream.truth is not None:
        for key, dims in {**TRUTH_VARIABLES, **TRUTH_BIAS_VARIABLES}.items():
            value = getattr(stream.truth, key[len("truth_"):])
            if value is not None:
                data[key] = (dims, f(value))
    attrs = {
        "gravnav_kind": "stream",
        "gravnav_format_version": FORMAT_VERSION,
        "imu_rate_hz": float(stream.imu_rate_hz),
        "log_model": str(stream.log_model),
        "map_identity": str(stream.map_identity),
        "seeds_json": json.dumps(stream.seeds, sort_keys=True, default=_json_scalar),
        "meta_json": json.dumps(stream.meta, sort_keys=True, default=_json_scalar),
        "history": "gravnav_fg.stream.write_stream from scenario_text, seeds_json and meta_json (no time "
                   "stamp or command line: the same inputs and code version give the same bytes)",
    }
    return with_cf_attributes(xr.Dataset(data, attrs=attrs))


def write_stream(stream, path, compress=False):
    """Write a stream file atomically (:func:`write_dataset_atomic`).

    Parameters
    ----------
    stream : Stream
    path : path-like
        NetCDF-4 file; its directory must exist.
    compress : bool
        Lossless zlib compression of the variables.
    """
    write_dataset_atomic(_stream_dataset(stream), path, compress=compress)


def _attribute(ds, path, name, kind):
    """A required attribute as ``kind`` (float, str or a JSON dict)."""
    if name not in ds.attrs:
        raise StreamError(path, name, "required attribute is missing")
    value = ds.attrs[name]
    if kind is float:
        if isinstance(value, (str, bytes)) or np.ndim(value) != 0:
            raise StreamError(path, name, f"expected a number, got {value!r}")
        value = float(value)
        if not (np.isfinite(value) and value > 0):
            raise StreamError(path, name, f"expected a positive finite number, got {value!r}")
        return value
    if not isinstance(value, str):
        raise StreamError(path, name, f"expected a string, got {value!r}")
    if kind is dict:
        try:
            value = json.loads(value)
        except json.JSONDecodeError as exc:
            raise StreamError(path, name, f"is not valid JSON: {exc}") from None
        if not isinstance(value, dict):
            raise StreamError(path, name, f"expected a JSON object, got {value!r}")
    return value


def _numbers(ds, path, name):
    """A variable's values as a float64 array, refusing non-numeric data."""
    values = ds[name].values
    if values.dtype.kind not in "fiu":
        raise StreamError(path, name, f"expected numbers, got data of type {values.dtype}")
    return np.asarray(values, dtype=float)


def _check_imu_steps(t, rate_hz, path, offset=0):
    """IMU steps must be whole multiples (>= 1) of the IMU period: a gap (a missing stretch
    of samples) is allowed, a rate change is not (``t``'s rows counted from ``offset``)."""
    k = np.diff(t) * rate_hz
    bad = np.abs(k - np.round(k)) > IMU_STEP_TOLERANCE * np.maximum(k, 1.0)
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise StreamError(path, "imu_t", f"step {float(t[i] - t[i - 1])!r} s at index {i + offset} "
                                         f"(t = {float(t[i])!r} s) is not a whole multiple of the "
                                         f"IMU period 1/imu_rate_hz = {1.0 / rate_hz!r} s")


class StreamColumn:
    """An IMU variable of a stream file, read on demand: an integer index or a slice reads
    only those rows (an array), ``len`` reads nothing, ``np.asarray`` reads it all. It keeps
    the file open for reading; pickled, it is reopened by name."""

    def __init__(self, path, name):
        self.path, self.name = str(path), name
        self._file = h5py.File(path, "r")
        self._data = self._file[name]
        self.shape, self.ndim, self.dtype = self._data.shape, self._data.ndim, np.dtype(float)

    def __len__(self):
        return self.shape[0]

    def __getitem__(self, index):
        return np.asarray(self._data[index], dtype=float)

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self._data[()], dtype=dtype or float)

    def __reduce__(self):
        return StreamColumn, (self.path, self.name)


def _read_imu(path, rate_hz, t0, in_memory):
    """The IMU variables of a stream file, validated in chunks of :data:`gravnav_fg.online.IMU_CHUNK` samples
    (each chunk read once; the messages name the index in the whole variable): numbers,
    finite, times strictly increasing on the grid ``t0`` + m / ``rate_hz``, m >= 1, steps
    whole multiples of the period. Returns arrays (``in_memory``) or :class:`StreamColumn`."""
    chunks = {name: [] for name in IMU_VARIABLES}
    with h5py.File(path, "r") as f:
        for name in IMU_VARIABLES:
            if f[name].dtype.kind not in "fiu":
                raise StreamError(path, name, f"expected numbers, got data of type {f[name].dtype}")
        n, last = len(f["imu_t"]), np.zeros(0)
        if n == 0:
            raise StreamError(path, "imu_t", "no IMU samples; an estimator needs at least one")
        for lo in range(0, n, IMU_CHUNK):
            rows = slice(lo, min(n, lo + IMU_CHUNK))
            block = {name: np.asarray(f[name][rows], dtype=float) for name in IMU_VARIABLES}
            t = block["imu_t"]
            for name, values in block.items():
                _refuse_non_finite(path, name, values, ~np.isfinite(values), "imu_t", t, offset=lo)
            joined = np.concatenate([last, t])      # the step into this chunk is checked too
            _refuse_not_increasing(path, "imu_t", joined, offset=lo - len(last))
            _check_imu_steps(joined, rate_hz, path, offset=lo - len(last))
            grid_indices(t, t0, rate_hz, path, offset=lo)
            last = t[-1:]
            if in_memory:
                for name, values in block.items():
                    chunks[name].append(values)
    if in_memory:
        return {name: np.concatenate(parts) for name, parts in chunks.items()}
    return {name: StreamColumn(path, name) for name in IMU_VARIABLES}


def read_stream(path, imu_in_memory=False, truth=True):
    """Read and validate a stream file written by :func:`write_stream`.

    Parameters
    ----------
    path : path-like
    imu_in_memory : bool
        Read the IMU variables into arrays; by default they stay in the file
        (:class:`StreamColumn`) and the estimators read them in chunks, so that the memory of a
        run does not grow with the stream's length (a 300-min 100-Hz stream holds 100 MB of
        IMU data). Either way they are validated in chunks.
    truth : bool
        Read the truth, if the file has it. ``False`` leaves it in the file (``Stream.truth``
        is None; :func:`read_truth` reads it later): an estimator never uses it, and a 300-min
        stream's 10-Hz truth is 26 MB.

    Returns
    -------
    Stream

    Raises
    ------
    StreamError
        As :func:`read_dataset`, and for missing/invalid attributes, wrong fixed dimension
        sizes, non-numeric data, an unknown log model, or IMU steps that are not whole
        multiples of the IMU period.
    """
    path = Path(path)
    skipped = () if truth else (*TRUTH_VARIABLES, *TRUTH_BIAS_VARIABLES)
    ds = read_dataset(path, STREAM_VARIABLES, kind="stream", unloaded=(*IMU_VARIABLES, *skipped))
    for dim, size in FIXED_SIZES.items():
        if dim in ds.sizes and ds.sizes[dim] != size:
            raise StreamError(path, f"dimension {dim}",
                              f"has length {ds.sizes[dim]}, expected {size}")
    rate = _attribute(ds, path, "imu_rate_hz", float)
    log_model = _attribute(ds, path, "log_model", str)
    if log_model not in LOG_MODELS:
        raise StreamError(path, "log_model", f"{log_model!r} is not one of {', '.join(LOG_MODELS)}")
    text = ds["scenario_text"].values.item()
    if not isinstance(text, str):
        raise StreamError(path, "scenario_text", f"expected a string, got {type(text).__name__}")
    arrays = {name: _numbers(ds, path, name) for name in STREAM_VARIABLES
              if name != "scenario_text" and name not in IMU_VARIABLES}
    arrays.update(_read_imu(path, rate, float(arrays["nav_init_t0"]), imu_in_memory))
    nav = NavInit(t0=float(arrays["nav_init_t0"]), lat=float(arrays["nav_init_lat"]),
                  lon=float(arrays["nav_init_lon"]), h=float(arrays["nav_init_h"]),
                  v_enu=arrays["nav_init_v_enu"], q_bn=arrays["nav_init_q_bn"])
    return Stream(
        imu_t=arrays["imu_t"], imu_dtheta=arrays["imu_dtheta"], imu_dv=arrays["imu_dv"],
        imu_rate_hz=rate, log_t=arrays["log_t"], log_v=arrays["log_v"], log_model=log_model,
        grav_t=arrays["grav_t"], grav_g=arrays["grav_g"], depth_t=arrays["depth_t"],
        depth_h=arrays["depth_h"], nav_init=nav, truth=_truth_samples(ds, path) if truth else None,
        scenario_text=text,
        seeds=_attribute(ds, path, "seeds_json", dict),
        map_identity=_attribute(ds, path, "map_identity", str),
        meta=_attribute(ds, path, "meta_json", dict),
        source=str(path),
    )


def _truth_samples(ds, path):
    """The truth of a loaded stream dataset (validated), or None if it has none."""
    if not any(name in ds.variables for name in TRUTH_VARIABLES):
        return None
    names = {**TRUTH_VARIABLES, **{name: dims for name, dims in TRUTH_BIAS_VARIABLES.items() if name in ds.variables}}
    check_variables({name: var.dims for name, var in ds.variables.items()}, path, names)
    return TruthSamples(**{name[len("truth_"):]: _numbers(ds, path, name) for name in names})


def read_truth(path):
    """The truth of a stream file (:class:`~gravnav_fg.trajectory.TruthSamples`), or None if it
    has none (a recorded stream); validated as :func:`read_stream` does. For reading it after
    an estimator ran on ``read_stream(path, truth=False)``."""
    others = [name for name in STREAM_VARIABLES if name not in TRUTH_VARIABLES]
    return _truth_samples(read_dataset(path, {}, kind="stream", unloaded=others), Path(path))
