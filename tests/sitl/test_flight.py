"""Flight models: the paper's station-keeping orbit (ERRATA point 12) and waypoint legs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payload.maths.frames import euler_to_quaternion, quaternion_to_rotation
from sitl.flight import G_MPS2, OrbitFlight, WaypointFlight, euler_zyx_to_quaternion

CENTRE = (1000.0, 700.0)


def paper_orbit(**kw) -> OrbitFlight:
    return OrbitFlight(CENTRE, 500.0, 25.0, 500.0, **kw)


def test_orbit_period_radius_speed_altitude():
    orb = paper_orbit()
    assert orb.period_s == pytest.approx(125.66, abs=0.01)  # "about 126 s"
    t = np.linspace(0.0, 300.0, 601)
    p = orb.positions(t)
    assert np.allclose(np.hypot(p[:, 0] - CENTRE[0], p[:, 1] - CENTRE[1]), 500.0)
    assert np.allclose(p[:, 2], 500.0)
    v = orb.velocities(t)
    assert np.allclose(np.linalg.norm(v, axis=1), 25.0)
    assert np.allclose(orb.positions(t + orb.period_s), p, atol=1e-6)
    # the velocity is the derivative of the position
    tf = np.arange(0.0, 20.0, 0.01)
    assert np.allclose(np.gradient(orb.positions(tf), tf, axis=0)[1:-1], orb.velocities(tf)[1:-1], atol=1e-3)


def test_orbit_phase_sets_the_start_point():
    assert np.allclose(paper_orbit().pose(0.0).pos_enu, [1500.0, 700.0, 500.0])
    assert np.allclose(paper_orbit(phase_rad=math.pi / 2).pose(0.0).pos_enu, [1000.0, 1200.0, 500.0])


@pytest.mark.parametrize("clockwise", [False, True])
def test_coordinated_turn_bank_and_tangent_heading(clockwise):
    orb = paper_orbit(clockwise=clockwise)
    bank = math.atan(25.0**2 / (G_MPS2 * 500.0))
    assert math.degrees(bank) == pytest.approx(7.26, abs=0.01)
    for t in np.linspace(0.0, 130.0, 27):
        ps = orb.pose(float(t))
        radial = ps.pos_enu[:2] - np.array(CENTRE)
        heading_vec = np.array([math.sin(ps.yaw_rad), math.cos(ps.yaw_rad)])  # (east, north)
        assert 0.0 <= ps.yaw_rad < 2 * math.pi
        assert abs(heading_vec @ radial) < 1e-6 * 500.0  # tangent to the circle
        assert np.allclose(heading_vec * 25.0, ps.vel_enu[:2], atol=1e-9)
        turn_left = radial[0] * heading_vec[1] - radial[1] * heading_vec[0] > 0  # counter-clockwise
        assert turn_left != clockwise
        # left turn: left wing down (roll < 0); right turn: roll > 0
        assert ps.roll_rad == pytest.approx(-bank if turn_left else bank)
        assert ps.pitch_rad == 0.0
        # coordinated: the centripetal acceleration is g tan(roll), pointing at the centre
        assert np.linalg.norm(ps.acc_enu) == pytest.approx(G_MPS2 * math.tan(bank))
        assert ps.acc_enu[:2] @ radial < 0
        # heading rate: clockwise positive
        assert ps.yaw_rate_rps == pytest.approx((1 if clockwise else -1) * 25.0 / 500.0)


def test_heading_rate_matches_heading_change():
    orb = paper_orbit()
    a, b = orb.pose(10.0), orb.pose(10.1)
    dpsi = (b.yaw_rad - a.yaw_rad + math.pi) % (2 * math.pi) - math.pi
    assert dpsi / 0.1 == pytest.approx(a.yaw_rate_rps, rel=1e-6)


def test_quaternion_is_body_to_ned_and_agrees_with_payload_frames():
    orb = paper_orbit()
    for t in (0.0, 17.0, 61.3, 99.9):
        ps = orb.pose(t)
        q = ps.quaternion_wxyz()
        assert np.isclose(np.linalg.norm(q), 1.0) and q[0] >= 0
        q_ref = np.asarray(euler_to_quaternion(ps.roll_rad, ps.pitch_rad, ps.yaw_rad)).reshape(4)
        assert np.allclose(q, q_ref * np.sign(q_ref[0]), atol=1e-12)
        R = np.asarray(quaternion_to_rotation(q)).reshape(3, 3)
        nose_ned = R @ np.array([1.0, 0.0, 0.0])
        assert np.allclose(nose_ned * 25.0, ps.velocity_ned(), atol=1e-9)  # level flight along the velocity
        # the body z axis tilts towards the centre of the turn (lift points inwards)
        down_ned = R @ np.array([0.0, 0.0, 1.0])
        radial_ned = np.array([ps.pos_enu[1] - CENTRE[1], ps.pos_enu[0] - CENTRE[0], 0.0])
        assert down_ned @ radial_ned > 0  # -z (lift) points inwards


def test_body_rates_of_a_coordinated_turn():
    ps = paper_orbit().pose(5.0)
    p, q, r = ps.body_rates_rps()
    assert p == 0.0
    assert math.hypot(q, r) == pytest.approx(25.0 / 500.0)
    assert q > 0  # pitching up into the turn


def test_euler_quaternion_identity():
    assert np.allclose(euler_zyx_to_quaternion(0.0, 0.0, 0.0), [1, 0, 0, 0])


@pytest.mark.parametrize("field,kw", [("radius_m", {"radius_m": 0.0}), ("speed_mps", {"speed_mps": -1.0}),
                                      ("altitude_m", {"altitude_m": math.nan})])
def test_orbit_refuses_bad_parameters(field, kw):
    args = {"centre_xy_m": CENTRE, "radius_m": 500.0, "speed_mps": 25.0, "altitude_m": 500.0} | kw
    with pytest.raises(ValueError, match=field):
        OrbitFlight(**args)


def test_waypoint_legs_then_hold():
    wp = np.array([[0.0, 0.0, 100.0], [100.0, 0.0, 100.0], [100.0, 0.0, 100.0], [100.0, 100.0, 150.0]])
    fl = WaypointFlight(wp, 10.0)
    assert len(fl.waypoints_enu) == 3  # the duplicate dropped
    assert fl.duration_s == pytest.approx(10.0 + math.hypot(100.0, 50.0) / 10.0)
    assert np.allclose(fl.pose(5.0).pos_enu, [50.0, 0.0, 100.0])
    p1 = fl.pose(5.0)
    assert p1.yaw_rad == pytest.approx(math.pi / 2) and p1.pitch_rad == 0.0 and p1.roll_rad == 0.0
    assert np.allclose(p1.vel_enu, [10.0, 0.0, 0.0])
    p2 = fl.pose(12.0)
    assert p2.yaw_rad == pytest.approx(0.0)
    assert p2.pitch_rad == pytest.approx(math.atan2(50.0, 100.0))
    assert np.linalg.norm(p2.vel_enu) == pytest.approx(10.0)
    end = fl.pose(fl.duration_s + 50.0)
    assert np.allclose(end.pos_enu, wp[-1]) and np.allclose(end.vel_enu, 0.0)
    assert np.allclose(fl.pose(-3.0).pos_enu, wp[0])  # before the start: at the first waypoint
    t = np.linspace(0, 30, 61)
    assert np.allclose(fl.positions(t)[:, :2], np.array([fl.pose(x).pos_enu[:2] for x in t]))


def test_waypoint_loop_returns_to_the_start():
    fl = WaypointFlight(np.array([[0.0, 0.0, 50.0], [100.0, 0.0, 50.0]]), 10.0, loop=True)
    assert fl.duration_s == pytest.approx(20.0)
    assert np.allclose(fl.positions(np.array([0.0, 5.0, 10.0, 15.0, 20.0, 25.0]))[:, 0],
                       [0.0, 50.0, 100.0, 50.0, 0.0, 50.0])
    assert fl.pose(15.0).yaw_rad == pytest.approx(3 * math.pi / 2)


def test_waypoint_refuses_bad_shape():
    with pytest.raises(ValueError, match="waypoints_enu"):
        WaypointFlight(np.zeros((3, 2)), 10.0)
    with pytest.raises(ValueError, match="speed_mps"):
        WaypointFlight(np.zeros((2, 3)), 0.0)
