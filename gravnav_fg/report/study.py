"""A study's report: report.html, summary.md, metrics.csv, metrics.json and the figures."""

import json
from pathlib import Path

import numpy as np

from .. import metrics
from ..estimators import REFERENCE
from ..scenario import parse_scenario
from .html import markdown_table, write_html, write_text_atomic
from .tables import PAIRED_TITLES, paired_table, summary_tables


def _flat(summary):
    row = {k: v for k, v in summary.items() if not isinstance(v, dict)}
    row.update({f"counter_{k}": v for k, v in summary.get("counters", {}).items()})
    return row


def write_metrics_files(out, agg, made_by=None):
    """``metrics.csv`` (one row per run and estimator, then one ``run = all`` row per
    estimator and per bound, ``estimator = bound: <kind>``) and ``metrics.json`` (with
    ``made_by``, the :func:`provenance` dict, and the bounds' scalars), written atomically."""
    import csv
    import io

    bounds = {kind: {k: v for k, v in b.items() if k not in ("t", "pos_drms_m")}
              for kind, b in agg.get("bounds", {}).items()}
    rows = [_flat(s) for s in agg["summaries"]]
    rows += [dict(_flat({k: v for k, v in a.items() if k != "pos_rms_m_per_run"}), run="all", estimator=name)
             for name, a in agg["aggregate"].items()]
    rows += [dict(_flat(b), run="all", estimator=f"bound: {kind}") for kind, b in bounds.items()]
    fields = ["run", "estimator"] + sorted({k for r in rows for k in r} - {"run", "estimator"})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(buf.getvalue(), Path(out) / "metrics.csv")
    doc = {"made_by": made_by or {}, **{k: agg[k] for k in ("aggregate", "paired", "summaries")}, "bounds": bounds}
    write_text_atomic(json.dumps(doc, indent=1, default=float), Path(out) / "metrics.json")


