"""The per-UAV sensor process: geometry against truth (SUMO fixture; ROI gimbal through the payload's
composition of the reported attitudes, in process and over MAVLink), schedule and latency, noise,
determinism, the wire, bad input."""

from __future__ import annotations

import math
import time
from pathlib import Path

import sitl._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink is imported

# isort: split
import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil

from payload.maths.frames import NED_TO_ENU, sensor_rotation_to_enu
from payload.maths.measurement import spherical_to_enu, spherical_to_ground
from payload.wire import decode_detection_batch
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.gimbal import FixedPointing, Gimbal, RoiPointing
from sitl.sensor_model import NO_NOISE, PAPER_NOISE, SensorModel, SensorNoise
from sitl.sensor_process import (
    EmulatedPose,
    SensorConfig,
    SensorLoop,
    UavSensor,
    canonical_spherical,
    scan_time,
)
from sitl.traffic.scenarios import build_scenario
from sitl.traffic.sumo_fcd import read_sumo_fcd
from sitl.vehicle import Vehicle, VehicleConfig

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "sumo_fcd_small.xml"
EARTH = FixedPointing(0.0, 0.0, yaw_in_earth_frame=True)  # sensor frame == NED (the paper's)
M = mavutil.mavlink


def fixture_traffic():
    traffic, report = read_sumo_fcd(FIXTURE)
    assert report.refused_count == 0
    return traffic


def make_sensor(
    traffic,
    pointing,
    *,
    flight=None,
    noise=NO_NOISE,
    seed=0,
    latency_s=0.1,
    rate_hz=2.0,
    clock=None,
    uav_id=1,
    **model,
):
    clock = clock if clock is not None else SimClock(manual=True)
    flight = flight if flight is not None else OrbitFlight((200.0, -20.0), 300.0, 25.0, 400.0)
    gimbal = Gimbal(pointing)
    cfg = SensorConfig(
        uav_id=uav_id,
        rate_hz=rate_hz,
        latency_s=latency_s,
        seed=seed,
        model=SensorModel(noise=noise, **model),
        reported_noise=PAPER_NOISE[0],
    )
    return UavSensor(cfg, traffic, EmulatedPose(flight, gimbal, clock)), clock, gimbal


def run_scans(sensor: UavSensor, clock: SimClock, until_s: float):
    out = []
    while clock.now_s() < until_s:
        clock.step(0.25)
        out += sensor.due(clock.now_s())
    return out


def truth_at(traffic, ids, t_s: float) -> np.ndarray:
    st = traffic.state_at(t_s)
    where = {v: i for i, v in enumerate(st.vehicle_ids)}
    return np.array([[*st.pos[where[v]], 0.0] for v in ids]).reshape(-1, 3)


# --- geometry --------------------------------------------------------------------------------------------
def test_sumo_fixture_detections_invert_to_truth_with_mended_eq5():
    traffic = fixture_traffic()
    sensor, clock, _ = make_sensor(traffic, EARTH)
    scans = run_scans(sensor, clock, 30.5)
    assert len(scans) == 61  # 0.0, 0.5, .., 30.0 s, each published 0.1 s later
    seen = set()
    for sc in scans:
        b = decode_detection_batch(sc.payload)  # what a subscriber gets
        present = traffic.state_at(sc.traffic_t_s).vehicle_ids
        assert len(b) == len(present) > 0  # pd = 1, all round, in range: every vehicle present
        ids = list(sc.detections.vehicle_ids)
        assert sorted(ids) == sorted(present)
        # paper eq. 5 mended (earth-stabilised): x = x_uav + R cos el sin az, y = y_uav + R cos el cos az
        offset, _ = spherical_to_ground(
            b.range_m, b.azimuth_rad, b.elevation_rad, 0.0, 0.0, 0.0, method="linearised"
        )
        truth = truth_at(traffic, ids, sc.traffic_t_s)
        uav = OrbitFlight((200.0, -20.0), 300.0, 25.0, 400.0).pose(sc.t_scan_s).pos_enu
        assert np.abs(uav[:2] + offset - truth[:, :2]).max() < 1e-6
        assert np.all(b.elevation_rad < 0)
        seen.update(ids)
    assert seen == {"veh0", "veh1", "veh2", "veh3"}


