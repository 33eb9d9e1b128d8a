"""bench.latency: the U-turn traffic's evidence times, the alert matching, and a tiny run of the real
chain (sitl, two payloads, ground link, console) whose last line is the JSON contract."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from bench.latency import UTurn, build_traffic, circuit, match_alerts, percentile_ms
from tests.integration.procs import REPO

pytestmark = pytest.mark.timeout(120)


def test_circuit_is_continuous_at_the_set_speed_and_turns_back():
    t, pos, begins = circuit("a", 5.0, 700.0, 2)
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / np.diff(t)
    assert np.allclose(speed, 8.0, atol=0.05)
    assert len(begins) == 2 and begins[0] == pytest.approx(30.0)
    # after the first U-turn it drives West, 30 m (two radii) to the North
    after = np.searchsorted(t, begins[0] + 10.0)
    assert pos[after + 10, 0] < pos[after, 0] and pos[after, 1] == pytest.approx(730.0, abs=1e-6)


def test_evidence_time_follows_each_uturn_begin():
    _, uturns, end = build_traffic(2, 2)
    assert len(uturns) == 4
    for u in uturns:
        assert math.isfinite(u.t_star_s) and 5.0 < u.t_star_s - u.t_begin_s < 15.0
    assert end > max(u.t_star_s for u in uturns) + 15.0


def test_match_alerts_nearest_uturn_of_the_vehicle_each_once():
    us = [UTurn("a", 0, 10.0, 20.0), UTurn("a", 1, 80.0, 90.0), UTurn("b", 0, 10.0, 21.0)]
    got = match_alerts([("a", 21.0), ("a", 22.0), ("b", 95.0), ("a", 91.0)], us)
    assert [g[1] for g in got] == [us[0], None, None, us[1]]
    assert percentile_ms([0.1, 0.2, 0.3], 50) == pytest.approx(200.0)
    assert math.isnan(percentile_ms([], 50))


def test_tiny_run_prints_the_json_contract():
    r = subprocess.run([sys.executable, "-m", "bench.latency", "--vehicles", "2", "--turns", "1",
                        "--speedup", "10"], capture_output=True, text=True, timeout=110, cwd=REPO)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    last = json.loads(r.stdout.strip().splitlines()[-1])
    assert {"p50_ms", "p99_ms", "alerts"} <= set(last)
    assert last["alerts"] >= 1 and last["uturns"] == 2
    assert 0 < last["p50_ms"] <= last["p99_ms"]
    assert "latency ms" in r.stdout  # the table
    assert last["page_alerts"] >= 1 and 0 < last["page_p50_ms"] <= last["page_p99_ms"] < 1000  # alert -> page
