"""CF metadata of the NetCDF files gravnav_fg writes, so that xarray, Panoply or GMT show units.

:data:`VARIABLES` is the one table of variable attributes (``units`` in UDUNITS spelling,
``long_name``, and a ``standard_name`` only where the CF standard-name table has one for the
quantity in these units: latitudes and longitudes in radians get none, since CF's
``latitude``/``longitude`` require degrees). :func:`with_cf_attributes` applies it to a
dataset; :func:`global_attributes` gives the file-level ``Conventions``, ``source`` and
``history``.

No attribute that changes decoded values is written (no ``_FillValue``, ``scale_factor``,
``calendar``, nor time units ``seconds since ...``): times are plain ``"s"`` from the
scenario start, so a file opened with xarray's default decoding holds exactly the written
numbers.
"""

import re
from datetime import datetime, timezone

from .provenance import code_version, command_line

CONVENTIONS = "CF-1.8"

_HEIGHT = "height_above_reference_ellipsoid"
_EKF_STATES = ("columns phi_E, phi_N, phi_U (rad), dv_E, dv_N (m s-1), dlat, dlon (rad), eps_rx, eps_ry, "
               "eps_rz (rad s-1), for ekf-full then the accelerometer biases nabla_x, nabla_y, nabla_z (m s-2), "
               "and with a map-error state the map error m (m s-2)")

#: (name pattern, attributes), matched in order; the first match applies. ``*`` matches any
#: non-empty part of a name, and ``{0}`` in an attribute is what the first ``*`` matched (the
#: track, ``truth`` or ``nav_init``). Arrays whose columns have different units get no
#: ``units`` but a ``comment`` giving each column's.
VARIABLES = (
    # streams (gravnav_fg.stream)
    ("imu_t", {"units": "s", "long_name": "end time of each IMU increment from the scenario start"}),
    ("imu_dtheta", {"units": "rad", "long_name": "body-frame angle increment over one IMU period"}),
    ("imu_dv", {"units": "m s-1", "long_name": "body-frame velocity increment over one IMU period"}),
    ("log_v", {"units": "m s-1", "long_name": "log velocity (columns as the log_model attribute says)"}),
    ("grav_g", {"units": "m s-2", "long_name": "gravimeter reading"}),
    ("depth_h", {"units": "m", "long_name": "depth-sensor height (negative below the sea surface)"}),
    ("nav_init_t0", {"units": "s", "long_name": "time of the initial navigation state from the scenario start"}),
    ("scenario_text", {"long_name": "text of the scenario file"}),
    # solutions (gravnav_fg.solution)
    ("innov_gravity_z", {"units": "m s-2", "long_name": "gravity residual (innovation)"}),
    ("innov_gravity_s", {"units": "m2 s-4", "long_name": "gravity innovation covariance"}),
    ("innov_log_z", {"units": "m s-1", "long_name": "east and north log velocity residual (innovation)"}),
    ("innov_log_s", {"units": "m2 s-2", "long_name": "log velocity innovation covariance"}),
    ("innov_*_accepted", {"units": "1", "long_name": "{0} innovation passed the gate (1) or was rejected (0)"}),
    ("update_latency_s", {"units": "s", "long_name": "wall-clock duration of each estimator update"}),
    ("map_error_node_lat_deg", {"units": "degrees_north", "long_name": "latitude of each map-error node"}),
    ("map_error_node_lon_deg", {"units": "degrees_east", "long_name": "longitude of each map-error node"}),
    ("map_error_node_mgal", {"units": "mGal", "long_name": "estimated map error (map minus truth) at each node"}),
    ("map_error_node_sigma_mgal", {"units": "mGal", "long_name": "1-sigma of the estimated map error at each node"}),
    ("*_att_cov_rad2", {"units": "rad2", "long_name": "attitude error covariance about east, north, up ({0})"}),
    ("*_vel_cov_m2_s2", {"units": "m2 s-2", "long_name": "east-north velocity error covariance ({0})"}),
    ("*_pos_cov_m2", {"units": "m2", "long_name": "east-north position error covariance ({0})"}),
    ("*_extra_secondary_mass", {"units": "1", "long_name": "point-mass filter posterior mass outside the peak's "
                                                          "mode ({0})"}),
    ("*_extra_offset_en_m", {"units": "m", "long_name": "point-mass filter east and north offset from the "
                                                       "log-aided track ({0})"}),
    ("*_extra_sigma_state", {"long_name": "1-sigma of each EKF error state ({0})", "comment": _EKF_STATES}),
    ("*_gyro_bias_cov_rad2_s2", {"units": "rad2 s-2", "long_name": "body-frame gyro bias error covariance ({0})"}),
    ("*_accel_bias_cov_m2_s4", {"units": "m2 s-4",
                                "long_name": "body-frame accelerometer bias error covariance ({0})"}),
    ("*_gyro_bias_rad_s", {"units": "rad s-1", "long_name": "body-frame equivalent gyro bias x, y, z ({0})"}),
    ("*_accel_bias_m_s2", {"units": "m s-2", "long_name": "body-frame equivalent accelerometer bias x, y, z ({0})"}),
    # navigation states of streams (truth, nav_init) and solution tracks
    ("*_t", {"units": "s", "long_name": "time from the scenario start ({0})"}),
    ("*_lat", {"units": "rad", "long_name": "geodetic latitude ({0})"}),
    ("*_lon", {"units": "rad", "long_name": "longitude ({0})"}),
    ("*_h", {"units": "m", "long_name": "geodetic height ({0})", "standard_name": _HEIGHT}),
    ("*_v_enu", {"units": "m s-1", "long_name": "east, north, up velocity ({0})"}),
    ("*_q_bn", {"units": "1", "long_name": "attitude, scalar-first unit quaternion of C_b^n ({0})"}),
    # per-run result files of the comparison harness (gravnav_fg.study)
    ("latency_s", {"units": "s", "long_name": "wall-clock duration of each estimator update"}),
    ("att_rad", {"units": "rad", "long_name": "attitude error about east, north, up (estimate minus truth)"}),
    ("vel_m_s", {"units": "m s-1", "long_name": "east and north velocity error (estimate minus truth)"}),
    ("pos_m", {"units": "m", "long_name": "east and north position error (estimate minus truth)"}),
    ("nees_pos", {"units": "1", "long_name": "horizontal position normalized estimation error squared"}),
    ("nees_vel", {"units": "1", "long_name": "horizontal velocity normalized estimation error squared"}),
    ("nees_att", {"units": "1", "long_name": "attitude normalized estimation error squared"}),
    ("nees_gyro_bias", {"units": "1", "long_name": "gyro bias normalized estimation error squared"}),
    ("nees_accel_bias", {"units": "1", "long_name": "accelerometer bias normalized estimation error squared"}),
    ("sigma_att_rad", {"units": "rad", "long_name": "estimated 1-sigma attitude error about east, north, up"}),
    ("sigma_vel_m_s", {"units": "m s-1", "long_name": "estimated 1-sigma east and north velocity error"}),
    ("sigma_pos_m", {"units": "m", "long_name": "estimated 1-sigma east and north position error"}),
    ("*_pos_sigma_m", {"units": "m", "long_name": "posterior Cramer-Rao bound, east and north position 1-sigma "
                                                  "({0})"}),
    ("*_vel_sigma_m_s", {"units": "m s-1", "long_name": "posterior Cramer-Rao bound, east and north velocity "
                                                        "1-sigma ({0})"}),
    ("*_att_sigma_rad", {"units": "rad", "long_name": "posterior Cramer-Rao bound, attitude 1-sigma about east, "
                                                      "north, up ({0})"}),
    ("innov_gravity_sigma", {"units": "m s-2", "long_name": "predicted 1-sigma of the gravity innovation"}),
    ("innov_log_sigma", {"units": "m s-1", "long_name": "predicted 1-sigma of the log velocity innovations"}),
    ("nis_*", {"units": "1", "long_name": "normalized innovation squared ({0})"}),
    # map grids (gravnav_fg.gravity.io)
    ("lat", {"units": "degrees_north", "long_name": "latitude", "standard_name": "latitude", "axis": "Y"}),
    ("lon", {"units": "degrees_east", "long_name": "longitude", "standard_name": "longitude", "axis": "X"}),
    ("z", {"units": "mGal", "long_name": "free-air gravity anomaly"}),
    ("z_sigma", {"units": "mGal", "long_name": "1-sigma of the free-air gravity anomaly's error"}),
)

