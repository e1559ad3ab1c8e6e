"""Benchmark: map-database query throughput (anomaly + gradient) and single-point latency.

1e6 random points inside a 0.05-deg map: bilinear anomaly plus nine-point gradient (bilinear
lookup), timed after a warm-up call (numba compilation). Also the per-call latency of one scalar
query of the kind the EKF makes at every update (bilinear and bicubic ``evaluate``).

Prints
    figure: map_query_rate = VALUE points/s          (target >= 1e6)
    figure: map_query_rate_bicubic = VALUE points/s  (bicubic anomaly + full-plane gradient)
    figure: map_scalar_query_us = VALUE us           (one bilinear evaluate call)
    figure: map_scalar_query_bicubic_us = VALUE us
Exit status 1 if a measurement is not finite or a query inside the map returned NaN.
"""

import sys

import numpy as np
from _common import argument_parser, best_time, print_figure

from gravnav_fg.gravity.field import FieldSpec, Region, synthesize_field
from gravnav_fg.gravity.production import MapSpec, make_map_database


def main(argv=None):
    parser = argument_parser(__doc__, "1e5 points, fewer repeats")
    parser.add_argument("--points", type=int, default=None, help="override the point count")
    args = parser.parse_args(argv)
    n = args.points or (100_000 if args.quick else 1_000_000)
    repeats = 2 if args.quick else 5

    field = synthesize_field(FieldSpec(resolution_deg=0.01, seed=1), Region(29.5, 34.0, 123.0, 128.0))
    db = make_map_database(field, MapSpec(resolution_deg=0.05, white_error_mgal=1.0, seed=1))
    rng = np.random.default_rng(0)
    lat = np.deg2rad(rng.uniform(db.lat_deg[3], db.lat_deg[-4], n))
    lon = np.deg2rad(rng.uniform(db.lon_deg[3], db.lon_deg[-4], n))

    def query(lookup, method):
        value, inside = db.anomaly(lat, lon, lookup)
        d_lat, d_lon, inside_g = db.gradient(lat, lon, method, lookup)
        return value, d_lat, d_lon, inside & inside_g

    ok = True
    rates = {}
    for name, lookup, method in (("map_query_rate", "bilinear", "nine-point"),
                                 ("map_query_rate_bicubic", "bicubic", "full-plane")):
        value, d_lat, d_lon, inside = query(lookup, method)          # warm-up / compile
        if not (np.all(inside) and np.all(np.isfinite(value + d_lat + d_lon))):
            print(f"error: {name}: NaN for points inside the map", file=sys.stderr)
            ok = False
        rates[name] = n / best_time(lambda: query(lookup, method), repeats)[0]

    latency = {}
    p_lat, p_lon = float(lat[0]), float(lon[0])
    for name, lookup, method in (("map_scalar_query_us", "bilinear", "nine-point"),
                                 ("map_scalar_query_bicubic_us", "bicubic", "nine-point")):
        db.evaluate(p_lat, p_lon, lookup, method)
        calls = 2000 if args.quick else 20000
        t = best_time(lambda: [db.evaluate(p_lat, p_lon, lookup, method) for _ in range(calls)], 3)[0]
        latency[name] = t / calls * 1e6

    print(f"points: {n}, map {db.values_mgal.shape[0]}x{db.values_mgal.shape[1]} nodes")
    for name, rate in rates.items():
        ok &= print_figure(name, rate, "points/s") and rate > 0
    for name, us in latency.items():
        ok &= print_figure(name, us, "us", ".3g") and us > 0
    if rates["map_query_rate"] < 1e6:
        print("note: map_query_rate below the 1e6 points/s target", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
