"""Reproduce the paper's section 2.2 (Zhu, Cai, Lu): SINS/log/gravity EKF over 300 min.

Runs both readings of the paper's gyro specification (``paper-as-printed``: 10 deg/h;
``paper-nav-grade``: 0.01 deg/h), several seeded Monte Carlo runs each, with the free-inertial
SINS alongside, and writes into ``experiments/results/`` (``--quick``: ``experiments/results/quick/``,
leaving the committed figures alone):

- ``paper_<scenario>_fig3_map.png``: map with the true, free-inertial and EKF tracks (Fig. 3),
- ``paper_<scenario>_fig4_attitude.png``, ``..._fig5_velocity.png``, ``..._fig6_position.png``:
  errors versus time with the EKF's +/-1 sigma envelope (Figs. 4-6),
- ``paper_reproduction.md``: the paper's claims against the measured figures.

Usage::

    python experiments/reproduce_paper.py            # 10 runs of each scenario
    python experiments/reproduce_paper.py --quick    # one run of paper-nav-grade

Every headline figure is printed as ``figure: NAME = VALUE UNIT``.
"""

import sys
import time
from pathlib import Path

import numpy as np
from _common import RESULTS, SCENARIOS, argument_parser, print_figure
from tqdm import tqdm

from gravnav_fg import metrics
from gravnav_fg.ekf.filter import run_ekf
from gravnav_fg.free_inertial import run_free_inertial
from gravnav_fg.gravity.plots import plot_map
from gravnav_fg.report.figures import plot_errors
from gravnav_fg.scenario import load_scenario
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.trajectory import generate_truth
DEG = 180.0 / np.pi
#: Time after which the paper quotes its longitude/latitude error percentages (50 min).
T_PERCENT_S = 50 * 60.0


def run_scenario(name, runs, seed0, out_dir):
    """Simulate ``runs`` seeded runs of a scenario; run the EKF and free-inertial SINS on each."""
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    truth = generate_truth(scenario)
    field_and_map = build_field_and_map(scenario, truth)
    results = []
    for r in tqdm(range(runs), desc=name, unit="run"):
        stream, map_db = simulate(scenario, seed0 + r, field_and_map=field_and_map, truth=truth)
        ekf = run_ekf(stream, map_db)
        free = run_free_inertial(stream)
        results.append({
            "stream": stream,
            "ekf": ekf,
            "err": metrics.track_errors(ekf.tracks["filtered"], stream.truth),
            "free_err": metrics.track_errors(free.tracks["free"], stream.truth),
            "free": free,
        })
    map_db = field_and_map[1]
    first = results[0]
    tr = first["ekf"].tracks["filtered"]
    plot_map(map_db, tracks={
        "true": (first["stream"].truth.lat, first["stream"].truth.lon),
        "free-inertial SINS": (first["free"].tracks["free"].lat, first["free"].tracks["free"].lon),
        "EKF": (tr.lat, tr.lon),
    }, path=out_dir / f"paper_{name}_fig3_map.png", title=f"{name}: tracks over the map database (Fig. 3)")
    t = first["err"].t
    stack = {k: np.stack([getattr(res["err"], k) for res in results]) for k in ("att_rad", "vel_m_s", "pos_m")}
    sig_pos = np.sqrt(np.stack([np.diagonal(res["ekf"].tracks["filtered"].pos_cov_m2, axis1=1, axis2=2)
                                for res in results]).mean(0))
    sigmas = {"att_rad": np.mean([res["ekf"].tracks["filtered"].sigma_att_rad for res in results], axis=0),
              "vel_m_s": np.mean([res["ekf"].tracks["filtered"].sigma_vel_m_s for res in results], axis=0),
              "pos_m": sig_pos}
    for kind, fig in (("att_rad", "fig4_attitude"), ("vel_m_s", "fig5_velocity"), ("pos_m", "fig6_position")):
        series = {"EKF (run 1)": {"t": t, "error": stack[kind][0], "sigma": sigmas[kind],
                                  "spread": metrics.rms(stack[kind], axis=0) if runs > 1 else None}}
        plot_errors(series, kind, out_dir / f"paper_{name}_{fig}.png",
                    title=f"{name}: EKF {kind.split('_')[0]} error, {runs} run(s) (Fig. {fig[3]})")
    return scenario, map_db, results, stack


