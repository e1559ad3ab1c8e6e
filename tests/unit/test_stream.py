"""Stream files: exact round trip, validation with clear messages, atomic writes."""

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st_h

from gravnav_fg import stream as st
from gravnav_fg.errors import StreamError


def make_stream(n=2000, seed=0, truth=True, log_model="enu", truth_bias=True):
    rng = np.random.default_rng(seed)
    rate = 100.0
    imu_t = np.arange(1, n + 1) / rate
    m = n // 100
    full = SimpleNamespace(t=np.arange(n + 1) / rate, lat=0.5 + rng.normal(0, 1e-3, n + 1),
                           lon=2.1 + rng.normal(0, 1e-3, n + 1), h=rng.normal(-10, 1, n + 1),
                           v_enu=rng.normal(0, 10, (n + 1, 3)), q_bn=rng.normal(0, 1, (n + 1, 4)))
    if truth_bias:
        full.gyro_bias_rad_s, full.accel_bias_m_s2 = rng.normal(0, 1e-7, (n + 1, 3)), rng.normal(0, 5e-3, (n + 1, 3))
    return st.Stream(
        imu_t=imu_t, imu_dtheta=rng.normal(0, 1e-4, (n, 3)), imu_dv=rng.normal(0, 0.1, (n, 3)),
        imu_rate_hz=rate, log_t=np.arange(1, m + 1, dtype=float), log_v=rng.normal(0, 10, (m, 2)),
        log_model=log_model, grav_t=np.arange(1, m + 1, dtype=float),
        grav_g=9.79 + rng.normal(0, 1e-4, m), depth_t=np.arange(1, m + 1, dtype=float),
        depth_h=rng.normal(-10, 0.1, m),
        nav_init=st.NavInit(t0=0.0, lat=0.5358, lon=2.1677, h=-10.0,
                            v_enu=np.array([14.142, 14.142, 0.0]), q_bn=np.array([0.92, 0.0, 0.0, -0.38])),
        truth=st.decimate_truth(full) if truth else None,
        scenario_text='[scenario]\nname = "t\u00e9st"\nduration_s = 20.0\n',
        seeds={"imu": 12345678901234, "log": 2, "gravimeter": 3},
        map_identity="synthetic:seed=7:res=0.05deg:sha256=abc",
        meta={"code_version": "0.1.0", "wall_time_s": 1.2345678901234567},
    )


def assert_streams_equal(a, b):
    for f in dataclasses.fields(st.Stream):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if not f.compare:  # where the stream came from (messages), not its content
            continue
        if f.name in ("nav_init", "truth"):
            assert (x is None) == (y is None)
            if x is not None:
                for g in dataclasses.fields(x):
                    assert (getattr(x, g.name) is None) == (getattr(y, g.name) is None), (f.name, g.name)
                    if getattr(x, g.name) is None:
                        continue
                    u, w = np.asarray(getattr(x, g.name)), np.asarray(getattr(y, g.name))
                    assert u.dtype == w.dtype == np.float64 and np.array_equal(u, w), (f.name, g.name)
        elif isinstance(x, np.ndarray):
            assert y.dtype == np.float64 and y.shape == x.shape and np.array_equal(x, y), f.name
        else:
            assert x == y and type(x) is type(y), f.name


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    s = make_stream()
    path = tmp_path_factory.mktemp("good") / "run.nc"
    st.write_stream(s, path)
    return s, path


def edited(good, out, edit):
    """A copy of the good stream file at ``out``, changed in place by ``edit(h5py.File)``."""
    out.write_bytes(good[1].read_bytes())
    with h5py.File(out, "r+") as f:
        edit(f)
    return out


# ---------------------------------------------------------------- round trip

@pytest.mark.parametrize("truth,log_model,compress", [(True, "enu", False), (False, "body", False),
                                                       (True, "enu", True)])
