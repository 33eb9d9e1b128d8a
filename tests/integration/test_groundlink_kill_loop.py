"""The real ground link killed (SIGKILL) at seeded random moments, again and again, on one record.

One feeder (a thread of this test) publishes fused tracks over Zenoh for the whole test, as a UAV's
payload would: a weaving vehicle (tests.integration.fused_feed, clean estimates that the default
profile alerts as ``weaving``) starts every ``STAGGER_S`` of message time, each with a new fused id,
so that alerts keep coming whatever the ground link missed while it was down. Two listeners hear
every alert: a Zenoh subscriber of the alerts key (structured Alerts with their seq) and a pymavlink
GCS on UDP (STATUSTEXT, reassembled). ``groundwatch-groundlink run`` (its own process, the shipped
console script) is started on one record, killed, restarted on the same record, ``ITERATIONS`` times.

The kill moment is drawn from a seeded numpy Generator and measured from a signal of the process:

- ``alert``: right after the k-th alert of this run is heard (k in 1..3), plus a seeded 0-250 ms,
  which lands in the alert's write/send/mark-sent or in the track history writes around it;
- ``ready``: a seeded 0-1 s after its ``READY`` line;
- ``start``: a seeded 0-0.6 s after the process was spawned (opening the record, starting up).

After every kill (the process reaped, its exit -9 checked): the record opens, passes
``PRAGMA integrity_check``, holds a run for every start that said READY (and none for more starts
than there were), its alert seqs are 1..N without a gap, and every
alert heard so far (Zenoh: seq, track, behaviour, text; GCS: text) is in it. Must be true (issue 7,
Faults 3): nothing said is missing from the record, whenever the ground link dies. At the end, the
converse: every alert the record marks sent was heard by the GCS.

``long`` (``make test-long``): 50 starts took 72 s on a lightly loaded 2-core machine and 187-224 s
under the shared load (load average 8-12; each start imports numpy/scipy/zenoh: 1-3 s). No shorter
variant runs in ``make test``: 10 kills cost 40-65 s there and add little to
tests/integration/test_groundlink_e2e.py (a kill -9 of the real process mid-run, heard <= record,
restart) and tests/groundlink/test_record.py (10 random kills of a record writer). What only this
loop reaches -- a kill between an alert's commit and its mark-sent, then its re-send by the next
start -- happens in a few kills of 50 (4 in one run).
"""

from __future__ import annotations

import threading
import time

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
import numpy as np
import pytest

from groundlink.record import Record
from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from tests.integration import fused_feed as feed
from tests.integration.gcs_listener import GcsListener
from tests.integration.procs import VENV_BIN, ProcGroup, free_tcp_port, loopback

SWARM = "glkill"
ITERATIONS = 50
SEED = 20261213
STAGGER_S = 4.0  # message seconds between two weaving vehicles' starts
PACE_S = 0.015  # wall seconds between published 0.5 s steps (~33x the message clock)
LIFE_S = 45.0  # message seconds each vehicle is published for (the weave lasts 42 s from its start)
WAIT_S = 30.0
pytestmark = pytest.mark.timeout(400)



def heard_texts(gcs: GcsListener) -> list[str]:
    return [t.text for t in gcs.snapshot()]

class Feeder:
    """The fused-track feed (module doc) on its own thread, and the Zenoh alerts heard back."""

    def __init__(self, listen: str):
        self.bus = Bus(ZenohSettings(mode="peer", listen=(listen,), multicast_scouting=False)).open()
        self.key = keys.tracks_key(SWARM, 1, "fused")
        self.bus.declare_publisher(self.key, block=True)
        self.rx_alerts = self.bus.subscribe(keys.alerts_key(SWARM), capacity=100_000)
        self.alerts: list[wire.Alert] = []
        self.steps = 0
        self.vehicles: dict[int, tuple[int, np.ndarray]] = {}  # id -> (first step, (K, 6) states)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="feeder", daemon=True)
        self._thread.start()

    def _vehicle(self, n: int) -> None:
        k0 = int(round(n * STAGGER_S / feed.T_S))
        t = (k0 + np.arange(int(LIFE_S / feed.T_S))) * feed.T_S
        start = (400.0 * np.cos(n * 2.4), 400.0 * np.sin(n * 2.4))
        x = feed.weaving_states(t, t[0] + 0.5, seed=n, start_xy=start, heading_rad=(n * 0.7) % (2 * np.pi))
        self.vehicles[feed.track_id(1, 1000 + n)] = (k0, x)

    def _run(self) -> None:
        P = feed.covariance()
        n_next = 0
        while not self._stop.is_set():
            k = self.steps
            while n_next * STAGGER_S / feed.T_S <= k:
                self._vehicle(n_next)
                n_next += 1
            ids, states = [], []
            for tid, (k0, x) in list(self.vehicles.items()):
                if k - k0 >= len(x):
                    del self.vehicles[tid]
                elif k >= k0 and np.isfinite(x[k - k0]).all():
                    ids.append(tid)
                    states.append(x[k - k0])
            if ids:
                batch = wire.TrackBatch(
                    uav_id=1, kind="fused", t_s=k * feed.T_S, seq=k, track_id=np.array(ids, np.uint64),
                    state=np.array(states), covariance=np.broadcast_to(P, (len(ids), 6, 6)).copy(),
                    contributors=np.ones(len(ids), np.uint64),
                )
                self.bus.publish(self.key, wire.encode(batch))
            self.steps = k + 1
            self._stop.wait(PACE_S)  # the feed's pace, not a readiness wait

    def pump_alerts(self) -> list[wire.Alert]:
        for s in self.rx_alerts.drain():
            self.alerts.append(wire.decode_alert(s.payload))
        return self.alerts

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.close()


