"""bench.load in its quick mode: the whole system (emulator, three payloads, ground link, console) on a
tiny town; the last stdout line is one JSON object with the contract's keys and sane values (no speed
is asserted: that is the benchmark's business)."""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from bench.load import Counters, parse_status
from tests.integration.procs import pid_running

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(240)


def test_status_lines_are_parsed_and_summaries_totalled():
    c = Counters()
    c.on_line("payload1", "12:00:00.000 INFO status: uav=1 link=up scans=4 t_last=12.500 batches_in=5 "
              "refused=bad_key=2,time_backwards=1 stale_pose=3[position_stale=3] peers=2[2, 3] "
              "zenoh_dropped=7 errors=0", 0.0)
    c.on_line("payload1", "12:00:01.000 INFO stopped: uav=1 link=up scans=6 t_last=13.000 batches_in=7 "
              "refused=0 stale_pose=3[position_stale=3] zenoh_dropped=0 errors=0", 0.0)
    assert c.get("payload1", "scans") == 6 and c.get("payload1", "batches_in") == 7
    assert c.get("payload1", "refused", summary=True) == 0
    assert c.get("payload1", "refused", summary=True, final=False) == 0  # the newest line is the final one
    assert c.bus("payload1", "zenoh_dropped") == 7  # taken while the bus was open
    assert c.reasons("payload1", "stale_pose") == {"position_stale": 3}
    assert c.t_last("payload1") == 13.0
    assert parse_status("12:00:00.000 INFO READY uav=1") is None


def test_quick_run_reports_the_contract_keys_with_sane_values(tmp_path):
    keep = tmp_path / "keep"
    out = subprocess.run([sys.executable, "-m", "bench.load", "--quick", "--keep", str(keep)], cwd=REPO,
                         capture_output=True, text=True, timeout=200)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "load: sim" in out.stderr  # progress on stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("payload_cpu_share", "rss_mb_start", "rss_mb_end", "p99_latency_ms", "dropped"):
        assert key in r, key
    assert 0.0 < r["payload_cpu_share"] < 4.0
    assert set(r["cpu_share_by_process"]) == {"payload1", "payload2", "payload3", "groundlink", "sitl"}
    assert 50.0 < r["rss_mb_start"] < 2000.0 and 50.0 < r["rss_mb_end"] < 2000.0
    assert isinstance(r["dropped"], int) and r["dropped"] == sum(r["dropped_by"].values()) >= 0
    assert r["tracks_local"] >= 25  # 30 vehicles and the weaver, in view of every UAV
    assert r["fused_batches_published"] > 0 and r["groundlink_batches_processed"] > 0
    shares = r["fused_all_uavs_share_by_payload"]
    assert set(shares) == {"payload1", "payload2", "payload3"}
    assert r["fused_all_uavs_share"] == min(shares.values())
    assert all(0.0 <= v <= 1.0 for v in shares.values())
    if r["alerts_with_latency"]:
        assert 0.0 < r["p99_latency_ms"] < 120_000.0
    else:
        assert r["p99_latency_ms"] is None
    # --keep: every process's lines, and the ground link's record holding what it sent
    assert {"groundlink.log", "payload1.log", "sitl.log", "console.log"} <= {p.name for p in keep.iterdir()}
    with sqlite3.connect(keep / "record.db") as db:
        assert db.execute("SELECT count(*) FROM alerts WHERE sent = 1").fetchone()[0] == \
            r["alerts_sent_by_groundlink"]
        assert db.execute("SELECT count(*) FROM tracks").fetchone()[0] >= 25


def test_sigterm_stops_every_component_it_started():
    proc = subprocess.Popen([sys.executable, "-m", "bench.load", "--quick"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    pids: list[int] = []
    try:
        for line in proc.stderr:  # progress lines: "load: NAME ready (pid N)", the emulator last
            if m := re.search(r"load: (\S+) ready \(pid (\d+)\)", line):
                pids.append(int(m.group(2)))
                if m.group(1) == "sitl":
                    break
        assert len(pids) == 6, pids  # console, three payloads, ground link, emulator
        assert all(pid_running(p) for p in pids)
        proc.send_signal(signal.SIGTERM)
        rest = proc.stderr.read()
        assert proc.wait(timeout=60) == 130, rest[-2000:]
        assert "interrupted; every component stopped" in rest
        assert [p for p in pids if pid_running(p)] == []
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in pids:
            if pid_running(p):
                os.kill(p, signal.SIGKILL)


def test_fused_all_uavs_share_counts_the_measured_interval_only():
    from bench.load import fused_all_uavs_share

    assert fused_all_uavs_share({"1": 4, "3": 2}, {"1": 5, "2": 3, "3": 8}, 3) == round(6 / 10, 3)
    assert fused_all_uavs_share({"3": 5}, {"3": 5}, 3) is None  # no fusion after the warm-up
    assert fused_all_uavs_share({}, {"2": 7}, 3) == 0.0
    c = Counters()
    c.on_line("payload1", "12:00:00.000 INFO status: uav=1 fusing=[1, 2] fused_uavs=1=3,2=40 scans=43", 0.0)
    assert c.reasons("payload1", "fused_uavs", final=False) == {"1": 3, "2": 40}
