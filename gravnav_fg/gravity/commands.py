"""The ``gravnav map`` command: synthesize, scenario, import, inspect, suitability, plot,
error-budget, correct.

:func:`add_map_commands` registers the ``map`` subcommand on an ``argparse`` subparsers object;
each leaf parser sets ``func`` to its handler, which takes the parsed ``argparse.Namespace`` and
returns the exit status (0). Bad input raises :class:`~gravnav_fg.errors.MapError` (an
``InputError``) for the CLI to report. ``python -m gravnav_fg.gravity.commands map ...`` runs the
same commands stand-alone.
"""

import argparse
import csv
import json
import sys

import numpy as np

from gravnav_fg.earth import MGAL
from gravnav_fg.errors import InputError, MapError, check_output_file, check_positive_seconds

DEFAULT_WINDOW = 5


def add_map_commands(subparsers):
    """Register ``map`` with sub-subcommands on ``subparsers`` (from ``add_subparsers``)."""
    p_map = subparsers.add_parser("map", help="gravity fields and map databases",
                                  description="Gravity fields and map databases.")
    sub = p_map.add_subparsers(dest="map_command", required=True, metavar="COMMAND")

    p = sub.add_parser("synthesize", help="synthesize a true field and its map database",
                       description="Seeded FFT synthesis of a true anomaly field, then the "
                                   "on-board map by cell averaging plus production error.")
    p.add_argument("--region", nargs=4, type=float, required=True,
                   metavar=("LAT_MIN", "LAT_MAX", "LON_MIN", "LON_MAX"),
                   help="degrees; map cell centres cover it (the truth extends one cell beyond)")
    p.add_argument("--out", required=True, help="map NetCDF to write")
    p.add_argument("--truth-out", help="also write the fine true-field grid (NetCDF)")
    p.add_argument("--truth-resolution", type=float, default=0.005, help="deg (default 0.005)")
    p.add_argument("--std", type=float, default=20.0, help="field std, mGal (default 20)")
    p.add_argument("--slope", type=float, default=3.0, help="2-D PSD exponent (default 3)")
    p.add_argument("--corner-km", type=float, default=50.0, help="corner wavelength (default 50)")
    p.add_argument("--cutoff-km", type=float, default=2.0, help="cutoff wavelength (default 2)")
    p.add_argument("--seed", type=int, default=0, help="true-field seed")
    p.add_argument("--resolution", type=float, default=0.05, help="map cell, deg (default 0.05)")
    p.add_argument("--white-error", type=float, default=0.0, help="mGal")
    p.add_argument("--correlated-error", type=float, default=0.0, help="mGal")
    p.add_argument("--correlated-length", type=float, default=20.0, help="km")
    p.add_argument("--offset", type=float, default=0.0, help="mGal")
    p.add_argument("--shift-north", type=float, default=0.0, help="misregistration, m")
    p.add_argument("--shift-east", type=float, default=0.0, help="misregistration, m")
    p.add_argument("--map-seed", type=int, default=0, help="production-error seed")
    p.set_defaults(func=cmd_synthesize)

    p = sub.add_parser("scenario", help="the map database a scenario builds (for --map)",
                       description="The true field ([field]) and the map database ([map]) a scenario "
                                   "builds over its whole track: the map its streams are made with.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", required=True, help="map NetCDF to write")
    p.add_argument("--duration", type=float, help="cut the scenario to this many seconds first")
    p.set_defaults(func=cmd_scenario)

    p = sub.add_parser("import", help="read a NetCDF/GMT or ASCII grid, write NetCDF",
                       description="Read a grid (NetCDF/GMT, or lon lat value ASCII), check and "
                                   "normalize it, write it as NetCDF.")
    _grid_input(p)
    p.add_argument("--out", required=True, help="NetCDF to write")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser("inspect", help="summary statistics of a grid")
    _grid_input(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("suitability", help="suitability metrics and region ranking",
                       description="Sliding-window suitability metrics (std, roughness, "
                                   "entropy, correlation, slope); optional region ranking.")
    _grid_input(p)
    p.add_argument("--window", type=int, default=DEFAULT_WINDOW, help="odd, nodes (default 5)")
    p.add_argument("--candidate", action="append", default=[], metavar="NAME=LAT0,LAT1,LON0,LON1",
                   help="region to rank (repeatable)")
    p.add_argument("--plot", help="write the suitability figure (PNG)")
    p.set_defaults(func=cmd_suitability)

    p = sub.add_parser("plot", help="map figure with optional tracks (PNG)")
    _grid_input(p)
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--track", action="append", default=[], metavar="LABEL=CSV",
                   help="track CSV with lat_deg and lon_deg columns (repeatable)")
    p.add_argument("--cells", action="store_true", help="overlay the map-cell grid")
    p.add_argument("--extent", nargs=4, type=float,
                   metavar=("LAT_MIN", "LAT_MAX", "LON_MIN", "LON_MAX"), help="zoom, degrees")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("error-budget", help="measure a scenario's map-error budget ([estimator.map_error])",
                       description="The map's error (map minus truth) against the scenario's true field, along "
                                   "the track (the along-track model's sigma and e-folding length) and over the "
                                   "area the track covers (the field model's); with --map and no scenario, "
                                   "estimated from the grid's own resolution. --write puts the table into the "
                                   "scenario file, with the identity of the map it was measured for.")
    p.add_argument("scenario", nargs="?", help="scenario TOML file")
    p.add_argument("--map", help="a grid with no truth: estimate the budget from its resolution instead")
    p.add_argument("--production-error", type=float, default=0.0,
                   help="with --map: the map's white production error, mGal (default 0)")
    p.add_argument("--model", choices=("along-track", "field"),
                   help="the model the table is for (default: the scenario's, else along-track)")
    p.add_argument("--node-spacing", type=float, help="field model: node spacing, km (default L / 3)")
    p.add_argument("--duration", type=float,
                   help="cut the scenario to this many seconds first (the map is then the cut track's, as for "
                        "simulate --duration: a table written with it is for runs of that duration)")
    p.add_argument("--write", action="store_true", help="replace the scenario's [estimator.map_error] table")
    p.set_defaults(func=cmd_error_budget)

    p = sub.add_parser("correct", help="the map corrected by a smoother's map-error field (NetCDF)",
                       description="Subtract the map-error field a smoother's solution estimated (scenario "
                                   "[estimator.map_error] model = \"field\") from the map it was computed "
                                   "with (refused for another map); writes z and its 1-sigma z_sigma on the "
                                   "map's grid refined to the field's node spacing.")
    p.add_argument("solution", help="smoother solution file with a map-error field")
    p.add_argument("--map", required=True, help="the map the solution was computed with (gravnav map scenario)")
    p.add_argument("--out", required=True, help="NetCDF to write")
    p.set_defaults(func=cmd_correct)
    return p_map


