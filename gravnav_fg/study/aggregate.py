"""A study's results over its runs: RMS and maxima, run-averaged NEES and NIS against their
chi-square bands, paired tests between estimators, the bounds and the efficiencies."""

import numpy as np

from .. import metrics
from .spec import BOUND
from .tasks import read_result

#: The bound each estimator is measured against, by the track it reports: filters (the EKFs,
#: the point-mass filter and its handover to the EKF) against the filtering bound, the fixed-lag
#: smoother's lagged estimate (after a handover too) against the fixed-lag bound, smoothed
#: estimates against the smoothing bound.
MATCHING_BOUND = {"ekf": "filter", "ekf-map": "filter", "ekf-full": "filter", "fixed-lag": "fixed-lag",
                  "isam2": "smoother", "batch": "smoother", "pmf": "filter", "pmf-ekf": "filter",
                  "pmf-fixed-lag": "fixed-lag", "pmf-isam2": "smoother"}


class RunAverage:
    """Sums of a per-epoch quantity over runs, on the first run's epochs (later runs are
    matched by time within 1 us; non-finite values do not count). A run's epochs increase, so
    each matches at most one of the first run's."""

    def __init__(self):
        self.t = None

    def add(self, t, values):
        t, values = np.asarray(t, float), np.asarray(values, float)
        if not t.size:
            return
        if self.t is None:
            self.t, self.total, self.count = t, np.zeros(values.shape), np.zeros(values.shape)
        idx = np.clip(np.searchsorted(self.t, t - 1e-6), 0, len(self.t) - 1)
        ok = np.abs(self.t[idx] - t) <= 1e-6
        v = values[ok]
        finite = np.isfinite(v)
        self.total[idx[ok]] += np.where(finite, v, 0.0)
        self.count[idx[ok]] += finite

    def mean(self, runs):
        """(t, mean over runs) at the epochs where all ``runs`` runs contributed every component."""
        if self.t is None:
            return np.zeros(0), np.zeros(0)
        full = self.count == runs
        keep = full.reshape(len(self.t), -1).all(axis=1)
        return self.t[keep], self.total[keep] / runs


def _rms_over_runs(values):
    values = np.asarray([v for v in values if v is not None and np.isfinite(v)], float)
    return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")


def _aggregate_estimator(summaries, acc, horizontal, latencies):
    """Aggregated metrics of one estimator over its runs."""
    m = len(summaries)
    col = lambda key: [s.get(key) for s in summaries]  # noqa: E731
    durations = np.array(col("duration_s"), float)
    walls = np.array(col("wall_s"), float)
    p50, p99 = metrics.latency_stats_ms(np.concatenate(latencies) if latencies else [])
    agg = {"runs": m, "truth": "pos_rms_m" in summaries[0], "wall_s": float(walls.mean()),
           "warmup_s": float(np.mean([s.get("warmup_s", np.nan) for s in summaries])),
           "realtime_ratio": float(durations.mean() / walls.mean()),
           "peak_rss_mb": float(np.max(col("peak_rss_mb"))), "peak_increase_mb": float(np.max(col("peak_increase_mb"))),
           "memory_method": summaries[0]["memory_method"], "latency_p50_ms": p50, "latency_p99_ms": p99,
           "counters": {k: int(sum(s["counters"].get(k, 0) for s in summaries)) for k in summaries[0]["counters"]}}
    if agg["truth"]:
        for key in ("att_rms_deg_E", "att_rms_deg_N", "att_rms_deg_U", "vel_rms_m_s", "pos_rms_m", "pos_rms_cells",
                    "att_final_deg", "vel_final_m_s", "pos_final_m", "causal_pos_rms_m"):
            if key in summaries[0]:
                agg[key] = _rms_over_runs(col(key))
        for key in ("att_max_deg", "vel_max_m_s", "pos_max_m", "pos_max_cells"):
            agg[key] = float(np.max(col(key)))
        pooled = np.concatenate(horizontal)
        agg["pos_cep50_m"], agg["pos_cep95_m"] = metrics.cep(pooled, 0.5), metrics.cep(pooled, 0.95)
        for g in metrics.NEES_GROUPS:
            t, nees = acc[f"nees_{g.name}"].mean(m)
            agg[f"nees_{g.name}_avg_mean"] = float(nees.mean()) if nees.size else float("nan")
            agg[f"nees_{g.name}_inside"] = (metrics.fraction_inside(nees, metrics.chi2_band(g.dof, m)) if nees.size
                                            else float("nan"))
    for key in summaries[0]:
        if key.startswith("nis_") and key.endswith("_dof"):
            kind = key[4:-4]
            t, nis = acc[f"nis_{kind}"].mean(m)
            agg[f"nis_{kind}_dof"] = summaries[0][key]
            agg[f"nis_{kind}_avg_mean"] = float(nis.mean()) if nis.size else float("nan")
            agg[f"nis_{kind}_inside"] = metrics.fraction_inside(nis, metrics.chi2_band(summaries[0][key], m))
    return agg


