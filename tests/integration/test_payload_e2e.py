"""End to end: the SITL emulator with two UAVs, two payload processes, the paper's scenario.

Every piece is a separate process talking as in flight: ``groundwatch-sitl run`` emulates two
ArduPilot UAVs (MAVLink 2 over UDP to each payload) and their sensors (DetectionBatch on Zenoh);
two ``groundwatch-payload`` processes (real UDP MAVLink, real Zenoh peer sessions over loopback
TCP, scouting off) track, share local tracks and fuse. The test process records every track batch
over Zenoh and scores it against the truth sitl recorded (``--record``).

Must be true (issue 5): each payload publishes local tracks; both publish fused tracks with the same
ids; the fused error is within the figures of ``bench.table1`` (CI mean error ~3 m per axis at the
paper's noise; asserted below 6 m).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from tests.integration.procs import (
    SPEEDUP_SLACK,
    SPEEDUP_SLACK_MAVLINK,
    TrackRecorder,
    free_tcp_port,
    free_udp_base,
    loopback,
    payload_cmd,
    payload_config,
    read_record,
    sitl_cmd,
)
from tests.integration.scoring import score_batches

SPEEDUP = 20.0
DURATION_S = 170.0  # sim seconds of the paper route
SETTLE_S = 30.0  # sim seconds before scoring (payload start, track initiation, confirmation)
READY_TIMEOUT_S = 30.0
pytestmark = pytest.mark.timeout(180)


def start_two_payloads(procs, tmp_path, swarm: str, udp_base: int, extra: str = SPEEDUP_SLACK):
    """Two payloads (uav 1 listens, uav 2 listens and connects to uav 1); returns (procs, endpoints)."""
    ports = [free_tcp_port(), free_tcp_port()]
    eps = [loopback(p) for p in ports]
    payloads = []
    for i in range(2):
        cfg = payload_config(
            tmp_path / f"payload{i + 1}.toml",
            uav_id=i + 1,
            swarm=swarm,
            mavlink_url=f"udpin:127.0.0.1:{udp_base + 10 * i}",
            listen=[eps[i]],
            connect=eps[:i],
            state_dir=tmp_path / f"state{i + 1}",
            extra=extra,
            mavlink_extra=SPEEDUP_SLACK_MAVLINK,
        )
        payloads.append(procs.start(f"payload{i + 1}", payload_cmd(cfg)))
    for p in payloads:
        p.wait_line(r"READY uav=\d", READY_TIMEOUT_S)
    return payloads, eps


def test_payload_never_imports_sitl():
    code = (
        "import sys, payload.cli, payload.app, payload.config; "
        "bad = sorted(m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_two_uavs_paper_scenario_end_to_end(procs, tmp_path):
    swarm = f"e2e{os.getpid() % 100000}"
    udp_base = free_udp_base(2)
    payloads, eps = start_two_payloads(procs, tmp_path, swarm, udp_base)
    recorder = TrackRecorder(swarm, eps)
    try:
        record = tmp_path / "record"
        sitl = procs.start(
            "sitl",
            sitl_cmd(
                "--scenario",
                "paper",
                "--uavs",
                "2",
                "--speedup",
                str(SPEEDUP),
                "--duration",
                str(DURATION_S),
                "--seed",
                "3",
                "--base-port",
                "0",
                "--udp-base-port",
                str(udp_base),
                "--swarm",
                swarm,
                "--zenoh-listen",
                loopback(free_tcp_port()),
                "--zenoh-connect",
                eps[0],
                "--zenoh-connect",
                eps[1],
                "--record",
                str(record),
            ),
        )
        sitl.wait_line(r"^READY uavs=2", READY_TIMEOUT_S)
        # both payloads fuse with each other: fused batches with contributions of both UAVs
        recorder.wait_for(
            lambda r: all(
                any(
                    int(np.bitwise_or.reduce(b.contributors, initial=0)) == 0b11
                    for b in r.batches[(u, "fused")]
                )
                for u in (1, 2)
            ),
            60.0,
            "fused tracks of both UAVs from both payloads",
        )
        assert sitl.wait(DURATION_S / SPEEDUP + 60.0) == 0, sitl.tail()
        recorder.pump()
    finally:
        recorder.close()
    for p in payloads:
        assert p.stop() == 0, p.tail()
        assert "stopped:" in p.text()

    traffic, meta = read_record(record)
    offset = meta["uavs"][0]["clock_offset_s"]
    t_end = DURATION_S - 1.0
    figures = {}
    for u in (1, 2):
        local = recorder.batches[(u, "local")]
        fused = recorder.batches[(u, "fused")]
        assert len(local) > 100 and len(fused) > 100, recorder.counts()
        for kind, batches in (("local", local), ("fused", fused)):
            sc = score_batches(batches, traffic, offset, SETTLE_S, t_end)
            figures[(u, kind)] = sc
            assert sc.scans > 0.8 * 2.0 * (t_end - SETTLE_S), (u, kind, sc.scans)
            assert sc.paired >= 0.95 * sc.scans, (u, kind, sc.paired, sc.scans)  # the car is tracked
            assert sc.unpaired_tracks <= 0.05 * sc.scans, (u, kind, sc.unpaired_tracks)
    # fused error within bench.table1's figures (CI ~3 m mean per axis): well under 6 m
    for u in (1, 2):
        mean = figures[(u, "fused")].mean_error()
        assert (mean < 6.0).all(), (u, mean)
    # the same fused id on both UAVs, and it stays: one id for the car
    dom = [figures[(u, "fused")].dominant_ids()["car"] for u in (1, 2)]
    assert dom[0] == dom[1], dom
    for u in (1, 2):
        assert figures[(u, "fused")].id_switches() <= 2, figures[(u, "fused")].ids
    # at equal times, both UAVs publish the same fused ids
    by_t = [
        {round(b.t_s, 3): frozenset(b.track_id.tolist()) for b in recorder.batches[(u, "fused")]}
        for u in (1, 2)
    ]
    common = [t for t in by_t[0] if t in by_t[1] and SETTLE_S <= t - offset <= t_end]
    same = sum(by_t[0][t] == by_t[1][t] for t in common)
    assert len(common) > 100 and same >= 0.95 * len(common), (same, len(common))
    # the payloads logged a status line with the counters and no refusal
    for p in payloads:
        status = [ln for ln in p.lines if "status: " in ln]
        assert status, p.tail()
        assert re.search(r"refused=0 ", status[-1]), status[-1]
    lines = [
        f"uav{u} {kind}: mean |dx|,|dy| = {figures[(u, kind)].mean_error().round(2).tolist()} m, "
        f"id switches {figures[(u, kind)].id_switches()}, scans {figures[(u, kind)].scans}"
        for u in (1, 2)
        for kind in ("local", "fused")
    ]
    print("\n".join(lines))