def _grid_input(p):
    p.add_argument("grid", help="grid file (NetCDF/GMT or lon lat value ASCII)")
    p.add_argument("--variable", help="NetCDF variable (default z or the only 2-D one)")
    p.add_argument("--units", help="units of the values if the file has none (mGal, m/s^2, gu)")


def _read(args):
    from gravnav_fg.gravity.io import read_grid

    return read_grid(args.grid, variable=args.variable, units=args.units)


def cmd_synthesize(args):
    """Handler of ``map synthesize``."""
    from gravnav_fg.gravity.field import FieldSpec, Region, synthesize_field
    from gravnav_fg.gravity.io import write_grid
    from gravnav_fg.gravity.production import MapSpec, make_map_database

    check_output_file(args.out)
    if args.truth_out:
        check_output_file(args.truth_out, "--truth-out")
    lat_min, lat_max, lon_min, lon_max = args.region
    if not (lat_min < lat_max and lon_min < lon_max):
        raise MapError("--region", " ".join(f"{v:g}" for v in args.region),
                       "empty region: need LAT_MIN < LAT_MAX and LON_MIN < LON_MAX (degrees)")
    for option, value in (("--resolution", args.resolution), ("--truth-resolution", args.truth_resolution)):
        if not value > 0:
            raise MapError(option, value, "must be a positive grid step in degrees")
    if args.resolution < args.truth_resolution:
        raise MapError("--resolution", args.resolution, f"the map cell must not be finer than the true "
                                                        f"field's grid (--truth-resolution {args.truth_resolution:g})")
    # the truth extends one map cell beyond the region so that the map's cell centres cover it
    la0, la1, lo0, lo1 = np.array(args.region) + args.resolution * np.array([-1, 1, -1, 1])
    field = synthesize_field(FieldSpec(resolution_deg=args.truth_resolution, std_mgal=args.std,
                                       spectral_slope=args.slope, corner_wavelength_km=args.corner_km,
                                       cutoff_wavelength_km=args.cutoff_km, seed=args.seed),
                             Region(float(la0), float(la1), float(lo0), float(lo1)))
    map_db = make_map_database(field, MapSpec(
        resolution_deg=args.resolution, white_error_mgal=args.white_error,
        correlated_error_mgal=args.correlated_error,
        correlated_error_length_km=args.correlated_length, offset_mgal=args.offset,
        shift_north_m=args.shift_north, shift_east_m=args.shift_east, seed=args.map_seed))
    write_grid(map_db, args.out)
    print(f"wrote {args.out}: {map_db}")
    if args.truth_out:
        truth = field.as_map_database()
        write_grid(truth, args.truth_out)
        print(f"wrote {args.truth_out}: {truth}")
    return 0