def _series(acc, first, m):
    """Curves for the figures: first run's errors, RMS over runs, mean estimated sigma, NEES/NIS."""
    out = {name: acc[name].mean(m) for name in acc if name.startswith(("nis_", "nees_"))}
    if first is not None:
        for kind, sigma in (("att_rad", "sigma_att_rad"), ("vel_m_s", "sigma_vel_m_s"), ("pos_m", "sigma_pos_m")):
            t, sq = acc[f"{kind}_sq"].mean(m)
            ts, sig = acc[sigma].mean(m)
            sig_full = np.full((len(t), sq.shape[1] if sq.ndim > 1 else 1), np.nan)
            if ts.size:
                sig_full[np.searchsorted(t, ts)] = sig
            keep = np.isin(np.round(first["epoch_t"], 6), np.round(t, 6))
            out[kind] = {"t": t, "error": first[kind][keep], "spread": np.sqrt(sq),
                         "sigma": sig_full if np.isfinite(sig_full).any() else None}
    return out


def aggregate_study(spec, paths):
    """Read the result files of a study (in run order) and aggregate them.

    Returns
    -------
    dict
        ``summaries`` (per-run dicts), ``aggregate`` (estimator -> metrics), ``series``
        (estimator -> curves for the figures) and ``paired`` (paired tests of the per-run
        :data:`gravnav_fg.metrics.PAIRED_METRICS` between every two estimators with truth; see
        :func:`gravnav_fg.metrics.paired_test`).

    Aggregation: RMS metrics are the RMS over runs of the per-run values (equal-length runs:
    the RMS over all runs and epochs), maxima the maximum over runs, final errors the RMS over
    runs, CEPs the quantiles of all runs' epochs pooled; NEES and NIS are averaged over runs at
    each epoch and compared with the M-run 95 % chi-square band (Bar-Shalom sec. 5.4.2);
    "1-sigma over runs" curves are the RMS over runs at each epoch.
    """
    state = {name: {"summaries": [], "acc": {}, "first": None, "horizontal": [], "latency": []}
             for name in spec.estimators}
    bound_runs = []
    for path in paths:
        summary, ds = read_result(path)
        if summary["estimator"] == BOUND:
            bound_runs.append((summary, ds))
            continue
        e = state[summary["estimator"]]
        acc = e["acc"]
        e["summaries"].append(summary)
        e["latency"].append(ds["latency_s"].values)
        if "track" not in e:
            e["track"] = (ds["track_lat"].values, ds["track_lon"].values)
            e["innovations"] = {var[len("innov_"):-len("_z")]: (ds[f"nis_{var[6:-2]}_t"].values, ds[var].values,
                                                                ds[f"{var[:-2]}_sigma"].values)
                                for var in ds.data_vars if var.startswith("innov_") and var.endswith("_z")}
        if "epoch_t" in ds:
            t = ds["epoch_t"].values
            if e["first"] is None:
                e["first"] = {k: ds[k].values for k in ("epoch_t", "att_rad", "vel_m_s", "pos_m")}
            for k in ("att_rad", "vel_m_s", "pos_m"):
                acc.setdefault(f"{k}_sq", RunAverage()).add(t, ds[k].values ** 2)
            for k in ("sigma_att_rad", "sigma_vel_m_s", "sigma_pos_m", *(f"nees_{g.name}" for g in metrics.NEES_GROUPS)):
                if k in ds:           # result files of earlier versions lack the bias groups
                    acc.setdefault(k, RunAverage()).add(t, ds[k].values)
            e["horizontal"].append(np.hypot(ds["pos_m"].values[:, 0], ds["pos_m"].values[:, 1]))
        for var in ds.data_vars:
            if var.startswith("nis_") and not var.endswith("_t"):
                acc.setdefault(var, RunAverage()).add(ds[f"{var}_t"].values, ds[var].values)
    aggregate, series, summaries = {}, {}, []
    for name, e in state.items():
        if not e["summaries"]:
            continue
        summaries += e["summaries"]
        aggregate[name] = _aggregate_estimator(e["summaries"], e["acc"], e["horizontal"], e["latency"])
        aggregate[name]["pos_rms_m_per_run"] = [s.get("pos_rms_m") for s in e["summaries"]]
        series[name] = dict(_series(e["acc"], e["first"], len(e["summaries"])), track=e["track"],
                            innovations=e["innovations"])
    summaries.sort(key=lambda s: (s["run"], spec.estimators.index(s["estimator"])))
    paired = []
    with_truth = [n for n in aggregate if aggregate[n]["truth"]]
    for metric in metrics.PAIRED_METRICS:
        for i, a in enumerate(with_truth):
            for b in with_truth[i + 1:]:
                ra = {s["run"]: s[metric] for s in state[a]["summaries"]}
                rb = {s["run"]: s[metric] for s in state[b]["summaries"]}
                common = sorted(set(ra) & set(rb))
                test = metrics.paired_test([ra[r] for r in common], [rb[r] for r in common])
                verdict = {"first better": f"{a} better",
                           "second better": f"{b} better"}.get(test["verdict"], test["verdict"])
                paired.append(dict(test, first=a, second=b, verdict=verdict, metric=metric))
    bounds = _aggregate_bounds(bound_runs)
    for name, a in aggregate.items():
        if bounds and name in MATCHING_BOUND and a["truth"]:
            a.update(_efficiency(state[name]["summaries"], bounds, MATCHING_BOUND[name]))
    return {"summaries": summaries, "aggregate": aggregate, "series": series, "paired": paired, "bounds": bounds}