def study_figures(agg, directory, first_run=None):
    """Write the study's PNG figures; returns a list of (path, caption). ``first_run()``
    returns run 0's (stream, map database), for the map figure."""
    from ..gravity.plots import plot_map, track_lon_on_map
    from . import figures

    directory = Path(directory)
    aggregate, series = agg["aggregate"], agg["series"]
    names = list(aggregate)
    aided = [n for n in names if n != REFERENCE] or names
    out = []
    truth = [n for n in aided if aggregate[n]["truth"]]
    for kind, label in (("pos_m", "position"), ("vel_m_s", "velocity"), ("att_rad", "attitude")):
        plotted = {n: series[n][kind] for n in truth if kind in series[n]}
        if plotted:
            path = figures.plot_errors(plotted, kind, directory / f"errors_{label}.png", title=f"{label} error")
            out.append((path, f"{label.capitalize()} error versus time, one row per estimator: run 0, the "
                              f"estimator's mean ±1σ and the ±RMS over {max(aggregate[n]['runs'] for n in truth)} "
                              f"runs ({REFERENCE} left out)."))
    try:
        if first_run is None:
            raise ValueError("no run to draw")
        stream, map_db = first_run()
    except Exception as exc:  # noqa: BLE001 -- the figure is optional; say why it is missing
        out.append((None, f"map figure not drawn: {type(exc).__name__}: {exc}"))
    else:
        tracks = {"true": (stream.truth.lat, stream.truth.lon)} if stream.truth is not None else {}
        tracks.update((n, series[n]["track"]) for n in names)
        ref = tracks.get("true") or next(iter(tracks.values()))
        lat, lon = np.rad2deg(ref[0]), np.rad2deg(track_lon_on_map(map_db, ref[1]))
        pad = max(0.05, 0.15 * max(np.ptp(lat), np.ptp(lon)))
        extent = (lat.min() - pad, lat.max() + pad, lon.min() - pad, lon.max() + pad)
        path = plot_map(map_db, tracks=tracks, path=directory / "map_tracks.png", extent=extent, show_cells=True,
                        title="map database with run 0's tracks")
        out.append((path, "Map database (cells outlined) with run 0's true and estimated tracks."))
    for g in sorted(metrics.NEES_GROUPS, key=lambda g: g.name != "pos"):      # position first
        key = f"nees_{g.name}"
        nees = {n: series[n][key] for n in names if key in series[n] and series[n][key][0].size}
        if nees:
            m = min(aggregate[n]["runs"] for n in nees)
            path = figures.plot_consistency(nees, metrics.chi2_band(g.dof, m),
                                            directory / f"nees_{g.label.replace(' ', '_')}.png",
                                            f"run-averaged {g.label} NEES ({m} runs, {g.dof} dof)", "NEES")
            out.append((path, f"{g.label.capitalize()} NEES averaged over runs with the {m}-run 95 % chi-square "
                              "band (epochs with the estimator's covariance)."))
    kinds = sorted({k[4:] for n in names for k in series[n] if k.startswith("nis_")})
    why = {REFERENCE: "the free-inertial reference has no measurements",
           "batch": "a batch smoother has no prediction step, hence no innovations"}

    def left_out(what, kind, shown):
        """Caption sentences naming the estimators missing from a figure of ``kind`` and why."""
        return "".join(f" {n}: no {kind} {what} ({why.get(n, f'no {kind} innovations recorded')})."
                       for n in names if n not in shown)

    for kind in kinds:
        nis = {n: series[n][f"nis_{kind}"] for n in names if series[n].get(f"nis_{kind}", (np.zeros(0),))[0].size}
        if not nis:
            continue
        m = min(aggregate[n]["runs"] for n in nis)
        dof = aggregate[next(iter(nis))][f"nis_{kind}_dof"]
        path = figures.plot_consistency(nis, metrics.chi2_band(dof, m), directory / f"nis_{kind}.png",
                                        f"run-averaged {kind} NIS ({m} runs, {dof} dof)", "NIS")
        out.append((path, f"{kind.capitalize()} NIS averaged over runs with the {m}-run 95 % chi-square band."
                          + left_out("NIS", kind, nis)))
    if not truth:
        for kind, unit, scale in (("gravity", "mGal", 1e5), ("log", "m/s", 1.0)):
            inn = {n: series[n]["innovations"][kind] for n in names
                   if len(series[n]["innovations"].get(kind, ((),))[0])}
            if inn:
                path = figures.plot_innovations(inn, directory / f"innovations_{kind}.png",
                                                f"run 0 {kind} innovations", unit, scale)
                out.append((path, f"Run 0's {kind} innovations with their predicted ±2σ, one row per estimator."
                                  + left_out("innovations", kind, inn)))
    bounds = agg.get("bounds") or {}
    curves = {n: (series[n]["pos_m"]["t"], np.sqrt(np.sum(series[n]["pos_m"]["spread"] ** 2, axis=1)))
              for n in truth if "pos_m" in series[n]}
    if bounds and curves:
        runs = min(b["runs"] for b in bounds.values())
        path = figures.plot_rms_with_bounds(curves, {k: (b["t"], b["pos_drms_m"]) for k, b in bounds.items()},
                                            directory / "bounds_position.png",
                                            f"horizontal position RMS over runs and its lower bounds ({runs} runs)",
                                            "position [m]")
        out.append((path, "Each estimator's horizontal position RMS over the runs at each epoch, with the "
                          "filtering, fixed-lag and smoothing posterior Cramer-Rao bounds of the estimators' model "
                          "(evaluated along each run's true trajectory, RMS over the runs)."))
    boxes = {n: [v for v in aggregate[n]["pos_rms_m_per_run"] if v is not None] for n in truth}
    if boxes:
        path = figures.plot_boxes(boxes, directory / "pos_rms_box.png", "per-run horizontal position RMS",
                                  "position RMS [m]")
        out.append((path, "Per-run horizontal position RMS of each estimator."))
    path = figures.plot_bars({n: aggregate[n]["realtime_ratio"] for n in names}, directory / "cost_realtime.png",
                             "speed (ratio to real time, higher is faster)", "x real time", log=True)
    out.append((path, "Cost: simulated duration divided by wall time (mean over runs)."))
    path = figures.plot_bars({n: aggregate[n]["peak_increase_mb"] for n in names}, directory / "cost_memory.png",
                             f"peak memory increase ({aggregate[names[0]]['memory_method']})", "MB")
    out.append((path, "Cost: largest increase of the worker's resident set during one estimator run."))
    return out