def cmd_scenario(args):
    """Handler of ``map scenario``."""
    from gravnav_fg.gravity.io import write_grid
    from gravnav_fg.scenario import load_scenario
    from gravnav_fg.simulation import build_field_and_map

    check_output_file(args.out)
    if args.duration is not None:
        check_positive_seconds(args.duration, "--duration")
    map_db = build_field_and_map(load_scenario(args.scenario, args.duration))[1]
    write_grid(map_db, args.out)
    print(f"wrote {args.out}: {map_db}")
    return 0


def cmd_import(args):
    """Handler of ``map import``."""
    from gravnav_fg.gravity.io import write_grid

    check_output_file(args.out)
    map_db = _read(args)
    write_grid(map_db, args.out)
    print(f"wrote {args.out}: {map_db}")
    return 0


def cmd_error_budget(args):
    """Handler of ``map error-budget``."""
    from gravnav_fg.gravity import budget
    from gravnav_fg.gravity.io import read_grid

    if args.node_spacing is not None and not args.node_spacing > 0:
        raise MapError("--node-spacing", args.node_spacing, "must be positive (km)")
    if args.map:
        if args.scenario or args.write:
            raise MapError("--map", args.map, "give either a scenario (measured against its truth) or --map "
                                              "(estimated from the grid), not both")
        map_db = read_grid(args.map)
        try:
            estimate = budget.resolution_budget(map_db, args.production_error)
        except ValueError as exc:
            raise MapError(args.map, "z", str(exc)) from None
        if not (np.isfinite(estimate.sigma_mgal) and np.isfinite(estimate.length_km)):
            raise MapError(args.map, "z", f"no budget could be estimated from the grid (sigma {estimate.sigma_mgal}, "
                                          f"length {estimate.length_km}): its error does not decorrelate over it")
        print(f"{map_db}\nfrom its resolution (no truth): sigma {estimate.sigma_mgal:.2f} mGal, e-folding length "
              f"{estimate.length_km:.2f} km (production error {args.production_error:g} mGal kept in V_g)")
        _print_table(budget.budget_table(estimate, args.model or "along-track", map_db.identity, args.node_spacing))
        return 0
    if not args.scenario:
        raise MapError("gravnav map error-budget", "scenario", "missing: give a scenario file, or --map GRID")
    along, area, table, text = _scenario_budget(args)
    print(f"along the track: sigma {along.sigma_mgal:.2f} mGal, e-folding length {along.length_km:.2f} km "
          f"(RMS {along.rms_mgal:.2f}, mean {along.mean_mgal:.2f} mGal)")
    print(f"over the area:   sigma {area.sigma_mgal:.2f} mGal, e-folding length {area.length_km:.2f} km "
          f"(RMS {area.rms_mgal:.2f}, mean {area.mean_mgal:.2f} mGal)")
    _print_table(table)
    if args.write:
        from gravnav_fg.report.html import write_text_atomic
        write_text_atomic(text, args.scenario)
        print(f"wrote [estimator.map_error] into {args.scenario}")
    return 0


