"""The payload's MAVLink link against the emulated autopilot (sitl) over loopback TCP and UDP.

Identity (onboard computer, component 191), stream requests and their fallback, pose intake
interpolated against the emulator's flight truth, clock mapping (SYSTEM_TIME, TIMESYNC), STATUSTEXT
(chunks, rate bound), refusal of bad frames, link loss and recovery. The sim clock runs
``SPEEDUP`` times faster than the wall clock; every wait has a wall-clock time-out.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import tty

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from payload._mavlink2 import mavlink  # MAVLink 2 before pymavlink is imported
from payload.adapters.mavlink_link import (
    MavlinkLink,
    MavlinkLinkConfig,
    chunk_statustext,
    parse_url,
)
from payload.adapters.timesync import ClockMapper
from payload.maths.frames import quaternion_multiply
from payload.pose_buffer import PoseBuffer
from sitl.clock import SimClock
from sitl.commands import UNSUPPORTED
from sitl.flight import OrbitFlight
from sitl.gimbal import FixedPointing, Gimbal
from sitl.vehicle import Vehicle, VehicleConfig, wait_until

SPEEDUP = 4.0
WAIT_S = 8.0
ORBIT = dict(centre_xy_m=(1000.0, 700.0), radius_m=500.0, speed_mps=25.0, altitude_m=500.0)
GIMBAL_PITCH, GIMBAL_YAW_REL = -0.5, 0.7  # rad: looking down-forward-right, yaw against the heading
FAST = dict(heartbeat_timeout_s=0.6, reconnect_interval_s=0.1, command_timeout_s=0.3, stream_timeout_s=0.6)


class RecordingVehicle(Vehicle):
    """The emulated vehicle, also keeping (type, src system, src component, message) of what it got."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.received: list[tuple[str, int, int, object]] = []
        self._rec_lock = threading.Lock()

    def _handle(self, link, msg) -> None:
        with self._rec_lock:
            self.received.append((msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg))
        super()._handle(link, msg)

    def got(self, mtype: str) -> list[tuple[int, int, object]]:
        with self._rec_lock:
            return [(s, c, m) for t, s, c, m in self.received if t == mtype]


def make_vehicle(flavour: str = "ardupilot", clock: SimClock | None = None, **cfg) -> RecordingVehicle:
    cfg.setdefault("tcp_port", 0)
    cfg.setdefault("instance", 2)  # system id 3: not the link's provisional 1
    gimbal = Gimbal(FixedPointing(GIMBAL_PITCH, GIMBAL_YAW_REL), max_rate_rps=None)
    return RecordingVehicle(
        VehicleConfig(flavour=flavour, **cfg),
        OrbitFlight(**ORBIT),
        clock=clock or SimClock(speedup=SPEEDUP),
        gimbal=gimbal,
    )


def make_link(
    url: str, vehicle: Vehicle | None = None, mapper: ClockMapper | None = None, local_clock=None, **cfg
) -> MavlinkLink:
    o = VehicleConfig().origin if vehicle is None else vehicle.config.origin
    buf = PoseBuffer((o.lat_deg, o.lon_deg, o.alt_m))
    extra = {} if local_clock is None else {"local_clock": local_clock}
    return MavlinkLink(MavlinkLinkConfig(url=url, **(FAST | cfg)), buf, mapper, **extra)


def wait_for(pred, what: str, timeout_s: float = WAIT_S) -> None:
    assert wait_until(pred, timeout_s), f"timed out waiting for {what}"


def poll_until(link: MavlinkLink, pred, what: str, timeout_s: float = WAIT_S) -> None:
    """Drive a link in poll mode (no thread) until ``pred()``."""

    def step():
        link.poll()
        return pred()

    assert wait_until(step, timeout_s, poll_s=0.001), f"timed out waiting for {what}"


def sim_unix(v: Vehicle, t_sim: np.ndarray) -> np.ndarray:
    """Detection-clock (the vehicle's UNIX time, SYSTEM_TIME) times of sim times."""
    return v.clock.unix_at_boot_s + np.asarray(t_sim, dtype=float)