#: The files of a study's report (besides its ``figures/`` folder).
REPORT_FILES = ("report.html", "summary.md", "metrics.json", "metrics.csv")


def publish_report(study_dir, out):
    """Copy a study's report (:data:`REPORT_FILES` and ``figures/``) from ``study_dir`` to
    ``out``, e.g. the committed results of an experiment script."""
    import shutil

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in REPORT_FILES:
        shutil.copy2(Path(study_dir) / name, out / name)
    shutil.copytree(Path(study_dir) / "figures", out / "figures", dirs_exist_ok=True)


def _made_by(spec):
    """One sentence: the command line, commit and code version that wrote the report."""
    p = dict(spec.provenance)
    if not p:
        return f"Code {spec.code_version}."
    commit = f"commit {p['git_commit']}, " if p.get("git_commit") else "not a git checkout, "
    return f"Made by `{p['command']}` ({commit}code {p['code_version']}, Python {p['python']})."


def _description(spec):
    if spec.recorded:
        return (f"Reprocessing of {spec.n_runs} stream file(s) (no simulation); estimators: "
                f"{', '.join(spec.estimators)}; code {spec.code_version}.")
    scenario = parse_scenario(spec.scenario_text, spec.scenario_source)
    return (f"Scenario {scenario.name} ({spec.scenario_source}, {scenario.duration_s:g} s), {spec.runs} Monte Carlo "
            f"runs, study seed {spec.seed} (run seeds from SeedSequence([seed, run])), estimators "
            f"{', '.join(spec.estimators)}, fixed-lag window {spec.lag_s:g} s, code {spec.code_version}. "
            "Every estimator of a run read the same stream file (SHA-256 recorded in each solution).")


METHOD_NOTES = (
    "Errors are estimate minus truth at each estimator's primary track epochs (EKF: filtered; fixed-lag: "
    "estimate at the lag; iSAM2 and batch: smoothed). RMS columns are the RMS over runs and epochs; max is the "
    "maximum over runs; final the RMS over runs of the last epoch; CEPs pool every epoch of every run. NEES (of "
    "attitude, 3 dof; horizontal velocity and position, 2 dof each; body-frame gyro and accelerometer biases, 3 dof "
    "each, where the estimator has those states) and NIS are averaged over runs and compared "
    "with the 95 % chi-square band of the run average (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4.2); 'inside' "
    "is the fraction of epochs inside. The true bias is the simulated IMU's equivalent bias: every systematic "
    "error of the measured rate (bias, random constant, Gauss-Markov error, and scale factor and misalignment "
    "acting on the true rate, which no estimator models). The band assumes independent runs: errors shared by every run (the field "
    "and map, a scenario's deterministic sensor biases) make it approximate. NIS uses every innovation, gated "
    "ones included. Paired tests: per-run differences of position, velocity and heading RMS, Wilcoxon "
    "signed-rank (scipy) with >= 6 non-zero pairs, else the sign test; a winner is named only when p < 0.05, "
    "each comparison on its own (no correction for the number of pairs and metrics tested). Latency is per "
    "update (batch: per outer iteration). Bounds: the posterior Cramer-Rao bounds (Tichavsky, Muravchik & "
    "Nehorai 1998) of the model ekf-full and the smoothers carry (attitude, velocity, position, gyro and "
    "accelerometer biases, map error), evaluated along each run's true trajectory with the map gradient at "
    "the true position; their RMS is sqrt of the mean over runs and epochs of the horizontal position "
    "variance. Efficiency: an estimator's position RMS over its matching bound's (filters: filtering bound; "
    "fixed-lag: fixed-lag bound at its lag_s, though it reports a keyframe floor(lag_s / dt_kf_s) - 1 keyframes "
    "after it, e.g. 55 s for 60 s at 5-s keyframes; isam2 and batch: smoothing bound), with a paired bootstrap "
    "95 % interval over the runs (BCa). Where the simulation departs from that model (biases shared by every "
    "run, scale factors and misalignments, the map's true error field, nonlinearity) an estimator can lie "
    "above or below it."
)


