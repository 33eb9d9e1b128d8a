"""``packets_lost`` counts the autopilot's own sequence gaps only (issue 17): ArduPilot routes other ports'
frames onto the payload's link with their senders' sequence numbers, and two clients sharing 255/190
interleave theirs; on loopback that once made 87,563 "lost" packets."""

from __future__ import annotations

import payload._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from payload.adapters.mavlink_link import MavlinkLink, MavlinkLinkConfig
from payload.pose_buffer import PoseBuffer


def _frames(sender: tuple[int, int], seqs: list[int]):
    """HEARTBEATs of ``sender`` with the given sequence numbers, as received (parsed) messages."""
    enc = mavlink.MAVLink(None, srcSystem=sender[0], srcComponent=sender[1])
    dec = mavlink.MAVLink(None)
    out = []
    for s in seqs:
        enc.seq = s
        kind = mavlink.MAV_TYPE_QUADROTOR if sender[1] == 1 else mavlink.MAV_TYPE_GCS
        ap = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA if sender[1] == 1 else mavlink.MAV_AUTOPILOT_INVALID
        buf = mavlink.MAVLink_heartbeat_message(kind, ap, 0, 0, 4, 3).pack(enc)
        out += dec.parse_buffer(bytes(buf)) or []
    return out


def test_gaps_are_counted_per_sender_and_only_the_autopilots_are_packets_lost():
    link = MavlinkLink(MavlinkLinkConfig(url="tcp:127.0.0.1:1", system_id=1), PoseBuffer((0.0, 0.0, 0.0)))
    autopilot = _frames((1, 1), [10, 11, 13, 14])  # one lost
    gcs_a = _frames((255, 190), [0, 1, 2, 3])  # two ground stations sharing 255/190, interleaved:
    gcs_b = _frames((255, 190), [200, 201, 202, 203])
    mixed = [m for pair in zip(autopilot, gcs_a, gcs_b, strict=True) for m in pair]
    for m in mixed:
        link._handle(m, 0.0)
    c = link.counters_snapshot()
    assert c["packets_lost"] == 1
    assert c["packets_lost_foreign"] > 500  # meaningless, and kept apart
    assert c["frames_received"] == 12
