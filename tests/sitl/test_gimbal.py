"""sitl.gimbal: look angles, ArduPilot's flags-44 report, slew and limits, checked against the
payload's own frame conversion (payload.maths.frames) so both sides of the link agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payload.maths.frames import NED_TO_ENU, gimbal_rotation_to_ned, sensor_rotation_to_enu
from sitl.flight import FlightPose, OrbitFlight
from sitl.gimbal import (
    ARDUPILOT_FLAGS,
    FixedPointing,
    Gimbal,
    GimbalAngles,
    RoiPointing,
    look_angles,
    wrap_pi,
)


def _pose(t_s=0.0, pos=(0.0, 0.0, 500.0), yaw=0.3, roll=-0.2, pitch=0.05) -> FlightPose:
    return FlightPose(t_s=t_s, pos_enu=np.array(pos, float), vel_enu=np.zeros(3), roll_rad=roll,
                      pitch_rad=pitch, yaw_rad=yaw)


def _boresight_via_payload(pose: FlightPose, angles: GimbalAngles) -> np.ndarray:
    """Line of sight in ENU as the payload computes it from the MAVLink report."""
    R = sensor_rotation_to_enu(pose.quaternion_wxyz(), angles.quaternion_relative(), ARDUPILOT_FLAGS)
    return R[:, 0]


def test_look_angles_of_simple_geometries():
    p = np.array([10.0, 20.0, 300.0])
    assert look_angles(p, p - [0, 0, 100]) == pytest.approx((-math.pi / 2, 0.0))
    pitch, yaw = look_angles(p, p + [0, 50, 0])  # due north, level
    assert (pitch, yaw) == pytest.approx((0.0, 0.0))
    pitch, yaw = look_angles(p, p + [100, 0, -100])  # east, 45 deg down
    assert (pitch, yaw) == pytest.approx((-math.pi / 4, math.pi / 2))
    pitch, yaw = look_angles(p, p + [-30, -30, 0])  # south-west
    assert yaw == pytest.approx(math.radians(225.0))
    with pytest.raises(ValueError, match="target_enu"):
        look_angles(p, p)


def test_straight_down_reports_ardupilots_quaternion():
    g = Gimbal()  # default pointing: straight down, yaw along the heading
    a = g.update(_pose())
    np.testing.assert_allclose(a.quaternion_relative(), [math.sqrt(0.5), 0, -math.sqrt(0.5), 0], atol=1e-12)
    assert ARDUPILOT_FLAGS == 44
    np.testing.assert_allclose(_boresight_via_payload(_pose(), a), [0, 0, -1], atol=1e-12)


def test_roi_boresight_agrees_with_payload_conversion():
    orbit = OrbitFlight((1000.0, 700.0), 500.0, 25.0, 500.0)
    target = np.array([1100.0, 650.0, 0.0])
    g = Gimbal(max_rate_rps=None)
    g.point_at(target)
    for t in np.linspace(0.0, orbit.period_s, 9):
        pose = orbit.pose(float(t))
        a = g.update(pose)
        los = (target - pose.pos_enu) / np.linalg.norm(target - pose.pos_enu)
        np.testing.assert_allclose(a.boresight_enu(), los, atol=1e-9)
        np.testing.assert_allclose(_boresight_via_payload(pose, a), los, atol=1e-9)
        assert a.roll_rad == 0.0
        assert a.yaw_rel_rad == pytest.approx(wrap_pi(a.yaw_earth_rad - pose.yaw_rad))


def test_fixed_pointing_in_vehicle_and_earth_frames():
    g = Gimbal(max_rate_rps=None)
    g.point_fixed(math.radians(-30.0), math.radians(90.0))  # right wing, 30 deg down
    a = g.update(_pose(yaw=0.3))
    assert (a.pitch_rad, a.yaw_rel_rad) == pytest.approx((math.radians(-30.0), math.radians(90.0)))
    assert a.yaw_earth_rad == pytest.approx(0.3 + math.radians(90.0))
    g.point_fixed(math.radians(-30.0), math.radians(180.0), yaw_in_earth_frame=True)  # south
    a = g.update(_pose(t_s=1.0, yaw=0.3))
    assert a.yaw_earth_rad == pytest.approx(math.pi)
    np.testing.assert_allclose(_boresight_via_payload(_pose(yaw=0.3), a),
                               [0.0, -math.cos(math.radians(30)), -0.5], atol=1e-12)
    g.neutral()
    assert g.pointing == FixedPointing()


def test_slew_rate_moves_towards_the_demand_at_the_limit():
    g = Gimbal(max_rate_rps=0.5)
    g.update(_pose(t_s=0.0, yaw=0.0))  # starts straight down
    g.point_fixed(0.0, 0.0)  # level, ahead
    a = g.update(_pose(t_s=1.0, yaw=0.0))
    assert a.pitch_rad == pytest.approx(-math.pi / 2 + 0.5)
    pitches = [g.update(_pose(t_s=1.0 + 0.5 * k, yaw=0.0)).pitch_rad for k in range(1, 10)]
    assert np.all(np.diff(pitches) >= 0) and pitches[-1] == pytest.approx(0.0)
    # yaw slews the short way round: from +170 deg to -170 deg is 20 deg
    g2 = Gimbal(pointing=FixedPointing(0.0, math.radians(170.0)), max_rate_rps=math.radians(10.0))
    g2.update(_pose(t_s=0.0, yaw=0.0))
    g2.point_fixed(0.0, math.radians(-170.0))
    a = g2.update(_pose(t_s=1.0, yaw=0.0))
    assert a.yaw_rel_rad == pytest.approx(wrap_pi(math.radians(180.0)))


def test_pitch_is_clamped_to_the_mount_limits():
    g = Gimbal(max_rate_rps=None, pitch_limits_rad=(-math.pi / 2, math.radians(20.0)))
    g.point_at(np.array([0.0, 100.0, 1000.0]))  # far above
    assert g.update(_pose()).pitch_rad == pytest.approx(math.radians(20.0))


def test_follow_tracks_a_moving_target():
    g = Gimbal(max_rate_rps=None)
    g.follow(lambda t: np.array([100.0 + 10.0 * t, 0.0, 0.0]))
    for t in (0.0, 3.0, 7.5):
        pose = _pose(t_s=t)
        a = g.update(pose)
        d = np.array([100.0 + 10.0 * t, 0.0, 0.0]) - pose.pos_enu
        np.testing.assert_allclose(a.boresight_enu(), d / np.linalg.norm(d), atol=1e-12)


def test_bad_gimbal_arguments_name_the_field():
    with pytest.raises(ValueError, match="target_enu"):
        Gimbal().point_at(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="pitch_limits_rad"):
        Gimbal(pitch_limits_rad=(0.5, -0.5))
    with pytest.raises(ValueError, match="max_rate_rps"):
        Gimbal(max_rate_rps=0.0)
    with pytest.raises(ValueError, match="pitch_rad"):
        Gimbal().point_fixed(float("nan"))
    with pytest.raises(ValueError, match="target"):
        Gimbal().follow(42)


# --- ArduPilot's servo mount (MNT1_TYPE 1): body-relative servo angles under horizon flags ---------------
def _servo_angles_of(pose: FlightPose, target: np.ndarray) -> GimbalAngles:
    g = Gimbal(pointing=RoiPointing(tuple(target)), max_rate_rps=None, mount="servo")
    return g.update(pose)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_servo_mount_level_reports_the_demand_itself():
    pose = _pose(roll=0.0, pitch=0.0, yaw=0.7)
    a = _servo_angles_of(pose, np.array([300.0, 200.0, 0.0]))
    np.testing.assert_allclose(a.quaternion_reported(), a.quaternion_relative(), atol=1e-12)
    R = a.sensor_to_ned(pose.quaternion_wxyz())
    los = np.array([300.0, 200.0, -500.0])
    assert _angle_deg(NED_TO_ENU @ R[:, 0], los) < 1e-6


def test_servo_mount_in_a_bank_reports_body_angles_and_looks_to_first_order_where_aimed():
    """A 28 deg bank (a copter circling, AUTOPILOTS.md): the reported roll holds the lean's correction
    (~ -28 deg, not the horizon's 0), the camera looks along R(vehicle) R(servo), near the target (the
    servo law is first order in the lean), and reading the report by its flags is off by about the bank."""
    pose = _pose(roll=math.radians(28.0), pitch=math.radians(-4.0), yaw=1.2, pos=(0.0, 0.0, 100.0))
    target = np.array([60.0, -40.0, 0.0])
    a = _servo_angles_of(pose, target)
    roll_s, _, yaw_s = a.servo_angles()
    assert yaw_s == pytest.approx(a.yaw_rel_rad)
    # the lean rotated into the gimbal's yaw (AP_Mount_Servo): -(roll cos yaw + pitch sin yaw)
    assert math.degrees(roll_s) == pytest.approx(-(28.0 * math.cos(yaw_s) - 4.0 * math.sin(yaw_s)), abs=1e-9)
    vq = pose.quaternion_wxyz()
    R_body = NED_TO_ENU @ gimbal_rotation_to_ned(vq, a.quaternion_reported(), ARDUPILOT_FLAGS, "body")
    np.testing.assert_allclose(R_body, NED_TO_ENU @ a.sensor_to_ned(pose.quaternion_wxyz()), atol=1e-12)
    los = target - pose.pos_enu
    body_err = _angle_deg(R_body[:, 0], los)
    flags_err = _angle_deg(sensor_rotation_to_enu(pose.quaternion_wxyz(), a.quaternion_reported(),
                                                  ARDUPILOT_FLAGS)[:, 0], los)
    assert body_err < 8.0 < 12.0 < flags_err, (body_err, flags_err)


def test_mount_is_checked_and_ardupilot_defaults_to_servo():
    from sitl.gimbal import default_mount

    assert (default_mount("ardupilot"), default_mount("px4")) == ("servo", "stabilised")
    with pytest.raises(ValueError, match="mount"):
        Gimbal(mount="brushless")
    a = Gimbal(mount="stabilised").update(_pose())
    assert a.sensor_to_ned(_pose().quaternion_wxyz()) is None
