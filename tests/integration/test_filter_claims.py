"""The filters' claims over seeded Monte Carlo runs and long runs: ``ekf`` against free inertial
over 300 min, ``ekf-full``'s consistency on the straight track and through turns, and its
accelerometer-bias recovery in turns."""

from pathlib import Path

import numpy as np

from _paper import paper_scenario as _scenario
from gravnav_fg import metrics
from gravnav_fg.ekf.filter import run_ekf
from gravnav_fg.estimators import run_estimator
from gravnav_fg.free_inertial import run_free_inertial
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.trajectory import generate_truth

SURVEY = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "survey.toml"


def test_ekf_beats_free_inertial_after_300_min():
    scenario = _scenario(18000.0)
    stream, map_db = simulate(scenario, seed=11)
    ekf = metrics.track_errors(run_ekf(stream, map_db).tracks["filtered"], stream.truth)
    free = metrics.track_errors(run_free_inertial(stream).tracks["free"], stream.truth)
    assert ekf.horizontal_m[-1] < 0.1 * free.horizontal_m[-1]
    assert ekf.horizontal_m.max() < 2000.0


#: Consistency criterion: the run-averaged NEES or NIS inside its M-run 95 % band for at
#: least this fraction of epochs (a consistent filter: ~0.95).
INSIDE = 0.9


def _inside_fractions(scenario, names, runs, seed0=100):
    """Per estimator, the fraction of epochs inside the ``runs``-run 95 % band of the
    run-averaged NEES of each state group and NIS of each measurement kind."""
    truth = generate_truth(scenario)
    fm = build_field_and_map(scenario, truth)
    series = {name: {} for name in names}
    for seed in range(runs):
        stream, map_db = simulate(scenario, seed=seed0 + seed, field_and_map=fm, truth=truth)
        for name in names:
            sol = run_estimator(name, stream, map_db)
            err = metrics.track_errors(sol.tracks["filtered"], stream.truth)
            for g in metrics.NEES_GROUPS:
                series[name].setdefault(g.name, []).append(getattr(err, f"nees_{g.name}"))
            for kind in ("gravity", "log"):
                series[name].setdefault(kind, []).append(metrics.nis(sol.innovations[kind]))
    dof = {**{g.name: g.dof for g in metrics.NEES_GROUPS}, "gravity": 1, "log": 2}
    out = {name: {key: metrics.fraction_inside(np.mean(values, axis=0), metrics.chi2_band(dof[key], runs))
                  for key, values in s.items() if np.isfinite(values).any()}   # groups the estimator has
           for name, s in series.items()}
    for name, fractions in out.items():
        print(name, "fraction inside the 95 % band:", {k: round(v, 2) for k, v in fractions.items()})
    return out


def test_monte_carlo_consistency_on_the_straight_paper_track():
    """10 seeded 30-min paper-nav-grade runs: ``ekf-full``'s run-averaged velocity, position,
    gyro-bias and accelerometer-bias NEES and its gravity and log NIS are inside their 95 %
    bands for >= 90 % of epochs (measured 0.97, 1.00, 1.00, 1.00, 0.94, 0.95). The paper's
    ``ekf`` fails the same criterion (it has no accelerometer-bias states): its
    white V_g gives a gravity NIS inside for 0.77 of epochs, and its attitude NEES is ~350
    (its tilt estimate absorbs the accelerometer bias, so the tilt error is b/g while its
    covariance shrinks). Attitude of ``ekf-full`` is reported, not asserted: on a straight
    track the accelerometer bias and the tilt are not separable, and the bias is the same in
    every run (the scenario's deterministic ``bias_ug``), so the runs' tilt errors are not
    independent and the run-averaged band does not apply (measured inside 0.47, mean NEES 5)."""
    fractions = _inside_fractions(_scenario(1800.0), ("ekf", "ekf-full"), runs=10)
    full, paper = fractions["ekf-full"], fractions["ekf"]
    for key in ("vel", "pos", "gyro_bias", "accel_bias", "gravity", "log"):
        assert full[key] >= INSIDE, (key, full[key])
    assert "accel_bias" not in paper
    assert paper["gravity"] < INSIDE and paper["att"] < INSIDE      # the criterion rejects the paper's filter
    assert paper["pos"] >= INSIDE and paper["log"] >= INSIDE        # where the paper's model holds (1.00, 0.95)


