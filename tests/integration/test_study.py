"""Comparison harness: identical streams per run, a full small study and its report, resuming
a killed study, the Dask executor, and the paired statistics."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from gravnav_fg import metrics
from gravnav_fg.estimators import REFERENCE
from gravnav_fg.report.tables import EFFICIENCY_TITLE
from gravnav_fg.study import BOUND, MATCHING_BOUND, find_pair, result_path, run_seed, run_study, stream_path
from gravnav_fg.study.executors import WORKER_PRELOAD
from gravnav_fg.study.run import simulation_groups
from gravnav_fg.scenario import with_duration
from gravnav_fg.scenario import parse_scenario
from gravnav_fg.simulation import simulate
from gravnav_fg.stream import read_stream, stream_hash, write_stream

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "scenarios" / "paper-nav-grade.toml"
#: Estimators of the full study test: every aided estimator.
STUDY_ESTIMATORS = ("ekf", "ekf-full", "isam2", "pmf-ekf", "batch", "fixed-lag", "pmf")
STUDY_DURATION_S = 180.0


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    return run_study(out, STUDY_ESTIMATORS, scenario=PAPER, runs=2, seed=3, duration_s=STUDY_DURATION_S,
                     workers=2, progress=False)


def _attr(path, name):
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.attrs[name]


def test_run_seeds_are_deterministic_and_distinct():
    seeds = [run_seed(7, r) for r in range(50)]
    assert seeds == [run_seed(7, r) for r in range(50)]
    assert len(set(seeds)) == 50
    assert run_seed(8, 0) != run_seed(7, 0)


def test_with_duration_cuts_the_scenario():
    text = with_duration(PAPER.read_text(), 240.0, str(PAPER))
    assert parse_scenario(text).duration_s == 240.0
    assert parse_scenario(PAPER.read_text()).duration_s == 18000.0


def test_estimators_of_a_run_read_byte_identical_streams(study):
    spec = study.spec
    for run in range(spec.runs):
        path = stream_path(spec, run)
        sha = stream_hash(path)
        hashes = {name: _attr(Path(spec.out) / "solutions" / f"run{run:04d}_{name}.nc", "stream_hash")
                  for name in spec.estimators}
        assert set(hashes.values()) == {sha}, hashes
        assert {s["stream_sha256"] for s in study.summaries if s["run"] == run} == {sha}
    # the runs differ, and a run is reproduced alone from its run seed, byte for byte
    assert stream_hash(stream_path(spec, 0)) != stream_hash(stream_path(spec, 1))
    scenario = parse_scenario(spec.scenario_text, spec.scenario_source)
    again, _ = simulate(scenario, run_seed(spec.seed, 1))
    copy = Path(spec.out) / "again.nc"
    write_stream(again, copy)
    assert stream_hash(copy) == stream_hash(stream_path(spec, 1))


def test_runs_simulated_in_one_task_are_each_the_run_simulated_alone(tmp_path):
    """A study simulates its runs in one task per worker, consecutive runs together (they share
    the true trajectory and the map, made once), each stream byte for byte its run's alone."""
    assert simulation_groups([0, 1, 2, 3, 4], 2) == [(0, 1), (2, 3, 4)]
    assert simulation_groups([7], 2) == [(7,)] and simulation_groups([], 2) == []
    study = run_study(tmp_path / "study", "ekf", scenario=PAPER, runs=2, seed=3, duration_s=150.0, workers=1,
                      bounds=False, reference=False, progress=False)
    assert study.failures == [] and len(study.summaries) == 2
    spec = study.spec
    scenario = parse_scenario(spec.scenario_text, spec.scenario_source)
    for run in range(2):
        alone, _ = simulate(scenario, run_seed(spec.seed, run))
        write_stream(alone, tmp_path / f"alone{run}.nc")
        assert stream_hash(tmp_path / f"alone{run}.nc") == stream_hash(stream_path(spec, run))


