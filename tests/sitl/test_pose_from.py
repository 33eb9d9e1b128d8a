"""``--pose-from``: pose and gimbal read over MAVLink from a vehicle that something else flies (here our
emulated vehicle stands for ArduPilot / PX4 SITL), and the sensor running around it."""

from __future__ import annotations

import math
import socket
import threading

import sitl._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink is imported

# isort: split
import numpy as np
import pytest

from payload import keys
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from payload.maths.frames import NED_TO_ENU
from payload.maths.measurement import spherical_to_enu
from payload.wire import decode_detection_batch
from sitl._mavlink2 import mavlink
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.geodetic import GeodeticOrigin
from sitl.gimbal import Gimbal, RoiPointing, default_mount
from sitl.pose_from import MavlinkPoseSource
from sitl.run import Run, RunConfig
from sitl.sensor_process import EmulatedPose
from sitl.traffic.scenarios import build_scenario
from sitl.vehicle import Vehicle, VehicleConfig, wait_until

ORBIT = OrbitFlight((1000.0, 700.0), 500.0, 25.0, 500.0)
ROI = (900.0, 650.0, 0.0)
WAIT_S = 10.0


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def emulated(flavour="ardupilot", **cfg):
    """The vehicle with the mount of its flavour (ArduPilot: the servo mount) and its truth."""
    cfg.setdefault("tcp_port", 0)
    clock = SimClock(speedup=8.0)
    gimbal = Gimbal(RoiPointing(ROI), mount=default_mount(flavour))
    v = Vehicle(VehicleConfig(flavour=flavour, **cfg), ORBIT, clock=clock, gimbal=gimbal)
    return v, EmulatedPose(ORBIT, Gimbal(RoiPointing(ROI), mount=default_mount(flavour)), clock)


def check_against_truth(src: MavlinkPoseSource, truth: EmulatedPose, span_s: float = 3.0) -> int:
    """Pose at the position samples' own times of the last ``span_s`` (so that the emulator's irregular
    timing on a loaded machine does not enter): position and velocity to the wire's resolution, the sensor
    rotation (attitude and gimbal interpolated to those times) to float32's."""
    # a span past the streams' first second: once, in a make test run, a position sample came late there
    # (the source counted a gap, and rightly had no pose in it); why it came late is not known
    assert wait_until(lambda: src.now_s() > span_s + 2.0, WAIT_S), src.missing() or src.stats
    hi = src.now_s()
    times = [t for t in list(src._pos.t) if hi - span_s <= t <= hi]
    assert len(times) >= 10, times
    for t in times:
        p, e = src.pose_at(t), truth.pose_at(t)
        assert p is not None, f"no pose at {t} ({src.stats})"
        assert np.linalg.norm(p.pos_enu - e.pos_enu) < 0.02  # 1e-7 deg, 1 mm
        assert np.linalg.norm(p.vel_enu - e.vel_enu) < 0.02  # cm/s
        assert np.abs(p.sensor_to_enu - e.sensor_to_enu).max() < 1e-5  # float32 quaternions
        assert abs(abs(float(p.vehicle_q @ e.vehicle_q)) - 1.0) < 1e-6
    return len(times)


def test_pose_from_an_ardupilot_vehicle_over_tcp_asks_for_its_streams():
    v, truth = emulated("ardupilot")  # streams off until asked (AUTOPILOTS.md)
    with v, MavlinkPoseSource(v.addresses[0], origin=v.config.origin, max_gap_s=2.0) as src:
        assert src.target_system == 1 and src.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert src.vehicle_type == mavlink.MAV_TYPE_FIXED_WING
        assert check_against_truth(src, truth) >= 10
        assert src.stats["requests"] >= 1 and src.stats["gimbal"] > 10 and not src.uses_virtual_gimbal
        assert src.stats["virtual_gimbal_poses"] == 0
        # a second GCS-like link counted on the vehicle: ours
        assert v.stats["tcp_clients"] == 1


def test_pose_from_a_px4_vehicle_over_udp_with_its_unix_clock():
    port = free_port(socket.SOCK_DGRAM)
    v, truth = emulated("px4", frame="multirotor", tcp_enabled=False, udpout=f"127.0.0.1:{port}")
    with (
        v,
        MavlinkPoseSource(
            f"udpin:127.0.0.1:{port}", origin=v.config.origin, need_unix_time=True, max_gap_s=2.0
        ) as src,
    ):
        assert src.autopilot == mavlink.MAV_AUTOPILOT_PX4 and src.vehicle_type == mavlink.MAV_TYPE_QUADROTOR
        assert src.unix_offset_s == pytest.approx(v.clock.unix_at_boot_s, abs=2e-3)
        assert check_against_truth(src, truth) >= 10


