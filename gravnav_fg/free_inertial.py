"""Free-inertial SINS over a stream: the unaided baseline the paper's Fig. 3 draws.

Height still comes from the depth sensor (as in the aided estimators); no other aiding. IMU
gaps are bridged as in every estimator (:class:`gravnav_fg.imu_timeline.ImuTimeline`).
"""

import time

import numpy as np

from .sins import mechanize
from .solution import Solution, Track
from .start import initial_sins_state, stream_timeline


def run_free_inertial(stream, record_interval_s=1.0):
    """Mechanize the whole stream without aiding; the track has NaN covariances."""
    started = time.perf_counter()
    timeline, heights = stream_timeline(stream)
    dtheta, dv, _, _ = timeline.block(stream.imu_dtheta, stream.imu_dv, 0, timeline.n)
    every = max(1, int(round(record_interval_s * stream.imu_rate_hz)))
    _, hist = mechanize(initial_sins_state(stream.nav_init, heights[0]), dtheta, dv, heights, timeline.dt, record_every=every)
    keep = hist.index % every == 0
    k = int(keep.sum())
    track = Track(t=hist.t[keep], lat=hist.lat[keep], lon=hist.lon[keep], h=hist.h[keep], v_enu=hist.v_enu[keep],
                  q_bn=hist.q_bn[keep], att_cov_rad2=np.full((k, 3, 3), np.nan),
                  vel_cov_m2_s2=np.full((k, 2, 2), np.nan), pos_cov_m2=np.full((k, 2, 2), np.nan))
    return Solution(estimator="free-inertial", tracks={"free": track}, primary="free",
                    wall_time_s=time.perf_counter() - started)