def claims(name, scenario, map_db, results, stack):
    """The paper's claims measured on one scenario: dict of figure -> value."""
    att_1s = metrics.rms(stack["att_rad"].reshape(-1, 3)) * DEG
    vel_1s = metrics.rms(stack["vel_m_s"].reshape(-1, 2))
    lat0 = np.deg2rad(scenario.initial.lat_deg)
    cell = np.deg2rad(map_db.lat_deg[1] - map_db.lat_deg[0])
    from gravnav_fg import earth
    r_m, r_n = earth.radii(lat0)
    cell_en = np.array([cell * r_n * np.cos(lat0), cell * r_m])
    max_cells = np.max(np.abs(stack["pos_m"]) / cell_en, axis=(0, 1))
    t = results[0]["err"].t
    late = t >= T_PERCENT_S
    free = np.stack([res["free_err"].pos_m for res in results])
    pct = 100.0 * metrics.rms(stack["pos_m"][:, late].reshape(-1, 2)) / metrics.rms(free[:, late].reshape(-1, 2))
    horiz = np.hypot(stack["pos_m"][..., 0], stack["pos_m"][..., 1])
    counters = {k: int(np.sum([res["ekf"].counters[k] for res in results])) for k in results[0]["ekf"].counters}
    return {
        "att_1sigma_deg": att_1s, "vel_1sigma_m_s": vel_1s, "max_pos_cells": max_cells,
        "pct_of_free_inertial": pct, "pos_rms_m": float(metrics.rms(horiz.ravel())),
        "final_pos_m": float(metrics.rms(horiz[:, -1])), "free_final_m": float(metrics.rms(np.hypot(*free[:, -1].T))),
        "counters": counters, "cell_m": cell_en,
        "ekf_realtime": float(np.mean([scenario.duration_s / res["ekf"].wall_time_s for res in results])),
        "nees_inside": metrics.fraction_inside(np.mean([res["err"].nees_pos for res in results], axis=0),
                                               metrics.chi2_band(2, len(results))),
        "nees_mean": float(np.mean([res["err"].nees_pos for res in results])),
        **{f"nis_{kind}_inside": metrics.fraction_inside(
            np.mean([metrics.nis(res["ekf"].innovations[kind]) for res in results], axis=0),
            metrics.chi2_band(dof, len(results))) for kind, dof in (("gravity", 1), ("log", 2))},
        **{f"nis_{kind}_mean": float(np.mean([metrics.nis(res["ekf"].innovations[kind]) for res in results]))
           for kind in ("gravity", "log")},
    }