def test_start_times_out_naming_what_is_missing():
    port = free_port(socket.SOCK_DGRAM)  # nobody sends there
    src = MavlinkPoseSource(f"udpin:127.0.0.1:{port}")
    with pytest.raises(TimeoutError, match="HEARTBEAT"):
        src.start(0.3)


# --- offline: messages fed in by hand -----------------------------------------------------------------
class _Wall:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _frames(*msgs, sysid=1, compid=1):
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    dec = mavlink.MAVLink(None)
    out = []
    for m in msgs:
        out.append(dec.parse_char(m.pack(enc)))
    return out


def _gpi(t_ms, lat, lon, alt_m, rel_m, vn=0, ve=0):
    return mavlink.MAVLink_global_position_int_message(
        t_ms, round(lat * 1e7), round(lon * 1e7), round(alt_m * 1e3), round(rel_m * 1e3), vn, ve, 0, 0
    )


def test_virtual_gimbal_interpolation_origin_gaps_and_reboot():
    wall = _Wall()
    o = GeodeticOrigin(51.35, -2.0, 120.0)
    src = MavlinkPoseSource("udpin:127.0.0.1:1", o, grace_s=2.0, max_gap_s=1.0, wall=wall)
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3
    )
    p1 = o.enu_to_geodetic(np.array([100.0, 200.0, 300.0]))
    p2 = o.enu_to_geodetic(np.array([110.0, 200.0, 300.0]))
    msgs = [
        hb,
        _gpi(1000, *p1, 300.0, ve=1000),
        _gpi(2000, *p2, 300.0, ve=1000),
        mavlink.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0, 0, 0),
        mavlink.MAVLink_attitude_message(2000, 0.0, 0.0, math.pi / 2, 0, 0, 0),
        _gpi(5000, *p2, 300.0),
    ]  # a gap of 3 s after 2 s
    for m in _frames(*msgs) + _frames(_gpi(9000, *p1, 300.0), sysid=7):  # another system: ignored
        src._on_message(m)
    assert src.now_s() == -math.inf  # no gimbal yet, grace not over
    wall.t += 2.5
    assert src.now_s() == 2.0  # attitude ends at 2 s
    p = src.pose_at(1.5)
    assert np.allclose(p.pos_enu, [105.0, 200.0, 300.0], atol=0.02)
    assert np.allclose(p.vel_enu, [10.0, 0.0, 0.0])
    yaw = math.atan2(2 * (p.vehicle_q[0] * p.vehicle_q[3]), 1 - 2 * p.vehicle_q[3] ** 2)
    assert yaw == pytest.approx(math.pi / 4, abs=1e-7)  # halfway between 0 and 90 deg (float32 yaw)
    assert np.allclose(p.sensor_to_enu, NED_TO_ENU, atol=1e-12)  # earth-stabilised virtual gimbal
    assert p.gimbal_flags == 44 and src.stats["virtual_gimbal_poses"] == 1
    assert src.pose_at(3.0) is None and src.pose_at(0.5) is None  # a gap; before the first sample
    # the gimbal reports from now on: its samples are required, composed with the vehicle's yaw
    q = [math.cos(-math.pi / 8), 0.0, math.sin(-math.pi / 8), 0.0]  # pitch -45 deg, yaw 0 vs the heading
    for m in _frames(
        mavlink.MAVLink_gimbal_device_attitude_status_message(0, 0, 1000, 44, q, 0, 0, 0, 0, 0, 0, 1),
        mavlink.MAVLink_gimbal_device_attitude_status_message(0, 0, 2000, 44, q, 0, 0, 0, 0, 0, 0, 1),
    ):
        src._on_message(m)
    g = src.pose_at(2.0)
    bore = g.sensor_to_enu[:, 0]  # heading East (yaw 90 deg), 45 deg down
    assert np.allclose(bore, [math.sqrt(0.5), 0.0, -math.sqrt(0.5)], atol=1e-6)
    # a reboot: the clock runs back, the buffers start again
    for m in _frames(_gpi(100, *p1, 300.0)):
        src._on_message(m)
    assert src.stats["reboots"] == 1 and src.pose_at(1.5) is None


