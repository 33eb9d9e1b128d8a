"""groundlink.app in process: fused batches in through on_sample (no Zenoh), the real chain, the real
record, MAVLink out to a pymavlink GCS and an emulated vehicle (sitl.vehicle).

The weaving feed is the clean one of tests.integration.fused_feed; ordinary vehicles drive straight.
"""

from __future__ import annotations

import logging
import socket
import threading
import time

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
import numpy as np
import pytest
from pymavlink import mavutil

from groundlink.alerts import RaisedBehaviour, StatusTextAssembler
from groundlink.app import RX_CAPACITY, GroundLinkApp
from groundlink.config import parse_config
from groundlink.record import Record
from payload import keys, wire
from payload.adapters.sd_notify import Notifier
from payload.adapters.zenoh_bus import Received
from payload.wire.header import HEADER_SIZE
from payload.wire.tracks import TRACK_DTYPE
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.vehicle import Vehicle, VehicleConfig, wait_until
from tests.integration import fused_feed as feed

M = mavutil.mavlink
SWARM = "gl"
WAIT_S = 5.0
T_END = 60.0


class Gcs:
    """A pymavlink ground station on udpin:127.0.0.1:<free port>, reassembling STATUSTEXT."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.asm = StatusTextAssembler(1.0)
        self.texts = []

    def pump(self, pred, timeout_s=WAIT_S):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not pred(self):
            m = self.conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.05)
            if m is not None:
                self.texts += self.asm.add(m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text,
                                           m.id, m.chunk_seq, time.monotonic())
        return pred(self)

    def close(self):
        self.conn.close()


def make_config(db, gcs_port, uavs=(), **sections):
    data = {
        "swarm": {"name": SWARM},
        "record": {"path": str(db)},
        "mavlink": {"gcs_urls": [f"udpout:127.0.0.1:{gcs_port}"], "uavs": list(uavs),
                    **sections.pop("mavlink", {})},
        "tracks": {"timeout_s": 5.0},
        "process": {"status_interval_s": 1.0},
        **sections,
    }
    return parse_config(data)


def fused_key(uav):
    return keys.tracks_key(SWARM, uav, "fused")


def feed_batches(app, batches):
    for b in batches:
        app.on_sample(fused_key(b.uav_id), wire.encode(b))


W = feed.track_id(1, 7)
ORDINARY = [feed.track_id(1, 100 + i) for i in range(3)]


def scene():
    """Times (K,), tracks {id: (K, 6)}: the weaving vehicle from t = 1 s (ends ~43 s), three ordinary ones."""
    t = np.arange(0.0, T_END, feed.T_S)
    tracks = {W: feed.weaving_states(t, 1.0)}
    for tid, x in zip(ORDINARY, feed.ordinary(t, np.random.default_rng(3), 3), strict=True):
        tracks[tid] = x
    return t, tracks


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The whole scene fed once: UAV 1 and UAV 2 publish the same fused tracks (UAV 2 a step later)."""
    db = tmp_path_factory.mktemp("app") / "record.db"
    v1 = Vehicle(VehicleConfig(instance=0, tcp_port=0), OrbitFlight((0.0, 0.0), 500.0, 25.0, 500.0),
                 clock=SimClock(speedup=1)).start()
    gcs = Gcs()
    cfg = make_config(db, gcs.port, uavs=[{"sysid": v1.sysid, "url": v1.addresses[0]}], mavlink={"roi": True})
    app = GroundLinkApp(cfg, use_bus=False)
    app.start()
    try:
        assert wait_until(lambda: all(app.mavlink.link_states().values()), WAIT_S)
        t, tracks = scene()
        b1, b2 = feed.batches(1, t, tracks), feed.batches(2, t, tracks)
        for a, b in zip(b1, b2, strict=True):
            feed_batches(app, [a, b])
        yield app, gcs, v1, db
    finally:
        app.shutdown()
        gcs.close()
        v1.stop()


def test_weaving_raises_one_worrying_alert_recorded_and_sent_to_gcs_and_uav(run):
    app, gcs, v1, db = run
    with Record(db, readonly=True) as rec:
        alerts = rec.alerts()
    assert {a.alert.track_id for a in alerts} == {W}  # the suspicious '4742-like' may follow at the end
    assert (alerts[0].alert.behaviour, alerts[0].alert.level) == ("weaving", "worrying")
    assert [a.alert.level for a in alerts[1:]] == ["suspicious"] * (len(alerts) - 1)
    row = alerts[0]
    assert row.sent and row.severity == M.MAV_SEVERITY_CRITICAL
    assert len(row.delivered) == 2 and not row.failed  # the GCS link and the UAV's link
    assert gcs.pump(lambda g: any(x.text == row.alert.text for x in g.texts))
    got = v1.statustexts.wait_for(lambda r: r.text == row.alert.text, WAIT_S)
    assert got is not None and got.severity == M.MAV_SEVERITY_CRITICAL
    assert row.alert.text.startswith("GW WORRYING trk 1.1.7 weaving ")
    assert app.counters.alerts == len(alerts) and app.counters.raised >= len(alerts)
    assert all(a.sent for a in alerts)