def _check_record(
    db, runs: tuple[int, int], heard: list[wire.Alert], gcs_texts: list[str]
) -> tuple[int, int]:
    """The record after a kill (module doc): ``runs`` (lo, hi) bounds its runs (the starts that said
    READY, all starts); returns its numbers of alerts and of alerts written but not marked sent."""
    with Record(db, readonly=True) as rec:
        assert rec.integrity_check() == "ok"
        assert runs[0] <= len(rec.runs()) <= runs[1], (rec.runs(), runs)
        rows = rec.alerts()
    seqs = [r.alert.seq for r in rows]
    assert seqs == list(range(1, len(rows) + 1)), seqs
    by_seq = {r.alert.seq: r.alert for r in rows}
    missing = [a for a in heard if by_seq.get(a.seq) is None
               or (by_seq[a.seq].track_id, by_seq[a.seq].behaviour, by_seq[a.seq].text)
               != (a.track_id, a.behaviour, a.text)]
    assert not missing, f"alerts heard on Zenoh but not in the record: {missing}"
    texts = {r.alert.text for r in rows}
    lost = sorted(set(gcs_texts) - texts)
    assert not lost, f"alerts heard by the GCS but not in the record: {lost}"
    return len(rows), sum(not r.sent for r in rows)


@pytest.fixture
def rig(tmp_path):
    procs = ProcGroup()
    zport = free_tcp_port()
    gcs = GcsListener()
    feeder = Feeder(loopback(zport))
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
gcs_urls = ["udpout:127.0.0.1:{gcs.port}"]
[tracks]
timeout_s = 5.0
[record]
path = "{db}"
[process]
status_interval_s = 1.0
""")
    cmd = [str(VENV_BIN / "groundwatch-groundlink"), "run", "--config", str(cfg)]
    try:
        yield procs, cmd, feeder, gcs, db
    finally:
        procs.close()
        feeder.close()
        gcs.close()


def _kill_loop(procs, cmd, feeder, gcs, db, iterations: int, seed: int) -> str:
    """``iterations`` start-kill cycles on one record (module doc); returns a summary line."""
    rng = np.random.default_rng(seed)
    kinds = {"alert": 0, "ready": 0, "start": 0}
    per_run: list[int] = []
    wall0 = time.monotonic()
    n_rows = ready = pending_at_kills = resent_runs = 0
    for it in range(iterations):
        kind = "alert" if it == 0 else str(rng.choice(["alert", "alert", "ready", "start"]))
        kinds[kind] += 1
        heard_before = len(feeder.pump_alerts())
        p = procs.start(f"groundlink-{it + 1}", cmd, env={"PYTHONUNBUFFERED": "1"})
        if kind == "start":
            time.sleep(rng.uniform(0.0, 0.6))  # the kill moment after spawn (seeded), not a readiness wait
        else:
            p.wait_line(r"READY swarm=", WAIT_S)
            if kind == "ready":
                time.sleep(rng.uniform(0.0, 1.0))  # the kill moment after READY (seeded)
            else:
                k = int(rng.integers(1, 4))
                deadline = time.monotonic() + WAIT_S
                while len(feeder.pump_alerts()) < heard_before + k:
                    assert time.monotonic() < deadline, f"run {it + 1}: {k} alerts not heard\n{p.tail()}"
                    feeder.bus.wait(0.02)
                time.sleep(rng.uniform(0.0, 0.25))  # the kill moment after the k-th alert (seeded)
        p.signal(9)
        assert p.wait(10.0) == -9, p.tail()
        p._reader.join(5.0)  # every line it printed before it died (EOF on its stdout)
        ready += any("READY swarm=" in ln for ln in p.lines)
        resent_runs += any("re-sent" in ln for ln in p.lines)
        per_run.append(len(feeder.pump_alerts()) - heard_before)
        n_rows, n_pending = _check_record(db, (ready, it + 1), feeder.alerts, heard_texts(gcs))
        pending_at_kills += n_pending > 0
    # at the end (late arrivals included): everything heard is in the record
    feeder.bus.wait(0.5)
    _check_record(db, (ready, iterations), feeder.pump_alerts(), heard_texts(gcs))
    heard = {a.seq for a in feeder.alerts}
    # the loop did what it claims: kills right after alerts, alerts heard
    assert kinds["alert"] >= iterations // 4 and len(heard) >= kinds["alert"], (kinds, len(heard))
    # and the converse: an alert the record marks sent reached the GCS (STATUSTEXT over UDP is sent
    # before the mark; one written but not marked when its run died is sent by the next start)
    with Record(db, readonly=True) as rec:
        rows = rec.alerts()
    said = set(heard_texts(gcs))
    unsaid = [r.alert.seq for r in rows if r.sent and r.alert.text not in said]
    assert not unsaid, f"alerts marked sent in the record that the GCS never heard: seq {unsaid}"
    pending = [r.alert.seq for r in rows if not r.sent]
    return (f"{iterations} kills {kinds}, {ready} reached READY; alerts heard on Zenoh {len(heard)}, "
            f"by the GCS {len(said)}, in the record {n_rows}; kills that left an alert written but not "
            f"marked sent {pending_at_kills}, starts that re-sent one {resent_runs} "
            f"(left by the last kill: {pending}); "
            f"heard per run {per_run}; {time.monotonic() - wall0:.1f} s")


@pytest.mark.long
def test_groundlink_killed_at_random_moments_keeps_every_alert_it_sent(rig):
    procs, cmd, feeder, gcs, db = rig
    print(_kill_loop(procs, cmd, feeder, gcs, db, ITERATIONS, SEED))