_COMPILED = [(re.compile(re.escape(pattern).replace(r"\*", "(.+)") + r"\Z"), attrs) for pattern, attrs in VARIABLES]


def cf_attributes(name):
    """The CF attributes of the variable ``name`` from :data:`VARIABLES`.

    Parameters
    ----------
    name : str
        A variable name as the project writes it (``truth_lat``, ``filtered_pos_cov_m2``, ...).

    Returns
    -------
    dict
        ``units``, ``long_name`` and so on; empty when no pattern matches.
    """
    for regex, attrs in _COMPILED:
        match = regex.match(name)
        if match:
            return {key: value.format(*match.groups()) for key, value in attrs.items()}
    return {}


def with_cf_attributes(ds):
    """Give every variable of ``ds`` (data and coordinates) its :data:`VARIABLES` attributes.

    Attributes a variable already has are kept (e.g. a map's ``units``). The dataset is
    changed in place.

    Parameters
    ----------
    ds : xarray.Dataset

    Returns
    -------
    xarray.Dataset
        ``ds`` itself.
    """
    for name, var in ds.variables.items():
        var.attrs = {**cf_attributes(str(name)), **var.attrs}
    return ds


def global_attributes():
    """File attributes: ``Conventions``, ``source`` (package and code version) and
    ``history`` (UTC time stamp and the command line of this process).

    Returns
    -------
    dict
        E.g. ``{"Conventions": "CF-1.8", "source": "gravnav_fg 0.1.0+3f2a9c01b7de",
        "history": "2025-01-31T12:00:00Z: gravnav run ekf s.nc -o sol.nc"}``.
    """
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return {"Conventions": CONVENTIONS, "source": f"gravnav_fg {code_version()}",
            "history": f"{stamp}: {command_line()}"}