def test_ordinary_tracks_raise_nothing(run):
    app, gcs, v1, db = run
    with Record(db, readonly=True) as rec:
        assert not any(b.track_id in ORDINARY for b in rec.behaviours())
        assert set(ORDINARY) <= {s.track_id for s in rec.tracks()}


def test_same_track_from_two_uavs_is_one_vehicle(run):
    app, gcs, v1, db = run
    c = app.counters
    assert c.batches == 2 * len(feed.batches(1, *scene()))
    assert c.duplicates == c.estimates  # every estimate of UAV 2 repeated one of UAV 1 at the same (id, t)
    assert c.tracks_opened == 4


def test_track_ended_is_closed_after_its_timeout_and_forgotten(run):
    app, gcs, v1, db = run
    assert W not in app.tracks and set(ORDINARY) == set(app.tracks)
    with Record(db, readonly=True) as rec:
        summary = {s.track_id: s for s in rec.tracks()}
        hist = rec.track_history(W)
    assert summary[W].closed_t_s == pytest.approx(43.0, abs=0.6)
    assert all(summary[t].closed_t_s is None for t in ORDINARY)
    assert np.diff(hist.t_s).min() >= 1.0 - 1e-9  # decimated to record.decimate_s = 1 s
    assert hist.t_s.size >= 40
    with Record(db, readonly=True) as rec:
        mt, mm = rec.mode_timeline(W)
    assert {2, 7, 4} <= set(mm.tolist())  # its lane changes both ways, and driving ahead, in the record
    assert mt[0] >= 1.0 and mt[-1] <= 43.0 and np.all(np.diff(mt) > 0)


def test_roi_sent_to_the_uav_that_sees_the_worrying_vehicle(run):
    app, gcs, v1, db = run
    assert app.counters.roi_sent == 1
    assert wait_until(lambda: any(r.result is not None for r in app.mavlink.roi_results()), WAIT_S)
    assert [c[1:] for c in v1.commands_log] == [(M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_RESULT_ACCEPTED)]


def test_status_line_has_the_counters(run):
    app, gcs, v1, db = run
    line = app.status_line()
    c = app.counters
    for part in (f"alerts={c.alerts}", "tracks_open=3", "tracks_closed=1", f"duplicates={c.duplicates}"):
        assert part in line, line


# ------------------------------------------------------------------------------- bad input, restart


@pytest.fixture
def small(tmp_path):
    gcs = Gcs()
    app = GroundLinkApp(make_config(tmp_path / "r.db", gcs.port), use_bus=False)
    app.start()
    yield app, gcs, tmp_path / "r.db"
    app.shutdown()
    gcs.close()


def one_batch(uav=1, t=1.0, ids=(5,), kind="fused"):
    x = feed.straight_states(np.array([t]), (0.0, 0.0), 0.0, 10.0)
    n = len(ids)
    return wire.TrackBatch(uav_id=uav, kind=kind, t_s=t, track_id=np.array(ids, np.uint64),
                           state=np.repeat(x, n, 0),
                           covariance=np.broadcast_to(feed.covariance(), (n, 6, 6)).copy())


def test_bad_messages_are_refused_and_counted_never_a_crash(small):
    app, gcs, db = small
    good = wire.encode(one_batch())
    app.on_sample(fused_key(1), b"\x00garbage")
    app.on_sample(fused_key(1), good[:-7])  # truncated
    app.on_sample(fused_key(2), good)  # UAV 1's batch on UAV 2's key
    app.on_sample(keys.tracks_key(SWARM, 1, "local"), wire.encode(one_batch(kind="local")))
    app.on_sample(keys.tracks_key("other", 1, "fused"), good)  # another swarm
    app.on_sample("not/a/key", good)
    assert sum(app.counters.refused.values()) == 6 and app.counters.batches == 0
    assert app.counters.refused["key_mismatch"] == 3 and app.counters.refused["bad_key"] == 1
    app.on_sample(fused_key(1), good)
    assert app.counters.batches == 1 and 5 in app.tracks
    assert "refused=" in app.status_line() and "key_mismatch=3" in app.status_line()


def _bad_status(payload: bytes, j: int = 0) -> bytes:
    """``payload`` with unknown status bits in record ``j`` (refused ``bad_flags`` when decoded)."""
    b = bytearray(payload)
    b[HEADER_SIZE + j * TRACK_DTYPE.itemsize + TRACK_DTYPE.fields["status"][1]] |= 0x80
    return bytes(b)


