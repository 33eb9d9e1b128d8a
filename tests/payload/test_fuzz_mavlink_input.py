"""Hostile MAVLink input to the payload's link (issue 7), beyond tests/payload/test_mavlink_link.py
(which feeds random bytes, one truncated frame, and one NaN local position, one time step backwards,
one quaternion of norm 2 and one bad gimbal flag set).

Here, through :meth:`MavlinkLink.feed` (no socket): every message the link reads (GLOBAL_POSITION_INT,
LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE, GIMBAL_DEVICE_ATTITUDE_STATUS, SYSTEM_TIME, TIMESYNC,
COMMAND_ACK, HEARTBEAT), well-formed but with absurd values in any field (NaN, infinities, float32
extremes, int32 extremes, non-unit, zero and NaN quaternions, both gimbal yaw frames), times running
backwards, repeated or wrapping, frames from other systems and components, cut short, with a broken CRC,
and random bytes between them. Never a raise; every pose message is either a sample or counted under
one reason; the pose buffer holds only finite samples, unit quaternions and increasing times; a good
frame afterwards is still taken. Hypothesis runs derandomised.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from payload._mavlink2 import mavlink  # MAVLink 2 before pymavlink is imported
from payload.adapters.mavlink_link import MavlinkLink, MavlinkLinkConfig
from payload.adapters.timesync import ClockMapper
from payload.pose_buffer import PoseBuffer

M = mavlink
FUZZ = dict(derandomize=True, database=None, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SYSID = 5
ORIGIN = (51.0, -2.0, 100.0)
STREAMS = ("position", "attitude", "gimbal")
POSE_TYPES = {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE",
              "GIMBAL_DEVICE_ATTITUDE_STATUS"}
F32_MAX = float(np.finfo(np.float32).max)

F32 = st.one_of(
    st.floats(width=32, allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 0.0, -0.0, 1e-45]),
)
SMALL = st.floats(-500.0, 500.0, width=32)


@st.composite
def quaternions(draw):
    kind = draw(st.sampled_from(["unit", "unit", "near", "zero", "scaled", "nan", "inf", "any"]))
    if kind == "any":
        return [draw(F32) for _ in range(4)]
    v = np.array([draw(st.floats(-1, 1, width=32)) for _ in range(4)])
    q = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-3 else np.array([1.0, 0.0, 0.0, 0.0])
    if kind == "near":
        q = q * draw(st.floats(0.995, 1.005))
    elif kind == "zero":
        q = np.zeros(4)
    elif kind == "scaled":
        q = q * draw(st.sampled_from([0.0001, 0.5, 0.98, 1.02, 2.0, 1e20]))
    elif kind in ("nan", "inf"):
        q[draw(st.integers(0, 3))] = math.nan if kind == "nan" else -math.inf
    return [float(x) for x in q]


INT32 = st.one_of(st.integers(-(2**31), 2**31 - 1), st.sampled_from([-(2**31), 2**31 - 1, 0, 900_000_001]))


@st.composite
def pose_message(draw, t_ms: int):
    kind = draw(st.sampled_from(sorted(POSE_TYPES)))
    if kind == "GLOBAL_POSITION_INT":
        near = draw(st.booleans())
        lat = int(ORIGIN[0] * 1e7) + draw(st.integers(-10_000, 10_000)) if near else draw(INT32)
        lon = int(ORIGIN[1] * 1e7) + draw(st.integers(-10_000, 10_000)) if near else draw(INT32)
        alt = draw(st.integers(-1_000_000, 1_000_000) if near else INT32)
        return M.MAVLink_global_position_int_message(t_ms, lat, lon, alt, 0, 0, 0, 0, 0)
    if kind == "LOCAL_POSITION_NED":
        x, y, z = (draw(st.one_of(SMALL, F32)) for _ in range(3))
        return M.MAVLink_local_position_ned_message(t_ms, x, y, z, draw(F32), draw(F32), draw(F32))
    if kind == "ATTITUDE_QUATERNION":
        q = draw(quaternions())
        return M.MAVLink_attitude_quaternion_message(t_ms, *q, draw(F32), draw(F32), draw(F32), [0.0] * 4)
    if kind == "ATTITUDE":
        roll, pitch, yaw = (draw(st.one_of(st.floats(-4, 4, width=32), F32)) for _ in range(3))
        return M.MAVLink_attitude_message(t_ms, roll, pitch, yaw, draw(F32), draw(F32), draw(F32))
    flags = draw(st.one_of(st.sampled_from([0, 4, 32 | 4, 64 | 4, 32 | 64, 0xFFFF]), st.integers(0, 0xFFFF)))
    return M.MAVLink_gimbal_device_attitude_status_message(
        0, 0, t_ms, flags, draw(quaternions()), draw(F32), draw(F32), draw(F32), 0, 0, 0,
        draw(st.sampled_from([0, 1, 255])))


@st.composite
def other_message(draw, t_ms: int):
    kind = draw(st.sampled_from(["SYSTEM_TIME", "TIMESYNC", "COMMAND_ACK", "HEARTBEAT"]))
    if kind == "SYSTEM_TIME":
        usec = draw(st.one_of(st.integers(0, 2**64 - 1), st.sampled_from([0, 1, 1_700_000_000_000_000])))
        return M.MAVLink_system_time_message(usec, t_ms)
    if kind == "TIMESYNC":
        return M.MAVLink_timesync_message(draw(st.one_of(st.just(0), st.integers(-(2**63), 2**63 - 1))),
                                          draw(st.integers(-(2**63), 2**63 - 1)))
    if kind == "COMMAND_ACK":
        command, result = draw(st.sampled_from([511, 512, 0, 65535])), draw(st.integers(0, 255))
        target = draw(st.sampled_from([0, SYSID, 9])), draw(st.integers(0, 255))
        return M.MAVLink_command_ack_message(command, result, 0, 0, *target)
    return M.MAVLink_heartbeat_message(draw(st.integers(0, 255)), draw(st.sampled_from([3, 12, 0, 8, 255])),
                                       draw(st.integers(0, 255)), 0, draw(st.integers(0, 255)), 3)


@st.composite
def times(draw, n: int):
    """n time_boot_ms stamps: mostly forward, sometimes backwards (a little: reordering; a lot: a
    reboot), repeated, or across the uint32 wrap."""
    t = draw(st.sampled_from([10_000, 2**32 - 3_000]))
    out = []
    for _ in range(n):
        step = draw(st.one_of(st.integers(1, 200), st.integers(1, 200), st.sampled_from([0, -1, -150, -900]),
                              st.integers(-2**31, 2**31)))
        t = (t + step) % 2**32
        out.append(t)
    return out


def _new_link(source: str, position_source: str) -> MavlinkLink:
    return MavlinkLink(
        MavlinkLinkConfig(url="udpin:127.0.0.1:0", system_id=SYSID, position_source=position_source),
        PoseBuffer(ORIGIN, mount="gimbal"),
        ClockMapper(source=source),
    )


def _check_buffer(link: MavlinkLink) -> None:
    """Only finite samples, unit quaternions, strictly increasing times in the pose buffer."""
    buf = link.pose_buffer
    with buf._lock:  # noqa: SLF001 -- the test's oracle of the buffer's contents
        rings = {name: (buf._rings[name].times().copy(), buf._rings[name].values().copy())  # noqa: SLF001
                 for name in STREAMS}
    for name, (t, v) in rings.items():
        assert np.isfinite(t).all() and np.isfinite(v).all(), name
        assert (np.diff(t) > 0).all(), name
        if name != "position":
            np.testing.assert_allclose(np.linalg.norm(v[:, :4], axis=1), 1.0, atol=1e-9)
        else:
            assert (np.linalg.norm(v, axis=1) <= buf.max_distance_m).all()


def _accounted(link: MavlinkLink) -> int:
    """Pose messages the link has accounted for: unmapped, bad time, samples, refused by reason."""
    c = link.counters
    n = c["pose_unmapped"] + c["pose_refused_bad_time"]
    for name in STREAMS:
        n += c[f"{name}_samples"] + sum(v for k, v in c.items() if k.startswith(f"{name}_refused_"))
    return n


@st.composite
def hostile_stream(draw):
    n = draw(st.integers(1, 25))
    ts = draw(times(n))
    items = []
    for t in ts:
        what = draw(st.sampled_from(["pose", "pose", "pose", "other", "foreign", "cut", "crc", "junk"]))
        if what == "pose":
            items.append(("pose", draw(pose_message(t))))
        elif what == "other":
            items.append(("other", draw(other_message(t))))
        elif what == "foreign":
            sys_comp = draw(st.sampled_from([(9, 1), (SYSID, 190), (SYSID, 0), (255, 190)]))
            items.append(("foreign", sys_comp, draw(pose_message(t))))
        elif what in ("cut", "crc"):
            items.append((what, draw(pose_message(t)), draw(st.integers(1, 60))))
        else:
            items.append(("junk", draw(st.binary(max_size=120))))
    return items


@settings(max_examples=120, **FUZZ)
@given(hostile_stream(), st.sampled_from(["boot", "system_time", "timesync"]),
       st.sampled_from(["global", "local"]))
def test_absurd_valid_frames_and_junk_never_raise_and_every_pose_message_is_counted(items, source, pos_src):
    link = _new_link(source, pos_src)
    ours = M.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    flush = b"\x00" * 300  # longer than any frame: a cut frame or junk cannot swallow the next frame
    expected = 0
    try:
        for item in items:
            kind = item[0]
            if kind in ("pose", "other"):
                msg = item[1]
                t = msg.get_type()
                # ATTITUDE is not read while ATTITUDE_QUATERNION is the attitude source (until the
                # streams restart: a link up, an autopilot clock change)
                aq_source = link._aq_seen  # noqa: SLF001 -- the test's oracle of that rule
                assert link.feed(msg.pack(ours)) == 1
                ignored = ((t == "GLOBAL_POSITION_INT" and pos_src != "global")
                           or (t == "LOCAL_POSITION_NED" and pos_src != "local")
                           or (t == "ATTITUDE" and aq_source))
                expected += t in POSE_TYPES and not ignored
            elif kind == "foreign":
                (sysid, comp), msg = item[1], item[2]
                before = link.counters["frames_foreign"]
                link.feed(msg.pack(M.MAVLink(None, srcSystem=sysid, srcComponent=comp)))
                assert link.counters["frames_foreign"] == before + 1
            elif kind == "cut":
                frame = item[1].pack(ours)
                link.feed(frame[: min(item[2], len(frame) - 1)])  # short of its end
                link.feed(flush)
            elif kind == "crc":
                frame = bytearray(item[1].pack(ours))
                frame[-1 - item[2] % 2] ^= 0xFF
                link.feed(bytes(frame))
                link.feed(flush)
            else:
                link.feed(item[1])
                link.feed(flush)
            assert _accounted(link) == expected, (item, dict(link.counters))
        _check_buffer(link)
        # the parser is in step after everything: one more frame of ours is read and accounted for
        before = _accounted(link)
        assert link.feed(M.MAVLink_attitude_quaternion_message(1_000, 1.0, 0, 0, 0, 0, 0, 0, [0.0] * 4)
                         .pack(ours)) == 1
        assert _accounted(link) == before + 1
    finally:
        link.close()


def _fed(link: MavlinkLink, *msgs) -> None:
    ours = M.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    for m in msgs:
        assert link.feed(m.pack(ours)) == 1


@settings(max_examples=60, **FUZZ)
@given(st.integers(0, 2), st.sampled_from([math.nan, math.inf, -math.inf]), st.integers(1, 999))
def test_a_non_finite_local_position_is_refused_as_not_finite(axis, value, dt_ms):
    link = _new_link("boot", "local")
    xyz = [1.0, 2.0, -3.0]
    bad = list(xyz)
    bad[axis] = value
    _fed(link, M.MAVLink_local_position_ned_message(10_000, *xyz, 0, 0, 0),
         M.MAVLink_local_position_ned_message(10_000 + dt_ms, *bad, 0, 0, 0))
    c = link.counters
    assert c["position_samples"] == 1 and c["position_refused_not_finite"] == 1
    link.close()


@settings(max_examples=60, **FUZZ)
@given(quaternions(), st.sampled_from(["ATTITUDE_QUATERNION", "GIMBAL_DEVICE_ATTITUDE_STATUS"]))
def test_a_quaternion_is_taken_only_when_finite_and_of_unit_norm(q, kind):
    link = _new_link("boot", "local")
    if kind == "ATTITUDE_QUATERNION":
        msg = M.MAVLink_attitude_quaternion_message(10_000, *q, 0, 0, 0, [0.0] * 4)
        stream = "attitude"
    else:
        msg = M.MAVLink_gimbal_device_attitude_status_message(0, 0, 10_000, 4 | 32, q, 0, 0, 0, 0, 0, 0, 1)
        stream = "gimbal"
    _fed(link, msg)
    q32 = np.array(q, dtype=np.float32).astype(float)  # as the frame carried it
    c = link.counters
    if not np.isfinite(q32).all():
        assert c[f"{stream}_refused_not_finite"] == 1
    elif abs(np.linalg.norm(q32) - 1.0) > 1e-2:
        assert c[f"{stream}_refused_not_unit"] == 1
    else:
        assert c[f"{stream}_samples"] == 1
    _check_buffer(link)
    link.close()


@pytest.mark.parametrize(("msg", "counter"), [
    (M.MAVLink_global_position_int_message(10_100, 900_000_001, 0, 0, 0, 0, 0, 0, 0), "out_of_range"),
    (M.MAVLink_global_position_int_message(10_100, 0, -1_800_000_001, 0, 0, 0, 0, 0, 0), "out_of_range"),
    (M.MAVLink_global_position_int_message(10_100, 0, 0, 0, 0, 0, 0, 0, 0), "no_fix"),
    (M.MAVLink_global_position_int_message(10_100, -(2**31), 2**31 - 1, 0, 0, 0, 0, 0, 0), "out_of_range"),
    (M.MAVLink_global_position_int_message(10_100, 513_500_000, -20_000_000, 2**31 - 1, 0, 0, 0, 0, 0),
     "far_from_origin"),
    (M.MAVLink_global_position_int_message(10_000, 510_000_100, -20_000_000, 100_000, 0, 0, 0, 0, 0),
     "duplicate_time"),
    (M.MAVLink_global_position_int_message(9_500, 510_000_100, -20_000_000, 100_000, 0, 0, 0, 0, 0),
     "time_backwards"),
])
def test_absurd_global_positions_are_refused_by_reason(msg, counter):
    link = _new_link("boot", "global")
    first = M.MAVLink_global_position_int_message(10_000, 510_000_000, -20_000_000, 100_000, 0, 0, 0, 0, 0)
    _fed(link, first, msg)
    c = link.counters
    assert c["position_samples"] == 1 and c[f"position_refused_{counter}"] == 1, dict(c)
    link.close()


@pytest.mark.parametrize("angles", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)])
def test_non_finite_euler_angles_are_refused(angles):
    link = _new_link("boot", "local")
    _fed(link, M.MAVLink_attitude_message(10_000, 0.1, 0.2, 0.3, 0, 0, 0),
         M.MAVLink_attitude_message(10_100, *angles, 0, 0, 0),
         M.MAVLink_attitude_message(10_200, F32_MAX, -F32_MAX, 1e30, 0, 0, 0))  # finite: a rotation
    c = link.counters
    assert c["attitude_refused_not_finite"] == 1 and c["attitude_samples"] == 2
    _check_buffer(link)
    link.close()


def test_time_running_backwards_repeating_and_rebooting_on_every_stream():
    link = _new_link("boot", "local")
    q = [1.0, 0.0, 0.0, 0.0]
    for t in (10_000, 10_100, 10_100, 9_900):  # forward, repeated, backwards within the reboot tolerance
        _fed(link, M.MAVLink_local_position_ned_message(t, 1.0, 2.0, -3.0, 0, 0, 0),
             M.MAVLink_attitude_quaternion_message(t, *q, 0, 0, 0, [0.0] * 4),
             M.MAVLink_gimbal_device_attitude_status_message(0, 0, t, 4 | 32, q, 0, 0, 0, 0, 0, 0, 1))
    c = link.counters
    for s in STREAMS:
        got = c[f"{s}_samples"], c[f"{s}_refused_duplicate_time"], c[f"{s}_refused_time_backwards"]
        assert got == (2, 1, 1), s
    _fed(link, M.MAVLink_local_position_ned_message(3_000, 1.0, 2.0, -3.0, 0, 0, 0))  # 7 s back: a reboot
    assert c["pose_cleared"] == 1 and link.pose_buffer.sample_counts() == {"position": 1, "attitude": 0,
                                                                            "gimbal": 0}
    _check_buffer(link)
    link.close()


def test_clock_messages_with_absurd_values_are_refused_and_counted():
    link = _new_link("system_time", "local")
    _fed(link, M.MAVLink_system_time_message(0, 10_000), M.MAVLink_system_time_message(1, 10_100),
         M.MAVLink_local_position_ned_message(10_200, 1.0, 2.0, -3.0, 0, 0, 0))
    c = link.counters
    assert c["system_time_refused_no_unix_time"] == 1 and c["system_time_refused_unix_time_implausible"] == 1
    assert c["pose_unmapped"] == 1 and c["position_samples"] == 0  # no clock yet: nothing mapped
    _fed(link, M.MAVLink_system_time_message(1_700_000_000_000_000, 10_300),
         M.MAVLink_system_time_message(2**64 - 1, 10_400),  # the year 586,000: an outlier, not a new clock
         M.MAVLink_local_position_ned_message(10_500, 1.0, 2.0, -3.0, 0, 0, 0))
    assert c["system_time_refused_offset_outlier"] == 1 and c["position_samples"] == 1
    link.close()


def test_a_timesync_request_fed_without_a_connection_is_not_answered_and_does_not_raise():
    """An autopilot's TIMESYNC request (tc1 = 0) in fed bytes (a replay: no connection to answer on)
    raised AttributeError out of feed() before issue 7's fuzzing."""
    link = _new_link("timesync", "local")
    _fed(link, M.MAVLink_timesync_message(0, 123_456_789), M.MAVLink_timesync_message(5, 42))
    assert link.counters["frames_received"] == 2
    link.close()
