"""The installed ``gravnav`` command on bad input: exit status 2, one line, no traceback, and
the offending file, option or key named; Ctrl-C ends a study quickly and a rerun resumes it."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import xarray as xr

from _paper import paper_text
from gravnav_fg.gravity.io import write_grid
from gravnav_fg.importer import export_csv
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate
from gravnav_fg.stream import write_stream

#: The console script ``pip install`` made beside this interpreter.
GRAVNAV = Path(sys.executable).with_name("gravnav")


def gravnav(*args, cwd):
    """Run the installed command; returns (exit status, stdout, stderr)."""
    assert GRAVNAV.is_file(), f"{GRAVNAV}: the gravnav command is not installed (pip install .)"
    done = subprocess.run([str(GRAVNAV), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300)
    return done.returncode, done.stdout, done.stderr


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A 120-s scenario, its stream and map, another map, CSV exports, a corrupt stream."""
    d = tmp_path_factory.mktemp("cli")
    text = paper_text(120.0)
    (d / "short.toml").write_text(text)
    stream, map_db = simulate(parse_scenario(text, "short.toml"), 1)
    write_stream(stream, d / "s.nc")
    write_grid(map_db, d / "m.nc")
    other = parse_scenario(text.replace("seed = 20110101", "seed = 20110102", 1), "other.toml")  # another field
    _, other_map = simulate(other, 1)
    write_grid(other_map, d / "other_map.nc")
    export_csv(stream, d / "csv")
    # the CSV importer's scenario without a [field] table: nothing to rebuild a map from
    (d / "nofield.toml").write_text(re.sub(r"^\[field\]\n(?:[^\[].*\n|\n)*", "", text, flags=re.M))
    (d / "corrupt.nc").write_bytes((d / "s.nc").read_bytes()[:4096])
    # mGal values labelled m/s^2 (read as 1e5 times too large)
    with xr.open_dataset(d / "m.nc", engine="h5netcdf") as ds:
        bad = ds.load()
    var = next(v for v in bad.data_vars if bad[v].ndim == 2)
    bad[var].attrs = {"units": "m/s^2"}
    bad.attrs = {}
    bad[[var]].to_netcdf(d / "mislabelled.nc", engine="h5netcdf")
    (d / "a_directory").mkdir()
    (d / "bad_config.toml").write_text("[estimator.graph]\nrobust = \"tukey\"\n")
    return d


def _import_args(d, scenario="short.toml", out="imported.nc", csv="csv"):
    return ["import", "--scenario", scenario, "--out", out] + [
        a for k in ("imu", "log", "gravimeter", "depth", "initial") for a in (f"--{k}", f"{csv}/{k}.csv")]