def pose_flowing(link: MavlinkLink, n: int = 30):
    def pred():
        c = link.counters
        return (
            link.state == "up" and min(c["position_samples"], c["attitude_samples"], c["gimbal_samples"]) >= n
        )

    return pred


def angle_between(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    d = quaternion_multiply(q0 * np.array([1.0, -1.0, -1.0, -1.0]), q1)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def _stream_times(buf: PoseBuffer) -> list[np.ndarray]:
    """A copy of the sample times (detection clock) of each stream a lookup needs (the buffer's own
    rings, read under its lock: the link's thread may be appending)."""
    names = ["position"] + ["attitude"] * buf.needs_attitude + ["gimbal"] * buf.needs_gimbal
    with buf._lock:  # noqa: SLF001 -- the test's oracle of the buffer's contents
        return [buf._rings[name].times().copy() for name in names]  # noqa: SLF001


def _far_from_samples(times: list[np.ndarray], t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """(n,) whether some stream has no sample within ``max_gap_s`` of ``t`` on one side (a gap)."""
    far = np.zeros(t.size, dtype=bool)
    for ts in times:
        i = np.searchsorted(ts, t)
        before = np.where(i > 0, t - ts[np.maximum(i - 1, 0)], np.inf)
        after = np.where(i < ts.size, ts[np.minimum(i, ts.size - 1)] - t, np.inf)
        far |= (before > max_gap_s) | (after > max_gap_s)
    return far


def check_against_truth(
    link: MavlinkLink, v: Vehicle, rng: np.random.Generator, n: int = 200, pos_tol_m: float = 0.1
) -> None:
    """Look the pose up at random sim times inside the buffered span and compare with the flight truth.

    On a loaded machine the emulator, a thread of this process running at ``SPEEDUP`` times the wall
    clock, may stall and skip due samples (its schedule restarts rather than bursting); a TIMESYNC
    mapping also moves with the round trips. A time with no sample near enough on one side is then
    refused as a gap, rightly. How much of the span has gaps depends on the machine's load, not on the
    link: the share of good lookups was asserted (>= 75 % of the newest 2 s) and failed about one run
    in 20 under load. So: each refusal is checked against the samples the buffer holds (a real gap), and
    each pose accepted against the truth."""
    buf = link.pose_buffer
    times = _stream_times(buf)
    t_hi = min(ts[-1] for ts in times) - v.clock.unix_at_boot_s - 0.05
    t_lo = max(max(ts[0] for ts in times) - v.clock.unix_at_boot_s + 0.05, t_hi - 2.0)  # the newest 2 s
    assert t_hi - t_lo > 1.0
    t_sim = rng.uniform(t_lo, t_hi, n)
    out = buf.lookup(sim_unix(v, t_sim))
    assert all(r == "" or r.endswith("_gap") for r in out.reasons), set(out.reasons)
    far = _far_from_samples(times, sim_unix(v, t_sim), buf.max_gap_s)
    assert not (far & out.ok).any() and far[~out.ok].all(), "a lookup refused or taken against the samples"
    assert out.ok.any(), "no pose at all in the buffered span"
    t_sim, n = t_sim[out.ok], int(out.ok.sum())
    out = link.pose_buffer.lookup(sim_unix(v, t_sim))
    truths = [v.truth(float(t)) for t in t_sim]
    pos = np.array([p.pos_enu for p in truths])
    assert np.abs(out.sensor_pos_enu - pos).max() < pos_tol_m
    q = np.array([p.quaternion_wxyz() for p in truths])
    assert angle_between(out.vehicle_q, q).max() < 2e-3
    heading = np.array([p.yaw_rad for p in truths]) + GIMBAL_YAW_REL
    boresight = np.column_stack(
        [
            math.cos(GIMBAL_PITCH) * np.sin(heading),
            math.cos(GIMBAL_PITCH) * np.cos(heading),
            np.full(n, math.sin(GIMBAL_PITCH)),
        ]
    )
    assert np.abs(out.rotation_sensor_to_enu[:, :, 0] - boresight).max() < 3e-3


# --- transports, identity, streams ---------------------------------------------------------------
@pytest.mark.parametrize("transport", ["tcp", "udpout", "udpin"])
def test_ardupilot_link_identifies_requests_streams_and_gets_pose(transport) -> None:
    rng = np.random.default_rng(30)
    if transport == "udpin":  # we listen; the vehicle sends to us (ArduPilot --serial1 udpclient)
        link = make_link("udpin:127.0.0.1:0")
        link.poll()
        v = make_vehicle(tcp_enabled=False, udpout=f"127.0.0.1:{link.local_port}")
    else:
        v = make_vehicle(tcp_enabled=transport == "tcp", udpin=None if transport == "tcp" else "127.0.0.1:0")
        link = None
    with v:
        if link is None:
            link = make_link(v.addresses[0], v)
        link.start()
        try:
            wait_for(pose_flowing(link), "pose samples")
            assert link.flavour == "ardupilot" and link.system_id == v.sysid
            wait_for(lambda: v.got("HEARTBEAT"), "our heartbeat at the vehicle")
            hbs = v.got("HEARTBEAT")
            assert all((s, c) == (v.sysid, 191) for s, c, _ in hbs[1:])  # the first may be provisional
            _, _, hb = hbs[-1]
            assert (hb.type, hb.autopilot) == (
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
            )
            status = link.stream_status()
            assert {k: s.state for k, s in status.items()} == dict.fromkeys(status, "accepted")
            assert all(s.arriving and not s.fallback_sent for s in status.values())
            assert [r for _, c, r in v.commands_log if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] == [
                0,
                0,
                0,
                0,
            ]
            assert link.counters["data_stream_requests"] == 0
            check_against_truth(link, v, rng)
        finally:
            link.stop()


def test_px4_link_over_udp_flavour_and_pose_in_poll_mode() -> None:
    rng = np.random.default_rng(31)
    # PX4 SITL's onboard link is UDP (14540 + i): the vehicle listens, we send to it
    with make_vehicle("px4", frame="multirotor", tcp_enabled=False, udpin="127.0.0.1:0") as v:
        assert v.addresses[0].startswith("udpout:")
        link = make_link(v.addresses[0], v)
        try:
            poll_until(link, pose_flowing(link), "pose samples")
            assert link.flavour == "px4" and link.autopilot_type == mavlink.MAV_TYPE_QUADROTOR
            assert link.counters["stream_requests_accepted"] == 4
            check_against_truth(link, v, rng)
        finally:
            link.close()


@pytest.mark.parametrize("autopilot_answer", ["refused", "silent"])
def test_fallback_to_request_data_stream(autopilot_answer) -> None:
    rng = np.random.default_rng(32)
    with make_vehicle() as v:
        if autopilot_answer == "refused":
            v.commands._table[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] = lambda link, req: (UNSUPPORTED, [])
        else:  # an autopilot that never answers SET_MESSAGE_INTERVAL
            orig = v._command
            v._command = lambda link, msg: (
                None if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL else orig(link, msg)
            )
        link = make_link(v.addresses[0], v, command_timeout_s=0.1).start()
        try:
            wait_for(pose_flowing(link), "pose samples after the fallback")
            wait_for(
                lambda: all(s.state not in ("pending", "sent") for s in link.stream_status().values()),
                "every request settled",
            )
            status = link.stream_status()
            want = "refused" if autopilot_answer == "refused" else "no_ack"
            assert {s.state for s in status.values()} == {want}
            assert all(s.arriving for s in status.values())
            # each group is asked for once; a message its group already brings needs no fallback of its own
            assert status["GLOBAL_POSITION_INT"].fallback_sent and status["ATTITUDE_QUATERNION"].fallback_sent
            assert (
                status["GIMBAL_DEVICE_ATTITUDE_STATUS"].fallback_sent or status["SYSTEM_TIME"].fallback_sent
            )
            assert link.counters["data_stream_requests"] >= 3  # POSITION, EXTRA1, EXTRA3
            assert v.got("REQUEST_DATA_STREAM")
            assert link.counters["attitude_samples"] > 0  # from ATTITUDE (EXTRA1): no quaternion stream
            if autopilot_answer == "silent":
                assert link.counters["stream_requests_sent"] >= 4 * 3  # every attempt made
            check_against_truth(link, v, rng)
        finally:
            link.stop()


def test_timesync_clock_mapping_against_the_vehicle() -> None:
    rng = np.random.default_rng(33)
    with make_vehicle() as v:
        mapper = ClockMapper(source="timesync", timesync_max_rtt_s=0.5)
        # our clock: the sim's UNIX time (TIMESYNC needs a companion clock at the autopilot's rate)
        link = make_link(
            v.addresses[0], v, mapper, lambda: v.clock.unix_usec() * 1e-6, timesync_interval_s=0.05
        )
        link.start()
        try:
            wait_for(lambda: pose_flowing(link)() and mapper.counters["timesync_samples"] >= 5, "TIMESYNC")
            assert abs(mapper.offset_s - v.clock.unix_at_boot_s) < 0.02  # rtt / 2 at the sim speed-up
            check_against_truth(link, v, rng, pos_tol_m=0.5)
        finally:
            link.stop()


# --- STATUSTEXT ----------------------------------------------------------------------------------
def test_statustext_chunks_arrive_whole() -> None:
    with make_vehicle() as v:
        link = make_link(v.addresses[0], v).start()
        try:
            wait_for(lambda: link.state == "up", "link up")
            texts = ["short alert", "L" * 120, "".join(chr(65 + i % 26) for i in range(100))]
            for i, text in enumerate(texts):
                assert link.send_statustext(text, severity=mavlink.MAV_SEVERITY_WARNING - i % 2)
            for text in texts:
                rec = v.statustexts.wait_for(lambda r, text=text: r.text == text, WAIT_S)
                assert rec is not None, f"{text[:20]!r} never arrived"
                assert rec.complete and (rec.src_system, rec.src_component) == (v.sysid, 191)
            recs = {r.text: r for r in v.statustexts.records()}
            assert recs["short alert"].id == 0 and recs["short alert"].chunks == 1
            assert recs["L" * 120].chunks == 3 and recs["L" * 120].id != 0
            assert recs[texts[2]].chunks == 3  # two full chunks and the empty terminator
            assert recs["short alert"].severity == mavlink.MAV_SEVERITY_WARNING
        finally:
            link.stop()


def test_statustext_rate_is_bounded_by_the_token_bucket() -> None:
    wall = [0.0]
    with make_vehicle() as v:
        o = v.config.origin
        link = MavlinkLink(
            MavlinkLinkConfig(
                url=v.addresses[0],
                statustext_rate_hz=4.0,
                statustext_burst=3,
                statustext_queue_len=12,
                heartbeat_timeout_s=100.0,
            ),
            PoseBuffer((o.lat_deg, o.lon_deg, o.alt_m)),
            wall=lambda: wall[0],
        )
        try:
            poll_until(link, lambda: link.state == "up", "link up")
            for i in range(12):
                assert link.send_statustext(f"alert {i}")
            assert not link.send_statustext("one too many")
            assert link.counters["statustext_dropped"] == 1
            sent = []
            for _ in range(10):  # 0.5 s steps of the (fake) wall clock: 2 frames per step after the burst
                link.poll()
                sent.append(link.counters["statustext_frames_sent"])
                wall[0] += 0.5
            assert sent[:6] == [3, 5, 7, 9, 11, 12]
            wait_for(lambda: len(v.statustexts.records()) == 12, "12 STATUSTEXTs at the vehicle")
            assert [r.text for r in v.statustexts.records()] == [f"alert {i}" for i in range(12)]
            # a three-chunk text waits until three tokens have built up
            for _ in range(3):  # empty the (full) bucket
                link.send_statustext("drain")
            link.poll()
            assert link.counters["statustext_frames_sent"] == 15
            link.send_statustext("x" * 120)
            link.poll()
            wall[0] += 0.5  # 2 tokens
            link.poll()
            assert link.counters["statustext_frames_sent"] == 15 and link.statustext_pending() == 1
            wall[0] += 0.25  # 3 tokens
            link.poll()
            assert link.counters["statustext_frames_sent"] == 18 and link.statustext_pending() == 0
            wait_for(lambda: v.statustexts.records()[-1].text == "x" * 120, "the chunked text at the vehicle")
        finally:
            link.close()


def test_chunking_and_statustext_arguments() -> None:
    assert chunk_statustext("a" * 50, 10) == ([b"a" * 50], False)
    chunks, cut = chunk_statustext("b" * 101, 10)
    assert [len(c) for c in chunks] == [50, 50, 1] and not cut
    chunks, cut = chunk_statustext("c" * 600, 4)
    assert [len(c) for c in chunks] == [50, 50, 50, 49] and cut
    assert chunk_statustext("température", 2)[0] == [b"temp?rature"]
    link = make_link("udpin:127.0.0.1:0")
    with pytest.raises(ValueError, match="severity"):
        link.send_statustext("x", severity=9)
    with pytest.raises(ValueError, match="text"):
        link.send_statustext("")


# --- bad input -----------------------------------------------------------------------------------
class FakeAutopilot:
    """A hand-driven autopilot: frames encoded by pymavlink, sent over UDP to the link's udpin port."""

    def __init__(self, port: int, sysid: int = 7):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)

    def frame(self, msg) -> bytes:
        return msg.pack(self.mav)

    def send(self, msg) -> None:
        self.sock.sendto(self.frame(msg), self.addr)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def close(self) -> None:
        self.sock.close()


def test_absurd_and_malformed_frames_are_refused_and_counted() -> None:
    unix0 = 1_700_000_000.0
    link = MavlinkLink(
        MavlinkLinkConfig(url="udpin:127.0.0.1:0", position_source="local", **FAST),
        PoseBuffer((51.0, -2.0, 100.0), mount="earth"),
    )
    link.poll()
    ap = FakeAutopilot(link.local_port)
    M = mavlink
    try:
        ap.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3))
        poll_until(link, lambda: link.state == "up", "link up")
        ap.send(M.MAVLink_system_time_message(int((unix0 + 10.0) * 1e6), 10_000))
        ap.send(M.MAVLink_local_position_ned_message(10_000, 1.0, 2.0, -3.0, 0, 0, 0))
        ap.send(M.MAVLink_local_position_ned_message(10_100, math.nan, 2.0, -3.0, 0, 0, 0))
        ap.send(M.MAVLink_local_position_ned_message(9_800, 1.0, 2.0, -3.0, 0, 0, 0))  # time backwards
        ap.send(M.MAVLink_attitude_quaternion_message(10_000, 2.0, 0.0, 0.0, 0.0, 0, 0, 0, [0.0] * 4))
        ap.send(M.MAVLink_attitude_quaternion_message(10_010, 1.0, 0.0, 0.0, 0.0, 0, 0, 0, [0.0] * 4))
        ap.send(
            M.MAVLink_gimbal_device_attitude_status_message(
                0, 0, 10_000, 32 | 64, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 1
            )
        )
        good = bytearray(ap.frame(M.MAVLink_local_position_ned_message(10_200, 1.0, 2.0, -3.0, 0, 0, 0)))
        good[-3] ^= 0xFF  # break the CRC
        ap.raw(bytes(good))
        ap.raw(np.random.default_rng(34).integers(0, 256, 300, dtype=np.uint8).tobytes())
        other = FakeAutopilot(link.local_port, sysid=99)
        other.send(M.MAVLink_local_position_ned_message(10_300, 1.0, 2.0, -3.0, 0, 0, 0))
        other.close()
        c = link.counters
        poll_until(link, lambda: c["frames_foreign"] >= 1 and c["frames_bad"] >= 1, "frames counted")
        assert c["position_samples"] == 1
        assert c["position_refused_not_finite"] == 1 and c["position_refused_time_backwards"] == 1
        assert c["attitude_refused_not_unit"] == 1 and c["attitude_samples"] == 1
        assert c["gimbal_refused_bad_flags"] == 1
        out = link.pose_buffer.lookup(unix0 + 10.0)  # the good sample, converted NED -> ENU
        np.testing.assert_allclose(out.vehicle_pos_enu[0], [2.0, 1.0, 3.0])
        # an autopilot reboot (boot time backwards) clears the pose and asks for streams again
        sent_before = c["stream_requests_sent"]
        ap.send(M.MAVLink_local_position_ned_message(500, 1.0, 2.0, -3.0, 0, 0, 0))
        poll_until(link, lambda: c["pose_cleared"] == 1, "reboot noticed")
        assert (
            link.pose_buffer.sample_counts()["position"] == 0 and link.clock_mapper.counters["reboots"] == 1
        )
        poll_until(link, lambda: c["stream_requests_sent"] > sent_before, "streams asked again")
    finally:
        ap.close()
        link.close()


