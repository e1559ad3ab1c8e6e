"""The smoothers' claims over seeded runs: smoothing beats filtering on velocity with the same
model, and the batch smoother beats it on position where gravity is informative."""

import numpy as np
from scipy.stats import binomtest, wilcoxon

from _paper import paper_text
from gravnav_fg import metrics
from gravnav_fg.estimators import run_estimator
from gravnav_fg.scenario import parse_scenario, with_value
from gravnav_fg.simulation import simulate


def _informative_gravity_text():
    """The 60-min paper text with informative gravity data: a map as fine as the true field
    without production error (and no map-error model: the map is exact), a 0.5-mGal
    gravimeter."""
    text = with_value(with_value(paper_text(3600.0, map_error=False), "map", "resolution_deg", 0.005),
                      "map", "white_error_mgal", 0.0)
    return with_value(text, "gravimeter", "white_mgal", 0.5)


def _rms_over_seeds(text, seeds, names):
    """{estimator: [per-seed horizontal position RMS (m)], ...} and the same for velocity (m/s)."""
    pos, vel = {n: [] for n in names}, {n: [] for n in names}
    for seed in seeds:
        stream, map_db = simulate(parse_scenario(text, "claim.toml"), seed=seed)
        for name in names:
            sol = run_estimator(name, stream, map_db)
            err = metrics.track_errors(sol.tracks[sol.primary], stream.truth)
            pos[name].append(float(metrics.rms(err.horizontal_m)))
            vel[name].append(float(metrics.rms(np.hypot(err.vel_m_s[:, 0], err.vel_m_s[:, 1]))))
    print("position RMS", pos, "velocity RMS", vel)
    return pos, vel


def test_smoothing_beats_filtering_on_velocity_with_the_same_model():
    """Equal models (``ekf-full`` carries the graph's biases and map error): on 5 seeded 30-min
    paper-nav-grade streams the batch smoother's and the fixed-lag lagged estimate's velocity
    RMS are below the filter's in every run (one-sided sign test, p = 1/32; measured batch
    0.056-0.076, lagged 0.081-0.107, filter 0.108-0.147 m/s). Position is reported, not
    asserted: on this scenario smoothing does not change it by more than the run-to-run
    spread (see the 20-run study in the README)."""
    _, vel = _rms_over_seeds(paper_text(1800.0), range(1, 6), ("ekf-full", "fixed-lag", "batch"))
    for smoother in ("fixed-lag", "batch"):
        wins = int(np.sum(np.array(vel[smoother]) < np.array(vel["ekf-full"])))
        assert binomtest(wins, 5, 0.5, alternative="greater").pvalue < 0.05, (smoother, vel)


def test_batch_smoothing_beats_filtering_on_position_with_informative_gravity():
    """Where the map is informative (a map as fine as the field without production error, no
    map-error state, a 0.5-mGal gravimeter), on 5 seeded 60-min streams the batch smoother's
    position RMS is below the equal-model filter's (one-sided Wilcoxon signed-rank test,
    p < 0.05, which with 5 pairs means a win in every run; measured 99.0/116.5, 52.6/60.6,
    14.5/96.2, 131.5/133.1, 50.4/63.2 m)."""
    pos, _ = _rms_over_seeds(_informative_gravity_text(), range(2024, 2029), ("ekf-full", "batch"))
    assert wilcoxon(pos["batch"], pos["ekf-full"], alternative="less").pvalue < 0.05, pos
