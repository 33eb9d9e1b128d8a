"""Tests of the frame helpers (quaternions, Euler angles, NED/ENU, gimbal composition)."""

from __future__ import annotations

import numpy as np
import pytest

from payload.maths.frames import (
    ENU_TO_NED,
    GIMBAL_DEVICE_FLAGS_PITCH_LOCK,
    GIMBAL_DEVICE_FLAGS_ROLL_LOCK,
    GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME,
    GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
    GIMBAL_DEVICE_FLAGS_YAW_LOCK,
    NED_TO_ENU,
    enu_to_ned,
    euler_to_quaternion,
    fixed_mount_rotation_to_ned,
    gimbal_yaw_in_earth_frame,
    ned_to_enu,
    quaternion_multiply,
    quaternion_to_euler,
    quaternion_to_rotation,
    rotation_to_quaternion,
    sensor_rotation_to_enu,
    sensor_rotation_to_ned,
    validate_quaternion,
    yaw_rotation,
)

ARDUPILOT_FLAGS = 44  # ROLL_LOCK | PITCH_LOCK | YAW_IN_VEHICLE_FRAME (AUTOPILOTS.md)
LOOK_DOWN_Q = np.array([0.7071, 0.0, -0.7071, 0.0])  # as ArduPilot reports it (pitch -90 deg)


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _random_angles(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-np.pi, np.pi, n))


def test_flag_values_match_mavlink() -> None:
    assert (GIMBAL_DEVICE_FLAGS_ROLL_LOCK, GIMBAL_DEVICE_FLAGS_PITCH_LOCK, GIMBAL_DEVICE_FLAGS_YAW_LOCK) == (
        4,
        8,
        16,
    )
    assert (GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) == (32, 64)
    assert ARDUPILOT_FLAGS == (
        GIMBAL_DEVICE_FLAGS_ROLL_LOCK
        | GIMBAL_DEVICE_FLAGS_PITCH_LOCK
        | GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    )


def test_euler_to_rotation_is_zyx() -> None:
    rng = np.random.default_rng(1)
    for roll, pitch, yaw in zip(*_random_angles(rng, 20), strict=True):
        R = quaternion_to_rotation(euler_to_quaternion(roll, pitch, yaw))
        np.testing.assert_allclose(R, _rz(yaw) @ _ry(pitch) @ _rx(roll), atol=1e-14)


def test_euler_quaternion_round_trip() -> None:
    rng = np.random.default_rng(2)
    roll, pitch, yaw = _random_angles(rng, 500)
    r2, p2, y2 = quaternion_to_euler(euler_to_quaternion(roll, pitch, yaw))
    np.testing.assert_allclose(r2, roll, atol=1e-12)
    np.testing.assert_allclose(p2, pitch, atol=1e-12)
    np.testing.assert_allclose(y2, yaw, atol=1e-12)


