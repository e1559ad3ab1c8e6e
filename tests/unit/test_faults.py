"""Sensor faults: what the simulator injects, and how the EKF survives each of them."""

import numpy as np
import pytest

from gravnav_fg import metrics
from gravnav_fg.attitude import dcm_from_quat
from gravnav_fg.ekf.filter import EkfConfig, run_ekf
from gravnav_fg.errors import ScenarioError, StreamError
from gravnav_fg.faults import add_outliers, imu_gap_mask
from gravnav_fg.imu_timeline import ImuBuffer, ImuTimeline
from gravnav_fg.online import SampleRefused
from gravnav_fg.scenario import OutlierFault, parse_scenario
from gravnav_fg.simulation import build_field_and_map, simulate
from gravnav_fg.stream import read_stream, write_stream
from gravnav_fg.trajectory import generate_truth

from _paper import paper_text

MGAL = 1e-5


def paper(duration_s, faults="", error_free=False, log_model="enu"):
    text = paper_text(duration_s, error_free).replace('model = "enu"', f'model = "{log_model}"')
    return parse_scenario(text + "\n" + faults, f"paper-{duration_s}.toml")


@pytest.fixture(scope="module")
def short():
    """A 600-s paper run without faults, its truth and (field, map): shared by the fault runs."""
    scenario = paper(600.0)
    truth = generate_truth(scenario)
    fm = build_field_and_map(scenario, truth)
    stream, _ = simulate(scenario, seed=4, field_and_map=fm, truth=truth)
    return truth, fm, stream


def faulty(short, faults, log_model="enu"):
    truth, fm, _ = short
    stream, _ = simulate(paper(600.0, faults, log_model=log_model), seed=4, field_and_map=fm, truth=truth)
    return stream


# ------------------------------------------------------------------ injection

def test_dropouts_remove_exactly_the_window_and_nothing_else(short):
    clean = short[2]
    s = faulty(short, "[[faults.log_dropout]]\nstart_s = 100.0\nduration_s = 60.0\n"
                      "[[faults.gravimeter_dropout]]\nstart_s = 200.0\nduration_s = 120.0\n"
                      "[[faults.gravimeter_dropout]]\nstart_s = 500.0\nduration_s = 10.0\n")
    out_log = (clean.log_t >= 100.0) & (clean.log_t < 160.0)
    assert np.array_equal(s.log_t, clean.log_t[~out_log]) and out_log.sum() == 60
    assert np.array_equal(s.log_v, clean.log_v[~out_log])
    out_g = ((clean.grav_t >= 200.0) & (clean.grav_t < 320.0)) | ((clean.grav_t >= 500.0) & (clean.grav_t < 510.0))
    assert np.array_equal(s.grav_g, clean.grav_g[~out_g]) and out_g.sum() == 130
    assert np.array_equal(s.imu_dv, clean.imu_dv)            # other sensors untouched
    assert s.meta["faults"]["log_dropped"] == 60 and s.meta["faults"]["gravimeter_dropped"] == 130


def test_outliers_and_steps_add_the_stated_magnitudes(short):
    clean = short[2]
    s = faulty(short, "[[faults.gravimeter_outlier]]\nstart_s = 100.0\nduration_s = 100.0\nrate_hz = 0.2\n"
                      "magnitude_mgal = 300.0\n"
                      "[[faults.gravimeter_outlier]]\nstart_s = 300.0\nduration_s = 50.0\ncount = 7\n"
                      "magnitude_mgal = 80.0\n"
                      "[[faults.gravimeter_step]]\nstart_s = 400.0\nmagnitude_mgal = -25.0\n")
    d = (s.grav_g - clean.grav_g) / MGAL
    rate_hits = np.isclose(np.abs(d), 300.0)
    assert np.array_equal(s.grav_t[rate_hits], np.arange(100.0, 200.0, 5.0))
    count_hits = np.isclose(np.abs(d), 80.0)
    assert count_hits.sum() == 7 and np.all((s.grav_t[count_hits] >= 300) & (s.grav_t[count_hits] < 350))
    assert 0 < (d[rate_hits] > 0).sum() < 20                  # random signs, both occur
    assert np.allclose(d[s.grav_t >= 400.0], -25.0) and np.all(d[(s.grav_t < 400) & ~rate_hits & ~count_hits] == 0)


