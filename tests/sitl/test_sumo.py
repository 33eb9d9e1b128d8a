"""The SUMO scenario command end to end (needs the ``sumo`` extra, eclipse-sumo): a 3 x 3 grid, ~20 vehicles,
60 s; its FCD read as truth, played through the sensor, and through ``groundwatch-sitl run --traffic``."""

from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pytest

from payload.maths.measurement import spherical_to_ground
from sitl.cli import main
from sitl.clock import SimClock
from sitl.demo_procs import free_tcp_port as free_port
from sitl.flight import OrbitFlight
from sitl.gimbal import FixedPointing, Gimbal
from sitl.run import traffic_centre
from sitl.sensor_model import NO_NOISE, PAPER_NOISE, SensorModel
from sitl.sensor_process import EmulatedPose, SensorConfig, UavSensor
from sitl.traffic.sumo_fcd import read_sumo_fcd
from sitl.traffic.sumo_scenario import SumoError, make_sumo_scenario, sumo_available

needs_sumo = pytest.mark.skipif(
    not sumo_available(), reason="SUMO is not importable: install the sumo extra (pip install -e '.[sumo]')"
)
GRID, BLOCK_M, VEHICLES, DURATION_S = 3, 200.0, 20, 60.0


@pytest.fixture(scope="module")
def fcd_path(tmp_path_factory):
    if not sumo_available():
        pytest.skip("SUMO is not importable: install the sumo extra (pip install -e '.[sumo]')")
    out = tmp_path_factory.mktemp("sumo")
    from io import StringIO

    buf, old = StringIO(), sys.stdout
    sys.stdout = buf
    try:
        rc = main(
            [
                "sumo-scenario",
                "--out",
                str(out),
                "--grid",
                str(GRID),
                "--block",
                str(BLOCK_M),
                "--vehicles",
                str(VEHICLES),
                "--duration",
                str(DURATION_S),
                "--seed",
                "3",
            ]
        )
    finally:
        sys.stdout = old
    assert rc == 0, buf.getvalue()
    path = buf.getvalue().strip().splitlines()[-1]
    assert path == str(out / "fcd.xml")
    return path


@needs_sumo
def test_sumo_scenario_writes_an_fcd_of_the_grid(fcd_path):
    traffic, report = read_sumo_fcd(fcd_path)
    assert report.refused_count == 0 and report.timesteps == int(DURATION_S / 0.5)  # 0..59.5 s
    assert 12 <= len(traffic) <= VEHICLES  # randomTrips --validate may drop an unroutable trip
    assert traffic.t_start_s == 0.0 and traffic.t_end_s <= DURATION_S
    span = (GRID - 1) * BLOCK_M
    for tr in traffic:
        assert np.all(tr.pos > -20.0) and np.all(tr.pos < span + 20.0)  # on the grid's roads
        assert np.all(tr.speed < 20.0)  # netgenerate's default 13.89 m/s limit, with SUMO's speed factor
        assert all("_" in str(lab) for lab in tr.labels)  # SUMO lane ids
    assert max(len(set(tr.labels)) for tr in traffic) >= 3  # vehicles cross junctions


@needs_sumo
def test_sumo_fcd_plays_through_the_sensor_and_inverts_to_truth(fcd_path):
    traffic, _ = read_sumo_fcd(fcd_path)
    c = traffic_centre(traffic)
    flight = OrbitFlight(c, 300.0, 25.0, 400.0)
    clock = SimClock(manual=True)
    cfg = SensorConfig(uav_id=2, model=SensorModel(noise=NO_NOISE), reported_noise=PAPER_NOISE[1])
    sensor = UavSensor(cfg, traffic, EmulatedPose(flight, Gimbal(FixedPointing(0.0, 0.0, True)), clock))
    total = 0
    while clock.now_s() < DURATION_S:
        clock.step(1.0)
        for sc in sensor.due(clock.now_s()):
            st = traffic.state_at(sc.traffic_t_s)
            assert sorted(sc.detections.vehicle_ids) == sorted(st.vehicle_ids)
            if not len(sc.batch):
                continue
            b = sc.batch
            off, _ = spherical_to_ground(
                b.range_m, b.azimuth_rad, b.elevation_rad, 0, 0, 0, method="linearised"
            )
            where = {v: i for i, v in enumerate(st.vehicle_ids)}
            truth = st.pos[[where[v] for v in sc.detections.vehicle_ids]]
            assert np.abs(flight.pose(sc.t_scan_s).pos_enu[:2] + off - truth).max() < 1e-6
            total += len(b)
    assert total > 500


@needs_sumo
def test_run_plays_the_sumo_fcd(fcd_path, tmp_path, capsys):
    rec = tmp_path / "rec"
    rc = main(
        [
            "run",
            "--traffic",
            fcd_path,
            "--uavs",
            "1",
            "--speedup",
            "50",
            "--duration",
            "30",
            "--noise",
            "off",
            "--base-port",
            "0",
            "--no-udp",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--record",
            str(rec),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    traffic, _ = read_sumo_fcd(fcd_path)
    meta = json.loads((rec / "meta.json").read_text())
    assert meta["traffic"] == fcd_path
    assert meta["orbit_centre_xy_m"] == pytest.approx(
        list(traffic_centre(traffic))
    )  # orbits over the traffic
    with (rec / "detections.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    expected = sum(len(traffic.state_at(0.5 * k).vehicle_ids) for k in range(60))  # scans 0 .. 29.5 s
    assert len(rows) == expected > 100
    assert {r["vehicle_id"] for r in rows} <= set(traffic.vehicle_ids)


def test_sumo_scenario_refuses_bad_sizes_naming_the_field(tmp_path):
    with pytest.raises(ValueError, match="grid"):
        make_sumo_scenario(tmp_path, grid=1)
    with pytest.raises(ValueError, match="vehicles"):
        make_sumo_scenario(tmp_path, vehicles=0)


def test_without_sumo_a_clear_error(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "sumo", None)  # import sumo -> ImportError
    assert not sumo_available()
    with pytest.raises(SumoError, match="sumo extra"):
        make_sumo_scenario(tmp_path)
    assert main(["sumo-scenario", "--out", str(tmp_path)]) == 1
    assert "sumo extra" in capsys.readouterr().err
