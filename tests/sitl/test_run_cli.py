"""``groundwatch-sitl run``: a subprocess seen by pymavlink (TCP and UDP) and a Zenoh subscriber, stopped by
SIGTERM, with its record; in process: --help, bad arguments, a busy port, two PX4 UAVs following a vehicle.

Readiness is the READY line (bounded waits); ports are free ones picked by the test.
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sitl._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink is imported

# isort: split
import numpy as np
import pytest
from pymavlink import mavutil

from payload.adapters.zenoh_bus import Bus, ZenohSettings
from payload.wire import decode_detection_batch
from sitl.cli import main
from sitl.traffic.truth import read_truth_csv

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 20.0
M = mavutil.mavlink


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SitlProcess:
    """``python -m sitl.cli run ...`` with its stdout read line by line (bounded waits)."""

    def __init__(self, *args: str):
        self.stderr = tempfile.TemporaryFile()  # noqa: SIM115 -- closed in close()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl.cli", "run", *args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=self.stderr,
        )
        self._buf = b""

    def readline(self, timeout_s: float = WAIT_S) -> str:
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while b"\n" not in self._buf:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    pytest.fail(f"no line from groundwatch-sitl within {timeout_s} s: {self.diagnostics()}")
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    pytest.fail(f"groundwatch-sitl exited: {self.diagnostics()}")
                self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode()

    def until_ready(self) -> list[str]:
        lines = []
        while True:
            line = self.readline()
            if line.startswith("READY"):
                return lines + [line]
            lines.append(line)

    def diagnostics(self) -> str:
        self.stderr.seek(0)
        return f"rc={self.proc.poll()} stderr={self.stderr.read().decode(errors='replace')[-2000:]}"

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self.stderr.close()


def parse_uav_line(line: str) -> dict[str, str]:
    name, *tokens = line.split()
    out = {"name": name}
    for tok in tokens:
        if "=" in tok:
            k, v = tok.split("=", 1)
            out[k] = v
        else:
            kind, addr = tok.split(":", 1)
            out[kind] = addr
    return out


def wait_msg(conn, kind: str, timeout_s: float = WAIT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None:
            return m
    pytest.fail(f"no {kind} within {timeout_s} s")


def test_console_script_is_declared():
    eps = {e.name: e.value for e in importlib.metadata.entry_points(group="console_scripts")}
    assert eps.get("groundwatch-sitl") == "sitl.cli:main"


def test_run_paper_one_uav_mavlink_zenoh_sigterm_record(tmp_path):
    udp_port = free_port(socket.SOCK_DGRAM)
    zen = f"tcp/127.0.0.1:{free_port()}"
    rec = tmp_path / "rec"
    gcs_udp = mavutil.mavlink_connection(f"udpin:127.0.0.1:{udp_port}")  # listening before the vehicle sends
    sitl = SitlProcess(
        "--scenario",
        "paper",
        "--uavs",
        "1",
        "--speedup",
        "10",
        "--base-port",
        "0",
        "--udp-base-port",
        str(udp_port),
        "--zenoh-listen",
        zen,
        "--record",
        str(rec),
    )
    tcp = None
    try:
        lines = sitl.until_ready()
        assert len(lines) == 2, lines
        uav = parse_uav_line(lines[0])
        assert uav["name"] == "uav1" and uav["sysid"] == "1"
        assert uav["udpout"] == f"127.0.0.1:{udp_port}"
        assert uav["detections"] == "groundwatch/groundwatch/uav/1/detections"
        ready = dict(tok.split("=", 1) for tok in lines[1].split()[1:])
        assert ready["zenoh"] == zen and ready["clock"] == "unix" and ready["uavs"] == "1"

        tcp = mavutil.mavlink_connection(f"tcp:{uav['tcp']}", source_system=255, source_component=190)
        hb = wait_msg(tcp, "HEARTBEAT")
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_FIXED_WING
        assert wait_msg(gcs_udp, "HEARTBEAT").get_srcSystem() == 1
        tcp.mav.command_long_send(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0
        )
        st = wait_msg(tcp, "SYSTEM_TIME")
        unix_at_boot = st.time_unix_usec / 1e6 - st.time_boot_ms / 1e3
        tcp.mav.statustext_send(M.MAV_SEVERITY_WARNING, b"groundwatch test alert")

        with Bus(ZenohSettings(mode="peer", connect=(zen,), multicast_scouting=False)) as bus:
            rx = bus.subscribe(uav["detections"])
            batches = []
            while len(batches) < 3:
                s = rx.get(WAIT_S)
                assert s is not None, f"no detections: {sitl.diagnostics()}"
                assert s.key == uav["detections"]
                batches.append(decode_detection_batch(s.payload))
        for b in batches:
            assert b.uav_id == 1 and len(b) == 1 and b.sensor_id == 0
            assert np.all(b.sigma_range_m == 10.0)  # UAV1's paper noise
            boot_s = b.t_s - unix_at_boot  # measurement time (SYSTEM_TIME clock) = a scan time since boot
            assert abs(boot_s * 2 - round(boot_s * 2)) < 2e-3
        sitl.proc.send_signal(signal.SIGTERM)
        assert sitl.proc.wait(WAIT_S) == 0, sitl.diagnostics()
        rest = sitl.proc.stdout.read().decode()
        assert "STOPPED" in (sitl._buf.decode() + rest)
    finally:
        if tcp is not None:
            tcp.close()
        gcs_udp.close()
        sitl.close()

    truth = read_truth_csv(rec / "truth.csv")
    assert list(truth.vehicle_ids) == ["car"]
    with (rec / "detections.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    sent = {int(r["seq"]): r for r in rows}
    for b in batches:  # what the subscriber received is what the record says was sent
        r = sent[b.seq]
        assert float(r["range_m"]) == b.range_m[0] and float(r["t_s"]) == b.t_s and r["vehicle_id"] == "car"
        truth_xy = truth["car"].state_at(np.array([float(r["traffic_t_s"])]))[0][0]
        assert np.allclose([float(r["truth_x"]), float(r["truth_y"])], truth_xy, atol=1e-3)
    meta = json.loads((rec / "meta.json").read_text())
    assert meta["uavs"][0]["key"] == uav["detections"] and meta["detections_clock"] == "unix"
    assert meta["uavs"][0]["clock_offset_s"] == pytest.approx(unix_at_boot, abs=2e-3)
    with (rec / "uav_poses.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) >= len(sent)
    texts = [json.loads(ln) for ln in (rec / "statustext_uav1.jsonl").read_text().splitlines()]
    assert [t["text"] for t in texts] == ["groundwatch test alert"] and texts[0]["severity"] == 4


def test_help_documents_each_option(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["run", "--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    flags = [
        "--scenario",
        "--traffic",
        "--uavs",
        "--speedup",
        "--record",
        "--duration",
        "--seed",
        "--flavour",
        "--frame",
        "--base-port",
        "--udp-base-port",
        "--zenoh-listen",
        "--zenoh-connect",
        "--gimbal",
        "--pose-from",
        "--noise",
        "--latency",
        "--rate",
        "--pd",
        "--clutter",
        "--fov",
        "--detections-clock",
        "--swarm",
    ]
    for flag in flags:
        assert flag in out
    assert "5760" in out and "14550" in out and "follow:VEHICLE_ID" in out
    with pytest.raises(SystemExit):
        main(["sumo-scenario", "--help"])
    out = capsys.readouterr().out
    assert "--grid" in out and "--vehicles" in out and "FCD" in out


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--gimbal", "sideways"], "gimbal"),
        (["--uavs", "0"], "uavs"),
        (["--traffic", "/nonexistent/traffic.csv"], "traffic"),
        (["--scenario", "paper", "--vehicles", "10"], "vehicles"),
        (["--gimbal", "follow:nobody"], "follow:nobody"),
        (["--zenoh-listen", "tcp/127.0.0.1"], "listen"),
    ],
)
def test_bad_arguments_exit_2_naming_the_field(args, field, capsys):
    base = ["run", "--base-port", "0", "--no-udp", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    if "--zenoh-listen" in args:
        base = base[:-2]
    assert main(base + args) == 2
    assert field in capsys.readouterr().err


def test_a_port_in_use_exits_1_naming_it(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        rc = main(
            [
                "run",
                "--uavs",
                "1",
                "--base-port",
                str(port),
                "--no-udp",
                "--zenoh-listen",
                f"tcp/127.0.0.1:{free_port()}",
                "--duration",
                "1",
            ]
        )
    assert rc == 1
    assert str(port) in capsys.readouterr().err


def test_two_px4_multirotors_follow_the_weaver_until_the_duration(tmp_path, capsys):
    rec = tmp_path / "rec"
    rc = main(
        [
            "run",
            "--scenario",
            "weaving",
            "--uavs",
            "2",
            "--flavour",
            "px4",
            "--frame",
            "multirotor",
            "--gimbal",
            "follow:weaver",
            "--noise",
            "off",
            "--detections-clock",
            "boot",
            "--speedup",
            "40",
            "--duration",
            "20",
            "--base-port",
            "0",
            "--no-udp",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--record",
            str(rec),
            "--swarm",
            "test-swarm",
        ]
    )
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert [ln.split()[0] for ln in out] == ["uav1", "uav2", "READY", "STOPPED"]
    assert "detections=groundwatch/test-swarm/uav/2/detections" in out[1]
    with (rec / "detections.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    per_uav = {u: [r for r in rows if r["uav_id"] == u] for u in ("1", "2")}
    for u, rs in per_uav.items():
        assert len(rs) == 40, u  # 0 .. 19.5 s at 2 Hz (20.0 s would publish after the end), weaver in view
        for r in rs:
            assert r["vehicle_id"] == "weaver" and float(r["t_s"]) == float(r["traffic_t_s"])  # boot clock
            # the gimbal follows the weaver: it sits on the boresight
            assert abs(float(r["azimuth_rad"])) < 1e-6 and abs(float(r["elevation_rad"])) < 1e-6
    sigmas = {(r["uav_id"], r["sigma_azimuth_rad"]) for r in rows}
    assert sigmas == {("1", "0.005"), ("2", "0.007")}  # each UAV reports its paper sigmas


def test_record_rows_hold_the_batches_exactly_clutter_without_truth(tmp_path):
    from sitl.clock import SimClock
    from sitl.flight import OrbitFlight
    from sitl.gimbal import FixedPointing, Gimbal
    from sitl.record import DETECTION_COLUMNS, RunRecorder
    from sitl.sensor_model import PAPER_NOISE, SensorModel
    from sitl.sensor_process import EmulatedPose, SensorConfig, UavSensor
    from sitl.traffic.sumo_fcd import read_sumo_fcd

    traffic, _ = read_sumo_fcd(REPO / "tests" / "data" / "sumo_fcd_small.xml")
    clock = SimClock(manual=True)
    model = SensorModel(noise=PAPER_NOISE[0], clutter_density_per_km2=2.0, max_range_m=1500.0)
    pose = EmulatedPose(
        OrbitFlight((200.0, -20.0), 300.0, 25.0, 400.0), Gimbal(FixedPointing(0, 0, True)), clock
    )
    sensor = UavSensor(SensorConfig(uav_id=4, model=model, seed=2), traffic, pose)
    rec = RunRecorder(tmp_path)
    clock.set(10.0)
    scans = sensor.due(10.0)
    for sc in scans:
        rec.record_scan(sc)
    rec.close()
    with (tmp_path / "detections.csv").open() as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == DETECTION_COLUMNS
        rows = list(reader)
    assert len(rows) == sum(len(s.batch) for s in scans)
    i = 0
    n_clutter = 0
    for sc in scans:
        for k in range(len(sc.batch)):
            r = rows[i]
            i += 1
            assert int(r["seq"]) == sc.batch.seq and float(r["t_s"]) == sc.batch.t_s
            assert (
                float(r["range_m"]) == sc.batch.range_m[k]
                and float(r["azimuth_rad"]) == sc.batch.azimuth_rad[k]
            )
            assert float(r["elevation_rad"]) == sc.batch.elevation_rad[k]
            if r["is_clutter"] == "1":
                n_clutter += 1
                assert r["vehicle_id"] == "" and r["truth_x"] == r["truth_y"] == r["truth_z"] == ""
            else:
                assert r["vehicle_id"] == sc.detections.vehicle_ids[k]
                assert float(r["truth_x"]) == sc.detections.truth_enu[k, 0]
    assert n_clutter > 10
    with (tmp_path / "uav_poses.csv").open() as fh:
        poses = list(csv.DictReader(fh))
    assert [int(p["seq"]) for p in poses] == [s.batch.seq for s in scans]
    assert float(poses[3]["x"]) == scans[3].pose.pos_enu[0] and int(poses[3]["gimbal_flags"]) == 44


def test_stream_rate_turns_ardupilot_streams_on_at_start():
    from sitl.run import Run, RunConfig

    zen = ZenohSettings(mode="peer", listen=(f"tcp/127.0.0.1:{free_port()}",), multicast_scouting=False)
    run = Run(RunConfig(uavs=1, base_port=0, udp=False, stream_rate_hz=4.0, speedup=10.0, zenoh=zen)).start()
    try:
        tcp = run.uavs[0].listen[0]
        assert tcp.startswith("tcp:127.0.0.1:")
        conn = mavutil.mavlink_connection(tcp, source_system=255, source_component=190)
        try:
            m = wait_msg(conn, "GLOBAL_POSITION_INT")  # never asked for: SR0_POSITION = 4 Hz
            assert m.get_srcSystem() == 1
        finally:
            conn.close()
    finally:
        run.stop()


def test_run_plays_a_lat_lon_csv_about_the_origin(tmp_path, capsys):
    import pymap3d

    origin = (51.35, -2.0, 120.0)
    path = tmp_path / "traffic.csv"
    lines = ["vehicle_id,t,lat,lon"]
    for vid, x0 in (("a", 900.0), ("b", 1100.0)):
        for k in range(21):
            lat, lon, _ = pymap3d.enu2geodetic(x0 + 10.0 * k * 0.5, 700.0, 0.0, *origin)
            lines.append(f"{vid},{k * 0.5},{float(lat)!r},{float(lon)!r}")
    path.write_text("\n".join(lines) + "\n")
    rec = tmp_path / "rec"
    rc = main(
        [
            "run",
            "--traffic",
            str(path),
            "--uavs",
            "1",
            "--speedup",
            "50",
            "--duration",
            "5",
            "--noise",
            "off",
            "--base-port",
            "0",
            "--no-udp",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--record",
            str(rec),
            "--origin",
            "51.35,-2.0,120",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    with (rec / "detections.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 20  # two vehicles, scans 0 .. 4.5 s
    for r in rows:
        x0 = 900.0 if r["vehicle_id"] == "a" else 1100.0
        t = float(r["traffic_t_s"])
        assert float(r["truth_x"]) == pytest.approx(x0 + 10.0 * t, abs=1e-3)  # ellipsoid, not plane
        assert float(r["truth_y"]) == pytest.approx(700.0, abs=1e-3)