SYNTH = ["map", "synthesize", "--region", "30", "30.2", "124", "124.2"]
BAD_INPUTS = {
    # name: (arguments, what the message must name)
    "empty region": (["map", "synthesize", "--region", "31", "30", "124", "125", "--out", "x.nc"], "--region"),
    "negative resolution": (SYNTH + ["--resolution", "-0.05", "--out", "x.nc"], "--resolution: -0.05: must be a positive"),
    "even window": (["map", "suitability", "m.nc", "--window", "4"], "--window: 4"),
    "out is a directory": (SYNTH + ["--out", "a_directory"], "a_directory: --out: is a directory"),
    "dask without scheduler": (["compare", "short.toml", "--runs", "1", "--out", "st", "--executor", "dask"],
                               "--scheduler"),
    "negative workers": (["compare", "short.toml", "--runs", "1", "--out", "st", "--workers", "-1"], "--workers"),
    "study of no duration": (["compare", "short.toml", "--runs", "1", "--out", "st", "--duration", "0"],
                             "--duration: 0.0: must be a positive finite number of seconds"),
    "simulate forever": (["simulate", "short.toml", "--seed", "1", "--duration", "inf", "--out", "x.nc"],
                         "--duration: inf: must be a positive finite number of seconds"),
    "live never flushing": (["live", "--from", "-", "--scenario", "short.toml", "--out", "l.csv", "--flush-s", "nan"],
                            "--flush-s: nan: must be a non-negative finite number of seconds"),
    "compare out is a file": (["compare", "short.toml", "--out", "s.nc"], "s.nc: --out: exists and is not a directory"),
    "run into missing directory": (["run", "s.nc", "--estimator", "ekf", "--out", "nodir/x.nc"], "nodir/x.nc: --out"),
    "simulate into missing directory": (["simulate", "short.toml", "--seed", "1", "--out", "nodir/x.nc"],
                                        "nodir/x.nc: --out"),
    "import into missing directory": (_import_args(None, out="nodir/x.nc"), "nodir/x.nc: --out"),
    "synthesize into missing directory": (SYNTH + ["--out", "nodir/x.nc"], "nodir/x.nc: --out"),
    "map of another identity": (["run", "s.nc", "--estimator", "ekf", "--map", "other_map.nc", "--out", "y.nc"],
                                "s.nc: map_identity"),
    "negative lag": (["run", "s.nc", "--estimator", "fixed-lag", "--lag", "-10", "--out", "y.nc"], "--lag: -10"),
    "bad estimator config": (["run", "s.nc", "--estimator", "fixed-lag", "--config", "bad_config.toml", "--out",
                              "y.nc"], "bad_config.toml: estimator.graph.robust: 'tukey'"),
    "bad config in a study": (["compare", "short.toml", "--config", "bad_config.toml", "--out", "st_config"],
                              "bad_config.toml: estimator.graph.robust: 'tukey'"),
    "map units wrong": (["map", "inspect", "mislabelled.nc"], "mislabelled.nc"),
    "corrupt stream in a study": (["compare", "corrupt.nc", "--estimators", "ekf", "--out", "st_corrupt",
                                   "--workers", "1"], "corrupt.nc: <file>: cannot be read"),
    "live from a bad address": (["live", "--from", "udp://127.0.0.1:9", "--scenario", "short.toml", "--out", "l.csv"],
                                "--from: udp://127.0.0.1:9: expected tcp://HOST:PORT"),
    "live on a remote interface": (["live", "--from", "tcp://0.0.0.0:0", "--scenario", "short.toml", "--out",
                                    "l.csv"], "--from: 0.0.0.0: not the loopback interface"),
    "live into missing directory": (["live", "--from", "-", "--scenario", "short.toml", "--out", "nodir/l.csv"],
                                    "nodir/l.csv: --out"),
    "replay at negative speed": (["replay", "s.nc", "--to", "-", "--speed", "-2"], "--speed: -2.0: must be >= 0"),
}


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_input_is_one_line_naming_the_culprit(files, name):
    args, named = BAD_INPUTS[name]
    code, _, err = gravnav(*args, cwd=files)
    assert code == 2, (code, err)
    assert "Traceback" not in err
    message = [line for line in err.splitlines() if line.startswith("gravnav")]
    assert len(message) == 1 and named in message[0], err
    assert ".tmp" not in err and "None" not in message[0] and "np.float64" not in message[0]