def test_quaternion_rotation_round_trip() -> None:
    rng = np.random.default_rng(3)
    q = rng.normal(size=(1000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    R = quaternion_to_rotation(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    np.testing.assert_allclose(rotation_to_quaternion(R), q, atol=1e-14)
    # The 180-degree rotations (w = 0), where a trace-only extraction would divide by zero.
    for axis in np.eye(3):
        qa = np.concatenate([[0.0], axis])
        np.testing.assert_allclose(rotation_to_quaternion(quaternion_to_rotation(qa)), qa, atol=1e-15)


def test_quaternion_product_composes_rotations() -> None:
    rng = np.random.default_rng(4)
    a = euler_to_quaternion(*_random_angles(rng, 10))
    b = euler_to_quaternion(*_random_angles(rng, 10))
    np.testing.assert_allclose(
        quaternion_to_rotation(quaternion_multiply(a, b)),
        quaternion_to_rotation(a) @ quaternion_to_rotation(b),
        atol=1e-14,
    )


def test_validate_quaternion() -> None:
    q = validate_quaternion(np.array([1.0 + 1e-4, 0.0, 0.0, 0.0]))  # small deviation: normalised
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)
    with pytest.raises(ValueError, match=r"gimbal_q=\[0.5, 0.0, 0.0, 0.0\]: norm 0.5 is not 1"):
        validate_quaternion([0.5, 0.0, 0.0, 0.0], "gimbal_q")
    with pytest.raises(ValueError, match="not finite"):
        validate_quaternion([np.nan, 0.0, 0.0, 0.0])  # MAVLink's "ignore this field"
    with pytest.raises(ValueError, match="expected"):
        validate_quaternion([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not a rotation matrix"):
        rotation_to_quaternion(np.diag([1.0, 1.0, -1.0]))


def test_ned_enu_conversions() -> None:
    v_ned = np.array([[100.0, 20.0, -50.0], [1.0, 2.0, 3.0]])  # 100 m North, 20 m East, 50 m up
    np.testing.assert_array_equal(ned_to_enu(v_ned)[0], [20.0, 100.0, 50.0])
    np.testing.assert_array_equal(enu_to_ned(ned_to_enu(v_ned)), v_ned)
    np.testing.assert_array_equal(v_ned @ NED_TO_ENU.T, ned_to_enu(v_ned))
    np.testing.assert_array_equal(NED_TO_ENU @ ENU_TO_NED, np.eye(3))


def test_straight_down_gimbal_boresight_points_down() -> None:
    rng = np.random.default_rng(5)
    roll, pitch, yaw = rng.uniform(-0.3, 0.3, 30), rng.uniform(-0.3, 0.3, 30), rng.uniform(-np.pi, np.pi, 30)
    vq = euler_to_quaternion(roll, pitch, yaw)  # a banking, pitching vehicle, any heading
    R = sensor_rotation_to_ned(vq, LOOK_DOWN_Q, ARDUPILOT_FLAGS)
    assert R.shape == (30, 3, 3)
    np.testing.assert_allclose(R[:, :, 0], np.broadcast_to([0.0, 0.0, 1.0], (30, 3)), atol=1e-12)
    # The image "up" (-z sensor) then points along the vehicle heading on the ground.
    np.testing.assert_allclose(-R[:, :, 2], np.stack([np.cos(yaw), np.sin(yaw), 0 * yaw], -1), atol=1e-4)
    # In ENU the boresight is -Up.
    np.testing.assert_allclose(sensor_rotation_to_enu(vq[0], LOOK_DOWN_Q, 44)[:, 0], [0, 0, -1], atol=1e-12)


def test_yaw_in_vehicle_frame_follows_vehicle_heading() -> None:
    # Gimbal pitched 30 deg down, yawed 20 deg right of the nose; vehicle heading 90 deg (East).
    gq = euler_to_quaternion(0.0, np.radians(-30.0), np.radians(20.0))
    for heading_deg in (0.0, 90.0, -135.0):
        vq = euler_to_quaternion(np.radians(10.0), np.radians(-5.0), np.radians(heading_deg))
        R = sensor_rotation_to_ned(vq, gq, ARDUPILOT_FLAGS)
        az = np.radians(heading_deg + 20.0)
        expected = [
            np.cos(np.radians(30)) * np.cos(az),
            np.cos(np.radians(30)) * np.sin(az),
            np.sin(np.radians(30)),
        ]
        np.testing.assert_allclose(R[:, 0], expected, atol=1e-12)  # the vehicle's roll, pitch do not enter
    # Old-style flags: no frame flag and no YAW_LOCK means vehicle frame too.
    np.testing.assert_allclose(
        sensor_rotation_to_ned(vq, gq, GIMBAL_DEVICE_FLAGS_ROLL_LOCK | GIMBAL_DEVICE_FLAGS_PITCH_LOCK),
        sensor_rotation_to_ned(vq, gq, ARDUPILOT_FLAGS),
        atol=1e-15,
    )


def test_yaw_in_earth_frame_ignores_vehicle_heading() -> None:
    gq = euler_to_quaternion(0.0, np.radians(-45.0), np.radians(60.0))
    ref = None
    for heading_deg in (0.0, 77.0, 180.0):
        vq = euler_to_quaternion(0.1, 0.05, np.radians(heading_deg))
        for flags in (12 | GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME, 12 | GIMBAL_DEVICE_FLAGS_YAW_LOCK):
            R = sensor_rotation_to_ned(vq, gq, flags)
            np.testing.assert_allclose(R, quaternion_to_rotation(gq), atol=1e-15)
            ref = R if ref is None else ref
            np.testing.assert_allclose(R, ref, atol=1e-15)
    az = np.radians(60.0)
    np.testing.assert_allclose(
        ref[:, 0],
        [np.cos(np.radians(45)) * np.cos(az), np.cos(np.radians(45)) * np.sin(az), np.sin(np.radians(45))],
        atol=1e-12,
    )


def test_gimbal_flags_semantics_and_errors() -> None:
    np.testing.assert_array_equal(
        gimbal_yaw_in_earth_frame(np.array([44, 64 | 12, 16, 0, 16 | 32])), [False, True, True, False, False]
    )
    with pytest.raises(ValueError, match="gimbal_flags=96: YAW_IN_VEHICLE_FRAME and YAW_IN_EARTH_FRAME"):
        sensor_rotation_to_ned([1.0, 0, 0, 0], LOOK_DOWN_Q, 96)
    with pytest.raises(ValueError, match="gimbal_flags"):
        gimbal_yaw_in_earth_frame(-1)
    with pytest.raises(ValueError, match="vehicle_q"):
        sensor_rotation_to_ned([0.0, 0, 0, 0], LOOK_DOWN_Q, 44)
    with pytest.raises(ValueError, match="gimbal_q"):
        sensor_rotation_to_ned([1.0, 0, 0, 0], [2.0, 0, 0, 0], 44)
    with pytest.raises(ValueError, match="do not broadcast"):
        sensor_rotation_to_ned(np.tile([1.0, 0, 0, 0], (3, 1)), np.tile(LOOK_DOWN_Q, (2, 1)), 44)


def test_vectorised_composition_matches_single() -> None:
    rng = np.random.default_rng(6)
    n = 25
    vq = euler_to_quaternion(*_random_angles(rng, n))
    gq = euler_to_quaternion(rng.uniform(-0.2, 0.2, n), rng.uniform(-1.5, 0.0, n), rng.uniform(-3, 3, n))
    flags = rng.choice([44, 12 | 64, 16, 0], size=n)
    R = sensor_rotation_to_ned(vq, gq, flags)
    for i in range(n):
        np.testing.assert_allclose(R[i], sensor_rotation_to_ned(vq[i], gq[i], int(flags[i])), atol=1e-15)


def test_fixed_mount_includes_vehicle_roll_and_pitch() -> None:
    # A camera bolted to the belly looking down (mount pitch -90 deg) tilts with the vehicle.
    mount = euler_to_quaternion(0.0, -np.pi / 2, 0.0)
    vq = euler_to_quaternion(np.radians(20.0), 0.0, 0.0)  # banked 20 deg right
    boresight = fixed_mount_rotation_to_ned(vq, mount)[:, 0]
    np.testing.assert_allclose(
        boresight, [0.0, -np.sin(np.radians(20.0)), np.cos(np.radians(20.0))], atol=1e-12
    )
    np.testing.assert_allclose(yaw_rotation(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