def test_serial_link_over_a_pseudo_terminal() -> None:
    """A serial URL (/dev/ttyX:BAUD) through pyserial: a pty stands for the autopilot's UART."""
    master, slave = os.openpty()
    tty.setraw(master)
    os.set_blocking(master, False)
    link = MavlinkLink(
        MavlinkLinkConfig(url=f"{os.ttyname(slave)}:57600", **FAST),
        PoseBuffer((51.0, -2.0, 100.0), mount="earth"),
    )
    ap = mavlink.MAVLink(None, srcSystem=4, srcComponent=1)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    got: list = []

    def read_line() -> list:
        with contextlib.suppress(BlockingIOError):
            got.extend(m for m in parser.parse_buffer(os.read(master, 65536)) or [])
        return got

    try:
        link.poll()
        os.write(master, mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3).pack(ap))
        poll_until(link, lambda: link.state == "up", "link up over serial")
        assert link.system_id == 4 and link.flavour == "ardupilot"
        poll_until(link, lambda: any(m.get_type() == "COMMAND_LONG" for m in read_line()), "a stream request")
        cmd = next(m for m in got if m.get_type() == "COMMAND_LONG")
        assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (4, 191)
        assert cmd.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and (
            cmd.target_system,
            cmd.target_component,
        ) == (4, 1)
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for m in got)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(junk=st.lists(st.binary(max_size=300), max_size=6), cut=st.integers(min_value=1, max_value=60))
def test_random_and_truncated_bytes_never_break_the_intake(junk, cut) -> None:
    """The input path takes random bytes and truncated frames without raising, then still works."""
    link = MavlinkLink(
        MavlinkLinkConfig(url="udpin:127.0.0.1:0", system_id=5),
        PoseBuffer((51.0, -2.0, 100.0), mount="earth"),
        ClockMapper(source="boot"),
    )
    ap = mavlink.MAVLink(None, srcSystem=5, srcComponent=1)
    pos = mavlink.MAVLink_local_position_ned_message(1_000, 1.0, 2.0, -3.0, 0, 0, 0).pack(ap)
    for chunk in junk:
        link.feed(chunk)
    link.feed(pos[:cut])  # a frame cut short, then garbage
    link.feed(b"\x00" * 300)
    before = link.counters["position_samples"]
    good = mavlink.MAVLink_global_position_int_message(
        2_000, 513_506_000, -19_945_000, 150_000, 0, 0, 0, 0, 0
    )
    assert link.feed(good.pack(ap)) >= 1  # the parser has resynchronised
    assert link.counters["position_samples"] == before + 1