def test_replay_into_a_closed_pipe_is_one_line_not_a_traceback(files):
    """``gravnav replay --to -`` whose reader stops (a live estimator that failed, ``head``)."""
    done = subprocess.Popen([str(GRAVNAV), "replay", "s.nc", "--to", "-"], cwd=files, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert done.stdout.read(100).startswith("init ")
    done.stdout.close()
    err = done.stderr.read()
    assert done.wait(timeout=120) == 2, err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert err.splitlines() == ["gravnav: error: --to: -: standard output was closed before the stream was sent "
                                "(the receiver stopped)"]

def test_corrupt_stream_study_writes_no_report(files):
    gravnav("compare", "corrupt.nc", "--estimators", "ekf", "--out", "st_corrupt2", "--workers", "1", cwd=files)
    assert not (files / "st_corrupt2" / "report.html").exists()


def test_implausible_map_values_name_the_units(files):
    code, _, err = gravnav("map", "inspect", "mislabelled.nc", cwd=files)
    assert code == 2 and "are the units right" in err and "m/s^2" in err


def test_non_increasing_csv_time_is_named_as_a_plain_number(files, tmp_path):
    csv = tmp_path / "csv"
    csv.mkdir()
    for f in (files / "csv").iterdir():
        (csv / f.name).write_bytes(f.read_bytes())
    lines = (csv / "log.csv").read_text().splitlines(keepends=True)
    (csv / "log.csv").write_text("".join(lines[:3] + [lines[2]] + lines[4:]))  # a repeated time
    code, _, err = gravnav(*_import_args(None, scenario=files / "short.toml", out="x.nc", csv=csv), cwd=tmp_path)
    t = float(lines[2].split(",")[0])
    assert code == 2 and f"time {t!r} s does not increase" in err and "np.float64" not in err


def test_recorded_stream_without_map_or_field_is_refused(files):
    """A truth-less stream whose scenario has no [field]: no map can be rebuilt, so --map is needed
    (before the fix the run went through with a synthetic map and 0 gravity updates)."""
    code, _, err = gravnav(*_import_args(None, scenario="nofield.toml", out="nofield.nc"), cwd=files)
    assert code == 0, err
    code, _, err = gravnav("run", "nofield.nc", "--estimator", "ekf", "--out", "y.nc", "--quiet", cwd=files)
    assert code == 2 and "nofield.nc: map:" in err and "--map" in err and "Traceback" not in err
    code, _, err = gravnav("run", "nofield.nc", "--estimator", "ekf", "--map", "m.nc", "--out", "y.nc", "--quiet",
                           cwd=files)
    assert code == 0, err


def _interrupt_when_results_appear(cmd, out, cwd, min_results=1):
    """Start ``cmd`` in its own process group, send SIGINT to the group (as a terminal's
    Ctrl-C does) once ``min_results`` result files exist; returns (exit status, stderr,
    seconds from SIGINT to exit)."""
    proc = subprocess.Popen(cmd, cwd=cwd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 240
    while len(list((out / "results").glob("run*.nc"))) < min_results if (out / "results").is_dir() else True:
        assert proc.poll() is None and time.monotonic() < deadline, "study ended or stalled before its results"
        time.sleep(0.05)
    sent = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode, err, time.monotonic() - sent


def test_ctrl_c_stops_a_study_quickly_and_the_rerun_resumes(files):
    out = files / "st_interrupted"
    args = ["compare", "short.toml", "--runs", "3", "--estimators", "ekf", "--duration", "120", "--seed",
            "4", "--workers", "2", "--quiet", "--out", out.name]
    code, err, stop_s = _interrupt_when_results_appear([str(GRAVNAV), *args], out, files)
    assert code == 130 and "Traceback" not in err and "interrupted" in err, err
    assert stop_s < 10.0
    kept = {p.name for p in (out / "results").glob("run*.nc")}
    assert 1 <= len(kept) < 9  # 3 runs x (free-inertial, ekf, bounds)
    code, stdout, err = gravnav(*args, cwd=files)
    assert code == 0, err
    computed = int(re.search(r"(\d+) task\(s\) computed", stdout).group(1))
    assert computed == 9 - len(kept)
    assert {p.name for p in (out / "results").glob("run*.nc")} >= kept
    assert not list(out.rglob(".*.tmp"))  # what a killed worker was writing is gone, never a result


def test_ctrl_c_in_run_ends_without_traceback(files, tmp_path):
    """Also while numba compiles (an empty cache directory forces it): a KeyboardInterrupt
    raised inside the compiler's callbacks cannot unwind and crashed the process (SIGSEGV)."""
    long_stream, _ = simulate(parse_scenario(paper_text(900.0), "long.toml"), 2)
    write_stream(long_stream, files / "long.nc")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    proc = subprocess.Popen([str(GRAVNAV), "run", "long.nc", "--estimator", "batch", "--out", "z.nc"], cwd=files,
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env)
    seen = ""
    while "batch" not in seen:  # the progress bar: imports are done and the estimator runs
        char = proc.stderr.read(1)
        assert char, f"run ended before it started estimating: {seen}"
        seen += char
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err and "interrupted" in err, seen + err
    assert not (files / "z.nc").exists()
