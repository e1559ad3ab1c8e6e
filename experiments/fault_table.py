"""Fault table (issue 7): every sensor/map fault, every estimator, with and without the fault.

For each fault a shortened paper-nav-grade run (60 min; ``--quick`` 20 min) is simulated with
and without it (same run seed, so every other noise realization is shared) and every estimator
of :mod:`gravnav_fg.estimators` runs on both, the smoother modes also with the Cauchy kernel
(``isam2+cauchy``, ...; their default is the paper's Gaussian model). Each estimator run happens in a forked child
process with a time limit, so a crash or a hang is reported in the table ('crashed: <error>',
'timed out after N s') instead of stopping the study; after a time-out that estimator is not
tried again (the rows say so).

Faults (times scale with the duration D):

==================  =============================================================================
log_dropout         no log for 0.25 D from 0.3 D
gravimeter_dropout  no gravimeter for 0.25 D from 0.3 D
gravimeter_outlier  +-200 mGal outliers at 0.5 Hz over 0.5 D from 0.2 D
gravimeter_step     +30 mGal from 0.5 D on
sea_current         unknown current 0.3 m/s east, -0.2 m/s north (ENU log biased by it)
imu_gap             no IMU data for 60 s (30 s with --quick) from 0.3 D
map_offset          map database 10 mGal too high ([map] offset_mgal)
map_shift           map database misregistered 1 km north, 1 km east ([map] shift_*_m)
map_crop            out-and-back track (north 0.45 D, turn round, back); the map is cropped
                    half-way along the outbound leg, so the track leaves it and comes back; the
                    no-fault run sails the same track on the full map
==================  =============================================================================

Writes ``experiments/results/fault_table.md`` (``--quick``: ``experiments/results/quick/``) and prints ``figure: ekf_pos_rms_<fault>_m``
lines (and ``ekf_pos_rms_baseline_m``). Exits 1 if an EKF run, or any estimator's run without a
fault, could not be measured.
"""

import json
import multiprocessing
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from _common import PAPER_SCENARIO, RESULTS, argument_parser, print_figure

from gravnav_fg import metrics
from gravnav_fg.estimators import AIDED, run_estimator
from gravnav_fg.scenario import parse_scenario, with_duration
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.trajectory import generate_truth
#: The smoother modes again with the Cauchy kernel on gravity and log factors (default: none).
ROBUST = ("isam2+cauchy", "fixed-lag+cauchy", "batch+cauchy")
#: Counters shown in the table (those that count rejected or skipped data).
SHOWN = ("rejected", "outside", "gap", "solver")


def straight_text(duration_s):
    """The paper-nav-grade scenario shortened to ``duration_s``."""
    return with_duration(PAPER_SCENARIO.read_text(), duration_s, str(PAPER_SCENARIO))


def out_and_back_text(duration_s):
    """Paper sensors on a track heading north for 0.45 D, turning round (2 min), and back."""
    text = straight_text(duration_s).replace("heading_deg = 45.0", "heading_deg = 0.0")
    return text.replace(f'[[segment]]\nkind = "cruise"\nduration_s = {duration_s}',
                        f'[[segment]]\nkind = "cruise"\nduration_s = {0.45 * duration_s}\n'
                        '[[segment]]\nkind = "turn"\nrate_deg_s = 1.5\nduration_s = 120.0\n'
                        f'[[segment]]\nkind = "cruise"\nduration_s = {duration_s}')


def faults(duration_s, quick):
    """fault name -> (track kind, TOML text to add, (old, new) replacement or None)."""
    d = duration_s
    return {
        "log_dropout": ("straight", f"[[faults.log_dropout]]\nstart_s = {0.3 * d}\nduration_s = {0.25 * d}\n", None),
        "gravimeter_dropout": ("straight", f"[[faults.gravimeter_dropout]]\nstart_s = {0.3 * d}\n"
                                           f"duration_s = {0.25 * d}\n", None),
        "gravimeter_outlier": ("straight", f"[[faults.gravimeter_outlier]]\nstart_s = {0.2 * d}\nduration_s = {0.5 * d}\n"
                                           "rate_hz = 0.5\nmagnitude_mgal = 200.0\n", None),
        "gravimeter_step": ("straight", f"[[faults.gravimeter_step]]\nstart_s = {0.5 * d}\nmagnitude_mgal = 30.0\n", None),
        "sea_current": ("straight", "[faults.sea_current]\neast_m_s = 0.3\nnorth_m_s = -0.2\n", None),
        "imu_gap": ("straight", f"[[faults.imu_gap]]\nstart_s = {0.3 * d}\nduration_s = {30.0 if quick else 60.0}\n", None),
        "map_offset": ("straight", "", ("[map]\n", "[map]\noffset_mgal = 10.0\n")),
        "map_shift": ("straight", "", ("[map]\n", "[map]\nshift_north_m = 1000.0\nshift_east_m = 1000.0\n")),
        "map_crop": ("out-and-back", f"[faults.map_crop]\nlat_max_deg = {crop_latitude(d)}\n", None),
    }


