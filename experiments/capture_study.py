"""Capture study: which estimators converge from a large initial horizontal position error.

    python experiments/capture_study.py [--scenario FILE] [--sigmas-km 0.25,0.5,1,2,4,8]
        [--runs 20] [--seed 17] [--estimators LABELS] [--workers N] [--study-dir DIR] [--out DIR]
        [--max-minutes M] [--quick]

For each initial horizontal position sigma0 (``uncertainty.position_m``: the simulated initial
error is drawn with it and every estimator's prior is set by it, so truth and prior agree) and
each seeded run, simulates the scenario (default ``data/scenarios/map-matching.toml``: rough
field, 1-arcmin map, 1-mGal gravimeter, 90 min) and runs every estimator on the same stream:

- ``ekf``: the paper's 10-state EKF; ``ekffull``: the EKF with the factor graph's model
  (accelerometer biases and map error); ``isam2`` and ``fixedlag``: the online smoothers with
  the scenario's ``[estimator.graph]`` settings; ``batch``: the whole-run smoother started from
  dead reckoning; ``pmfbatch``: the whole-run smoother started from the point-mass filter's
  track; ``pmf``: the point-mass filter over the log-aided SINS's position offset;
  ``pmfekf`` and ``pmffixedlag``: the point-mass filter handing over to the EKF and to the
  fixed-lag smoother once its posterior is unimodal and compact.

Converged (:func:`gravnav_fg.metrics.capture`): over the last 30 min every East and North error
is smaller than one map cell and at least 90 % of the epochs lie inside the estimator's own
3-sigma ellipse. Per estimator and sigma0 the script prints the converged fraction, the RMS
over the last 30 min of the converged runs, the median time to converge and the wall time as a
ratio to real time, and writes ``capture.csv``, ``capture.json`` and ``capture.png`` (converged
fraction against sigma0) to ``--out``. Every (sigma0, run) is one task; its results are kept in
``--study-dir``, so a rerun resumes. Tasks go run by run (every sigma0 of run 0, then of run 1,
...), so ``--max-minutes M`` (start no task after M minutes, report the runs finished, and say
how many per sigma0) leaves every sigma0 with about as many runs.

Figures: ``figure: <label>_capture_km`` (the largest sigma0 with at least 90 % of runs
converged, 0 if none) for every estimator; ``figure: pmf_realtime_ratio`` (its run time over
the stream's duration, mean over all runs); ``figure: pmf_rms_to_filter_bound`` (the converged
point-mass filter's RMS over the last 30 min divided by the filtering posterior Cramer-Rao
bound's RMS over the same epochs, pooled over its converged runs); and, for the question
whether one gravity sample per 60 s still serves with the map error modelled,
``figure: bound_pos_rms_interval_<s>s_m`` for the scenario's gravity interval and for 1 s (the
filtering bound's position RMS over the last 30 min, mean over the runs).
``--quick``: sigma0 1 and 4 km, 3 runs, a 50-min stream. Exits 1 if no run could be measured.
"""

import concurrent.futures as cf
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from _common import RESULTS, SCENARIOS, add_study_options, argument_parser, parse, print_figure

from gravnav_fg import metrics
from gravnav_fg.bounds import posterior_bounds
from gravnav_fg.ekf.filter import ekf_config_from_scenario
from gravnav_fg.estimators import run_estimator
from gravnav_fg.provenance import code_version
from gravnav_fg.report.html import write_text_atomic
from gravnav_fg.scenario import parse_scenario, with_duration, with_value
from gravnav_fg.simulation import simulate
from gravnav_fg.start import estimator_scenario
from gravnav_fg.study.spec import file_key, run_seed

OUT = RESULTS / "capture_study"
OUT_QUICK = RESULTS / "capture_study_quick"
#: Estimator label -> (estimator name, [estimator.*] tables laid over the stream's).
VARIANTS = {
    "ekf": ("ekf", {}),
    "ekffull": ("ekf-full", {}),
    "isam2": ("isam2", {}),
    "fixedlag": ("fixed-lag", {}),
    "batch": ("batch", {"graph": {"batch_init": "dead-reckoning"}}),
    "pmfbatch": ("batch", {"graph": {"batch_init": "pmf"}}),
    "pmf": ("pmf", {}),
    "pmfekf": ("pmf-ekf", {}),
    "pmffixedlag": ("pmf-fixed-lag", {}),
}
#: The final window in which a run must stay converged, s.
WINDOW_S = 1800.0
#: A sigma0 is captured when at least this fraction of its runs converged.
CAPTURED_FRACTION = 0.9
QUICK_SIGMAS_KM = (1.0, 4.0)
QUICK_RUNS = 3
QUICK_DURATION_S = 3000.0