def _aggregate_bounds(bound_runs):
    """kind -> the bound's RMS over runs (``pos_rms_m``, ``vel_rms_m_s``, ``att_rms_deg_U``),
    its per-run values (``per_run``: run -> pos RMS) and its curves for the figures (``t``,
    ``pos_drms_m``: sqrt of the run-averaged trace at each epoch); empty without bounds."""
    from ..bounds import KINDS

    if not bound_runs:
        return {}
    out = {}
    for kind in KINDS:
        key = kind.replace("-", "")
        col = lambda name: [s[f"{key}_{name}"] for s, _ in bound_runs]  # noqa: E731
        acc = RunAverage()
        for _, ds in bound_runs:
            acc.add(ds["bound_t"].values, np.sum(ds[f"{key}_pos_sigma_m"].values ** 2, axis=1))
        t, mean_var = acc.mean(len(bound_runs))
        out[kind] = {"runs": len(bound_runs), "pos_rms_m": _rms_over_runs(col("pos_rms_m")),
                     "vel_rms_m_s": _rms_over_runs(col("vel_rms_m_s")),
                     "att_rms_deg_U": _rms_over_runs(col("att_rms_deg_U")),
                     "per_run": {s["run"]: s[f"{key}_pos_rms_m"] for s, _ in bound_runs},
                     "t": t, "pos_drms_m": np.sqrt(mean_var)}
    return out


def _efficiency(summaries, bounds, kind, n_resamples=2000):
    """An estimator's efficiency: its position RMS over the runs divided by the bound's over
    the same runs, with a paired bootstrap 95 % interval (runs resampled; scipy's BCa)."""
    from scipy.stats import bootstrap

    per_run = bounds[kind]["per_run"]
    pairs = [(s["pos_rms_m"], per_run[s["run"]]) for s in summaries if s["run"] in per_run]
    est, bnd = (np.array(x, float) for x in zip(*pairs)) if pairs else (np.zeros(0), np.zeros(0))

    def ratio(e, b, axis=-1):
        return np.sqrt(np.mean(e**2, axis=axis) / np.mean(b**2, axis=axis))

    value, low, high = float(ratio(est, bnd)) if est.size else float("nan"), float("nan"), float("nan")
    if est.size >= 3:
        ci = bootstrap((est, bnd), ratio, paired=True, vectorized=True, n_resamples=n_resamples,
                       random_state=np.random.default_rng(0)).confidence_interval
        low, high = float(ci.low), float(ci.high)
    return {"efficiency_bound": kind, "efficiency": value, "efficiency_ci_low": low, "efficiency_ci_high": high}
