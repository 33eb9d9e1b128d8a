"""A standard ground station shows the ground link's alerts: MAVProxy (PyPI ``MAVProxy``), headless.

MAVProxy runs with ``--daemon --non-interactive`` (no prompt, no GUI modules), its master link a
``udpout`` to the ground link's ``udpin`` GCS port (so the ground link learns MAVProxy's address from
its heartbeats: no port is guessed). MAVProxy reassembles chunked STATUSTEXT and prints each as
``AP: <text>``. It shows STATUSTEXT only from its target system: with no autopilot on the link the
target stays 0 (any), which is the case here (see the report to the lead for a shared link).
"""

from __future__ import annotations

import os
import selectors
import subprocess
import sys
import time
from pathlib import Path

from groundlink.adapters.mavlink_out import MavlinkOut, MavlinkOutConfig
from groundlink.alerts import RaisedBehaviour, make_alert
from payload.tracking.ids import make_track_id
from sitl.vehicle import wait_until

WAIT_S = 20.0
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


def read_until(proc, pred, timeout_s=WAIT_S) -> list[str]:
    """MAVProxy's output lines until one satisfies ``pred`` (fails after ``timeout_s``)."""
    lines: list[str] = []
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if not sel.select(max(0.0, deadline - time.monotonic())):
                break
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip("\n"))
            if pred(lines[-1]):
                return lines
    finally:
        sel.close()
    shown = "\n".join(lines)
    raise AssertionError(f"MAVProxy never printed the line within {timeout_s} s; it printed:\n{shown}")


def test_mavproxy_as_ground_station_prints_the_alert_text(tmp_path):
    assert MAVPROXY.exists(), f"{MAVPROXY} missing: pip install MAVProxy (the test extra)"
    long_alert = make_alert(RaisedBehaviour(int(make_track_id(1, 2, 77)), 40.0, "weaving_between_lanes",
                                            "worrying", 0.0, 0.0, 51.350123, -1.998711, {}), seq=1)
    short_alert = make_alert(RaisedBehaviour(9, 41.0, "u_turn", "suspicious", 0.0, 0.0, 51.36, -1.97, {}), 2)
    assert len(long_alert.text) > 50 >= len(short_alert.text)
    with MavlinkOut(MavlinkOutConfig(gcs_urls=("udpin:127.0.0.1:0",))) as out:
        ep = out.endpoints()[0]
        proc = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master=udpout:127.0.0.1:{ep.local_port}", "--daemon",
             "--non-interactive", f"--state-basedir={tmp_path}"],
            cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        try:
            assert wait_until(lambda: ep.up, WAIT_S), "MAVProxy's heartbeat never reached the ground link"
            assert out.send_alert(long_alert).delivered == (ep.name,)
            # sent in word chunks: MAVProxy shows the first chunk's padding between the words
            seen = read_until(proc, lambda ln: " ".join(ln.split()) == f"AP: {long_alert.text}")
            assert out.send_alert(short_alert).delivered == (ep.name,)
            seen += read_until(proc, lambda ln: " ".join(ln.split()) == f"AP: {short_alert.text}")
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
    assert sum(ln.startswith("AP: GW ") for ln in seen) == 2  # each alert once, whole (chunks reassembled)