def test_round_trip_is_exact(tmp_path, truth, log_model, compress):
    s = make_stream(truth=truth, log_model=log_model)
    st.write_stream(s, tmp_path / "s.nc", compress=compress)
    back = st.read_stream(tmp_path / "s.nc")
    assert_streams_equal(s, back)
    assert (back.truth is None) == (not truth)
    assert back.source == str(tmp_path / "s.nc")  # messages about the stream name its file


def test_a_truth_without_imu_biases_reads_back_without_them(tmp_path):
    """Streams written before the truth carried the IMU's equivalent biases still read."""
    s = make_stream(truth_bias=False)
    st.write_stream(s, tmp_path / "s.nc")
    back = st.read_stream(tmp_path / "s.nc")
    assert_streams_equal(s, back)
    assert back.truth.gyro_bias_rad_s is None and back.truth.accel_bias_m_s2 is None
    st.write_stream(make_stream(), tmp_path / "b.nc")
    with_bias = st.read_stream(tmp_path / "b.nc")
    assert with_bias.truth.gyro_bias_rad_s.shape == with_bias.truth.accel_bias_m_s2.shape == (201, 3)


@pytest.mark.parametrize("truth_bias", [True, False])
def test_the_truth_can_be_left_in_the_file_and_read_later(tmp_path, truth_bias):
    """An estimator's read leaves the truth out; read_truth gives exactly what read_stream would."""
    s = make_stream(truth_bias=truth_bias)
    st.write_stream(s, tmp_path / "s.nc")
    without = st.read_stream(tmp_path / "s.nc", truth=False)
    assert without.truth is None
    assert_streams_equal(dataclasses.replace(s, truth=None), without)
    assert_streams_equal(s, dataclasses.replace(without, truth=st.read_truth(tmp_path / "s.nc")))
    st.write_stream(make_stream(truth=False), tmp_path / "recorded.nc")
    assert st.read_truth(tmp_path / "recorded.nc") is None


def test_read_truth_validates_what_it_reads(good, tmp_path):
    def poke(f):
        f["truth_lat"][4] = np.nan

    path = edited(good, tmp_path / "bad_truth.nc", poke)
    assert st.read_stream(path, truth=False).truth is None       # the estimators' read does not look at it
    with pytest.raises(StreamError, match=r"bad_truth\.nc.*truth_lat.*non-finite.*truth_t = 0\.4 s"):
        st.read_truth(path)


def test_empty_sensor_series_round_trip(tmp_path):
    s = dataclasses.replace(make_stream(), log_t=np.zeros(0), log_v=np.zeros((0, 2)))
    st.write_stream(s, tmp_path / "s.nc")
    back = st.read_stream(tmp_path / "s.nc")
    assert back.log_t.shape == (0,) and back.log_v.shape == (0, 2)


def test_decimated_truth_takes_every_stride_th_sample():
    full = SimpleNamespace(t=np.arange(101) / 100.0, lat=np.arange(101.0), lon=np.arange(101.0),
                           h=np.arange(101.0), v_enu=np.ones((101, 3)), q_bn=np.ones((101, 4)))
    tr = st.decimate_truth(full)
    np.testing.assert_array_equal(tr.t, np.arange(0, 101, 10) / 100.0)
    assert tr.v_enu.shape == (11, 3) and tr.q_bn.shape == (11, 4)
    assert len(st.decimate_truth(full, stride=1).t) == 101
    with pytest.raises(ValueError):
        st.decimate_truth(full, stride=0)


def test_hash_is_deterministic_and_sees_one_changed_value(tmp_path):
    s = make_stream()
    st.write_stream(s, tmp_path / "a.nc")
    st.write_stream(s, tmp_path / "b.nc")
    assert st.stream_hash(tmp_path / "a.nc") == st.stream_hash(tmp_path / "b.nc")
    s.grav_g[3] += 1e-12
    st.write_stream(s, tmp_path / "c.nc")
    assert st.stream_hash(tmp_path / "a.nc") != st.stream_hash(tmp_path / "c.nc")
    assert len(st.stream_hash(tmp_path / "a.nc")) == 64


