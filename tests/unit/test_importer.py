"""Recorded-data CSV import: a simulated stream exported to CSV and imported again gives the
same EKF estimates; bad files are refused naming the file and the column; the CLI and the
comparison harness process an imported (truth-less) stream."""

import json
from pathlib import Path

import numpy as np
import pytest

from gravnav_fg.cli import main
from gravnav_fg.study import run_study
from gravnav_fg.scenario import with_duration
from gravnav_fg.ekf.filter import run_ekf
from gravnav_fg.errors import InputError
from gravnav_fg.gravity.io import write_grid
from gravnav_fg.importer import export_csv, import_csv
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate
from gravnav_fg.stream import read_stream, write_stream

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "scenarios" / "paper-nav-grade.toml"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 120-s simulated stream, its map file, its scenario file and its CSV export."""
    d = tmp_path_factory.mktemp("recorded")
    text = with_duration(PAPER.read_text(), 120.0)
    scenario_file = d / "sensors.toml"
    scenario_file.write_text(text)
    stream, map_db = simulate(parse_scenario(text, str(scenario_file)), 21)
    write_grid(map_db, d / "map.nc")
    return {"dir": d, "text": text, "scenario": scenario_file, "stream": stream, "map": map_db,
            "files": export_csv(stream, d / "csv")}


def test_round_trip_gives_the_same_ekf_estimates(recorded):
    original = recorded["stream"]
    imported = import_csv(recorded["files"], recorded["text"], map_identity=recorded["map"].identity)
    assert imported.truth is None
    for name in ("imu_t", "imu_dtheta", "imu_dv", "log_t", "log_v", "grav_t", "grav_g", "depth_t", "depth_h"):
        assert np.array_equal(getattr(imported, name), getattr(original, name)), name
    assert np.allclose(imported.nav_init.q_bn, original.nav_init.q_bn, rtol=0, atol=1e-15)
    a = run_ekf(original, recorded["map"]).tracks["filtered"]
    b = run_ekf(imported, recorded["map"]).tracks["filtered"]
    assert np.allclose(a.lat, b.lat, rtol=0, atol=1e-13)      # < 1 mm
    assert np.allclose(a.lon, b.lon, rtol=0, atol=1e-13)
    assert np.allclose(a.v_enu, b.v_enu, rtol=0, atol=1e-9)


def test_rates_and_alternative_units_import_to_the_same_stream(recorded, tmp_path):
    files = export_csv(recorded["stream"], tmp_path, imu_form="rates")
    g = np.loadtxt(files["gravimeter"], delimiter=",", skiprows=1)
    np.savetxt(files["gravimeter"], np.column_stack([g[:, 0], g[:, 1] / 1e-5]), delimiter=",",
               header="t_s,g_mgal", comments="", fmt="%.17g")
    dep = np.loadtxt(files["depth"], delimiter=",", skiprows=1)
    np.savetxt(files["depth"], np.column_stack([dep[:, 0], -dep[:, 1] + 0.0]), delimiter=",",
               header="t_s,depth_m", comments="", fmt="%.17g")
    imported = import_csv(files, recorded["text"])
    original = recorded["stream"]
    assert np.allclose(imported.imu_dtheta, original.imu_dtheta, rtol=1e-14, atol=1e-22)
    assert np.allclose(imported.grav_g, original.grav_g, rtol=1e-15)
    assert np.allclose(imported.depth_h, original.depth_h, atol=1e-15)


@pytest.mark.parametrize("file, edit, column", [
    ("imu", lambda lines: [lines[0].replace("dv_z_m_s", "dvz")] + lines[1:], "<columns>"),
    ("log", lambda lines: lines[:3] + [lines[3].replace(lines[3].split(",")[1], "fast")] + lines[4:], "v_east_m_s"),
    ("gravimeter", lambda lines: lines[:2] + [lines[3], lines[2]] + lines[4:], "t_s"),
    ("depth", lambda lines: lines[:5] + [lines[5].rstrip("\n") + ",7\n"] + lines[6:], "line 6"),
    ("initial", lambda lines: lines[:1], "<rows>"),
])
def test_bad_csv_is_refused_naming_file_and_column(recorded, tmp_path, file, edit, column):
    files = export_csv(recorded["stream"], tmp_path)
    lines = files[file].read_text().splitlines(keepends=True)
    files[file].write_text("".join(edit(lines)))
    with pytest.raises(InputError) as info:
        import_csv(files, recorded["text"])
    assert info.value.source == str(files[file]) and column in info.value.key


def test_log_model_mismatch_is_refused(recorded):
    text = recorded["text"].replace('model = "enu"', 'model = "body"')
    with pytest.raises(InputError, match="log.model"):
        import_csv(recorded["files"], text)


def test_cli_import_run_and_truthless_study(recorded, tmp_path, capsys):
    f = recorded["files"]
    stream_file = tmp_path / "imported.nc"
    argv = ["import", "--scenario", str(recorded["scenario"]), "--map", str(recorded["dir"] / "map.nc"),
            "--out", str(stream_file)] + [a for k in ("imu", "log", "gravimeter", "depth", "initial")
                                         for a in (f"--{k}", str(f[k]))]
    assert main(argv) == 0
    assert read_stream(stream_file).truth is None
    assert main(["run", str(stream_file), "--estimator", "ekf", "--map", str(recorded["dir"] / "map.nc"),
                 "--out", str(tmp_path / "sol.nc"), "--quiet"]) == 0
    assert main(["import", "--scenario", str(recorded["scenario"]), "--out", str(tmp_path / "x.nc"),
                 "--imu", str(tmp_path / "missing.csv")] + [a for k in ("log", "gravimeter", "depth", "initial")
                                                             for a in (f"--{k}", str(f[k]))]) == 2
    study = run_study(tmp_path / "study", "ekf", streams=[stream_file], map_path=recorded["dir"] / "map.nc",
                      workers=1, progress=False)
    agg = study.aggregate["ekf"]
    assert not agg["truth"] and "pos_rms_m" not in agg
    assert 0 <= agg["nis_gravity_inside"] <= 1 and np.isfinite(agg["nis_log_avg_mean"])
    figures = {p.name for p in (tmp_path / "study" / "figures").glob("*.png")}
    assert {"map_tracks.png", "nis_gravity.png", "innovations_gravity.png", "innovations_log.png"} <= figures
    assert "errors_position.png" not in figures
    html = (tmp_path / "study" / "report.html").read_text()
    assert "Accuracy" not in html and "no truth" in html
    assert json.loads((tmp_path / "study" / "metrics.json").read_text())["paired"] == []
    # the original (with truth) and imported streams give the same EKF gravity NIS
    original = tmp_path / "original.nc"
    write_stream(recorded["stream"], original)
    with_truth = run_study(tmp_path / "study2", "ekf", streams=[original], map_path=recorded["dir"] / "map.nc",
                           workers=1, progress=False, reference=False)
    assert with_truth.aggregate["ekf"]["nis_gravity_avg_mean"] == pytest.approx(agg["nis_gravity_avg_mean"], rel=1e-9)
    assert with_truth.aggregate["ekf"]["truth"]
