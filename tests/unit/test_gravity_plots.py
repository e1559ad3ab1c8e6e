"""Map/track and suitability figures, and the ``map`` command line (plots.py, commands.py)."""

import argparse
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from gravnav_fg.errors import MapError
from gravnav_fg.gravity.commands import add_map_commands
from gravnav_fg.gravity.io import read_grid
from gravnav_fg.gravity.mapdb import MapDatabase
from gravnav_fg.gravity.plots import plot_map, plot_suitability

LAT = 30.0 + 0.05 * np.arange(30)
LON = 124.0 + 0.05 * np.arange(40)
TRACK = (np.deg2rad(np.linspace(30.2, 31.2, 50)), np.deg2rad(np.linspace(124.2, 125.6, 50)))


def map_db():
    la, lo = np.meshgrid(LAT, LON, indexing="ij")
    return MapDatabase(LAT, LON, 30 * np.sin(8 * la) * np.cos(6 * lo))


def read_png(path):
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return plt.imread(path)


def test_plot_map_with_tracks_and_cells(tmp_path):
    plain = read_png(plot_map(map_db(), path=tmp_path / "plain.png"))
    with_track = read_png(plot_map(map_db(), {"true": TRACK}, tmp_path / "track.png"))
    cells = read_png(plot_map(map_db(), {"true": TRACK}, tmp_path / "cells.png", show_cells=True,
                              extent=(30.2, 30.8, 124.2, 124.9)))
    assert plain.shape == with_track.shape and plain.shape[0] > 400
    assert np.std(plain[..., :3]) > 0.05                     # a colour map, not a blank page
    assert np.mean(np.any(plain != with_track, axis=-1)) > 0.001   # the track is drawn
    assert np.mean(np.any(cells != with_track, axis=-1)) > 0.01    # zoom + cell grid differ
    assert plt.get_fignums() == []                                 # figures are closed


def test_plot_suitability(tmp_path):
    img = read_png(plot_suitability(map_db(), tmp_path / "s.png", window=5, tracks={"t": TRACK}))
    assert img.shape[1] > img.shape[0]                         # 3 x 2 panels
    two = read_png(plot_suitability(map_db(), tmp_path / "s2.png", metrics=["std_mgal", "entropy"]))
    assert two.shape != img.shape


def run(argv):
    parser = argparse.ArgumentParser(prog="gravnav")
    add_map_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_map_commands_end_to_end(tmp_path, capsys):
    out = tmp_path / "m.nc"
    truth = tmp_path / "t.nc"
    assert run(["map", "synthesize", "--region", "30", "30.5", "124", "124.6", "--seed", "3",
                "--truth-resolution", "0.01", "--white-error", "1", "--out", str(out),
                "--truth-out", str(truth)]) == 0
    db = read_grid(out)
    assert db.lat_deg[0] <= 30.0 + 1e-9 and db.lon_deg[-1] >= 124.6 - 1e-9     # covers region
    assert read_grid(truth).resolution_deg[0] == pytest.approx(0.01)
    assert db.metadata["map_spec"]["white_error_mgal"] == 1.0
    ascii_path = tmp_path / "g.xyz"
    lo, la = np.meshgrid(db.lon_deg + 360.0, db.lat_deg)
    np.savetxt(ascii_path, np.column_stack([lo.ravel(), la.ravel(), db.values_mgal.ravel() * 10]),
               header="units: gu", comments="# ")
    assert run(["map", "import", str(ascii_path), "--out", str(tmp_path / "imp.nc")]) == 0
    imported = read_grid(tmp_path / "imp.nc")
    np.testing.assert_allclose(imported.values_mgal, db.values_mgal, rtol=1e-12)
    np.testing.assert_allclose(imported.lon_deg, db.lon_deg, atol=1e-9)
    capsys.readouterr()
    assert run(["map", "inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert db.identity in text and "std_mgal" in text
    assert run(["map", "suitability", str(out), "--window", "3",
                "--candidate", "a=30.0,30.25,124.0,124.3", "--candidate", "b=30.25,30.5,124.3,124.6",
                "--plot", str(tmp_path / "s.png")]) == 0
    text = capsys.readouterr().out
    assert "entropy" in text and (tmp_path / "s.png").exists()
    track = tmp_path / "track.csv"
    track.write_text("t,lat_deg,lon_deg\n0,30.1,124.1\n1,30.4,124.5\n")
    assert run(["map", "plot", str(out), "--out", str(tmp_path / "p.png"), "--cells",
                "--track", f"true={track}"]) == 0
    assert (tmp_path / "p.png").exists()
    with pytest.raises(MapError, match="lat_deg"):
        bad = tmp_path / "bad.csv"
        bad.write_text("x,y\n1,2\n")
        run(["map", "plot", str(out), "--out", str(tmp_path / "q.png"), "--track", f"x={bad}"])
    with pytest.raises(MapError, match="--candidate"):
        run(["map", "suitability", str(out), "--candidate", "nobox"])


def test_map_scenario_writes_the_map_a_scenario_builds(tmp_path):
    from gravnav_fg.scenario import load_scenario
    from gravnav_fg.simulation import build_field_and_map, simulate

    scenario_file = Path(__file__).resolve().parents[2] / "data" / "scenarios" / "paper-nav-grade.toml"
    out = tmp_path / "short_map.nc"
    assert run(["map", "scenario", str(scenario_file), "--duration", "120", "--out", str(out)]) == 0
    stream, _ = simulate(load_scenario(scenario_file, 120.0), 1)
    assert read_grid(out).identity == stream.map_identity
    assert build_field_and_map(load_scenario(scenario_file, 120.0))[1].identity == stream.map_identity