def crop_latitude(duration_s, resolution_deg=0.05, lat0_deg=30.7, speed_m_s=20.0):
    """``lat_max_deg`` of the map crop: the nine-point gradient (one node in from the last
    node) ends on the first map node at or north of half the out-and-back track's reach."""
    reach_deg = speed_m_s * 0.45 * duration_s / 111_000.0
    valid_to = np.ceil((lat0_deg + 0.5 * reach_deg) / resolution_deg) * resolution_deg
    return round(float(valid_to + resolution_deg + 0.001), 4)


def summarize(solution, stream):
    """Finished-run summary: horizontal position RMS (m), shown counters, wall time."""
    err = metrics.track_errors(solution.tracks[solution.primary], stream.truth)
    rms = float(np.sqrt(np.mean(err.horizontal_m ** 2)))
    shown = {k: v for k, v in solution.counters.items() if any(s in k for s in SHOWN)}
    return {"finished": bool(np.isfinite(rms)), "rms_m": rms, "counters": shown, "wall_s": solution.wall_time_s}


def _child(conn, name, stream, map_db):
    try:
        estimator, _, kernel = name.partition("+")       # e.g. "batch+cauchy": [estimator.graph] robust = "cauchy"
        config = {"graph": {"robust": kernel}} if kernel else None
        result = summarize(run_estimator(estimator, stream, map_db, config=config), stream)
    except Exception as exc:  # noqa: BLE001 -- reported in the table, with the traceback on stderr
        traceback.print_exc()
        result = {"finished": False, "error": f"crashed: {type(exc).__name__}: {exc}"}
    conn.send_bytes(json.dumps(result).encode())
    conn.close()


def run_limited(name, stream, map_db, timeout_s):
    """Run one estimator in a forked child; a summary dict, or an error after a crash/time-out."""
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, name, stream, map_db))
    started = time.perf_counter()
    proc.start()
    child.close()
    if parent.poll(timeout_s):
        try:
            result = json.loads(parent.recv_bytes().decode())
        except EOFError:
            result = {"finished": False, "error": "crashed: the process died"}
    else:
        result = {"finished": False, "error": f"timed out after {timeout_s:.0f} s"}
        proc.terminate()
    proc.join(10)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if proc.exitcode not in (0, None) and "error" not in result:
        result = {"finished": False, "error": f"crashed: exit code {proc.exitcode}"}
    result.setdefault("wall_s", time.perf_counter() - started)
    return result


def graph_available():
    """None if the graph estimators import, else the import error text."""
    try:
        import gravnav_fg.graph.modes  # noqa: F401
    except Exception as exc:  # noqa: BLE001
        return f"crashed: cannot import gravnav_fg.graph.modes: {type(exc).__name__}: {exc}"
    return None


def _cell(result, key):
    if not result.get("finished"):
        return "-"
    return f"{result[key]:.0f}"


def _counters(result):
    if not result.get("finished"):
        return result.get("error", "")
    return ", ".join(f"{k} {v:.0f}" if isinstance(v, float) else f"{k} {v}" for k, v in result["counters"].items())


