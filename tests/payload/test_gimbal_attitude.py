"""``[gimbal] attitude``: how the payload reads GIMBAL_DEVICE_ATTITUDE_STATUS (issue 17). ArduPilot's servo
mount sends body-relative servo angles under ROLL_LOCK | PITCH_LOCK; read by its flags, a 28 deg bank puts
the boresight far off. The emulated ArduPilot (sitl) reports as that mount does, and the payload's
``body`` reading reproduces where its camera looks, through the bank."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest

from payload.config import ConfigError, parse_config
from payload.maths.frames import (
    GIMBAL_DEVICE_FLAGS_PITCH_LOCK,
    GIMBAL_DEVICE_FLAGS_ROLL_LOCK,
    GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
    euler_to_quaternion,
    gimbal_rotation_to_ned,
    quaternion_to_rotation,
    sensor_rotation_to_ned,
)
from payload.pose_buffer import PoseBuffer
from sitl.clock import SimClock
from sitl.flight import G_MPS2, OrbitFlight
from sitl.gimbal import Gimbal, RoiPointing
from sitl.sensor_process import EmulatedPose

FLAGS_44 = (GIMBAL_DEVICE_FLAGS_ROLL_LOCK | GIMBAL_DEVICE_FLAGS_PITCH_LOCK
            | GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME)
ORIGIN = (-35.37, 149.15, 584.0)


def test_the_three_readings():
    vq = euler_to_quaternion(0.4, -0.1, 1.0)
    gq = euler_to_quaternion(-0.3, -0.8, 0.5)
    np.testing.assert_allclose(gimbal_rotation_to_ned(vq, gq, FLAGS_44, "flags"),
                               sensor_rotation_to_ned(vq, gq, FLAGS_44))
    np.testing.assert_allclose(gimbal_rotation_to_ned(vq, gq, FLAGS_44, "body"),
                               quaternion_to_rotation(vq) @ quaternion_to_rotation(gq))
    np.testing.assert_allclose(gimbal_rotation_to_ned(vq, gq, FLAGS_44, "earth"), quaternion_to_rotation(gq))
    batch = gimbal_rotation_to_ned(np.tile(vq, (3, 1)), np.tile(gq, (3, 1)), np.full(3, FLAGS_44), "body")
    assert batch.shape == (3, 3, 3)
    with pytest.raises(ValueError, match="attitude"):
        gimbal_rotation_to_ned(vq, gq, FLAGS_44, "servo")
    with pytest.raises(ValueError, match="both set"):
        gimbal_rotation_to_ned(vq, gq, 32 | 64, "body")


def test_config_section_defaults_to_the_flags_and_refuses_other_words():
    base = {"uav": {"id": 1}, "mavlink": {"url": "tcp:127.0.0.1:5763"}}
    assert parse_config(base).gimbal.attitude == "flags"
    assert parse_config({**base, "gimbal": {"attitude": "body"}}).gimbal.attitude == "body"
    with pytest.raises(ConfigError, match=r"gimbal\.attitude"):
        parse_config({**base, "gimbal": {"attitude": "servo"}})


@pytest.mark.parametrize("attitude, worst_deg", [("body", 1e-4), ("flags", 10.0)])
def test_payload_reading_of_the_emulated_servo_mount_through_a_28_deg_bank(attitude, worst_deg):
    """A 25 m/s orbit of 120 m (bank atan(v^2 / g r) = 28 deg) looking at a ROI: ``body`` gives where the
    emulated camera looks to float32 precision; ``flags`` is more than 10 deg off at some point."""
    flight = OrbitFlight((0.0, 0.0), 120.0, 25.0, 150.0)
    assert math.degrees(abs(flight.bank_rad)) == pytest.approx(math.degrees(math.atan(625 / G_MPS2 / 120)))
    assert abs(math.degrees(flight.bank_rad)) > 27.0
    servo = Gimbal(RoiPointing((40.0, -30.0, 0.0)), max_rate_rps=None, mount="servo")
    truth = EmulatedPose(flight, servo, SimClock())
    buf = PoseBuffer(ORIGIN, gimbal_attitude=attitude, max_gap_s=1.0)

    times = np.arange(0.0, 30.0, 0.1)
    for t in times:
        p = truth.pose_at(float(t))
        lat, lon, alt = pymap3d.enu2geodetic(*p.pos_enu, *ORIGIN)
        assert buf.add_position_geodetic(float(t), lat, lon, alt) is None
        assert buf.add_attitude(float(t), p.vehicle_q) is None
        assert buf.add_gimbal(float(t), p.gimbal_q.astype(np.float32).astype(float), p.gimbal_flags) is None
    tq = times[5:-5] + 0.05
    look = buf.lookup(tq)
    assert look.ok.all()
    errs = []
    for k, t in enumerate(tq):
        want = truth.pose_at(float(t)).sensor_to_enu[:, 0]
        got = look.rotation_sensor_to_enu[k][:, 0]
        errs.append(math.degrees(math.acos(min(1.0, float(want @ got)))))
    if attitude == "body":
        assert max(errs) < 0.2  # interpolation between 10 Hz samples only
    else:
        assert max(errs) > worst_deg
