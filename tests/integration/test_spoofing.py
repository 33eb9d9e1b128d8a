"""Spoofing (issue 7) against real processes: each attack refused, counted and told to the operator once.

- A running ``groundwatch-payload`` (MAVLink 2 signing on its autopilot link; this test is its
  autopilot, over UDP): captured signed frames replayed N times are refused (the link counts N
  ``signing_refused_replayed``), and a rogue Zenoh process injecting N track batches naming another
  UAV (uav 1's tracks on uav 3's key) is refused (``key_mismatch`` N times); for each, exactly one
  ``GW SECURITY`` STATUSTEXT reaches the autopilot.
- A running ``groundwatch-groundlink run`` (signing on its UAV link; this test is that UAV and the
  GCS): replayed frames, rogue fused tracks under another UAV's id and rogue alerts (another Zenoh
  session on the alerts key, which only the ground link may use) are refused and counted, and the
  GCS hears exactly one STATUSTEXT per attack; the record keeps one row per attack with its count.

Plain Zenoh here: with TLS and access control (tests/payload/test_zenoh_tls.py) a rogue is dropped at
the Zenoh layer before any process sees it; what a receiver can still see (a member's body naming
another UAV) is what these tests inject. Readiness: READY lines, Zenoh matching, TIMESYNC replies and
heartbeats as markers in the MAVLink streams (a link handles its frames in order), status lines.
"""

from __future__ import annotations

import os
import socket
import threading
import time

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
import numpy as np

from groundlink.alerts import StatusTextAssembler
from payload import keys, wire
from payload._mavlink2 import mavlink
from payload.adapters.mavlink_signing import SigningGate, SigningSettings, apply_signing
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from tests.integration import fused_feed as feed
from tests.integration.procs import (
    VENV_BIN,
    free_tcp_port,
    free_udp_base,
    loopback,
    payload_cmd,
    payload_config,
)

N = 20  # injections per attack
HEARTBEAT = mavlink.MAVLink_heartbeat_message(
    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
)
WAIT_S = 20.0
SWARM = "spoof"
ENV = {"PYTHONUNBUFFERED": "1"}


def _key(tmp_path, seed: int):
    key = np.random.default_rng(seed).bytes(32)
    p = tmp_path / f"link{seed}.key"
    p.write_bytes(key)
    os.chmod(p, 0o600)
    return key, p