def test_duplicates_are_counted_and_dropped_undecoded(small):
    """UAV 2's copy of UAV 1's batch: counted as before (batches, duplicates), its records never
    decoded (a defect in them goes unseen); of a batch with new estimates only those are decoded."""
    app, gcs, db = small
    app.on_sample(fused_key(1), wire.encode(one_batch(uav=1, t=1.0, ids=(5, 6))))
    c = app.counters
    app.on_sample(fused_key(2), _bad_status(wire.encode(one_batch(uav=2, t=1.0, ids=(6, 5)))))
    assert (c.batches, c.estimates, c.duplicates, sum(c.refused.values())) == (2, 2, 2, 0)
    assert {tid: tr.seen_by for tid, tr in app.tracks.items()} == {5: 1, 6: 1}
    # track 7 new: decoded alone, so a defect in its record refuses the batch (nothing counted) ...
    app.on_sample(fused_key(2), _bad_status(wire.encode(one_batch(uav=2, t=1.0, ids=(5, 7))), j=1))
    assert c.refused["bad_flags"] == 1 and 7 not in app.tracks and (c.batches, c.duplicates) == (2, 2)
    # ... one in the duplicate's record goes unseen: track 7 taken, track 5's copy counted
    app.on_sample(fused_key(2), _bad_status(wire.encode(one_batch(uav=2, t=1.0, ids=(5, 7))), j=0))
    assert (c.batches, c.estimates, c.duplicates) == (3, 3, 3) and app.tracks[7].seen_by == 2
    assert c.refused["bad_flags"] == 1
    # the next time: new estimates of every track from UAV 3, all decoded and taken
    app.on_sample(fused_key(3), wire.encode(one_batch(uav=3, t=2.0, ids=(7, 5, 6))))
    assert (c.batches, c.estimates, c.duplicates) == (4, 6, 3)
    assert {tid: (tr.seen_by, tr.last_t_s) for tid, tr in app.tracks.items()} == {
        5: (3, 2.0), 6: (3, 2.0), 7: (3, 2.0)}
    # a key that does not match the header is never peeked past: refused as before
    app.on_sample(fused_key(3), wire.encode(one_batch(uav=2, t=2.5, ids=(5, 6))))
    assert c.refused["key_mismatch"] == 1 and c.batches == 4
    assert [len(app.record.track_history(t).t_s) for t in (5, 6, 7)] == [2, 2, 2]

def test_tracks_close_on_the_message_clock(small):
    app, gcs, db = small
    app.on_sample(fused_key(1), wire.encode(one_batch(t=1.0, ids=(5, 6))))
    app.on_sample(fused_key(1), wire.encode(one_batch(t=5.5, ids=(6,))))
    assert set(app.tracks) == {5, 6}  # 4.5 s < timeout 5 s of message time
    app.on_sample(fused_key(1), wire.encode(one_batch(t=6.5, ids=(6,))))
    assert set(app.tracks) == {6} and app.counters.tracks_closed == 1
    assert app.record.tracks()[0].closed_t_s == 1.0


def test_restart_resends_what_was_written_but_not_sent_and_continues_the_sequence(tmp_path):
    db = tmp_path / "r.db"
    with Record(db) as rec:  # a previous run that died between write and send
        raised = RaisedBehaviour(9, 12.0, "weaving", "worrying", 1.0, 2.0, 51.35, -2.0, {})
        written = rec.write_alert(raised, rec.write_behaviour(raised, True))
    gcs = Gcs()
    app = GroundLinkApp(make_config(db, gcs.port), use_bus=False)
    app.start()
    try:
        assert app.counters.resent == 1
        assert gcs.pump(lambda g: any(x.text == written.text for x in g.texts))
        assert app.record.next_seq() == written.seq + 1 and not app.record.pending_alerts()
        # the repeat filter carries on from the record: the same behaviour of track 9 is not re-sent
        again = RaisedBehaviour(9, 20.0, "weaving", "worrying", 1.0, 2.0, 51.35, -2.0, {})
        assert app.alerter.on_raised(again) is None
    finally:
        app.shutdown()
        gcs.close()


def test_run_loop_notifies_ready_watchdog_status_and_stopping(tmp_path):
    """run() over a real (unconnected) Zenoh bus, systemd's notification socket emulated."""
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(WAIT_S)
    gcs = Gcs()
    cfg = make_config(tmp_path / "r.db", gcs.port, zenoh={"mode": "peer", "multicast_scouting": False},
                      process={"status_interval_s": 0.2})
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"})
    app = GroundLinkApp(cfg, notifier=notifier)
    codes = []
    th = threading.Thread(target=lambda: codes.append(app.run()))
    th.start()
    got: list[str] = []
    try:
        while not ({"READY=1", "WATCHDOG=1"} <= set(got) and any(g.startswith("STATUS=swarm=") for g in got)):
            got += sock.recv(4096).decode().splitlines()
    finally:
        app.request_stop()
        th.join(WAIT_S)
        gcs.close()
    while "STOPPING=1" not in got:
        got += sock.recv(4096).decode().splitlines()
    sock.close()
    assert codes == [0] and got.index("READY=1") < got.index("STOPPING=1")


