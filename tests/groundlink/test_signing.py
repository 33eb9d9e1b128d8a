"""MAVLink 2 signing on the ground link's links (issue 7): alerts signed with each link's own key reach
a signing vehicle and a signing console; another key, an unsigned injected STATUSTEXT and a replayed
signed frame are refused and counted; the configuration's key files are checked."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

from groundlink._mavlink2 import mavlink
from groundlink.adapters.mavlink_out import MavlinkOut, MavlinkOutConfig, UavEndpoint
from groundlink.config import parse_config
from groundlink.console import ConsoleState, MavlinkListener
from payload.adapters.mavlink_signing import SigningGate, SigningSettings, apply_signing, sign_frame
from payload.config import ConfigError
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.vehicle import Vehicle, VehicleConfig, wait_until

WAIT_S = 8.0
ORBIT = dict(centre_xy_m=(1000.0, 700.0), radius_m=500.0, speed_mps=25.0, altitude_m=500.0)


def _keys(seed: int, n: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    return [rng.bytes(32) for _ in range(n)]


def _vehicle(instance: int, key: bytes) -> Vehicle:
    return Vehicle(
        VehicleConfig(instance=instance, tcp_port=0, signing_key=key),
        OrbitFlight(**ORBIT),
        clock=SimClock(speedup=1.0),
    )


def _texts(listener: MavlinkListener) -> list[str]:
    return [r.text for r in listener.state.rows()]


def test_alerts_signed_per_link_reach_signing_vehicles_and_a_wrong_key_is_refused():
    k1, k2, wrong = _keys(11, 3)
    with _vehicle(1, k1) as v1, _vehicle(2, k2) as v2:
        cfg = MavlinkOutConfig(
            uavs=(
                UavEndpoint(2, f"tcp:127.0.0.1:{v1.tcp_port}", signing=SigningSettings(k1, link_id=1)),
                UavEndpoint(3, f"tcp:127.0.0.1:{v2.tcp_port}", signing=SigningSettings(wrong, link_id=2)),
            )
        )
        with MavlinkOut(cfg) as out:
            assert wait_until(lambda: all(out.link_states().values()), WAIT_S)
            text = "groundwatch: signed alert"
            assert wait_until(
                lambda: (
                    out.send_statustext(text, mavlink.MAV_SEVERITY_WARNING) is not None
                    and any(r.text == text for r in v1.statustexts.records())
                ),
                WAIT_S,
                poll_s=0.1,
            ), "signed alert never reached the vehicle with the same key"
            assert wait_until(
                lambda: v2.signing_gate.snapshot().get("signing_refused_bad_signature", 0) >= 2, WAIT_S
            )
            assert not any(r.text == text for r in v2.statustexts.records())
            assert v2.stats["frames_received"] == 0
            assert v1.signing_gate.snapshot() == {}
            # and the ground link refuses the vehicle signed with another key than its link's
            assert wait_until(
                lambda: (
                    out.link_stats()[f"tcp:127.0.0.1:{v2.tcp_port}"].get("signing_refused_bad_signature", 0)
                    >= 1
                ),
                WAIT_S,
            )
            # the vehicle with the link's key is heard (its heartbeat, 1 Hz, may come after the alert's reply)
            assert wait_until(lambda: (2, 1) in out.heard(), WAIT_S)
            assert (1 + 2, 1) not in out.heard()


def _listener(key: bytes) -> MavlinkListener:
    return MavlinkListener("udpin:127.0.0.1:0", ConsoleState(), signing=SigningSettings(key)).start()


def test_signing_console_takes_signed_alerts_and_refuses_an_unsigned_injected_statustext():
    (key,) = _keys(12, 1)
    listener = _listener(key)
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = listener.endpoint.local_port
        mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)  # the ground link's identity, unsigned
        rogue.sendto(bytes(mav.statustext_encode(2, b"INJECTED alert", 0, 0).pack(mav)), ("127.0.0.1", port))
        cfg = MavlinkOutConfig(gcs_urls=(f"udpout:127.0.0.1:{port}",), gcs_signing=SigningSettings(key, 5))
        with MavlinkOut(cfg) as out:
            text = "groundwatch: signed to the console"
            assert wait_until(
                lambda: (
                    out.send_statustext(text, mavlink.MAV_SEVERITY_CRITICAL) is not None
                    and text in _texts(listener)
                ),
                WAIT_S,
                poll_s=0.1,
            )
        assert wait_until(lambda: listener.endpoint.stats.get("signing_refused_unsigned", 0) >= 1, WAIT_S)
        assert "INJECTED alert" not in _texts(listener)
    finally:
        rogue.close()
        listener.stop()


def test_console_refuses_a_replayed_signed_frame_and_another_key():
    key, other = _keys(13, 2)
    listener = _listener(key)
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        target = ("127.0.0.1", listener.endpoint.local_port)
        signer = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
        apply_signing(signer, SigningSettings(key, 9), SigningGate())
        frame = sign_frame(bytes(signer.statustext_encode(4, b"first", 0, 0).pack(signer)), signer)
        rogue.sendto(frame, target)
        assert wait_until(lambda: "first" in _texts(listener), WAIT_S)
        rogue.sendto(frame, target)  # the captured bytes again
        assert wait_until(
            lambda: listener.endpoint.stats.get("signing_refused_replayed", 0) >= 1, WAIT_S
        )
        assert _texts(listener).count("first") == 1
        forger = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
        apply_signing(forger, SigningSettings(other, 10), SigningGate())
        rogue.sendto(
            sign_frame(bytes(forger.statustext_encode(4, b"forged", 0, 0).pack(forger)), forger), target
        )
        assert wait_until(
            lambda: listener.endpoint.stats.get("signing_refused_bad_signature", 0) >= 1, WAIT_S
        )
        assert "forged" not in _texts(listener)
    finally:
        rogue.close()
        listener.stop()


def test_config_key_files_per_link_are_checked(tmp_path):
    k1, k2 = _keys(14, 2)
    good, loose = tmp_path / "uav1.key", tmp_path / "gcs.key"
    good.write_bytes(k1)
    loose.write_text(k2.hex())
    os.chmod(good, 0o600)
    os.chmod(loose, 0o644)
    base = {"record": {"path": str(tmp_path / "gl.db")}}
    uav = {"sysid": 1, "url": "tcp:127.0.0.1:5760", "signing_key_file": str(good), "signing_link_id": 3}
    c = parse_config({**base, "mavlink": {"uavs": [uav]}})
    assert c.mavlink.out_config().uavs[0].signing == SigningSettings(k1, 3)
    assert c.mavlink.out_config().gcs_signing is None
    with pytest.raises(ConfigError, match=r"mavlink\.gcs_signing_key_file.*gcs\.key.*mode 0644"):
        parse_config({**base, "mavlink": {"uavs": [uav], "gcs_signing_key_file": str(loose)}})
    os.chmod(loose, 0o600)
    c = parse_config(
        {**base, "mavlink": {"gcs_urls": ["udpout:127.0.0.1:14550"], "gcs_signing_key_file": str(loose)}}
    )
    assert c.mavlink.out_config().gcs_signing == SigningSettings(k2, 0)
    os.chmod(good, 0o604)
    with pytest.raises(ConfigError, match=r"mavlink\.uavs\[0\]\.signing_key_file.*mode 0604"):
        parse_config({**base, "mavlink": {"uavs": [uav]}})