def _scenario_budget(args):
    """(along-track budget, area budget, the table, the scenario text with it) of ``args.scenario``."""
    from pathlib import Path

    from gravnav_fg.gravity import budget
    from gravnav_fg.measurements import map_error_model_from_scenario
    from gravnav_fg.scenario import parse_scenario, with_duration, with_table
    from gravnav_fg.schema import read_toml_text
    from gravnav_fg.simulation import build_field_and_map
    from gravnav_fg.trajectory import generate_truth

    source = str(args.scenario)
    text = read_toml_text(Path(args.scenario))
    measured = text
    if args.duration is not None:
        check_positive_seconds(args.duration, "--duration")
        measured = with_duration(text, args.duration, source)
    scenario = parse_scenario(measured, source)
    truth = generate_truth(scenario)
    field, map_db = build_field_and_map(scenario, truth)
    try:
        along, area = budget.scenario_budgets(scenario, truth, field, map_db)
    except ValueError as exc:
        raise MapError(source, "map", str(exc)) from None
    if not (np.isfinite(along.length_km) and np.isfinite(area.length_km)):
        raise MapError(source, "map", "the error's correlation never drops below 1/e over the track: "
                                      "too short a track to measure its length (use a longer --duration)")
    model = args.model or map_error_model_from_scenario(scenario).model
    table = budget.budget_table(area if model == "field" else along, model, map_db.identity, args.node_spacing)
    comment = (f"(not in the paper) map-error budget measured against the true field by gravnav map "
               f"error-budget:\nalong the track {along.sigma_mgal:.2f} mGal over {along.length_km:.2f} km, over "
               f"the area {area.sigma_mgal:.2f} mGal over {area.length_km:.2f} km (white production error "
               f"excluded; it is in V_g)")
    return along, area, table, with_table(text, "estimator.map_error", table, comment, source)


def _print_table(table):
    print("[estimator.map_error]")
    for key, value in table.items():
        print(f"{key} = {json.dumps(value)}")


def cmd_correct(args):
    """Handler of ``map correct``."""
    from gravnav_fg.gravity.correction import corrected_map
    from gravnav_fg.gravity.io import read_grid, write_grid
    from gravnav_fg.solution import read_solution

    check_output_file(args.out)
    solution = read_solution(args.solution)
    map_db = read_grid(args.map)
    made_on = solution.meta.get("map_error_field", {}).get("map_identity")
    if made_on is not None and made_on != map_db.identity:
        raise MapError(args.map, "identity", f"{map_db.identity}, but the solution {args.solution} estimated the "
                                             f"error of map {made_on}")
    try:
        corrected, sigma = corrected_map(map_db, solution)
    except ValueError as exc:
        raise MapError(args.solution, "map_error_nodes", str(exc)) from None
    write_grid(corrected, args.out, sigma_mgal=sigma)
    print(f"wrote {args.out}: {corrected}; 1-sigma {np.min(sigma):.2f}..{np.max(sigma):.2f} mGal")
    return 0


def summary(map_db):
    """Summary statistics of a map (dict of plain values)."""
    v = map_db.values_mgal
    _, _, d_lat, d_lon = map_db.gradient_grids("nine-point")
    dy, dx = map_db.metric_spacing_m()
    step_lat, step_lon = np.deg2rad(map_db.resolution_deg)
    # per-km gradients from per-radian ones: divide by metres per radian of each row
    g_n = d_lat / (dy[1:-1, None] / step_lat) / MGAL * 1e3
    g_e = d_lon / (dx[1:-1, None] / step_lon) / MGAL * 1e3
    return {
        "file": map_db.source, "identity": map_db.identity,
        "shape": list(v.shape),
        "lat_deg": [float(map_db.lat_deg[0]), float(map_db.lat_deg[-1])],
        "lon_deg": [float(map_db.lon_deg[0]), float(map_db.lon_deg[-1])],
        "resolution_deg": [float(r) for r in map_db.resolution_deg],
        "min_mgal": float(v.min()), "max_mgal": float(v.max()),
        "mean_mgal": float(v.mean()), "std_mgal": float(v.std()),
        "gradient_rms_mgal_km": [float(np.sqrt(np.mean(g_n**2))), float(np.sqrt(np.mean(g_e**2)))],
        "metadata": map_db.metadata,
    }


