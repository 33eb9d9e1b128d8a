"""The ground link end to end over real processes: `groundwatch-groundlink run` as a subprocess, fused
tracks published over Zenoh by this test (as two UAVs' payloads would: the same global ids from both),
two emulated vehicles (sitl.vehicle) over MAVLink TCP and a pymavlink GCS over UDP.

- A weaving vehicle (clean estimates, tests.integration.fused_feed) raises a worrying alert that
  reaches the GCS, the alert console (`groundwatch-groundlink console --plain`, its own process) and
  both vehicles as STATUSTEXT, the Zenoh alerts key as a structured Alert, and
  is in the SQLite record; the UAV that publishes it first is told to point its gimbal at it (ROI).
- Ordinary vehicles raise nothing.
- `kill -9` mid-run, then a restart on the same record: every alert the GCS had received is in the
  record, the ground link carries on (a second weaving vehicle is alerted with the next seq).

Readiness from the `READY` line and Zenoh matching; every wait bounded; processes killed by PID.
"""

from __future__ import annotations

import threading
import time

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
import numpy as np
import pytest
from pymavlink import mavutil

from groundlink.record import Record
from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.vehicle import Vehicle, VehicleConfig
from tests.integration import fused_feed as feed
from tests.integration.gcs_listener import GcsListener
from tests.integration.procs import VENV_BIN, ProcGroup, free_tcp_port, free_udp_base, loopback

M = mavutil.mavlink
SWARM = "gle2e"
WAIT_S = 30.0
PACE_S = 0.02  # wall seconds between published steps (25x the message clock)
W1, W2 = feed.track_id(1, 11), feed.track_id(2, 12)
ORDINARY = [feed.track_id(1, 200 + i) for i in range(2)]


class Publisher:
    """Fused batches of UAVs 1 and 2 on the bus (BLOCK: never dropped), and the alerts heard back."""

    def __init__(self, listen):
        self.bus = Bus(ZenohSettings(mode="peer", listen=(listen,), multicast_scouting=False)).open()
        self.keys = {u: keys.tracks_key(SWARM, u, "fused") for u in (1, 2)}
        for k in self.keys.values():
            self.bus.declare_publisher(k, block=True)
        self.rx_alerts = self.bus.subscribe(keys.alerts_key(SWARM))
        self.alerts: list = []
        self.seq = {1: 0, 2: 0}

    def publish_steps(self, t_s, tracks, order=(1, 2)):
        b = {u: feed.batches(u, t_s, tracks, self.seq[u]) for u in order}
        for step in zip(*(b[u] for u in order), strict=True):
            for batch in step:
                self.bus.publish(self.keys[batch.uav_id], wire.encode(batch))
            time.sleep(PACE_S)  # pacing of the feed, not a readiness wait
        for u in order:
            self.seq[u] += len(b[u])

    def pump_alerts(self):
        for s in self.rx_alerts.drain():
            self.alerts.append(wire.decode_alert(s.payload))
        return self.alerts

    def close(self):
        self.bus.close()


def vehicle(instance):
    return Vehicle(VehicleConfig(instance=instance, tcp_port=0), OrbitFlight((0.0, 0.0), 500.0, 25.0, 500.0),
                   clock=SimClock(speedup=1)).start()


@pytest.fixture
def rig(tmp_path):
    procs = ProcGroup()
    zport = free_tcp_port()
    pub = Publisher(loopback(zport))
    v1, v2 = vehicle(0), vehicle(1)
    gcs = GcsListener()
    cport = free_udp_base(1)
    console = procs.start("console", [str(VENV_BIN / "groundwatch-groundlink"), "console", "--plain",
                                      "--mavlink", f"udpin:127.0.0.1:{cport}"], env={"PYTHONUNBUFFERED": "1"})
    console.wait_line(r"console: listening on", WAIT_S)
    db = tmp_path / "record.db"
    cfg = tmp_path / "groundlink.toml"
    cfg.write_text(f"""
[swarm]
name = "{SWARM}"
[zenoh]
mode = "peer"
connect = ["{loopback(zport)}"]
multicast_scouting = false
[mavlink]
gcs_urls = ["udpout:127.0.0.1:{gcs.port}", "udpout:127.0.0.1:{cport}"]
uavs = [
  {{ sysid = {v1.sysid}, url = "{v1.addresses[0]}" }},
  {{ sysid = {v2.sysid}, url = "{v2.addresses[0]}" }},
]
roi = true
[tracks]
timeout_s = 5.0
[record]
path = "{db}"
[process]
status_interval_s = 1.0
""")
    cmd = [str(VENV_BIN / "groundwatch-groundlink"), "run", "--config", str(cfg)]
    try:
        yield procs, cmd, pub, v1, v2, gcs, db, console
    finally:
        procs.close()
        pub.close()
        gcs.close()
        v1.stop()
        v2.stop()


