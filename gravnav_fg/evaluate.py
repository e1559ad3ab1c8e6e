"""One solution at a time: its metrics against the truth, and its track as a CSV table.

:func:`solution_metrics` computes what the comparison harness reports for each run (the same
function serves both): accuracy against the stream's truth (:func:`gravnav_fg.metrics.error_summary`),
position NEES and the NIS of each innovation kind. :func:`track_table` turns a track into
columns in degrees, metres and seconds for other tools.
"""

import numpy as np

from . import metrics
from .attitude import dcm_from_quat, euler_from_dcm
from .errors import InputError


def check_solution_of_stream(solution, stream_sha256, stream_source):
    """Refuse a stream that is not the one the solution was computed from (SHA-256)."""
    if solution.stream_hash and solution.stream_hash != stream_sha256:
        raise InputError(stream_source, "stream_hash", f"this stream (SHA-256 {stream_sha256[:16]}...) is not the one "
                                                       f"the solution was computed from ({solution.stream_hash[:16]}...)")


def innovation_metrics(solution):
    """NIS of each innovation kind: ``nis_<kind>_dof``, ``_mean`` and ``_inside`` (fraction
    inside the single-run 95 % chi-square band); NaN mean when there are none."""
    out = {}
    for kind, inn in solution.innovations.items():
        dof = inn.z.shape[1] if inn.z.ndim == 2 else 1
        values = metrics.nis(inn) if len(inn.t) else np.zeros(0)
        out[f"nis_{kind}_dof"] = dof
        out[f"nis_{kind}_mean"] = float(values.mean()) if values.size else float("nan")
        out[f"nis_{kind}_inside"] = metrics.fraction_inside(values, metrics.chi2_band(dof))
    return out


def solution_metrics(solution, stream, map_db, track=None):
    """Scalar metrics of one solution on its stream.

    Parameters
    ----------
    solution : gravnav_fg.solution.Solution
    stream : gravnav_fg.stream.Stream
        The stream it was computed from; accuracy needs its truth (simulated streams).
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
        For errors in map cells.
    track : str, optional
        Track to evaluate (default the solution's primary: EKF ``filtered``, fixed-lag
        ``lagged``, iSAM2 and batch ``smoothed``).

    Returns
    -------
    (dict, TrackErrors or None)
        ``track``, the NIS metrics of :func:`innovation_metrics`, ``counters`` and, with
        truth, :func:`gravnav_fg.metrics.error_summary` (RMS in deg, m/s, m; CEP; cells; NEES)
        plus ``causal_pos_rms_m`` for smoothers; and the per-epoch errors (None without truth).
    """
    name = track or solution.primary
    if name not in solution.tracks:
        raise InputError("--track", name, f"no such track; the solution has {', '.join(sorted(solution.tracks))}")
    out = {"track": name, "counters": dict(solution.counters), **innovation_metrics(solution)}
    if stream.truth is None:
        return out, None
    errors = metrics.track_errors(solution.tracks[name], stream.truth)
    out.update(metrics.error_summary(errors, metrics.map_cell_m(map_db, stream.nav_init.lat)))
    if "causal" in solution.tracks and name != "causal":
        causal = metrics.track_errors(solution.tracks["causal"], stream.truth)
        out["causal_pos_rms_m"] = float(metrics.rms(causal.horizontal_m))
    return out, errors


#: Columns of :func:`track_table`, in order.
TRACK_COLUMNS = ("t_s", "lat_deg", "lon_deg", "height_m", "v_east_m_s", "v_north_m_s", "v_up_m_s", "heading_deg",
                 "pitch_deg", "roll_deg", "sigma_att_east_deg", "sigma_att_north_deg", "sigma_att_up_deg",
                 "sigma_v_east_m_s", "sigma_v_north_m_s", "sigma_east_m", "sigma_north_m")


def track_table(track):
    """A track as {column: array} in seconds, degrees and metres (:data:`TRACK_COLUMNS`;
    heading clockwise from north in [0, 360), pitch nose up, roll right wing down; 1-sigma
    values NaN where the estimator did not compute them)."""
    heading, pitch, roll = (np.rad2deg(a) for a in euler_from_dcm(dcm_from_quat(np.asarray(track.q_bn, float))))
    sigma_pos = np.sqrt(np.diagonal(np.asarray(track.pos_cov_m2, float), axis1=1, axis2=2))
    v = np.asarray(track.v_enu, float)
    sigma_att = np.rad2deg(np.asarray(track.sigma_att_rad, float))
    sigma_vel = np.asarray(track.sigma_vel_m_s, float)
    values = (track.t, np.rad2deg(track.lat), np.rad2deg(track.lon), track.h, v[:, 0], v[:, 1], v[:, 2],
              heading, pitch, roll, *sigma_att.T, *sigma_vel.T, *sigma_pos.T)
    return {name: np.asarray(value, float) for name, value in zip(TRACK_COLUMNS, values)}


def plot_solution(solution, directory, stream=None, map_db=None, track=None):
    """Figures of one solution in ``directory``: ``track.png`` (the track, and the truth when
    ``stream`` has it, on the map ``map_db``) and, with truth, ``errors_position.png``,
    ``errors_velocity.png``, ``errors_attitude.png`` (error and the estimator's +-1 sigma).
    Returns the list of files written."""
    from pathlib import Path

    from .gravity.plots import plot_map, track_lon_on_map
    from .report.figures import plot_errors

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    name = track or solution.primary
    chosen = solution.tracks[name]
    label = f"{solution.estimator} ({name})"
    written = []
    if map_db is not None:
        tracks = {label: (chosen.lat, chosen.lon)}
        if stream is not None and stream.truth is not None:
            tracks = {"true": (stream.truth.lat, stream.truth.lon), **tracks}
        lat = np.rad2deg(np.concatenate([t[0] for t in tracks.values()]))
        lon = np.rad2deg(track_lon_on_map(map_db, np.concatenate([t[1] for t in tracks.values()])))
        pad = max(0.05, 0.15 * max(np.ptp(lat), np.ptp(lon)))  # deg around the tracks
        written.append(plot_map(map_db, tracks=tracks, path=directory / "track.png", show_cells=True,
                                extent=(lat.min() - pad, lat.max() + pad, lon.min() - pad, lon.max() + pad),
                                title=f"{label} on the map"))
    if stream is not None and stream.truth is not None:
        errors = metrics.track_errors(chosen, stream.truth)
        sigma_pos = np.sqrt(np.diagonal(np.asarray(chosen.pos_cov_m2, float), axis1=1, axis2=2))
        for kind, error, sigma, file in (("pos_m", errors.pos_m, sigma_pos, "errors_position.png"),
                                         ("vel_m_s", errors.vel_m_s, chosen.sigma_vel_m_s, "errors_velocity.png"),
                                         ("att_rad", errors.att_rad, chosen.sigma_att_rad, "errors_attitude.png")):
            series = {label: {"t": errors.t, "error": error, "sigma": np.asarray(sigma, float)}}
            written.append(plot_errors(series, kind, directory / file))
    return written