def _fed_source(*msgs):
    wall = _Wall()
    src = MavlinkPoseSource("udpin:127.0.0.1:1", grace_s=1.0, wall=wall)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    att = [mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, 0.0, 0, 0, 0) for ms in (1000, 2000)]
    for m in _frames(hb, *att, *msgs):
        src._on_message(m)
    return src, wall


def test_origin_defaults_to_the_vehicles_home_position():
    home = mavlink.MAVLink_home_position_message(
        -353632000, 1491652000, 584500, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0
    )
    gpi = [_gpi(ms, -35.3622, 149.1652, 634.5, 50.0) for ms in (1000, 2000)]
    src, wall = _fed_source(gpi[0], home, gpi[1])  # positions before the home arrived are kept too
    assert (src.origin.lat_deg, src.origin.lon_deg, src.origin.alt_m) == (-35.3632, 149.1652, 584.5)
    wall.t += 1.5  # past the gimbal's grace time: a virtual gimbal
    assert src.now_s() == 2.0
    p = src.pose_at(1.0)
    assert p.pos_enu[0] == pytest.approx(0.0, abs=0.01) and p.pos_enu[1] == pytest.approx(111.2, abs=0.5)
    assert p.pos_enu[2] == pytest.approx(50.0, abs=0.01)


def test_origin_without_home_position_is_under_the_first_fix_at_home_height():
    src, wall = _fed_source(*[_gpi(ms, -35.3622, 149.1652, 634.5, 50.0) for ms in (1000, 2000)])
    assert src.origin is None and src.now_s() == -math.inf and "HOME_POSITION" in src.missing()
    wall.t += 1.5
    assert src.now_s() == 2.0
    assert (src.origin.lat_deg, src.origin.lon_deg) == (-35.3622, 149.1652)
    assert src.origin.alt_m == pytest.approx(584.5)  # alt - relative_alt
    assert np.allclose(src.pose_at(1.5).pos_enu, [0.0, 0.0, 50.0], atol=1e-6)


def test_bad_arguments_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="pose_from"):
        MavlinkPoseSource("nonsense")
    with pytest.raises(ValueError, match="stream_hz"):
        MavlinkPoseSource("tcp:127.0.0.1:5760", stream_hz=0.0)
    with pytest.raises(ValueError, match="source_system"):
        MavlinkPoseSource("tcp:127.0.0.1:5760", source_system=0)


# --- the run around a "real" vehicle -------------------------------------------------------------------
def test_run_with_pose_from_publishes_detections_around_the_real_vehicle():
    v, truth = emulated("ardupilot")
    zport = free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    traffic = build_scenario("paper", 0)
    with v:
        cfg = RunConfig(
            scenario="paper",
            pose_from=(v.addresses[0],),
            uavs=1,
            noise="off",
            detections_clock="boot",
            origin=v.config.origin,
            latency_s=0.2,
            zenoh=ZenohSettings(mode="peer", listen=(ep,), multicast_scouting=False),
        )
        run = Run(cfg).start()
        stop = threading.Event()
        th = threading.Thread(target=run.run, args=(stop,), daemon=True)
        try:
            key = keys.detections_key("groundwatch", 1)
            assert run.endpoint_lines() == [f"uav1 sysid=1 pose-from={v.addresses[0]} detections={key}"]
            with Bus(ZenohSettings(mode="peer", connect=(ep,), multicast_scouting=False)) as bus:
                rx = bus.subscribe(key)
                th.start()
                offset = run.uavs[0].sensor.config.traffic_offset_s
                got = []
                while len(got) < 4:
                    s = rx.get(WAIT_S)
                    assert s is not None, f"no detections ({run.stats()})"
                    got.append(decode_detection_batch(s.payload))
        finally:
            stop.set()
            th.join(5.0)
            run.stop()
    assert [b.seq for b in got] == list(range(got[0].seq, got[0].seq + 4))
    for b in got:
        assert len(b) == 1 and b.uav_id == 1
        e = truth.pose_at(b.t_s)  # the vehicle's own truth at the measurement time (boot clock)
        est = e.pos_enu + spherical_to_enu(b.range_m, b.azimuth_rad, b.elevation_rad, e.sensor_to_enu)
        car = traffic["car"].state_at(np.array([b.t_s - offset]))[0][0]
        # wire resolution and the chord of a 1 s gap at most on the 500 m orbit: centimetres to decimetres
        assert np.linalg.norm(est[0, :2] - car) < 0.25
