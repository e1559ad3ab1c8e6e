"""Portable paths and the provenance recorded with results."""

import os
from pathlib import Path

from gravnav_fg.provenance import code_version, command_line, git_commit, portable_path, provenance

ROOT = Path(__file__).resolve().parents[2]


def test_portable_path_is_relative_to_the_first_base_that_holds_it(tmp_path):
    inner = tmp_path / "study" / "streams" / "run0000.nc"
    assert portable_path(inner, tmp_path / "study") == "streams/run0000.nc"
    assert portable_path(inner, tmp_path / "other", tmp_path) == "study/streams/run0000.nc"
    # outside every base: the file name alone, never an absolute path
    assert portable_path("/elsewhere/data/x.nc", tmp_path) == "x.nc"


def test_portable_path_defaults_to_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert portable_path(tmp_path / "a" / "b.toml") == "a/b.toml"
    assert portable_path("a/b.toml") == "a/b.toml"


def test_command_line_names_scripts_portably(monkeypatch):
    monkeypatch.chdir(ROOT)
    script = str(ROOT / "experiments" / "ekf_vs_smoother.py")
    assert command_line([script, "--runs", "20"]) == "python experiments/ekf_vs_smoother.py --runs 20"
    assert command_line(["/opt/venv/bin/gravnav", "compare", "a b.toml"]) == "gravnav compare 'a b.toml'"
    assert command_line(["-c"]) == "python -c"
    # absolute paths among the arguments: relative to the working directory, else the name
    assert (command_line([script, "--study-dir", "/tmp/studies/evs", f"--out={ROOT / 'runs' / 'a'}"])
            == "python experiments/ekf_vs_smoother.py --study-dir evs --out=runs/a")


def test_code_version_and_provenance():
    version = code_version()
    assert version.startswith("0.") and len(version.split("+")[1]) == 12
    p = provenance(["x.py"])
    assert p["code_version"] == version and p["command"] == "python x.py"
    assert not any(os.path.isabs(str(v)) for v in p.values() if v)


def test_git_commit_of_this_checkout():
    commit = git_commit()
    if (ROOT / ".git").exists():
        assert commit is not None and len(commit.removesuffix("-dirty")) >= 12
    else:  # a copy without git metadata records no commit rather than a wrong one
        assert commit is None