def test_rate_outliers_hit_the_first_sample_at_or_after_each_tick():
    t = np.arange(1.0, 11.0)
    g, hit = add_outliers(t, np.zeros(10), [OutlierFault(2.5, 6.0, 10.0, rate_hz=0.5)], np.random.default_rng(0))
    assert np.array_equal(t[hit], [3.0, 5.0, 7.0])           # ticks 2.5, 4.5, 6.5
    assert np.allclose(np.abs(g[hit]), 10.0 * MGAL)


def test_sea_current_biases_the_enu_log_by_minus_the_current(short):
    clean = short[2]
    s = faulty(short, "[faults.sea_current]\neast_m_s = 0.4\nnorth_m_s = -0.25\n")
    assert np.allclose(s.log_v - clean.log_v, [-0.4, 0.25], atol=1e-12)


def test_sea_current_enters_the_body_log_through_the_water(short):
    truth, fm, _ = short
    clean, _ = simulate(paper(600.0, log_model="body"), seed=4, field_and_map=fm, truth=truth)
    s = faulty(short, "[faults.sea_current]\neast_m_s = 0.4\nnorth_m_s = -0.25\n", log_model="body")
    idx = np.rint(clean.log_t * 100.0).astype(int)
    c_nb = np.swapaxes(dcm_from_quat(truth.q_bn[idx]), -1, -2)
    expect = -(c_nb @ np.array([0.4, -0.25, 0.0]))[:, :2]      # the log's scale factor is 0 here
    assert np.allclose(s.log_v - clean.log_v, expect, atol=1e-9)


def test_imu_gap_removes_whole_samples_and_the_stream_reads_back(short, tmp_path):
    clean = short[2]
    s = faulty(short, "[[faults.imu_gap]]\nstart_s = 200.0\nduration_s = 30.0\n")
    assert len(clean.imu_t) - len(s.imu_t) == 3000
    jump = np.diff(s.imu_t)
    i = int(np.argmax(jump))
    assert s.imu_t[i] == pytest.approx(200.0) and jump[i] == pytest.approx(30.01)
    keep = ~imu_gap_mask(clean.imu_t, paper(600.0, "[[faults.imu_gap]]\nstart_s = 200.0\nduration_s = 30.0\n").faults.imu_gap)
    assert np.array_equal(s.imu_dtheta, clean.imu_dtheta[keep])
    write_stream(s, tmp_path / "gap.nc")
    assert np.array_equal(read_stream(tmp_path / "gap.nc").imu_t, s.imu_t)


def test_map_crop_restricts_the_map_and_refuses_a_start_outside(short):
    truth, _, _ = short
    lat_mid = float(np.rad2deg(truth.lat[30000]))
    scenario = paper(600.0, f"[faults.map_crop]\nlat_max_deg = {lat_mid}\n")
    _, map_db = build_field_and_map(scenario, truth)
    assert map_db.lat_deg[-1] <= lat_mid and map_db.lat_deg[-1] > lat_mid - 0.05
    assert map_db.metadata["map_crop"] == {"lat_max_deg": lat_mid}
    with pytest.raises(ScenarioError) as err:
        build_field_and_map(paper(600.0, "[faults.map_crop]\nlat_min_deg = 30.8\n"), truth)
    assert err.value.key == "faults.map_crop" and "initial position" in str(err.value)


# ------------------------------------------------------------------ IMU timeline

def test_timeline_without_gaps_returns_the_samples_themselves():
    dth = np.random.default_rng(1).normal(size=(50, 3))
    tl = ImuTimeline(np.arange(1, 51) / 10.0, 0.0, 10.0)
    a, b, n_missing, w = tl.block(dth, dth, 10, 30)
    assert tl.n == 50 and tl.gap_s == 0.0 and n_missing == 0 and w == 0.0
    assert np.shares_memory(a, dth) and np.array_equal(a, dth[10:30])


def test_timeline_fills_a_gap_with_the_last_second_and_weights_it_by_age():
    rate = 10.0
    m = np.r_[np.arange(1, 21), np.arange(41, 61)]             # grid samples 21..40 missing (2 s)
    dth = np.arange(40 * 3, dtype=float).reshape(40, 3)
    tl = ImuTimeline(m / rate, 0.0, rate)
    assert tl.n == 60 and tl.gap_s == pytest.approx(2.0)
    a, _, n_missing, w = tl.block(dth, dth, 15, 45)
    assert n_missing == 20
    assert np.array_equal(a[:5], dth[15:20]) and np.array_equal(a[25:], dth[20:25])
    assert np.allclose(a[5:25], dth[10:20].mean(axis=0))         # mean of the last 1 s (10 samples)
    assert w == pytest.approx(2.0**2)                            # telescopes to T_gap^2
    # Split across blocks, the weights still add up to T^2 (variance sigma^2 T^2 at the end).
    parts = [tl.block(dth, dth, lo, lo + 10)[3] for lo in range(10, 50, 10)]
    assert sum(parts) == pytest.approx(4.0)


