"""Tests of the trajectory generator: IMU increments checked against independent derivations
(analytic stationary/cruise values, inertial-frame kinematics from positions and attitudes
alone), positions against velocities (Simpson quadrature, an adaptive ODE solver), and each
segment kind against what it promises."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gravnav_fg import earth
from gravnav_fg.attitude import dcm_from_euler, dcm_from_quat, quat_from_dcm
from gravnav_fg.errors import ScenarioError
from gravnav_fg.scenario import InitialState, Segment, load_scenario
from gravnav_fg.trajectory import PITCH_RATE, generate_truth, plan_motion, truth_from_plan

SCENARIOS = Path(__file__).resolve().parents[2] / "data" / "scenarios"


def make_truth(initial, segments, duration_s, rate_hz=100.0):
    return truth_from_plan(plan_motion(initial, segments, duration_s, rate_hz))


def speed(truth):
    return np.linalg.norm(truth.v_enu, axis=-1)


def r3(angle):
    """Active rotation about z by ``angle`` (vectorized)."""
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def ecef_distance(lat1, lon1, h1, lat2, lon2, h2):
    a = np.stack(earth.geodetic_to_ecef(lat1, lon1, h1), -1)
    b = np.stack(earth.geodetic_to_ecef(lat2, lon2, h2), -1)
    return np.linalg.norm(a - b, axis=-1)


def simpson_positions(truth):
    """lat, lon, h at even sample indices from composite Simpson sums of the rates computed
    from the truth's own velocities (an integration independent of the generator's)."""
    r_m, r_n = earth.radii(truth.lat)
    rates = np.stack([truth.v_enu[:, 1] / (r_m + truth.h),
                      truth.v_enu[:, 0] / ((r_n + truth.h) * np.cos(truth.lat)),
                      truth.v_enu[:, 2]], -1)
    dt = 1.0 / truth.imu_rate_hz
    pairs = dt / 3.0 * (rates[0:-2:2] + 4.0 * rates[1:-1:2] + rates[2::2])
    start = np.array([truth.lat[0], truth.lon[0], truth.h[0]])
    return start + np.concatenate([np.zeros((1, 3)), np.cumsum(pairs, axis=0)])


def assert_positions_match_velocities(truth, tol_m):
    n = (truth.t.size - 1) // 2 * 2 + 1
    pos = simpson_positions(truth)[: (n + 1) // 2]
    lat, lon, h = truth.lat[:n:2], truth.lon[:n:2], truth.h[:n:2]
    r_m, r_n = earth.radii(lat)
    err = np.stack([(pos[:, 0] - lat) * (r_m + h), (pos[:, 1] - lon) * (r_n + h) * np.cos(lat), pos[:, 2] - h], -1)
    assert np.abs(err).max() < tol_m


# --------------------------------------------------------------------------------------------
# Attitude and increments


def test_attitude_follows_the_convention_and_euler_round_trips():
    init = InitialState(lat_deg=-33.0, lon_deg=151.0, heading_deg=250.0, pitch_deg=10.0, roll_deg=-20.0)
    truth = make_truth(init, [Segment("cruise", duration_s=1.0)], 1.0)
    expected = quat_from_dcm(dcm_from_euler(np.deg2rad(250.0), np.deg2rad(10.0), np.deg2rad(-20.0)))
    np.testing.assert_allclose(truth.q_bn, np.broadcast_to(expected, truth.q_bn.shape), atol=1e-15)
    heading, pitch, roll = truth.euler()
    np.testing.assert_allclose(np.rad2deg([heading[-1], pitch[-1], roll[-1]]), [250.0, 10.0, -20.0], atol=1e-12)


def test_stationary_increments_are_earth_rate_and_gravity():
    init = InitialState(lat_deg=30.7, lon_deg=124.2, height_m=-100.0, heading_deg=123.0,
                        pitch_deg=-7.0, roll_deg=12.0)
    truth = make_truth(init, [Segment("cruise", duration_s=10.0)], 10.0)
    lat, h = np.deg2rad(30.7), -100.0
    c_nb = dcm_from_euler(*np.deg2rad([123.0, -7.0, 12.0])).T
    dt = 0.01
    gyro = c_nb @ np.array([0.0, earth.OMEGA_IE * np.cos(lat), earth.OMEGA_IE * np.sin(lat)]) * dt
    accel = c_nb @ np.array([0.0, 0.0, earth.normal_gravity(lat, h)]) * dt
    np.testing.assert_allclose(truth.dtheta, np.broadcast_to(gyro, truth.dtheta.shape), rtol=0, atol=1e-20)
    np.testing.assert_allclose(truth.dv, np.broadcast_to(accel, truth.dv.shape), rtol=0, atol=1e-15)
    assert np.all(truth.lat == lat) and np.all(truth.h == h) and np.all(truth.v_enu == 0.0)


def test_level_cruise_specific_force_is_coriolis_centripetal_and_gravity():
    init = InitialState(lat_deg=30.7, lon_deg=124.2, speed_m_s=20.0, heading_deg=45.0)
    truth = make_truth(init, [Segment("cruise", duration_s=60.0)], 60.0)
    dt = 0.01
    lat = 0.5 * (truth.lat[1:] + truth.lat[:-1])
    h = 0.0 * lat
    v = truth.v_enu[0]
    np.testing.assert_allclose(truth.v_enu, np.broadcast_to(v, truth.v_enu.shape), rtol=0, atol=1e-14)
    w_ie = np.stack(earth.earth_rate_enu(lat), -1)
    w_en = np.stack(earth.transport_rate_enu(lat, h, v[0], v[1]), -1)
    f_n = np.cross(2.0 * w_ie + w_en, v) + np.stack([0 * lat, 0 * lat, earth.normal_gravity(lat, h)], -1)
    c_nb = dcm_from_euler(np.deg2rad(45.0), 0.0, 0.0).T
    np.testing.assert_allclose(truth.dv, f_n @ c_nb.T * dt, rtol=0, atol=1e-13)
    np.testing.assert_allclose(truth.dtheta, (w_ie + w_en) @ c_nb.T * dt, rtol=0, atol=1e-18)
    # The cruise's Coriolis + centripetal part is really present (and large against the tolerance).
    assert np.abs(truth.dv[:, 2] - earth.normal_gravity(lat, h) * dt).min() > 1e-5


def test_increments_match_inertial_frame_kinematics_of_a_manoeuvre():
    """From positions and attitudes alone (C_b^i = C_e^i C_n^e C_b^n, v^i = C_e^i (v^e +
    omega_ie x r^e)): the body rotation between samples must equal dtheta, and the change of
    inertial velocity minus gravitation must equal dv with rotation compensation, up to the
    (tiny) coning and sculling terms of smooth motion."""
    init = InitialState(lat_deg=45.0, lon_deg=10.0, height_m=-30.0, speed_m_s=10.0, heading_deg=10.0,
                        roll_deg=5.0)
    segments = [Segment("accelerate", to_speed_m_s=14.0, accel_m_s2=0.2),
                Segment("turn", rate_deg_s=3.0, duration_s=20.0),
                Segment("depth", to_height_m=-60.0, vertical_rate_m_s=1.0),
                Segment("turn", rate_deg_s=-2.0, to_heading_deg=300.0)]
    truth = make_truth(init, segments, 120.0)
    dt = 0.01
    r_e = np.stack(earth.geodetic_to_ecef(truth.lat, truth.lon, truth.h), -1)
    c_ne = earth.enu_to_ecef_matrix(truth.lat, truth.lon)
    c_ei = r3(earth.OMEGA_IE * truth.t)
    c_bi = c_ei @ c_ne @ dcm_from_quat(truth.q_bn)
    v_e = np.einsum("kij,kj->ki", c_ne, truth.v_enu)
    v_i = np.einsum("kij,kj->ki", c_ei, v_e + np.cross([0.0, 0.0, earth.OMEGA_IE], r_e))
    g_i = np.einsum("kij,kj->ki", c_ei, earth.gravitation_ecef(truth.lat, truth.lon, truth.h))

    rel = np.einsum("kji,kjl->kil", c_bi[:-1], c_bi[1:])
    vex = 0.5 * np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    sin_angle = np.linalg.norm(vex, axis=-1, keepdims=True)
    rotvec = vex * np.arcsin(sin_angle) / sin_angle
    np.testing.assert_allclose(truth.dtheta, rotvec, rtol=0, atol=1e-12)

    dv_i = v_i[1:] - v_i[:-1] - 0.5 * dt * (g_i[1:] + g_i[:-1])
    body = np.einsum("kji,kj->ki", c_bi[:-1], dv_i)
    th, dv = truth.dtheta, truth.dv
    compensated = dv + 0.5 * np.cross(th, dv) + np.cross(th, np.cross(th, dv)) / 6.0
    np.testing.assert_allclose(compensated, body, rtol=0, atol=1e-9)
    # The rotation compensation matters at this tolerance: the check has teeth.
    assert np.abs(dv - body).max() > 1e-6


# --------------------------------------------------------------------------------------------
# Positions versus velocities


def test_positions_are_the_integral_of_the_velocities_in_a_manoeuvre():
    init = InitialState(lat_deg=60.0, lon_deg=-5.0, height_m=-10.0, speed_m_s=6.0, heading_deg=300.0)
    segments = [Segment("turn", rate_deg_s=1.5, to_heading_deg=90.0),
                Segment("depth", to_height_m=-80.0, vertical_rate_m_s=0.8),
                Segment("accelerate", to_speed_m_s=15.0, accel_m_s2=0.1),
                Segment("turn", rate_deg_s=-0.7, duration_s=200.0)]
    plan = plan_motion(init, segments, 900.0, 100.0)
    truth = truth_from_plan(plan)
    assert_positions_match_velocities(truth, tol_m=1e-6)
    # Central differences agree too (second-order accurate, so a looser bound), except across
    # the kinks of the profiles at the pieces' boundaries.
    r_m, r_n = earth.radii(truth.lat[1:-1])
    fd = np.stack([(truth.lon[2:] - truth.lon[:-2]) * (r_n + truth.h[1:-1]) * np.cos(truth.lat[1:-1]),
                   (truth.lat[2:] - truth.lat[:-2]) * (r_m + truth.h[1:-1]),
                   truth.h[2:] - truth.h[:-2]], -1) / 0.02
    smooth = np.ones(truth.t.size, bool)
    smooth[np.cumsum(plan.pieces[:, 0]).astype(int)] = False
    np.testing.assert_allclose(fd[smooth[1:-1]], truth.v_enu[1:-1][smooth[1:-1]], rtol=0, atol=1e-6)


def test_five_hour_cruise_position_matches_an_adaptive_ode_solver():
    init = InitialState(lat_deg=30.7, lon_deg=124.2, speed_m_s=20.0, heading_deg=45.0)
    truth = make_truth(init, [Segment("cruise", duration_s=18000.0)], 18000.0, rate_hz=10.0)
    v_e, v_n = truth.v_enu[0, 0], truth.v_enu[0, 1]

    def rates(_, y):
        r_m, r_n = earth.radii(y[0])
        return [v_n / r_m, v_e / (r_n * np.cos(y[0]))]

    sol = solve_ivp(rates, (0.0, 18000.0), [truth.lat[0], truth.lon[0]], method="DOP853",
                    rtol=1e-13, atol=1e-15)
    lat, lon = sol.y[:, -1]
    assert ecef_distance(lat, lon, 0.0, truth.lat[-1], truth.lon[-1], truth.h[-1]) < 1e-6
    # The 5-h track is long (it really exercises the integration).
    assert ecef_distance(truth.lat[0], truth.lon[0], 0.0, lat, lon, 0.0) > 300e3


# --------------------------------------------------------------------------------------------
# Segment kinds


def test_cruise_accelerate_and_timed_turn():
    init = InitialState(lat_deg=10.0, lon_deg=20.0, speed_m_s=5.0, heading_deg=30.0)
    segments = [Segment("cruise", duration_s=12.345),
                Segment("accelerate", to_speed_m_s=12.0, accel_m_s2=0.3),
                Segment("turn", rate_deg_s=-0.5, duration_s=180.0),
                Segment("accelerate", to_speed_m_s=0.0, accel_m_s2=1.0)]
    truth = make_truth(init, segments, 300.0, rate_hz=20.0)
    ends = truth.segment_end
    # Durations rounded to whole IMU intervals: 12.345 s -> 247; 7/0.3 = 23.33 s -> 467; 180 s; 12 s.
    np.testing.assert_array_equal(np.diff(np.concatenate([[0], ends])), [247, 467, 3600, 240])
    s = speed(truth)
    np.testing.assert_allclose(s[: ends[0] + 1], 5.0, rtol=0, atol=1e-14)
    assert abs(s[ends[1]] - 12.0) < 1e-13
    mid = (ends[0] + ends[1]) // 2
    assert abs(s[mid] - (5.0 + 7.0 * (mid - ends[0]) / 467)) < 1e-12
    heading = np.rad2deg(truth.euler()[0])
    assert abs(heading[ends[2]] - 300.0) < 1e-10  # 30 - 90 deg
    assert s[ends[3]] < 1e-13 and np.all(s[ends[3]:] < 1e-13)  # stopped, then stays put
    assert np.all(truth.lat[ends[3]:] == truth.lat[ends[3]])


def test_turn_to_heading_takes_the_sign_of_the_rate():
    init = InitialState(lat_deg=10.0, lon_deg=20.0, speed_m_s=5.0, heading_deg=30.0)
    segments = [Segment("turn", rate_deg_s=-1.0, to_heading_deg=120.0),   # the long way: 270 deg
                Segment("turn", rate_deg_s=0.7, to_heading_deg=130.0)]    # 10 deg in 14.29 s
    truth = make_truth(init, segments, 400.0, rate_hz=50.0)
    ends = truth.segment_end
    assert ends[0] == 270 * 50 and ends[1] - ends[0] == round(10.0 / 0.7 * 50)
    heading = np.rad2deg(truth.euler()[0])
    assert abs(heading[ends[0]] - 120.0) < 1e-10 and abs(heading[ends[1]] - 130.0) < 1e-10
    assert abs(heading[ends[0] // 2] - 255.0) < 1e-10  # 30 - 135 deg
    # Segments end before the duration: the vehicle cruises on.
    np.testing.assert_allclose(heading[ends[1]:], 130.0, atol=1e-10)
    np.testing.assert_allclose(speed(truth), 5.0, rtol=1e-14)


def test_depth_change_reaches_the_height_at_the_vertical_rate():
    init = InitialState(lat_deg=30.7, lon_deg=124.2, height_m=-20.0, speed_m_s=12.0)
    segments = [Segment("depth", to_height_m=-150.0, vertical_rate_m_s=0.5),
                Segment("depth", to_height_m=-149.8, vertical_rate_m_s=0.5),   # too short to hold
                Segment("cruise", duration_s=10.0)]
    truth = make_truth(init, segments, 400.0)
    ends = truth.segment_end
    assert abs(truth.h[ends[0]] + 150.0) < 1e-9 and abs(truth.h[ends[1]] + 149.8) < 1e-9
    np.testing.assert_allclose(truth.h[ends[1]:], -149.8, atol=1e-9)
    pitch = truth.euler()[1]
    assert pitch[0] == 0.0 and abs(pitch[ends[0]]) < 1e-15 and abs(pitch[ends[1]]) < 1e-15
    v_up = truth.v_enu[: ends[0], 2]
    assert abs(v_up.min() + 0.5) < 0.005 and v_up.max() <= 1e-15
    ramp = np.arcsin(0.5 / 12.0) / PITCH_RATE
    assert abs(ends[0] * 0.01 - (130.0 / 0.5 + ramp)) < 0.5
    assert np.all(np.abs(np.diff(pitch)) <= PITCH_RATE * 0.01 * (1.0 + 1e-9))
    np.testing.assert_allclose(speed(truth), 12.0, rtol=1e-14)


def test_depth_change_needs_a_vertical_rate_below_the_speed():
    init = InitialState(lat_deg=30.7, lon_deg=124.2, speed_m_s=0.4)
    with pytest.raises(ScenarioError, match=r"segment\[1\]\.vertical_rate_m_s"):
        plan_motion(init, [Segment("cruise", duration_s=1.0),
                           Segment("depth", to_height_m=-10.0, vertical_rate_m_s=0.5)], 100.0, 100.0,
                    source="test.toml")


@pytest.mark.parametrize("heading_deg, lat_deg, lon_deg", [
    (0.0, 30.55, 124.35),     # sharp turn to starboard (south-east)
    (200.0, 30.7, 124.6),     # due east along a parallel, turn to port ... the short way
    (45.0, 30.75, 124.25),    # close waypoint (~7 km) right ahead
])
def test_waypoint_leg_arrives(heading_deg, lat_deg, lon_deg):
    init = InitialState(lat_deg=30.7, lon_deg=124.2, height_m=-50.0, speed_m_s=8.0, heading_deg=heading_deg)
    segments = [Segment("waypoint", lat_deg=lat_deg, lon_deg=lon_deg, turn_rate_deg_s=0.5)]
    target = np.deg2rad(lat_deg), np.deg2rad(lon_deg)
    truth = make_truth(init, segments, earth.rhumb_line(np.deg2rad(30.7), np.deg2rad(124.2), *target)[1] / 8.0 + 800.0)
    end = truth.segment_end[0]
    assert end < truth.t.size - 1
    miss = ecef_distance(truth.lat[end], truth.lon[end], truth.h[end], *target, truth.h[end])
    leg_start = np.flatnonzero(np.abs(np.diff(truth.euler()[0][: end + 1])) > 0)
    leg_start = leg_start[-1] + 1 if leg_start.size else 0
    bearing, length = earth.rhumb_line(truth.lat[leg_start], truth.lon[leg_start], *target)
    assert miss < 8.0 * 0.01 / 2 + 1e-7 * length + 1e-3
    heading = truth.euler()[0]
    np.testing.assert_allclose(np.mod(heading[leg_start:end + 1] - bearing + np.pi, 2 * np.pi) - np.pi, 0.0,
                               atol=1e-12)
    turned = np.mod(heading[leg_start] - np.deg2rad(heading_deg) + np.pi, 2 * np.pi) - np.pi
    assert abs(leg_start * 0.01 - abs(turned) / np.deg2rad(0.5)) <= 0.005 + 1e-9  # at the given rate


def test_scenario_is_cut_at_its_duration():
    init = InitialState(lat_deg=0.0, lon_deg=0.0, speed_m_s=3.0)
    segments = [Segment("cruise", duration_s=50.0), Segment("turn", rate_deg_s=1.0, duration_s=100.0),
                Segment("accelerate", to_speed_m_s=5.0, accel_m_s2=0.1)]
    truth = make_truth(init, segments, 100.0, rate_hz=10.0)
    assert truth.t.size == 1001 and truth.t[-1] == 100.0 and truth.dtheta.shape == (1000, 3)
    np.testing.assert_array_equal(truth.segment_end, [500, 1000, 1000])
    assert abs(np.rad2deg(truth.euler()[0][-1]) - 50.0) < 1e-10


# --------------------------------------------------------------------------------------------
# Shipped scenarios


def test_manoeuvre_scenario_generates_consistently():
    scenario = load_scenario(SCENARIOS / "manoeuvre.toml")
    truth = generate_truth(scenario)
    n = 1_800_000
    assert truth.t.shape == (n + 1,) and truth.dv.shape == (n, 3) and truth.t[-1] == 18000.0
    for name in ("lat", "lon", "h", "v_enu", "q_bn", "dtheta", "dv"):
        assert np.all(np.isfinite(getattr(truth, name))), name
    np.testing.assert_allclose(np.linalg.norm(truth.q_bn, axis=-1), 1.0, atol=1e-15)
    ends = truth.segment_end
    assert np.all(np.diff(ends) > 0) and ends[-1] == n
    assert abs(truth.h[ends[3]] + 150.0) < 1e-8 and abs(truth.h[-1] + 50.0) < 1e-8
    miss = ecef_distance(truth.lat[ends[7]], truth.lon[ends[7]], truth.h[ends[7]],
                         np.deg2rad(31.3), np.deg2rad(124.9), truth.h[ends[7]])
    assert miss < 0.1
    assert_positions_match_velocities(truth, tol_m=1e-5)
    coarse = truth.sample(100)
    assert coarse.t.size == 18001 and np.all(coarse.lat == truth.lat[::100])
