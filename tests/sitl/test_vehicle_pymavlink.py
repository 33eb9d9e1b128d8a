"""The emulated vehicle seen by pymavlink over TCP and UDP: identity, streams and their rates,
SET_MESSAGE_INTERVAL, parameters, REQUEST_MESSAGE, STATUSTEXT, DO_SET_ROI_LOCATION, bad input.

Rates are measured on the sim clock (message timestamps, or the vehicle's clock at receipt for
messages without one) with the clock running several times faster than the wall clock.
"""

from __future__ import annotations

import json
import math
import socket
import struct

import sitl._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink is imported

# isort: split
import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil

from payload.maths.frames import sensor_rotation_to_enu
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.gimbal import Gimbal
from sitl.vehicle import Vehicle, VehicleConfig

M = mavutil.mavlink
GCS_SYSID, GCS_COMPID = 255, 190
SPEEDUP = 8.0
WAIT_S = 5.0  # wall-clock time-out of any single wait
ORBIT = dict(centre_xy_m=(1000.0, 700.0), radius_m=500.0, speed_mps=25.0, altitude_m=500.0)
TIMESTAMPED = {"time_boot_ms": 1e-3, "time_usec": 1e-6}


def make_vehicle(gimbal: Gimbal | None = None, **cfg) -> Vehicle:
    cfg.setdefault("tcp_port", 0)
    return Vehicle(VehicleConfig(**cfg), OrbitFlight(**ORBIT), clock=SimClock(speedup=SPEEDUP), gimbal=gimbal)


def connect(url: str):
    return mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                      autoreconnect=False)


@pytest.fixture
def ardupilot():
    with make_vehicle(flavour="ardupilot") as v:
        conn = connect(v.addresses[0])
        yield v, conn
        conn.close()


@pytest.fixture
def px4():
    with make_vehicle(flavour="px4", frame="multirotor") as v:
        conn = connect(v.addresses[0])
        yield v, conn
        conn.close()