# --- link loss and recovery ----------------------------------------------------------------------
@pytest.mark.parametrize("transport", ["tcp", "udpout"])
def test_link_cut_then_a_new_vehicle_on_the_same_port(transport) -> None:
    rng = np.random.default_rng(35)
    kw = dict(tcp_enabled=True) if transport == "tcp" else dict(tcp_enabled=False, udpin="127.0.0.1:0")
    first = make_vehicle(**kw).start()
    port = first.tcp_port if transport == "tcp" else first.udpin_port
    url = first.addresses[0]
    link = make_link(url, first).start()
    try:
        wait_for(pose_flowing(link), "pose from the first vehicle")
        last_unix = first.clock.unix_usec() * 1e-6
        first.stop()
        wait_for(lambda: link.state != "up", "link loss noticed")
        assert link.counters["link_lost"] == 1
        out = link.pose_buffer.lookup(last_unix + 1.0)  # a detection a second after the cut
        assert out.reasons[0].endswith("_stale")
        assert link.pose_buffer.counters["lookups_refused_" + out.reasons[0]] == 1
        kw2 = (
            dict(tcp_port=port) if transport == "tcp" else dict(tcp_enabled=False, udpin=f"127.0.0.1:{port}")
        )
        second = make_vehicle(**kw2).start()  # a new boot: its clock starts again at 0
        try:
            # the new vehicle's clock is noticed: the old vehicle's pose is cleared, new pose comes
            wait_for(
                lambda: (
                    link.counters["link_up"] == 2
                    and link.counters["pose_cleared"] >= 1
                    and link.pose_buffer.sample_counts()["position"] > 20
                ),
                "pose from the second vehicle",
            )
            # seen as a reboot (boot time went back) or, when the new vehicle first spoke after its
            # clock had passed the old one's (udpout: it hears us at our next heartbeat), as a jump
            mc = link.clock_mapper.counters
            assert mc["reboots"] + mc["clock_jumps"] >= 1
            if transport == "tcp":
                assert link.counters["connects"] >= 2
            wait_for(pose_flowing(link, 20), "all pose streams again")
            check_against_truth(link, second, rng)
        finally:
            second.stop()
    finally:
        link.stop()
        first.stop()