# ---------------------------------------------------------------- refusals

def test_load_netcdf_reads_what_xarray_reads(good, tmp_path):
    """Against xarray's h5netcdf backend: a stream (string and scalar variables, the IMU
    skipped) and a dataset with a coordinate, a dimension without one, a variable named like a
    dimension it does not index, and scalar, array and text attributes."""
    other = xr.Dataset({"a": (("t", "k"), np.arange(6.0).reshape(3, 2), {"units": "m", "scale": 2.5}),
                        "k": (("n",), np.array([4.0, 5.0])), "s": ((), "text"), "i": (("t",), np.arange(3))},
                       coords={"t": ("t", [0.0, 1.0, 2.0], {"long_name": "time"})},
                       attrs={"flags": np.array([1, 2, 3]), "count": 7, "note": "x"})
    other_path = tmp_path / "other.nc"
    other.to_netcdf(other_path, engine="h5netcdf")
    for path, skip in ((good[1], st.IMU_VARIABLES), (other_path, ())):
        loaded, dims = st.load_netcdf(path, skip=skip)
        with xr.open_dataset(path, engine="h5netcdf", decode_cf=False) as ds:
            assert dims == {name: var.dims for name, var in ds.variables.items()}
            assert loaded.identical(ds.drop_vars(list(skip)).load())
    with h5py.File(tmp_path / "grouped.nc", "w") as f:
        f.create_group("g")
    with pytest.raises(ValueError, match="'g' is a group"):
        st.load_netcdf(tmp_path / "grouped.nc")


def test_missing_file(tmp_path):
    with pytest.raises(StreamError, match="nothere.nc"):
        st.read_stream(tmp_path / "nothere.nc")


def test_truncated_file(good, tmp_path):
    _, path = good
    data = path.read_bytes()
    bad = tmp_path / "truncated.nc"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(StreamError, match="truncated.nc") as exc:
        st.read_stream(bad)
    assert "truncated or corrupt" in str(exc.value)


def test_random_bytes_file(tmp_path):
    bad = tmp_path / "noise.nc"
    bad.write_bytes(np.random.default_rng(0).bytes(10_000))
    with pytest.raises(StreamError, match="noise.nc"):
        st.read_stream(bad)


def test_hdf5_header_with_garbage_body(good, tmp_path):
    _, path = good
    data = bytearray(path.read_bytes())
    data[2000:] = np.random.default_rng(1).bytes(len(data) - 2000)
    bad = tmp_path / "garbled.nc"
    bad.write_bytes(bytes(data))
    with pytest.raises(StreamError, match="garbled.nc"):
        st.read_stream(bad)


@pytest.mark.parametrize("var,index,value,when", [
    ("grav_g", 5, np.nan, "grav_t = 6.0 s"),
    ("imu_dv", (17, 2), np.inf, "imu_t = 0.18 s"),
    ("truth_q_bn", (3, 0), -np.inf, "truth_t = 0.3 s"),
    ("nav_init_h", (), np.nan, "index ()"),
])
def test_non_finite_value_names_variable_index_and_time(good, tmp_path, var, index, value, when):
    def poke(f):
        f[var][index] = value

    path = edited(good, tmp_path / "nan.nc", poke)
    with pytest.raises(StreamError) as exc:
        st.read_stream(path)
    msg = str(exc.value)
    assert "nan.nc" in msg and var in msg and when in msg and "non-finite" in msg


@pytest.mark.parametrize("var,i", [("log_t", 7), ("imu_t", 100), ("truth_t", 50)])
def test_backwards_time_names_variable_index_and_values(good, tmp_path, var, i):
    with h5py.File(good[1], "r") as f:
        t = f[var][:]

    def swap(f):
        f[var][i - 1:i + 1] = t[[i, i - 1]]

    bad = edited(good, tmp_path / "backwards.nc", swap)
    with pytest.raises(StreamError) as exc:
        st.read_stream(bad)
    msg = str(exc.value)
    assert "backwards.nc" in msg and var in msg and f"index {i}" in msg
    assert f"{float(t[i])!r} s then {float(t[i - 1])!r} s" in msg and "backwards" in msg