def test_a_full_backlog_drops_the_oldest_batches_and_says_so(tmp_path, caplog):
    """tracks.max_backlog_mb bounds the fused batches queued unprocessed: beyond it the oldest go, the
    status line counts them (zenoh_dropped) and one warning says so; the newest are processed."""
    gcs = Gcs()
    cfg = make_config(tmp_path / "r.db", gcs.port, zenoh={"mode": "peer", "multicast_scouting": False},
                      tracks={"max_backlog_mb": 1})
    app = GroundLinkApp(cfg)
    try:
        app.start()
        batches = [wire.encode(one_batch(t=1.0 + 0.5 * k, ids=range(1000))) for k in range(8)]
        size = len(batches[0])
        assert 2**20 // 5 < size < 2**20 // 4  # four fit in 1 MB, not five
        for payload in batches:  # as zenoh's callback would queue them, faster than they are processed
            app.rx.rx.push(Received(fused_key(1), payload, 0.0))
        assert len(app.rx.rx) == 4 and app.rx.dropped == 4
        with caplog.at_level(logging.WARNING, logger=app.log.name):
            while app.step():
                pass
        assert app.counters.batches == 4 and app.t_latest_s == 1.0 + 0.5 * 7
        assert [r.getMessage() for r in caplog.records if "backlog" in r.getMessage()] == [
            "behind: 4 fused batch(es) dropped from the backlog so far, oldest first "
            f"(over tracks.max_backlog_mb=1 or {RX_CAPACITY} batches); 0 queued"]
        assert "zenoh_dropped=4" in app.status_line()
    finally:
        app.request_stop()
        app.shutdown()
        gcs.close()


def test_late_batch_refused_and_a_restarted_message_clock_starts_the_picture_again(small):
    app, gcs, db = small
    app.on_sample(fused_key(1), wire.encode(one_batch(t=100.0, ids=(5,))))
    app.on_sample(fused_key(1), wire.encode(one_batch(t=1.0, ids=(6,))))  # 99 s late
    assert set(app.tracks) == {5} and app.counters.refused["time_backwards"] == 1
    for k in range(1, 5):  # the clock goes on from there: restarted (5 batches in increasing time)
        app.on_sample(fused_key(1), wire.encode(one_batch(t=1.0 + 0.5 * k, ids=(6,))))
    assert app.counters.refused["time_backwards"] == 4
    assert set(app.tracks) == {6} and app.counters.tracks_closed == 1 and app.t_latest_s == 3.0
    assert {s.track_id: s.closed_t_s for s in app.record.tracks()}[5] == 100.0


def test_a_late_batch_of_tracks_others_gave_since_is_duplicates_not_refused(small):
    """UAV 3 fallen behind: its batch more than tracks.timeout_s late, every track in it open with a
    newer estimate from UAV 1, loses nothing (duplicates); one holding a track not open is refused."""
    app, gcs, db = small
    app.on_sample(fused_key(1), wire.encode(one_batch(uav=1, t=100.0, ids=(5, 7))))
    app.on_sample(fused_key(3), wire.encode(one_batch(uav=3, t=80.0, ids=(5, 7))))
    assert app.counters.refused["time_backwards"] == 0 and app.counters.duplicates == 2
    assert app.counters.batches == 2 and app.t_latest_s == 100.0
    app.on_sample(fused_key(3), wire.encode(one_batch(uav=3, t=80.5, ids=(5, 9))))  # 9: nobody else's
    assert app.counters.refused["time_backwards"] == 1 and set(app.tracks) == {5, 7}


def test_start_up_failure_returns_1_without_ready(tmp_path):
    """A MAVLink link that cannot be opened (its UDP port taken) ends run() with 1, no READY sent."""
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(WAIT_S)
    try:
        cfg = parse_config({"record": {"path": str(tmp_path / "r.db")},
                            "mavlink": {"gcs_urls": [f"udpin:127.0.0.1:{busy.getsockname()[1]}"]}})
        app = GroundLinkApp(cfg, notifier=Notifier({"NOTIFY_SOCKET": path}))
        assert app.run() == 1
        got = sock.recv(4096).decode().splitlines()
        assert "STOPPING=1" in got and "READY=1" not in got
        assert app.record is None and app.mavlink is None  # everything opened was closed again
    finally:
        busy.close()
        sock.close()
