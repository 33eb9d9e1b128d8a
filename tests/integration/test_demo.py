"""``python -m sitl.demo`` (``make demo``) at a short duration, on live SUMO traffic: every component
starts as its own process, the run ends with exit 0 and the summary (with its alert count lines), the
fused error against truth is the tracker's (well under 6 m per axis at the paper's noise), and no process
the demo started is left behind."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from tests.integration.procs import REPO, pid_running

pytestmark = pytest.mark.timeout(120)


def test_demo_short_run_summary_and_nothing_left_behind(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "sitl.demo", "--duration", "45", "--speedup", "15", "--vehicles", "4",
         "--keep", str(tmp_path / "demo")],
        capture_output=True, text=True, timeout=110, cwd=REPO,
    )
    out = r.stdout
    assert r.returncode == 0, out[-3000:] + r.stderr[-3000:]
    for name in ("console", "payload1", "payload2", "groundlink", "sitl"):
        assert re.search(rf"demo: {name} ready: ", out), name
    pids = json.loads(re.search(r"^demo: pids (\{.*\})$", out, re.M).group(1))
    assert set(pids) == {"console", "payload1", "payload2", "groundlink", "sitl"}
    assert not [name for name, pid in pids.items() if pid_running(pid)]
    stopped = json.loads(re.search(r"^demo: stopped (\{.*\})$", out, re.M).group(1))
    assert stopped == {name: 0 for name in pids}
    assert "SUMMARY" in out
    m = re.search(r"tracks: (\d+) fused track ids seen for (\d+) vehicles", out)
    # SUMO keeps 4 on the roads (more pass through in 45 s), and the injected weaver
    assert m and int(m.group(2)) >= 5 and int(m.group(1)) >= 0.5 * int(m.group(2))
    for u in (1, 2):
        e = re.search(rf"fused error uav{u} .*mean \|dx\| ([\d.]+) m, \|dy\| ([\d.]+) m.*paired (\d+)/(\d+)",
                      out)
        assert e, out[-2000:]
        assert float(e.group(1)) < 6.0 and float(e.group(2)) < 6.0
        assert int(e.group(3)) >= 0.9 * int(e.group(4)) > 0
    a = re.search(r"alerts: (\d+) at the console, (\d+) on Zenoh, (\d+) in the SQLite record", out)
    assert a and int(a.group(1)) == int(a.group(3))  # every recorded alert reached the console
    assert re.search(r"^weaving vehicle caught: (YES|NO)", out, re.M)
    w = re.search(r"^worrying alerts: (\d+), on the weaving vehicle: (\d+)$", out, re.M)
    assert w and int(w.group(2)) <= int(w.group(1))
    worrying = sum(int(k) for k in re.findall(r"^  worrying +\S+ +(\d+)$", out, re.M))
    assert int(w.group(1)) == worrying
    r2 = re.search(r"^alerts raised: (\d+), on (\d+) of the (\d+) vehicles", out, re.M)
    assert r2 and int(r2.group(1)) == int(a.group(1)) and int(r2.group(2)) <= int(r2.group(3))
    assert len(re.findall(r"^ALERT ", out, re.M)) == int(a.group(1))


def test_demo_refuses_a_bad_duration():
    r = subprocess.run([sys.executable, "-m", "sitl.demo", "--duration", "0"], capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 2 and "--duration=0.0: must be > 0" in r.stderr
