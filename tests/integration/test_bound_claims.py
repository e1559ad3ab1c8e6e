"""The EKF attains the filtering bound in the linear-Gaussian case (200 seeded runs)."""

import re

import numpy as np
from scipy.stats import bootstrap

from _paper import paper_text
from gravnav_fg import metrics
from gravnav_fg.bounds import posterior_bounds
from gravnav_fg.estimators import run_estimator
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate


def _trace(cov):
    return np.trace(cov, axis1=1, axis2=2)


#: East and North gradients of the planar field, mGal per degree of latitude / longitude.
PLANE_MGAL_PER_DEG = (900.0, 1200.0)          # ~8 and ~12 mGal/km at 30.7 N


def _linear_gaussian_case(duration_s):
    """The paper's straight track with everything the model does not carry removed: random
    (not deterministic) biases drawn from the prior, no scale factor or misalignment, no map
    error, a 1-mGal gravimeter read every second; the true field is a plane and the map holds
    it exactly (bilinear lookup and nine-point gradient of a plane are exact)."""
    text = paper_text(duration_s, map_error=False)
    text = re.sub(r"^bias_deg_h = .*$", "bias_deg_h = 0.0", text, count=1, flags=re.M)
    text = re.sub(r"^bias_ug = .*$", "bias_ug = 0.0\nrandom_constant_ug = 500.0", text, count=1, flags=re.M)
    for key in ("misalignment_arcsec", "scale_factor_ppm", "white_error_mgal"):
        text = re.sub(rf"^{key} = .*$", f"{key} = 0.0", text, flags=re.M)
    text = re.sub(r"^white_mgal = .*$", "white_mgal = 1.0", text, flags=re.M)
    text += "\n[estimator.ekf]\ngravity_interval_s = 1.0\n"
    scenario = parse_scenario(text, "linear-gaussian.toml")
    lat, lon = np.arange(30.3, 31.1, 0.01), np.arange(123.8, 124.6, 0.01)
    plane = PLANE_MGAL_PER_DEG[1] * (lat[:, None] - 30.7) + PLANE_MGAL_PER_DEG[0] * (lon[None, :] - 124.2)
    map_db = MapDatabase(lat, lon, plane)

    def field(lat_rad, lon_rad):
        return map_db.anomaly(lat_rad, lon_rad)[0]

    return scenario, (field, map_db)


def test_the_ekf_attains_the_filtering_bound_in_the_linear_gaussian_case():
    """Planar field, exact map, model = simulation (:func:`_linear_gaussian_case`), 200 seeded
    3-min runs of ``ekf-full``:

    - its own covariance matches the bound within 1 % at every epoch (it linearizes at its
      estimate, the bound at the truth; the difference is second order in the errors);
    - its errors have the bound's covariance: at each of 3 epochs the run-averaged e^T B^-1 e
      (B the bound's position covariance) is inside the 200-run 95 % chi-square band, and the
      bound's DRMS is inside the 95 % bootstrap interval of the Monte Carlo position RMS.
    """
    scenario, field_and_map = _linear_gaussian_case(180.0)
    map_db = field_and_map[1]
    checks = (60.0, 120.0, 180.0)
    stat = {t: [] for t in checks}
    sq_err = {t: [] for t in checks}
    bound = None
    runs = 200
    for seed in range(runs):
        stream, _ = simulate(scenario, seed=seed, field_and_map=field_and_map)
        if bound is None:           # the truth is the same in every run: one bound
            bound = posterior_bounds(stream, map_db)["filter"]
        track = run_estimator("ekf-full", stream, map_db).tracks["filtered"]
        err = metrics.track_errors(track, stream.truth)
        if seed == 0:
            i = np.searchsorted(bound.t, track.t)
            rel = np.abs(np.sqrt(_trace(track.pos_cov_m2)) / bound.pos_sigma_m[i] - 1)
            print("EKF covariance against the bound: max relative difference", rel.max())
            assert rel.max() < 0.01
        for t in checks:
            k, j = np.searchsorted(track.t, t), np.searchsorted(bound.t, t)
            e = err.pos_m[k]
            stat[t].append(float(e @ np.linalg.solve(bound.pos_cov_m2[j], e)))
            sq_err[t].append(float(e @ e))
    lo, hi = metrics.chi2_band(2, runs)
    for t in checks:
        j = np.searchsorted(bound.t, t)
        mean_stat = np.mean(stat[t])
        mc_rms, bound_rms = np.sqrt(np.mean(sq_err[t])), bound.pos_sigma_m[j]
        print(f"t = {t:.0f} s: mean e^T B^-1 e {mean_stat:.3f} (band {lo:.3f}..{hi:.3f}); "
              f"MC RMS {mc_rms:.2f} m, bound {bound_rms:.2f} m")
        assert lo <= mean_stat <= hi, (t, mean_stat)
        ci = bootstrap((np.array(sq_err[t]),), np.mean, confidence_level=0.95, n_resamples=2000,
                       random_state=np.random.default_rng(0)).confidence_interval
        print(f"   MC RMS 95 % bootstrap interval {np.sqrt(ci.low):.2f}..{np.sqrt(ci.high):.2f} m")
        assert np.sqrt(ci.low) <= bound_rms <= np.sqrt(ci.high), (t, mc_rms, bound_rms)
