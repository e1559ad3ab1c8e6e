"""Solution files: what every estimator writes, in the same container as streams.

A :class:`Solution` holds one or more named :class:`Track` s (the EKF's ``filtered``; the
smoother's ``causal`` and ``smoothed`` or ``lagged``), the innovations of each measurement
kind (for NIS), the map-error field's nodes where a smoother estimated one
(``map_error_nodes``), counters (gating rejections, positions outside the map), timing and the
content hash of the stream it was computed from. The NetCDF layout is flat: a variable
``<track>_<name>`` along dimension ``<track>_time`` and ``innov_<kind>_<name>`` along
``innov_<kind>_time``; ``map_error_node_<name>`` along ``map_error_node``. Variables carry CF ``units`` and ``long_name`` (:mod:`gravnav_fg.cf`;
the arrays of an estimator's ``extra`` whose columns have different units, e.g. the EKF's
``sigma_state``, have a ``comment`` giving each column's instead); the file has the CF global
attributes of :func:`gravnav_fg.stream.write_dataset_atomic`.
"""

import json
from dataclasses import dataclass, field, fields

import numpy as np
import xarray as xr

from .cf import with_cf_attributes
from .errors import StreamError
from .states import NavStates
from .stream import read_dataset, write_dataset_atomic

TRACK_FIELDS = {
    # name: trailing dimensions
    "t": (),
    "lat": (),
    "lon": (),
    "h": (),
    "v_enu": ("axis3",),
    "q_bn": ("quat",),
    "att_cov_rad2": ("axis3", "axis3b"),
    "vel_cov_m2_s2": ("axis2", "axis2b"),
    "pos_cov_m2": ("axis2", "axis2b"),
}
#: Track fields of the bias states, written only by estimators that have them.
BIAS_FIELDS = {
    "gyro_bias_rad_s": ("axis3",),
    "accel_bias_m_s2": ("axis3",),
    "gyro_bias_cov_rad2_s2": ("axis3", "axis3b"),
    "accel_bias_cov_m2_s4": ("axis3", "axis3b"),
}
INNOVATION_FIELDS = {"t": (), "z": ("dim",), "s": ("dim", "dimb"), "accepted": ()}
#: Arrays of a solution's map-error field nodes (:mod:`gravnav_fg.gravity.error_field`): node
#: position, estimated map error (map minus truth) and its 1-sigma.
MAP_ERROR_NODE_FIELDS = ("lat_deg", "lon_deg", "mgal", "sigma_mgal")
#: Track fields where NaN means "not computed at this epoch" (the smoothers compute marginal
#: covariances every ``covariance_stride`` keyframes; the free-inertial SINS has none).
UNCERTAINTY_FIELDS = ("att_cov_rad2", "vel_cov_m2_s2", "pos_cov_m2", "gyro_bias_cov_rad2_s2", "accel_bias_cov_m2_s4")
#: The 1-sigma fields earlier versions wrote instead of the attitude and velocity covariances
#: (read only to refuse such a file with what to do).
OLDER_UNCERTAINTY_FIELDS = ("sigma_att_rad", "sigma_vel_m_s")


