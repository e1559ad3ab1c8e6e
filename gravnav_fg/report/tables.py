"""A study's aggregate as tables: accuracy (with the bounds' rows), efficiency, consistency and
cost, and the paired tests. Each table is (title, header, rows) for the HTML and Markdown writers."""

from .. import metrics

#: (column title, aggregate key, scale) of the summary table; rows are estimators.
TRUTH_COLUMNS = (
    ("pos RMS [m]", "pos_rms_m", 1.0), ("pos RMS [cells]", "pos_rms_cells", 1.0), ("CEP50 [m]", "pos_cep50_m", 1.0),
    ("CEP95 [m]", "pos_cep95_m", 1.0), ("final pos [m]", "pos_final_m", 1.0), ("max pos [m]", "pos_max_m", 1.0),
    ("vel RMS [m/s]", "vel_rms_m_s", 1.0), ("att RMS E [deg]", "att_rms_deg_E", 1.0),
    ("att RMS N [deg]", "att_rms_deg_N", 1.0), ("att RMS U [deg]", "att_rms_deg_U", 1.0),
    *((f"NEES {g.name.replace('_', ' ')} inside", f"nees_{g.name}_inside", 1.0) for g in metrics.NEES_GROUPS),
)
#: The consistency columns at the end of :data:`TRUTH_COLUMNS`.
N_NEES_COLUMNS = len(metrics.NEES_GROUPS)
COST_COLUMNS = (
    ("wall [s]", "wall_s", 1.0), ("x real time", "realtime_ratio", 1.0), ("warm-up [s]", "warmup_s", 1.0), ("peak RSS [MB]", "peak_rss_mb", 1.0),
    ("peak increase [MB]", "peak_increase_mb", 1.0), ("latency p50 [ms]", "latency_p50_ms", 1.0),
    ("latency p99 [ms]", "latency_p99_ms", 1.0),
)


#: Title of the efficiency table.
EFFICIENCY_TITLE = "Efficiency: position RMS over the matching posterior Cramer-Rao bound"


def summary_tables(aggregate, bounds=None):
    """The per-estimator summary as a list of (title, header, rows): accuracy (only with
    truth; with ``bounds``, one row per bound), the efficiencies (with ``bounds``), then
    consistency and cost."""
    truth = any(a["truth"] for a in aggregate.values())
    kinds = sorted({k[4:-7] for a in aggregate.values() for k in a if k.startswith("nis_") and k.endswith("_inside")})
    second = (TRUTH_COLUMNS[-N_NEES_COLUMNS:] if truth else ()) + tuple((f"NIS {k} inside", f"nis_{k}_inside", 1.0)
                                                                        for k in kinds) + COST_COLUMNS
    tables = [("Accuracy", TRUTH_COLUMNS[:-N_NEES_COLUMNS])] if truth else []
    tables.append(("Consistency and cost", second))
    out = [(title, ["estimator", "runs"] + [c[0] for c in columns],
            [[name, a["runs"]] + [float(a.get(key, float("nan"))) * scale for _, key, scale in columns]
             for name, a in aggregate.items()]) for title, columns in tables]
    if truth and bounds:
        columns = TRUTH_COLUMNS[:-N_NEES_COLUMNS]
        out[0][2].extend([f"bound: {kind}", b["runs"]] + [float(b.get(key, float("nan"))) * scale
                                                           for _, key, scale in columns]
                         for kind, b in bounds.items())
        rows = [[name, a["runs"], a["efficiency_bound"], a["efficiency"], a["efficiency_ci_low"],
                 a["efficiency_ci_high"]] for name, a in aggregate.items() if "efficiency" in a]
        out.insert(1, (EFFICIENCY_TITLE, ["estimator", "runs", "bound", "efficiency", "95 % CI low",
                                          "95 % CI high"], rows))
    return out


def paired_table(paired, metric):
    """(header, rows) of the paired tests on one of :data:`gravnav_fg.metrics.PAIRED_METRICS`."""
    header = ["first", "second", "test", "pairs", f"median diff [{metrics.PAIRED_METRICS[metric]}]", "first wins", "p-value",
              "verdict (p < 0.05)"]
    return header, [[p["first"], p["second"], p["test"], p["n"], p["median_diff"], p["first_wins"], p["p_value"],
                     p["verdict"]] for p in paired if p["metric"] == metric]


#: Titles of the paired-test tables, per metric.
PAIRED_TITLES = {"pos_rms_m": "Paired comparison of per-run position RMS",
                 "vel_rms_m_s": "Paired comparison of per-run velocity RMS",
                 "att_rms_deg_U": "Paired comparison of per-run heading RMS"}