# --- URLs and configuration ----------------------------------------------------------------------
def test_parse_url_forms() -> None:
    assert parse_url("tcp:127.0.0.1:5760") == ("tcp", "127.0.0.1:5760", None)
    assert parse_url("udpin:0.0.0.0:14550") == ("udpin", "0.0.0.0:14550", None)
    assert parse_url("udpin:127.0.0.1:0") == ("udpin", "127.0.0.1:0", None)
    assert parse_url("udpout:127.0.0.1:14540") == ("udpout", "127.0.0.1:14540", None)
    assert parse_url("udp:127.0.0.1:14550") == ("udpin", "127.0.0.1:14550", None)
    assert parse_url("/dev/ttyUSB0:57600") == ("serial", "/dev/ttyUSB0", 57600)
    assert parse_url("/dev/ttyAMA0,921600") == ("serial", "/dev/ttyAMA0", 921600)
    assert parse_url("serial:/dev/ttyS1") == ("serial", "/dev/ttyS1", None)


@pytest.mark.parametrize(
    "url", ["", "tcp:127.0.0.1", "tcp:127.0.0.1:0", "udpout:host:99999", "zenoh:x", "ws:1:2"]
)
def test_bad_urls_are_refused(url) -> None:
    with pytest.raises(ValueError, match="url="):
        parse_url(url)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"system_id": 0}, "system_id"),
        ({"component_id": 300}, "component_id"),
        ({"heartbeat_timeout_s": 0.0}, "heartbeat_timeout_s"),
        ({"command_attempts": 0}, "command_attempts"),
        ({"stream_rates_hz": {"NOT_A_MESSAGE": 1.0}}, "NOT_A_MESSAGE"),
        ({"stream_rates_hz": {"SYSTEM_TIME": -1.0}}, "SYSTEM_TIME"),
        ({"position_source": "gps"}, "position_source"),
        ({"timesync_interval_s": math.inf}, "timesync_interval_s"),
        ({"url": "bogus"}, "url"),
    ],
)
def test_bad_configuration_is_refused(kwargs, field) -> None:
    with pytest.raises(ValueError, match=field):
        MavlinkLinkConfig(**({"url": "udpin:127.0.0.1:0"} | kwargs))


def test_a_tcp_connect_nobody_answers_is_bounded_and_counted() -> None:
    """A listener whose accept queue is full drops the SYN: a blocking connect without a time-out waits
    for the kernel's SYN retries (about 2 minutes), and the payload's loop with it. The link's connect
    gives up after its time-out (here 0.3 s: ``heartbeat_timeout_s``) and counts a failure."""
    import time

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(0)  # room for one pending connection, never accepted
    filler = socket.create_connection(srv.getsockname(), timeout=1.0)
    link = make_link(f"tcp:127.0.0.1:{srv.getsockname()[1]}", heartbeat_timeout_s=0.3)
    try:
        t0 = time.monotonic()
        assert link.poll() == 0
        waited = time.monotonic() - t0
        assert link.counters["connect_failures"] == 1 and link.state == "disconnected"
        assert waited < 20.0, f"poll held for {waited:.1f} s by a TCP connect"  # a hang, not a speed
    finally:
        link.close()
        filler.close()
        srv.close()
