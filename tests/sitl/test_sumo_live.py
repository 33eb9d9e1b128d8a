"""Live SUMO traffic (sitl.traffic.sumo_live) in process and through ``groundwatch-sitl run``: the sensor's
detections invert to SUMO's own positions, injected weaves show in SUMO's own lane-change output, an
OpenStreetMap extract converted by netconvert runs, and the truth files are written beside the record.

libsumo runs one simulation a process: every test closes the one it started."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from payload.maths.measurement import spherical_to_ground
from sitl.cli import main
from sitl.clock import SimClock
from sitl.demo_procs import free_tcp_port
from sitl.flight import OrbitFlight
from sitl.gimbal import FixedPointing, Gimbal
from sitl.sensor_model import NO_NOISE, PAPER_NOISE, SensorModel
from sitl.sensor_process import EmulatedPose, SensorConfig, UavSensor
from sitl.traffic.sumo_live import LiveSumoTraffic, SumoTrafficConfig, parse_inject
from sitl.traffic.sumo_net import NetworkSpec, write_small_osm

CENTRE = (1000.0, 700.0)


def _live(tmp_path, **kw) -> LiveSumoTraffic:
    opts = dict(
        network=NetworkSpec(kind="grid", size=4, seed=2),
        vehicles=25,
        seed=2,
        duration_s=200.0,
        centre_enu_m=CENTRE,
        work_dir=str(tmp_path / "sumo"),
        warmup_s=40.0,
        origin=(51.35, -2.0, 120.0),
    )
    opts.update(kw)
    return LiveSumoTraffic(SumoTrafficConfig(**opts)).start()


def test_detections_invert_to_sumo_own_positions(tmp_path):
    import libsumo

    live = _live(tmp_path)
    try:
        flight = OrbitFlight(CENTRE, 400.0, 25.0, 500.0)
        clock = SimClock(manual=True)
        cfg = SensorConfig(
            uav_id=1, model=SensorModel(noise=NO_NOISE), reported_noise=PAPER_NOISE[0], latency_s=0.0
        )  # published at the scan time, when SUMO has just reached it
        sensor = UavSensor(cfg, live, EmulatedPose(flight, Gimbal(FixedPointing(0.0, 0.0, True)), clock))
        checked = 0
        offset = np.asarray(live.placement.offset_m)
        while clock.now_s() < 30.0:
            clock.step(0.5)
            for sc in sensor.due(clock.now_s()):
                if abs(sc.traffic_t_s - live.t_now_s) > 1e-9:
                    continue  # SUMO has stepped past this scan (the first call runs two)
                b = sc.batch
                off, _ = spherical_to_ground(
                    b.range_m, b.azimuth_rad, b.elevation_rad, 0, 0, 0, method="linearised"
                )
                placed = flight.pose(sc.t_scan_s).pos_enu[:2] + off
                # SUMO's own state now (the scan's time is the last step): front bumper -> centre, + offset
                for k, vid in enumerate(sc.detections.vehicle_ids):
                    x, y = libsumo.vehicle.getPosition(vid)
                    a = math.radians(libsumo.vehicle.getAngle(vid))
                    half = libsumo.vehicle.getLength(vid) / 2
                    own = np.array([x - half * math.sin(a), y - half * math.cos(a)]) + offset
                    assert np.abs(placed[k] - own).max() < 1e-6, vid
                    checked += 1
        assert checked > 50 * 25 * 0.8  # every vehicle of every scan
        assert live.stats["teleports"] == 0
    finally:
        live.close()


def test_injected_weaves_appear_in_sumo_lane_change_truth(tmp_path):
    live = _live(tmp_path, inject=parse_inject("weaving=2"), vehicles=20, duration_s=240.0)
    try:
        live.advance_to(240.0)
    finally:
        live.close()
    counts = live.write_truth(tmp_path / "rec")
    assert counts["truth.csv"] > 0 and counts["truth_lanes.csv"] == counts["truth.csv"]
    with open(tmp_path / "rec" / "behaviours.csv") as fh:
        weaves = [r for r in csv.DictReader(fh) if r["behaviour"] == "weaving"]
    assert len(weaves) == 2
    with open(tmp_path / "rec" / "lane_changes.csv") as fh:
        changes = list(csv.DictReader(fh))
    done = [w for w in weaves if w["status"] == "done"]
    assert done, weaves
    for w in done:
        t0, t1 = float(w["t_start_s"]), float(w["t_end_s"])
        params = json.loads(w["params"])
        mine = [
            c
            for c in changes
            if c["vehicle_id"] == w["vehicle_id"] and "traci" in c["reason"] and t0 <= float(c["t"]) <= t1
        ]
        assert len(mine) == params["changes_done"] >= 3
        # alternating between two adjacent lanes
        assert all(abs(int(c["to_lane"]) - int(c["from_lane"])) == 1 for c in mine)
        assert all(
            mine[i]["to_lane"] == mine[i + 1]["from_lane"]
            for i in range(len(mine) - 1)
            if mine[i]["edge"] == mine[i + 1]["edge"]
        )
        # the same lane changes in the per-step truth: the lane index moves on the weaver's edge
        with open(tmp_path / "rec" / "truth_lanes.csv") as fh:
            lanes = [
                (float(r["t"]), r["edge"], int(r["lane_index"]))
                for r in csv.DictReader(fh)
                if r["vehicle_id"] == w["vehicle_id"] and t0 <= float(r["t"]) <= t1
            ]
        switches = sum(1 for a, b in zip(lanes, lanes[1:], strict=False) if a[1] == b[1] and a[2] != b[2])
        assert switches >= 3
    # ordinary vehicles change lanes too, for SUMO's own reasons
    assert any("traci" not in c["reason"] for c in changes)
    placement = json.loads((tmp_path / "rec" / "network.json").read_text())
    assert placement["offset_enu_m"] == pytest.approx(list(live.placement.offset_m))
    assert (tmp_path / "rec" / "network.net.xml").is_file()


def test_the_same_seed_gives_the_same_traffic(tmp_path):
    runs = []
    for k in range(2):
        live = _live(tmp_path / str(k), inject=parse_inject("turn-back=1,erratic-speed=1"), duration_s=120.0)
        try:
            st = live.state_at(60.0)
        finally:
            live.close()
        runs.append((list(st.vehicle_ids), st.pos.copy(), live.behaviour_rows()))
    assert runs[0][0] == runs[1][0]
    assert np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]


def test_an_osm_extract_converted_by_netconvert_runs(tmp_path):
    osm = write_small_osm(tmp_path / "town.osm")
    live = _live(tmp_path, network=NetworkSpec(kind=str(osm)), vehicles=12, duration_s=60.0)
    try:
        assert live.placement.geo
        assert live.fit_residual_m < 0.01  # the projection is affine over a town to well under 1 cm
        st = live.state_at(30.0)
    finally:
        live.close()
    assert len(st.vehicle_ids) >= 6
    # geo-referenced: placed by its own projection about the swarm origin (51.35 N, 2.0 W); the hand-made
    # streets lie between 51.3500-51.3540 N and 1.9960-1.9840 W, i.e. ~280-1,120 m East, 0-450 m North
    assert np.all(st.pos[:, 0] > 250.0) and np.all(st.pos[:, 0] < 1150.0)
    assert np.all(st.pos[:, 1] > -30.0) and np.all(st.pos[:, 1] < 480.0)


def test_bad_traffic_options_are_refused_with_the_reason(tmp_path):
    with pytest.raises(ValueError, match="hovering"):
        parse_inject("hovering=1")
    with pytest.raises(ValueError, match="not an integer"):
        parse_inject("weaving=two")
    with pytest.raises(ValueError, match="lanes"):
        NetworkSpec(lanes=9)
    with pytest.raises(ValueError, match="no such file"):
        NetworkSpec(kind=str(tmp_path / "missing.net.xml"))
    with pytest.raises(ValueError, match="network"):
        NetworkSpec(kind="hexagon")
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge")
    live = LiveSumoTraffic(
        SumoTrafficConfig(network=NetworkSpec(kind=str(bad)), work_dir=str(tmp_path / "w"))
    )
    with pytest.raises(ValueError, match="not a SUMO network"):
        live.start()


def test_run_records_the_live_truth_beside_the_run(tmp_path, capsys):
    rec = tmp_path / "rec"
    rc = main(
        [
            "run",
            "--scenario",
            "town",
            "--sumo-size",
            "4",
            "--vehicles",
            "15",
            "--inject",
            "weaving=1",
            "--uavs",
            "1",
            "--speedup",
            "40",
            "--duration",
            "40",
            "--noise",
            "off",
            "--base-port",
            "0",
            "--no-udp",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_tcp_port()}",
            "--record",
            str(rec),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    for name in (
        "truth.csv",
        "truth_lanes.csv",
        "lane_changes.csv",
        "behaviours.csv",
        "network.net.xml",
        "network.json",
        "detections.csv",
    ):
        assert (rec / name).is_file(), name
    meta = json.loads((rec / "meta.json").read_text())
    assert meta["traffic_model"] == "sumo" and meta["sumo"]["inject"] == {"weaving": 1}
    with open(rec / "detections.csv") as fh:
        det = [r for r in csv.DictReader(fh) if r["vehicle_id"]]
    with open(rec / "truth_lanes.csv") as fh:
        truth = {
            (r["vehicle_id"], round(float(r["t"]), 1)): (float(r["x"]), float(r["y"]))
            for r in csv.DictReader(fh)
        }
    assert len(det) > 100
    for r in det[::25]:  # each detection's truth is the recorded truth at its traffic time
        x, y = truth[(r["vehicle_id"], round(float(r["traffic_t_s"]), 1))]
        assert abs(float(r["truth_x"]) - x) < 2e-3 and abs(float(r["truth_y"]) - y) < 2e-3


def test_a_loiter_parks_off_the_lane_and_its_truth_says_so(tmp_path):
    # behaviours spread over the first 300 s; a loiter lasts up to 300 s: traffic run to 650 s
    live = _live(tmp_path, inject=parse_inject("loitering=1"), vehicles=10, duration_s=300.0)
    try:
        live.advance_to(650.0)
    finally:
        live.close()
    live.write_truth(tmp_path / "rec")
    with open(tmp_path / "rec" / "behaviours.csv") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["status"] == "done", row
    t0, t1 = float(row["t_start_s"]), float(row["t_end_s"])
    params = json.loads(row["params"])
    assert t1 - t0 >= params["stop_s"] + params["crawl_s"] - 1.0  # stopped, then crawled
    with open(tmp_path / "rec" / "truth_lanes.csv") as fh:
        mine = [
            r
            for r in csv.DictReader(fh)
            if r["vehicle_id"] == row["vehicle_id"] and t0 <= float(r["t"]) <= t1
        ]
    parked = [r for r in mine if r["lane_index"] == "-1"]
    assert len(parked) >= 10 * (params["stop_s"] - 2.0)  # every 0.1 s step of the stop
    assert all(r["lateral_offset_m"] == "" and float(r["speed_mps"]) < 0.1 for r in parked)
    assert all(int(r["lane_index"]) >= -1 for r in mine)
