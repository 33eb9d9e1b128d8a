"""Fault tests of the payload process: the autopilot link cut and restored, malformed detections and
track messages injected over Zenoh. The process keeps running, counts what it refused, and tracks
on when the fault is gone.

The link is cut by a UDP relay in the test process between the emulated vehicle and the payload
(both directions dropped for a while), as a radio or cable fault would.
"""

from __future__ import annotations

import os
import re
import select
import socket
import struct
import threading
import time

import numpy as np
import pytest

from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from tests.integration.procs import (
    TrackRecorder,
    free_tcp_port,
    free_udp_base,
    loopback,
    payload_cmd,
    payload_config,
    sitl_cmd,
)

SPEEDUP = 10.0
pytestmark = pytest.mark.timeout(180)


class UdpRelay:
    """Forwards UDP between a vehicle (which sends to ``listen_port``) and a payload listening on
    ``target_port``; :attr:`cut` drops everything, both ways."""

    def __init__(self, listen_port: int, target_port: int):
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", listen_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.target = ("127.0.0.1", target_port)
        self.vehicle: tuple[str, int] | None = None
        self.cut = False
        self.dropped = 0
        self.forwarded = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.a, self.b], [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65535)
                if s is self.a:
                    self.vehicle = addr
                    dest, out = self.target, self.b
                else:
                    dest, out = self.vehicle, self.a
                if self.cut or dest is None:
                    self.dropped += 1
                    continue
                out.sendto(data, dest)
                self.forwarded += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.a.close()
        self.b.close()


def _status_counts(line: str, name: str) -> dict[str, int]:
    m = re.search(rf" {name}=(\S+)", line)
    assert m is not None, line
    text = m.group(1)
    if text == "0":
        return {}
    return {k: int(v) for k, v in (item.split("=") for item in text.split(","))}


def _last_status(proc) -> str:
    lines = [ln for ln in proc.lines if "status: " in ln]
    assert lines, proc.tail()
    return lines[-1]


def _malformed_detections(swarm: str) -> list[tuple[str, bytes, str]]:
    """(key, payload, expected reason) for the payload of uav 1."""
    key = keys.detections_key(swarm, 1)
    n = 3
    good = wire.DetectionBatch(
        uav_id=1,
        t_s=5.0,
        range_m=np.full(n, 800.0),
        azimuth_rad=np.zeros(n),
        elevation_rad=np.full(n, -0.6),
        sigma_range_m=np.full(n, 10.0),
        sigma_azimuth_rad=np.full(n, 5e-3),
        sigma_elevation_rad=np.full(n, 5e-3),
    )
    raw = wire.encode(good)
    nan = bytearray(raw)
    nan[28:36] = struct.pack("<d", float("nan"))  # the first record's range_m
    other = wire.DetectionBatch(
        uav_id=2,
        t_s=5.0,
        range_m=good.range_m,
        azimuth_rad=good.azimuth_rad,
        elevation_rad=good.elevation_rad,
        sigma_range_m=good.sigma_range_m,
        sigma_azimuth_rad=good.sigma_azimuth_rad,
        sigma_elevation_rad=good.sigma_elevation_rad,
    )
    tracks = wire.TrackBatch(
        uav_id=1,
        kind="local",
        t_s=5.0,
        track_id=np.array([1], np.uint64),
        state=np.zeros((1, 6)),
        covariance=np.eye(6)[None],
    )
    return [
        (key, b"not a groundwatch message", "bad_magic"),
        (key, raw[:-7], "truncated"),
        (key, bytes(nan), "not_finite"),
        (key, wire.encode(other), "key_mismatch"),
        (key, wire.encode(tracks), "bad_type"),
        (key, raw[:4] + b"\x09\x00" + raw[6:], "bad_version"),
    ]


def _malformed_tracks(swarm: str) -> list[tuple[str, bytes, str]]:
    peer = keys.tracks_key(swarm, 3, "local")
    batch4 = wire.TrackBatch(
        uav_id=4,
        kind="local",
        t_s=5.0,
        track_id=np.array([7], np.uint64),
        state=np.zeros((1, 6)),
        covariance=np.eye(6)[None],
    )
    bad_cov = bytearray(
        wire.encode(
            wire.TrackBatch(
                uav_id=3,
                kind="local",
                t_s=5.0,
                track_id=np.array([8], np.uint64),
                state=np.zeros((1, 6)),
                covariance=np.eye(6)[None],
            )
        )
    )
    # cov_upper starts after track_id (8) + t_update_s (8) + state (48): P00 := -1
    bad_cov[28 + 64 : 28 + 72] = struct.pack("<d", -1.0)
    return [
        (peer, os.urandom(300), "bad_magic"),
        (peer, wire.encode(batch4), "key_mismatch"),
        (peer, bytes(bad_cov), "nonpositive_variance"),
        (f"groundwatch/{swarm}/uav/077/tracks/local", wire.encode(batch4), "bad_key"),
    ]


