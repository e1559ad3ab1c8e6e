"""The command line's own surface: version, help on every option, --duration, and a package
that documents itself (no reference to documents outside the repository)."""

import argparse
import re
from pathlib import Path

import numpy as np
import pytest

from gravnav_fg import __version__
from gravnav_fg.cli import build_parser, main
from gravnav_fg.stream import read_stream

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "scenarios" / "paper-nav-grade.toml"


def _parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"gravnav_fg {__version__}"


def test_every_option_of_every_command_has_help():
    missing = [f"{p.prog} {'/'.join(a.option_strings) or a.dest}" for p in _parsers(build_parser())
               for a in p._actions if not isinstance(a, argparse._SubParsersAction) and not a.help]
    assert not missing, missing


def test_import_help_explains_the_csv_layout():
    text = next(p for p in _parsers(build_parser()) if p.prog.endswith(" import")).format_help()
    for column in ("dtheta_x_rad", "v_east_m_s", "g_mgal", "depth_m", "heading_deg"):
        assert column in text


def test_duration_cuts_simulate_and_run(tmp_path, capsys):
    assert main(["simulate", str(PAPER), "--seed", "1", "--duration", "90", "--quiet", "--out", str(tmp_path / "s.nc")]) == 0
    stream = read_stream(tmp_path / "s.nc")
    assert stream.imu_t[-1] == pytest.approx(90.0) and stream.truth.t[-1] <= 90.0
    assert main(["run", str(tmp_path / "s.nc"), "--estimator", "ekf", "--duration", "30", "--quiet",
                 "--out", str(tmp_path / "e.nc")]) == 0
    from gravnav_fg.solution import read_solution
    t = read_solution(tmp_path / "e.nc").tracks["filtered"].t
    assert t[-1] <= 30.0 + 1e-9 and np.all(np.diff(t) > 0)
    assert main(["run", str(tmp_path / "s.nc"), "--estimator", "ekf", "--duration", "-5",
                 "--out", str(tmp_path / "f.nc")]) == 2
    assert "--duration: -5" in capsys.readouterr().err


def test_run_with_an_estimator_config_records_it(tmp_path):
    """``--config`` sets the fixed-lag window of a saved stream's smoother (no re-simulation);
    an explicit ``--lag`` still wins; both are in the solution."""
    import json

    from gravnav_fg.solution import read_solution

    assert main(["simulate", str(PAPER), "--seed", "1", "--duration", "60", "--quiet", "--out", str(tmp_path / "s.nc")]) == 0
    (tmp_path / "lag.toml").write_text("[estimator.graph]\nlag_s = 15.0\n")
    for extra, lag in (([], 15.0), (["--lag", "25"], 25.0)):
        assert main(["run", str(tmp_path / "s.nc"), "--estimator", "fixed-lag", "--config", str(tmp_path / "lag.toml"),
                     "--quiet", "--out", str(tmp_path / "f.nc"), *extra]) == 0
        solution = read_solution(tmp_path / "f.nc")
        assert solution.meta["lag_s"] == lag
        assert json.loads(solution.meta["estimator_config"])["graph"]["lag_s"] == 15.0


def test_package_readme_and_data_cite_nothing_outside_the_repository():
    files = [*ROOT.joinpath("gravnav_fg").rglob("*.py"), ROOT / "README.md", *ROOT.joinpath("data").rglob("*.toml"),
             *ROOT.joinpath("data").rglob("*.md")]
    cited = [f"{f.relative_to(ROOT)}:{i + 1}" for f in files
             for i, line in enumerate(f.read_text().splitlines()) if re.search(r"DESIGN(\.md)?\b", line)]
    assert not cited, cited


