"""Gravity fields and map databases.

- :mod:`.field`: true fields, callables ``field(lat_rad, lon_rad) -> anomaly (m/s^2)``
  (:class:`ZeroField`, :class:`AnalyticField`, :class:`GridField`) and seeded FFT synthesis
  (:class:`FieldSpec`, :class:`Region`, :func:`synthesize_field`);
- :mod:`.mapdb`: the on-board :class:`MapDatabase` (lookup, nine-point / full-plane gradients);
- :mod:`.production`: the map made from the truth (:class:`MapSpec`, :func:`make_map_database`);
- :mod:`.io`: NetCDF/GMT and ASCII grids (:func:`read_grid`, :func:`write_grid`);
- :mod:`.suitability`: std, roughness, entropy, correlation, slope; region ranking;
- :mod:`.error_field`: the map's error as a random field (a Gauss-Markov random field on a node
  lattice) for the smoothers; :mod:`.budget`: its sigma and correlation length measured
  against the truth or estimated from the grid; :mod:`.correction`: the map corrected by a
  smoother's estimated field;
- :mod:`.plots`: map/track and suitability figures; :mod:`.commands`: ``gravnav map``.
"""

from gravnav_fg.gravity.field import AnalyticField, FieldSpec, GridField, Region, ZeroField, synthesize_field
from gravnav_fg.gravity.io import read_grid, write_grid
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.gravity.production import MapSpec, make_map_database

__all__ = ["AnalyticField", "FieldSpec", "GridField", "MapDatabase", "MapSpec", "Region", "ZeroField",
           "make_map_database", "read_grid", "synthesize_field", "write_grid"]
