"""Free-inertial SINS over a stream: the unaided baseline the paper's Fig. 3 draws.

Height still comes from the depth sensor (as in the aided estimators); no other aiding.
"""

import time

import numpy as np

from .sins import SinsState, mechanize
from .solution import Solution, Track


def stream_heights(stream):
    """Depth-sensor heights interpolated to the IMU sample times t0, t0 + dt, ... (N+1,)."""
    t_imu = stream.nav_init.t0 + np.arange(len(stream.imu_t) + 1) / stream.imu_rate_hz
    return np.interp(t_imu, stream.depth_t, stream.depth_h)


def initial_sins_state(stream, height):
    """The SINS state the estimators start from (the stream's ``nav_init``)."""
    init = stream.nav_init
    return SinsState(q_bn=np.array(init.q_bn, float), v_enu=np.array(init.v_enu, float), lat=float(init.lat),
                     lon=float(init.lon), h=float(height), t=float(init.t0))


def run_free_inertial(stream, record_interval_s=1.0):
    """Mechanize the whole stream without aiding; the track has NaN sigmas (no covariance)."""
    started = time.perf_counter()
    heights = stream_heights(stream)
    every = max(1, int(round(record_interval_s * stream.imu_rate_hz)))
    _, hist = mechanize(initial_sins_state(stream, heights[0]), stream.imu_dtheta, stream.imu_dv, heights,
                        1.0 / stream.imu_rate_hz, record_every=every)
    keep = hist.index % every == 0
    k = int(keep.sum())
    nan = np.full((k, 3), np.nan)
    track = Track(t=hist.t[keep], lat=hist.lat[keep], lon=hist.lon[keep], h=hist.h[keep], v_enu=hist.v_enu[keep],
                  q_bn=hist.q_bn[keep], sigma_att_rad=nan, sigma_vel_m_s=nan[:, :2],
                  pos_cov_m2=np.full((k, 2, 2), np.nan))
    return Solution(estimator="free-inertial", tracks={"free": track}, primary="free",
                    wall_time_s=time.perf_counter() - started)