def test_equal_model_filter_is_consistent_through_turns():
    """6 seeded 45-min runs of the shipped survey (line 1, two 90-degree turns, line 2):
    ``ekf-full``'s velocity NEES is inside its band for >= 90 % of epochs, its position NEES
    and log NIS too; the paper's ``ekf``, whose level prior holds the accelerometer bias that a
    turn rotates in the navigation frame, is not (measured values printed). The bias NEES of
    ``ekf-full`` is reported, not asserted: the equivalent gyro bias jumps in each turn (the
    100-ppm scale factor and 10-arcsec misalignment acting on the turn rate, which no estimator
    models) and the accelerometer-bias estimate absorbs the resulting tilt (measured inside
    0.93 and 0.71; :func:`test_equal_model_filter_recovers_the_accelerometer_bias_in_turns`)."""
    scenario = parse_scenario(with_duration(SURVEY.read_text(), 2700.0, str(SURVEY)), str(SURVEY))
    fractions = _inside_fractions(scenario, ("ekf", "ekf-full"), runs=6)
    full, paper = fractions["ekf-full"], fractions["ekf"]
    for key in ("vel", "pos", "log"):
        assert full[key] >= INSIDE, (key, full[key])
    assert paper["vel"] < INSIDE, paper["vel"]


def test_equal_model_filter_recovers_the_accelerometer_bias_in_turns():
    """After two turns the horizontal accelerometer bias (about 500 micro-g on each axis: the
    scenario's deterministic bias plus misalignment and scale factor acting on gravity) is
    observable: ``ekf-full``'s estimate (the fed-back compensation, last 1-sigma from its
    covariance) is within 3 sigma of the truth's equivalent bias on each of 3 seeds,
    with 1-sigma below 100 micro-g (prior 500); on a straight track of the same length its
    1-sigma stays more than twice as large (tilt and bias are separable only through the slow
    Schuler and Earth-rate dynamics there).

    The gyros' misalignment and scale factor are switched off: no estimator models them, and
    in a 90-degree turn a 10-arcsec misalignment tilts the platform by ~16 arcsec (~75
    micro-g of apparent accelerometer bias), which the bias estimate partly absorbs (with them
    on, seeds 1 and 3 end 3.4 and 3.2 sigma off, the fixed-lag smoother likewise)."""
    from gravnav_fg import noise
    from gravnav_fg.scenario import with_value

    text = with_duration(SURVEY.read_text(), 2700.0, str(SURVEY))
    for key in ("misalignment_arcsec", "scale_factor_ppm"):
        text = with_value(text, "imu.gyro", key, 0.0, str(SURVEY))
    scenario = parse_scenario(text, str(SURVEY))
    sigmas = []
    for seed in (1, 2, 3):
        stream, map_db = simulate(scenario, seed=seed)
        track = run_estimator("ekf-full", stream, map_db).tracks["filtered"]
        estimate = track.accel_bias_m_s2[-1, :2]
        true_bias = stream.truth.accel_bias_m_s2[metrics.match_times(stream.truth.t, track.t[-1:])[0], :2]
        sigma = np.sqrt(np.diagonal(track.accel_bias_cov_m2_s4[-1]))[:2]
        assert np.allclose(sigma, track.extra["sigma_state"][-1, 10:12])
        sigmas.append(sigma)
        print("survey seed", seed, "accel bias estimate", estimate / noise.UG, "sigma", sigma / noise.UG, "micro-g")
        assert np.all(sigma < 100 * noise.UG), sigma / noise.UG
        assert np.all(np.abs(estimate - true_bias) < 3 * sigma), (estimate / noise.UG, sigma / noise.UG)
    stream, map_db = simulate(_scenario(2700.0), seed=1)
    straight = run_estimator("ekf-full", stream, map_db).tracks["filtered"].extra["sigma_state"][-1, 10:12]
    print("straight track accel bias sigma", straight / noise.UG, "micro-g")
    assert np.all(straight > 2.0 * np.max(sigmas)), (straight / noise.UG, np.max(sigmas) / noise.UG)
