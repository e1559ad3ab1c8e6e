"""The package's Python API: the README's example runs as written, and the lazily loaded
names are the functions they name."""

import re
import subprocess
import sys
from pathlib import Path

import gravnav_fg

ROOT = Path(__file__).resolve().parents[2]


def readme_python_example():
    text = (ROOT / "README.md").read_text()
    match = re.search(r"<!-- tests/unit/test_api.py runs this block -->\n```python\n(.*?)```", text, re.S)
    assert match, "README.md has no marked Python example"
    return match.group(1)


def test_readme_example_runs_and_prints_both_estimators(tmp_path):
    code = readme_python_example()
    assert len(code.strip().splitlines()) <= 12
    (tmp_path / "data").symlink_to(ROOT / "data")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == ["ekf", "fixed-lag"]
    for line in lines:
        rms = float(re.search(r"RMS ([\d.]+) m", line).group(1))
        assert 0.0 < rms < 2000.0  # 10 min of navigation from a 100-m initial error
    assert (tmp_path / "run1.nc").stat().st_size > 0


def test_api_names_resolve_to_their_functions():
    from gravnav_fg.estimators import run_estimator
    from gravnav_fg.simulation import simulate

    assert gravnav_fg.simulate is simulate and gravnav_fg.run_estimator is run_estimator
    for name in gravnav_fg.__all__:
        assert getattr(gravnav_fg, name) is not None, name
        if callable(getattr(gravnav_fg, name)):
            assert getattr(gravnav_fg, name).__doc__, f"{name} has no docstring"