def cmd_inspect(args):
    """Handler of ``map inspect``."""
    info = summary(_read(args))
    if args.json:
        print(json.dumps(info, indent=2, sort_keys=True))
        return 0
    meta = info.pop("metadata")
    for key, value in info.items():
        print(f"{key:>22}: {value}")
    print(f"{'metadata':>22}: {json.dumps(meta, sort_keys=True)}")
    return 0


def _parse_candidate(text):
    name, sep, box = text.partition("=")
    try:
        values = [float(x) for x in box.split(",")]
    except ValueError:
        values = []
    if not sep or len(values) != 4:
        raise MapError("--candidate", text, "expected NAME=LAT_MIN,LAT_MAX,LON_MIN,LON_MAX")
    return name, tuple(values)


def cmd_suitability(args):
    """Handler of ``map suitability``."""
    from gravnav_fg.gravity.suitability import METRICS, rank_regions, suitability_maps

    if not (args.window >= 3 and args.window % 2 == 1):
        raise MapError("--window", args.window, "must be an odd number of nodes >= 3")
    if args.plot:
        check_output_file(args.plot, "--plot")
    map_db = _read(args)
    maps = suitability_maps(map_db, args.window)
    print(f"{map_db}\n{args.window}x{args.window}-node windows: mean [5 %, 95 %]")
    for name, (label, _) in METRICS.items():
        vals = maps[name][np.isfinite(maps[name])]
        lo, hi = np.percentile(vals, [5, 95])
        print(f"  {label:>40}: {np.mean(vals):9.4g} [{lo:9.4g}, {hi:9.4g}]")
    if args.candidate:
        table = rank_regions(map_db, dict(_parse_candidate(c) for c in args.candidate),
                             args.window, maps)
        cols = ["rank", "name", "mean_rank", "std_mgal", "roughness_mgal", "entropy",
                "corr_lat", "corr_lon", "slope_mgal_km"]
        print("  ".join(f"{c:>14}" for c in cols))
        for row in table:
            print("  ".join(f"{row[c]:>14.4g}" if isinstance(row[c], float) else f"{row[c]:>14}"
                            for c in cols))
    if args.plot:
        from gravnav_fg.gravity.plots import plot_suitability

        plot_suitability(map_db, args.plot, args.window, maps=maps)
        print(f"wrote {args.plot}")
    return 0


def read_track_csv(path):
    """A track CSV with ``lat_deg`` and ``lon_deg`` columns as (lat_rad, lon_rad) arrays."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise MapError(path, "file", f"cannot open: {exc.strerror or exc}") from exc
    for key in ("lat_deg", "lon_deg"):
        if not rows or key not in rows[0]:
            raise MapError(path, key, "missing column (need lat_deg and lon_deg)")
    try:
        lat = np.array([float(r["lat_deg"]) for r in rows])
        lon = np.array([float(r["lon_deg"]) for r in rows])
    except ValueError as exc:
        raise MapError(path, "lat_deg/lon_deg", f"not numeric ({exc})") from exc
    return np.deg2rad(lat), np.deg2rad(lon)


def cmd_plot(args):
    """Handler of ``map plot``."""
    from gravnav_fg.gravity.plots import plot_map

    check_output_file(args.out)
    tracks = {}
    for item in args.track:
        label, sep, path = item.partition("=")
        if not sep:
            raise MapError("--track", item, "expected LABEL=CSV")
        tracks[label] = read_track_csv(path)
    plot_map(_read(args), tracks or None, args.out, show_cells=args.cells, extent=args.extent)
    print(f"wrote {args.out}")
    return 0


def main(argv=None):
    """Stand-alone entry: ``python -m gravnav_fg.gravity.commands map ...``."""
    parser = argparse.ArgumentParser(prog="gravnav")
    add_map_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"gravnav: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