def test_map_error_budget_writes_the_table_and_a_batch_solution_corrects_the_map(tmp_path, capsys):
    """``map error-budget --write`` puts a field-model table, measured for the scenario's map,
    into the scenario; a batch run with it carries the field's nodes, ``map correct`` writes
    the corrected map with its 1-sigma; an estimator given another map warns; a solution
    without a field is refused naming it."""
    import tomllib
    import warnings

    import xarray as xr

    from gravnav_fg.gravity.io import read_grid

    scenario = tmp_path / "survey.toml"
    scenario.write_text((ROOT / "data" / "scenarios" / "survey.toml").read_text())
    assert main(["map", "error-budget", str(scenario), "--duration", "1500", "--model", "field", "--write"]) == 0
    table = tomllib.loads(scenario.read_text())["estimator"]["map_error"]
    assert table["model"] == "field" and 0.5 < table["sigma_mgal"] < 10 and 0.5 < table["length_km"] < 10
    assert "over the area" in capsys.readouterr().out
    assert main(["map", "scenario", str(scenario), "--duration", "1500", "--out", str(tmp_path / "map.nc")]) == 0
    assert read_grid(tmp_path / "map.nc").identity == table["map_identity"]
    assert main(["simulate", str(scenario), "--seed", "1", "--duration", "1500", "--quiet",
                 "--out", str(tmp_path / "s.nc")]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)       # the budget's map is the stream's: no warning
        assert main(["run", str(tmp_path / "s.nc"), "--estimator", "batch", "--quiet", "--out",
                     str(tmp_path / "batch.nc")]) == 0
    assert main(["map", "correct", str(tmp_path / "batch.nc"), "--map", str(tmp_path / "map.nc"),
                 "--out", str(tmp_path / "corrected.nc")]) == 0
    with xr.open_dataset(tmp_path / "corrected.nc") as ds:
        assert ds["z_sigma"].attrs["units"] == "mGal" and float(ds["z_sigma"].max()) == pytest.approx(table["sigma_mgal"])
        assert ds["z"].shape == ds["z_sigma"].shape
    assert read_grid(tmp_path / "corrected.nc").metadata["corrected_from"] == table["map_identity"]
    assert main(["map", "scenario", str(scenario), "--out", str(tmp_path / "whole.nc")]) == 0   # the 180-min map
    capsys.readouterr()
    assert main(["map", "correct", str(tmp_path / "batch.nc"), "--map", str(tmp_path / "whole.nc"),
                 "--out", str(tmp_path / "c1.nc")]) == 2
    assert f"estimated the error of map {table['map_identity']}" in capsys.readouterr().err
    assert not (tmp_path / "c1.nc").exists()
    assert main(["run", str(tmp_path / "s.nc"), "--estimator", "ekf", "--quiet", "--out",
                 str(tmp_path / "ekf.nc")]) == 0
    capsys.readouterr()
    assert main(["map", "correct", str(tmp_path / "ekf.nc"), "--map", str(tmp_path / "map.nc"),
                 "--out", str(tmp_path / "c2.nc")]) == 2
    assert "ekf.nc" in capsys.readouterr().err and not (tmp_path / "c2.nc").exists()
    assert main(["map", "error-budget", str(scenario), "--node-spacing", "-1"]) == 2
    assert "--node-spacing" in capsys.readouterr().err
    other = tmp_path / "other.toml"
    other.write_text(scenario.read_text().replace(f'map_identity = "{table["map_identity"]}"',
                                                  'map_identity = "0123456789abcdef"'))
    assert main(["simulate", str(other), "--seed", "1", "--duration", "60", "--quiet", "--out", str(tmp_path / "o.nc")]) == 0
    capsys.readouterr()
    assert main(["run", str(tmp_path / "o.nc"), "--estimator", "ekf-full", "--quiet", "--out",
                 str(tmp_path / "o_ekf.nc")]) == 0
    assert "gravnav: warning: [estimator.map_error] was measured for map 0123456789abcdef" in capsys.readouterr().err


def test_map_error_budget_from_a_grid_too_small_names_the_file(tmp_path, capsys):
    from gravnav_fg.gravity.io import write_grid
    from gravnav_fg.gravity.mapdb import MapDatabase

    small = tmp_path / "small.nc"
    write_grid(MapDatabase(np.linspace(30.0, 30.2, 5), np.linspace(124.0, 124.2, 5), np.zeros((5, 5))), small)
    assert main(["map", "error-budget", "--map", str(small)]) == 2
    err = capsys.readouterr().err
    assert "small.nc" in err and "at least 9 x 9" in err