def markdown(table, runs):
    """The reproduction table (Markdown)."""
    lines = ["# Paper reproduction: SINS/log/gravity EKF, section 2.2", "",
             f"Monte Carlo runs per scenario: {runs}. Errors are estimate minus truth; '1 sigma' is the RMS over "
             "runs and the whole 300 min. Percentages: RMS after 50 min of the EKF's longitude (East) and latitude "
             "(North) error relative to the free-inertial SINS's, our reading of the paper's 'target-system error'.", "",
             "| claim (paper) | " + " | ".join(table) + " |", "|---|" + "---|" * len(table)]

    def row(label, fn):
        lines.append(f"| {label} | " + " | ".join(fn(c) for c in table.values()) + " |")

    def verdict(ok):
        return "**yes**" if ok else "**no**"

    row("attitude < 0.2 deg (1 sigma): E, N, U [deg]",
        lambda c: ", ".join(f"{x:.3f}" for x in c["att_1sigma_deg"]) + f" {verdict(np.all(c['att_1sigma_deg'] < 0.2))}")
    row("velocity < 0.3 m/s (1 sigma): E, N [m/s]",
        lambda c: ", ".join(f"{x:.3f}" for x in c["vel_1sigma_m_s"]) + f" {verdict(np.all(c['vel_1sigma_m_s'] < 0.3))}")
    row("position within one map cell: max |error| in cells, E, N",
        lambda c: ", ".join(f"{x:.2f}" for x in c["max_pos_cells"]) + f" {verdict(np.all(c['max_pos_cells'] < 1))}")
    row("after 50 min: longitude error within 4 % [%]",
        lambda c: f"{c['pct_of_free_inertial'][0]:.1f} {verdict(c['pct_of_free_inertial'][0] <= 4)}")
    row("after 50 min: latitude error within 7 % [%]",
        lambda c: f"{c['pct_of_free_inertial'][1]:.1f} {verdict(c['pct_of_free_inertial'][1] <= 7)}")
    row("horizontal position RMS [m]", lambda c: f"{c['pos_rms_m']:.0f}")
    row("final horizontal error, EKF / free-inertial [m]", lambda c: f"{c['final_pos_m']:.0f} / {c['free_final_m']:.0f}")
    row("position NEES inside 95 % band [fraction of epochs] (mean NEES, 2 expected)",
        lambda c: f"{c['nees_inside']:.2f} ({c['nees_mean']:.2f})")
    row("gravity NIS inside 95 % band (mean NIS, 1 expected)",
        lambda c: f"{c['nis_gravity_inside']:.2f} ({c['nis_gravity_mean']:.2f})")
    row("log NIS inside 95 % band (mean NIS, 2 expected)",
        lambda c: f"{c['nis_log_inside']:.2f} ({c['nis_log_mean']:.2f})")
    row("gravity updates / rejected / outside map",
        lambda c: f"{c['counters']['gravity_updates']} / {c['counters']['gravity_rejected']} / {c['counters']['gravity_outside_map']}")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argument_parser(__doc__, "one run of paper-nav-grade only")
    parser.add_argument("--runs", type=int, default=10, help="Monte Carlo runs per scenario (default 10)")
    parser.add_argument("--seed", type=int, default=1000, help="first run seed")
    parser.add_argument("--out", type=Path, help="output directory (default experiments/results, with --quick "
                                                 "experiments/results/quick: the committed figures stay)")
    args = parser.parse_args(argv)
    args.out = args.out or RESULTS / ("quick" if args.quick else "")
    args.out.mkdir(parents=True, exist_ok=True)
    names = ["paper-nav-grade"] if args.quick else ["paper-nav-grade", "paper-as-printed"]
    runs = 1 if args.quick else args.runs
    started = time.perf_counter()
    table = {}
    for name in names:
        table[name] = claims(name, *run_scenario(name, runs, args.seed, args.out))
    report, ok = markdown(table, runs), True
    (args.out / "paper_reproduction.md").write_text(report)
    print(report)
    for name, c in table.items():
        key = name.replace("paper-", "").replace("-", "_")
        figures = [(f"{key}_att_{axis}_1sigma", v, "deg", ".4f") for axis, v in zip("ENU", c["att_1sigma_deg"])]
        figures += [(f"{key}_vel_{axis}_1sigma", v, "m/s", ".4f") for axis, v in zip("EN", c["vel_1sigma_m_s"])]
        figures += [(f"{key}_pos_rms", c["pos_rms_m"], "m", ".1f"),
                    (f"{key}_max_pos_error_cells", c["max_pos_cells"].max(), "cells", ".3f"),
                    (f"{key}_lon_pct_after_50min", c["pct_of_free_inertial"][0], "%", ".2f"),
                    (f"{key}_lat_pct_after_50min", c["pct_of_free_inertial"][1], "%", ".2f"),
                    (f"{key}_ekf_realtime_ratio", c["ekf_realtime"], "x", ".0f"),
                    (f"{key}_nees_inside_fraction", c["nees_inside"], "", ".3f"),
                    (f"{key}_nis_gravity_inside_fraction", c["nis_gravity_inside"], "", ".3f"),
                    (f"{key}_nis_log_inside_fraction", c["nis_log_inside"], "", ".3f")]
        for figure in figures:
            ok &= print_figure(*figure)
    print(f"figures and table in {args.out} ({time.perf_counter() - started:.0f} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