def test_link_cut_and_restored_and_malformed_input(procs, tmp_path):
    swarm = f"flt{os.getpid() % 100000}"
    vehicle_udp = free_udp_base(1)
    payload_udp = free_udp_base(1)
    relay = UdpRelay(vehicle_udp, payload_udp)
    ep = loopback(free_tcp_port())
    cfg = payload_config(
        tmp_path / "p1.toml",
        1,
        swarm,
        f"udpin:127.0.0.1:{payload_udp}",
        [ep],
        [],
        tmp_path / "state",
        mavlink_extra="link_timeout_s = 1.5\n",
    )
    payload = procs.start("payload1", payload_cmd(cfg))
    payload.wait_line(r"READY uav=1", 30.0)
    recorder = TrackRecorder(swarm, [ep])
    injector = Bus(ZenohSettings(mode="peer", connect=(ep,), multicast_scouting=False)).open()
    try:
        sitl = procs.start(
            "sitl",
            sitl_cmd(
                "--scenario",
                "paper",
                "--uavs",
                "1",
                "--speedup",
                str(SPEEDUP),
                "--duration",
                "400",
                "--base-port",
                "0",
                "--udp-base-port",
                str(vehicle_udp),
                "--swarm",
                swarm,
                "--zenoh-listen",
                loopback(free_tcp_port()),
                "--zenoh-connect",
                ep,
                "--seed",
                "5",
                "--log-level",
                "INFO",
            ),
        )
        sitl.wait_line(r"^READY uavs=1", 30.0)

        def local_with_tracks(r):
            return sum(len(b) > 0 for b in r.batches[(1, "local")])

        recorder.wait_for(lambda r: local_with_tracks(r) >= 20, 60.0, "confirmed local tracks")

        # --- malformed input while tracking
        injected = _malformed_detections(swarm) + _malformed_tracks(swarm)
        for key, data, _ in injected:
            injector.publish(key, data)
        want_det = {r for k, _, r in injected if k.endswith("/detections")}
        want_trk = {r for k, _, r in injected if not k.endswith("/detections")}

        def refusals_seen():
            line = _last_status(payload)
            return want_det <= set(_status_counts(line, "refused")) and want_trk <= set(
                _status_counts(line, "peer_refused")
            )

        deadline = time.monotonic() + 20.0
        while not refusals_seen():
            assert time.monotonic() < deadline, f"refusals not counted: {_last_status(payload)}"
            recorder.bus.wait(0.5)
        before = local_with_tracks(recorder)
        recorder.wait_for(lambda r: local_with_tracks(r) >= before + 10, 30.0, "tracking on after injection")

        # --- the link cut: no pose, no tracks published from it, the process says so
        stale_before = int(re.search(r"stale_pose=(\d+)", _last_status(payload)).group(1))
        mark = payload.mark()
        relay.cut = True
        payload.wait_line(r"pose unavailable at detection time", 20.0, since=mark)
        payload.wait_line(r"link lost", 20.0, since=mark)
        recorder.pump()
        n_cut = len(recorder.batches[(1, "local")])
        line = payload.wait_line(rf"status: .*stale_pose=(?!{stale_before}\[)\d+", 20.0, since=mark).string
        assert int(re.search(r"stale_pose=(\d+)", line).group(1)) > stale_before
        assert payload.popen.poll() is None
        # --- restored: pose back, tracking resumes (new confirmed tracks)
        mark = payload.mark()
        relay.cut = False
        payload.wait_line(r"pose back at t_s=", 30.0, since=mark)
        recorder.wait_for(
            lambda r: local_with_tracks(r) >= before + 10 + 20 and len(r.batches[(1, "local")]) > n_cut + 20,
            60.0,
            "tracks after the link came back",
        )
        assert relay.dropped > 0
    finally:
        injector.close()
        recorder.close()
        relay.close()
    assert payload.stop() == 0, payload.tail()
    final = [ln for ln in payload.lines if "stopped: " in ln][-1]
    refused = _status_counts(final, "refused")
    for _, _, reason in _malformed_detections(swarm):
        assert refused.get(reason, 0) >= 1, (reason, final)
    peer_refused = _status_counts(final, "peer_refused")
    for _, _, reason in _malformed_tracks(swarm):
        assert peer_refused.get(reason, 0) >= 1, (reason, final)
    assert re.search(r"stale_pose=[1-9]", final)
    print(final)
    # the autopilot was told (bounded rate): refusals while the link was up, the pose back after it
    assert "GW: detections refused" in sitl.text() and "GW: pose back" in sitl.text(), sitl.tail()
