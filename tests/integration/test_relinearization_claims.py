"""The online smoothers relinearize: on seeded paper-as-printed streams (10 deg/h gyros, heading
errors of degrees to tens of degrees), their heading is as good as the equal-model filter's."""

from pathlib import Path

import numpy as np

from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import simulate

PAPER_AS_PRINTED = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "paper-as-printed.toml"


def test_online_smoothers_heading_is_the_filters_or_better():
    """On 3 seeded 60-min paper-as-printed streams the primary track's heading RMS of ``isam2``
    (smoothed) and ``fixed-lag`` (lagged), averaged over the seeds, is within 10 % of the
    equal-model filter ``ekf-full``'s or below it (measured with the default linearize-once:
    ekf-full 6.5, 10.2, 9.6 deg, mean 8.8; isam2 5.7, 5.6, 12.5, mean 7.9; fixed-lag 2.8, 5.3,
    11.4, mean 6.5)."""
    text = with_duration(PAPER_AS_PRINTED.read_text(), 3600.0, str(PAPER_AS_PRINTED))
    names = ("ekf-full", "isam2", "fixed-lag")
    heading_rms_deg = {name: [] for name in names}
    for seed in (1, 2, 3):
        stream, map_db = simulate(parse_scenario(text, PAPER_AS_PRINTED.name), seed=seed)
        for name in names:
            sol = run_estimator(name, stream, map_db)
            err = metrics.track_errors(sol.tracks[sol.primary], stream.truth)
            heading_rms_deg[name].append(float(np.degrees(metrics.rms(err.att_rad[:, 2]))))
    print("heading RMS (deg) per seed", heading_rms_deg)
    mean = {name: float(np.mean(values)) for name, values in heading_rms_deg.items()}
    for name in ("isam2", "fixed-lag"):
        assert mean[name] <= 1.10 * mean["ekf-full"], mean
