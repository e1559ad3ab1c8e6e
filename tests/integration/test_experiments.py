"""Every experiment script runs with ``--quick`` and prints its ``figure:`` lines, so that none
of them rots. Where ``--quick`` alone would take minutes, the options below shorten it further
(fewer estimators, one fault, one map factor, a 2.2-h long run); outputs go to the test's directory."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted(p.name for p in (ROOT / "experiments").glob("[!_]*.py"))

#: Options added to ``--quick``, per script ({tmp} is the test's directory).
SHORTER = {
    "bench_ekf.py": ["--repeat", "1"],
    "bench_map.py": [],
    "bench_online.py": ["--hours", "0.5", "--worker-minutes", "5", "--study-runs", "1"],
    "bench_sim.py": ["--repeat", "1"],
    "bench_smoother.py": ["--modes", "fixed-lag,batch"],
    "bounds.py": ["--estimators", "ekf-full,batch", "--study-dir", "{tmp}/study", "--out", "{tmp}/report"],
    "capture_study.py": ["--estimators", "ekf,pmf", "--runs", "1", "--study-dir", "{tmp}/study", "--out", "{tmp}"],
    "ekf_vs_smoother.py": ["--estimators", "ekf,fixed-lag", "--study-dir", "{tmp}/study", "--out", "{tmp}/report"],
    "fault_table.py": ["--only", "gravimeter_outlier", "--estimators", "ekf,fixed-lag,fixed-lag+cauchy", "--out", "{tmp}/fault_table.md"],
    "fixed_lag_sweep.py": ["--lags", "30", "--study-dir", "{tmp}/study", "--out", "{tmp}"],
    "keyframe_sweep.py": ["--estimators", "ekf,fixed-lag", "--study-dir", "{tmp}/study", "--out", "{tmp}"],
    "long_run_memory.py": ["--hours", "2.2"],
    "map_error_budget.py": [],
    "map_error_field.py": ["--runs", "1", "--survey-minutes", "40", "--straight-minutes", "10", "--out", "{tmp}"],
    "map_quality_sweep.py": ["--factors", "map_error", "--study-dir", "{tmp}/study", "--out", "{tmp}"],
    "reproduce_paper.py": ["--out", "{tmp}"],
    "smoother_vs_ekf_60min.py": [],
    "turn_consistency.py": ["--estimators", "ekf-full,fixed-lag", "--study-dir", "{tmp}/study", "--out",
                            "{tmp}/report"],
}


def test_every_script_has_its_shortening_entry():
    assert sorted(SHORTER) == SCRIPTS


@pytest.mark.parametrize("script", SCRIPTS)
def test_experiment_script_runs_quick_and_prints_its_figures(script, tmp_path):
    args = [a.format(tmp=tmp_path) for a in SHORTER.get(script, [])]
    env = dict(os.environ, MPLBACKEND="Agg", TMPDIR=str(tmp_path))
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / script), "--quick", *args], cwd=tmp_path,
                          capture_output=True, text=True, timeout=1200, env=env)
    assert done.returncode == 0, f"{script} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    figures = re.findall(r"^figure: (\w+) = (\S+)( \S+)?$", done.stdout, re.M)
    assert figures, f"{script} printed no figure line:\n{done.stdout[-2000:]}"
    unmeasured = [name for name, value, _ in figures if value.lower() == "nan"]
    assert not unmeasured, f"{script}: figures not measured: {unmeasured}"


def test_a_study_out_of_time_starts_no_task_and_exits_non_zero(tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / "capture_study.py"), "--quick", "--max-minutes",
                           "0", "--estimators", "ekf", "--study-dir", str(tmp_path / "study"), "--out", str(tmp_path)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, MPLBACKEND="Agg", TMPDIR=str(tmp_path)))
    assert done.returncode == 1, done.stdout + done.stderr
    assert "6 tasks not started" in done.stderr and "no run could be measured" in done.stderr
    assert not list((tmp_path / "study").glob("capture_*.json"))


def test_a_study_script_lays_its_config_over_every_run(tmp_path):
    """``--config`` reaches every run of a study script's study: with 2-s keyframes in the file,
    each fixed-lag solution says it ran on them (the paper scenario's are 5 s, the package's 1 s)."""
    from gravnav_fg.solution import read_solution

    config = tmp_path / "keyframes.toml"
    config.write_text("[estimator.graph]\ndt_kf_s = 2.0\n")
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / "ekf_vs_smoother.py"), "--quick", "--estimators",
                           "fixed-lag", "--config", str(config), "--study-dir", str(tmp_path / "study"), "--out",
                           str(tmp_path / "report")], cwd=tmp_path, capture_output=True, text=True, timeout=900,
                          env=dict(os.environ, MPLBACKEND="Agg", TMPDIR=str(tmp_path)))
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    solutions = sorted((tmp_path / "study").rglob("solutions/*_fixed-lag.nc"))
    assert len(solutions) == 3
    assert all(read_solution(path).meta["dt_kf_s"] == 2.0 for path in solutions)