def run_task(text, source, sigma_km, seed, labels):
    """Simulate one run and run every estimator on it: {label: result}, plus the bounds."""
    scenario = parse_scenario(with_value(text, "uncertainty", "position_m", sigma_km * 1e3), source)
    stream, map_db = simulate(scenario, seed=seed)
    cell = metrics.map_cell_m(map_db, float(np.mean(stream.truth.lat)))
    duration = float(stream.truth.t[-1] - stream.truth.t[0])
    out = {}
    for label in labels:
        name, config = VARIANTS[label]
        started = time.perf_counter()
        sol = run_estimator(name, stream, map_db, config=config)
        wall = time.perf_counter() - started
        err = metrics.track_errors(sol.tracks[sol.primary], stream.truth)
        cap = metrics.capture(err, cell, WINDOW_S)
        out[label] = {"converged": cap.converged, "rms_m": cap.rms_m, "time_s": cap.time_s,
                      "inside_ellipse": cap.inside_ellipse, "realtime_ratio": duration / wall,
                      "iterations": sol.meta.get("iterations"), "batch_converged": sol.meta.get("converged")}
    interval = ekf_config_from_scenario(estimator_scenario(stream)).gravity_interval_s
    for key, override in (("bound_rms_m", None), ("bound_rms_1s_m", {"ekf": {"gravity_interval_s": 1.0}})):
        series = posterior_bounds(stream, map_db, scenario=estimator_scenario(stream, override))["filter"]
        late = series.t >= series.t[-1] - WINDOW_S
        out[key] = float(np.sqrt(np.mean(np.trace(series.pos_cov_m2[late], axis1=1, axis2=2))))
    out["gravity_interval_s"] = interval
    return out


def _task_path(study_dir, key):
    return Path(study_dir) / f"capture_{key}.json"


def run_all(text, source, sigmas_km, runs, seed, labels, study_dir, workers, max_minutes=None):
    """Every (sigma0, run) task, resumed from ``study_dir``: {(sigma_km, run): result}. With
    ``max_minutes``, tasks not started by then are left out (a rerun does them)."""
    Path(study_dir).mkdir(parents=True, exist_ok=True)
    version = code_version()
    tasks, results = {}, {}
    deadline = None if max_minutes is None else time.monotonic() + 60.0 * max_minutes
    for run in range(runs):
        for sigma in sigmas_km:
            key = file_key({"scenario": text, "sigma_km": sigma, "seed": run_seed(seed, run), "labels": labels,
                            "code": version})
            path = _task_path(study_dir, key)
            if path.exists():
                results[(sigma, run)] = json.loads(path.read_text())
            else:
                tasks[(sigma, run)] = (key, (text, source, sigma, run_seed(seed, run), labels))
    from tqdm import tqdm

    pending, slots = list(tasks.items()), workers or os.cpu_count() or 1
    with cf.ProcessPoolExecutor(max_workers=slots) as pool, tqdm(total=len(tasks), desc="capture", unit="run") as bar:
        running = {}
        while pending or running:   # a task is submitted only when a worker is free, so the deadline holds
            while pending and len(running) < slots and (deadline is None or time.monotonic() < deadline):
                item, (key, args) = pending.pop(0)
                running[pool.submit(run_task, *args)] = (item, key)
            if not running:
                break
            done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
            for future in done:
                item, key = running.pop(future)
                results[item] = future.result()
                write_text_atomic(json.dumps(results[item]), _task_path(study_dir, key))
                bar.update(1)
    if pending:
        print(f"--max-minutes {max_minutes:g} reached: {len(pending)} tasks not started", file=sys.stderr)
    return results


def summarize(results, sigmas_km, labels):
    """Rows per (label, sigma0): converged fraction, RMS and time to converge of the converged
    runs, mean real-time ratio."""
    rows = []
    for label in labels:
        for sigma in sigmas_km:
            runs = [r[label] for (s, _), r in sorted(results.items()) if s == sigma]
            if not runs:
                continue
            conv = [r for r in runs if r["converged"]]
            rows.append({"estimator": label, "sigma0_km": sigma, "runs": len(runs),
                         "converged_fraction": len(conv) / len(runs),
                         "rms_after_m": float(metrics.rms([r["rms_m"] for r in conv])) if conv else float("nan"),
                         "time_to_converge_s": float(np.median([r["time_s"] for r in conv])) if conv else float("nan"),
                         "realtime_ratio": float(np.mean([r["realtime_ratio"] for r in runs]))})
    return rows


def capture_km(rows, label):
    """The largest sigma0 (km) at which ``label`` converged in at least :data:`CAPTURED_FRACTION`
    of the runs (0 if none)."""
    ok = [r["sigma0_km"] for r in rows if r["estimator"] == label and r["converged_fraction"] >= CAPTURED_FRACTION]
    return max(ok, default=0.0)