def wait_msg(conn, types, cond=lambda m: True, timeout_s: float = WAIT_S):
    """First message of ``types`` satisfying ``cond`` (fails the test after ``timeout_s`` wall seconds)."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    pytest.fail(f"no {types} within {timeout_s} s")


def collect(conn, vehicle: Vehicle, sim_s: float) -> list[tuple[float, object]]:
    """Every message received during ``sim_s`` sim seconds, with the sim time of its receipt."""
    out = []
    t_end = vehicle.clock.now_s() + sim_s
    while vehicle.clock.now_s() < t_end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append((vehicle.clock.now_s(), m))
    return out


def emission_time(t_recv: float, m) -> float:
    for field, scale in TIMESTAMPED.items():
        if hasattr(m, field):
            return getattr(m, field) * scale
    return t_recv


def rates_hz(msgs, after_s: float = -1.0) -> dict[str, float]:
    """Mean rate of each message type: (n - 1) / (last - first) over emission times after ``after_s``."""
    times: dict[str, list[float]] = {}
    for t_recv, m in msgs:
        t = emission_time(t_recv, m)
        if t > after_s:
            times.setdefault(m.get_type(), []).append(t)
    return {k: (len(v) - 1) / (v[-1] - v[0]) for k, v in times.items() if len(v) >= 3 and v[-1] > v[0]}


def command(conn, vehicle: Vehicle, cmd: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(vehicle.sysid, 1, cmd, 0, *p)
    return wait_msg(conn, "COMMAND_ACK", lambda a: a.command == cmd)


def set_interval(conn, vehicle: Vehicle, name: str, hz: float):
    msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
    return command(conn, vehicle, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz if hz > 0 else -1)


# --- identity ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("flavour", "frame", "mav_type", "autopilot", "custom_mode"),
    [("ardupilot", "fixed_wing", M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 15),
     ("ardupilot", "multirotor", M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 4),
     ("px4", "fixed_wing", M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, (4 << 16) | (3 << 24))],
)
def test_heartbeat_identity_per_flavour(flavour, frame, mav_type, autopilot, custom_mode):
    with make_vehicle(flavour=flavour, frame=frame, instance=3) as v:
        conn = connect(v.addresses[0])
        hb = wait_msg(conn, "HEARTBEAT")
        conn.close()
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (4, 1)  # sysid 1 + instance, MAV_COMP_ID_AUTOPILOT1
    assert hb.get_msgbuf()[0] == 0xFD  # a MAVLink 2 frame
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mav_type, autopilot, custom_mode)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == M.MAV_STATE_ACTIVE


def test_instance_numbering_follows_ardupilot_sitl():
    cfg = VehicleConfig(instance=2)
    assert (cfg.tcp_listen_port, cfg.system_id) == (5780, 3)
    assert VehicleConfig(instance=2, tcp_base_port=15760).tcp_listen_port == 15780


# --- streams -------------------------------------------------------------------------------------
def test_ardupilot_streams_off_until_request_data_stream(ardupilot):
    v, conn = ardupilot
    quiet = collect(conn, v, 12.0)
    assert {m.get_type() for _, m in quiet} <= {"HEARTBEAT", "TIMESYNC"}
    assert sum(m.get_type() == "HEARTBEAT" for _, m in quiet) >= 10
    assert any(m.get_type() == "TIMESYNC" and m.tc1 == 0 for _, m in quiet)  # ArduPilot's 10 s request
    conn.mav.request_data_stream_send(v.sysid, 1, M.MAV_DATA_STREAM_ALL, 4, 1)
    streaming = collect(conn, v, 3.0)
    assert {"SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD",
            "SYSTEM_TIME", "GIMBAL_DEVICE_ATTITUDE_STATUS"} <= {m.get_type() for _, m in streaming}
    assert not any(m.get_type() == "MOUNT_STATUS" for _, m in streaming)  # ArduPilot does not send it
    # the request set the channel's SR0_ parameters, as on ArduPilot
    assert v.params.get("SR0_POSITION").value == 4 and v.params.get("SR1_POSITION").value == 0


def test_ardupilot_every_stream_at_its_configured_rate(ardupilot):
    v, conn = ardupilot
    conn.mav.request_data_stream_send(v.sysid, 1, M.MAV_DATA_STREAM_ALL, 4, 1)
    conn.mav.request_data_stream_send(v.sysid, 1, M.MAV_DATA_STREAM_EXTRA1, 10, 1)  # ATTITUDE group
    assert set_interval(conn, v, "ATTITUDE_QUATERNION", 20.0).result == M.MAV_RESULT_ACCEPTED
    assert set_interval(conn, v, "HOME_POSITION", 1.0).result == M.MAV_RESULT_ACCEPTED
    t_set = v.clock.now_s()
    rates = rates_hz(collect(conn, v, 20.0), after_s=t_set)
    expected = {"HEARTBEAT": 1.0, "SYS_STATUS": 4.0, "GPS_RAW_INT": 4.0, "GLOBAL_POSITION_INT": 4.0,
                "LOCAL_POSITION_NED": 4.0, "ATTITUDE": 10.0, "ATTITUDE_QUATERNION": 20.0,
                "HOME_POSITION": 1.0, "SYSTEM_TIME": 4.0, "VFR_HUD": 4.0,
                "GIMBAL_DEVICE_ATTITUDE_STATUS": 4.0}
    for name, hz in expected.items():
        assert rates.get(name) == pytest.approx(hz, rel=0.1), f"{name}: {rates.get(name)} Hz, want {hz}"


def test_px4_streams_its_default_set_unasked(px4):
    v, conn = px4
    wait_msg(conn, "HEARTBEAT")
    t0 = v.clock.now_s()
    rates = rates_hz(collect(conn, v, 16.0), after_s=t0)
    for name, hz in v.flavour.default_rates_hz.items():
        assert rates.get(name) == pytest.approx(hz, rel=0.1), f"{name}: {rates.get(name)} Hz, want {hz}"
    assert rates["HEARTBEAT"] == pytest.approx(1.0, rel=0.1)


def test_set_message_interval_changes_the_rate_and_is_acked(px4):
    v, conn = px4
    ack = set_interval(conn, v, "GLOBAL_POSITION_INT", 12.5)
    assert (ack.result, ack.target_system, ack.target_component) == (M.MAV_RESULT_ACCEPTED, GCS_SYSID,
                                                                      GCS_COMPID)
    t_set = v.clock.now_s()
    assert rates_hz(collect(conn, v, 8.0), t_set)["GLOBAL_POSITION_INT"] == pytest.approx(12.5, rel=0.1)
    # GET_MESSAGE_INTERVAL reports it, -1 disables it, 0 restores the default
    conn.mav.command_long_send(v.sysid, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                               M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0, 0, 0, 0, 0, 0)
    assert wait_msg(conn, "MESSAGE_INTERVAL").interval_us == 80000
    assert set_interval(conn, v, "GLOBAL_POSITION_INT", 0).result == M.MAV_RESULT_ACCEPTED
    after_off = collect(conn, v, 3.0)  # TCP is ordered: nothing sent after the ACK may arrive
    assert not any(m.get_type() == "GLOBAL_POSITION_INT" for _, m in after_off)
    assert any(m.get_type() == "ATTITUDE" for _, m in after_off)
    ack = command(conn, v, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    t_set = v.clock.now_s()
    assert rates_hz(collect(conn, v, 6.0), t_set)["GLOBAL_POSITION_INT"] == pytest.approx(5.0, rel=0.1)
    # a message the vehicle cannot send is refused
    assert command(conn, v, M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100000).result == M.MAV_RESULT_FAILED


# --- values --------------------------------------------------------------------------------------
def test_reported_values_match_the_flight_truth(px4):
    v, conn = px4
    o = v.config.origin
    gpi = wait_msg(conn, "GLOBAL_POSITION_INT")
    pose = v.truth(gpi.time_boot_ms / 1000.0)
    e, n, u = pymap3d.geodetic2enu(gpi.lat / 1e7, gpi.lon / 1e7, gpi.alt / 1e3, o.lat_deg, o.lon_deg, o.alt_m)
    np.testing.assert_allclose([e, n, u], pose.pos_enu, atol=0.02)  # 1e-7 deg is ~1 cm
    assert gpi.relative_alt / 1e3 == pytest.approx(gpi.alt / 1e3 - o.alt_m, abs=1e-3)  # home at the origin
    vel_ned_cm = np.array([pose.vel_enu[1], pose.vel_enu[0], -pose.vel_enu[2]]) * 100
    np.testing.assert_allclose([gpi.vx, gpi.vy, gpi.vz], vel_ned_cm, atol=0.51)
    assert gpi.hdg == pytest.approx(math.degrees(pose.yaw_rad) * 100, abs=0.51)
    att = wait_msg(conn, "ATTITUDE")
    pose = v.truth(att.time_boot_ms / 1000.0)
    assert (att.roll, att.pitch) == pytest.approx((pose.roll_rad, pose.pitch_rad), abs=1e-6)
    assert math.cos(att.yaw - pose.yaw_rad) == pytest.approx(1.0, abs=1e-9)
    assert att.yawspeed == pytest.approx(pose.body_rates_rps()[2], abs=1e-6)
    aq = wait_msg(conn, "ATTITUDE_QUATERNION")
    q_true = v.truth(aq.time_boot_ms / 1000.0).quaternion_wxyz()
    assert abs(np.dot([aq.q1, aq.q2, aq.q3, aq.q4], q_true)) == pytest.approx(1.0, abs=1e-6)
    lpn = wait_msg(conn, "LOCAL_POSITION_NED")
    p = v.truth(lpn.time_boot_ms / 1000.0).pos_enu
    np.testing.assert_allclose([lpn.x, lpn.y, lpn.z], [p[1], p[0], -p[2]], atol=1e-3)
    st = wait_msg(conn, "SYSTEM_TIME")
    assert st.time_unix_usec == v.clock.unix_usec(st.time_boot_ms / 1000.0)
    gps = wait_msg(conn, "GPS_RAW_INT")
    assert gps.fix_type == M.GPS_FIX_TYPE_3D_FIX and gps.vel == pytest.approx(2500, abs=1)


def test_timesync_is_answered_from_the_sim_clock(ardupilot):
    v, conn = ardupilot
    conn.mav.timesync_send(0, 123456789)
    reply = wait_msg(conn, "TIMESYNC", lambda m: m.ts1 == 123456789)
    assert reply.tc1 / 1e9 == pytest.approx(v.clock.now_s(), abs=2.0)
    assert reply.tc1 > 0


# --- parameters ----------------------------------------------------------------------------------
def test_param_request_list_returns_the_whole_set(ardupilot):
    v, conn = ardupilot
    conn.mav.param_request_list_send(v.sysid, 1)
    first = wait_msg(conn, "PARAM_VALUE")
    got = {first.param_index: first}
    while len(got) < first.param_count:
        m = wait_msg(conn, "PARAM_VALUE")
        got[m.param_index] = m
    names = {m.param_id: m for m in got.values()}
    assert len(names) == first.param_count == len(v.params)
    assert names["SYSID_THISMAV"].param_value == v.sysid and names["MNT1_TYPE"].param_value == 1
    assert {"SR0_POSITION", "SR0_EXTRA1", "SR0_EXTRA3", "SR1_EXT_STAT"} <= set(names)
    # read by name and by index
    conn.mav.param_request_read_send(v.sysid, 1, b"MNT1_PITCH_MIN", -1)
    assert wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == "MNT1_PITCH_MIN").param_value == -90
    conn.mav.param_request_read_send(v.sysid, 1, b"", 1)
    assert wait_msg(conn, "PARAM_VALUE", lambda m: m.param_index == 1).param_id == "SYSID_THISMAV"


def test_param_set_of_a_stream_rate_starts_that_stream(ardupilot):
    v, conn = ardupilot
    conn.mav.param_set_send(v.sysid, 1, b"SR0_EXTRA1", 5.0, M.MAV_PARAM_TYPE_INT16)
    echo = wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == "SR0_EXTRA1")
    assert echo.param_value == 5.0
    t_set = v.clock.now_s()
    assert rates_hz(collect(conn, v, 6.0), t_set)["ATTITUDE"] == pytest.approx(5.0, rel=0.1)


def test_px4_params_are_bytewise_encoded(px4):
    v, conn = px4
    conn.mav.param_request_read_send(v.sysid, 1, b"MAV_SYS_ID", -1)
    m = wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == "MAV_SYS_ID")
    assert m.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == v.sysid
    conn.mav.param_request_read_send(v.sysid, 1, b"NAV_LOITER_RAD", -1)
    assert wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == "NAV_LOITER_RAD").param_value == 500.0


# --- requests and commands -----------------------------------------------------------------------
def test_request_message_autopilot_version_and_gimbal_information(ardupilot):
    v, conn = ardupilot
    ack = command(conn, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    av = wait_msg(conn, "AUTOPILOT_VERSION")
    for cap in ("MAVLINK2", "MISSION_INT", "COMMAND_INT", "PARAM_FLOAT", "SET_ATTITUDE_TARGET",
                "PARAM_ENCODE_C_CAST"):
        assert av.capabilities & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap
    assert av.flight_sw_version >> 24 == 4
    ack = command(conn, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    gmi = wait_msg(conn, "GIMBAL_MANAGER_INFORMATION")
    assert gmi.gimbal_device_id == 1 and gmi.pitch_min == pytest.approx(-math.pi / 2)
    ack = command(conn, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION)
    assert ack.result == M.MAV_RESULT_FAILED  # ArduPilot refuses it (AUTOPILOTS.md)
    assert command(conn, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == 0
    home = wait_msg(conn, "HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (513500000, -20000000, 120000)
    assert command(conn, v, M.MAV_CMD_DO_FENCE_ENABLE, 1).result == M.MAV_RESULT_UNSUPPORTED
    conn.mav.mission_request_list_send(v.sysid, 1)
    assert wait_msg(conn, "MISSION_COUNT").count == 0


def test_px4_answers_gimbal_device_information(px4):
    v, conn = px4
    ack = command(conn, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert wait_msg(conn, "GIMBAL_DEVICE_INFORMATION").gimbal_device_id == 1
    av_ack = command(conn, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert av_ack.result == 0
    assert wait_msg(conn, "AUTOPILOT_VERSION").capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def _gimbal_error_deg(v: Vehicle, gimbal, target_enu) -> float:
    """Angle between the boresight the payload derives from the report (with the vehicle attitude
    at the report's time) and the true line of sight to ``target_enu``."""
    pose = v.truth(gimbal.time_boot_ms / 1000.0)
    R = sensor_rotation_to_enu(pose.quaternion_wxyz(), np.asarray(gimbal.q), gimbal.flags)
    los = target_enu - pose.pos_enu
    c = np.dot(R[:, 0], los) / np.linalg.norm(los)
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


@pytest.mark.parametrize("kind", ["command_long", "command_int"])
def test_do_set_roi_location_points_the_gimbal(kind):
    # a slow gimbal (15 deg/s) so the slew spans many reports even if the loop is starved of CPU
    with make_vehicle(flavour="ardupilot", gimbal=Gimbal(max_rate_rps=math.radians(15.0))) as v:
        conn = connect(v.addresses[0])
        try:
            _roi_scenario(v, conn, kind)
        finally:
            conn.close()


def _roi_scenario(v: Vehicle, conn, kind: str) -> None:
    conn.mav.request_data_stream_send(v.sysid, 1, M.MAV_DATA_STREAM_EXTRA3, 10, 1)
    down = wait_msg(conn, "GIMBAL_DEVICE_ATTITUDE_STATUS")
    assert (down.flags, down.target_system, down.gimbal_device_id) == (44, 0, 1)
    np.testing.assert_allclose(down.q, [math.sqrt(0.5), 0, -math.sqrt(0.5), 0], atol=1e-6)
    target_enu = np.array([1200.0, 900.0, 0.0])  # on the ground inside the orbit
    o = v.config.origin
    lat, lon, alt = pymap3d.enu2geodetic(*target_enu, o.lat_deg, o.lon_deg, o.alt_m)
    if kind == "command_long":  # ArduPilot reads its altitude as relative to home
        conn.mav.command_long_send(v.sysid, 1, M.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0, 0, 0, 0,
                                   lat, lon, alt - v.home_geo[2])
    else:
        conn.mav.command_int_send(v.sysid, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0,
                                  0, 0, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt)
    ack = wait_msg(conn, "COMMAND_ACK", lambda a: a.command == M.MAV_CMD_DO_SET_ROI_LOCATION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    errors = []
    t_end = v.clock.now_s() + 8.0
    while v.clock.now_s() < t_end:
        m = conn.recv_match(type="GIMBAL_DEVICE_ATTITUDE_STATUS", blocking=True, timeout=0.1)
        if m is not None:
            errors.append(_gimbal_error_deg(v, m, target_enu))
    assert len(errors) >= 20
    assert errors[0] > 10.0 and max(errors[-10:]) < 0.05  # it slewed from straight down onto the target
    slewing = errors[: next(i for i, e in enumerate(errors) if e < 0.05)]  # float32 q jitters once on target
    assert np.all(np.diff(slewing) <= 1e-6)  # ... always moving towards it
    assert command(conn, v, M.MAV_CMD_DO_SET_ROI_NONE).result == M.MAV_RESULT_ACCEPTED


# --- STATUSTEXT ----------------------------------------------------------------------------------
def test_statustext_is_received_reassembled_and_logged(tmp_path):
    jsonl = tmp_path / "statustext.jsonl"
    with make_vehicle(statustext_jsonl=jsonl, statustext_timeout_s=0.3) as v:
        conn = connect(v.addresses[0])
        wait_msg(conn, "HEARTBEAT")
        conn.mav.statustext_send(M.MAV_SEVERITY_WARNING, b"track 12 weaving", 0, 0)
        long_text = "worrying: track 7 " + "".join(chr(65 + k % 26) for k in range(100))  # 118 chars
        chunks = [long_text[i:i + 50] for i in range(0, len(long_text), 50)]
        for seq in (1, 0, 2):  # out of order, as a radio may deliver them
            conn.mav.statustext_send(M.MAV_SEVERITY_ERROR, chunks[seq].encode(), 42, seq)
        conn.mav.statustext_send(M.MAV_SEVERITY_NOTICE, b"x" * 50, 9, 0)  # never terminated
        first = v.statustexts.wait_for(lambda r: r.id == 0, WAIT_S)
        chunked = v.statustexts.wait_for(lambda r: r.id == 42, WAIT_S)
        stale = v.statustexts.wait_for(lambda r: r.id == 9, WAIT_S)
        conn.close()
    assert (first.text, first.severity, first.src_system, first.src_component) == (
        "track 12 weaving", M.MAV_SEVERITY_WARNING, GCS_SYSID, GCS_COMPID)
    assert (chunked.text, chunked.chunks, chunked.complete) == (long_text, 3, True)
    assert chunked.severity_name == "ERROR"
    assert (stale.text, stale.complete) == ("x" * 50, False)
    assert 0.0 <= first.t_s <= chunked.t_s
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert [r["text"] for r in rows] == ["track 12 weaving", long_text, "x" * 50]
    assert rows[1]["severity_name"] == "ERROR" and rows[1]["vehicle_sysid"] == v.sysid


# --- robustness ----------------------------------------------------------------------------------
def test_malformed_bytes_are_counted_and_ignored(ardupilot):
    v, conn = ardupilot
    wait_msg(conn, "HEARTBEAT")
    rng = np.random.default_rng(2024)
    good = M.MAVLink_param_request_read_message(v.sysid, 1, b"SYSID_THISMAV", -1).pack(conn.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    conn.write(bytes(bad_crc))
    conn.write(rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    conn.write(b"\xfd\x09\x00\x00\x00\xff\xbe\x39\x30\x00" + b"\x00" * 20)  # unknown message id 12345
    for _ in range(40):  # a few frames may be swallowed while the parser resynchronises
        conn.mav.param_request_read_send(v.sysid, 1, b"SYSID_THISMAV", -1)
    reply = wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV")
    assert reply.param_value == v.sysid
    assert v.stats["frames_malformed"] >= 2 and v.stats["handler_errors"] == 0
    assert v.running


def test_messages_for_another_system_are_ignored(ardupilot):
    v, conn = ardupilot
    conn.mav.command_long_send(v.sysid + 1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                               M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    ack = command(conn, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == 0
    assert [c for _, c, _ in v.commands_log] == [M.MAV_CMD_REQUEST_MESSAGE]


# --- UDP -----------------------------------------------------------------------------------------
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_udpout_reaches_a_ground_station_and_takes_its_commands():
    gcs = connect("udpin:127.0.0.1:0")
    port = gcs.port.getsockname()[1]
    try:
        with make_vehicle(flavour="ardupilot", udpout=f"127.0.0.1:{port}") as v:
            assert f"udpin:127.0.0.1:{port}" in v.addresses
            hb = wait_msg(gcs, "HEARTBEAT")
            assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
            ack = command(gcs, v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == 0
            wait_msg(gcs, "AUTOPILOT_VERSION")
    finally:
        gcs.close()


def test_udpin_learns_its_peer():
    port = _free_udp_port()
    with make_vehicle(flavour="px4", tcp_enabled=False, udpin=f"127.0.0.1:{port}") as v:
        assert v.addresses == [f"udpout:127.0.0.1:{port}"]
        conn = connect(v.addresses[0])
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert wait_msg(conn, "HEARTBEAT").autopilot == M.MAV_AUTOPILOT_PX4
        wait_msg(conn, "GLOBAL_POSITION_INT")  # PX4 streams unasked
        conn.close()


def test_udp_output_held_until_a_tcp_client_connects():
    gcs = connect("udpin:127.0.0.1:0")
    port = gcs.port.getsockname()[1]
    try:
        with make_vehicle(udpout=f"127.0.0.1:{port}", hold_udp_until_tcp_client=True) as v:
            t_end = v.clock.now_s() + 4.0
            while v.clock.now_s() < t_end:
                assert gcs.recv_match(blocking=True, timeout=0.05) is None
            tcp = connect(v.addresses[0])
            wait_msg(gcs, "HEARTBEAT")
            tcp.close()
    finally:
        gcs.close()


# --- lifecycle and configuration -----------------------------------------------------------------
def test_stop_joins_the_thread_and_frees_the_port():
    v = make_vehicle().start()
    port = v.tcp_port
    assert v.ready.is_set()
    v.stop()
    assert not v.running
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0
    again = make_vehicle(tcp_port=port).start()  # the port can be bound again
    again.stop()


def test_a_taken_port_is_reported_with_its_number():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(OSError, match=str(port)):
            make_vehicle(tcp_port=port).start()


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"flavour": "apm"}, "flavour"), ({"frame": "blimp"}, "frame"), ({"sysid": 255}, "sysid"),
     ({"udpout": "nohost"}, "udpout"), ({"sr_rates_hz": {"EXTRA9": 4}}, "sr_rates_hz"),
     ({"initial_rates_hz": {"ATTITUDE": -1}}, "initial_rates_hz"), ({"home_enu": (0, 0)}, "home_enu")],
)
def test_bad_configuration_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        VehicleConfig(**kwargs)
