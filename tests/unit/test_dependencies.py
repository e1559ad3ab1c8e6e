"""Every third-party module the project imports is a declared dependency.

deptry (https://deptry.com) reads ``pyproject.toml`` and the imports of every ``.py`` file:
DEP001 (imported, not declared), DEP003 (imported, only installed as a dependency of
something else, so a fresh ``pip install .`` may lack it), DEP004 (a test-only package used by
the package or the experiments) and DEP002 (declared, never imported) fail the test run.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def deptry(*args):
    """Run deptry in the repository root; returns (exit code, its report)."""
    done = subprocess.run([sys.executable, "-m", "deptry", "--no-ansi", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    return done.returncode, done.stdout + done.stderr


def test_package_and_experiments_import_only_declared_dependencies():
    code, report = deptry(".")
    assert code == 0, f"undeclared, transitive, misplaced or unused dependencies:\n{report}"


def test_tests_import_only_declared_dependencies():
    # the tests may use the test extra (DEP004 off) and need not use every dependency (DEP002 off)
    local = [f"--known-first-party={p.stem}" for p in (ROOT / "tests").rglob("*.py")] + ["--known-first-party=gravnav_fg"]
    code, report = deptry("tests", "--exclude", r"\.venv", "--ignore", "DEP002,DEP004", *local)
    assert code == 0, f"tests import undeclared or transitive dependencies:\n{report}"


@pytest.mark.parametrize("module", ["h5py", "scipy", "gtsam"])
def test_the_check_fails_on_a_missing_declaration(tmp_path, module):
    """The check is live: a project that imports ``module`` without declaring it fails."""
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "probe"\nversion = "0"\ndependencies = ["numpy"]\n')
    (tmp_path / "probe.py").write_text(f"import numpy\nimport {module}\n")
    done = subprocess.run([sys.executable, "-m", "deptry", "--no-ansi", "."], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode != 0
    assert module in done.stdout + done.stderr