def test_duplicated_timestamp(good, tmp_path):
    def dup(f):
        f["grav_t"][4] = f["grav_t"][3]

    with pytest.raises(StreamError, match=r"grav_t.*duplicated timestamp at index 4"):
        st.read_stream(edited(good, tmp_path / "dup.nc", dup))


@pytest.mark.parametrize("var", ["depth_h", "imu_dtheta", "nav_init_q_bn", "scenario_text", "truth_lat"])
def test_missing_variable_is_named(good, tmp_path, var):
    bad = edited(good, tmp_path / "missing.nc", lambda f: f.move(var, "renamed_" + var))
    with pytest.raises(StreamError, match=rf"missing\.nc: {var}: required variable is missing"):
        st.read_stream(bad)


@pytest.mark.parametrize("attr", ["imu_rate_hz", "log_model", "seeds_json", "map_identity"])
def test_missing_attribute_is_named(good, tmp_path, attr):
    def drop(f):
        del f.attrs[attr]

    with pytest.raises(StreamError, match=rf"{attr}: required attribute is missing"):
        st.read_stream(edited(good, tmp_path / "attr.nc", drop))


@pytest.mark.parametrize("attr,value,expect", [
    ("gravnav_kind", "solution", "expected 'stream'"),
    ("log_model", "dvl", "not one of"),
    ("imu_rate_hz", -100.0, "positive"),
    ("seeds_json", "{not json", "not valid JSON"),
])
def test_bad_attribute_values(good, tmp_path, attr, value, expect):
    def edit(f):
        f.attrs[attr] = value

    with pytest.raises(StreamError, match=rf"{attr}.*{expect}"):
        st.read_stream(edited(good, tmp_path / "attr.nc", edit))


def test_wrong_dimensions_are_refused(good, tmp_path):
    ds = st.read_dataset(good[1], {})
    bad = tmp_path / "dims.nc"
    st.write_dataset_atomic(ds.assign(grav_g=(("depth",), ds["grav_g"].values)), bad)
    with pytest.raises(StreamError, match=r"grav_g: has dimensions \('depth',\), expected \('grav',\)"):
        st.read_stream(bad)


def test_imu_rate_change_is_refused_but_a_gap_is_not(tmp_path):
    s = make_stream()
    s.imu_t[500:] += 0.005                       # half a period: rate change
    st.write_stream(s, tmp_path / "rate.nc")
    with pytest.raises(StreamError, match=r"imu_t: step .* at index 500 .* whole multiple"):
        st.read_stream(tmp_path / "rate.nc")
    s = make_stream()
    s.imu_t[500:] += 0.03                        # three missing samples: a gap
    st.write_stream(s, tmp_path / "gap.nc")
    assert st.read_stream(tmp_path / "gap.nc").imu_t[500] == s.imu_t[500]


# ---------------------------------------------------------------- atomic writes

@pytest.mark.parametrize("existing", [True, False])
def test_failed_write_leaves_old_file_or_nothing(tmp_path, monkeypatch, existing):
    old = make_stream(seed=1)
    path = tmp_path / "out.nc"
    if existing:
        st.write_stream(old, path)

    def broken(self, target, *args, **kwargs):
        Path(target).write_bytes(b"\x89HDF\r\n\x1a\n partial")   # half-written, then the disk fills
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    with pytest.raises(OSError, match="No space"):
        st.write_stream(make_stream(seed=2), path)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == (["out.nc"] if existing else [])
    if existing:
        assert_streams_equal(old, st.read_stream(path))


def test_interrupt_after_writing_still_cleans_up(tmp_path, monkeypatch):
    path = tmp_path / "out.nc"

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        st.write_stream(make_stream(), path)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


