"""MAVLink 2 signing between the payload and a real ArduCopter SITL (issue 17; README "MAVLink signing").

The key is installed as MAVProxy's ``signing setup PASS PHRASE`` installs it: SETUP_SIGNING with
SHA-256 of the phrase and a timestamp in 10 us units since 2015-01-01, sent by the ground station on
SERIAL0 (ArduPilot always accepts unsigned frames on its first channel, the "USB" one). Then:

- the payload (signing on, the same key) refused ArduCopter's unsigned frames while it had no key, and
  its link comes up once ArduPilot signs: its signed stream requests are accepted;
- an unsigned client on SERIAL1 is ignored by ArduPilot (no PARAM_VALUE for its request), the same
  client signing with the key is answered.

Real time (no flight: the EKF is not needed), ~25 s.
"""

from __future__ import annotations

import hashlib
import os
import time

import pytest
from pymavlink import mavutil

from tests.integration import ardupilot as ap
from tests.integration.procs import free_tcp_port, loopback, payload_cmd, payload_config

M = ap.M
PHRASE = "groundwatch test phrase"
pytestmark = pytest.mark.timeout(120)


def _answers_param_request(url: str, key: bytes | None, timeout_s: float = 4.0) -> bool:
    """Whether ArduPilot answers a PARAM_REQUEST_READ from a client on ``url`` (signed with ``key``)."""
    conn = mavutil.mavlink_connection(url, source_system=200, source_component=190, autoreconnect=False)
    try:
        if key is not None:
            conn.setup_signing(key, sign_outgoing=True, link_id=3)
        deadline = time.monotonic() + timeout_s
        next_ask = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_ask:
                conn.mav.param_request_read_send(1, 1, b"MNT1_TYPE", -1)
                next_ask = time.monotonic() + 1.0
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.param_id == "MNT1_TYPE":
                return True
        return False
    finally:
        conn.close()


def test_setup_signing_then_signed_frames_accepted_unsigned_refused_both_ways(procs, tmp_path):
    build = ap.require("copter")
    sitl = ap.Sitl(build, tmp_path / "copter", ap.free_instance()).start()
    gcs = None
    try:
        gcs = ap.Gcs(sitl.url(0))
        gcs.wait_message("HEARTBEAT", 30.0)
        key = hashlib.sha256(PHRASE.encode()).digest()  # MAVProxy's signing setup / signing key
        key_file = tmp_path / "uav1.key"
        key_file.write_bytes(key)
        os.chmod(key_file, 0o600)
        cfg = payload_config(
            tmp_path / "payload.toml", uav_id=1, swarm=f"sig{os.getpid() % 100000}", mavlink_url=sitl.url(2),
            listen=[loopback(free_tcp_port())], connect=[], state_dir=tmp_path / "state",
            mavlink_extra=f'signing_enabled = true\nsigning_key_file = "{key_file}"\nlink_timeout_s = 2.0\n',
        )
        payload = procs.start("payload", payload_cmd(cfg))
        payload.wait_line(r"READY uav=1", 30.0)
        # ArduPilot has no key yet: its frames are unsigned, and the payload refuses them
        payload.wait_line(r"unsigned MAVLink frames refused on autopilot link", 20.0)
        assert _answers_param_request(sitl.url(1), None)  # unsigned clients are served while there is no key

        # the key, as MAVProxy sends it
        stamp = int((time.time() - 1420070400) * 100000)
        gcs.send(lambda mav: mav.setup_signing_send(1, 1, key, stamp))
        mark = payload.mark()
        payload.wait_line(r"status: .*link=up", 30.0, since=mark)
        assert not _answers_param_request(sitl.url(1), None)  # unsigned: refused by ArduPilot
        assert _answers_param_request(sitl.url(1), key)  # signed with the key: answered
        assert payload.stop() == 0, payload.tail()
        line = [ln for ln in payload.lines if "MAVLink link counters: " in ln][-1]
        c = {k: int(v) for k, v in (kv.split("=") for kv in line.split("counters: ")[1].split())}
        assert c["signing_refused_unsigned"] > 0, c  # before the key
        assert c.get("signing_refused_bad_signature", 0) == 0 and c.get("signing_refused_replayed", 0) == 0, c
        assert c["stream_requests_accepted"] >= 3, c  # its signed SET_MESSAGE_INTERVALs, acknowledged
        # signed pose messages arrived (before GPS time SYSTEM_TIME is 0: held as unmapped, AUTOPILOTS.md)
        assert c.get("position_samples", 0) + c.get("pose_unmapped", 0) > 0, c
    finally:
        if gcs is not None:
            gcs.close()
        sitl.stop()
    assert not sitl.running()
