"""groundlink.adapters.mavlink_out against two emulated vehicles (TCP and UDP) and a pymavlink GCS.

The vehicles (sitl.vehicle) reassemble and log the STATUSTEXT they receive; the GCS is a plain
pymavlink ``udpin`` connection that reassembles with groundlink.alerts.StatusTextAssembler.
"""

from __future__ import annotations

import time

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
import pytest
from pymavlink import mavutil

from groundlink.adapters.mavlink_links import Endpoint, parse_mavlink_url
from groundlink.adapters.mavlink_out import MavlinkOut, MavlinkOutConfig, UavEndpoint
from groundlink.alerts import (
    RaisedBehaviour,
    StatusTextAssembler,
    alert_statustext_id,
    chunk_statustext,
    make_alert,
)
from payload.tracking.ids import make_track_id
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.gimbal import RoiPointing
from sitl.vehicle import Vehicle, VehicleConfig, wait_until

M = mavutil.mavlink
WAIT_S = 5.0
ORBIT = dict(centre_xy_m=(1000.0, 700.0), radius_m=500.0, speed_mps=25.0, altitude_m=500.0)


def vehicle(instance: int, **cfg) -> Vehicle:
    cfg.setdefault("tcp_port", 0)
    return Vehicle(VehicleConfig(instance=instance, **cfg), OrbitFlight(**ORBIT), clock=SimClock(speedup=4))


SWARM_TRACK = int(make_track_id(2, 1, 4242))


def alert(level="worrying", behaviour="weaving", seq=1, tid=SWARM_TRACK):
    r = RaisedBehaviour(tid, 321.5, behaviour, level, 10.0, 20.0, 51.350123, -1.998711, {})
    return make_alert(r, seq=seq)


