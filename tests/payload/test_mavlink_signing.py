"""MAVLink 2 signing on the payload's autopilot link (issue 7): the key file (owner-only, 32 bytes),
a link to an emulated vehicle that requires signing (pose with the right key; nothing accepted and
counted with another key or unsigned), and captured signed frames replayed: refused and counted."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

from payload._mavlink2 import mavlink  # MAVLink 2 before pymavlink is imported
from payload.adapters.mavlink_link import MavlinkLink, MavlinkLinkConfig
from payload.adapters.mavlink_signing import SigningSettings, load_key, signing_timestamp
from payload.config import ConfigError, parse_config
from payload.pose_buffer import PoseBuffer
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.vehicle import Vehicle, VehicleConfig, wait_until

WAIT_S = 8.0
FAST = dict(heartbeat_timeout_s=0.6, reconnect_interval_s=0.1, command_timeout_s=0.3, stream_timeout_s=0.6)
ORBIT = dict(centre_xy_m=(1000.0, 700.0), radius_m=500.0, speed_mps=25.0, altitude_m=500.0)
RATES = {"GLOBAL_POSITION_INT": 20.0, "ATTITUDE_QUATERNION": 20.0, "SYSTEM_TIME": 5.0}


def _keys(seed: int) -> tuple[bytes, bytes]:
    rng = np.random.default_rng(seed)
    return rng.bytes(32), rng.bytes(32)


def _vehicle(key: bytes | None, **cfg) -> Vehicle:
    cfg.setdefault("tcp_port", 0)
    return Vehicle(
        VehicleConfig(instance=2, signing_key=key, initial_rates_hz=RATES, **cfg),
        OrbitFlight(**ORBIT),
        clock=SimClock(speedup=1.0),
    )


def _link(url: str, v: Vehicle, signing: SigningSettings | None) -> MavlinkLink:
    o = v.config.origin
    buf = PoseBuffer((o.lat_deg, o.lon_deg, o.alt_m))
    return MavlinkLink(MavlinkLinkConfig(url=url, signing=signing, **FAST), buf)


def _poll_until(link: MavlinkLink, pred, what: str, timeout_s: float = WAIT_S) -> None:
    def step():
        link.poll()
        return pred()

    assert wait_until(step, timeout_s, poll_s=0.001), f"timed out waiting for {what}"


# --- the key file --------------------------------------------------------------------------------
def test_key_file_readable_by_group_or_others_is_refused_naming_file_and_mode(tmp_path):
    key, _ = _keys(1)
    p = tmp_path / "mavlink.key"
    p.write_bytes(key)
    os.chmod(p, 0o644)
    with pytest.raises(ValueError, match=r"mavlink\.key.*mode 0644"):
        load_key(p)
    os.chmod(p, 0o640)
    with pytest.raises(ValueError, match="mode 0640"):
        load_key(p)
    os.chmod(p, 0o600)
    assert load_key(p) == key


def test_key_file_hex_form_and_bad_lengths(tmp_path):
    key, _ = _keys(2)
    p = tmp_path / "k.hex"
    p.write_text(key.hex() + "\n")
    os.chmod(p, 0o600)
    assert load_key(p) == key
    p.write_bytes(key[:31])
    with pytest.raises(ValueError, match="31 bytes"):
        load_key(p)
    p.write_text("zz" * 32)
    with pytest.raises(ValueError, match="64 hex"):
        load_key(p)
    with pytest.raises(ValueError, match="cannot read"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(ValueError, match="32 bytes"):
        SigningSettings(b"short")
    with pytest.raises(ValueError, match="link_id=256"):
        SigningSettings(key, link_id=256)


# --- a link to a vehicle that requires signing ---------------------------------------------------
def test_matching_keys_pose_arrives_and_nothing_is_refused():
    key, _ = _keys(3)
    with _vehicle(key) as v:
        link = _link(v.addresses[0], v, SigningSettings(key, link_id=7))
        try:
            _poll_until(
                link,
                lambda: link.state == "up" and link.counters["position_samples"] >= 10,
                "signed pose",
            )
            c = link.counters_snapshot()
            assert c.get("signing_refused_bad_signature", 0) == 0
            assert c.get("signing_refused_unsigned", 0) == 0
            assert v.signing_gate.snapshot() == {}
            assert v.stats["frames_received"] > 0  # our signed heartbeats and requests were taken
        finally:
            link.close()


def test_different_keys_nothing_accepted_either_way_and_counted():
    key, other = _keys(4)
    with _vehicle(key) as v:
        link = _link(v.addresses[0], v, SigningSettings(other))
        try:
            _poll_until(
                link,
                lambda: (
                    link.counters_snapshot().get("signing_refused_bad_signature", 0) >= 5
                    and v.signing_gate.snapshot().get("signing_refused_bad_signature", 0) >= 2
                ),
                "refusals on both ends",
            )
            assert link.state != "up"
            assert link.counters["heartbeats_received"] == 0
            assert link.counters["position_samples"] == 0
            assert v.stats["frames_received"] == 0
        finally:
            link.close()


def test_unsigned_payload_refused_by_a_signing_vehicle():
    key, _ = _keys(5)
    with _vehicle(key) as v:
        link = _link(v.addresses[0], v, None)
        try:
            _poll_until(
                link,
                lambda: v.signing_gate.snapshot().get("signing_refused_unsigned", 0) >= 3,
                "the vehicle refusing unsigned frames",
            )
            assert v.stats["frames_received"] == 0
        finally:
            link.close()


def test_signing_payload_refuses_an_unsigned_vehicle():
    key, _ = _keys(6)
    with _vehicle(None) as v:
        link = _link(v.addresses[0], v, SigningSettings(key))
        try:
            _poll_until(
                link,
                lambda: link.counters_snapshot().get("signing_refused_unsigned", 0) >= 5,
                "the payload refusing unsigned frames",
            )
            assert link.counters["heartbeats_received"] == 0
            assert link.counters["position_samples"] == 0
        finally:
            link.close()


# --- replay ----------------------------------------------------------------------------------------
def test_replayed_signed_frames_are_refused_and_counted():
    key, _ = _keys(7)
    cap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cap.bind(("127.0.0.1", 0))
    cap.settimeout(WAIT_S)
    try:
        with _vehicle(key, tcp_enabled=False, udpout=f"127.0.0.1:{cap.getsockname()[1]}"):
            captured = [cap.recv(65535) for _ in range(40)]  # raw signed datagrams off the wire
    finally:
        cap.close()
    parser = mavlink.MAVLink(None)
    frames = [m for d in captured for m in (parser.parse_buffer(d) or [])]
    assert len(frames) >= 40
    # every frame MAVLink 2 with the "signed" incompatibility flag and the 13-byte signature block
    assert all(m.get_msgbuf()[0] == 0xFD and m.get_msgbuf()[2] & 0x01 for m in frames)
    assert all(m.get_type() != "BAD_DATA" for m in frames)

    o = VehicleConfig().origin
    link = MavlinkLink(
        MavlinkLinkConfig(url="udpin:127.0.0.1:0", signing=SigningSettings(key), **FAST),
        PoseBuffer((o.lat_deg, o.lon_deg, o.alt_m)),
    )
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        link.poll()
        target = ("127.0.0.1", link.local_port)
        for d in captured:  # first delivery: fresh, accepted
            rogue.sendto(d, target)
        _poll_until(link, lambda: link.counters["frames_received"] >= len(frames), "first delivery")
        assert link.counters_snapshot().get("signing_refused_bad_signature", 0) == 0
        for d in captured:  # the same bytes again: every frame a replay
            rogue.sendto(d, target)
        _poll_until(
            link,
            lambda: link.counters_snapshot().get("signing_refused_replayed", 0) >= len(frames),
            "replays refused",
        )
        assert link.counters_snapshot().get("signing_refused_bad_signature", 0) == 0
        assert link.counters["frames_received"] == len(frames)
        assert link.counters["frames_bad"] >= len(frames)
    finally:
        rogue.close()
        link.close()


def test_signing_timestamp_is_10us_units_since_2015():
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.5) == 150_000


def test_config_signing_fields_refuse_a_readable_key_and_build_the_settings(tmp_path):
    key, _ = _keys(8)
    p = tmp_path / "autopilot.key"
    p.write_bytes(key)
    os.chmod(p, 0o644)
    base = {"uav": {"id": 3}, "mavlink": {"url": "udpin:127.0.0.1:14550"}}
    assert parse_config(base).mavlink.signing_settings() is None
    on = {"signing_enabled": True, "signing_key_file": str(p), "signing_link_id": 4}
    with pytest.raises(ConfigError, match=r"mavlink\.signing_key_file.*autopilot\.key.*mode 0644"):
        parse_config({**base, "mavlink": {**base["mavlink"], **on}})
    os.chmod(p, 0o600)
    s = parse_config({**base, "mavlink": {**base["mavlink"], **on}}).mavlink.signing_settings()
    assert s == SigningSettings(key, link_id=4, allow_unsigned=False)
    with pytest.raises(ConfigError, match="required when signing_enabled"):
        parse_config({**base, "mavlink": {**base["mavlink"], "signing_enabled": True}})


def test_the_payload_process_link_is_signed_when_configured(tmp_path):
    from payload.app import link_config

    key, _ = _keys(9)
    p = tmp_path / "autopilot.key"
    p.write_bytes(key)
    os.chmod(p, 0o600)
    base = {"uav": {"id": 3}, "mavlink": {"url": "udpin:127.0.0.1:14550"}}
    assert link_config(parse_config(base)).signing is None
    on = {**base["mavlink"], "signing_enabled": True, "signing_key_file": str(p), "signing_link_id": 2}
    assert link_config(parse_config({**base, "mavlink": on})).signing == SigningSettings(key, link_id=2)


def test_a_forged_future_timestamp_does_not_lock_out_the_genuine_stream():
    from payload.adapters.mavlink_signing import SigningGate, apply_signing, sign_frame

    key, other = _keys(10)
    rx, gate = mavlink.MAVLink(None), SigningGate()
    rx.robust_parsing = True
    apply_signing(rx, SigningSettings(key), gate)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    apply_signing(tx, SigningSettings(key, 4), SigningGate())
    forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    apply_signing(
        forger, SigningSettings(other, 4), SigningGate(), initial_timestamp=signing_timestamp() + 10**12
    )

    def frame(mav, text: bytes) -> bytes:
        return sign_frame(bytes(mav.statustext_encode(4, text, 0, 0).pack(mav)), mav)

    genuine = frame(tx, b"one")
    assert [m.get_type() for m in rx.parse_buffer(genuine)] == ["STATUSTEXT"]
    assert [m.get_type() for m in rx.parse_buffer(frame(forger, b"forged"))] == ["BAD_DATA"]
    assert [m.text for m in rx.parse_buffer(frame(tx, b"two"))] == ["two"]  # still accepted
    assert [m.get_type() for m in rx.parse_buffer(genuine)] == ["BAD_DATA"]
    assert gate.snapshot() == {"signing_refused_bad_signature": 1, "signing_refused_replayed": 1}