def test_roi_detections_invert_exactly_through_the_reported_attitude_composition():
    """The sensor's own geometry (gimbal Euler angles) and the payload's composition of the attitudes a
    vehicle reports (body->NED quaternion, GIMBAL_DEVICE_ATTITUDE_STATUS q with flags 44) agree."""
    traffic = build_scenario("weaving", 0)
    roi = (1000.0, 700.0, 0.0)
    flight = OrbitFlight((1000.0, 700.0), 500.0, 25.0, 500.0)
    sensor, clock, _ = make_sensor(traffic, RoiPointing(roi), flight=flight)
    scans = run_scans(sensor, clock, 60.0)
    assert sum(len(s.batch) for s in scans) > 100
    for sc in scans:
        p = sc.pose
        assert p.gimbal_flags == 44
        C = sensor_rotation_to_enu(p.vehicle_q, p.gimbal_q, p.gimbal_flags)  # as the payload composes it
        los = np.asarray(roi) - p.pos_enu
        assert C[:, 0] @ los / np.linalg.norm(los) > 1 - 1e-12  # the boresight is on the ROI
        if not len(sc.batch):
            continue
        b = sc.batch
        est = p.pos_enu + spherical_to_enu(b.range_m, b.azimuth_rad, b.elevation_rad, C)
        truth = truth_at(traffic, sc.detections.vehicle_ids, sc.traffic_t_s)
        assert np.abs(est - truth).max() < 1e-6
        # not the earth-stabilised sensor: read as NED angles they would land far off
        ned = p.pos_enu + spherical_to_enu(b.range_m, b.azimuth_rad, b.elevation_rad, NED_TO_ENU)
        assert np.abs(ned - truth).max() > 50.0


def _request(conn, name: str, t_ms: int, timeout_s: float = 5.0):
    """The message ``name`` requested with MAV_CMD_REQUEST_MESSAGE, stamped exactly ``t_ms``."""
    msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            m = conn.recv_match(type=name, blocking=True, timeout=0.1)
            if m is not None and m.time_boot_ms == t_ms:
                return m
    pytest.fail(f"no {name} stamped {t_ms} ms within {timeout_s} s")


def test_roi_detections_invert_through_attitudes_received_over_mavlink():
    """As the payload will: position from GLOBAL_POSITION_INT (pymap3d about the origin), vehicle and gimbal
    quaternions from ATTITUDE_QUATERNION and GIMBAL_DEVICE_ATTITUDE_STATUS, all stamped at the scan time.
    The wire holds float32 quaternions and 1e-7 deg / 1 mm positions: agreement to a few centimetres."""
    traffic = build_scenario("weaving", 0)
    clock = SimClock(manual=True)
    flight = OrbitFlight((1000.0, 700.0), 500.0, 25.0, 500.0)
    gimbal = Gimbal(RoiPointing((950.0, 720.0, 0.0)))
    cfg = VehicleConfig(tcp_port=0)
    with Vehicle(cfg, flight, clock=clock, gimbal=gimbal) as v:
        sensor = UavSensor(
            SensorConfig(uav_id=1, model=SensorModel(noise=NO_NOISE), reported_noise=PAPER_NOISE[0]),
            traffic,
            EmulatedPose(flight, gimbal, clock),
        )
        conn = mavutil.mavlink_connection(v.addresses[0], source_system=255, source_component=190)
        try:
            o = cfg.origin
            checked = 0
            for t in (31.5, 33.0, 40.5):
                clock.set(t)
                ms = int(round(t * 1e3))
                gpi = _request(conn, "GLOBAL_POSITION_INT", ms)
                att = _request(conn, "ATTITUDE_QUATERNION", ms)
                gim = _request(conn, "GIMBAL_DEVICE_ATTITUDE_STATUS", ms)
                sc = sensor.scan_at(t)
                assert len(sc.batch) == 1
                pos = np.array(
                    pymap3d.geodetic2enu(
                        gpi.lat / 1e7, gpi.lon / 1e7, gpi.alt / 1e3, o.lat_deg, o.lon_deg, o.alt_m
                    )
                )
                C = sensor_rotation_to_enu([att.q1, att.q2, att.q3, att.q4], list(gim.q), gim.flags)
                b = sc.batch
                est = pos + spherical_to_enu(b.range_m, b.azimuth_rad, b.elevation_rad, C)
                truth = truth_at(traffic, sc.detections.vehicle_ids, t)
                assert np.abs(est[:, :2] - truth[:, :2]).max() < 0.05
                checked += 1
        finally:
            conn.close()
    assert checked == 3