WRITER = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from test_stream import make_stream
    from gravnav_fg import stream as st
    s = make_stream(n=200_000, seed=3)
    i = 0
    while True:
        s.meta["iteration"] = float(i)
        st.write_stream(s, sys.argv[1], compress=True)   # slow writes: a wide window to hit
        i += 1
""")


def test_sigkill_during_write_leaves_old_or_new_file_never_partial(tmp_path):
    path = tmp_path / "killed.nc"
    script = tmp_path / "writer.py"
    script.write_text(WRITER.format(tests=str(Path(__file__).parent)))
    expected = make_stream(n=200_000, seed=3)
    stale = 0
    for attempt in range(2):
        proc = subprocess.Popen([sys.executable, str(script), str(path)])
        try:
            deadline = time.monotonic() + 60.0
            seen_target = path.exists()
            while time.monotonic() < deadline:
                temps = [p for p in os.listdir(tmp_path) if p.startswith(".killed.nc.") and p.endswith(".tmp")]
                seen_target = seen_target or path.exists()
                if seen_target and temps:
                    break                                   # a write is in progress right now
                time.sleep(0.002)
            else:
                pytest.fail("the writer never started a second write")
            time.sleep(0.02 * attempt)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        back = st.read_stream(path)                         # complete and valid
        iteration = back.meta["iteration"]
        assert iteration == int(iteration) >= 0
        expected.meta["iteration"] = iteration              # whichever complete write it was
        assert_streams_equal(expected, back)
        for p in os.listdir(tmp_path):                      # stale temporaries only, never the target
            if p.endswith(".tmp"):
                stale += 1
                os.unlink(tmp_path / p)
    assert stale >= 1                                       # some kill really hit a write


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st_h.lists(st_h.tuples(st_h.floats(0.0, 1.0, exclude_max=True), st_h.integers(0, 255)),
                        min_size=1, max_size=8))
def test_fuzzed_bytes_load_or_raise_stream_error(good, tmp_path, edits):
    data = bytearray(good[1].read_bytes())
    for where, byte in edits:
        data[int(where * len(data))] = byte
    path = tmp_path / "fuzz.nc"
    path.write_bytes(bytes(data))
    try:
        st.read_stream(path)
    except StreamError as exc:
        assert "fuzz.nc" in str(exc)


# ---------------------------------------------------------------- generic datasets (solution files)

def test_generic_dataset_validation_follows_the_time_naming_convention(tmp_path):
    t = np.array([0.0, 1.0, 2.0, 1.5])
    ds = xr.Dataset({"filtered_t": (("filtered_time",), t),
                     "filtered_lat": (("filtered_time",), np.array([0.1, 0.2, np.nan, 0.4]))},
                    attrs={"gravnav_kind": "solution"})
    path = tmp_path / "sol.nc"
    st.write_dataset_atomic(ds, path)
    with pytest.raises(StreamError, match=r"sol\.nc: filtered_lat: .* \(filtered_t = 2\.0 s\)"):
        st.read_dataset(path, {"filtered_t": ("filtered_time",)}, kind="solution")
    ds["filtered_lat"].values[2] = 0.3
    st.write_dataset_atomic(ds, path)
    with pytest.raises(StreamError, match=r"filtered_t: time goes backwards at index 3: 2\.0 s then 1\.5 s"):
        st.read_dataset(path, {"filtered_t": ("filtered_time",)}, kind="solution")
    with pytest.raises(StreamError, match=r"gravnav_kind: attribute is 'solution', expected 'stream'"):
        st.read_dataset(path, {})
    ds["filtered_t"].values[3] = 3.0
    st.write_dataset_atomic(ds, path)
    back = st.read_dataset(path, {"filtered_t": ("filtered_time",)}, kind="solution")
    assert np.array_equal(back["filtered_lat"].values, ds["filtered_lat"].values)
    with pytest.raises(StreamError, match=r"filtered_h: required variable is missing"):
        st.read_dataset(path, {"filtered_h": ("filtered_time",)}, kind="solution")
