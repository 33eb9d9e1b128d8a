"""``python -m sitl.demo --keep-running``: the demo prints the operator view's URL, the page's picture is
reachable during the run and after the summary until Ctrl-C (exit 0, nothing left behind), and the
demo's record exports to MCAP that ``mcap``'s reader opens, with the record's alerts and tracks."""

from __future__ import annotations

import json
import re
import signal
import sys
import urllib.request

import pytest
from mcap.reader import make_reader

from groundlink.adapters.mcap_export import export_mcap
from groundlink.record import Record
from tests.integration.procs import ProcGroup, pid_running

pytestmark = pytest.mark.timeout(150)


def _get_json(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        assert r.status == 200
        return json.loads(r.read())


def test_demo_keeps_the_operator_view_up_and_its_record_exports_to_mcap(tmp_path):
    procs = ProcGroup()
    try:
        demo = procs.start("demo", [sys.executable, "-m", "sitl.demo", "--duration", "45", "--speedup", "15",
                                    "--vehicles", "4", "--keep", str(tmp_path / "demo"), "--keep-running"])
        url = demo.wait_line(r"^demo: operator view: (http://127\.0\.0\.1:\d+/)", 60.0).group(1)
        demo.wait_line(r"^demo: running ", 60.0)
        page = _get_json(url + "api/config")
        assert page["login"] is False and page["roads"] is True  # the town's network is drawn
        up = demo.wait_line(r"^demo: the operator view stays up at (\S+) \(the ground link pid (\d+)\)",
                            110.0)
        assert up.group(1) == url
        snap = _get_json(url + "api/picture")
        assert snap["type"] == "snapshot" and snap["tracks"]  # the picture as the run left it
        db = tmp_path / "demo" / "record.db"
        with Record(db, readonly=True) as rec:
            n_alerts, n_tracks = len(rec.alerts()), len(rec.tracks())
        assert len(snap["alerts"]) == n_alerts
        assert pid_running(int(up.group(2)))
        demo.signal(signal.SIGINT)
        assert demo.wait(60.0) == 0
        stopped = json.loads(re.search(r"^demo: stopped (\{.*\})$", demo.text(), re.M).group(1))
        assert not [name for name in stopped if pid_running(int(re.search(
            rf'"{name}": (\d+)', demo.text()).group(1)))]
    finally:
        procs.close()
    counts = export_mcap(db, tmp_path / "demo.mcap")
    with open(tmp_path / "demo.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    stats = summary.statistics.channel_message_counts
    by_topic = {c.topic: stats.get(i, 0) for i, c in summary.channels.items()}
    assert {t: n for t, n in by_topic.items() if n} == counts
    assert by_topic["/groundlink/alerts"] == n_alerts and by_topic["/groundlink/tracks"] > 10
    assert by_topic["/groundlink/uavs"] > 0  # the UAV poses the view asked for went into the record
    assert n_tracks > 0