def main(argv=None):
    parser = argument_parser(__doc__, "20-min runs (default 60 min)", seed=1)
    parser.add_argument("--estimators", default=",".join(AIDED + ROBUST),
                        help=f"comma-separated subset of {', '.join(AIDED)}, a graph mode with '+huber' or"
                             " '+cauchy' for its robust kernel (default: all, and the smoothers with Cauchy)")
    parser.add_argument("--timeout-s", type=float, default=None,
                        help="limit per estimator run (default 600 s, 240 s with --quick)")
    parser.add_argument("--only", help="comma-separated subset of the faults")
    parser.add_argument("--out", type=Path, help="table to write (default experiments/results/fault_table.md, with "
                                                 "--quick experiments/results/quick/fault_table.md)")
    args = parser.parse_args(argv)
    args.out = args.out or RESULTS / ("quick" if args.quick else "") / "fault_table.md"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    duration = 1200.0 if args.quick else 3600.0
    timeout = args.timeout_s or (240.0 if args.quick else 600.0)
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    table = faults(duration, args.quick)
    if args.only:
        table = {k: table[k] for k in args.only.split(",")}
    graph_error = graph_available()

    tracks = {"straight": straight_text(duration), "out-and-back": out_and_back_text(duration)}
    shared, baselines, rows, given_up = {}, {}, [], {}

    def estimate(label, stream, map_db):
        out = {}
        for name in names:
            if name != "ekf" and graph_error:
                out[name] = {"finished": False, "error": graph_error}
            elif name in given_up:
                out[name] = {"finished": False, "error": f"not run: timed out on {given_up[name]}"}
            else:
                out[name] = run_limited(name, stream, map_db, timeout)
                if out[name].get("error", "").startswith("timed out"):
                    given_up[name] = label
            out[name].setdefault("wall_s", 0.0)
            print(f"  {label:20s} {name:10s} {out[name].get('rms_m', float('nan')):8.1f} m  "
                  f"{_counters(out[name])}  ({out[name]['wall_s']:.1f} s)", flush=True)
        return out

    for fault, (track, extra, replace) in table.items():
        text = tracks[track]
        if track not in shared:
            scenario = parse_scenario(text, f"{track}.toml")
            truth = generate_truth(scenario)
            fm = build_field_and_map(scenario, truth)
            stream, map_db = simulate(scenario, args.seed, field_and_map=fm, truth=truth)
            shared[track] = truth
            print(f"baseline ({track}, {duration / 60:.0f} min):", flush=True)
            baselines[track] = estimate(f"{track} baseline", stream, map_db)
        faulty = (text.replace(*replace) if replace else text) + "\n" + extra
        scenario = parse_scenario(faulty, f"{fault}.toml")
        stream, map_db = simulate(scenario, args.seed, truth=shared[track])
        print(f"{fault}: {stream.meta.get('faults', {})}", flush=True)
        rows.append((fault, track, estimate(fault, stream, map_db)))

    lines = [f"# Fault table: paper-nav-grade, {duration / 60:.0f} min, seed {args.seed}", "",
             "Position RMS: horizontal, estimate minus truth over the whole run (the estimator's primary track). "
             "'no fault' is the same seed and track without the fault. Counters are those of the faulty run "
             "(EKF: chi-square gate rejections, epochs off the map, bridged IMU gap seconds). "
             f"Each run is limited to {timeout:.0f} s.", "",
             "| fault | estimator | finished | pos RMS no fault [m] | pos RMS with fault [m] | rejections / counters |",
             "|---|---|---|---|---|---|"]
    for fault, track, results in rows:
        for name in names:
            r, b = results[name], baselines[track][name]
            lines.append(f"| {fault} | {name} | {'yes' if r.get('finished') else 'no'} | {_cell(b, 'rms_m')} | "
                         f"{_cell(r, 'rms_m')} | {_counters(r)} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {args.out}")

    status = 0
    for track, results in baselines.items():        # a crash without a fault is the script's, not a finding
        for name, r in results.items():
            if not r.get("finished"):
                print(f"could not measure {name} on the {track} baseline: {r.get('error')}", file=sys.stderr)
                status = 1
    if "ekf" in names:
        base = baselines.get("straight", {}).get("ekf")
        if base and base.get("finished"):
            print_figure("ekf_pos_rms_baseline_m", base["rms_m"], "m", ".1f")
        for fault, _, results in rows:
            r = results["ekf"]
            if r.get("finished"):
                print_figure(f"ekf_pos_rms_{fault}_m", r["rms_m"], "m", ".1f")
            else:
                print(f"could not measure ekf under {fault}: {r.get('error')}", file=sys.stderr)
                status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