class MavPeer:
    """A UDP MAVLink peer (an autopilot, a UAV, a GCS) run by the test: a thread keeps every frame
    received; ``send`` packs (signed with ``key``) from ``sysid``/``compid`` to the last sender heard
    or to ``to``."""

    def __init__(self, sysid: int, compid: int, key: bytes | None = None, to: tuple[str, int] | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.to = to
        self.tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            apply_signing(self.tx, SigningSettings(key, link_id=1), SigningGate())
        self._rx = mavlink.MAVLink(None)  # no key: signed frames are parsed, not checked
        self._rx.robust_parsing = True
        self._asm = StatusTextAssembler(1.0)
        self.texts: list[str] = []  # every STATUSTEXT, reassembled
        self.msgs: list = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            got = [m for m in (self._rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
            with self._cond:
                if self.to is None:
                    self.to = addr
                for m in got:
                    if m.get_type() == "STATUSTEXT":
                        done = self._asm.add(m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text,
                                             m.id, m.chunk_seq, time.monotonic())
                        self.texts += [t.text for t in done]
                self.msgs += got
                self._cond.notify_all()

    def frame(self, msg) -> bytes:
        b = bytes(msg.pack(self.tx))
        self.tx.seq = (self.tx.seq + 1) % 256
        return b

    def send(self, data: bytes) -> None:
        assert self.to is not None, "no peer heard yet"
        self.sock.sendto(data, self.to)

    def wait(self, pred, what: str, since: int = 0, timeout_s: float = WAIT_S):
        """The first message from index ``since`` on with ``pred(msg)``, and its index + 1."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for i in range(since, len(self.msgs)):
                    if pred(self.msgs[i]):
                        return self.msgs[i], i + 1
                left = deadline - time.monotonic()
                if left <= 0:
                    got = [m.get_type() for m in self.msgs]
                    raise AssertionError(f"no {what} in {timeout_s} s; got {got}")
                self._cond.wait(left)

    def heartbeats_after(self, since: int, n: int = 2) -> int:
        """Wait for ``n`` further heartbeats (the sender's later loop passes); returns the index past them."""
        for _ in range(n):
            _, since = self.wait(lambda m: m.get_type() == "HEARTBEAT", "heartbeat", since)
        return since

    def security_texts(self, words: str) -> list[str]:
        with self._cond:
            return [t for t in self.texts if t.startswith("GW SECURITY") and words in t]

    def wait_text(self, words: str, what: str, timeout_s: float = WAIT_S) -> str:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                hit = [t for t in self.texts if t.startswith("GW SECURITY") and words in t]
                if hit:
                    return hit[0]
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no {what} in {timeout_s} s; texts: {self.texts}")
                self._cond.wait(left)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def _rogue_bus(zport: int) -> Bus:
    return Bus(ZenohSettings(mode="peer", connect=(loopback(zport),), multicast_scouting=False)).open()


def test_payload_refuses_replays_and_foreign_tracks_and_tells_its_autopilot_once(tmp_path, procs):
    key, key_file = _key(tmp_path, 1)
    ap = MavPeer(2, 1, key)  # UAV 2's autopilot
    zport = free_tcp_port()
    cfg = payload_config(
        tmp_path / "payload.toml", 2, SWARM, f"udpout:127.0.0.1:{ap.port}", [loopback(zport)], [],
        tmp_path / "state", mavlink_extra=f'signing_enabled = true\nsigning_key_file = "{key_file}"\n',
    )
    p = procs.start("payload", payload_cmd(cfg), env=ENV)
    rogue = None
    try:
        p.wait_line(r"READY uav=2", WAIT_S)
        ap.wait(lambda m: m.get_type() == "HEARTBEAT", "the payload's heartbeat")  # learns where it is
        hb = HEARTBEAT
        captured = [ap.frame(hb) for _ in range(2)]
        for f in captured:
            ap.send(f)

        def timesync_round(marker: int) -> int:  # every frame sent before it has been handled
            ap.send(ap.frame(mavlink.MAVLink_timesync_message(0, marker)))
            return ap.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == marker, f"TIMESYNC {marker}")[1]

        timesync_round(1)
        assert ap.security_texts("") == []  # genuine frames: nothing to report

        # --- replay: the captured signed frames again, N times in all
        for i in range(N):
            ap.send(captured[i % len(captured)])
        mark = timesync_round(2)
        ap.wait_text("replayed MAVLink frames refused on autopilot link", "the replay report")
        ap.heartbeats_after(mark)
        want = "GW SECURITY uav2: replayed MAVLink frames refused on autopilot link"
        assert ap.security_texts("replayed") == [want]

        # --- a rogue Zenoh process: uav 1's tracks on uav 3's key
        rogue = _rogue_bus(zport)
        k3 = keys.tracks_key(SWARM, 3, "local")
        rogue.declare_publisher(k3, block=True)
        assert rogue.wait_for_subscribers(k3, WAIT_S)
        tid = feed.track_id(1, 5)
        for i in range(N):
            b = feed.batches(1, np.array([1.0 + i]), {tid: np.zeros((1, 6))}, seq0=i)[0]
            local = wire.TrackBatch(uav_id=1, kind="local", t_s=b.t_s, seq=i, track_id=b.track_id,
                                    state=b.state, covariance=b.covariance)
            rogue.publish(k3, wire.encode(local))
        p.wait_line(rf"status: .* peer_refused=\S*key_mismatch={N}\b", WAIT_S)
        ap.wait_text("tracks naming another UAV refused from uav3", "the rogue tracks report")
        ap.heartbeats_after(len(ap.msgs))
        assert len(ap.security_texts("tracks naming another UAV")) == 1
        assert len(ap.security_texts("replayed")) == 1  # still one

        mark = p.mark()
        assert p.stop() == 0
        p.wait_line(rf"MAVLink link closed: .*signing_refused_replayed={N}\b", WAIT_S, since=mark)
        p.wait_line(rf"security: refusals .*mavlink_replayed@autopilot link={N} tracks_foreign_uav@uav3={N}",
                    WAIT_S, since=mark)
        assert len(ap.security_texts("")) == 2
    finally:
        if rogue is not None:
            rogue.close()
        ap.close()


def test_groundlink_refuses_replays_foreign_tracks_and_rogue_alerts_and_tells_the_gcs_once(tmp_path, procs):
    key, key_file = _key(tmp_path, 2)
    gcs = MavPeer(255, 190)
    uav_port = free_udp_base(1)
    uav = MavPeer(1, 1, key, to=("127.0.0.1", uav_port))  # UAV 1's autopilot
    zport = free_tcp_port()
    db = tmp_path / "record.db"
    cfg = tmp_path / "groundlink.toml"
    cfg.write_text(f"""
[swarm]
name = "{SWARM}"
[zenoh]
mode = "peer"
listen = ["{loopback(zport)}"]
multicast_scouting = false
[mavlink]
gcs_urls = ["udpout:127.0.0.1:{gcs.port}"]
uavs = [{{ sysid = 1, url = "udpin:127.0.0.1:{uav_port}", signing_key_file = "{key_file}" }}]
[record]
path = "{db}"
[process]
status_interval_s = 1.0
""")
    cmd = [str(VENV_BIN / "groundwatch-groundlink"), "run", "--config", str(cfg)]
    gl = procs.start("groundlink", cmd, env=ENV)
    rogue = None
    try:
        gl.wait_line(r"READY swarm=spoof", WAIT_S)
        hb = HEARTBEAT
        captured = [uav.frame(hb) for _ in range(2)]
        for f in captured:
            uav.send(f)
        gl.wait_line(r"status: .* links_up=2/2 ", WAIT_S)  # the UAV link heard the genuine frames (GCS + UAV)
        gcs.heartbeats_after(len(gcs.msgs))  # two loop passes later, a report would be out
        assert gcs.security_texts("") == []  # genuine frames: nothing to report

        # --- replay into the UAV link
        for i in range(N):
            uav.send(captured[i % len(captured)])
        gcs.wait_text("replayed MAVLink frames refused on uav 1 link", "the replay report")
        gcs.heartbeats_after(len(gcs.msgs))
        assert len(gcs.security_texts("replayed")) == 1
        uav.wait_text("replayed MAVLink frames refused", "the replay report on the UAV link")

        # --- a rogue Zenoh process: uav 1's fused tracks on uav 3's key, and alerts
        rogue = _rogue_bus(zport)
        k3, ka = keys.tracks_key(SWARM, 3, "fused"), keys.alerts_key(SWARM)
        for k in (k3, ka):
            rogue.declare_publisher(k, block=True)
        assert rogue.wait_for_subscribers(k3, WAIT_S) and rogue.wait_for_subscribers(ka, WAIT_S)
        tid = feed.track_id(1, 7)
        for b in feed.batches(1, np.arange(N, dtype=float), {tid: np.zeros((N, 6))}):
            rogue.publish(k3, wire.encode(b))
        for i in range(N):
            rogue.publish(ka, wire.encode_alert(wire.Alert(
                track_id=tid, t_s=float(i), behaviour="weaving", level="worrying", lat_deg=51.0, lon_deg=-2.0,
                text=f"trk {i}: fake", seq=1000 + i)))
        # a marker after them from the same session (delivered in order): a good batch on its own key
        marker = feed.batches(1, np.array([0.0]), {feed.track_id(1, 8): np.zeros((1, 6))})[0]
        rogue.publish(keys.tracks_key(SWARM, 1, "fused"), wire.encode(marker))
        gl.wait_line(rf"status: .* batches_in=1 .* refused=\S*key_mismatch={N}\b", WAIT_S)
        gcs.wait_text("tracks naming another UAV refused from uav3", "the rogue tracks report")
        gcs.wait_text(f"alerts not from this ground link refused on {ka}", "the rogue alerts report")
        gcs.heartbeats_after(len(gcs.msgs))
        assert len(gcs.security_texts("tracks naming another UAV")) == 1
        assert len(gcs.security_texts("alerts not from this ground link")) == 1
        assert len(gcs.security_texts("replayed")) == 1
        assert not any("fake" in t for t in gcs.texts)  # the rogue alerts went nowhere

        mark = gl.mark()
        assert gl.stop() == 0
        gl.wait_line(rf"MAVLink link udpin:127\.0\.0\.1:{uav_port} closed: .*signing_refused_replayed={N}\b",
                     WAIT_S, since=mark)
        line = gl.wait_line(r"security: refusals so far \(each told once\): (.*)", WAIT_S, since=mark)
        summary = line.group(1)
        assert f"alert_foreign@{ka}={N}" in summary and f"tracks_foreign_uav@uav3={N}" in summary
    finally:
        if rogue is not None:
            rogue.close()
        gcs.close()
        uav.close()