def plot(rows, labels, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    markers, styles = "osD^vP*Xh<>", ("-", "--", "-.", ":")
    for i, label in enumerate(labels):       # each its own marker and line style: equal fractions overlap
        sub = [r for r in rows if r["estimator"] == label]
        ax.plot([r["sigma0_km"] for r in sub], [r["converged_fraction"] for r in sub], label=label,
                marker=markers[i % len(markers)], ls=styles[i % len(styles)], ms=9 - 0.5 * i, alpha=0.85)
    ax.axhline(CAPTURED_FRACTION, color="0.6", lw=0.8, ls="--")
    ax.set_xscale("log")
    sigmas = sorted({r["sigma0_km"] for r in rows})
    ax.set_xticks(sigmas, [f"{s:g}" for s in sigmas])
    ax.minorticks_off()
    ax.set_xlabel("initial horizontal position sigma0 (km)")
    ax.set_ylabel("converged fraction")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(f"Capture: last {WINDOW_S / 60:.0f} min inside one map cell and the own 3-sigma ellipse")
    ax.legend(fontsize=8, ncol=1, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def main(argv=None):
    parser = argument_parser(__doc__, f"sigma0 {', '.join(f'{s:g}' for s in QUICK_SIGMAS_KM)} km, {QUICK_RUNS} "
                                      f"runs, {QUICK_DURATION_S / 60:.0f}-min stream", seed=17)
    parser.add_argument("--scenario", type=Path, default=SCENARIOS / "map-matching.toml")
    parser.add_argument("--sigmas-km", default="0.25,0.5,1,2,4,8", help="comma-separated sigma0 values (km)")
    add_study_options(parser, "capture_study", runs=20, estimators=",".join(VARIANTS), out=OUT, out_quick=OUT_QUICK)
    parser.add_argument("--max-minutes", type=float, help="start no task after this many minutes; report the runs done")
    args = parse(parser, argv, OUT, OUT_QUICK)
    labels = [s.strip() for s in args.estimators.split(",") if s.strip()]
    unknown = [s for s in labels if s not in VARIANTS]
    if unknown:
        parser.error(f"--estimators: unknown {', '.join(unknown)} (expected some of {', '.join(VARIANTS)})")
    sigmas = QUICK_SIGMAS_KM if args.quick else tuple(float(s) for s in args.sigmas_km.split(","))
    runs = min(args.runs, QUICK_RUNS) if args.quick else args.runs
    text = args.scenario.read_text()
    if args.quick:
        text = with_duration(text, QUICK_DURATION_S, str(args.scenario))
    results = run_all(text, str(args.scenario), sigmas, runs, args.seed, labels, args.study_dir, args.workers,
                      args.max_minutes)
    if not results:
        print("no run could be measured", file=sys.stderr)
        return 1
    done = {sigma: sum(s == sigma for s, _ in results) for sigma in sigmas}
    print("runs per sigma0: " + ", ".join(f"{s:g} km {n}" for s, n in done.items())
          + ("" if set(done.values()) == {runs} else f" (of {runs}: a rerun resumes)"))
    rows = summarize(results, sigmas, labels)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"{'estimator':10s} {'sigma0 km':>9s} {'converged':>9s} {'RMS m':>8s} {'t_conv s':>8s} {'x real':>8s}")
    for r in rows:
        print(f"{r['estimator']:10s} {r['sigma0_km']:9g} {r['converged_fraction']:9.2f} {r['rms_after_m']:8.1f} "
              f"{r['time_to_converge_s']:8.0f} {r['realtime_ratio']:8.0f}")
    with open(args.out / ".capture.csv.tmp", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (args.out / ".capture.csv.tmp").replace(args.out / "capture.csv")
    write_text_atomic(json.dumps({"rows": rows, "runs_asked": runs, "runs_done": {f"{s:g}": n for s, n in done.items()}, "seed": args.seed, "scenario": args.scenario.name,
                                  "window_s": WINDOW_S, "quick": args.quick}, indent=1), args.out / "capture.json")
    plot(rows, labels, args.out / "capture.png")
    for label in labels:
        print_figure(f"{label}_capture_km", capture_km(rows, label), "km")
    all_runs = list(results.values())
    if "pmf" in labels:
        print_figure("pmf_realtime_ratio", np.mean([r["pmf"]["realtime_ratio"] for r in all_runs]), "x")
        conv = [r for r in all_runs if r["pmf"]["converged"]]
        if conv:
            ratio = metrics.rms([r["pmf"]["rms_m"] for r in conv]) / metrics.rms([r["bound_rms_m"] for r in conv])
            print_figure("pmf_rms_to_filter_bound", ratio, "x")
    interval = all_runs[0]["gravity_interval_s"]
    print_figure(f"bound_pos_rms_interval_{interval:g}s_m", np.mean([r["bound_rms_m"] for r in all_runs]), "m")
    print_figure("bound_pos_rms_interval_1s_m", np.mean([r["bound_rms_1s_m"] for r in all_runs]), "m")
    print(f"wrote {args.out / 'capture.csv'}, capture.json, capture.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