@dataclass(frozen=True)
class Track(NavStates):
    """Estimated navigation states at epochs ``t``.

    Attributes
    ----------
    t, lat, lon, h, v_enu, q_bn
        As in :class:`gravnav_fg.states.NavStates` (K epochs).
    att_cov_rad2 : ndarray (K, 3, 3)
        Attitude (platform error angle about East, North, Up) error covariance, rad^2.
    vel_cov_m2_s2 : ndarray (K, 2, 2)
        East and North velocity error covariance, (m/s)^2.
    pos_cov_m2 : ndarray (K, 2, 2)
        Horizontal position error covariance in (East, North) metres.
    gyro_bias_rad_s, accel_bias_m_s2 : ndarray (K, 3), or None
        Body-frame IMU bias estimates (the rates subtracted from the measurements), for
        estimators with bias states.
    gyro_bias_cov_rad2_s2, accel_bias_cov_m2_s4 : ndarray (K, 3, 3), or None
        Their error covariances (None where the estimator has no such states: the paper's EKF
        has gyro but no accelerometer states).
    extra : dict
        Estimator-specific per-epoch arrays of leading length K (e.g. the EKF's 1-sigma of
        every state ``sigma_state``, shape (K, n_states)).

    The covariances give the NEES of each state group (:func:`gravnav_fg.metrics.track_errors`);
    :attr:`sigma_att_rad` and :attr:`sigma_vel_m_s` are their diagonals' square roots.
    """

    att_cov_rad2: np.ndarray
    vel_cov_m2_s2: np.ndarray
    pos_cov_m2: np.ndarray
    gyro_bias_rad_s: np.ndarray | None = None
    accel_bias_m_s2: np.ndarray | None = None
    gyro_bias_cov_rad2_s2: np.ndarray | None = None
    accel_bias_cov_m2_s4: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def nearest(self, t):
        """The track at its epochs nearest each time of ``t`` (s): every per-epoch array,
        ``extra`` included, taken there."""
        i = np.clip(np.searchsorted(self.t, t), 1, len(self.t) - 1)
        i = np.where(np.abs(self.t[i - 1] - t) <= np.abs(self.t[i] - t), i - 1, i)
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        return Track(**{name: None if a is None else a[i] for name, a in arrays.items()},
                     extra={name: a[i] for name, a in self.extra.items()})

    def until(self, t_s, later):
        """This track at its epochs before ``t_s`` (s), ``later`` (a track at the same epochs)
        from ``t_s`` on: every array of ``later``, ``extra`` included, with its rows before
        ``t_s`` taken from this track where it has that array in that shape (``later``'s own
        rows where it does not, e.g. the accelerometer biases of a track without them)."""
        if not np.array_equal(self.t, later.t):
            raise ValueError("tracks to join must have the same epochs")
        first = int(np.searchsorted(later.t, t_s))

        def joined(mine, theirs):
            if theirs is None:
                return None
            out = np.array(theirs, float)
            if mine is not None and np.shape(mine) == np.shape(theirs):
                out[:first] = mine[:first]
            return out

        arrays = {f.name: joined(getattr(self, f.name), getattr(later, f.name)) for f in fields(self) if f.name != "extra"}
        return Track(**arrays, extra={name: joined(self.extra.get(name), a) for name, a in later.extra.items()})

    @property
    def sigma_att_rad(self):
        """1-sigma attitude error about East, North, Up (K, 3), rad."""
        return np.sqrt(np.diagonal(np.asarray(self.att_cov_rad2, float), axis1=1, axis2=2))

    @property
    def sigma_vel_m_s(self):
        """1-sigma East and North velocity error (K, 2), m/s."""
        return np.sqrt(np.diagonal(np.asarray(self.vel_cov_m2_s2, float), axis1=1, axis2=2))


@dataclass
class Innovations:
    """Innovations of one measurement kind: z (J, d), covariance s (J, d, d), gating flag."""

    t: np.ndarray
    z: np.ndarray
    s: np.ndarray
    accepted: np.ndarray


@dataclass
class Solution:
    """An estimator's output on one stream."""

    estimator: str
    tracks: dict
    primary: str
    innovations: dict = field(default_factory=dict)
    counters: dict = field(default_factory=dict)
    wall_time_s: float = float("nan")
    update_latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stream_hash: str = ""
    meta: dict = field(default_factory=dict)
    map_error_nodes: dict = field(default_factory=dict)


def _dims(prefix, trailing):
    return (f"{prefix}_time",) + tuple(f"{prefix}_{d}" if d.startswith("dim") else d for d in trailing)


