"""The road map (payload.adapters.road_map, payload.maths.lanes, ``[map]``): lanes placed in ENU, the nearest
lane of many points against a brute-force projection, the lateral sign, and bad maps refused at start."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pymap3d
import pytest

from payload.adapters.road_map import MapError, load_road_map
from payload.config import ConfigError, MapSection, OriginSection
from sitl.traffic.sumo_net import NetworkSpec, convert_osm, make_network, write_small_osm

ORIGIN = (51.35, -2.0, 120.0)


@pytest.fixture(scope="module")
def grid_net(tmp_path_factory):
    return make_network(
        NetworkSpec(kind="grid", size=4, block_m=200.0, lanes=2), tmp_path_factory.mktemp("g")
    )


def _brute(lanes, p):
    a, b = lanes.seg_a, lanes.seg_b
    d = b - a
    out = []
    for x in p:
        v = x - a
        u = np.clip((v * d).sum(1) / (d * d).sum(1), 0, 1)
        dist = np.hypot(*(x - (a + u[:, None] * d)).T)
        out.append(dist.min())
    return np.array(out)


def test_nearest_lane_agrees_with_a_brute_force_projection(grid_net):
    rm = load_road_map(grid_net, ORIGIN, (100.0, -50.0))
    lanes = rm.lanes
    assert len(lanes) == 2 * 2 * (2 * 4 * 3)  # 24 two-way streets of 2 lanes each way
    x0, y0, x1, y1 = lanes.bounds
    assert x0 == pytest.approx(100.0 - 4.8, abs=0.2) and y1 == pytest.approx(-50.0 + 600 + 4.8, abs=0.2)
    p = np.random.default_rng(4).uniform([x0 - 30, y0 - 30], [x1 + 30, y1 + 30], (3000, 2))
    m = lanes.nearest(p, radius_m=20.0)
    brute = _brute(lanes, p)
    near = brute <= 20.0
    assert near.any() and (~near).any()
    assert np.array_equal(m.lane >= 0, near)
    assert np.allclose(m.distance_m[near], brute[near], atol=1e-9)
    assert np.all(np.abs(m.lateral_m[near]) <= m.distance_m[near] + 1e-9)  # equal but off a segment's ends


def test_lateral_offset_is_positive_to_the_left_of_the_driving_direction(grid_net):
    rm = load_road_map(grid_net, ORIGIN, (0.0, 0.0))
    lanes = rm.lanes
    k = int(np.flatnonzero(lanes.seg_lane == 0)[0])
    a, b = lanes.seg_a[k], lanes.seg_b[k]
    mid = (a + b) / 2
    d = (b - a) / np.linalg.norm(b - a)
    left = np.array([-d[1], d[0]])
    m = lanes.nearest(np.array([mid + 0.5 * left, mid - 0.5 * left]), radius_m=1.0)
    # another lane may be nearer than 1 m only across a 3.2 m lane: none is, so lane 0 is each one's
    assert list(m.lane) == [0, 0]
    assert m.lateral_m[0] == pytest.approx(0.5) and m.lateral_m[1] == pytest.approx(-0.5)
    assert m.heading_rad[0] == pytest.approx(math.atan2(d[0], d[1]))
    assert m.along_m[0] == pytest.approx(lanes.seg_s0[k] + np.linalg.norm(b - a) / 2)


def test_a_geo_referenced_osm_network_is_placed_by_its_projection(tmp_path):
    net = convert_osm(write_small_osm(tmp_path / "town.osm"), tmp_path / "town.net.xml")
    rm = load_road_map(net, ORIGIN)
    assert rm.placement.geo and rm.placement.fit_residual_m < 0.01
    # the junction of High Street and Church Road (OSM node 2, 51.3500 N 1.9920 W) in ENU about the origin
    e, n, _ = pymap3d.geodetic2enu(51.3500, -1.9920, ORIGIN[2], *ORIGIN)
    m = rm.lanes.nearest(np.array([[e, n]]), radius_m=20.0)
    assert m.lane[0] >= 0 and m.distance_m[0] < 12.0  # a lane passes through it (junction geometry)
    with pytest.raises(MapError, match="geo-referenced"):
        load_road_map(net, ORIGIN, (10.0, 0.0))


def test_bad_maps_are_refused_with_the_reason(tmp_path, grid_net):
    with pytest.raises(MapError, match="no such file"):
        load_road_map(tmp_path / "none.net.xml", ORIGIN, (0.0, 0.0))
    junk = tmp_path / "junk.net.xml"
    junk.write_text("<net><edge id=")
    with pytest.raises(MapError, match="not a SUMO network"):
        load_road_map(junk, ORIGIN, (0.0, 0.0))
    with pytest.raises(MapError, match="no geo-reference"):
        load_road_map(grid_net, ORIGIN)
    with pytest.raises(MapError, match="km from the swarm origin"):
        load_road_map(grid_net, ORIGIN, (90_000.0, 0.0))
    with pytest.raises(ConfigError, match="map.offset_enu_m"):
        MapSection(file=str(grid_net), offset_enu_m=[1.0])
    with pytest.raises(ConfigError, match="without map.file"):
        MapSection(offset_enu_m=[1.0, 2.0])
    with pytest.raises(ConfigError, match="map.file"):
        MapSection(file=str(junk), offset_enu_m=[0.0, 0.0]).load(OriginSection())
    assert MapSection().load(OriginSection()) is None
    assert MapSection(file=str(grid_net), offset_enu_m=[]).offset_enu_m is None


@pytest.mark.parametrize("prog", ["payload.cli", "groundlink.app"])
def test_check_refuses_a_bad_map_and_accepts_a_good_one(tmp_path, grid_net, prog):
    if prog == "payload.cli":
        base = '[uav]\nid = 1\n[mavlink]\nurl = "udpin:127.0.0.1:14550"\n[process]\nstate_directory = ""\n'
    else:
        base = f'[record]\npath = "{tmp_path / "r.db"}"\n[mavlink]\ngcs_urls = ["udpout:127.0.0.1:14550"]\n'
    good = tmp_path / "good.toml"
    good.write_text(base + f'[map]\nfile = "{grid_net}"\noffset_enu_m = [500.0, 300.0]\n')
    bad = tmp_path / "bad.toml"
    bad.write_text(base + f'[map]\nfile = "{grid_net}"\n')  # no geo-reference and no offset
    r = subprocess.run(
        [sys.executable, "-m", prog, "--config", str(good), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [sys.executable, "-m", prog, "--config", str(bad), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "map.file" in r.stderr and "no geo-reference" in r.stderr, r.stderr


def test_the_emulator_s_traffic_lies_on_the_lanes_of_the_map_the_payload_loads(tmp_path):
    """The map as the payload places it (network.json's offset) against live SUMO's own truth: each
    vehicle's lateral offset in the payload's lanes is the one SUMO reports, on the same lane."""
    import csv
    import json

    from sitl.traffic.sumo_live import LiveSumoTraffic, SumoTrafficConfig

    live = LiveSumoTraffic(
        SumoTrafficConfig(
            network=NetworkSpec(kind="grid", size=4, seed=3),
            vehicles=20,
            seed=3,
            duration_s=60.0,
            warmup_s=30.0,
            centre_enu_m=(1000.0, 700.0),
            work_dir=str(tmp_path / "sumo"),
        )
    ).start()
    try:
        live.advance_to(60.0)
    finally:
        live.close()
    rec = tmp_path / "rec"
    live.write_truth(rec)
    offset = json.loads((rec / "network.json").read_text())["offset_enu_m"]
    rm = load_road_map(rec / "network.net.xml", ORIGIN, tuple(offset))
    with open(rec / "truth_lanes.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if not r["edge"].startswith(":") and r["lane_index"] != "-1"]
    rows = rows[::20]
    assert len(rows) > 200
    # truth.csv's positions are the vehicles' centres; SUMO's lateral offset is its front's: compare the
    # lane and the lateral offset of vehicles driving straight (heading along their lane)
    p = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    m = rm.lanes.nearest(p, radius_m=5.0)
    lane_of = {lid: k for k, lid in enumerate(rm.lanes.lane_ids)}
    want = np.array([lane_of.get(f"{r['edge']}_{r['lane_index']}", -2) for r in rows])
    heading = np.radians([float(r["heading_deg"]) for r in rows])
    straight = np.abs(np.angle(np.exp(1j * (heading - m.heading_rad)))) < np.radians(2.0)
    assert straight.mean() > 0.8
    same = (m.lane == want)[straight]
    assert same.mean() > 0.97  # a lane change in progress may sit nearer the next lane's centre line
    lat = np.array([float(r["lateral_offset_m"]) for r in rows])
    ok = straight & (m.lane == want)
    d = np.abs(m.lateral_m[ok] - lat[ok])
    # equal but where the vehicle is at an angle to its lane (SUMO's offset is its front's: a 12 m bus
    # 2 degrees off its lane puts its centre 0.2 m from its front sideways)
    assert np.percentile(d, 95) < 0.02 and d.max() < 0.25