def test_a_failed_run_does_not_stop_its_simulation_task(tmp_path, monkeypatch):
    """A run whose simulation raises is reported with its error; the task's next run is still
    simulated and saved."""
    from gravnav_fg import simulation
    from gravnav_fg.study import make_spec
    from gravnav_fg.study.tasks import simulate_task

    spec = make_spec(tmp_path / "study", "ekf", PAPER, runs=2, seed=3, duration_s=150.0, bounds=False)
    stream_path(spec, 0).parent.mkdir(parents=True)
    real = simulation.simulate

    def failing_run_0(scenario, seed, **kwargs):
        if seed == run_seed(3, 0):
            raise RuntimeError("disk full")
        return real(scenario, seed, **kwargs)

    monkeypatch.setattr(simulation, "simulate", failing_run_0)
    made = simulate_task(spec, (0, 1))
    assert made[0] == {"run": 0, "error": "RuntimeError: disk full"} and not stream_path(spec, 0).exists()
    assert made[1]["run"] == 1 and made[1]["sha256"] == stream_hash(stream_path(spec, 1))


def test_study_report_files_hold_every_estimator(study):
    out = Path(study.spec.out)
    names = (REFERENCE,) + STUDY_ESTIMATORS
    assert study.failures == []
    assert sorted(study.executed) == sorted((r, n) for r in range(2) for n in names + (BOUND,))
    doc = json.loads((out / "metrics.json").read_text())
    summary_md = (out / "summary.md").read_text()
    html = (out / "report.html").read_text()
    csv_text = (out / "metrics.csv").read_text()
    for name in names:
        agg = doc["aggregate"][name]
        assert agg["runs"] == 2
        assert np.isfinite(agg["pos_rms_m"]) and agg["pos_rms_m"] > 0
        assert np.isfinite(agg["realtime_ratio"]) and agg["peak_rss_mb"] > 0
        assert f"| {name} | 2 | {agg['pos_rms_m']:.4g} |" in summary_md
        assert f"<td>{name}</td><td>2</td><td>{agg['pos_rms_m']:.4g}</td>" in html
        assert sum(line.split(",")[1] == name for line in csv_text.splitlines()[1:]) == 3  # 2 runs + "all"
    for fig in ("errors_position", "errors_velocity", "errors_attitude", "map_tracks", "nees_position",
                "nees_velocity", "nees_attitude", "nis_gravity", "pos_rms_box", "cost_realtime", "cost_memory"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 1000
    assert html.count("data:image/png;base64,") >= 11
    # consistency of every state group, in every output; paired tests on position, velocity, heading
    for column in ("NEES att inside", "NEES vel inside", "NEES pos inside", "NEES gyro bias inside",
                   "NEES accel bias inside"):
        assert column in summary_md and column in html
    for group in ("att", "vel", "pos", "gyro_bias", "accel_bias"):
        assert 0 <= doc["aggregate"]["ekf-full"][f"nees_{group}_inside"] <= 1
        assert f"nees_{group}_inside" in csv_text.splitlines()[0].split(",")
    for fig in ("nees_gyro_bias", "nees_accelerometer_bias"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 1000
    assert {p["metric"] for p in doc["paired"]} == {"pos_rms_m", "vel_rms_m_s", "att_rms_deg_U"}
    for title in ("per-run position RMS", "per-run velocity RMS", "per-run heading RMS"):
        assert title in summary_md
    assert "src=\"http" not in html and "<script" not in html
    # online modes report update latencies, the reference does not
    assert np.isfinite(doc["aggregate"]["ekf"]["latency_p99_ms"])
    assert np.isnan(doc["aggregate"][REFERENCE]["latency_p50_ms"])


def test_study_results_carry_no_absolute_path_and_say_what_made_them(study):
    out = Path(study.spec.out)
    texts = {name: (out / name).read_text() for name in ("summary.md", "metrics.json", "metrics.csv", "report.html")}
    for name, text in texts.items():
        for absolute in (str(out), str(ROOT), str(Path.home()), "/tmp/"):
            assert absolute not in text, f"{name} records the machine's path {absolute}"
    doc = json.loads(texts["metrics.json"])
    assert {s["stream"] for s in doc["summaries"]} == {stream_path(study.spec, r).relative_to(out).as_posix()
                                                       for r in range(2)}
    made_by = doc["made_by"]
    assert made_by["code_version"] == study.spec.code_version and made_by["command"]
    assert f"`{made_by['command']}`" in texts["summary.md"]
    assert "paper-nav-grade.toml" in texts["summary.md"]


def test_every_study_reports_the_bounds_and_each_estimator_efficiency(study):
    """Bounds computed once per run from the same stream; the accuracy table gets a row per
    bound, an efficiency table names each estimator's matching bound; the figure, metrics.json
    and metrics.csv carry them. Efficiency is the estimator's RMS over the bound's RMS."""
    out = Path(study.spec.out)
    assert set(study.bounds) == {"filter", "fixed-lag", "smoother"}
    for run in range(2):
        assert len(list((out / "results").glob(f"run{run:04d}_{BOUND}_*.nc"))) == 1
    b = study.bounds
    assert b["smoother"]["pos_rms_m"] <= b["fixed-lag"]["pos_rms_m"] <= b["filter"]["pos_rms_m"]
    for name in STUDY_ESTIMATORS:
        agg = study.aggregate[name]
        kind = MATCHING_BOUND[name]
        assert agg["efficiency_bound"] == kind
        assert agg["efficiency"] == pytest.approx(agg["pos_rms_m"] / b[kind]["pos_rms_m"], rel=1e-12)
        assert np.isnan(agg["efficiency_ci_low"])          # two runs: no interval
    summary_md = (out / "summary.md").read_text()
    for kind in b:
        assert f"| bound: {kind} | 2 | {b[kind]['pos_rms_m']:.4g} |" in summary_md
    assert f"## {EFFICIENCY_TITLE}" in summary_md
    assert (out / "figures" / "bounds_position.png").stat().st_size > 1000
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["bounds"]["filter"]["pos_rms_m"] == pytest.approx(b["filter"]["pos_rms_m"])
    assert "bound: smoother" in (out / "metrics.csv").read_text()


def test_result_files_carry_cf_units(study):
    for pattern in ("run0000_fixed-lag_*.nc", f"run0000_{BOUND}_*.nc"):
        path = next((Path(study.spec.out) / "results").glob(pattern))
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            assert ds.attrs["Conventions"].startswith("CF-")
            for name, var in ds.variables.items():
                assert var.attrs.get("units") and var.attrs.get("long_name"), (pattern, name)
    path = next((Path(study.spec.out) / "results").glob("run0000_fixed-lag_*.nc"))
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        assert ds["pos_m"].attrs["units"] == "m" and ds["nis_gravity"].attrs["units"] == "1"


def test_every_task_runs_in_a_new_process_after_a_warm_up(study):
    """Cost figures mean the same for every estimator: each ran in a fresh worker (memory
    from the same start) after an unmeasured warm-up (numba's compile time not counted)."""
    pids = [s["worker_pid"] for s in study.summaries]
    assert len(set(pids)) == len(pids)
    assert all(s["warmup_s"] > 0 for s in study.summaries)


#: SciPy modules a study worker must not load with its common imports (the fork server's
#: preload): scipy.signal (with scipy.stats) and scipy.optimize cost about 1 s and 45 MB per
#: process; only the simulation, the map budget and the point-mass filter use them, lazily.
HEAVY_SCIPY = ("scipy.signal", "scipy.stats", "scipy.optimize")


def test_a_study_worker_loads_no_heavy_scipy_module():
    # and what a handover's worker adds, given the point-mass solution
    modules = WORKER_PRELOAD + ("gravnav_fg.pmf",)
    code = (f"import importlib, sys\nfor m in {modules!r}: importlib.import_module(m)\n"
            f"print(' '.join(m for m in {HEAVY_SCIPY!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == [], f"a study worker's imports load {done.stdout.strip()}"


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc (Linux)")
def test_the_fork_servers_preload_starts_no_thread_after_the_first_module():
    """The fork server forks every worker, and forking a process with more threads is unsafe:
    once the first module has loaded numpy (whose BLAS starts its own threads, made safe to fork
    by the BLAS itself), no preloaded module may start one, GTSAM's included, and readying numba
    must not start numba's thread pool (a parallel kernel would)."""
    code = (f"import importlib, os\nfor m in {WORKER_PRELOAD!r}:\n"
            "    importlib.import_module(m)\n    print(m, len(os.listdir('/proc/self/task')))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    threads = dict(line.split() for line in done.stdout.splitlines())
    assert list(threads) == list(WORKER_PRELOAD)
    assert set(threads.values()) == {threads[WORKER_PRELOAD[0]]}, threads


def test_each_estimator_starts_from_the_runs_solution_it_needs(study):
    """The driver runs each run's batch after its fixed-lag smoother and its ``pmf-ekf`` after
    its point-mass filter (although the study lists them first), and each starts from that
    solution instead of computing it again; its cost includes that solution's wall time."""
    from gravnav_fg.estimators import STARTS_FROM
    from gravnav_fg.solution import read_solution
    from gravnav_fg.study import solution_path

    summary = {(s["run"], s["estimator"]): s for s in study.summaries}
    for run in range(study.spec.n_runs):
        for name in ("batch", "pmf-ekf"):
            source = read_solution(solution_path(study.spec, run, STARTS_FROM[name]))
            assert read_solution(solution_path(study.spec, run, name)).meta["start_given"], name
            cost = summary[(run, name)]
            assert cost["init_wall_s"] == source.wall_time_s
            assert cost["wall_s"] > cost["init_wall_s"] > 0


def test_the_warm_up_runs_first_on_the_head_of_the_stream(study, monkeypatch, tmp_path):
    """... and the estimator runs without the truth in memory; the evaluation reads it after."""
    from gravnav_fg.study import tasks

    spec = study.spec
    seen = []

    def fake_run_estimator(name, stream, map_db, lag_s, config, start=None):
        assert stream.truth is None
        seen.append(float(stream.imu_t[-1]))
        return real(name, stream, map_db, lag_s=lag_s, config=config, start=start)

    real = tasks.run_estimator
    monkeypatch.setattr(tasks, "run_estimator", fake_run_estimator)
    monkeypatch.setattr(tasks, "solution_path", lambda spec, run, name: tmp_path / f"{name}.nc")
    monkeypatch.setattr(tasks, "result_path", lambda spec, run, name, sha: tmp_path / f"{name}_result.nc")
    path = stream_path(spec, 0)
    summary = tasks.estimate_task(spec, 0, "ekf", str(path), stream_hash(path))
    assert seen == [pytest.approx(tasks.WARMUP_S, abs=0.02), pytest.approx(STUDY_DURATION_S, abs=0.02)]
    assert summary["wall_s"] > 0 and summary["warmup_s"] > 0
    ran = next(s for s in study.summaries if s["run"] == 0 and s["estimator"] == "ekf")
    assert np.isfinite(summary["pos_rms_m"]) and summary["pos_rms_m"] == ran["pos_rms_m"]


def test_a_handover_given_its_point_mass_solution_warms_up_as_its_target(study, monkeypatch, tmp_path):
    """The measured run does not run the point-mass filter: the warm-up loads the target's kernels."""
    from gravnav_fg.study import tasks

    seen = []

    def fake_run_estimator(name, stream, map_db, lag_s, config, start=None):
        seen.append((name, start is not None))
        return real(name, stream, map_db, lag_s=lag_s, config=config, start=start)

    real = tasks.run_estimator
    monkeypatch.setattr(tasks, "run_estimator", fake_run_estimator)
    monkeypatch.setattr(tasks, "result_path", lambda spec, run, name, sha: tmp_path / f"{name}_result.nc")
    solution = tasks.solution_path
    monkeypatch.setattr(tasks, "solution_path", lambda spec, run, name: solution(spec, run, name) if name == "pmf"
                        else tmp_path / f"{name}.nc")
    path = stream_path(study.spec, 0)
    tasks.estimate_task(study.spec, 0, "pmf-ekf", str(path), stream_hash(path))
    assert seen == [("ekf", False), ("pmf-ekf", True)]


def test_study_position_rms_matches_an_independent_computation(study):
    spec = study.spec
    stream = read_stream(stream_path(spec, 0))
    with xr.open_dataset(Path(spec.out) / "solutions" / "run0000_ekf.nc", engine="h5netcdf") as ds:
        t, lat, lon = (ds[f"filtered_{k}"].values for k in ("t", "lat", "lon"))
    truth = stream.truth
    i = np.searchsorted(truth.t, t - 1e-9)
    assert np.allclose(truth.t[i], t)
    r = 6378137.0  # a sphere is enough at the 1 % level for a few hundred metres
    de = (lon - truth.lon[i]) * r * np.cos(truth.lat[i])
    dn = (lat - truth.lat[i]) * r
    expected = np.sqrt(np.mean(de**2 + dn**2))
    got = next(s["pos_rms_m"] for s in study.summaries if s["run"] == 0 and s["estimator"] == "ekf")
    assert got == pytest.approx(expected, rel=0.01)
    per_run = [s["pos_rms_m"] for s in study.summaries if s["estimator"] == "ekf"]
    assert study.aggregate["ekf"]["pos_rms_m"] == pytest.approx(np.sqrt(np.mean(np.square(per_run))))


def test_two_runs_never_make_a_significant_verdict(study):
    pair = find_pair(study.paired, "batch", "ekf")
    assert pair is not None and pair["n"] == 2
    assert pair["test"] == "sign" and pair["p_value"] >= 0.5
    assert pair["verdict"].startswith("too few runs")


def test_killed_study_resumes_with_only_the_missing_runs(tmp_path):
    out = tmp_path / "killed"
    args = dict(estimators="ekf", scenario=PAPER, runs=4, seed=5, duration_s=300.0, bounds=False)
    cmd = [sys.executable, "-m", "gravnav_fg.cli", "compare", str(PAPER), "--runs", "4", "--estimators", "ekf",
           "--seed", "5", "--duration", "300", "--workers", "1", "--quiet", "--no-bounds", "--out", str(out)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = out / "results"
    deadline = time.monotonic() + 120
    while not (results.is_dir() and any(results.glob("run*.nc"))):
        assert proc.poll() is None and time.monotonic() < deadline, "study ended or stalled before its first result"
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in results.glob("run*.nc")}
    assert 1 <= len(before) < 8
    study = run_study(out, workers=1, progress=False, **args)
    spec = study.spec
    done_before = {(s["run"], s["estimator"]) for s in study.summaries
                   if result_path(spec, s["run"], s["estimator"], s["stream_sha256"]).name in before}
    everything = {(r, n) for r in range(4) for n in (REFERENCE, "ekf")}
    assert len(done_before) == len(before)
    assert set(study.executed) == everything - done_before
    assert {p.name: p.stat().st_mtime_ns for p in results.glob("run*.nc") if p.name in before} == before
    assert len(list(results.glob("run*.nc"))) == 8
    assert not list(out.rglob(".*.tmp"))


def test_study_directory_of_another_version_gets_a_new_map(tmp_path):
    """A study directory left by another code version or scenario holds a map the new streams
    were not made with: it is re-made instead of failing every run on the map identity."""
    out = tmp_path / "stale"
    kw = dict(estimators="ekf", scenario=PAPER, runs=1, seed=5, duration_s=120.0, reference=False,
              workers=1, progress=False)
    run_study(out, **kw)
    (out / "map.key").write_text("made by another version\n")
    from gravnav_fg.gravity.io import read_grid, write_grid
    from gravnav_fg.gravity.mapdb import MapDatabase
    old = read_grid(out / "map.nc")
    write_grid(MapDatabase(old.lat_deg, old.lon_deg, old.values_mgal + 1.0), out / "map.nc")
    study = run_study(out, **kw)
    assert not study.failures and "ekf" in study.aggregate
    assert (out / "map.key").read_text().strip() != "made by another version"


def test_dask_executor_gives_the_local_metrics(tmp_path):
    from distributed import LocalCluster

    kw = dict(estimators="ekf", scenario=PAPER, runs=2, seed=11, duration_s=120.0, progress=False)
    local = run_study(tmp_path / "local", workers=2, **kw)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        remote = run_study(tmp_path / "dask", executor="dask", scheduler=cluster.scheduler_address, **kw)
    assert len(local.summaries) == len(remote.summaries) == 4
    accuracy = [k for k in local.summaries[0] if k.startswith(("pos_", "vel_", "att_", "nees", "nis_"))]
    assert "pos_rms_m" in accuracy and "nis_gravity_mean" in local.summaries[1]
    for a, b in zip(local.summaries, remote.summaries):
        assert (a["run"], a["estimator"], a["stream_sha256"]) == (b["run"], b["estimator"], b["stream_sha256"])
        for key in accuracy:
            assert a[key] == b[key] or (np.isnan(a[key]) and np.isnan(b[key])), key


def test_paired_test_names_a_winner_only_when_significant():
    rng = np.random.default_rng(0)
    base = rng.uniform(100, 200, 12)
    better = metrics.paired_test(base - 20 - rng.uniform(0, 5, 12), base)
    assert better["test"] == "wilcoxon" and better["p_value"] < 0.01 and better["verdict"] == "first better"
    worse = metrics.paired_test(base, base - 20 - rng.uniform(0, 5, 12))
    assert worse["verdict"] == "second better"
    noise = metrics.paired_test(base + np.array([1.0, -1.0] * 6) * np.arange(1, 13), base)  # ranks 36 vs 42
    assert noise["p_value"] > 0.05 and noise["verdict"] == "no significant difference"
    # five runs all won: the sign test gives 2 * 0.5**5 = 0.0625, not significant
    few = metrics.paired_test(base[:5] - 1, base[:5])
    assert few["test"] == "sign" and few["p_value"] == pytest.approx(0.0625)
    assert few["p_min"] == pytest.approx(0.0625)
    assert few["verdict"] == "too few runs (5 differing pairs cannot reach p < 0.05)"
    # six pairs can (Wilcoxon's exact two-sided minimum is 2 / 2^6), so a split six is no verdict
    six = metrics.paired_test(base[:6] + np.array([-3.0, 1.0, -4.0, 2.0, -5.0, 6.0]), base[:6])
    assert six["test"] == "wilcoxon" and six["p_min"] == pytest.approx(2 / 2**6)
    assert six["verdict"] == "no significant difference"
    same = metrics.paired_test(base, base)
    assert same["test"] == "none" and same["p_value"] == 1.0


def test_error_summary_against_hand_values():
    t = np.arange(4.0)
    pos = np.array([[3.0, 4.0], [0.0, 0.0], [6.0, 8.0], [0.0, 5.0]])
    nan = np.full(4, np.nan)
    err = metrics.TrackErrors(t=t, att_rad=np.zeros((4, 3)) + np.deg2rad([0.1, 0.2, 0.3]),
                              vel_m_s=np.zeros((4, 2)), pos_m=pos, gyro_bias_rad_s=np.zeros((4, 3)),
                              accel_bias_m_s2=np.zeros((4, 3)), nees_att=nan,
                              nees_vel=np.array([1.0, 1.0, 1.0, 1.0]), nees_pos=np.array([1.0, 2.0, np.nan, 100.0]),
                              nees_gyro_bias=np.array([0.1, 0.2, 0.3, 20.0]), nees_accel_bias=nan)
    s = metrics.error_summary(err, cell_m=np.array([5.0, 10.0]))
    assert s["pos_rms_m"] == pytest.approx(np.sqrt((25 + 0 + 100 + 25) / 4))
    assert s["pos_max_m"] == 10.0 and s["pos_final_m"] == 5.0
    assert s["pos_max_cells"] == pytest.approx(6.0 / 5.0)
    assert s["att_rms_deg_U"] == pytest.approx(0.3)
    assert s["nees_pos_mean"] == pytest.approx(103.0 / 3)
    assert s["nees_pos_inside"] == pytest.approx(2.0 / 3)  # 1 and 2 inside [0.05, 7.38]; 100 outside
    assert s["nees_vel_inside"] == 1.0 and np.isnan(s["nees_att_mean"]) and np.isnan(s["nees_att_inside"])
    assert s["nees_gyro_bias_inside"] == pytest.approx(1.0 / 4)  # 3-dof band [0.216, 9.35]: only 0.3
    assert np.isnan(s["nees_accel_bias_inside"])


def test_bias_nees_against_a_hand_computed_value():
    """Bias errors are estimate minus the truth's equivalent bias; NEES e^T P^-1 e per epoch,
    NaN where the track (the paper's EKF: accelerometer) or the truth (recorded data) has none."""
    from gravnav_fg.solution import Track
    from gravnav_fg.trajectory import TruthSamples

    k = 3
    t = np.arange(k, dtype=float)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (k, 1))
    true_gyro = np.tile([1e-7, 2e-7, 3e-7], (k, 1))
    truth = TruthSamples(t=t, lat=np.full(k, 0.5), lon=np.full(k, 2.0), h=np.zeros(k), v_enu=np.zeros((k, 3)),
                         q_bn=q, gyro_bias_rad_s=true_gyro, accel_bias_m_s2=np.zeros((k, 3)))
    cov = np.tile(np.diag([1e-14, 4e-14, 1e-14]), (k, 1, 1))
    track = Track(t=t, lat=truth.lat, lon=truth.lon, h=truth.h, v_enu=truth.v_enu, q_bn=q,
                  att_cov_rad2=np.tile(np.eye(3), (k, 1, 1)), vel_cov_m2_s2=np.tile(np.eye(2), (k, 1, 1)),
                  pos_cov_m2=np.tile(np.eye(2), (k, 1, 1)), gyro_bias_rad_s=true_gyro + [1e-7, 2e-7, 0.0],
                  gyro_bias_cov_rad2_s2=cov)
    err = metrics.track_errors(track, truth)
    np.testing.assert_allclose(err.gyro_bias_rad_s, np.tile([1e-7, 2e-7, 0.0], (k, 1)), atol=1e-20)
    np.testing.assert_allclose(err.nees_gyro_bias, 1.0 + 1.0)        # (1e-7)^2/1e-14 + (2e-7)^2/4e-14
    assert np.isnan(err.nees_accel_bias).all() and np.isnan(err.accel_bias_m_s2).all()
    recorded = metrics.track_errors(track, TruthSamples(**{**truth.__dict__, "gyro_bias_rad_s": None}))
    assert np.isnan(recorded.nees_gyro_bias).all()


def test_dask_executor_without_dask_names_the_extra(monkeypatch):
    """``distributed`` is an optional dependency (the ``dask`` extra), imported only here."""
    from gravnav_fg.errors import InputError
    from gravnav_fg.study import make_executor

    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    with pytest.raises(InputError, match=r"pip install 'gravnav_fg\[dask\]'"):
        make_executor("dask", scheduler="tcp://127.0.0.1:1")