# --- schedule, latency, noise ------------------------------------------------------------------------
def test_scans_at_the_rate_published_after_the_latency_stamped_with_the_measurement_time():
    traffic = fixture_traffic()
    sensor, clock, _ = make_sensor(traffic, EARTH, latency_s=0.3, rate_hz=4.0)
    clock.set(1.0)
    got = sensor.due(1.0)
    assert [round(s.t_scan_s, 3) for s in got] == [0.0, 0.25, 0.5]  # 0.75 is taken, published at 1.05
    assert sensor.pending() == 2  # 0.75 and 1.0
    assert all(s.t_pub_s == pytest.approx(s.t_scan_s + 0.3) and s.batch.t_s == s.t_scan_s for s in got)
    assert [s.batch.seq for s in got] == [0, 1, 2]
    assert sensor.next_event_s() == pytest.approx(1.05)
    clock.set(1.05)
    assert [s.t_scan_s for s in sensor.due(1.05)] == [0.75]


def test_clock_offset_stamps_unix_time_and_traffic_offset_shifts_the_truth():
    traffic = fixture_traffic()
    clock = SimClock(manual=True, unix_at_boot_s=1_700_000_000.0)
    flight = OrbitFlight((200.0, -20.0), 300.0, 25.0, 400.0)
    cfg = SensorConfig(
        uav_id=3,
        model=SensorModel(noise=NO_NOISE),
        reported_noise=PAPER_NOISE[1],
        clock_offset_s=clock.unix_at_boot_s,
        traffic_offset_s=100.0,
    )
    sensor = UavSensor(cfg, traffic, EmulatedPose(flight, Gimbal(EARTH), clock), start_s=105.0)
    sc = sensor.scan_at(105.0)
    assert sc.batch.t_s == 1_700_000_105.0 and sc.traffic_t_s == 5.0 and sc.batch.uav_id == 3
    assert sorted(sc.detections.vehicle_ids) == sorted(traffic.state_at(5.0).vehicle_ids)
    assert np.all(sc.batch.sigma_azimuth_rad == PAPER_NOISE[1].sigma_azimuth_rad)
    assert sensor.next_scan_s == 105.0


def test_empty_scans_are_published_too():
    traffic = fixture_traffic()  # nothing before 0 s and after 30 s
    sensor, clock, _ = make_sensor(traffic, EARTH)
    clock.set(40.0)
    late = [s for s in sensor.due(40.0) if s.t_scan_s > 30.0]
    assert late and all(len(s.batch) == 0 and len(decode_detection_batch(s.payload)) == 0 for s in late)


def test_paper_noise_is_applied_and_reported():
    traffic = build_scenario("town", 0, n_vehicles=30, duration_s=40.0)
    sensor, clock, _ = make_sensor(
        traffic, EARTH, noise=PAPER_NOISE[0], flight=OrbitFlight((1000.0, 700.0), 500.0, 25.0, 500.0)
    )
    scans = run_scans(sensor, clock, 30.0)
    dr = []
    for sc in scans:
        truth = truth_at(traffic, sc.detections.vehicle_ids, sc.traffic_t_s)
        dr.append(sc.batch.range_m - np.linalg.norm(truth - sc.pose.pos_enu, axis=1))
    dr = np.concatenate(dr)
    assert len(dr) > 1000
    assert 9.0 < dr.std() < 11.0 and abs(dr.mean()) < 1.0  # sigma_r = 10 m, unbiased
    assert np.all(scans[0].batch.sigma_range_m == 10.0)


def test_same_seed_same_detections_other_seed_other_noise():
    traffic = fixture_traffic()
    a = run_scans(*make_sensor(traffic, EARTH, noise=PAPER_NOISE[0], seed=5)[:2], 10.0)
    b = run_scans(*make_sensor(traffic, EARTH, noise=PAPER_NOISE[0], seed=5)[:2], 10.0)
    c = run_scans(*make_sensor(traffic, EARTH, noise=PAPER_NOISE[0], seed=6)[:2], 10.0)
    assert [s.payload for s in a] == [s.payload for s in b]
    assert [s.payload for s in a] != [s.payload for s in c]


