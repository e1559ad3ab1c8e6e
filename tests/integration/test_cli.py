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
