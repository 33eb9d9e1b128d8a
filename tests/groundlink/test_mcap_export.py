"""``groundwatch-groundlink export RECORD --mcap OUT``: a record written through its own API, exported,
read back with ``mcap``'s reader (protobuf decoded by mcap-protobuf-support): counts and values."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from groundlink.alerts import RaisedBehaviour
from groundlink.cli import main as cli_main
from groundlink.record import Record
from sitl.traffic.sumo_net import NetworkSpec, make_network

ORIGIN = (51.35, -2.0, 120.0)
A, B = 2**56 + 7, 2**56 + 8  # uav 1, boot 0, seq 7 and 8: labels 1.0.7, 1.0.8


@pytest.fixture
def record(tmp_path):
    db = tmp_path / "r.db"
    with Record(db) as rec:
        t = np.arange(0.0, 10.0, 0.5)
        rec.add_track_samples(A, t, np.column_stack([10.0 * t, np.full_like(t, 5.0)]),
                              np.column_stack([np.full_like(t, 10.0), np.zeros_like(t)]))
        rec.add_track_samples(B, t[:10], np.column_stack([np.zeros(10), -3.0 * t[:10]]))
        rec.add_modes(A, np.array([1.0, 4.0]), np.array([4, 7]))
        lat, lon, _ = pymap3d.enu2geodetic(40.0, 5.0, 0.0, *ORIGIN)
        raised = RaisedBehaviour(A, 4.0, "weaving", "worrying", 40.0, 5.0, float(lat), float(lon),
                                 {"weave_z": 3.4})
        rec.write_alert(raised, rec.write_behaviour(raised, True))
        rec.add_uav_pose(1, 2.0, 51.351, -1.999, 520.0, (70.0, 111.0, 400.0), 90.0,
                         {"q": [1, 0, 0, 0], "flags": 44})
        rec.add_uav_pose(1, 3.0, 51.352, -1.999, 520.0, (70.0, 222.0, 400.0), 90.0, None)
    return db


def _read(path):
    with open(path, "rb") as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = r.get_summary()
        counts = {c.topic: summary.statistics.channel_message_counts[i] for i, c in summary.channels.items()}
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        msgs = [(ch.topic, m.log_time, d) for _, ch, m, d in r.iter_decoded_messages(log_time_order=True)]
    return counts, schemas, msgs


def test_export_holds_the_tracks_alerts_and_uav_poses_with_foxglove_schemas(record, tmp_path):
    out = tmp_path / "r.mcap"
    net = make_network(NetworkSpec(kind="grid", size=3), tmp_path / "net")
    args = ["export", str(record), "--mcap", str(out), "--map", str(net), "--map-offset", "0,0"]
    assert cli_main(args) == 0
    counts, schemas, msgs = _read(out)
    # the record keeps one sample a second (decimate_s 1): t = 0 .. 9 s
    assert counts == {"/groundlink/tracks": 10, "/groundlink/tracks/scene": 10, "/groundlink/alerts": 1,
                      "/groundlink/uavs": 2, "/groundlink/uavs/scene": 2, "/groundlink/roads": 1}
    assert schemas["/groundlink/tracks"] == "foxglove.LocationFixes"
    assert schemas["/groundlink/tracks/scene"] == "foxglove.SceneUpdate"
    assert schemas["/groundlink/alerts"] == "foxglove.Log"
    assert schemas["/groundlink/uavs"] == "foxglove.LocationFix"
    times = [t for _, t, _ in msgs]
    assert times == sorted(times)  # one timeline, the message clock
    fixes = [(t, d) for topic, t, d in msgs if topic == "/groundlink/tracks"]
    t3, d3 = next((t, d) for t, d in fixes if t == 3_000_000_000)
    by = {f.frame_id: f for f in d3.fixes}
    assert set(by) == {"1.0.7", "1.0.8"}
    lat, lon, _ = pymap3d.enu2geodetic(30.0, 5.0, 0.0, *ORIGIN)
    assert abs(by["1.0.7"].latitude - lat) < 1e-9 and abs(by["1.0.7"].longitude - lon) < 1e-9
    meta = {kv.key: kv.value for kv in by["1.0.7"].metadata}
    assert meta == {"mode": "accelerating ahead", "alert": "none"}  # mode 4 from t = 1, no alert before t = 4
    t5 = next(d for t, d in fixes if t == 5_000_000_000)
    meta = {kv.key: kv.value for kv in next(f for f in t5.fixes if f.frame_id == "1.0.7").metadata}
    assert meta == {"mode": "right lane change", "alert": "worrying"}
    assert {f.frame_id for f in fixes[-1][1].fixes} == {"1.0.7"}  # B's samples end at t = 4
    log = next(d for topic, _, d in msgs if topic == "/groundlink/alerts")
    assert log.level == 4 and log.message.startswith("GW WORRYING trk 1.0.7 weaving")  # 4: ERROR
    assert "3.4 std above the noise" in log.message
    uav = [d for topic, _, d in msgs if topic == "/groundlink/uavs"]
    assert [u.frame_id for u in uav] == ["uav1", "uav1"] and uav[1].latitude == pytest.approx(51.352)
    scene = next(d for topic, _, d in msgs if topic == "/groundlink/uavs/scene")
    assert scene.entities[0].cubes[0].pose.position.z == pytest.approx(400.0)
    roads = next(d for topic, _, d in msgs if topic == "/groundlink/roads")
    assert len(roads.entities[0].lines) > 10


def test_export_of_a_missing_record_is_refused(tmp_path, capsys):
    assert cli_main(["export", str(tmp_path / "none.db"), "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