@pytest.mark.parametrize("present", [
    np.r_[np.arange(1, 21), np.arange(41, 61), np.arange(64, 90)],     # two gaps
    np.r_[np.arange(8, 30), np.arange(33, 50)],                          # a gap at the very start
])
def test_pushed_samples_give_the_timeline_blocks_bit_for_bit(present):
    """:class:`ImuBuffer` (samples pushed one or a few at a time, blocks taken as soon as they
    are ready) gives the blocks and gap weights of :class:`ImuTimeline` on the whole series,
    and keeps no more than the fill window behind the newest block."""
    rate = 10.0
    rng = np.random.default_rng(3)
    dth, dv = rng.normal(size=(present.size, 3)), rng.normal(size=(present.size, 3))
    tl = ImuTimeline(present / rate, 0.0, rate)
    buf = ImuBuffer(0.0, rate)
    edges, taken, i = list(range(0, tl.n + 1, 7)) + [tl.n], [], 0
    for j in np.split(np.arange(present.size), np.arange(3, present.size, 3)):
        buf.push(present[j] / rate, dth[j], dv[j])
        while i + 1 < len(edges) and buf.ready(edges[i + 1]):
            taken.append(buf.take(edges[i], edges[i + 1]))
            i += 1
        assert buf.index.size <= 10 + 3 + 7
    while i + 1 < len(edges):
        assert buf.ready(edges[i + 1], final=True)
        taken.append(buf.take(edges[i], edges[i + 1]))
        i += 1
    for (a, b), got in zip(zip(edges[:-1], edges[1:]), taken):
        want = tl.block(dth, dv, a, b)
        assert all(np.array_equal(x, y) for x, y in zip(got[:2], want[:2])) and got[2:] == want[2:]


def test_pushed_samples_off_the_grid_or_out_of_order_are_refused():
    buf = ImuBuffer(0.0, 10.0)
    buf.push(0.2, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"ending at 0\.2 s: not after the previous sample"):
        buf.push(0.2, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"ending at 0\.305 s: not a whole number"):
        buf.push(0.305, np.zeros(3), np.zeros(3))
    with pytest.raises(SampleRefused, match=r"ending at nan s: not a whole number") as err:
        buf.push(np.nan, np.zeros(3), np.zeros(3))
    assert err.value.reason == "off_grid"
    # in a block, the first refused sample is named, with the grid index of the one before it
    with pytest.raises(SampleRefused, match=r"ending at 0\.4 s: not after the previous sample \(grid index 4\)") as err:
        buf.push(np.array([0.3, 0.4, 0.4]), np.zeros((3, 3)), np.zeros((3, 3)))
    assert err.value.reason == "out_of_order" and buf.last == 2     # nothing of a refused block is kept


def test_timeline_refuses_samples_off_the_grid():
    with pytest.raises(StreamError) as err:
        ImuTimeline(np.array([0.1, 0.2, 0.305]), 0.0, 10.0, source="x.nc")
    assert err.value.key == "imu_t" and "x.nc" in str(err.value)


# ------------------------------------------------------------------ the EKF under faults

def test_ekf_bridges_an_imu_gap_with_error_free_sensors():
    """Last-increment bridging is exact on a straight cruise up to the Earth/transport-rate
    change over the gap: 120 s without IMU data keep the position within metres. Zero
    increments instead would let the attitude drift at Earth rate (0.5 deg in 2 min)."""
    scenario = paper(600.0, "[[faults.imu_gap]]\nstart_s = 200.0\nduration_s = 120.0\n", error_free=True)
    truth = generate_truth(scenario)
    _, map_db = build_field_and_map(scenario, truth)
    stream, _ = simulate(scenario, seed=1, field_and_map=(lambda la, lo: map_db.anomaly(la, lo)[0], map_db), truth=truth)
    sol = run_ekf(stream, map_db, EkfConfig(use_gravity=False))
    err = metrics.track_errors(sol.tracks["filtered"], stream.truth)
    assert sol.counters["imu_gap_s"] == pytest.approx(120.0)
    assert err.horizontal_m.max() < 5.0
    track = sol.tracks["filtered"]
    assert track.t[-1] == pytest.approx(600.0) and np.all(np.diff(track.t) > 0)


