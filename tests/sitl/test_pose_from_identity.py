"""``--pose-from`` reads the pose as a component of the vehicle's own system, not as a ground station
(issue 17): ArduPilot takes any heartbeat from system 255 for its GCS (SYSID_MYGCS / MAV_GCS_SYSID), and
its GCS failsafe would then watch a reader that only wants the pose."""

from __future__ import annotations

import sitl._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink is imported

# isort: split
from sitl._mavlink2 import mavlink
from sitl.pose_from import MavlinkPoseSource
from sitl.vehicle import wait_until
from tests.payload.test_mavlink_link import make_vehicle


def test_pose_reader_heartbeats_as_an_onboard_component_of_the_vehicles_system():
    with make_vehicle("ardupilot", instance=6) as v:  # system id 7
        with MavlinkPoseSource(v.addresses[0], origin=v.config.origin, max_gap_s=2.0) as src:
            assert src.target_system == 7
            assert wait_until(lambda: len([h for h in v.got("HEARTBEAT") if h[0] == 7]) >= 2, 5.0)
        beats = v.got("HEARTBEAT")
    assert beats
    assert all(m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER for _, _, m in beats)
    assert all(comp == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER2 for _, comp, _ in beats)
    assert not any(sysid == 255 for sysid, _, _ in beats)
    assert {sysid for sysid, _, _ in beats} <= {1, 7}  # provisional 1 until the vehicle is heard, then 7
    # the stream requests came from the same identity
    assert all(s == 7 and c == 192 for s, c, _ in v.got("COMMAND_LONG"))
