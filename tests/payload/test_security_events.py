"""payload.security_events (issue 7): each (kind, source) told once, every refusal counted, summaries
throttled; the header identity check; the signing gate and the payload link reporting refused frames
once; the ground link's record and console showing the reports."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from payload import keys, wire
from payload._mavlink2 import mavlink  # MAVLink 2 before pymavlink is imported
from payload.adapters.mavlink_link import MavlinkLink, MavlinkLinkConfig
from payload.adapters.mavlink_signing import SigningGate, SigningSettings, apply_signing, sign_frame
from payload.pose_buffer import PoseBuffer
from payload.security_events import KINDS, SecurityReporter, identity_mismatch
from tests.integration import fused_feed as feed


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _reporter(caplog, **kw) -> tuple[SecurityReporter, list, Clock]:
    clock = Clock()
    log = logging.getLogger("test.security")
    r = SecurityReporter("uav2", logger=log, clock=clock, wall=lambda: 1e9, **kw)
    got: list = []
    r.add_sink(got.append)
    caplog.set_level(logging.INFO, logger="test.security")
    return r, got, clock


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


def test_first_refusal_of_a_kind_and_source_is_told_once_the_rest_counted(caplog):
    r, got, _ = _reporter(caplog)
    firsts = [r.report("mavlink_replayed", "autopilot link", f"frame {i}") for i in range(25)]
    assert firsts == [True] + [False] * 24
    assert [e.text for e in got] == ["GW SECURITY uav2: replayed MAVLink frames refused on autopilot link"]
    assert got[0].severity == 1 and got[0].detail == "frame 0" and got[0].wall_s == 1e9
    assert len(_warnings(caplog)) == 1 and "later ones are only counted" in _warnings(caplog)[0]
    # another source, another kind: told once each
    assert r.report("mavlink_replayed", "GCS link") and r.report("mavlink_unsigned", "autopilot link")
    assert not r.report("mavlink_unsigned", "autopilot link")
    assert [e.kind for e in got] == ["mavlink_replayed", "mavlink_replayed", "mavlink_unsigned"]
    assert got[2].severity == 4  # unsigned: WARNING (a peer left unconfigured), the others ALERT
    assert r.counts() == {("mavlink_replayed", "autopilot link"): 25, ("mavlink_replayed", "GCS link"): 1,
                          ("mavlink_unsigned", "autopilot link"): 2}
    assert r.events() == got
    assert r.summary() == ("mavlink_replayed@GCS link=1 mavlink_replayed@autopilot link=25 "
                           "mavlink_unsigned@autopilot link=2")


def test_summaries_at_most_one_per_interval_and_only_when_counts_grew(caplog):
    r, _, clock = _reporter(caplog, summary_interval_s=5.0)
    r.report("tracks_foreign_uav", "uav3")
    for _ in range(50):
        r.report("tracks_foreign_uav", "uav3")
    clock.t = 4.9
    r.report("tracks_foreign_uav", "uav3")
    clock.t = 5.0
    r.report("tracks_foreign_uav", "uav3")
    infos = [m.getMessage() for m in caplog.records if m.levelno == logging.INFO]
    # the first repeat at t=0, then the one at t=5.0; none between
    assert infos == ["security: refusals so far (each told once): tracks_foreign_uav@uav3=2",
                     "security: refusals so far (each told once): tracks_foreign_uav@uav3=53"]


def test_a_failing_sink_is_counted_and_the_others_still_told(caplog):
    r, got, _ = _reporter(caplog)

    def broken(event):
        raise OSError("link down")

    r.add_sink(broken)
    remove = r.add_sink(lambda e: got.append(("second", e.kind)))
    assert r.report("alert_foreign", "groundwatch/s/alerts")
    assert r.sink_errors == 1 and [type(g) for g in got][0].__name__ == "SecurityEvent"
    assert got[1] == ("second", "alert_foreign")
    remove()
    r.report("mavlink_bad_signature", "autopilot link")
    assert ("second", "mavlink_bad_signature") not in got


def test_bad_kind_or_source_refused_naming_the_field():
    r = SecurityReporter()
    with pytest.raises(ValueError, match="kind='forged'"):
        r.report("forged", "x")
    with pytest.raises(ValueError, match="source=''"):
        r.report("mavlink_replayed", "")
    with pytest.raises(ValueError, match="summary_interval_s=0"):
        SecurityReporter(summary_interval_s=0)
    assert set(KINDS) >= {"mavlink_unsigned", "mavlink_bad_signature", "mavlink_replayed",
                          "tracks_foreign_uav", "alert_foreign"}


def test_adopt_names_the_process_once():
    r = SecurityReporter()
    text = r.text_of("tracks_foreign_uav", "uav3")
    assert text == "GW SECURITY: tracks naming another UAV refused from uav3"
    r.adopt("uav1")
    r.adopt("groundlink")
    assert r.who == "uav1"


def _batch(uav: int, kind: str = "local") -> bytes:
    b = feed.batches(uav, np.array([3.0]), {feed.track_id(uav, 1): np.zeros((1, 6))})[0]
    if kind == "local":
        b = wire.TrackBatch(uav_id=uav, kind="local", t_s=3.0, seq=0, track_id=b.track_id, state=b.state,
                            covariance=b.covariance)
    return wire.encode(b)


def test_identity_mismatch_on_the_header_alone():
    k2 = keys.tracks_key("s", 2, "local")
    assert identity_mismatch(k2, _batch(2)) is None
    kind, source, detail = identity_mismatch(k2, _batch(1))
    assert (kind, source) == ("tracks_foreign_uav", "uav2") and "naming uav 1" in detail
    assert identity_mismatch(keys.tracks_key("s", 5, "fused"), _batch(4, "fused"))[1] == "uav5"
    # not ours to judge: other keys, garbage, a short body, a bad key (the decoder refuses those)
    assert identity_mismatch(keys.alerts_key("s"), _batch(1)) is None
    assert identity_mismatch(k2, b"GWAT not a batch") is None
    assert identity_mismatch(k2, b"xx") is None
    assert identity_mismatch("groundwatch/s/uav/02/tracks/local", _batch(1)) is None
    assert identity_mismatch(keys.detections_key("s", 2), _batch(1)) is None  # a track batch: bad_type


def test_gate_tells_each_refused_frame_to_its_owner():
    key, other = np.random.default_rng(3).bytes(32), np.random.default_rng(4).bytes(32)
    rx, gate = mavlink.MAVLink(None), SigningGate()
    rx.robust_parsing = True
    apply_signing(rx, SigningSettings(key), gate)
    kinds: list[str] = []
    gate.on_refusal = kinds.append
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    apply_signing(tx, SigningSettings(key), SigningGate())
    forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    apply_signing(forger, SigningSettings(other), SigningGate())
    genuine = sign_frame(bytes(tx.heartbeat_encode(2, 3, 0, 0, 4).pack(tx)), tx)
    plain = bytes(mavlink.MAVLink(None, srcSystem=1, srcComponent=1).heartbeat_encode(2, 3, 0, 0, 4).pack(
        mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
    # newer than the genuine frame's timestamp (both come from the clock in 10 us units and the two may tie,
    # which pymavlink, checking the timestamp first, takes for a replay): the wrong key is what is refused
    forger.signing.timestamp = max(forger.signing.timestamp, tx.signing.timestamp + 1)
    forged = sign_frame(bytes(forger.heartbeat_encode(2, 3, 0, 0, 4).pack(forger)), forger)
    for f in (genuine, genuine, plain, forged):
        rx.parse_buffer(f)
    assert kinds == ["replayed", "unsigned", "bad_signature"]


def _signed_link(key: bytes, security: SecurityReporter) -> MavlinkLink:
    cfg = MavlinkLinkConfig(url="udpin:127.0.0.1:0", system_id=2, signing=SigningSettings(key))
    return MavlinkLink(cfg, PoseBuffer((51.0, -2.0, 100.0)), security=security)


def test_the_payload_link_tells_replays_once_as_statustext_and_counts_them_all():
    key = np.random.default_rng(5).bytes(32)
    security = SecurityReporter(logger=logging.getLogger("test.security"))
    link = _signed_link(key, security)
    try:
        tx = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        apply_signing(tx, SigningSettings(key, 3), SigningGate())
        frames = [sign_frame(bytes(tx.heartbeat_encode(2, 3, 0, 0, 4).pack(tx)), tx) for _ in range(3)]
        assert link.feed(b"".join(frames)) == 3
        for _ in range(20):
            link.feed(b"".join(frames))
        c = link.counters_snapshot()
        assert c["signing_refused_replayed"] == 60
        assert c["statustext_queued"] == 1 and c["security_reports_sent"] == 1
        assert security.who == "uav2"  # the configured system id names the process
        assert security.counts() == {("mavlink_replayed", "autopilot link"): 60}
        # another process-wide report (e.g. tracks naming another UAV) reaches the autopilot too
        security.report("tracks_foreign_uav", "uav3")
        assert link.counters_snapshot()["statustext_queued"] == 2
    finally:
        link.close()
    security.report("alert_foreign", "groundwatch/s/alerts")  # closed: no longer a sink
    assert link.counters_snapshot()["statustext_queued"] == 2


def test_record_keeps_one_row_per_kind_and_source_with_its_count(tmp_path):
    from groundlink.record import Record

    r = SecurityReporter("groundlink")
    for _ in range(3):
        r.report("mavlink_replayed", "uav 1 link (udpin:127.0.0.1:1)", "replayed")
    r.report("alert_foreign", "groundwatch/s/alerts")
    with Record(tmp_path / "rec.db") as rec:
        assert rec.write_security(r.events(), r.counts()) == 2
        assert rec.write_security(r.events(), r.counts()) == 0  # nothing changed: nothing written
        r.report("mavlink_replayed", "uav 1 link (udpin:127.0.0.1:1)")
        assert rec.write_security(r.events(), r.counts()) == 1
        rows = rec.security_events()
    assert [(x["kind"], x["count"]) for x in rows] == [("mavlink_replayed", 4), ("alert_foreign", 1)]
    assert rows[0]["text"] == ("GW SECURITY groundlink: replayed MAVLink frames refused on "
                               "uav 1 link (udpin:127.0.0.1:1)")
    with Record(tmp_path / "rec.db", readonly=True) as rec:
        assert len(rec.security_events()) == 2


def test_record_sync_writes_new_events_at_once_and_counts_at_a_bounded_rate(tmp_path):
    from groundlink.record import Record

    r = SecurityReporter("groundlink")
    with Record(tmp_path / "rec.db") as rec:
        assert rec.sync_security(r) == 0  # nothing reported yet
        r.report("tracks_foreign_uav", "uav3")
        assert rec.sync_security(r) == 1  # a new event: written at once
        r.report("tracks_foreign_uav", "uav3")
        assert rec.sync_security(r) == 0  # a grown count waits (counts_every_s) ...
        assert rec.sync_security(r, force=True) == 1  # ... unless forced (shutdown)
        assert [x["count"] for x in rec.security_events()] == [2]
        assert r.totals() == "tracks_foreign_uav=2"
    assert SecurityReporter().totals() == "0"


def test_console_shows_a_security_report_as_a_security_row():
    from groundlink.alerts import AssembledText
    from groundlink.console import ConsoleState, format_plain

    state = ConsoleState()
    text = "GW SECURITY uav2: replayed MAVLink frames refused on autopilot link"
    row = state.add_text(AssembledText(2, 191, 1, text, 1, 2, True), 1.7e9)
    other = state.add_text(AssembledText(1, 1, 6, "PreArm: Need Position Estimate", 0, 1, True), 1.7e9)
    assert row.is_security and not row.is_alert and not other.is_security
    assert f'ALERT level=security text="{text}" from=2/191' in format_plain(row)


def test_the_console_shows_its_own_signing_refusals_once():
    import socket

    from groundlink.console import ConsoleState, MavlinkListener
    from sitl.vehicle import wait_until

    key = np.random.default_rng(6).bytes(32)
    listener = MavlinkListener("udpin:127.0.0.1:0", ConsoleState(), signing=SigningSettings(key)).start()
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)  # unsigned, as the ground link
        frame = bytes(mav.statustext_encode(2, b"INJECTED", 0, 0).pack(mav))
        for _ in range(20):
            rogue.sendto(frame, ("127.0.0.1", listener.endpoint.local_port))
        assert wait_until(lambda: listener.endpoint.stats.get("signing_refused_unsigned", 0) >= 20, 8.0)
        rows = [r for r in listener.state.rows() if r.is_security]
        assert [r.text for r in rows] == [
            f"GW SECURITY console: unsigned MAVLink frames refused on {listener.endpoint.name}"]
        assert not any("INJECTED" in r.text for r in listener.state.rows())
    finally:
        rogue.close()
        listener.stop()