class Gcs:
    """A pymavlink ground station on udpin:127.0.0.1:<free port>."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.asm = StatusTextAssembler(1.0)
        self.texts = []
        self.heartbeats = {}

    def pump(self, pred, timeout_s=WAIT_S):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts += self.asm.add(m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text,
                                           m.id, m.chunk_seq, time.monotonic())
            elif m.get_type() == "HEARTBEAT":
                self.heartbeats[(m.get_srcSystem(), m.get_srcComponent())] = m
            if pred(self):
                return True
        return pred(self)

    def close(self):
        self.conn.close()


@pytest.fixture
def rig():
    v1 = vehicle(0).start()  # reached over TCP
    v2 = vehicle(1, tcp_enabled=False, udpin="127.0.0.1:0").start()  # reached over UDP
    gcs = Gcs()
    cfg = MavlinkOutConfig(
        gcs_urls=(f"udpout:127.0.0.1:{gcs.port}",),
        uavs=(UavEndpoint(v1.sysid, v1.addresses[0]), UavEndpoint(v2.sysid, v2.addresses[0])),
        roi_enabled=True,
    )
    out = MavlinkOut(cfg).start()
    try:
        assert wait_until(lambda: all(out.link_states().values()), WAIT_S), out.link_states()
        yield out, v1, v2, gcs
    finally:
        out.stop()
        gcs.close()
        v1.stop()
        v2.stop()


def test_alert_arrives_reassembled_with_its_severity_at_gcs_and_both_vehicles(rig):
    out, v1, v2, gcs = rig
    long_alert = alert(behaviour="weaving_between_lanes_repeatedly")  # > 50 characters: chunked
    short_alert = alert(level="suspicious", behaviour="u_turn", seq=2, tid=42)
    assert len(long_alert.text) > 50 and len(short_alert.text) <= 50
    for a in (long_alert, short_alert):
        res = out.send_alert(a)
        assert sorted(res.delivered) == sorted(ep.name for ep in out.endpoints()) and not res.failed
    for v in (v1, v2):
        for a, sev in ((long_alert, M.MAV_SEVERITY_CRITICAL), (short_alert, M.MAV_SEVERITY_WARNING)):
            # word chunks: the text comes back with its first chunk's padding (groundlink.alerts)
            rec = v.statustexts.wait_for(lambda r, a=a: " ".join(r.text.split()) == a.text, WAIT_S)
            assert rec is not None, (v.sysid, [r.text for r in v.statustexts.records()])
            assert rec.severity == sev and rec.complete
            assert (rec.src_system, rec.src_component) == (250, 191)
        n_long = len(chunk_statustext(long_alert.text, 2, 1, word_chunks=True))  # at words: 3 here
        assert [r.chunks for r in v.statustexts.records()] == [n_long, 1]
        # every alert carries its own id, one chunk or two: the same on every link
        assert [r.id for r in v.statustexts.records()] == [alert_statustext_id(1), alert_statustext_id(2)]
    assert gcs.pump(lambda g: len(g.texts) >= 2)
    assert [(" ".join(t.text.split()), t.severity, t.complete) for t in gcs.texts] == [
        (long_alert.text, 2, True), (short_alert.text, 4, True)]


def test_heartbeat_identity_and_systems_heard(rig):
    out, v1, v2, gcs = rig
    assert gcs.pump(lambda g: (250, 191) in g.heartbeats)
    hb = gcs.heartbeats[(250, 191)]
    assert (hb.type, hb.autopilot, hb.system_status) == (
        M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, M.MAV_STATE_ACTIVE)
    assert hb.get_msgbuf()[0] == 0xFD  # a MAVLink 2 frame
    assert wait_until(lambda: {(1, 1), (2, 1)} <= set(out.heard()), WAIT_S), out.heard()
    heard = out.heard()
    assert heard[(1, 1)].autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and heard[(1, 1)].link.startswith("tcp:")
    assert heard[(2, 1)].link.startswith("udpout:")


def test_roi_command_reaches_the_vehicle_points_its_gimbal_and_is_acked(rig):
    out, v1, v2, gcs = rig
    lat, lon, alt = v2.config.origin.enu_to_geodetic((800.0, 600.0, 0.0))
    roi = out.send_roi(v2.sysid, lat, lon, alt)
    assert roi is not None
    assert wait_until(lambda: any(r.result is not None for r in out.roi_results()), WAIT_S)
    got = out.roi_results()[-1]
    assert (got.uav_sysid, got.result, got.done) == (v2.sysid, M.MAV_RESULT_ACCEPTED, True)
    assert [c[1:] for c in v2.commands_log] == [(M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_RESULT_ACCEPTED)]
    assert list(v1.commands_log) == []  # only the UAV told
    assert isinstance(v2.gimbal.pointing, RoiPointing)
    assert v2.gimbal.pointing.target_enu == pytest.approx((800.0, 600.0, 0.0), abs=0.05)  # degE7: ~1 cm
    with pytest.raises(ValueError, match="uav_sysid=9"):
        out.send_roi(9, lat, lon, alt)


def test_roi_without_ack_is_retried_then_given_up():
    gcs = Gcs()  # a "UAV" that never answers
    cfg = MavlinkOutConfig(uavs=(UavEndpoint(7, f"udpout:127.0.0.1:{gcs.port}"),), roi_enabled=True,
                           roi_attempts=2, roi_ack_timeout_s=0.1)
    with MavlinkOut(cfg) as out:
        out.send_roi(7, 51.0, -1.0, 100.0)
        assert wait_until(lambda: out.roi_results()[-1].done, WAIT_S)
        r = out.roi_results()[-1]
        assert (r.attempts, r.result) == (2, None)
    cmds = []
    while (m := gcs.conn.recv_match(type="COMMAND_INT", blocking=True, timeout=0.2)) is not None:
        cmds.append(m)
    gcs.close()
    assert len(cmds) == 2
    c = cmds[0]
    assert (c.target_system, c.command, c.frame, c.x, c.y, c.z) == (
        7, M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_FRAME_GLOBAL, 510000000, -10000000, 100.0)
    disabled = MavlinkOut(MavlinkOutConfig(uavs=(UavEndpoint(7, "udpout:127.0.0.1:9"),)))
    assert disabled.send_roi(7, 51.0, -1.0, 100.0) is None


def test_tcp_loss_is_reported_without_blocking_and_the_link_reconnects():
    v = vehicle(0).start()
    port = v.tcp_port
    cfg = MavlinkOutConfig(uavs=(UavEndpoint(v.sysid, f"tcp:127.0.0.1:{port}"),))
    with MavlinkOut(cfg) as out:
        assert wait_until(lambda: all(out.link_states().values()), WAIT_S)
        v.stop()
        assert wait_until(lambda: not any(out.link_states().values()), WAIT_S)
        t0 = time.monotonic()
        res = out.send_alert(alert())
        assert time.monotonic() - t0 < 0.5  # refused at once, not waited for
        assert res.delivered == () and res.failed[0][0] == f"tcp:127.0.0.1:{port}"
        assert "tcp down" in res.failed[0][1] or "tcp connecting" in res.failed[0][1]
        v_again = vehicle(0, tcp_port=port).start()
        try:
            assert wait_until(lambda: all(out.link_states().values()), WAIT_S)
            a = alert(seq=5)
            assert out.send_alert(a).delivered == (f"tcp:127.0.0.1:{port}",)
            assert v_again.statustexts.wait_for(lambda r: r.text == a.text, WAIT_S) is not None
        finally:
            v_again.stop()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [(dict(system_id=255, gcs_urls=("udpout:127.0.0.1:14550",)), "system_id=255"),
     (dict(), "both empty"),
     (dict(gcs_urls=("serial:/dev/ttyS0:57600",)), r"gcs_urls\[0\]="),
     (dict(uavs=(UavEndpoint(1, "tcp:127.0.0.1:5760"),), system_id=1), "system_id=1: is a UAV"),
     (dict(gcs_urls=("udpout:127.0.0.1:1",), heartbeat_hz=0.0), "heartbeat_hz=0.0")],
)
def test_config_refuses_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MavlinkOutConfig(**kwargs)


def test_url_parsing_and_udpin_without_peer():
    assert str(parse_mavlink_url("udpin:127.0.0.1:14550")) == "udpin:127.0.0.1:14550"
    with pytest.raises(ValueError, match="scheme 'udp'"):
        parse_mavlink_url("udp:127.0.0.1:14550")
    ep = Endpoint("udpin:127.0.0.1:0")
    try:
        assert ep.write(b"x") == (False, "udpin: no peer heard yet") and not ep.up
    finally:
        ep.close()
