"""Free-inertial SINS over a stream: the unaided baseline the paper's Fig. 3 draws.

Height still comes from the depth sensor (as in the aided estimators); no other aiding. IMU
gaps are bridged as in every estimator (:class:`gravnav_fg.imu_timeline.ImuTimeline`). The
IMU is mechanized in blocks of about :data:`gravnav_fg.online.IMU_CHUNK` samples (a stream
file's IMU is read block by block; the mechanization is restartable bit for bit).
"""

import time

import numpy as np

from .imu_timeline import ImuTimeline
from .online import IMU_CHUNK
from .sins import mechanize
from .solution import Solution, Track
from .start import initial_sins_state

#: The recorded navigation fields.
FIELDS = ("t", "lat", "lon", "h", "v_enu", "q_bn")


def run_free_inertial(stream, record_interval_s=1.0):
    """Mechanize the whole stream without aiding; the track has NaN covariances."""
    started = time.perf_counter()
    timeline = ImuTimeline(stream.imu_t, stream.nav_init.t0, stream.imu_rate_hz, source=stream.source)
    every = max(1, int(round(record_interval_s * stream.imu_rate_hz)))
    step = every * max(1, IMU_CHUNK // every)             # blocks of whole record intervals
    state, rows = None, {name: [] for name in FIELDS}
    for a in range(0, timeline.n, step):
        b = min(timeline.n, a + step)
        heights = np.interp(timeline.t0 + np.arange(a, b + 1) * timeline.dt, stream.depth_t, stream.depth_h)
        state = state or initial_sins_state(stream.nav_init, heights[0])
        dtheta, dv, _, _ = timeline.block(stream.imu_dtheta, stream.imu_dv, a, b)
        state, hist = mechanize(state, dtheta, dv, heights, timeline.dt, record_every=every)
        keep = hist.index % every == 0
        for name in FIELDS:
            rows[name].append(getattr(hist, name)[keep])
    nav = {name: np.concatenate(parts) for name, parts in rows.items()}
    k = len(nav["t"])
    track = Track(**nav, att_cov_rad2=np.full((k, 3, 3), np.nan), vel_cov_m2_s2=np.full((k, 2, 2), np.nan),
                  pos_cov_m2=np.full((k, 2, 2), np.nan))
    return Solution(estimator="free-inertial", tracks={"free": track}, primary="free",
                    wall_time_s=time.perf_counter() - started)
