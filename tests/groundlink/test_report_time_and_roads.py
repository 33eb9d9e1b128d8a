"""The report's time axes (clock time for a Unix-time message clock, seconds from the record's start
otherwise, never an offset from the epoch) and the road network under the map's tracks."""

from __future__ import annotations

import datetime as dt

import matplotlib

matplotlib.use("Agg")
import matplotlib.dates as mdates  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from groundlink import report  # noqa: E402
from groundlink.alerts import RaisedBehaviour  # noqa: E402
from groundlink.record import Record  # noqa: E402
from sitl.traffic.sumo_net import NetworkSpec, make_network  # noqa: E402


def _record(path, t0):
    with Record(path) as rec:
        t = t0 + np.arange(0.0, 20.0, 1.0)
        rec.add_track_samples(9, t, np.column_stack([5.0 * (t - t0), np.zeros_like(t)]))
        rec.add_modes(9, t[:3], np.array([4, 2, 4]))
        raised = RaisedBehaviour(9, float(t0 + 10.0), "weaving", "worrying", 50.0, 0.0, 51.35, -2.0,
                                 {"weave_z": 3.0})
        rec.write_alert(raised, rec.write_behaviour(raised, True))
    return path


@pytest.mark.parametrize("t0", [1.8e9, 250.0])
def test_time_axis_is_clock_time_or_seconds_from_the_start(tmp_path, t0):
    with Record(_record(tmp_path / "r.db", t0), readonly=True) as rec:
        axis = report.record_time_axis(rec)
    assert axis.t0_s == t0
    if t0 > 1e9:
        assert axis.clock and axis.label == "time (UTC, 2027-01-15)"
        x = axis.x(t0 + 10.0)  # matplotlib's date number of that instant
        assert mdates.num2date(x).replace(tzinfo=dt.UTC) == dt.datetime.fromtimestamp(t0 + 10.0, dt.UTC)
    else:
        assert not axis.clock and axis.label == "time from the record's start (s)"
        assert axis.x(t0 + 10.0) == pytest.approx(10.0)
    fig, ax = report._pyplot().subplots()
    axis.apply(ax)
    assert isinstance(ax.xaxis.get_major_formatter(), mdates.DateFormatter) == (t0 > 1e9)


def test_map_draws_the_road_network_under_the_tracks(tmp_path, monkeypatch):
    db = _record(tmp_path / "r.db", 100.0)
    net = make_network(NetworkSpec(kind="grid", size=3), tmp_path / "net")
    drawn = []
    real = report.draw_roads
    monkeypatch.setattr(report, "draw_roads", lambda ax, lines: (drawn.append(len(lines)), real(ax, lines)))
    files = report.make_report(db, tmp_path / "out", map_file=str(net), map_offset=(0.0, 0.0))
    assert [f.name for f in files] == ["map.png", "track_9.png"]
    assert drawn and drawn[0] > 10  # every lane of the 3 x 3 grid
    report.make_report(db, tmp_path / "out2")
    assert len(drawn) == 1  # no map: no roads