def test_gimbal_pointing_commanded_on_the_vehicle_reaches_the_sensor():
    traffic = fixture_traffic()
    sensor, clock, gimbal = make_sensor(traffic, EARTH)
    clock.set(1.0)
    sensor.due(1.0)
    gimbal.point_at(np.array([200.0, -5.0, 0.0]))  # what MAV_CMD_DO_SET_ROI_LOCATION does on the vehicle
    clock.set(10.0)
    sc = sensor.due(10.0)[-1]
    los = np.array([200.0, -5.0, 0.0]) - sc.pose.pos_enu
    assert sc.pose.sensor_to_enu[:, 0] @ los / np.linalg.norm(los) > 1 - 1e-9


def test_field_of_view_keeps_only_targets_about_the_boresight():
    traffic = fixture_traffic()
    sensor, clock, _ = make_sensor(
        traffic,
        RoiPointing((220.0, -4.8, 0.0)),
        azimuth_limits_rad=(-0.05, 0.05),
        elevation_limits_rad=(-0.05, 0.05),
    )
    scans = run_scans(sensor, clock, 30.0)
    n_present = sum(len(traffic.state_at(s.traffic_t_s).vehicle_ids) for s in scans)
    n = sum(len(s.batch) for s in scans)
    assert 0 < n < n_present
    for s in scans:
        assert np.all(np.abs(s.batch.azimuth_rad) <= 0.05) and np.all(np.abs(s.batch.elevation_rad) <= 0.05)


def test_sensor_loop_publishes_due_batches_on_the_detections_key():
    traffic = fixture_traffic()
    clock = SimClock(manual=True)
    s1 = make_sensor(traffic, EARTH, clock=clock, uav_id=1)[0]
    s2 = make_sensor(traffic, EARTH, clock=clock, uav_id=2)[0]
    sent, seen = [], []
    loop = SensorLoop([s1, s2], lambda k, p: sent.append((k, p)), seen.append)
    clock.set(2.0)
    wait = loop.step()
    assert 0.0 <= wait <= 0.05
    keys = {k for k, _ in sent}
    assert keys == {"groundwatch/groundwatch/uav/1/detections", "groundwatch/groundwatch/uav/2/detections"}
    assert len(sent) == len(seen) == 8  # 0.0 .. 1.5 s from each
    assert all(decode_detection_batch(p).uav_id == int(k.split("/")[3]) for k, p in sent)


def test_canonical_spherical_keeps_the_direction_inside_the_wire_bounds():
    r = np.array([100.0, 100.0, 100.0])
    az = np.array([0.3, -3.0, 3.1])
    el = np.array([-1.7, 1.65, -0.2])
    rc, azc, elc = canonical_spherical(r, az, el)

    def vec(a, e):
        return np.column_stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), -np.sin(e)])

    assert np.allclose(vec(azc, elc), vec(az, el), atol=1e-12)
    assert np.all(np.abs(elc) <= math.pi / 2) and np.all(np.abs(azc) <= math.pi)
    assert elc[2] == el[2] and azc[2] == az[2]


def test_scan_times_are_whole_milliseconds():
    assert [scan_time(k, 3.0) for k in range(4)] == [0.0, 0.333, 0.667, 1.0]
    assert scan_time(7, 2.0) == 3.5


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"latency_s": -0.1}, "latency_s"),
        ({"uav_id": 0}, "uav_id"),
        ({"sensor_id": 70000}, "sensor_id"),
        ({"reported_noise": SensorNoise(10.0, 0.0, 1e-3)}, "reported_noise"),
        ({"model": SensorModel(noise=NO_NOISE)}, "reported_noise"),
    ],
)
def test_bad_sensor_config_is_refused_naming_the_field(kw, field):
    base = {"uav_id": 1}
    with pytest.raises(ValueError, match=field):
        SensorConfig(**(base | kw))


def test_loop_ends_at_the_end_time_with_everything_due_by_then_however_late_it_runs():
    traffic = fixture_traffic()
    clock = SimClock(manual=True)
    sensor = make_sensor(traffic, EARTH, clock=clock)[0]
    sensor.end_s = 5.0
    sent = []
    loop = SensorLoop([sensor], lambda k, p: sent.append(decode_detection_batch(p)))
    clock.set(50.0)  # the loop wakes long after the end
    loop.step()
    assert loop.finished()
    assert [b.t_s for b in sent] == [0.5 * k for k in range(10)]  # 5.0 s would be published at 5.1 s