def start_groundlink(procs, cmd, pub, name):
    p = procs.start(name, cmd, env={"PYTHONUNBUFFERED": "1"})
    ready = p.wait_line(r"READY swarm=\S+ record=\S+ next_seq=(\d+) runs=(\d+)", WAIT_S)
    assert pub.bus.wait_for_subscribers(pub.keys[1], WAIT_S), "the ground link's subscription is not seen"
    return p, int(ready.group(1)), int(ready.group(2))


def record_alerts(db):
    with Record(db, readonly=True) as rec:
        return rec.alerts()


def wait_sent(db, text):
    """The record marks the alert of ``text`` sent (after the send: a bounded wait)."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        rows = [r for r in record_alerts(db) if r.alert.text == text]
        if rows and rows[0].sent:
            assert rows[0].delivered and not rows[0].failed, rows[0]
            return
        time.sleep(0.05)
    raise AssertionError(f"alert {text!r} not marked sent in {WAIT_S} s")


def test_weaving_alerted_everywhere_ordinary_not_and_kill_9_then_restart_carries_on(rig):
    procs, cmd, pub, v1, v2, gcs, db, console = rig
    gl, next_seq, runs = start_groundlink(procs, cmd, pub, "groundlink-1")
    assert (next_seq, runs) == (1, 1)

    # --- run 1: the weaving vehicle W1 (from t = 1 s, ~42 s long) and two ordinary ones; UAV 1 first
    t1 = np.arange(0.0, 52.0, feed.T_S)
    rng = np.random.default_rng(11)
    ordinary_long = dict(zip(ORDINARY, feed.ordinary(np.arange(0.0, 120.0, feed.T_S), rng, 2), strict=True))
    tracks1 = {W1: feed.weaving_states(t1, 1.0, seed=1),
               **{k: v[: t1.size] for k, v in ordinary_long.items()}}
    pub.bus.publish(pub.keys[1], b"GWAT not a track batch")  # refused and counted, never a crash
    stray = feed.batches(1, t1[:1], {ORDINARY[0]: tracks1[ORDINARY[0]][:1]})[0]
    pub.bus.publish(pub.keys[2], wire.encode(stray))
    pub.publish_steps(t1, tracks1, order=(1, 2))

    first = gcs.wait_for(lambda t: "WORRYING" in t.text and "trk 1.1.11 weaving" in t.text)
    assert first.severity == M.MAV_SEVERITY_CRITICAL and first.complete
    assert (first.src_system, first.src_component) == (250, 191)
    console.wait_line(r"CRITICAL level=worrying track=1\.1\.11 behaviour=weaving pos=\S+ from=250/", WAIT_S)
    for v in (v1, v2):
        got = v.statustexts.wait_for(lambda r: r.text == first.text, WAIT_S)
        assert got is not None, [r.text for r in v.statustexts.records()]
        assert got.severity == M.MAV_SEVERITY_CRITICAL
    assert any(r.alert.text == first.text for r in record_alerts(db))  # written before it was sent
    wait_sent(db, first.text)
    deadline = time.monotonic() + WAIT_S
    while not any(a.text == first.text for a in pub.pump_alerts()) and time.monotonic() < deadline:
        pub.bus.wait(0.2)
    z = next(a for a in pub.alerts if a.text == first.text)
    assert (z.track_id, z.behaviour, z.level) == (W1, "weaving", "worrying")
    deadline = time.monotonic() + WAIT_S
    while not v1.commands_log and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [c[1] for c in v1.commands_log] == [M.MAV_CMD_DO_SET_ROI_LOCATION] and not v2.commands_log

    # both refused, by reason: UAV 1's batch on UAV 2's key (key_mismatch) and the garbage
    refused = gl.wait_line(r"status: .* refused=(\S*key_mismatch=1\S*)", WAIT_S).group(1)
    assert sorted(int(kv.split("=")[1]) for kv in refused.split(",")) == [1, 1], refused

    # --- mid-run: ordinary traffic goes on, and the ground link is killed (-9) while it comes in
    t_mid = np.arange(52.0, 60.0, feed.T_S)
    killer = threading.Timer(t_mid.size * PACE_S / 2, gl.signal, args=(9,))
    killer.start()
    pub.publish_steps(t_mid, {k: v[t1.size: t1.size + t_mid.size] for k, v in ordinary_long.items()})
    killer.join()
    assert gl.wait(10.0) == -9
    heard_before_kill = gcs.snapshot()
    recorded = record_alerts(db)
    recorded_texts = {r.alert.text for r in recorded}
    security = [t.text for t in heard_before_kill if t.text.startswith("GW SECURITY")]
    # the stray batch published above, told once
    assert security == ["GW SECURITY groundlink: tracks naming another UAV refused from uav2"]
    # alerts go in word chunks (groundlink.alerts): heard with the first chunk's padding
    heard_alerts = {" ".join(t.text.split()) for t in heard_before_kill
                    if not t.text.startswith("GW SECURITY")}
    assert heard_alerts <= recorded_texts  # nothing said is missing from the record
    assert {a.seq for a in pub.pump_alerts()} <= {r.alert.seq for r in recorded}
    assert {r.alert.track_id for r in recorded} == {W1}  # ordinary vehicles raised nothing

    # --- restart on the same record: alerting resumes, the sequence continues
    gl2, next_seq2, runs2 = start_groundlink(procs, cmd, pub, "groundlink-2")
    assert runs2 == 2 and next_seq2 == max(r.alert.seq for r in recorded) + 1
    t2 = np.arange(60.0, 108.0, feed.T_S)
    off = t1.size + t_mid.size
    tracks2 = {W2: feed.weaving_states(t2, 61.0, seed=2, start_xy=(300.0, -200.0), heading_rad=2.0),
               **{k: v[off: off + t2.size] for k, v in ordinary_long.items()}}
    pub.publish_steps(t2, tracks2, order=(2, 1))  # UAV 2 publishes first now: it sees W2
    # the ordinary vehicles drive on: the message clock moves past W2's end, so its last samples are decided
    t3 = np.arange(108.0, 120.0, feed.T_S)
    pub.publish_steps(t3, {k: v[off + t2.size: off + t2.size + t3.size] for k, v in ordinary_long.items()},
                      order=(2, 1))
    second = gcs.wait_for(lambda t: "WORRYING" in t.text and "trk 2.1.12 weaving" in t.text)
    console.wait_line(r"CRITICAL level=worrying track=2\.1\.12 behaviour=weaving", WAIT_S)
    for v in (v1, v2):
        assert v.statustexts.wait_for(lambda r: r.text == second.text, WAIT_S) is not None
    rows = record_alerts(db)
    w2 = [r for r in rows if r.alert.track_id == W2 and r.alert.behaviour == "weaving"]
    assert len(w2) == 1 and w2[0].alert.seq >= next_seq2 and w2[0].run_id == 2
    wait_sent(db, second.text)
    assert {r.alert.track_id for r in rows} == {W1, W2}
    assert [r.alert.seq for r in rows] == list(range(1, len(rows) + 1))
    deadline = time.monotonic() + WAIT_S
    while not v2.commands_log and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [c[1] for c in v2.commands_log] == [M.MAV_CMD_DO_SET_ROI_LOCATION]
    gl2.wait_line(r"status: .*alerts=[1-9]", WAIT_S)
    assert gl2.stop(10.0) == 0
    with Record(db, readonly=True) as rec:
        assert rec.integrity_check() == "ok" and len(rec.runs()) == 2
        assert set(ORDINARY) | {W1, W2} <= {s.track_id for s in rec.tracks()}