def solution_to_dataset(solution):
    """Flatten a :class:`Solution` into an xarray Dataset with CF variable attributes (see
    module docstring)."""
    data = {}
    for name, track in solution.tracks.items():
        for key, trailing in {**TRACK_FIELDS, **BIAS_FIELDS}.items():
            if getattr(track, key) is not None:
                data[f"{name}_{key}"] = (_dims(name, trailing), np.asarray(getattr(track, key), float))
        for key, value in track.extra.items():
            value = np.asarray(value, float)
            data[f"{name}_extra_{key}"] = (_dims(name, ()) + tuple(f"{name}_{key}_d{i}" for i in range(1, value.ndim)), value)
    for kind, inn in solution.innovations.items():
        prefix = f"innov_{kind}"
        for key, trailing in INNOVATION_FIELDS.items():
            value = np.asarray(getattr(inn, key), bool if key == "accepted" else float)
            data[f"{prefix}_{key}"] = (_dims(prefix, trailing), value.astype(np.int8) if key == "accepted" else value)
    for key, value in solution.map_error_nodes.items():
        data[f"map_error_node_{key}"] = (("map_error_node",), np.asarray(value, float))
    data["update_latency_s"] = (("update",), np.asarray(solution.update_latency_s, float))
    attrs = {
        "gravnav_kind": "solution",
        "estimator": solution.estimator,
        "primary": solution.primary,
        "tracks": json.dumps(sorted(solution.tracks)),
        "innovation_kinds": json.dumps(sorted(solution.innovations)),
        "counters": json.dumps(solution.counters),
        "wall_time_s": float(solution.wall_time_s),
        "stream_hash": solution.stream_hash,
        "meta": json.dumps(solution.meta),
    }
    return with_cf_attributes(xr.Dataset(data, attrs=attrs))


def write_solution(solution, path):
    """Write a solution file atomically (temp file + rename).

    Parameters
    ----------
    solution : Solution
    path : path-like
        NetCDF-4 file; its directory must exist.
    """
    write_dataset_atomic(solution_to_dataset(solution), path)


def read_solution(path):
    """Read and validate a solution file written by :func:`write_solution`.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    Solution
        Every value must be finite, except NaN in the :data:`UNCERTAINTY_FIELDS` of each
        track; otherwise :class:`gravnav_fg.errors.StreamError` names the file and variable.
    """
    ds = read_dataset(path, required={}, kind="solution",
                      nan_allowed=lambda var: var.endswith(tuple(f"_{key}" for key in UNCERTAINTY_FIELDS
                                                                 + OLDER_UNCERTAINTY_FIELDS)))
    try:
        tracks = {}
        for name in json.loads(ds.attrs["tracks"]):
            values = {}
            for key in TRACK_FIELDS:
                var = f"{name}_{key}"
                if var not in ds and f"{name}_sigma_att_rad" in ds:
                    raise StreamError(path, var, "missing: the file holds 1-sigma values instead of covariances, "
                                                 "as earlier versions of gravnav_fg wrote; re-run the estimator")
                if var not in ds:
                    raise StreamError(path, var, "required variable is missing")
                values[key] = ds[var].values
            values.update((key, ds[f"{name}_{key}"].values) for key in BIAS_FIELDS if f"{name}_{key}" in ds)
            extra = {v[len(name) + 7:]: ds[v].values for v in ds.data_vars if v.startswith(f"{name}_extra_")}
            tracks[name] = Track(**values, extra=extra)
        innovations = {}
        for kind in json.loads(ds.attrs["innovation_kinds"]):
            values = {key: ds[f"innov_{kind}_{key}"].values for key in INNOVATION_FIELDS}
            values["accepted"] = values["accepted"].astype(bool)
            innovations[kind] = Innovations(**values)
        return Solution(
            estimator=ds.attrs["estimator"],
            tracks=tracks,
            primary=ds.attrs["primary"],
            innovations=innovations,
            counters=json.loads(ds.attrs["counters"]),
            wall_time_s=float(ds.attrs["wall_time_s"]),
            update_latency_s=ds["update_latency_s"].values,
            stream_hash=ds.attrs["stream_hash"],
            meta=json.loads(ds.attrs["meta"]),
            map_error_nodes={key: ds[f"map_error_node_{key}"].values for key in MAP_ERROR_NODE_FIELDS
                             if f"map_error_node_{key}" in ds},
        )
    except (KeyError, json.JSONDecodeError) as exc:
        raise StreamError(path, str(exc), "solution metadata is missing or corrupt") from None