def write_study_report(spec, agg, failures=(), first_run=None):
    """Write report.html, summary.md, metrics.csv, metrics.json and the figures (run 0's
    map figure from ``first_run()``, see :func:`study_figures`); print nothing. Returns the
    report.html path."""

    out = Path(spec.out)
    write_metrics_files(out, agg, dict(spec.provenance))
    if not agg["aggregate"]:
        blocks = [("p", _description(spec)), ("p", _made_by(spec)), ("p", "No results: every task failed.")]
        figs = []
    else:
        figs = study_figures(agg, out / "figures", first_run)
        blocks = [("p", _description(spec)), ("p", _made_by(spec))]
        for title, header, rows in summary_tables(agg["aggregate"], agg.get("bounds")):
            blocks += [("h2", title), ("table", (header, rows))]
        if agg["paired"]:
            for metric in metrics.PAIRED_METRICS:
                blocks += [("h2", PAIRED_TITLES[metric]), ("table", paired_table(agg["paired"], metric))]
        if not any(a["truth"] for a in agg["aggregate"].values()):
            blocks.append(("p", "The streams carry no truth: accuracy and NEES are left out; innovations, NIS and "
                                "tracks are shown instead."))
        blocks.append(("h2", "Figures"))
        blocks += [("figure", f) if f[0] is not None else ("p", f[1]) for f in figs]
        per_run_keys = ["pos_rms_m", "pos_final_m", "vel_rms_m_s", "wall_s", "realtime_ratio"]
        run_rows = [[s["run"], s["estimator"]] + [float(s.get(k, float("nan"))) for k in per_run_keys]
                    + [s["stream_sha256"][:16]] for s in agg["summaries"]]
        blocks.append(("details", ("Per-run metrics", [("table", (["run", "estimator"] + per_run_keys + ["stream sha256"],
                                                                  run_rows))])))
    if failures:
        blocks += [("h2", "Failed tasks (retried on the next call)"),
                   ("table", (["run", "estimator", "error"], [[f["run"], f["estimator"], f["error"]] for f in failures]))]
    blocks += [("h2", "Methods"), ("p", METHOD_NOTES)]
    title = "gravnav_fg comparison study"
    report = write_html(out / "report.html", title, blocks)
    md = [f"# {title}", "", _description(spec), "", _made_by(spec), ""]
    if agg["aggregate"]:
        for title, header, rows in summary_tables(agg["aggregate"], agg.get("bounds")):
            md += [f"## {title}", "", markdown_table(header, rows), ""]
    if agg["paired"]:
        for metric in metrics.PAIRED_METRICS:
            md += [f"## {PAIRED_TITLES[metric]}", "", markdown_table(*paired_table(agg["paired"], metric)), ""]
    md += [f"![{caption}](figures/{Path(path).name})" for path, caption in figs if path is not None]
    if failures:
        md += ["", "## Failed tasks", ""] + [f"- run {f['run']} {f['estimator']}: {f['error']}" for f in failures]
    md += ["", METHOD_NOTES, ""]
    write_text_atomic("\n".join(md), out / "summary.md")
    return report