def test_ekf_covariance_grows_across_an_imu_gap(short):
    s = faulty(short, "[[faults.imu_gap]]\nstart_s = 200.0\nduration_s = 120.0\n")
    base = run_ekf(short[2], short[1][1], EkfConfig(use_log=False))
    gap = run_ekf(s, short[1][1], EkfConfig(use_log=False))
    i = int(np.searchsorted(gap.tracks["filtered"].t, 320.0))
    sig_base = base.tracks["filtered"].sigma_vel_m_s[i]
    sig_gap = gap.tracks["filtered"].sigma_vel_m_s[i]
    # sigma^2 grows by (0.01 m/s^2 * 120 s)^2 = 1.44 (m/s)^2 at least.
    assert np.all(sig_gap**2 - sig_base**2 > 1.0)
    assert np.all(np.isfinite(gap.tracks["filtered"].lat))


def test_ekf_through_dropouts_counts_only_what_arrived(short):
    s = faulty(short, "[[faults.log_dropout]]\nstart_s = 100.0\nduration_s = 300.0\n"
                      "[[faults.gravimeter_dropout]]\nstart_s = 0.0\nduration_s = 450.0\n")
    sol = run_ekf(s, short[1][1], EkfConfig(gravity_interval_s=30.0))
    assert sol.counters["log_updates"] + sol.counters["log_rejected"] == len(s.log_t) == 300
    assert sol.counters["gravity_updates"] + sol.counters["gravity_rejected"] == 6   # t = 450, 480, ..., 600
    track = sol.tracks["filtered"]
    before, end = np.searchsorted(track.t, [100.0, 399.0])
    assert np.all(track.sigma_vel_m_s[end] > 2.0 * track.sigma_vel_m_s[before])   # no aiding for 5 min
    after = np.searchsorted(track.t, 420.0)
    assert np.all(track.sigma_vel_m_s[after] < 0.5 * track.sigma_vel_m_s[end])    # the log is back


def test_ekf_gates_outliers_and_a_large_step(short):
    s = faulty(short, "[[faults.gravimeter_outlier]]\nstart_s = 0.0\nduration_s = 300.0\nrate_hz = 1.0\n"
                      "magnitude_mgal = 400.0\n[[faults.gravimeter_step]]\nstart_s = 420.0\nmagnitude_mgal = 300.0\n")
    sol = run_ekf(s, short[1][1], EkfConfig(gravity_interval_s=30.0))
    inn = sol.innovations["gravity"]
    # Used samples (one per 30 s): t = 1, 30, ..., 570. Outliers hit t < 300 (10), the step t >= 420 (7).
    assert sol.counters["gravity_rejected"] == 17 and sol.counters["gravity_updates"] == 4
    assert np.array_equal(inn.t[inn.accepted], [300.0, 330.0, 360.0, 390.0])


def test_ekf_leaves_the_cropped_map_and_comes_back():
    """North from 30.62 N, turn round at 560 s. The map is cropped at 30.76 N: nodes up to 30.75,
    so the nine-point gradient (one node in from the edge) is defined up to 30.70 N, left at
    about 445 s and regained at about 790 s."""
    text = paper_text(1200.0)
    text = text.replace("lat_deg = 30.7", "lat_deg = 30.62").replace("heading_deg = 45.0", "heading_deg = 0.0")
    text = text.replace('[[segment]]\nkind = "cruise"\nduration_s = 18000.0',
                        '[[segment]]\nkind = "cruise"\nduration_s = 560.0\n'
                        '[[segment]]\nkind = "turn"\nrate_deg_s = 1.5\nduration_s = 120.0\n'
                        '[[segment]]\nkind = "cruise"\nduration_s = 1200.0')
    crop = parse_scenario(text + "\n[faults.map_crop]\nlat_max_deg = 30.76\n", "out-and-back.toml")
    truth = generate_truth(crop)
    field, map_db = build_field_and_map(crop, truth)
    assert map_db.lat_deg[-1] == pytest.approx(30.75)
    stream, _ = simulate(crop, seed=2, field_and_map=(field, map_db), truth=truth)
    sol = run_ekf(stream, map_db, EkfConfig(gravity_interval_s=10.0))
    inn = sol.innovations["gravity"]
    assert 25 <= sol.counters["gravity_outside_map"] <= 40      # ~345 s off the map, one try per 10 s
    assert inn.t[inn.accepted].min() < 400.0 and inn.t[inn.accepted].max() > 1000.0
    err = metrics.track_errors(sol.tracks["filtered"], stream.truth)
    assert np.all(np.isfinite(err.horizontal_m)) and err.horizontal_m.max() < 1000.0
