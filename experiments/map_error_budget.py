"""The map's error along the track: what ``[estimator.map_error]`` should say.

    python experiments/map_error_budget.py [--scenario FILE] [--field-seeds 0 1 2 3] [--quick]

For each true-field realization (``0`` = the scenario's own field and map seeds; any other
number sets both), samples map minus truth (:meth:`MapDatabase.anomaly` against the true
field, the map's production error included) along the scenario's true track once per second,
and fits the first-order Gauss-Markov model of :class:`gravnav_fg.measurements.MapErrorModel`
(:func:`gravnav_fg.gravity.budget.gauss_markov_fit`): the stationary sigma (the RMS about zero,
since a map error of one realization has no known mean) and the e-folding length of the sample
autocorrelation along the distance travelled. ``gravnav map error-budget`` measures the same
for the scenario's own realization, and the field model's budget over the area, and writes the
table into the scenario.

Prints per realization and ``figure: map_error_sigma_mgal``, ``figure: map_error_length_km``
(means over the realizations) and ``figure: map_error_mean_mgal`` (mean over the track, as a
check that it is small next to sigma). ``--quick`` uses one realization and 60 min of track.
Exits 1 if the error could not be measured (track off the map, non-finite values).
"""

import sys
from pathlib import Path

import numpy as np
from _common import PAPER_SCENARIO, argument_parser, print_figure

from gravnav_fg.gravity import budget
from gravnav_fg.scenario import parse_scenario, with_duration, with_value
from gravnav_fg.simulation import build_field_and_map
from gravnav_fg.trajectory import generate_truth


def along_track_error(scenario):
    """(distance along the track (m), map minus true anomaly (mGal)), once per second."""
    truth = generate_truth(scenario)
    field, map_db = build_field_and_map(scenario, truth)
    return budget.along_track_error(truth, field, map_db)


def main(argv=None):
    parser = argument_parser(__doc__, "one realization, 60 min of track")
    parser.add_argument("--scenario", type=Path, default=PAPER_SCENARIO)
    parser.add_argument("--field-seeds", type=int, nargs="+", default=[0, 1, 2, 3],
                        help="0 = the scenario's own field and map; others set both seeds")
    args = parser.parse_args(argv)
    text = args.scenario.read_text()
    seeds = args.field_seeds[:1] if args.quick else args.field_seeds
    if args.quick:
        text = with_duration(text, 3600.0, str(args.scenario))
    sigmas, lengths, means = [], [], []
    for seed in seeds:
        t = text if seed == 0 else with_value(with_value(text, "field", "seed", seed), "map", "seed", seed)
        distance, error = along_track_error(parse_scenario(t, str(args.scenario)))
        if not np.all(np.isfinite(error)):
            print(f"could not measure: the track leaves the map (field seed {seed})", file=sys.stderr)
            return 1
        sigma, length = budget.gauss_markov_fit(distance, error)
        sigmas.append(sigma)
        lengths.append(length)
        means.append(float(np.mean(error)))
        print(f"field seed {seed}: {distance[-1] / 1e3:.0f} km, mean {means[-1]:.2f} mGal, "
              f"sigma {sigma:.2f} mGal, e-folding length {length / 1e3:.2f} km", flush=True)
    if not np.all(np.isfinite(lengths)):
        print("could not measure: the autocorrelation never drops below 1/e", file=sys.stderr)
        return 1
    print(f"{len(seeds)} realization(s), {args.scenario.name}" + (" (--quick: 60 min)" if args.quick else ""))
    ok = print_figure("map_error_sigma_mgal", np.mean(sigmas), "mGal", ".2f")
    ok &= print_figure("map_error_length_km", np.mean(lengths) / 1e3, "km", ".2f")
    ok &= print_figure("map_error_mean_mgal", np.mean(means), "mGal", ".2f")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
